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
  double hybrid_cost = 0;     ///< J(X_hyb): nominal-nonlinear check
  double ratio = 0;           ///< ρ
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

  double radius() const { return state_.radius; }
  const LearnerState& state() const { return state_; }
  /// Restores a checkpointed state (rebuilds the replay models from their trajectories).
  void restore(const LearnerState& state);
  const TaskSpec& task() const { return task_; }

 private:
  struct BatchModel;
  void build_batch_model(const std::vector<Trajectory>& batch, const Vector& theta,
                         BatchModel& model, UpdateRecord* rec);
  double hybrid_cost(const std::vector<Trajectory>& batch, const std::vector<Matrix>& residuals,
                     const Vector& theta_new, double* max_violation) const;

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
