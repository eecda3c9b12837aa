// Central finite differences, the independent truth for every derivative the library computes.
#pragma once

#include "hygipo/types.hpp"

namespace hygipo::test_support {

/// Jacobian of f at x by central differences: column j = (f(x + h e_j) − f(x − h e_j)) / 2h.
/// `f(const Vector& in, Vector& out)` writes an `out_dim`-vector.
template <class F>
Matrix central_difference(F&& f, const Vector& x, Index out_dim, double h = 1e-6) {
  Matrix J(out_dim, x.size());
  Vector plus(out_dim), minus(out_dim), a = x;
  for (Index j = 0; j < x.size(); ++j) {
    a[j] = x[j] + h;
    f(a, plus);
    a[j] = x[j] - h;
    f(a, minus);
    a[j] = x[j];
    J.col(j) = (plus - minus) / (2 * h);
  }
  return J;
}

}  // namespace hygipo::test_support
