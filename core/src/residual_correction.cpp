#include "hygipo/residual_correction.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>

namespace hygipo {

LinearlyCorrectedModel::LinearlyCorrectedModel(std::shared_ptr<const NominalModel> base)
    : base_(std::move(base)) {
  if (!base_) throw std::invalid_argument("LinearlyCorrectedModel: no base model");
  correction_.setZero(base_->state_dim(), base_->state_dim() + base_->input_dim());
  increment_gain_.setZero(base_->state_dim());
}

void LinearlyCorrectedModel::set_correction(const Matrix& c, const Vector& gain) {
  if (c.rows() != correction_.rows() || c.cols() != correction_.cols() || !c.allFinite())
    throw std::invalid_argument("LinearlyCorrectedModel: the correction must be a finite " +
                                std::to_string(correction_.rows()) + " x " +
                                std::to_string(correction_.cols()) + " matrix");
  if (gain.size() != 0 && (gain.size() != increment_gain_.size() || !gain.allFinite()))
    throw std::invalid_argument("LinearlyCorrectedModel: the increment gain must be finite and " +
                                std::to_string(increment_gain_.size()) + " long");
  correction_ = c;
  if (gain.size() == 0)
    increment_gain_.setZero();
  else
    increment_gain_ = gain;
}

void LinearlyCorrectedModel::step(const Eigen::Ref<const Vector>& x,
                                  const Eigen::Ref<const Vector>& u,
                                  Eigen::Ref<Vector> x_next) const {
  const Index n = x.size(), m = u.size();
  base_->step(x, u, x_next);
  x_next.array() += increment_gain_.array() * (x_next - x).array();
  x_next.noalias() += correction_.leftCols(n) * x;
  x_next.noalias() += correction_.middleCols(n, m) * u;
}

void LinearlyCorrectedModel::linearize(const Eigen::Ref<const Vector>& x,
                                       const Eigen::Ref<const Vector>& u,
                                       Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                                       Eigen::Ref<Matrix> B) const {
  const Index n = x.size(), m = u.size();
  base_->linearize(x, u, x_next, A, B);
  x_next.array() += increment_gain_.array() * (x_next - x).array();
  x_next.noalias() += correction_.leftCols(n) * x;
  x_next.noalias() += correction_.middleCols(n, m) * u;
  // A + diag(s)(A − I), (I + diag s) B.
  A.diagonal() -= Vector::Ones(n);
  A = (Vector::Ones(n) + increment_gain_).asDiagonal() * A;
  A.diagonal() += Vector::Ones(n);
  B = (Vector::Ones(n) + increment_gain_).asDiagonal() * B;
  A += correction_.leftCols(n);
  B += correction_.middleCols(n, m);
}

namespace {
/// The usable transitions of a batch (finite, delivered rollouts; t = 0 … N−1), one column
/// each: z_t = [x_t; u_t], f_A's increment g_t = f_A(x_t, u_t) − x_t and the residual
/// d_t = x_{t+1} − f_A(x_t, u_t).
struct Transitions {
  Matrix z, increment, residual;
  Index count() const { return residual.cols(); }
};

Transitions collect_transitions(const NominalModel& base, const std::vector<Trajectory>& batch) {
  const Index n = base.state_dim(), m = base.input_dim();
  Index T = 0;
  for (const Trajectory& tr : batch)
    if (tr.failure.empty() && tr.is_finite()) T += tr.horizon();
  Transitions out;
  out.z.resize(n + m, T);
  out.increment.resize(n, T);
  out.residual.resize(n, T);
  Vector x_next(n);
  Index col = 0;
  for (const Trajectory& tr : batch) {
    if (!tr.failure.empty() || !tr.is_finite()) continue;
    for (Index t = 0; t < tr.horizon(); ++t, ++col) {
      out.z.col(col).head(n) = tr.states.col(t);
      out.z.col(col).tail(m) = tr.inputs.col(t);
      base.step(tr.states.col(t), tr.inputs.col(t), x_next);
      out.increment.col(col) = x_next - tr.states.col(t);
      out.residual.col(col) = tr.states.col(t + 1) - x_next;
    }
  }
  return out;
}
}  // namespace

ResidualFit fit_residual_correction(const NominalModel& base, const std::vector<Trajectory>& batch,
                                    double ridge, Matrix& correction) {
  const Index n = base.state_dim(), m = base.input_dim(), p = n + m;
  correction.setZero(n, p);
  ResidualFit fit;
  Transitions tr = collect_transitions(base, batch);
  const Index T = tr.count();
  if (T < 2 || !tr.residual.allFinite()) return fit;
  Matrix& Z = tr.z;
  Matrix& D = tr.residual;
  const Vector z_mean = Z.rowwise().mean(), d_mean = D.rowwise().mean();
  Z.colwise() -= z_mean;
  D.colwise() -= d_mean;
  fit.transitions = T;
  fit.residual_before = D.squaredNorm();

  // Standardize the regressors that vary; the others keep a zero coefficient.
  Vector scale = (Z.rowwise().squaredNorm() / static_cast<double>(T)).cwiseSqrt();
  std::vector<Index> used;
  for (Index j = 0; j < p; ++j)
    if (scale[j] > 1e-12 * (1.0 + std::abs(z_mean[j]))) used.push_back(j);
  const auto q = static_cast<Index>(used.size());
  if (q == 0) {
    fit.residual_after = fit.residual_before;
    return fit;
  }
  Matrix Zs(q, T);
  for (Index a = 0; a < q; ++a) Zs.row(a) = Z.row(used[a]) / scale[used[a]];
  // (Ẑ Ẑᵀ + ridge·T·I) Wᵀ = Ẑ D̄ᵀ.
  Matrix gram = Zs * Zs.transpose();
  gram.diagonal().array() += ridge * static_cast<double>(T);
  const Matrix Wt = gram.llt().solve(Zs * D.transpose());  // q × n
  for (Index a = 0; a < q; ++a) correction.col(used[a]) = Wt.row(a).transpose() / scale[used[a]];
  if (!correction.allFinite()) {
    correction.setZero();
    fit.residual_after = fit.residual_before;
    return fit;
  }
  fit.residual_after = (D - correction * Z).squaredNorm();
  return fit;
}

ResidualFit fit_increment_gain(const NominalModel& base, const std::vector<Trajectory>& batch,
                               double ridge, Vector& gain) {
  const Index n = base.state_dim();
  gain.setZero(n);
  ResidualFit fit;
  Transitions tr = collect_transitions(base, batch);
  const Index T = tr.count();
  if (T < 2 || !tr.increment.allFinite() || !tr.residual.allFinite()) return fit;
  Matrix& G = tr.increment;
  Matrix& D = tr.residual;
  const Vector g_mean = G.rowwise().mean();
  G.colwise() -= g_mean;
  D.colwise() -= D.rowwise().mean().eval();
  fit.transitions = T;
  fit.residual_before = D.squaredNorm();
  for (Index i = 0; i < n; ++i) {
    const double var = G.row(i).squaredNorm();
    if (!(var > 1e-24 * static_cast<double>(T) * (1.0 + g_mean[i] * g_mean[i]))) continue;
    gain[i] = G.row(i).dot(D.row(i)) / ((1.0 + ridge) * var);
  }
  if (!gain.allFinite()) gain.setZero();
  fit.residual_after = (D - gain.asDiagonal() * G).squaredNorm();
  return fit;
}

}  // namespace hygipo
