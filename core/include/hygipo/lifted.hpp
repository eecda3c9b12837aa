// Linearization of f_A along a measured trajectory (eqs. 4–5) and the lifted sensitivities
// (eqs. 6–9, benchmark spec §5):
//   A(t) = ∂f_A/∂x + ∂f_A/∂u ∂h/∂x,  B(t) = ∂f_A/∂u ∂h/∂θ  at the measured (x_t, u_t);
//   M_θ(t) = A(t) M_θ(t−1) + B(t), M_θ(−1) = 0        (block t predicts x̂_{t+1});
//   M_x0(t) = A(t) M_x0(t−1),       M_x0(−1) = I;
//   N_θ(t) = ∂h/∂x(t) M_θ(t−1) + ∂h/∂θ(t),  N_x0(t) = ∂h/∂x(t) M_x0(t−1)  (block t predicts û_t).
// Only the rows that the cost and the constraints use are stored; the full n-row recursion runs
// in a workspace, in place (RecursionKernel::blocked) or in two buffers (reference).
#pragma once

#include <memory>
#include <vector>

#include "hygipo/interfaces.hpp"

namespace hygipo {

/// Which components of x_{t+1} and u_t the lifted matrices keep.
struct SensitivityRows {
  std::vector<int> cost_states;        ///< kept in `cost_*`
  std::vector<int> constraint_states;  ///< kept in `constraint_*`
  std::vector<int> constraint_inputs;  ///< kept in `input_*`
  static SensitivityRows for_task(const TaskSpec& task);
};

/// Lifted matrices of one trajectory. Row block t−1 (t = 1 … N) of a state matrix belongs to
/// x_t; row block t (t = 0 … N−1) of an input matrix belongs to u_t. Rows within a block follow
/// the order of the selected components.
struct LiftedSensitivities {
  Matrix cost_theta, cost_x0;              ///< (N·|cost|) × k, (N·|cost|) × n
  Matrix constraint_theta, constraint_x0;  ///< (N·|con|) × k, (N·|con|) × n
  Matrix input_theta, input_x0;            ///< (N·|in|) × k,  (N·|in|) × n
};

/// Preallocated scratch memory for one thread.
class LinearizationWorkspace {
 public:
  LinearizationWorkspace(const NominalModel& model, const Policy& policy);

 private:
  friend class Linearizer;
  Matrix f_x, f_u, h_x, h_theta, A;
  Matrix m_prev, m_next;    // n × k
  Matrix mx_prev, mx_next;  // n × n
  Matrix n_theta;           // m × k
  /// Row staging of the θ-columns of the lifted matrices: kLiftedStageSteps steps of selected
  /// rows are gathered here (L2-resident) and copied to the (N·rows) × k outputs as one block
  /// (by streaming stores where aligned), so that each cache line of an output column is
  /// written once, not once per row.
  Matrix stage_cost, stage_constraint, stage_input;
  /// Blocked recursion (RecursionKernel::blocked): the θ-columns as one padded matrix, rows
  /// 0 … n−1 = M_θ, rows n … n+|in|−1 = the kept rows of N_θ of the same step, then zeros;
  /// and the step's product matrix [A | ∂f_A/∂u; ∂h/∂x (kept) | E (kept)], padded alike.
  Matrix columns, closed_loop;
  Vector u, x_next;
  std::unique_ptr<PolicyData> policy_data;
};

/// Time steps staged per block copy (8 steps × 3 rows fill 3 whole 64-byte lines per column).
inline constexpr Index kLiftedStageSteps = 8;

struct LinearizationTimings {
  double jacobians_seconds = 0;  ///< f_A AD Jacobians and policy Jacobians
  double recursion_seconds = 0;  ///< the lifted recursion
};

/// How the θ-part of the recursion is computed. Both give the same matrices up to roundoff
/// (the order of the sums differs).
enum class RecursionKernel {
  /// One in-place, register-blocked pass over M_θ per step (AVX2/AVX-512 builds, at most 32
  /// rows n + |in|); otherwise the reference products.
  blocked,
  /// Eigen products N_θ = ∂h/∂x M_θ + ∂h/∂θ, M_θ ← ∂f_A/∂x M_θ + ∂f_A/∂u N_θ.
  reference,
};

class Linearizer {
 public:
  Linearizer(const NominalModel& model, const Policy& policy, SensitivityRows rows,
             RecursionKernel kernel = RecursionKernel::blocked);
  /// Whether compute() runs the blocked kernel (false where the build or the sizes rule it out).
  bool uses_blocked_kernel() const { return blocked_rows_ > 0; }
  /// Fills `out` (resized on first use, reused afterwards) along the measured `traj` with θ,
  /// and `residuals` (n × N) with the one-step model errors d_t = x_{t+1} − f_A(x_t, u_t) from
  /// the same f_A evaluations.
  LinearizationTimings compute(const Trajectory& traj, const Vector& theta,
                               LinearizationWorkspace& ws, LiftedSensitivities& out,
                               Matrix& residuals) const;
  const SensitivityRows& rows() const { return rows_; }

 private:
  const NominalModel& model_;
  const Policy& policy_;
  SensitivityRows rows_;
  Index blocked_rows_ = 0;  ///< padded rows of the blocked workspace, 0 = reference products

  void recursion_step_reference(Index t, LinearizationWorkspace& ws) const;
  void recursion_step_blocked(Index t, LinearizationWorkspace& ws) const;
};

}  // namespace hygipo
