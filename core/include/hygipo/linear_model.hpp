// The linear nominal model x_{t+1} = A x_t + B u_t + c: a common first model of a system, and
// the reference that the user-model paths (CasADi, Python) are checked against.
#pragma once

#include "hygipo/interfaces.hpp"

namespace hygipo {

class LinearModel final : public NominalModel {
 public:
  /// A: n×n, B: n×m, c: n (empty: zero). Throws InputError on mismatched shapes.
  LinearModel(Matrix A, Matrix B, Vector c = Vector());
  int state_dim() const override { return static_cast<int>(A_.rows()); }
  int input_dim() const override { return static_cast<int>(B_.cols()); }
  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override;
  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override;

 private:
  Matrix A_, B_;
  Vector c_;
};

}  // namespace hygipo
