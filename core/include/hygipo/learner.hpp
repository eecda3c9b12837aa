// One HyGIPO update (paper Sec. III): from a batch of measured trajectories, build the QP (10) in
// θ̂ with the quadratic cost (12) on the predicted trajectories X + M_θ θ̂ + M_x0 x̂0 of every
// rollout, the trust region |θ̂|∞ ≤ δ and the state/input constraints on the predictions, solve
// it, check the step, tighten δ and re-optimize if needed, and apply it.
//
// Trust-region rule (docs/algorithm.md). The quadratic model q(θ̂) is built from measured data
// and f_A's gradients. Its step is checked before any real rollout against the hybrid
// rollout  x̃_{t+1} = f_A(x̃_t, h(x̃_t; θ + θ̂)) + d_t,  d_t = x_{t+1} − f_A(x_t, u_t)  (the
// nominal model corrected by the measured one-step errors): it reproduces the measurement at
// θ̂ = 0 and its first-order response is exactly the lifted prediction, so what it adds is the
// nominal model's *nonlinearity* along the measured trajectory. The ratio
//   ρ = (q(0) − J(X̃)) / (q(0) − q(θ̂))
// compares the decrease the nonlinear hybrid confirms with the decrease the linearization
// promised. ρ < accept_ratio, or a hybrid trajectory violating the state bounds, tightens δ and
// re-optimizes (the paper's rule); ρ > grow_ratio with the step on the boundary widens δ. After
// real rollouts of the new θ, a realized check (the next batch's cost against the model's
// prediction) shrinks δ when the real system disagrees (realized_shrink).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "hygipo/lifted.hpp"
#include "hygipo/qp.hpp"

namespace hygipo {

struct TrustRegionSettings {
  double initial_radius = 0.02;  ///< δ at the first update (∞-norm bound on θ̂)
  double min_radius = 1e-4;      ///< below this a step is rejected instead of tightened
  double max_radius = 0.05;      ///< δ never grows beyond this
  double shrink_factor = 0.5;    ///< δ ← δ·shrink on a failed check
  double grow_factor = 1.5;      ///< δ ← δ·grow after a very successful boundary step
  double accept_ratio = 0.25;    ///< accept the step when ρ ≥ this
  double grow_ratio = 0.75;      ///< grow δ when ρ ≥ this and |θ̂|∞ ≥ 0.99 δ
  int max_reoptimizations = 6;   ///< tighten-and-resolve attempts per update
  bool model_check = true;       ///< run the hybrid f_A check (false: accept every QP step)
  /// Hybrid-predicted state-bound violation (in units of the bound's magnitude) that counts as
  /// a failed check.
  double constraint_tolerance = 0.1;
  /// Realized check after each new batch: when the new batch's mean cost exceeds the mean cost
  /// of the previous batch by this factor, δ ← δ·shrink (0 disables).
  double realized_increase_factor = 0.0;
  /// Rollback on the real system's verdict: when the batch measured after a step costs more
  /// than this factor times the batch measured before it, the step is undone (θ returns to the
  /// parameters of the earlier batch) and δ ← shrink·min(δ, |last step|∞), so the step tried
  /// next is really shorter. The new batch is logged but not learned from. 0 disables. Batch
  /// costs are comparable when the training references repeat (fixed training waypoints).
  double rollback_factor = 0.0;
  void validate() const;
};

struct LearnerSettings {
  TrustRegionSettings trust_region;
  QpSettings qp;
  /// Previous batches whose quadratic models (built at their own θ) stay in the QP cost; the
  /// model of the batch `a` updates old is weighted replay_decay^a.
  int replay_batches = 0;
  double replay_decay = 0.5;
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
  int threads = 1;
  void validate() const;
};

struct UpdateRecord {
  std::string qp_status = "none";
  int qp_iterations = 0;
  int qp_active_rows = 0;    ///< state/input rows active at the QP solution
  int qp_active_bounds = 0;  ///< entries of θ̂ at the trust-region bound
  int reoptimizations = 0;
  bool accepted = false;
  double radius_used = 0;     ///< δ of the accepted (or last tried) step
  double radius_next = 0;     ///< δ for the next update
  double step_norm_inf = 0;
  double measured_cost = 0;   ///< q(0): mean cost of the batch (with x̂0 correction)
  double predicted_cost = 0;  ///< q(θ̂): linear prediction
  double hybrid_cost = 0;     ///< J(X_hyb(θ̂)): nominal-nonlinear check of the step
  /// J(X_hyb(0)): the check at θ̂ = 0 (equals q(0) up to O(|x̂0|²) terms of the start offset).
  double hybrid_start_cost = 0;
  double ratio = 0;           ///< ρ = (J_hyb(0) − J_hyb(θ̂)) / (q(0) − q(θ̂))
  std::string event;          ///< why a step was tightened or rejected, empty if clean
  double linearization_seconds = 0, lifted_seconds = 0, qp_build_seconds = 0,
         qp_solve_seconds = 0, check_seconds = 0, total_seconds = 0;
};

/// What a checkpoint must hold to resume the learner bitwise.
struct LearnerState {
  double radius = 0;
  double last_batch_cost = -1;  ///< mean measured cost of the previous batch (<0: none)
  struct ReplayEntry {
    Vector theta;
    std::vector<Trajectory> batch;
  };
  std::vector<ReplayEntry> replay;  ///< newest last
};

class Learner {
 public:
  Learner(std::shared_ptr<const NominalModel> model, std::shared_ptr<const Policy> policy,
          TaskSpec task, LearnerSettings settings);
  ~Learner();

  /// Computes a step from `batch` (all finite, measured with θ = theta) and applies it to theta.
  UpdateRecord update(const std::vector<Trajectory>& batch, Vector& theta);
  /// Marks the last step as bad (its rollouts diverged): δ ← δ·shrink.
  void shrink_radius();
  /// Marks the last step, of length |θ̂|∞ = step_norm, as bad: δ ← shrink·min(δ, step_norm),
  /// so that the next step is shorter even when the last one was inside the trust region.
  void shrink_radius_below(double step_norm);

  double radius() const { return state_.radius; }
  const LearnerState& state() const { return state_; }
  /// Restores a checkpointed state (rebuilds the replay models from their trajectories).
  void restore(const LearnerState& state);
  const TaskSpec& task() const { return task_; }
  const LearnerSettings& settings() const { return settings_; }
  /// References for output_regularization (typically ReferenceSampler::spread()).
  void set_regularization_references(std::vector<Vector> refs) { regularization_refs_ = std::move(refs); }

 private:
  struct BatchModel;
  void build_batch_model(const std::vector<Trajectory>& batch, const Vector& theta,
                         BatchModel& model, UpdateRecord* rec);
  double hybrid_cost(const std::vector<Trajectory>& batch, const std::vector<Matrix>& residuals,
                     const Vector& theta_new, double* max_violation) const;
  /// G = (1/S) Σ_j J_jᵀJ_j, J_j = ∂h/∂θ at the pairs (x_j, r_j) of output_regularization.
  Matrix output_metric(const std::vector<Trajectory>& batch, const Vector& theta) const;
  /// The start state the update predicts a rollout from (see start_correction).
  Vector rollout_start(const Trajectory& tr) const;

  std::vector<Vector> regularization_refs_;
  std::shared_ptr<const NominalModel> model_;
  std::shared_ptr<const Policy> policy_;
  TaskSpec task_;
  LearnerSettings settings_;
  Linearizer linearizer_;
  std::vector<std::unique_ptr<LinearizationWorkspace>> workspaces_;
  std::vector<LiftedSensitivities> lifted_;
  std::vector<std::unique_ptr<BatchModel>> replay_models_;
  LearnerState state_;
};

}  // namespace hygipo
