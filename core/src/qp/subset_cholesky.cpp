#include "subset_cholesky.hpp"

#include "hygipo/blas.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

namespace hygipo::qp_detail {

void SubsetCholesky::begin(const Matrix& H, double pivot_tol, int threads) {
  H_ = &H;
  threads_ = std::max(1, threads);
  borrowed_ = nullptr;
  pivot_tol_ = pivot_tol;
  const Index n = H.rows();
  if (L_.rows() != n) L_.resize(n, n);
  if (rotated_.size() != n) rotated_.resize(n);
  if (border_.size() != n) border_.resize(n);
  free_.clear();
  free_.reserve(static_cast<size_t>(n));
  pos_.assign(static_cast<size_t>(n), -1);
  leave_.reserve(static_cast<size_t>(n));
  join_.reserve(static_cast<size_t>(n));
  all_.resize(static_cast<size_t>(n));
  for (Index i = 0; i < n; ++i) all_[static_cast<size_t>(i)] = i;
}

bool SubsetCholesky::factor(const std::vector<Index>& free) {
  borrowed_ = nullptr;  // overwritten below
  set_free(free);
  const Matrix& H = *H_;
  const auto nf = size();
  for (Index b = 0; b < nf; ++b)
    for (Index a = b; a < nf; ++a) L_(a, b) = H(free_[a], free_[b]);
  return cholesky_lower_in_place(L_.data(), nf, L_.outerStride(), threads_);
}

void SubsetCholesky::assign_full(const Matrix& L_full) {
  set_free(all_);
  borrowed_ = &L_full;
}

void SubsetCholesky::own() {
  if (!borrowed_) return;
  L_.triangularView<Eigen::Lower>() = borrowed_->triangularView<Eigen::Lower>();
  borrowed_ = nullptr;
}

double SubsetCholesky::move_flops(const std::vector<char>& is_free_target,
                                  const std::vector<Index>& target) const {
  Index changes = 0;
  for (Index i : free_) changes += !is_free_target[i];
  for (Index i : target) changes += pos(i) < 0;
  if (changes > std::max<Index>(kMinUpdateChanges, size() / kUpdateChangesDivisor)) {
    const auto f = static_cast<double>(target.size());
    return f * f * f / 3;
  }
  const auto f = static_cast<double>(std::max(size(), static_cast<Index>(target.size())));
  return static_cast<double>(changes) * f * f;
}

bool SubsetCholesky::move_to(const std::vector<char>& is_free_target,
                             const std::vector<Index>& target) {
  leave_.clear();
  join_.clear();
  for (Index i : free_)
    if (!is_free_target[i]) leave_.push_back(i);
  for (Index i : target)
    if (pos(i) < 0) join_.push_back(i);
  const auto changes = static_cast<Index>(leave_.size() + join_.size());
  if (changes == 0) return true;
  if (changes > std::max<Index>(kMinUpdateChanges, size() / kUpdateChangesDivisor))
    return factor(target);
  for (Index i : leave_) remove(i);
  double lambda = 0;
  for (Index i : join_)
    if (!append(i, lambda)) return factor(target);
  return true;
}

void SubsetCholesky::remove(Index i, Matrix* carry, Index carry_cols) {
  own();
  const Index nf = size(), k = pos_[i];
  const Index m = nf - k - 1;
  // x: column k of L below the diagonal, rotated into the trailing block.
  double* x = rotated_.data();
  for (Index a = 0; a < m; ++a) x[a] = L_(k + 1 + a, k);
  if (carry && carry_cols > 0) {
    if (carried_row_.size() < carry_cols) carried_row_.resize(carry->cols());
    for (Index col = 0; col < carry_cols; ++col) carried_row_[col] = (*carry)(k, col);
  }
  for (Index j = k + 1; j < nf; ++j) {
    const double a = L_(j, j), b = x[j - k - 1];
    const double r = std::hypot(a, b);
    const double c = a / r, s = b / r;
    L_(j, j) = r;
    for (Index ii = j + 1; ii < nf; ++ii) {
      const double lij = L_(ii, j), xi = x[ii - k - 1];
      L_(ii, j) = c * lij + s * xi;
      x[ii - k - 1] = -s * lij + c * xi;
    }
    for (Index col = 0; col < carry_cols; ++col) {
      const double uj = (*carry)(j, col), ux = carried_row_[col];
      (*carry)(j, col) = c * uj + s * ux;
      carried_row_[col] = -s * uj + c * ux;
    }
  }
  if (m > 0) {
    // Rows k+1… move up by one (columns before k) and the trailing block moves up-left by one;
    // ascending order never overwrites an entry before it is read.
    for (Index col = 0; col < k; ++col)
      for (Index a = k; a < k + m; ++a) L_(a, col) = L_(a + 1, col);
    for (Index col = k; col < k + m; ++col)
      for (Index a = k; a < k + m; ++a) L_(a, col) = L_(a + 1, col + 1);
    if (carry)
      for (Index col = 0; col < carry_cols; ++col)
        for (Index a = k; a < k + m; ++a) (*carry)(a, col) = (*carry)(a + 1, col);
  }
  for (Index a = k + 1; a < nf; ++a) pos_[free_[a]] = a - 1;
  free_.erase(free_.begin() + k);
  pos_[i] = -1;
}

bool SubsetCholesky::append(Index i, double& lambda) {
  own();
  const Matrix& H = *H_;
  const Index nf = size();
  border_size_ = nf;
  auto l = border_.head(nf);
  for (Index a = 0; a < nf; ++a) l[a] = H(free_[a], i);
  if (nf > 0) lower().solveInPlace(l);
  const double d2 = H(i, i) - l.squaredNorm();
  if (!(d2 > pivot_tol_ * H(i, i)) || !std::isfinite(d2)) return false;
  lambda = std::sqrt(d2);
  L_.row(nf).head(nf) = l.transpose();
  L_(nf, nf) = lambda;
  pos_[i] = nf;
  free_.push_back(i);
  return true;
}

void SubsetCholesky::set_free(const std::vector<Index>& free) {
  for (Index i : free_) pos_[i] = -1;
  free_.assign(free.begin(), free.end());
  for (Index a = 0; a < size(); ++a) pos_[free_[a]] = a;
}

void UnitSolves::begin(const Matrix& L) {
  L_ = &L;
  if (cols_.rows() != L.rows()) cols_.resize(L.rows(), 0);
  slot_.assign(static_cast<size_t>(L.rows()), -1);
  used_ = 0;
  missing_.reserve(static_cast<size_t>(L.rows()));
}

void UnitSolves::ensure(const std::vector<Index>& idx) {
  missing_.clear();
  for (Index i : idx)
    if (slot_[i] < 0) missing_.push_back(i);
  if (missing_.empty()) return;
  const Index n = L_->rows(), k = static_cast<Index>(missing_.size());
  if (used_ + k > cols_.cols())
    cols_.conservativeResize(n, std::max(2 * cols_.cols(), used_ + k));
  // The new columns are solved in place: L B = [e_i …] column by column of one blocked solve.
  auto B = cols_.middleCols(used_, k);
  B.setZero();
  for (Index j = 0; j < k; ++j) B(missing_[j], j) = 1.0;
  L_->triangularView<Eigen::Lower>().solveInPlace(B);
  for (Index j = 0; j < k; ++j) slot_[missing_[j]] = used_ + j;
  used_ += k;
}

void InverseHessian::begin(const Matrix& L, const Matrix& H) {
  L_ = &L;
  H_ = &H;
  ready_ = tried_ = false;
  spent_ = 0;
}

double InverseHessian::cost() const {
  const auto n = static_cast<double>(L_ ? L_->rows() : 0);
  return 2.0 * n * n * n / 3.0;
}

bool InverseHessian::charge(double flops, double after) {
  spent_ += flops;
  return !tried_ && spent_ >= after * cost();
}

bool InverseHessian::form() {
  tried_ = true;
  const Index n = L_->rows();
  if (inverse_.rows() != n || inverse_.cols() != n) inverse_.resize(n, n);
  inverse_.triangularView<Eigen::Lower>() = L_->triangularView<Eigen::Lower>();
  ready_ = cholesky_inverse_in_place(inverse_.data(), n, inverse_.outerStride()) &&
           inverse_.allFinite();
  for (const Index j : {Index{0}, n / 2, n - 1}) {
    if (!ready_ || n == 0) break;
    residual_.noalias() = (*H_) * inverse_.col(j);
    residual_[j] -= 1.0;
    ready_ = residual_.lpNorm<Eigen::Infinity>() <= kInverseResidualTol;
  }
  return ready_;
}

}  // namespace hygipo::qp_detail
