#include "nonnegative_qp.hpp"

#include <algorithm>
#include <cmath>

namespace hygipo::qp_detail {

namespace {
/// A fixed variable is freed only if its gradient points in by more than this fraction of
/// max(1, |c|∞) (roundoff would otherwise free and fix it again).
constexpr double kReleaseFraction = 1e-14;
}  // namespace

void NonnegativeQp::reserve(Index capacity) {
  if (factor_.rows() >= capacity) return;
  factor_.resize(capacity, capacity);
  y_hat_.resize(capacity);
  solve_.resize(capacity);
  is_free_.resize(static_cast<size_t>(capacity));
  free_.reserve(static_cast<size_t>(capacity));
}

bool NonnegativeQp::solve(const Eigen::Ref<const Matrix>& Q, const Eigen::Ref<const Vector>& c,
                          Eigen::Ref<Vector> y, double pivot_tol) {
  const Index p = Q.rows();
  reserve(p);
  const auto q = [&](Index i, Index j) { return i >= j ? Q(i, j) : Q(j, i); };
  const double release_tol = kReleaseFraction * std::max(1.0, c.lpNorm<Eigen::Infinity>());
  for (Index r = 0; r < p; ++r) is_free_[static_cast<size_t>(r)] = y[r] > 0;
  // Each step either fixes a variable or frees one at a strictly lower objective; 3p + 10
  // bounds the steps with room for roundoff.
  const Index max_steps = 3 * p + 10;
  for (steps_ = 0; steps_ < max_steps; ++steps_) {
    free_.clear();
    for (Index r = 0; r < p; ++r)
      if (is_free_[static_cast<size_t>(r)]) free_.push_back(r);
    const auto f = static_cast<Index>(free_.size());
    // Q_FF = LLᵀ and ŷ_F = Q_FF⁻¹ c_F (ŷ = 0 off F).
    for (Index j = 0; j < f; ++j) {
      double pivot = q(free_[j], free_[j]);
      for (Index k = 0; k < j; ++k) pivot -= factor_(j, k) * factor_(j, k);
      if (!(pivot > 0) || pivot <= pivot_tol * q(free_[j], free_[j])) return false;
      factor_(j, j) = std::sqrt(pivot);
      for (Index i = j + 1; i < f; ++i) {
        double v = q(free_[i], free_[j]);
        for (Index k = 0; k < j; ++k) v -= factor_(i, k) * factor_(j, k);
        factor_(i, j) = v / factor_(j, j);
      }
    }
    for (Index i = 0; i < f; ++i) {
      double v = c[free_[i]];
      for (Index k = 0; k < i; ++k) v -= factor_(i, k) * solve_[k];
      solve_[i] = v / factor_(i, i);
    }
    for (Index i = f - 1; i >= 0; --i) {
      double v = solve_[i];
      for (Index k = i + 1; k < f; ++k) v -= factor_(k, i) * solve_[k];
      solve_[i] = v / factor_(i, i);
    }
    y_hat_.head(p).setZero();
    for (Index i = 0; i < f; ++i) y_hat_[free_[i]] = solve_[i];
    // Ratio test: the longest step towards ŷ that keeps the free variables ≥ 0.
    double alpha = 1.0;
    Index blocking = -1;
    for (Index r : free_)
      if (y_hat_[r] < 0 && y[r] / (y[r] - y_hat_[r]) < alpha)
        alpha = y[r] / (y[r] - y_hat_[r]), blocking = r;
    if (blocking >= 0) {
      for (Index r : free_) y[r] = std::max(0.0, y[r] + alpha * (y_hat_[r] - y[r]));
      y[blocking] = 0;
      is_free_[static_cast<size_t>(blocking)] = 0;
      continue;
    }
    y = y_hat_.head(p);
    Index release = -1;
    double steepest = release_tol;
    for (Index r = 0; r < p; ++r) {
      if (is_free_[static_cast<size_t>(r)]) continue;
      double gradient_in = c[r];
      for (Index k : free_) gradient_in -= q(r, k) * y[k];
      if (gradient_in > steepest) steepest = gradient_in, release = r;
    }
    if (release < 0) return true;
    is_free_[static_cast<size_t>(release)] = 1;
  }
  return true;
}

}  // namespace hygipo::qp_detail
