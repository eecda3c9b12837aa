// One HyGIPO update (paper Sec. III): from a batch of measured trajectories, build the QP (10) in
// θ̂ with the quadratic cost (12) on the predicted trajectories X + M_θ θ̂ + M_x0 x̂0 of every
// rollout, the trust region |θ̂|∞ ≤ δ and the state/input constraints on the predictions, solve
// it, check the step, tighten δ and re-optimize if needed, and apply it.
//
// Shape (Ceres' minimizer, OSQP's lifecycle, Pinocchio's model/data): an UpdateProblem is const
// (nominal model, policy, task, settings); the Learner owns one UpdateWorkspace created once per
// trial (lifted matrices, residuals, H, g, row blocks, QP solver, hybrid-check buffers), so an
// update in steady state allocates nothing. Stages of one update (core/src/update_stages.hpp):
//   linearize (one AD pass per step gives A(t), B(t) and f_A(x_t, u_t), hence the one-step
//   residuals d_t) → build the quadratic model (the lifted matrices are read, never changed)
//   → damping → per trust radius: solve the QP (H factored once), check the step on the hybrid
//   rollout x̃_{t+1} = f_A(x̃_t, h(x̃_t; θ + θ̂)) + d_t.
// The TrustRegion is the only writer of δ (hygipo/trust_region.hpp, docs/algorithm.md).
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hygipo/lifted.hpp"
#include "hygipo/qp.hpp"
#include "hygipo/residual_correction.hpp"
#include "hygipo/summary.hpp"
#include "hygipo/trust_region.hpp"

namespace hygipo {

struct LearnerSettings {
  TrustRegionSettings trust_region;
  QpSettings qp;
  /// ε of the damping term ½·ε·mean(diag H)·|θ̂|² (relative to the model's curvature, > 0).
  double step_regularization = 1.0;
  /// true: every measured rollout is moved to the task's start state x_0 with the lifted
  /// start sensitivity (x̂(0) = x_0 − x_meas(0), spec §5), and the update minimizes the cost
  /// from x_0. false: each rollout keeps its measured start, so the update minimizes the
  /// batch's cost over the starts it actually met (a sample of the start scatter).
  bool start_correction = true;
  /// μ of the function-space damping ½·μ·s·(1/S)Σ_j |∂h/∂θ(x_j, r_j) θ̂|², s = mean(diag H) /
  /// mean(diag G): how far a step may move the policy's *outputs* at measured states x_j paired
  /// with references r_j spread over the reference domain (and the batch's own). With few
  /// training references it keeps the policy from changing where no rollout was flown. 0: off.
  double output_regularization = 0.0;
  /// How the QP's Hessian is held: "dense" (H formed and factored, k × k), "low_rank"
  /// (H = D + AᵀA kept as its rows, solved in the rows' space; hygipo/qp_low_rank.hpp) or
  /// "auto" (the form whose estimated work is smaller, use_low_rank_form; docs/algorithm.md,
  /// "Low-rank form").
  std::string qp_form = "auto";
  /// Precision of the dense form's Hessian products, the cost part H = (2/B) Σ JᵀJ and the
  /// function-space metric G: "double", or "single" (the products in float32 at about twice
  /// the rate, H then differs by about √(N·|cost|)·2⁻²⁴ relative to √(H_ii H_jj); gradient,
  /// damping weights and QP stay double; docs/algorithm.md).
  std::string hessian_precision = "double";
  /// Function-space damping also at the measured states of up to this many earlier batches,
  /// each state with its own rollout's reference (OutputAnchors), so that a step keeps the
  /// outputs where earlier rollouts flew and not only where this batch did. 0: this batch only.
  /// Needs output_regularization > 0.
  int output_anchor_batches = 0;
  /// Before each update, correct f_A by a fit of the batch's one-step residuals, and linearize
  /// and check on the corrected model (hygipo/residual_correction.hpp): "affine" (f_A + E x +
  /// F u), "increment_scale" (f_A's increment scaled per state component), or "none". The fit's
  /// buffers live in the update workspace: a steady-state update still allocates nothing.
  std::string residual_correction = "none";
  /// Ridge of that fit (> 0): relative to each standardized regressor's variance ("affine"),
  /// or the gain's shrinkage 1/(1 + ridge) ("increment_scale").
  double residual_correction_ridge = 1e-2;
  int threads = 1;  ///< OpenMP threads of the update's parallel loops
  /// Throws SettingError naming the field (nested fields as "trust_region.min_radius").
  void validate() const;
};

/// The function-space damping takes every output_pair_stride(N)-th measured state of a rollout
/// of horizon N (max(1, N/10)): the batch's own pairs and the anchors' alike.
int output_pair_stride(int horizon);

/// Measured (state, reference) pairs of earlier batches at which the function-space damping
/// also holds the policy's outputs in place (LearnerSettings::output_anchor_batches): every
/// output_pair_stride-th state of each usable rollout, with that rollout's reference. The
/// trial keeps them (and saves them in its checkpoint); the learner only reads them.
struct OutputAnchors {
  std::vector<Vector> states;
  std::vector<Vector> references;
  std::vector<int> batch_pairs;  ///< pairs each batch contributed, oldest first
  std::size_t size() const { return states.size(); }
  /// Appends the pairs of `batch` (rollouts of `horizon` steps) and forgets the oldest batches
  /// beyond `max_batches` (0: keeps nothing).
  void add_batch(const std::vector<Trajectory>& batch, int horizon, int max_batches);
};

/// Whether an update whose quadratic has `rows` rows (cost and damping rows) on k parameters
/// uses the low-rank form (LearnerSettings::qp_form; "auto": the form of the two estimates
/// below that is cheaper, docs/algorithm.md "When it is used").
bool use_low_rank_form(const LearnerSettings& settings, Index rows, Index k);
/// "auto"'s estimates of an update's QP work in each form, in multiply-adds (float32 ones
/// counted half): the dense form's SYRK and factorization of H, the low-rank form's Gram
/// matrix and its Newton factorizations at a typical iteration count.
double dense_form_cost(const LearnerSettings& settings, Index rows, Index k);
double low_rank_form_cost(const LearnerSettings& settings, Index rows, Index k);

/// Everything an update reads and never changes.
struct UpdateProblem {
  std::shared_ptr<const NominalModel> model;
  std::shared_ptr<const Policy> policy;
  TaskSpec task;
  LearnerSettings settings;
  /// References paired with measured states by output_regularization (typically
  /// ReferenceSampler::spread()); the batch's own references are always used as well.
  std::vector<Vector> regularization_references;
  /// Throws InputError (SettingError for a settings field) when the parts do not fit together.
  void validate() const;
};

namespace detail {
struct UpdateWorkspace;  // core/src/update_stages.hpp
}

/// One QP as the learner solved it (views into the workspace, valid during the observer call):
/// min ½ zᵀ H z + gᵀ z  s.t.  lower ≤ z ≤ upper,  lo ≤ C z ≤ hi for every row block.
struct QpSnapshot {
  const Matrix& hessian;
  const Vector& gradient;
  const std::vector<RowBlock>& rows;
  const Vector& lower;
  const Vector& upper;
  const QpResult& result;
  double setup_seconds;  ///< factorization of H (shared by the attempts of one update)
  double solve_seconds;  ///< this attempt's solve
  int attempt;           ///< 0 for the first radius of an update
};
using QpObserver = std::function<void(const QpSnapshot&)>;

class Learner {
 public:
  /// Creates the workspace for batches of up to `max_batch_size` rollouts (a larger batch grows
  /// it once).
  Learner(UpdateProblem problem, int max_batch_size);
  ~Learner();
  Learner(const Learner&) = delete;
  Learner& operator=(const Learner&) = delete;

  /// Computes a step from `batch` (all finite, measured with θ = theta), applies it to theta
  /// and describes it in `out` (cleared first; its attempts' capacity is reused).
  void update(const std::vector<Trajectory>& batch, Vector& theta, UpdateSummary& out);
  /// The same with the function-space damping also at `anchors` (pairs of earlier batches;
  /// used when output_regularization > 0).
  void update(const std::vector<Trajectory>& batch, const OutputAnchors& anchors, Vector& theta,
              UpdateSummary& out);
  UpdateSummary update(const std::vector<Trajectory>& batch, Vector& theta);

  /// The threads of the next updates (≥ 1). No result depends on it (fixed reduction order).
  void set_threads(int threads);

  /// Called after every QP solve (e.g. `hygipo train --export-qp`); empty: none.
  void set_qp_observer(QpObserver observer) { qp_observer_ = std::move(observer); }

  TrustRegion& trust_region() { return trust_region_; }
  const TrustRegion& trust_region() const { return trust_region_; }
  const UpdateProblem& problem() const { return problem_; }

 private:
  /// f_A with the batch's residual correction (LearnerSettings::residual_correction; null when
  /// off). problem_.model is this model then, so the linearization and the check both use it.
  std::shared_ptr<LinearlyCorrectedModel> corrected_model_;
  UpdateProblem problem_;
  Linearizer linearizer_;
  TrustRegion trust_region_;
  std::unique_ptr<detail::UpdateWorkspace> ws_;
  QpObserver qp_observer_;
};

}  // namespace hygipo
