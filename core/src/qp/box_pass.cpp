#include "box_pass.hpp"

#include <Eigen/Cholesky>
#include <algorithm>

namespace hygipo::qp_detail {

QpFailure pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
               const Matrix& E, const Vector& e, Vector& z, Vector& y, std::vector<int>& active,
               const QpSettings& settings, PdasContext& ctx, int& iterations) {
  const Index n = H.rows(), nw = E.rows();
  const double c = settings.pdas_dual_scale / std::max(H.diagonal().mean(), kDiagonalMeanFloor);
  if (y.size() != nw) y = Vector::Zero(nw);
  // μ = −(Hz + g), with Hz formed in place.
  Vector& mu = ctx.ws.mu;
  mu.noalias() = H * z;
  mu = -(mu + g);
  if (nw > 0) mu.noalias() -= E.transpose() * y;
  for (Index i = 0; i < n; ++i)
    if (active[i] == 0) mu[i] = 0;
  std::vector<int>& next = ctx.ws.next;
  std::vector<char>& is_free = ctx.ws.is_free;
  std::vector<Index>& free_sorted = ctx.ws.free_sorted;
  std::vector<Index>& fixed_idx = ctx.ws.fixed_idx;
  next.resize(static_cast<size_t>(n));
  is_free.resize(static_cast<size_t>(n));
  free_sorted.reserve(static_cast<size_t>(n));
  fixed_idx.reserve(static_cast<size_t>(n));
  Vector& z_fixed = ctx.ws.z_fixed;
  Matrix Ve;  // L⁻¹Eᵀ, computed on first use
  const double pivot_tol = settings.box_pass_pivot_tol;
  auto singular = [pivot_tol](const Eigen::LLT<Matrix>& llt) {
    const Vector d = llt.matrixLLT().diagonal();
    return llt.info() != Eigen::Success || d.minCoeff() <= pivot_tol * d.maxCoeff();
  };
  for (int it = 0; it < settings.pdas_max_iter; ++it) {
    ++iterations;
    for (Index i = 0; i < n; ++i) {
      const double trial = z[i] + c * mu[i];
      next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
    }
    if (it > 0 && next == active) return QpFailure::None;
    active = next;
    free_sorted.clear();
    fixed_idx.clear();
    z_fixed.setZero(n);
    for (Index i = 0; i < n; ++i) {
      is_free[i] = active[i] == 0;
      if (active[i] == 0) {
        free_sorted.push_back(i);
      } else {
        z[i] = z_fixed[i] = active[i] > 0 ? ub[i] : lb[i];
        fixed_idx.push_back(i);
      }
    }
    const auto nf = static_cast<Index>(free_sorted.size());
    const auto na = static_cast<Index>(fixed_idx.size());
    if (nf == 0 && nw > 0) return QpFailure::RowsWithoutFreeVariables;
    // Flop estimates of the two ways (the factor update counts as a refactorization when
    // many indices change).
    const auto m = static_cast<double>(na + nw);
    const double cost_range = static_cast<double>(n) * m * m / 2 + m * m * m / 3 +
                              static_cast<double>(ctx.units.missing(fixed_idx)) *
                                  static_cast<double>(n * n);
    const double cost_null =
        static_cast<double>(nf) * static_cast<double>(nf) * static_cast<double>(nf) / 3;
    if (cost_range < cost_null) {
      ctx.units.ensure(fixed_idx);
      if (nw > 0 && Ve.cols() != nw) {
        Ve = E.transpose();
        ctx.L_full.triangularView<Eigen::Lower>().solveInPlace(Ve);
      }
      Matrix V(n, na + nw);
      for (Index a = 0; a < na; ++a) V.col(a) = ctx.units.col(fixed_idx[a]);
      if (nw > 0) V.rightCols(nw) = Ve;
      Matrix S = Matrix::Zero(na + nw, na + nw);
      S.selfadjointView<Eigen::Lower>().rankUpdate(V.transpose());
      Eigen::LLT<Matrix> llt(S);
      if (singular(llt)) return QpFailure::DependentConstraints;
      Vector rhs(na + nw);
      for (Index a = 0; a < na; ++a)
        rhs[a] = ctx.z_unconstrained[fixed_idx[a]] - z_fixed[fixed_idx[a]];
      if (nw > 0) rhs.tail(nw) = E * ctx.z_unconstrained - e;
      const Vector lambda = llt.solve(rhs);
      Vector shift = V * lambda;
      ctx.L_full.transpose().triangularView<Eigen::Upper>().solveInPlace(shift);
      z = ctx.z_unconstrained - shift;
      for (Index i : fixed_idx) z[i] = z_fixed[i];  // exact bounds (roundoff of the solve)
      y = lambda.tail(nw);
      if (!z.allFinite() || !y.allFinite()) return QpFailure::NonFiniteIterate;
      mu.setZero();
      for (Index a = 0; a < na; ++a) mu[fixed_idx[a]] = lambda[a];
      continue;
    }
    if (!ctx.chol.move_to(is_free, free_sorted)) return QpFailure::ReducedNotPositiveDefinite;
    const std::vector<Index>& F = ctx.chol.free();
    if (nf > 0) {
      Vector& hz_fixed = ctx.ws.hz_fixed;
      hz_fixed.noalias() = H * z_fixed;  // H_·A z_A
      if (ctx.ws.z_free.size() != n) ctx.ws.z_free.resize(n);
      auto zf = ctx.ws.z_free.head(nf);
      for (Index a = 0; a < nf; ++a) zf[a] = -g[F[a]] - hz_fixed[F[a]];
      ctx.chol.solve_in_place(zf);
      if (nw > 0) {
        // Z = H_FF⁻¹E_Fᵀ, S = E_F Z, y = S⁻¹(E_F H_FF⁻¹ r1 − r2), z_F = H_FF⁻¹r1 − Z y.
        Matrix Z(nf, nw);
        for (Index a = 0; a < nf; ++a) Z.row(a) = E.col(F[a]).transpose();
        const Matrix Ef = Z.transpose();
        ctx.chol.lower().solveInPlace(Z);
        const Matrix S = Z.transpose() * Z;
        ctx.chol.upper().solveInPlace(Z);
        Eigen::LLT<Matrix> schur(S);
        if (singular(schur)) return QpFailure::DependentConstraints;
        const Vector r2 = e - E * z_fixed;
        y = schur.solve(Ef * zf - r2);
        zf.noalias() -= Z * y;
      }
      for (Index a = 0; a < nf; ++a) z[F[a]] = zf[a];
    }
    if (!z.allFinite() || !y.allFinite()) return QpFailure::NonFiniteIterate;
    mu.noalias() = H * z;
    mu = -(mu + g);
    if (nw > 0) mu.noalias() -= E.transpose() * y;
    for (Index i : F) mu[i] = 0;
  }
  return QpFailure::BoxPassNoConvergence;
}

}  // namespace hygipo::qp_detail
