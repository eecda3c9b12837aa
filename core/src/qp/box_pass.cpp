#include "box_pass.hpp"

#include <Eigen/Cholesky>
#include <algorithm>

namespace hygipo::qp_detail {

namespace {
/// Grows `m` to at least rows × cols (never shrinks, so steady state does not allocate).
void reserve(Matrix& m, Index rows, Index cols) {
  if (m.rows() < rows || m.cols() < cols) m.resize(std::max(rows, m.rows()), std::max(cols, m.cols()));
}
void reserve(Vector& v, Index n) {
  if (v.size() < n) v.resize(n);
}
}  // namespace

QpFailure pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
               const Eigen::Ref<const Matrix>& E, const Eigen::Ref<const Vector>& e, Vector& z,
               Eigen::Ref<Vector> y, std::vector<int>& active,
               const QpSettings& settings, PdasContext& ctx, int& iterations) {
  const Index n = H.rows(), nw = E.rows();
  const double c = settings.pdas_dual_scale / std::max(H.diagonal().mean(), kDiagonalMeanFloor);
  // y holds one multiplier per row of E (the caller keeps the sizes equal).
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
  BoxPassWorkspace& w = ctx.ws;
  bool ve_ready = false;  // L⁻¹Eᵀ is computed on first use
  const double pivot_tol = settings.box_pass_pivot_tol;
  auto singular = [pivot_tol](const auto& llt) {
    if (llt.info() != Eigen::Success) return true;
    const auto d = llt.matrixLLT().diagonal();
    return d.minCoeff() <= pivot_tol * d.maxCoeff();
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
      if (nw > 0 && !ve_ready) {
        w.Ve.resize(n, nw);  // same size from call to call: no allocation after the first
        w.Ve = E.transpose();
        ctx.L_full.triangularView<Eigen::Lower>().solveInPlace(w.Ve);
        ve_ready = true;
      }
      const Index nm = na + nw;
      reserve(w.V, n, nm);
      reserve(w.S, nm, nm);
      reserve(w.rhs, nm);
      reserve(w.lambda, nm);
      reserve(w.shift, n);
      auto V = w.V.topLeftCorner(n, nm);
      for (Index a = 0; a < na; ++a) V.col(a) = ctx.units.col(fixed_idx[a]);
      if (nw > 0) V.rightCols(nw) = w.Ve;
      auto S = w.S.topLeftCorner(nm, nm);
      S.setZero();
      S.selfadjointView<Eigen::Lower>().rankUpdate(V.transpose());
      Eigen::LLT<Eigen::Ref<Matrix>> llt(S);  // factors S in place
      if (singular(llt)) return QpFailure::DependentConstraints;
      auto rhs = w.rhs.head(nm);
      for (Index a = 0; a < na; ++a)
        rhs[a] = ctx.z_unconstrained[fixed_idx[a]] - z_fixed[fixed_idx[a]];
      if (nw > 0) rhs.tail(nw) = E * ctx.z_unconstrained - e;
      auto lambda = w.lambda.head(nm);
      lambda = llt.solve(rhs);
      auto shift = w.shift.head(n);
      shift.noalias() = V * lambda;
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
        reserve(w.Z, nf, nw);
        reserve(w.Ef, nw, nf);
        reserve(w.S, nw, nw);
        reserve(w.r2, nw);
        reserve(w.schur_rhs, nw);
        auto Z = w.Z.topLeftCorner(nf, nw);
        for (Index a = 0; a < nf; ++a) Z.row(a) = E.col(F[a]).transpose();
        auto Ef = w.Ef.topLeftCorner(nw, nf);
        Ef = Z.transpose();
        ctx.chol.lower().solveInPlace(Z);
        auto S = w.S.topLeftCorner(nw, nw);
        S.noalias() = Z.transpose() * Z;
        ctx.chol.upper().solveInPlace(Z);
        Eigen::LLT<Eigen::Ref<Matrix>> schur(S);  // factors S in place
        if (singular(schur)) return QpFailure::DependentConstraints;
        auto r2 = w.r2.head(nw);
        r2 = e;
        r2.noalias() -= E * z_fixed;
        auto schur_rhs = w.schur_rhs.head(nw);
        schur_rhs.noalias() = Ef * zf;
        schur_rhs -= r2;
        y = schur.solve(schur_rhs);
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
