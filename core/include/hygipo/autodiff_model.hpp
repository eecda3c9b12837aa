// Turns dynamics written once as a template on the scalar type into a NominalModel: `double` for
// values, a fixed-size forward-mode dual number for the Jacobians (Drake-style linearization:
// seed (x, u), evaluate once, split the derivative into A and B).
#pragma once

#include <Eigen/Core>
#include <unsupported/Eigen/AutoDiff>

#include "hygipo/interfaces.hpp"

namespace hygipo {

/// Forward-mode AD scalar carrying N directional derivatives inline (no allocation).
template <int N>
using Dual = Eigen::AutoDiffScalar<Eigen::Matrix<double, N, 1>>;

/// Value of a scalar, plain or dual: used only for branch decisions (clamps, max), never for
/// arithmetic, so derivatives follow the active branch.
inline double value_of(double x) { return x; }
template <class D>
double value_of(const Eigen::AutoDiffScalar<D>& x) {
  return x.value();
}

/// Requirements on `Dynamics`:
///   static constexpr int kStateDim, kInputDim;
///   template <class T> Eigen::Matrix<T, kStateDim, 1>
///     step(const Eigen::Matrix<T, kStateDim, 1>& x, const Eigen::Matrix<T, kInputDim, 1>& u) const;
template <class Dynamics>
class AutoDiffModel final : public NominalModel {
 public:
  static constexpr int n = Dynamics::kStateDim;
  static constexpr int m = Dynamics::kInputDim;
  /// n + m derivative directions, padded with zero directions to a whole number of SIMD
  /// packets: Eigen vectorizes a fixed-size derivative vector only then (21 → 24 with AVX-512
  /// makes the quadcopter's linearize 2.9× faster). Each lane is the same IEEE operation as
  /// unpadded, so A and B are bit-identical.
  static constexpr int kPacket = Eigen::internal::packet_traits<double>::size;
  static constexpr int kDirections = (n + m + kPacket - 1) / kPacket * kPacket;
  using Scalar = Dual<kDirections>;

  explicit AutoDiffModel(Dynamics dynamics) : dynamics_(std::move(dynamics)) {}

  const Dynamics& dynamics() const { return dynamics_; }
  int state_dim() const override { return n; }
  int input_dim() const override { return m; }

  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override {
    const Eigen::Matrix<double, n, 1> xs = x;
    const Eigen::Matrix<double, m, 1> us = u;
    x_next = dynamics_.template step<double>(xs, us);
  }

  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override {
    Eigen::Matrix<Scalar, n, 1> xd;
    Eigen::Matrix<Scalar, m, 1> ud;
    for (int i = 0; i < n; ++i) xd[i] = Scalar(x[i], kDirections, i);
    for (int j = 0; j < m; ++j) ud[j] = Scalar(u[j], kDirections, n + j);
    const Eigen::Matrix<Scalar, n, 1> y = dynamics_.template step<Scalar>(xd, ud);
    for (int i = 0; i < n; ++i) {
      x_next[i] = y[i].value();
      const auto& d = y[i].derivatives();
      // A dual that never met a seeded variable keeps an empty derivative vector.
      if (d.size() == 0) {
        A.row(i).setZero();
        B.row(i).setZero();
        continue;
      }
      A.row(i) = d.template head<n>().transpose();
      B.row(i) = d.template segment<m>(n).transpose();
    }
  }

 private:
  Dynamics dynamics_;
};

}  // namespace hygipo
