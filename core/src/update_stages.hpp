// Internal: the data and the stages of one HyGIPO update (see hygipo/learner.hpp for the flow).
// Every buffer is sized once per trial (or when a larger batch first arrives) and reused, so an
// update in steady state allocates nothing.
#pragma once

#include <memory>
#include <vector>

#include "hygipo/learner.hpp"
#include "hygipo/qp_low_rank.hpp"

namespace hygipo::detail {

/// Buffers of one policy evaluation thread.
struct PolicyScratch {
  std::unique_ptr<PolicyData> data;
  Vector u;
  Matrix du_dx, du_dtheta;
};

/// The quadratic model q(θ̂) = c0 + ½θ̂ᵀHθ̂ + gᵀθ̂ of the batch's mean predicted cost (12),
/// built at the batch's θ, and the row constraints lo ≤ C θ̂ ≤ hi on the predictions.
/// Dense form: H (k × k). Low-rank form: H = AᵀA with A = the first `cost_rows` rows of
/// `rows` (√(2/B)·√w ⊙ M_θ, stacked over the batch); H is then never formed.
struct QuadraticModel {
  bool low_rank = false;
  bool single_precision = false;  ///< dense form: H's products ran in float32
  Matrix H;     ///< dense form: k × k, full (both triangles); allocated at the first dense update
  Matrix rows;  ///< low-rank form: the cost rows, then the function-space damping rows
  Index cost_rows = 0;
  Vector g;
  double c0 = 0;
  std::vector<RowBlock> blocks;  ///< rows point into UpdateWorkspace::lifted (read only)
  /// blocks[b]'s row norms: computed by this update's first QP solve, reused by its others.
  std::vector<RowNormCache> row_norms;
  /// q(z); Hz (k) and Az (cost_rows) are scratch.
  double value(const Vector& z, Vector& Hz, Vector& Az) const;
};


struct UpdateWorkspace {
  UpdateWorkspace(const UpdateProblem& problem, int max_batch_size);
  /// Grows the per-rollout buffers to hold `batch_size` rollouts (allocates only when larger).
  void reserve_batch(const UpdateProblem& problem, int batch_size);
  /// Grows the per-thread storage to problem.settings.threads threads.
  void reserve_threads(const UpdateProblem& problem);

  int capacity = 0;
  Matrix correction;      ///< the residual correction [E F] of this update (residual_correction)
  Vector increment_gain;  ///< its increment gain s
  ResidualFitWorkspace residual_fit;
  // Per rollout b.
  std::vector<std::unique_ptr<LinearizationWorkspace>> linearization;
  std::vector<LiftedSensitivities> lifted;
  std::vector<Matrix> residuals;         ///< d_t = x_{t+1} − f_A(x_t, u_t), n × N
  std::vector<Trajectory> hybrid;        ///< hybrid rollout of the step being checked
  std::vector<PolicyScratch> hybrid_scratch;
  std::vector<Vector> hybrid_next;       ///< f_A(x̃_t, ũ_t) buffer
  std::vector<double> hybrid_cost, hybrid_violation;
  std::vector<Vector> start;             ///< the start each rollout is predicted from
  std::vector<LinearizationTimings> timings;
  // Quadratic model building (one rollout at a time).
  /// Dense form: √w ⊙ M_θ cost rows of the batch, rollout after rollout: (B·N·|cost|) × k (one
  /// SYRK over all of them: a depth of B·N·|cost| keeps the k × k update of H memory-cheap).
  Matrix weighted_cost_rows;
  Eigen::MatrixXf weighted_cost_rows_single;  ///< the same in float32 (hessian_precision single)
  std::vector<Matrix> low_rank_chunks;  ///< low-rank form: per thread, column chunks of them
  Eigen::MatrixXf hessian_single;  ///< lower triangle of H in float32 (same), then of G (add_damping)
  Vector cost_residual;       ///< √w ⊙ (x_meas + M_x0 x̂0 − x_ref): N·|cost|
  Vector cost_row_weight;     ///< √w per cost row: N·|cost|
  Vector cost_gradient_weight;  ///< √w ⊙ cost_residual (hessian_precision single): N·|cost|
  Vector cost_shift, constraint_shift, input_shift;
  Vector dx0;
  QuadraticModel quadratic;
  // Function-space damping.
  Matrix output_jacobians;    ///< stacked ∂h/∂θ at the sampled (state, reference) pairs
  const OutputAnchors* anchors = nullptr;  ///< the current update's anchors (null: none)
  Matrix output_metric;       ///< G, k × k
  Eigen::MatrixXf output_jacobians_single;  ///< output_jacobians in float32 (hessian_precision single)
  std::vector<PolicyScratch> thread_scratch;  ///< one per OpenMP thread
  // QP and step.
  QpSolver qp;  ///< set up once per update with qp_hessian and quadratic.g (borrowed)
  LowRankQpSolver low_rank_qp;  ///< low-rank form: set up with quadratic.rows, damping, g
  QpResult qp_result;
  Matrix qp_hessian;  ///< H + damping: the QP's Hessian (quadratic.H stays the undamped model);
                      ///< in the low-rank form formed only for a QP observer
  Vector damping;     ///< low-rank form: the diagonal D of the QP's Hessian D + AᵀA
  Vector lb, ub, theta_trial, step, Hz, Az;
};

/// Linearizes f_A and h along every rollout and fills the lifted matrices and the residuals.
void linearize_batch(const UpdateProblem& p, const Linearizer& linearizer,
                     const std::vector<Trajectory>& batch, const Vector& theta,
                     UpdateWorkspace& ws, UpdateSummary& summary);
/// Builds ws.quadratic from the lifted matrices (which it does not change). `allow_single`
/// false: double products whatever LearnerSettings::hessian_precision says.
void build_quadratic(const UpdateProblem& p, const Linearizer& linearizer,
                     const std::vector<Trajectory>& batch, UpdateWorkspace& ws,
                     bool allow_single = true);
/// Adds the function-space and Levenberg–Marquardt damping to ws.quadratic.H (G in the
/// precision build_quadratic used).
void add_damping(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                 const Vector& theta, UpdateWorkspace& ws);
/// Mean cost of the hybrid rollouts at θ_new and the worst hybrid state-bound violation.
double hybrid_cost(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                   const Vector& theta_new, UpdateWorkspace& ws, double* max_violation);

}  // namespace hygipo::detail
