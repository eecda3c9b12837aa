#include "hygipo/linear_model.hpp"

namespace hygipo {

LinearModel::LinearModel(Matrix A, Matrix B, Vector c)
    : A_(std::move(A)), B_(std::move(B)), c_(std::move(c)) {
  if (A_.rows() < 1 || A_.rows() != A_.cols())
    throw InputError("LinearModel: A must be square (n×n, n ≥ 1)");
  if (B_.rows() != A_.rows() || B_.cols() < 1)
    throw InputError("LinearModel: B must have as many rows as A and at least one column");
  if (c_.size() == 0) c_ = Vector::Zero(A_.rows());
  if (c_.size() != A_.rows()) throw InputError("LinearModel: c must have as many entries as A has rows");
  if (!A_.allFinite() || !B_.allFinite() || !c_.allFinite())
    throw InputError("LinearModel: A, B and c must be finite");
}

void LinearModel::step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                       Eigen::Ref<Vector> x_next) const {
  x_next.noalias() = A_ * x;
  x_next.noalias() += B_ * u;
  x_next += c_;
}

void LinearModel::linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                            Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                            Eigen::Ref<Matrix> B) const {
  step(x, u, x_next);
  A = A_;
  B = B_;
}

}  // namespace hygipo
