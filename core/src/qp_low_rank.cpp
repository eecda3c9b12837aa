// The low-rank QP form: semismooth Newton on the dual in the cost rows' space, rows by a working
// set (hygipo/qp_low_rank.hpp; docs/algorithm.md, "Low-rank form").
#include "hygipo/qp_low_rank.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "hygipo/blas.hpp"
#include "parallel.hpp"
#include "qp/nonnegative_qp.hpp"
#include "qp/row_candidates.hpp"

namespace hygipo {

using qp_detail::Constraint;
using qp_detail::passes_other_bound;
using qp_detail::NonnegativeQp;
using qp_detail::RowCandidates;
using qp_detail::kRowsPerRound;

namespace {
/// Columns of A gathered per dsyrk when A_F D_F⁻¹ A_Fᵀ is updated (bounds the gather buffer).
constexpr Index kGatherColumns = 256;
/// Columns of A per task of the parallel product Aᵀv (fixed, for thread-count independence).
constexpr Index kProductChunk = 2048;
/// A refresh (Impl::refresh) takes each column chunk this many bytes of A at a time, so that
/// the columns read for Aᵀν are still in cache (L2) for their part of Az.
constexpr Index kRefreshBytes = Index{512} << 10;
/// Armijo sufficient-increase fraction and the number of step halvings tried.
constexpr double kArmijoFraction = 1e-4;
constexpr int kMaxHalvings = 50;
/// s = −(g + Aᵀν + C_Wᵀκ) and Az are recomputed from scratch this often (else updated).
constexpr int kRefreshIterations = 10;
/// Relative roundoff of φ's evaluation (a sum over the n coordinates and the m rows).
constexpr double kPhiRoundoff = 1e-13;
/// The κ block of the Newton matrix, C_W,F D_F⁻¹ C_W,Fᵀ, is singular when a working row has no
/// free variable; it is shifted by this fraction of max(1, its largest diagonal entry).
constexpr double kRowBlockShift = 1e-10;
/// Working rows are met to this fraction of row_violation_tol (the δ shift of the κ block
/// makes the last digits converge only linearly).
constexpr double kRowAccuracy = 1e-2;

}  // namespace

/// A working row: the side (sign) of row c that was violated and its bound t; its multiplier
/// κ_r (Impl::kappa) is sign-constrained, σκ_r ≥ 0, so the row is active only while κ_r ≠ 0.
struct WorkingRow {
  Constraint c;
  double target;
};

struct LowRankQpSolver::Impl {
  const Matrix* A = nullptr;
  const Vector* d = nullptr;
  const Vector* g = nullptr;
  bool finite = false, positive = false;
  int threads = 1;
  Index m = 0, n = 0;
  // Dual iterate (kept across solves of one setup: the warm start).
  Vector nu;
  std::vector<WorkingRow> working;
  Vector kappa;  ///< κ of the working rows in its head(|W|) (capacity grows)
  RowMatrix Cw;  ///< the working rows, |W| × n (capacity grows)
  // A_F D_F⁻¹ A_Fᵀ (lower triangle) for the free mask `gram_free`: in float32 (`gram_single`,
  // twice the double rate), or in double (`gram`) with low_rank_newton_precision "double" or
  // once a float32 Newton matrix was not positive definite since the last setup(). Only the
  // Newton matrix K is built from it, not φ or its gradient: K is the SPD metric of each ascent
  // step, so its precision changes the path, never the stopping test on the exact ∇φ
  // (docs/algorithm.md).
  Eigen::MatrixXf gram_single, K_single;  ///< K_single: the ν block of K in float32
  Matrix gram;
  bool single_gram = true;
  bool single_failed = false;  ///< a float32 Newton matrix was not positive definite
  std::vector<char> gram_free, is_free;
  bool gram_valid = false;
  Index gram_updates = 0;  ///< columns added/removed since the last rebuild
  Matrix gather;
  Eigen::MatrixXf gather_single;
  Matrix partial_products;  ///< m × (column chunks): the chunks' parts of Av
  std::vector<double> chunk_box_parts;  ///< refresh(): the chunks' parts of φ's box part
  // Newton iteration buffers.
  Vector s, z, dir_s, Az, grad, step, s_trial, z_trial, inv_d;
  Matrix K_store, CwT_store, A_CwT_store;  ///< capacity buffers; the used parts are blocks
  // Free-space Newton solves (|F| ≤ m/2): U = A_F D_F^{-1/2}, M = I + UᵀU, V, M⁻¹Vᵀ.
  Matrix U_store, M_store, V_store, W_store;
  Vector f_buf, f_buf2;
  Vector nu_trial, kappa_trial, kappa_delta, z_prev;
  std::vector<Index> added, removed, all_free;
  Index row_capacity = 0, buffers_m = -1;  ///< what reserve_rows sized the buffers for
  double trial_box_part = 0;
  bool carried = false;  ///< s_trial, z_trial hold the accepted point of the last iteration
  /// s, z and Az hold the exact values at (ν, κ) where the last maximize() converged.
  bool converged_state = false;
  std::vector<Index> moved, free_idx;
  RowCandidates candidates;
  // The κ step: the Newton model's maximiser over σκ ≥ 0, a |W|-variable QP in y = σ(κ + Δκ).
  NonnegativeQp sign_qp;
  Matrix kappa_schur, kappa_qp;  ///< S = L_S L_Sᵀ of the κ block, and diag(σ) S diag(σ)
  Vector kappa_rhs, qp_c, qp_y;

  Index w() const { return static_cast<Index>(working.size()); }
  auto kap() { return kappa.head(w()); }
  auto kap() const { return kappa.head(w()); }

  /// Grows the buffers whose size follows the working rows to hold `rows` of them (doubling,
  /// so a steady state allocates nothing).
  void reserve_rows(Index rows) {
    if (buffers_m == m && row_capacity >= rows) return;
    const Index cap = std::max<Index>(buffers_m == m ? 2 * row_capacity : 0, std::max<Index>(rows, 8));
    kappa.conservativeResize(cap);
    kappa_trial.resize(cap);
    kappa_delta.resize(cap);
    grad.resize(m + cap);
    step.resize(m + cap);
    K_store.resize(m + cap, m + cap);
    A_CwT_store.resize(m, cap);
    const Index f_cap = m / 2 + 1;
    if (buffers_m != m) {
      U_store.resize(m, f_cap);
      M_store.resize(f_cap, f_cap);
      f_buf.resize(f_cap);
      f_buf2.resize(f_cap);
    }
    V_store.resize(cap, f_cap);
    kappa_schur.resize(cap, cap);
    kappa_qp.resize(cap, cap);
    kappa_rhs.resize(cap);
    qp_c.resize(cap);
    qp_y.resize(cap);
    sign_qp.reserve(cap);
    W_store.resize(f_cap, cap);
    if (buffers_m != m) {
      gather.resize(kGatherColumns, m);
      gather_single.resize(kGatherColumns, m);
    }
    row_capacity = cap;
    buffers_m = m;
  }

  /// z(ν, κ) = clip(s ⊘ d) with s = −(g + Aᵀν + C_Wᵀκ); returns φ's box part Σ ½dz² − sz.
  double inner(const Vector& s_in, const Vector& lb, const Vector& ub, Vector& z_out) const {
    const Vector& dv = *d;
    double value = 0;
    for (Index i = 0; i < n; ++i) {
      const double zi = std::clamp(s_in[i] / dv[i], lb[i], ub[i]);
      z_out[i] = zi;
      value += 0.5 * dv[i] * zi * zi - s_in[i] * zi;
    }
    return value;
  }

  /// out = −Aᵀv, in fixed column chunks spread over the threads (each entry is one chunk's
  /// dot product, so the result does not depend on the thread count).
  void minus_transposed_product(const Eigen::Ref<const Vector>& v, Vector& out) const {
    const Index chunks = (n + kProductChunk - 1) / kProductChunk;
    detail::parallel_for(threads, static_cast<int>(chunks), [&](int c) {
      const Index j0 = c * kProductChunk, len = std::min(kProductChunk, n - j0);
      // (Negated afterwards: −(Aᵀv) as one expression would go through a temporary.)
      out.segment(j0, len).noalias() = A->middleCols(j0, len).transpose() * v;
      out.segment(j0, len) = -out.segment(j0, len);
    });
  }

  /// out = Av: each fixed column chunk's product A_chunk v_chunk (a contiguous pass over its
  /// columns) on the threads, the partial sums then added in chunk order (the same result for
  /// every thread count). Row chunks of the column-major A read it with a stride of m and ran
  /// about 4× slower per call than Aᵀv.
  void product(const Vector& v, Vector& out) {
    const Index chunks = partial_products.cols();
    detail::parallel_for(threads, static_cast<int>(chunks), [&](int c) {
      const Index j0 = c * kProductChunk, len = std::min(kProductChunk, n - j0);
      partial_products.col(c).noalias() = A->middleCols(j0, len) * v.segment(j0, len);
    });
    out = partial_products.col(0);
    for (Index c = 1; c < chunks; ++c) out += partial_products.col(c);
  }

  /// s = −(g + Aᵀν + C_Wᵀκ), z = clip(s ⊘ d, lb, ub) and Az from scratch, in one pass over A:
  /// each fixed column chunk (on the threads) is taken a few columns at a time, whose entries of
  /// s and z are formed and whose part of Az is added while they are in cache. Returns φ's box
  /// part, summed per chunk and then over the chunks in order (the same for every thread count).
  double refresh(const Vector& lb, const Vector& ub) {
    const Index chunks = partial_products.cols();
    const Index column_bytes = static_cast<Index>(sizeof(double)) * std::max<Index>(m, 1);
    const Index step_columns =
        std::clamp<Index>(kRefreshBytes / column_bytes / 8 * 8, 8, kProductChunk);
    const Vector& dv = *d;
    detail::parallel_for(threads, static_cast<int>(chunks), [&](int c) {
      const Index j0 = c * kProductChunk, end = std::min(j0 + kProductChunk, n);
      auto part = partial_products.col(c);
      part.setZero();
      double box = 0;
      for (Index b0 = j0; b0 < end; b0 += step_columns) {
        const Index len = std::min(step_columns, end - b0);
        const auto columns = A->middleCols(b0, len);
        auto sb = s.segment(b0, len);
        sb.noalias() = columns.transpose() * nu;
        sb = -sb - g->segment(b0, len);
        if (w() > 0) sb.noalias() -= Cw.topRows(w()).middleCols(b0, len).transpose() * kap();
        for (Index i = b0; i < b0 + len; ++i) {
          const double zi = std::clamp(s[i] / dv[i], lb[i], ub[i]);
          z[i] = zi;
          box += 0.5 * dv[i] * zi * zi - s[i] * zi;
        }
        part.noalias() += columns * z.segment(b0, len);
      }
      chunk_box_parts[static_cast<size_t>(c)] = box;
    });
    Az = partial_products.col(0);
    double box_part = chunk_box_parts[0];
    for (Index c = 1; c < chunks; ++c) {
      Az += partial_products.col(c);
      box_part += chunk_box_parts[static_cast<size_t>(c)];
    }
    return box_part;
  }

  double phi(const Vector& nu_in, const Eigen::Ref<const Vector>& kappa_in, double box_part) const {
    double v = -0.5 * nu_in.squaredNorm() + box_part;
    for (Index r = 0; r < w(); ++r) v -= kappa_in[r] * working[r].target;
    return v;
  }

  /// Adds sign · Σ_{j∈cols} A_j A_jᵀ / d_j to the lower triangle of the Gram matrix.
  void gram_add(const std::vector<Index>& cols, double sign) {
    for (size_t c0 = 0; c0 < cols.size(); c0 += kGatherColumns) {
      const auto width = static_cast<Index>(std::min<size_t>(kGatherColumns, cols.size() - c0));
      // Gathered as rows (width × m), so that gram += sign·gatherᵀgather runs in parallel
      // panels (syrk_lower_add: the same result for every thread count).
      if (single_gram) {
        for (Index c = 0; c < width; ++c) {
          const Index j = cols[c0 + c];
          gather_single.row(c) = (A->col(j).transpose() * std::sqrt(inv_d[j])).cast<float>();
        }
        syrk_lower_add(gather_single.data(), width, m, gather_single.outerStride(),
                       static_cast<float>(sign), gram_single.data(), gram_single.outerStride(),
                       threads);
        continue;
      }
      for (Index c = 0; c < width; ++c) {
        const Index j = cols[c0 + c];
        gather.row(c) = A->col(j).transpose() * std::sqrt(inv_d[j]);
      }
      syrk_lower_add(gather.data(), width, m, gather.outerStride(), sign, gram.data(),
                     gram.outerStride(), threads);
    }
  }

  /// Brings `gram` to the free mask `is_free`: by the columns that changed, or rebuilt.
  void update_gram() {
    added.clear();
    removed.clear();
    all_free.clear();
    for (Index j = 0; j < n; ++j) {
      if (is_free[j]) all_free.push_back(j);
      if (gram_valid && is_free[j] != gram_free[j]) (is_free[j] ? added : removed).push_back(j);
    }
    const auto changed = static_cast<Index>(added.size() + removed.size());
    // Rebuild when that touches fewer columns, and before subtractions have piled up more than
    // one rebuild's worth of roundoff.
    if (!gram_valid || changed >= static_cast<Index>(all_free.size()) ||
        gram_updates + changed > n) {
      if (single_gram)
        gram_single.setZero();
      else
        gram.setZero();
      gram_add(all_free, 1.0);
      gram_updates = 0;
    } else {
      gram_add(added, 1.0);
      gram_add(removed, -1.0);
      gram_updates += changed;
    }
    gram_free = is_free;
    gram_valid = true;
  }

  /// δ of the κ block: kRowBlockShift · max(1, largest diagonal entry of C_F D_F⁻¹ C_Fᵀ).
  double row_block_shift() const {
    double largest = 1.0;
    for (Index r = 0; r < w(); ++r) {
      double v = 0;
      for (Index j : free_idx) v += Cw(r, j) * Cw(r, j) * inv_d[j];
      largest = std::max(largest, v);
    }
    return kRowBlockShift * largest;
  }

  /// The κ part of the Newton step. With ν eliminated, the Newton model of φ in Δκ is
  /// bᵀΔκ − ½ΔκᵀSΔκ (S the κ block's Schur complement, lower triangle read; b the reduced
  /// right-hand side). Δκ is its maximiser subject to σ_r(κ_r + Δκ_r) ≥ 0, so that a working
  /// row whose multiplier the model would push through 0 is held at 0 by the model itself
  /// (the rows' signs decided jointly, as an active-set method decides them). In
  /// y = σ(κ + Δκ): min ½yᵀ(ΣSΣ)y − (Σ(b + Sκ))ᵀy over y ≥ 0, started from y = σκ.
  bool constrained_kappa_step(const Eigen::Ref<const Matrix>& S, const Eigen::Ref<const Vector>& b,
                              Eigen::Ref<Vector> dkappa) {
    const Index wn = w();
    auto Q = kappa_qp.topLeftCorner(wn, wn);
    auto c = qp_c.head(wn);
    auto y = qp_y.head(wn);
    for (Index i = 0; i < wn; ++i) {
      const double si = working[static_cast<size_t>(i)].c.sign;
      double reduced = b[i];
      for (Index j = 0; j < wn; ++j) {
        const double sij = i >= j ? S(i, j) : S(j, i);
        reduced += sij * kappa[j];
        if (j <= i) Q(i, j) = si * working[static_cast<size_t>(j)].c.sign * sij;
      }
      c[i] = si * reduced;
      y[i] = std::max(0.0, si * kappa[i]);
    }
    if (!sign_qp.solve(Q, c, y)) return false;
    for (Index i = 0; i < wn; ++i) dkappa[i] = working[static_cast<size_t>(i)].c.sign * y[i] - kappa[i];
    return true;
  }

  /// The Newton step into step.head(m + |W|) with K = diag(I, δI) + E_F D_F⁻¹ E_Fᵀ,
  /// E = [A; C_W], factored in the rows' space ((m + |W|)², A_F D_F⁻¹ A_Fᵀ kept up to date by
  /// update_gram). K = [L 0; Yᵀ L_S] (block Cholesky), so with u = L⁻¹b_ν the κ block's reduced
  /// model has S = L_S L_Sᵀ and right-hand side b_κ − Yᵀu; Δκ maximizes it over σ(κ + Δκ) ≥ 0
  /// and Δν = L⁻ᵀ(u − YΔκ), the model's maximiser in ν for that Δκ.
  QpFailure newton_step_row_space() {
    const Index wn = w(), q = m + wn;
    update_gram();
    auto K = K_store.topLeftCorner(q, q);
    // The ν block I + A_F D_F⁻¹ A_Fᵀ (eigenvalues ≥ 1) is factored in the Gram matrix's
    // precision; a float32 factor is widened into K for the solves below.
    if (single_gram) {
      auto K_nu = K_single.topLeftCorner(m, m);
      K_nu.triangularView<Eigen::Lower>() = gram_single.triangularView<Eigen::Lower>();
      K_nu.diagonal().array() += 1.0f;
      if (!cholesky_lower_in_place(K_single.data(), m, K_single.outerStride(), threads)) {
        // The float32 Gram matrix's roundoff (accumulated over its updates) outweighed the
        // identity: from here to the next setup() it is kept in double, rebuilt now.
        single_failed = true;
        use_gram_precision(false);
        return newton_step_row_space();
      }
      K.topLeftCorner(m, m).triangularView<Eigen::Lower>() =
          K_nu.cast<double>().triangularView<Eigen::Lower>();
    } else {
      K.topLeftCorner(m, m).triangularView<Eigen::Lower>() = gram.triangularView<Eigen::Lower>();
      K.topLeftCorner(m, m).diagonal().array() += 1.0;
      if (!cholesky_lower_in_place(K_store.data(), m, K_store.outerStride(), threads))
        return QpFailure::ReducedNotPositiveDefinite;
    }
    const auto L = K.topLeftCorner(m, m).triangularView<Eigen::Lower>();
    if (wn > 0) {
      const auto nf = static_cast<Index>(free_idx.size());
      if (CwT_store.rows() < nf || CwT_store.cols() < wn)
        CwT_store.resize(std::max(CwT_store.rows(), nf), std::max(CwT_store.cols(), wn));
      auto CwT_scaled = CwT_store.topLeftCorner(nf, wn);  // C_W,F D_F⁻¹, transposed
      for (Index c = 0; c < wn; ++c)
        for (Index i = 0; i < nf; ++i) {
          const Index j = free_idx[static_cast<size_t>(i)];
          CwT_scaled(i, c) = Cw(c, j) * inv_d[j];
        }
      auto A_CwT = A_CwT_store.leftCols(wn);
      A_CwT.setZero();
      for (Index i = 0; i < nf; ++i)
        A_CwT.noalias() += A->col(free_idx[static_cast<size_t>(i)]) * CwT_scaled.row(i);
      // Block Cholesky K = [L 0; Yᵀ L_S]: Yᵀ = K_κν L⁻ᵀ, and the κ block's Schur complement
      // S = K_κκ − YᵀY (lower triangle), with K_κκ = C_W,F D_F⁻¹ C_W,Fᵀ + δI.
      auto Yt = K.bottomLeftCorner(wn, m);
      Yt = A_CwT.transpose();
      L.transpose().solveInPlace<Eigen::OnTheRight>(Yt);
      auto S = kappa_schur.topLeftCorner(wn, wn);
      for (Index c = 0; c < wn; ++c)
        for (Index c2 = 0; c2 <= c; ++c2) {
          double v = 0;
          for (Index i = 0; i < nf; ++i) v += Cw(c, free_idx[static_cast<size_t>(i)]) * CwT_scaled(i, c2);
          S(c, c2) = v - Yt.row(c).dot(Yt.row(c2));
        }
      S.diagonal().array() += row_block_shift();
      // S must be positive definite (checked on a copy by its factorization).
      auto S_factor = K.bottomRightCorner(wn, wn);
      S_factor.triangularView<Eigen::Lower>() = S.triangularView<Eigen::Lower>();
      if (!cholesky_lower_in_place(&K(m, m), wn, K_store.outerStride(), 1))
        return QpFailure::ReducedNotPositiveDefinite;
    }
    auto u = step.head(m);
    u = grad.head(m);
    L.solveInPlace(u);
    if (wn > 0) {
      const auto Yt = K.bottomLeftCorner(wn, m);
      auto b = kappa_rhs.head(wn);
      b = grad.segment(m, wn);
      b.noalias() -= Yt * u;
      auto dkappa = step.segment(m, wn);
      if (!constrained_kappa_step(kappa_schur.topLeftCorner(wn, wn), b, dkappa))
        return QpFailure::ReducedNotPositiveDefinite;
      u.noalias() -= Yt.transpose() * dkappa;
    }
    L.transpose().solveInPlace(u);
    return step.head(q).allFinite() ? QpFailure::None : QpFailure::NonFiniteIterate;
  }

  /// The same step with the factorization in the free coordinates' space, for |F| ≤ m/2.
  /// With U = A_F D_F^{-1/2}, V = C_W,F D_F^{-1/2} and M = I + UᵀU (|F| × |F|):
  /// (I + UUᵀ)⁻¹ = I − U M⁻¹ Uᵀ (Woodbury), the κ block's Schur complement is
  /// S = V M⁻¹ Vᵀ + δI with right-hand side b_κ − V M⁻¹ Uᵀ b_ν (Δκ from it as in the row
  /// space), c = b_ν − U Vᵀ Δκ and Δν = c − U M⁻¹ Uᵀ c.
  QpFailure newton_step_free_space() {
    const auto f = static_cast<Index>(free_idx.size());
    const Index wn = w(), q = m + wn;
    auto U = U_store.leftCols(f);
    for (Index i = 0; i < f; ++i) {
      const Index j = free_idx[static_cast<size_t>(i)];
      U.col(i) = A->col(j) * std::sqrt(inv_d[j]);
    }
    auto M = M_store.topLeftCorner(f, f);
    M.setIdentity();
    if (f > 0)
      syrk_lower_add(U_store.data(), m, f, U_store.outerStride(), 1.0, M_store.data(),
                     M_store.outerStride(), threads);
    if (!cholesky_lower_in_place(M_store.data(), f, M_store.outerStride(), threads))
      return QpFailure::ReducedNotPositiveDefinite;
    const auto Ml = M.triangularView<Eigen::Lower>();
    auto dy = step.head(q);
    auto t = f_buf.head(f);
    t.noalias() = U.transpose() * grad.head(m);
    Ml.solveInPlace(t);
    Ml.transpose().solveInPlace(t);  // t = M⁻¹ Uᵀ b_ν
    dy.head(m) = grad.head(m);
    if (wn > 0) {
      auto V = V_store.topLeftCorner(wn, f);
      for (Index c = 0; c < wn; ++c)
        for (Index i = 0; i < f; ++i) {
          const Index j = free_idx[static_cast<size_t>(i)];
          V(c, i) = Cw(c, j) * std::sqrt(inv_d[j]);
        }
      auto W = W_store.topLeftCorner(f, wn);  // M⁻¹ Vᵀ
      W = V.transpose();
      Ml.solveInPlace(W);
      Ml.transpose().solveInPlace(W);
      auto S = kappa_schur.topLeftCorner(wn, wn);
      S.noalias() = V * W;
      S.diagonal().array() += row_block_shift();
      auto b = kappa_rhs.head(wn);
      b = grad.segment(m, wn);
      b.noalias() -= V * t;
      auto dkappa = dy.tail(wn);
      if (!constrained_kappa_step(S, b, dkappa)) return QpFailure::ReducedNotPositiveDefinite;
      auto vx = f_buf2.head(f);
      vx.noalias() = V.transpose() * dkappa;
      dy.head(m).noalias() -= U * vx;  // c = b_ν − U Vᵀ Δκ
    }
    auto u = f_buf.head(f);
    u.noalias() = U.transpose() * dy.head(m);
    Ml.solveInPlace(u);
    Ml.transpose().solveInPlace(u);
    dy.head(m).noalias() -= U * u;
    return dy.allFinite() ? QpFailure::None : QpFailure::NonFiniteIterate;
  }

  /// Maximizes φ over ν and the sign-constrained κ (σ_r κ_r ≥ 0: a row at its upper bound
  /// pushes down, at its lower bound up) for the current working rows, by semismooth Newton:
  /// each step maximizes the Newton model over σ(κ + Δκ) ≥ 0 (constrained_kappa_step) and
  /// the line search runs along the segment to it. z holds the primal point after. The primal
  /// is feasible (z = 0), so φ is bounded above.
  QpFailure maximize(const Vector& lb, const Vector& ub, const QpSettings& settings,
                     int& iterations) {
    reserve_rows(w());
    const Vector& dv = *d;
    // s, z, φ's box part and Az are carried over from the accepted trial point (Az updated by
    // the coordinates of z that moved) and recomputed from scratch every kRefreshIterations
    // and before a convergence is reported.
    bool exact = false;
    double box_part = 0;
    for (int it = 0;; ++it) {
      if (it == 0 && converged_state) {
        // s, z and Az are exact for (ν, κ): rows that joined since have κ = 0, and only new
        // bounds can change z (then Az is recomputed).
        box_part = inner(s, lb, ub, z_trial);
        if (z_trial != z) {
          z.swap(z_trial);
          product(z, Az);
        }
        exact = true;
      } else if (it == 0 || it % kRefreshIterations == 0 || !carried) {
        box_part = refresh(lb, ub);
        exact = true;
      } else {
        s.swap(s_trial);
        z_prev.swap(z);
        z.swap(z_trial);
        box_part = trial_box_part;
        moved.clear();
        for (Index j = 0; j < n; ++j)
          if (z[j] != z_prev[j]) moved.push_back(j);
        if (static_cast<Index>(moved.size()) * 4 > n) {
          product(z, Az);
        } else {
          for (Index j : moved) Az += A->col(j) * (z[j] - z_prev[j]);
        }
        exact = false;
      }
      carried = false;
      const double phi0 = phi(nu, kap(), box_part);
      if (!std::isfinite(phi0) || !z.allFinite()) return QpFailure::NonFiniteIterate;
      grad.head(m) = Az - nu;
      double target_scale = 1.0, kappa_gap = 0;
      for (Index r = 0; r < w(); ++r) {
        const WorkingRow& row = working[static_cast<size_t>(r)];
        const double sigma = row.c.sign;
        grad[m + r] = Cw.row(r).dot(z) - row.target;
        target_scale = std::max(target_scale, std::abs(row.target));
        // Projected gradient |κ_r − P(κ_r + ∇_r)|, P onto σκ ≥ 0.
        const double moved = sigma * std::max(0.0, sigma * (kappa[r] + grad[m + r]));
        kappa_gap = std::max(kappa_gap, std::abs(moved - kappa[r]));
      }
      const double nu_scale =
          std::max({1.0, nu.lpNorm<Eigen::Infinity>(), Az.lpNorm<Eigen::Infinity>()});
      const bool converged =
          grad.head(m).lpNorm<Eigen::Infinity>() <= settings.dual_tol * nu_scale &&
          kappa_gap <= std::max(settings.dual_tol * target_scale,
                                kRowAccuracy * settings.row_violation_tol);
      if (converged && exact) {
        converged_state = true;
        return QpFailure::None;
      }
      converged_state = false;
      if (converged) {
        --it;  // recompute exactly and test again (not an iteration)
        continue;
      }
      if (it >= settings.low_rank_max_newton || iterations >= settings.max_iterations)
        return QpFailure::IterationLimit;
      ++iterations;

      free_idx.clear();
      for (Index j = 0; j < n; ++j) {
        is_free[j] = s[j] / dv[j] > lb[j] && s[j] / dv[j] < ub[j];
        if (is_free[j]) free_idx.push_back(j);
      }
      const QpFailure solved = 2 * static_cast<Index>(free_idx.size()) <= m
                                   ? newton_step_free_space()
                                   : newton_step_row_space();
      if (solved != QpFailure::None) return solved;

      // Armijo search along the segment to the full step, which keeps σκ ≥ 0 (the clamp only
      // removes roundoff); φ is concave along it. s moves with (ν, κ).
      minus_transposed_product(step.head(m), dir_s);
      double alpha = 1.0;
      bool accepted = false;
      for (int h = 0; h <= kMaxHalvings; ++h, alpha *= 0.5) {
        nu_trial = nu + alpha * step.head(m);
        for (Index r = 0; r < w(); ++r) {
          const double sigma = working[static_cast<size_t>(r)].c.sign;
          kappa_trial[r] = sigma * std::max(0.0, sigma * (kappa[r] + alpha * step[m + r]));
        }
        s_trial = s + alpha * dir_s;
        if (w() > 0) {
          kappa_delta.head(w()) = kappa_trial.head(w()) - kap();
          s_trial.noalias() -= Cw.topRows(w()).transpose() * kappa_delta.head(w());
        }
        const double increase = grad.head(m).dot(nu_trial - nu) +
                                grad.segment(m, w()).dot(kappa_trial.head(w()) - kap());
        trial_box_part = inner(s_trial, lb, ub, z_trial);
        const double phi_trial = phi(nu_trial, kappa_trial.head(w()), trial_box_part);
        // Near the maximum φ's change falls below its roundoff; a step within that is taken.
        const double roundoff = kPhiRoundoff * (1.0 + std::abs(phi0));
        if (phi_trial >= phi0 + kArmijoFraction * increase - roundoff) {
          accepted = true;
          break;
        }
      }
      if (!accepted) return QpFailure::DualLineSearch;
      nu = nu_trial;
      kap() = kappa_trial.head(w());
      carried = true;
    }
  }

  void add_working(const std::vector<RowBlock>& blocks, const Constraint& c) {
    const RowBlock& blk = blocks[static_cast<size_t>(c.block)];
    working.push_back({c, c.sign > 0 ? blk.hi[c.index] : blk.lo[c.index]});
    const Index r = w() - 1;
    if (Cw.rows() < w()) Cw.conservativeResize(std::max<Index>(2 * Cw.rows(), 8), n);
    Cw.row(r) = blk.rows->row(c.index);
    reserve_rows(w());
    kappa[r] = 0;
  }

  /// Switches the Gram matrix to float32 (single) or double; a switch rebuilds it at its next use.
  void use_gram_precision(bool single) {
    if (single != single_gram) gram_valid = false;
    single_gram = single;
    if (single) {
      if (gram_single.rows() != m) gram_single.resize(m, m);
      if (K_single.rows() != m) K_single.resize(m, m);
    } else if (gram.rows() != m) {
      gram.resize(m, m);
    }
  }

  void reset_dual() {
    nu.setZero(m);
    working.clear();
    converged_state = false;
  }

  /// Rounds: maximize the dual for the working rows, then add the most violated other rows
  /// (the peaks of their runs); done when none is violated. W only grows, so this terminates.
  QpFailure rounds(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                   const QpSettings& settings, int& iterations, int& row_checks) {
    candidates.begin(blocks, n);
    auto in_working = [&](int b, Index row) {
      for (const auto& r : working)
        if (r.c.block == b && r.c.index == row) return true;
      return false;
    };
    for (;;) {
      const QpFailure f = maximize(lb, ub, settings, iterations);
      if (f != QpFailure::None) return f;
      candidates.full_check(z, settings.row_violation_tol, in_working);
      ++row_checks;
      int added = 0;
      // A working row holds one side; it may pass its other bound (tight two-sided rows).
      const Index w0 = w();
      for (Index r = 0; r < w0; ++r) {
        const Constraint c = working[static_cast<size_t>(r)].c;
        const RowBlock& blk = blocks[static_cast<size_t>(c.block)];
        const double value = Cw.row(r).dot(z);
        const bool other_violated = passes_other_bound(blk, c, value, settings.row_violation_tol);
        bool other_held = false;
        for (const auto& o : working) other_held |= o.c.block == c.block && o.c.index == c.index && o.c.sign != c.sign;
        if (other_violated && !other_held) add_working(blocks, {c.block, c.index, -c.sign}), ++added;
      }
      for (; added < kRowsPerRound; ++added) {
        double best = 0;
        Constraint worst{};
        if (!candidates.most_violated(z, settings.row_violation_tol, in_working, best, worst))
          break;
        add_working(blocks, worst);
      }
      if (added == 0) return QpFailure::None;
    }
  }
};

LowRankQpSolver::LowRankQpSolver() : impl_(std::make_unique<Impl>()) {}
LowRankQpSolver::~LowRankQpSolver() = default;

void LowRankQpSolver::setup(const Matrix& A, const Vector& d, const Vector& g, int threads) {
  Impl& s = *impl_;
  s.threads = std::max(1, threads);
  s.candidates.set_threads(s.threads);
  s.A = &A;
  s.d = &d;
  s.g = &g;
  s.m = A.rows();
  s.n = A.cols();
  if (d.size() != s.n || g.size() != s.n)
    throw std::invalid_argument("LowRankQpSolver::setup: d and g must have A.cols() entries");
  s.finite = A.allFinite() && d.allFinite() && g.allFinite();
  s.positive = (d.array() > 0).all();
  s.reset_dual();
  s.single_failed = false;
  s.single_gram = false;  // the first solve's use_gram_precision sizes the Gram matrix
  s.gram_valid = false;
  s.gram_free.assign(static_cast<size_t>(s.n), 0);
  s.is_free.assign(static_cast<size_t>(s.n), 0);
  s.inv_d = d.cwiseInverse();
  for (Vector* v : {&s.s, &s.z, &s.dir_s, &s.s_trial, &s.z_trial, &s.z_prev}) v->resize(s.n);
  s.Az.resize(s.m);
  s.partial_products.resize(s.m, (s.n + kProductChunk - 1) / kProductChunk);
  s.chunk_box_parts.resize(static_cast<size_t>(s.partial_products.cols()));
}

QpResult LowRankQpSolver::solve(const Vector& lb, const Vector& ub,
                                const std::vector<RowBlock>& blocks, const QpSettings& settings) {
  QpResult out;
  solve(lb, ub, blocks, settings, out);
  return out;
}

void LowRankQpSolver::solve(const Vector& lb, const Vector& ub,
                            const std::vector<RowBlock>& blocks, const QpSettings& settings,
                            QpResult& out) {
  Impl& s = *impl_;
  out.status = QpStatus::Failed;
  out.failure = QpFailure::None;
  out.block_phase_exit = QpFailure::None;
  out.iterations = 0;
  out.active_rows = out.active_bounds = out.row_checks = 0;
  out.used_box_pass = out.used_inverse = out.used_double_newton = false;
  out.max_row_violation = out.max_box_violation = 0;
  out.objective = 0;
  out.z.setZero(s.n);
  out.box_duals.setZero(s.n);
  out.row_duals.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) out.row_duals[b].setZero(blocks[b].lo.size());
  if (!s.A) throw std::logic_error("LowRankQpSolver::solve before setup");
  if (!s.finite || !lb.allFinite() || !ub.allFinite()) {
    out.failure = QpFailure::NonFiniteData;
    out.status = status_of(out.failure);
    return;
  }
  if (!s.positive) {
    out.failure = QpFailure::NotPositiveDefinite;
    out.status = status_of(out.failure);
    return;
  }
  s.use_gram_precision(settings.low_rank_newton_precision == "single" && !s.single_failed);
  int iterations = 0, row_checks = 0;
  // Warm start: ν, κ and the working rows of the previous box (rows with κ = 0 are inactive).
  const bool warm = s.nu.squaredNorm() > 0 || s.w() > 0;
  QpFailure f = s.rounds(lb, ub, blocks, settings, iterations, row_checks);
  if (f != QpFailure::None && warm) {
    out.block_phase_exit = f;
    s.reset_dual();
    f = s.rounds(lb, ub, blocks, settings, iterations, row_checks);
  }
  out.iterations = iterations;
  out.used_double_newton = !s.single_gram;
  out.failure = f;
  out.status = status_of(f);
  if (f != QpFailure::None) {
    s.reset_dual();
    return;
  }
  const Vector& d = *s.d;
  out.z = s.z;
  for (Index i = 0; i < s.n; ++i) {
    const bool clipped = !(s.s[i] / d[i] > lb[i] && s.s[i] / d[i] < ub[i]);
    out.box_duals[i] = clipped ? s.s[i] - d[i] * s.z[i] : 0.0;
    out.active_bounds += clipped;
  }
  for (Index r = 0; r < s.w(); ++r) {
    const Constraint& c = s.working[static_cast<size_t>(r)].c;
    out.row_duals[static_cast<size_t>(c.block)][c.index] += s.kappa[r];  // a row may hold both sides
  }
  for (const Vector& y : out.row_duals) out.active_rows += static_cast<int>((y.array() != 0).count());
  out.objective = 0.5 * (d.array() * s.z.array().square()).sum() + 0.5 * s.Az.squaredNorm() +
                  s.g->dot(s.z);
  out.max_row_violation = s.candidates.max_violation(s.z);
  out.row_checks = row_checks;
}

}  // namespace hygipo
