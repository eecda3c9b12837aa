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
/// Fills ws.z, ws.increment and ws.residual with the usable transitions of a batch (finite,
/// delivered rollouts; t = 0 … N−1), one column each: z_t = [x_t; u_t], f_A's increment
/// g_t = f_A(x_t, u_t) − x_t and the residual d_t = x_{t+1} − f_A(x_t, u_t). Returns their count.
Index collect_transitions(const NominalModel& base, const std::vector<Trajectory>& batch,
                          ResidualFitWorkspace& ws) {
  const Index n = base.state_dim(), m = base.input_dim();
  Index T = 0;
  for (const Trajectory& tr : batch)
    if (tr.failure.empty() && tr.is_finite()) T += tr.horizon();
  ws.z.resize(n + m, T);
  ws.increment.resize(n, T);
  ws.residual.resize(n, T);
  ws.x_next.resize(n);
  Index col = 0;
  for (const Trajectory& tr : batch) {
    if (!tr.failure.empty() || !tr.is_finite()) continue;
    for (Index t = 0; t < tr.horizon(); ++t, ++col) {
      ws.z.col(col).head(n) = tr.states.col(t);
      ws.z.col(col).tail(m) = tr.inputs.col(t);
      base.step(tr.states.col(t), tr.inputs.col(t), ws.x_next);
      ws.increment.col(col) = ws.x_next - tr.states.col(t);
      ws.residual.col(col) = tr.states.col(t + 1) - ws.x_next;
    }
  }
  return T;
}
}  // namespace

ResidualFit fit_residual_correction(const NominalModel& base, const std::vector<Trajectory>& batch,
                                    double ridge, Matrix& correction, ResidualFitWorkspace& ws) {
  const Index n = base.state_dim(), m = base.input_dim(), p = n + m;
  correction.setZero(n, p);
  ResidualFit fit;
  const Index T = collect_transitions(base, batch, ws);
  if (T < 2 || !ws.residual.allFinite()) return fit;
  Matrix& Z = ws.z;
  Matrix& D = ws.residual;
  ws.z_mean = Z.rowwise().mean();
  ws.d_mean = D.rowwise().mean();
  Z.colwise() -= ws.z_mean;
  D.colwise() -= ws.d_mean;
  fit.transitions = T;
  fit.residual_before = D.squaredNorm();

  // Standardize the regressors that vary; the others keep a zero coefficient.
  ws.scale = (Z.rowwise().squaredNorm() / static_cast<double>(T)).cwiseSqrt();
  ws.used.clear();
  ws.used.reserve(static_cast<std::size_t>(p));
  for (Index j = 0; j < p; ++j)
    if (ws.scale[j] > 1e-12 * (1.0 + std::abs(ws.z_mean[j]))) ws.used.push_back(j);
  const auto q = static_cast<Index>(ws.used.size());
  if (q == 0) {
    fit.residual_after = fit.residual_before;
    return fit;
  }
  ws.standardized.resize(q, T);
  for (Index a = 0; a < q; ++a) ws.standardized.row(a) = Z.row(ws.used[a]) / ws.scale[ws.used[a]];
  // (Ẑ Ẑᵀ + ridge·T·I) Wᵀ = Ẑ D̄ᵀ.
  ws.gram.resize(q, q);
  ws.gram.noalias() = ws.standardized * ws.standardized.transpose();
  ws.gram.diagonal().array() += ridge * static_cast<double>(T);
  ws.rhs.resize(q, n);
  ws.rhs.noalias() = ws.standardized * D.transpose();
  ws.gram_factor.compute(ws.gram);
  ws.weights.resize(q, n);
  ws.weights = ws.gram_factor.solve(ws.rhs);  // q × n
  for (Index a = 0; a < q; ++a)
    correction.col(ws.used[a]) = ws.weights.row(a).transpose() / ws.scale[ws.used[a]];
  if (!correction.allFinite()) {
    correction.setZero();
    fit.residual_after = fit.residual_before;
    return fit;
  }
  ws.unexplained.resize(n, T);
  ws.unexplained = D;
  ws.unexplained.noalias() -= correction * Z;
  fit.residual_after = ws.unexplained.squaredNorm();
  return fit;
}

ResidualFit fit_residual_correction(const NominalModel& base, const std::vector<Trajectory>& batch,
                                    double ridge, Matrix& correction) {
  ResidualFitWorkspace ws;
  return fit_residual_correction(base, batch, ridge, correction, ws);
}

ResidualFit fit_increment_gain(const NominalModel& base, const std::vector<Trajectory>& batch,
                               double ridge, Vector& gain, ResidualFitWorkspace& ws) {
  const Index n = base.state_dim();
  gain.setZero(n);
  ResidualFit fit;
  const Index T = collect_transitions(base, batch, ws);
  if (T < 2 || !ws.increment.allFinite() || !ws.residual.allFinite()) return fit;
  Matrix& G = ws.increment;
  Matrix& D = ws.residual;
  ws.g_mean = G.rowwise().mean();
  G.colwise() -= ws.g_mean;
  ws.d_mean = D.rowwise().mean();
  D.colwise() -= ws.d_mean;
  fit.transitions = T;
  fit.residual_before = D.squaredNorm();
  for (Index i = 0; i < n; ++i) {
    const double var = G.row(i).squaredNorm();
    if (!(var > 1e-24 * static_cast<double>(T) * (1.0 + ws.g_mean[i] * ws.g_mean[i]))) continue;
    gain[i] = G.row(i).dot(D.row(i)) / ((1.0 + ridge) * var);
  }
  if (!gain.allFinite()) gain.setZero();
  ws.unexplained.resize(n, T);
  ws.unexplained = D - gain.asDiagonal() * G;
  fit.residual_after = ws.unexplained.squaredNorm();
  return fit;
}

ResidualFit fit_increment_gain(const NominalModel& base, const std::vector<Trajectory>& batch,
                               double ridge, Vector& gain) {
  ResidualFitWorkspace ws;
  return fit_increment_gain(base, batch, ridge, gain, ws);
}

}  // namespace hygipo
