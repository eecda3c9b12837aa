#include "box_pass.hpp"

#include "hygipo/blas.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

namespace hygipo::qp_detail {

namespace {
/// Grows `m` to at least rows × cols (never shrinks, so steady state does not allocate).
void reserve(Matrix& m, Index rows, Index cols) {
  if (m.rows() < rows || m.cols() < cols) m.resize(std::max(rows, m.rows()), std::max(cols, m.cols()));
}
void reserve(Vector& v, Index n) {
  if (v.size() < n) v.resize(n);
}
/// Grows `m` to at least rows × cols keeping its entries (columns by doubling).
void reserve_keeping(Matrix& m, Index rows, Index cols) {
  if (m.rows() >= rows && m.cols() >= cols) return;
  m.conservativeResize(std::max(rows, m.rows()), std::max(cols, 2 * m.cols()));
}
/// FNV-1a over the signs σ_i ∈ {−1, 0, 1}: equal active sets give equal fingerprints; distinct
/// ones collide with probability ~2⁻⁶⁴ (a collision only ends the pass early, never changes a
/// returned KKT point).
std::uint64_t fingerprint(const std::vector<int>& active) {
  std::uint64_t h = 1469598103934665603ull;
  for (int s : active) {
    h ^= static_cast<std::uint64_t>(s + 1);
    h *= 1099511628211ull;
  }
  return h;
}
/// Armijo parameters of the projected search: sufficient-decrease fraction, step reduction
/// and the number of reductions before the iteration gives up.
constexpr double kArmijoFraction = 1e-4;
constexpr double kArmijoReduction = 0.5;
constexpr int kArmijoMaxReductions = 40;
/// Upper bound of the ε of the ε-active set, as a fraction of the narrowest box width.
constexpr double kActiveBandFraction = 1e-3;

/// y = argmin ½yᵀSy − bᵀy over y ≥ 0 (S: lower triangle), from max(y, 0): the multipliers of
/// the working rows E z ≤ e for the current bounds. Where all are positive it is S⁻¹b, the
/// rows as equalities.
bool row_multipliers(BoxPassWorkspace& w, const Eigen::Ref<const Matrix>& S,
                     const Eigen::Ref<const Vector>& b, Eigen::Ref<Vector> y,
                     double pivot_tol = 0) {
  const Index nw = S.rows();
  reserve(w.row_y, nw);
  auto start = w.row_y.head(nw);
  start = y.cwiseMax(0.0);
  if (!w.row_qp.solve(S, b, start, pivot_tol)) return false;
  y = start;
  return true;
}
}  // namespace

QpFailure projected_newton(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                           Vector& z, std::vector<int>& active, const QpSettings& settings,
                           PdasContext& ctx, int& iterations) {
  const Index n = H.rows();
  BoxPassWorkspace& w = ctx.ws;
  Vector &r = w.pn_r, &d = w.pn_d, &trial = w.pn_z, &hz = w.pn_hz, &dir = w.pn_dir;
  r.resize(n); d.resize(n); trial.resize(n); hz.resize(n); dir.resize(n);
  std::vector<char>& is_free = w.is_free;
  std::vector<Index>& free_sorted = w.free_sorted;
  is_free.resize(static_cast<size_t>(n));
  free_sorted.reserve(static_cast<size_t>(n));
  z = z.cwiseMax(lb).cwiseMin(ub);
  const double band_max = kActiveBandFraction * (ub - lb).minCoeff();
  const double tol = settings.dual_tol * std::max(1.0, g.lpNorm<Eigen::Infinity>());
  hz.noalias() = H * z;
  double f = 0.5 * z.dot(hz) + g.dot(z);
  for (int it = 0; it < settings.box_newton_max_iter; ++it) {
    ++iterations;
    r = hz + g;
    // ε_k = min(ε, |z − P(z − D⁻¹r)|∞) with D = diag H: the band shrinks near a solution.
    double measure = 0;
    for (Index i = 0; i < n; ++i) {
      const double projected = std::clamp(z[i] - r[i] / H(i, i), lb[i], ub[i]);
      measure = std::max(measure, std::abs(z[i] - projected));
    }
    const double band = std::min(band_max, measure);
    free_sorted.clear();
    for (Index i = 0; i < n; ++i) {
      const bool at_lower = z[i] <= lb[i] + band && r[i] > 0;
      const bool at_upper = z[i] >= ub[i] - band && r[i] < 0;
      is_free[i] = !(at_lower || at_upper);
      if (is_free[i]) free_sorted.push_back(i);
    }
    if (!ctx.chol.move_to(is_free, free_sorted)) return QpFailure::ReducedNotPositiveDefinite;
    const std::vector<Index>& F = ctx.chol.free();
    const auto nf = static_cast<Index>(F.size());
    // d_F = −H_FF⁻¹ r_F (Newton on the free variables), d_A = −r_A / H_AA (scaled gradient).
    for (Index i = 0; i < n; ++i) d[i] = -r[i] / H(i, i);
    auto rf = dir.head(nf);
    for (Index a = 0; a < nf; ++a) rf[a] = -r[F[a]];
    ctx.chol.solve_in_place(rf);
    double newton_decrease = 0;  // Σ_F −r_i d_i = r_Fᵀ H_FF⁻¹ r_F ≥ 0
    for (Index a = 0; a < nf; ++a) {
      d[F[a]] = rf[a];
      newton_decrease -= r[F[a]] * rf[a];
    }
    double alpha = 1;
    bool accepted = false;
    double f_trial = f;
    for (int red = 0; red <= kArmijoMaxReductions; ++red, alpha *= kArmijoReduction) {
      double bound_decrease = 0;  // Σ_A r_i (z_i − z_i(α))
      for (Index i = 0; i < n; ++i) {
        trial[i] = std::clamp(z[i] + alpha * d[i], lb[i], ub[i]);
        if (!is_free[i]) bound_decrease += r[i] * (z[i] - trial[i]);
      }
      hz.noalias() = H * trial;
      f_trial = 0.5 * trial.dot(hz) + g.dot(trial);
      if (!std::isfinite(f_trial)) return QpFailure::NonFiniteIterate;
      if (f - f_trial >= kArmijoFraction * (alpha * newton_decrease + bound_decrease)) {
        accepted = true;
        break;
      }
    }
    if (!accepted) {  // no decrease at any step length: z is optimal to roundoff
      hz.noalias() = H * z;
      break;
    }
    z = trial;
    f = f_trial;
    // Settled at a KKT point of the box problem (to dual_tol): zero gradient on the interior
    // variables, a gradient pointing outward at every bound.
    bool kkt = true;
    for (Index i = 0; i < n && kkt; ++i) {
      const double ri = hz[i] + g[i];
      if (z[i] <= lb[i]) kkt = ri >= -tol;
      else if (z[i] >= ub[i]) kkt = ri <= tol;
      else kkt = std::abs(ri) <= tol;
    }
    if (kkt) break;
  }
  if (!z.allFinite()) return QpFailure::NonFiniteIterate;
  active.resize(static_cast<size_t>(n));
  for (Index i = 0; i < n; ++i) active[i] = z[i] >= ub[i] ? 1 : z[i] <= lb[i] ? -1 : 0;
  return QpFailure::None;
}

QpFailure pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
               const Eigen::Ref<const Matrix>& E, const Eigen::Ref<const Vector>& e, Vector& z,
               Eigen::Ref<Vector> y, std::vector<int>& active,
               const QpSettings& settings, PdasContext& ctx, int& iterations) {
  const Index n = H.rows(), nw = E.rows();
  const double c = settings.pdas_dual_scale / std::max(H.diagonal().mean(), kDiagonalMeanFloor);
  // y holds one multiplier per row of E (the caller keeps the sizes equal).
  // μ_i = −(Hz + g + Eᵀy)_i, the multiplier of a fixed variable's bound, given (Hz)_i.
  const auto bound_multiplier_given = [&](Index i, double hz_i) {
    double v = hz_i + g[i];
    if (nw > 0) v += E.col(i).dot(y);
    return -v;
  };
  // The same with (Hz)_i = H_i·z (H symmetric: row i is column i, so this costs n + |W|
  // multiply-adds instead of a product with all of H).
  const auto bound_multiplier = [&](Index i) {
    return bound_multiplier_given(i, H.col(i).dot(z));
  };
  Vector& mu = ctx.ws.mu;
  mu.setZero(n);
  for (Index i = 0; i < n; ++i)
    if (active[i] != 0) mu[i] = bound_multiplier(i);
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
  const double pivot_tol = settings.box_pass_pivot_tol;
  auto singular = [pivot_tol](const auto& llt) {
    if (llt.info() != Eigen::Success) return true;
    const auto d = llt.matrixLLT().diagonal();
    return d.minCoeff() <= pivot_tol * d.maxCoeff();
  };
  // A range-space Gram matrix (lower triangle) factored in place by LAPACK; false when it is
  // singular by box_pass_pivot_tol. λ = S⁻¹ rhs then takes the two triangular solves.
  auto factor_gram = [pivot_tol](Eigen::Ref<Matrix> S) {
    if (!cholesky_lower_in_place(S.data(), S.rows(), S.outerStride(), 1)) return false;
    const auto d = S.diagonal();
    return d.size() == 0 || d.minCoeff() > pivot_tol * d.maxCoeff();
  };
  auto solve_gram = [](const Eigen::Ref<const Matrix>& S, Eigen::Ref<Vector> x) {
    S.triangularView<Eigen::Lower>().solveInPlace(x);
    S.triangularView<Eigen::Lower>().transpose().solveInPlace(x);
  };
  std::vector<std::uint64_t>& seen = ctx.ws.seen;
  seen.clear();
  if (seen.capacity() < static_cast<size_t>(settings.pdas_max_iter))
    seen.reserve(static_cast<size_t>(settings.pdas_max_iter));
  // Projected Newton runs at most once per call, and only when box_newton_after < pdas_max_iter.
  bool globalized = settings.box_newton_after >= settings.pdas_max_iter;
  // Without rows, PDAS gets box_newton_after iterations before projected Newton takes over
  // once; then (and with rows from the start) up to pdas_max_iter in all.
  int pdas_left = nw > 0 ? settings.pdas_max_iter
                         : std::min(settings.box_newton_after, settings.pdas_max_iter);
  int pdas_used = 0;
  bool hz_fixed_current = false;  // ws.hz_fixed = H_·A z_A for z_A = ws.hz_fixed_at
  for (int it = 0;; ++it) {
    bool globalize = false;
    if (pdas_left == 0) {
      if (nw > 0 || globalized) return QpFailure::BoxPassNoConvergence;
      globalize = true;
    } else {
      ++iterations;
      for (Index i = 0; i < n; ++i) {
        const double trial = z[i] + c * mu[i];
        next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
      }
      if (it > 0 && next == active) return QpFailure::None;
      // An active set tried before (other than the last one, which means convergence) starts
      // a cycle: PDAS would repeat it forever.
      if (std::find(seen.begin(), seen.end(), fingerprint(next)) != seen.end()) {
        if (nw > 0 || globalized) return QpFailure::BoxPassCycle;
        globalize = true;
      }
    }
    if (globalize) {
      globalized = true;
      const QpFailure globalization =
          projected_newton(H, g, lb, ub, z, next, settings, ctx, iterations);
      if (globalization != QpFailure::None) return globalization;
      seen.clear();
      pdas_left = std::max(settings.pdas_max_iter - pdas_used, 1);
    }
    --pdas_left;
    ++pdas_used;
    seen.push_back(fingerprint(next));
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
    // The Gram product and the unit solves that H⁻¹ would replace by a gather.
    const double gram_flops = static_cast<double>(n) * m * m / 2 +
                              static_cast<double>(ctx.units.missing(fixed_idx)) *
                                  static_cast<double>(n * n);
    const double cost_range = m * m * m / 3 + gram_flops;
    const double cost_range_inverse = m * m * m / 3 + static_cast<double>(n) * m;
    const auto f = static_cast<double>(nf);
    const double cost_null =
        ctx.chol.move_flops(is_free, free_sorted) + f * f * (2 + 2 * static_cast<double>(nw));
    // Rent or buy H⁻¹: each step without it is charged what it costs beyond the step with it.
    if (!ctx.inverse.ready()) {
      const double now = std::min(cost_range, cost_null);
      if (cost_range_inverse < now &&
          ctx.inverse.charge(now - cost_range_inverse, settings.inverse_after))
        ctx.inverse.form();  // on failure (singular factor) the products below are used
    }
    if ((ctx.inverse.ready() ? cost_range_inverse : cost_range) < cost_null) {
      // λ = S⁻¹(N z_u − b) with S = N H⁻¹ Nᵀ, then z = z_u − H⁻¹Nᵀλ.
      const Index nm = na + nw;
      reserve(w.S, nm, nm);
      reserve(w.rhs, nm);
      reserve(w.lambda, nm);
      reserve(w.shift, n);
      auto S = w.S.topLeftCorner(nm, nm);
      auto shift = w.shift.head(n);
      const bool through_inverse = ctx.inverse.ready();
      if (through_inverse) {  // S gathered from H⁻¹ (lower triangle)
        ctx.used_inverse = true;
        const Matrix& Hi = ctx.inverse.matrix();
        if (nw > w.hiet_cols) {  // the rows that joined since the columns were computed
          const Index c0 = w.hiet_cols;
          reserve_keeping(w.HiEt, n, nw);
          w.HiEt.block(0, c0, n, nw - c0).noalias() = Hi * E.middleRows(c0, nw - c0).transpose();
          w.hiet_cols = nw;
        }
        for (Index b = 0; b < na; ++b) {
          const double* column = Hi.data() + fixed_idx[b] * Hi.outerStride();
          for (Index a = b; a < na; ++a) S(a, b) = column[fixed_idx[a]];
          for (Index r = 0; r < nw; ++r) S(na + r, b) = w.HiEt(fixed_idx[b], r);
        }
        if (nw > 0) S.bottomRightCorner(nw, nw).noalias() = E * w.HiEt.topLeftCorner(n, nw);
      } else {  // S = VᵀV with V = L⁻¹Nᵀ
        ctx.units.ensure(fixed_idx);
        if (nw > w.ve_cols) {
          const Index c0 = w.ve_cols;
          reserve_keeping(w.Ve, n, nw);
          auto Ve = w.Ve.block(0, c0, n, nw - c0);
          Ve = E.middleRows(c0, nw - c0).transpose();
          ctx.L_full.triangularView<Eigen::Lower>().solveInPlace(Ve);
          w.ve_cols = nw;
        }
        reserve(w.V, n, nm);
        auto V = w.V.topLeftCorner(n, nm);
        for (Index a = 0; a < na; ++a) V.col(a) = ctx.units.col(fixed_idx[a]);
        if (nw > 0) V.rightCols(nw) = w.Ve.topLeftCorner(n, nw);
        S.setZero();
        syrk_lower_add(V.data(), n, nm, V.outerStride(), 1.0, S.data(), S.outerStride(),
                       ctx.threads);
      }
      if (!factor_gram(S)) return QpFailure::DependentConstraints;
      auto rhs = w.rhs.head(nm);
      for (Index a = 0; a < na; ++a)
        rhs[a] = ctx.z_unconstrained[fixed_idx[a]] - z_fixed[fixed_idx[a]];
      if (nw > 0) {
        rhs.tail(nw).noalias() = E * ctx.z_unconstrained;
        rhs.tail(nw) -= e;
      }
      auto lambda = w.lambda.head(nm);
      lambda = rhs;
      if (nw == 0) {
        solve_gram(S, lambda);
      } else {
        // S = [L_A 0; Y L_W][L_A 0; Y L_W]ᵀ: with u = L⁻¹rhs the rows' Schur complement is
        // L_W L_Wᵀ with right-hand side L_W u_W; then λ_A = L_A⁻ᵀ(u_A − Yᵀy).
        S.triangularView<Eigen::Lower>().solveInPlace(lambda);
        const auto Lw = S.bottomRightCorner(nw, nw);  // lower triangle
        reserve(w.row_rhs, nw);
        reserve(w.row_schur, nw, nw);
        auto b = w.row_rhs.head(nw);
        b.noalias() = Lw.triangularView<Eigen::Lower>() * lambda.tail(nw);
        auto Sw = w.row_schur.topLeftCorner(nw, nw);
        for (Index i = 0; i < nw; ++i)
          for (Index j = 0; j <= i; ++j) Sw(i, j) = Lw.row(i).head(j + 1).dot(Lw.row(j).head(j + 1));
        auto yw = lambda.tail(nw);
        yw = y;
        if (!row_multipliers(w, Sw, b, yw)) return QpFailure::DependentConstraints;
        if (na > 0) {
          auto ua = lambda.head(na);
          ua.noalias() -= S.bottomLeftCorner(nw, na).transpose() * yw;
          S.topLeftCorner(na, na).triangularView<Eigen::Lower>().transpose().solveInPlace(ua);
        }
      }
      if (through_inverse) {
        const Matrix& Hi = ctx.inverse.matrix();
        if (nw > 0) shift.noalias() = w.HiEt.topLeftCorner(n, nw) * lambda.tail(nw);
        else shift.setZero();
        for (Index a = 0; a < na; ++a) shift += lambda[a] * Hi.col(fixed_idx[a]);
      } else {
        shift.noalias() = w.V.topLeftCorner(n, nm) * lambda;
        ctx.L_full.transpose().triangularView<Eigen::Upper>().solveInPlace(shift);
      }
      z = ctx.z_unconstrained - shift;
      for (Index i : fixed_idx) z[i] = z_fixed[i];  // exact bounds (roundoff of the solve)
      y = lambda.tail(nw);
      if (!z.allFinite() || !y.allFinite()) return QpFailure::NonFiniteIterate;
      mu.setZero();
      for (Index a = 0; a < na; ++a) mu[fixed_idx[a]] = lambda[a];
      hz_fixed_current = false;  // z_fixed changes without hz_fixed following
      continue;
    }
    if (!ctx.chol.move_to(is_free, free_sorted)) return QpFailure::ReducedNotPositiveDefinite;
    const std::vector<Index>& F = ctx.chol.free();
    if (nf > 0) {
      // H_·A z_A over the fixed columns (z_fixed is 0 on F), kept up to date within the call
      // with the columns whose z_fixed changed (a bound that joined, left or switched side):
      // one column per change instead of all |A| (for large n, H is read from memory).
      Vector& hz_fixed = ctx.ws.hz_fixed;
      Vector& hz_fixed_at = ctx.ws.hz_fixed_at;
      if (!hz_fixed_current) {
        hz_fixed.setZero(n);
        for (Index b : fixed_idx) hz_fixed += z_fixed[b] * H.col(b);
      } else {
        for (Index i = 0; i < n; ++i) {
          const double change = z_fixed[i] - hz_fixed_at[i];
          if (change != 0) hz_fixed += change * H.col(i);
        }
      }
      hz_fixed_at = z_fixed;
      hz_fixed_current = true;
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
        reserve(w.row_schur, nw, nw);
        auto Sw = w.row_schur.topLeftCorner(nw, nw);
        Sw = S;
        // Factored only to test for dependent rows (the range space tests its Gram factor).
        // Dependent working rows (more of them than free variables, or nearly parallel on F)
        // are not yet a failure: the multipliers' QP needs only its rows with y > 0 to be
        // independent, tested pivot by pivot.
        Eigen::LLT<Eigen::Ref<Matrix>> schur(S);
        const double multiplier_pivot_tol = singular(schur) ? pivot_tol : 0.0;
        auto r2 = w.r2.head(nw);
        r2 = e;
        r2.noalias() -= E * z_fixed;
        auto schur_rhs = w.schur_rhs.head(nw);
        schur_rhs.noalias() = Ef * zf;
        schur_rhs -= r2;
        if (!row_multipliers(w, Sw, schur_rhs, y, multiplier_pivot_tol))
          return QpFailure::DependentConstraints;
        zf.noalias() -= Z * y;
      }
      for (Index a = 0; a < nf; ++a) z[F[a]] = zf[a];
    }
    if (!z.allFinite() || !y.allFinite()) return QpFailure::NonFiniteIterate;
    mu.setZero();
    if (nf > 0) {
      // (Hz)_i = (H_·A z_A)_i + (H_·F z_F)_i: the second from the |F| free columns.
      Vector& hz_free = ctx.ws.hz_free;
      hz_free.setZero(n);
      for (Index a : free_sorted) hz_free += z[a] * H.col(a);
      for (Index i : fixed_idx)
        mu[i] = bound_multiplier_given(i, ctx.ws.hz_fixed[i] + hz_free[i]);
    } else {
      for (Index i : fixed_idx) mu[i] = bound_multiplier(i);
    }
  }
  return QpFailure::BoxPassNoConvergence;
}

}  // namespace hygipo::qp_detail
