// A small QP over the nonnegative orthant (internal): the sign-constrained multipliers of the
// low-rank form's Newton model (core/src/qp_low_rank.cpp).
#pragma once

#include <vector>

#include "hygipo/qp.hpp"

namespace hygipo::qp_detail {

/// min ½ yᵀQy − cᵀy over y ≥ 0 for a small positive definite Q, by a primal active-set method
/// (Lawson and Hanson's NNLS, for a QP). From a feasible y it minimizes over the free
/// variables; a free variable that would turn negative stops the step at 0 and is fixed there
/// (ratio test), and at a minimiser over the free variables the fixed variable whose gradient
/// −(Qy − c)_r points in most is freed. The objective decreases at every step, so no set of
/// free variables repeats and the method ends at the KKT point in finitely many steps.
class NonnegativeQp {
 public:
  /// Sizes the buffers for up to `capacity` variables; solve() then allocates nothing.
  void reserve(Index capacity);

  /// Q is read from its lower triangle; y holds a feasible start (y ≥ 0) and returns the
  /// minimiser. Returns false when Q restricted to the free variables is not numerically
  /// positive definite (y is then feasible, with an objective no larger than at the start).
  /// After `max_steps` steps y is returned as it is (feasible, objective decreased).
  /// `pivot_tol` > 0: a pivot of Q_FF's factorization ≤ pivot_tol·Q_jj also counts as not
  /// positive definite (for a Q that may be singular, where a free variable dependent on the
  /// others would otherwise get a pivot of roundoff size).
  bool solve(const Eigen::Ref<const Matrix>& Q, const Eigen::Ref<const Vector>& c,
             Eigen::Ref<Vector> y, double pivot_tol = 0);

  /// Steps (subspace solves) taken by the last solve().
  int steps() const { return steps_; }

 private:
  Matrix factor_;  ///< Cholesky factor of Q restricted to the free variables
  Vector y_hat_, solve_;
  std::vector<char> is_free_;
  std::vector<Index> free_;
  int steps_ = 0;
};

}  // namespace hygipo::qp_detail
