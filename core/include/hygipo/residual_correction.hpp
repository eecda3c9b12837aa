// The nominal model corrected by the data of the batch it is linearized on
// (LearnerSettings::residual_correction_ridge, docs/algorithm.md, "Residual correction").
//
// f_A's Jacobians are what the lifted sensitivities are made of; the hybrid check replays the
// measured one-step residuals d_t = x_{t+1} − f_A(x_t, u_t), which corrects f_A's trajectory
// but not its sensitivities. When the real system responds to a change of state or input with
// a different gain than f_A (another mass or inertia, a slower inner loop), the residuals vary
// with (x, u) across the batch. A time-invariant affine fit of that variation,
//   d_t ≈ c + E x_t + F u_t   (least squares over the batch, ridge toward E = F = 0),
// gives the corrected model f_C(x, u) = f_A(x, u) + E x + F u with Jacobians A + E and B + F
// ("affine"). A narrower form ("increment_scale") fits one gain per state component to f_A's
// own increment, d_t,i ≈ c_i + s_i (f_A(x_t, u_t) − x_t)_i, i.e.
//   f_C(x, u) = x + (1 + s) ⊙ (f_A(x, u) − x),  A_C = A + diag(s)(A − I),  B_C = (I + diag s) B:
// a real system that responds like f_A but faster or slower per component (another mass,
// inertia or thrust gain) without the affine form's freedom to invent couplings f_A lacks.
// Either way the residuals of f_C still make the hybrid rollout reproduce every measurement
// at θ̂ = 0, so the check's consistency with the lifted prediction is kept. A zero correction
// is f_A.
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Cholesky>

#include "hygipo/interfaces.hpp"

namespace hygipo {

/// f_C(x, u) = f_A(x, u) + s ⊙ (f_A(x, u) − x) + [E F]·[x; u] with an increment gain s (n) and
/// a correction [E F] (n × (n + m)) that the learner replaces before each update
/// (set_correction); const methods may run on several threads.
class LinearlyCorrectedModel final : public NominalModel {
 public:
  explicit LinearlyCorrectedModel(std::shared_ptr<const NominalModel> base);
  int state_dim() const override { return base_->state_dim(); }
  int input_dim() const override { return base_->input_dim(); }
  const NominalModel& base() const { return *base_; }
  const Matrix& correction() const { return correction_; }
  const Vector& increment_gain() const { return increment_gain_; }
  /// Throws std::invalid_argument unless `c` is finite and n × (n + m) and `gain` (empty: zero)
  /// finite and n long.
  void set_correction(const Matrix& c, const Vector& gain = Vector());

  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override;
  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override;

 private:
  std::shared_ptr<const NominalModel> base_;
  Matrix correction_;     ///< [E F]
  Vector increment_gain_;  ///< s
};

/// Which correction the learner fits (LearnerSettings::residual_correction).
enum class CorrectionForm { affine, increment_scale };

/// What a fit explains: over the batch's transitions, the centred residuals' squared norm
/// before and after the correction (their ratio is the unexplained fraction).
struct ResidualFit {
  Index transitions = 0;
  double residual_before = 0;  ///< Σ_t |d_t − mean d|²
  double residual_after = 0;   ///< Σ_t |d_t − mean d − [E F](z_t − mean z)|²
};

/// Buffers of the fits, sized by the first fit and reused: a fit on a batch of the same
/// shape (transitions, varying regressors) allocates nothing.
struct ResidualFitWorkspace {
  Matrix z, increment, residual;  ///< per transition: [x; u], f_A's increment, the residual
  Vector x_next, z_mean, d_mean, g_mean, scale;
  std::vector<Index> used;        ///< regressors that vary
  Matrix standardized, gram, rhs, weights;  ///< Ẑ, ẐẐᵀ + ridge·T·I, ẐD̄ᵀ, Wᵀ
  Eigen::LLT<Matrix> gram_factor;
  Matrix unexplained;             ///< what the correction leaves of the centred residuals
};

/// Fits [E F] to the one-step residuals of `base` along every finite trajectory of `batch`
/// (z_t = [x_t; u_t], t = 0 … N−1) by ridge regression on standardized regressors:
///   min Σ_t |d̄_t − W ẑ_t|² + ridge · T · |W|²,  ẑ_j = (z_j − mean z_j) / std z_j,
/// so `ridge` is relative to each regressor's variance (a direction carrying less than that
/// share of it is shrunk toward f_A). Regressors that do not vary are left uncorrected.
/// Writes `correction` (n × (n + m)); with no transitions it is zero.
ResidualFit fit_residual_correction(const NominalModel& base, const std::vector<Trajectory>& batch,
                                    double ridge, Matrix& correction, ResidualFitWorkspace& ws);
ResidualFit fit_residual_correction(const NominalModel& base, const std::vector<Trajectory>& batch,
                                    double ridge, Matrix& correction);
/// The increment_scale form: per component i, s_i = cov(g_i, d_i) / ((1 + ridge) var(g_i)) with
/// g = f_A(x_t, u_t) − x_t over the batch's transitions (0 where g_i does not vary). Writes
/// `gain` (n).
ResidualFit fit_increment_gain(const NominalModel& base, const std::vector<Trajectory>& batch,
                               double ridge, Vector& gain, ResidualFitWorkspace& ws);
ResidualFit fit_increment_gain(const NominalModel& base, const std::vector<Trajectory>& batch,
                               double ridge, Vector& gain);

}  // namespace hygipo
