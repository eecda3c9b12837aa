#include "hygipo/qp.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>

namespace hygipo {

void QpSettings::validate() const {
  if (max_iterations < 1) throw InputError("qp.max_iterations must be >= 1 (e.g. 2000)");
  if (max_block_rounds < 0) throw InputError("qp.max_block_rounds must be >= 0");
  if (pdas_max_iter < 1) throw InputError("qp.pdas_max_iter must be >= 1");
  if (!(pdas_dual_scale > 0)) throw InputError("qp.pdas_dual_scale must be > 0");
  if (!(box_pass_fraction >= 0 && box_pass_fraction <= 1))
    throw InputError("qp.box_pass_fraction must be in [0, 1]");
  if (!(row_violation_tol >= 0)) throw InputError("qp.row_violation_tol must be >= 0");
  if (!(box_violation_tol >= 0)) throw InputError("qp.box_violation_tol must be >= 0");
  if (!(dual_tol >= 0)) throw InputError("qp.dual_tol must be >= 0");
  if (!(dependence_tol > 0 && dependence_tol < 1))
    throw InputError("qp.dependence_tol must be in (0, 1)");
}

std::string to_string(QpStatus s) {
  switch (s) {
    case QpStatus::Solved: return "solved";
    case QpStatus::MaxIterations: return "max_iterations";
    case QpStatus::Infeasible: return "infeasible";
    case QpStatus::NotFinite: return "not_finite";
    case QpStatus::Failed: return "failed";
  }
  return "unknown";
}

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

/// Cholesky factor L of a principal submatrix H_FF, F an ordered subset of the variables. An
/// index leaves by a rank-one update of the trailing block (H_F'F' = L'L'ᵀ with L' = L without
/// row and column k, the trailing block absorbing column k below the diagonal) and joins by
/// bordering (appended last). Vectors and matrices in the L⁻¹-transformed space ("carried")
/// follow with the same rotations.
class SubsetCholesky {
 public:
  explicit SubsetCholesky(const Matrix& H) : H_(H), L_(H.rows(), H.rows()), pos_(H.rows(), -1) {}

  /// Factors H_FF from scratch for F in the given order; false if not positive definite.
  bool factor(const std::vector<Index>& free) {
    set_free(free);
    const auto nf = size();
    for (Index b = 0; b < nf; ++b)
      for (Index a = b; a < nf; ++a) L_(a, b) = H_(free_[a], free_[b]);
    Eigen::Ref<Matrix> block = L_.topLeftCorner(nf, nf);
    Eigen::LLT<Eigen::Ref<Matrix>> llt(block);
    return llt.info() == Eigen::Success;
  }
  /// F = all variables in order, with a factor of H computed elsewhere.
  void assign_full(const Matrix& L_full) {
    std::vector<Index> all(H_.rows());
    for (Index i = 0; i < H_.rows(); ++i) all[i] = i;
    set_free(all);
    L_.triangularView<Eigen::Lower>() = L_full.triangularView<Eigen::Lower>();
  }

  Index size() const { return static_cast<Index>(free_.size()); }
  const std::vector<Index>& free() const { return free_; }
  Index pos(Index i) const { return pos_[i]; }
  auto lower() const { return L_.topLeftCorner(size(), size()).triangularView<Eigen::Lower>(); }
  auto upper() const {
    return L_.topLeftCorner(size(), size()).transpose().triangularView<Eigen::Upper>();
  }
  /// v ← H_FF⁻¹ v.
  void solve_in_place(Vector& v) const {
    lower().solveInPlace(v);
    upper().solveInPlace(v);
  }

  /// Removes variable i from F. `carry` (rows = |F|, in F order) holds L⁻¹-transformed
  /// columns; they are rotated along and lose the row of i.
  void remove(Index i, Matrix* carry = nullptr, Index carry_cols = 0) {
    const Index nf = size(), k = pos_[i];
    Vector x = L_.col(k).segment(k + 1, nf - k - 1);
    Eigen::RowVectorXd c2;
    if (carry) c2 = carry->row(k).head(carry_cols);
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
        const double uj = (*carry)(j, col), ux = c2[col];
        (*carry)(j, col) = c * uj + s * ux;
        c2[col] = -s * uj + c * ux;
      }
    }
    const Index m = nf - k - 1;
    if (m > 0) {
      L_.block(k, 0, m, k) = L_.block(k + 1, 0, m, k).eval();
      L_.block(k, k, m, m) = L_.block(k + 1, k + 1, m, m).eval();
      if (carry && carry_cols > 0)
        carry->block(k, 0, m, carry_cols) = carry->block(k + 1, 0, m, carry_cols).eval();
    }
    for (Index a = k + 1; a < nf; ++a) pos_[free_[a]] = a - 1;
    free_.erase(free_.begin() + k);
    pos_[i] = -1;
  }

  /// Appends variable i to F. Returns false if H_FF would not be positive definite; on
  /// success l = L⁻¹H_{F,i} and λ = √(H_ii − |l|²) describe the new last row of L, so that a
  /// carried column u = L⁻¹n extends by (n_i − lᵀu)/λ.
  bool append(Index i, Vector& l, double& lambda) {
    const Index nf = size();
    l.resize(nf);
    for (Index a = 0; a < nf; ++a) l[a] = H_(free_[a], i);
    if (nf > 0) lower().solveInPlace(l);
    const double d2 = H_(i, i) - l.squaredNorm();
    if (!(d2 > 1e-14 * H_(i, i)) || !std::isfinite(d2)) return false;
    lambda = std::sqrt(d2);
    L_.row(nf).head(nf) = l.transpose();
    L_(nf, nf) = lambda;
    pos_[i] = nf;
    free_.push_back(i);
    return true;
  }

 private:
  void set_free(const std::vector<Index>& free) {
    for (Index i : free_) pos_[i] = -1;
    free_ = free;
    for (Index a = 0; a < size(); ++a) pos_[free_[a]] = a;
  }
  const Matrix& H_;
  Matrix L_;  // top-left |F|×|F|, lower triangle
  std::vector<Index> free_;
  std::vector<Index> pos_;
};

/// A constraint sign·(a·z) ≤ sign·bound: a row of a block (block ≥ 0) or the bound of
/// variable `index` (block = −1); sign +1 for the upper side, −1 for the lower side.
struct Constraint {
  int block;
  Index index;
  int sign;
};

/// Rows checked at every iteration: the peaks of the runs of violated rows seen at full checks.
/// A full check evaluates all rows (one matrix product per block); between full checks only
/// the candidates are evaluated.
class RowCandidates {
 public:
  RowCandidates(const std::vector<RowBlock>& blocks, Index n) : blocks_(blocks), n_(n) {
    in_cand_.resize(blocks.size());
    for (size_t b = 0; b < blocks.size(); ++b) in_cand_[b].assign(blocks[b].lo.size(), 0);
  }

  /// The candidate (not excluded) most violated per unit row norm beyond `best`; updates best.
  template <class Excluded>
  bool most_violated(const Vector& z, double tol, const Excluded& excluded, double& best,
                     Constraint& out) const {
    if (cand_.empty()) return false;
    bool found = false;
    const Vector values = rows_ * z;
    for (size_t c = 0; c < cand_.size(); ++c) {
      const auto [b, row] = cand_[c];
      if (excluded(b, row)) continue;
      const RowBlock& blk = blocks_[b];
      const double up = values[static_cast<Index>(c)] - blk.hi[row];
      const double down = blk.lo[row] - values[static_cast<Index>(c)];
      if (up > tol && up / norm_[c] > best) best = up / norm_[c], out = {b, row, 1}, found = true;
      if (down > tol && down / norm_[c] > best)
        best = down / norm_[c], out = {b, row, -1}, found = true;
    }
    return found;
  }

  /// Evaluates every row at z; the peak of each run of violated (not excluded) rows becomes a
  /// candidate. True when no such row is violated.
  template <class Excluded>
  bool full_check(const Vector& z, double tol, const Excluded& excluded) {
    bool clean = true;
    for (size_t b = 0; b < blocks_.size(); ++b) {
      const RowBlock& blk = blocks_[b];
      const Index m = blk.lo.size();
      if (m == 0) continue;
      const Vector cz = (*blk.rows) * z;
      Vector viol(m);
      for (Index r = 0; r < m; ++r) {
        viol[r] = excluded(static_cast<int>(b), r)
                      ? 0.0
                      : std::max(cz[r] - blk.hi[r], blk.lo[r] - cz[r]);
        if (viol[r] > tol) clean = false;
      }
      const Index stride = blk.stride > 0 ? blk.stride : m;
      for (Index c = 0; c < stride; ++c) {
        Index best = -1;
        for (Index r = c;; r += stride) {
          const bool on = r < m && viol[r] > tol;
          if (on && (best < 0 || viol[r] > viol[best])) best = r;
          if ((!on || blk.stride <= 0) && best >= 0) {
            if (!in_cand_[b][best]) add(static_cast<int>(b), best);
            best = -1;
          }
          if (r >= m) break;
        }
      }
    }
    return clean;
  }

 private:
  void add(int b, Index row) {
    in_cand_[b][row] = 1;
    const auto k = static_cast<Index>(cand_.size());
    rows_.conservativeResize(k + 1, n_);
    rows_.row(k) = blocks_[b].rows->row(row);
    cand_.push_back({b, row});
    norm_.push_back(std::max(rows_.row(k).norm(), 1e-300));
  }

  const std::vector<RowBlock>& blocks_;
  Index n_;
  std::vector<std::vector<char>> in_cand_;
  std::vector<std::pair<int, Index>> cand_;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rows_;
  std::vector<double> norm_;
};

/// Brings the factor from its free set to `target` (any order), by updates when few indices
/// change and by a fresh factorization otherwise.
bool move_factor(SubsetCholesky& chol, const std::vector<char>& is_free_target,
                 const std::vector<Index>& target) {
  std::vector<Index> leave, join;
  for (Index i : chol.free())
    if (!is_free_target[i]) leave.push_back(i);
  for (Index i : target)
    if (chol.pos(i) < 0) join.push_back(i);
  const auto changes = static_cast<Index>(leave.size() + join.size());
  if (changes == 0) return true;
  if (changes > std::max<Index>(4, chol.size() / 64)) return chol.factor(target);
  for (Index i : leave) chol.remove(i);
  Vector l;
  double lambda = 0;
  for (Index i : join)
    if (!chol.append(i, l, lambda)) return chol.factor(target);
  return true;
}

/// Columns L⁻¹e_i of the factor of the full H (H = LLᵀ), computed on demand by one blocked
/// triangular solve for all missing ones, and kept for the whole solve.
class UnitSolves {
 public:
  explicit UnitSolves(const Matrix& L) : L_(L), slot_(L.rows(), -1) {}
  void ensure(const std::vector<Index>& idx) {
    std::vector<Index> missing;
    for (Index i : idx)
      if (slot_[i] < 0) missing.push_back(i);
    if (missing.empty()) return;
    const Index n = L_.rows(), k = static_cast<Index>(missing.size());
    Matrix B = Matrix::Zero(n, k);
    for (Index j = 0; j < k; ++j) B(missing[j], j) = 1.0;
    L_.triangularView<Eigen::Lower>().solveInPlace(B);
    if (used_ + k > cols_.cols()) cols_.conservativeResize(n, std::max(2 * cols_.cols(), used_ + k));
    cols_.middleCols(used_, k) = B;
    for (Index j = 0; j < k; ++j) slot_[missing[j]] = used_ + j;
    used_ += k;
  }
  auto col(Index i) const { return cols_.col(slot_[i]); }
  Index missing(const std::vector<Index>& idx) const {
    Index m = 0;
    for (Index i : idx) m += slot_[i] < 0;
    return m;
  }

 private:
  const Matrix& L_;
  std::vector<Index> slot_;
  Matrix cols_;
  Index used_ = 0;
};

/// What the PDAS iterations need besides H and g.
struct PdasContext {
  const Matrix& L_full;        ///< H = LLᵀ
  const Vector& z_unconstrained;  ///< −H⁻¹g
  SubsetCholesky& chol;        ///< factor of H_FF (null-space solves)
  UnitSolves& units;           ///< L⁻¹e_i (range-space solves)
};

/// Primal-dual active-set method (Hintermüller, Ito & Kunisch 2002) for the box problem with
/// equality rows,  min ½zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub,  E z = e.
/// With μ = −(Hz + g + Eᵀy), index i is active at ub when z_i + cμ_i > ub_i (at lb when < lb_i);
/// each iteration solves the problem with the active bounds A and the rows as equalities,
/// N z = b with N = [e_iᵀ (i ∈ A); E], by whichever is cheaper:
///  - null space: the Cholesky factor of H_FF (updated when F changes little), z_F from
///    H_FF z_F = −g_F − H_FA z_A and the rows through the Schur complement E_F H_FF⁻¹ E_Fᵀ;
///  - range space: the factor of the full H, V = L⁻¹Nᵀ, λ = (VᵀV)⁻¹(N z_u − b) and
///    z = z_u − L⁻ᵀVλ with z_u the unconstrained minimiser; λ holds μ_A and y.
/// A fixed point satisfies the KKT conditions. `active` holds σ per variable (+1 ub, −1 lb,
/// 0 free). Returns false when the active set does not settle within max_iter or the rows
/// cannot be met with the fixed variables (Schur complement numerically singular).
bool pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub, const Matrix& E,
          const Vector& e, Vector& z, Vector& y, std::vector<int>& active, int max_iter,
          double c_scale, PdasContext& ctx, int& iterations) {
  const Index n = H.rows(), nw = E.rows();
  const double c = c_scale / std::max(H.diagonal().mean(), 1e-300);
  if (y.size() != nw) y = Vector::Zero(nw);
  Vector mu = -(H * z + g);
  if (nw > 0) mu.noalias() -= E.transpose() * y;
  for (Index i = 0; i < n; ++i)
    if (active[i] == 0) mu[i] = 0;
  std::vector<int> next(n);
  std::vector<char> is_free(n);
  std::vector<Index> free_sorted, fixed_idx;
  Matrix Ve;  // L⁻¹Eᵀ, computed on first use
  auto singular = [](const Eigen::LLT<Matrix>& llt) {
    const Vector d = llt.matrixLLT().diagonal();
    return llt.info() != Eigen::Success || d.minCoeff() <= 1e-7 * d.maxCoeff();
  };
  for (int it = 0; it < max_iter; ++it) {
    ++iterations;
    for (Index i = 0; i < n; ++i) {
      const double trial = z[i] + c * mu[i];
      next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
    }
    if (it > 0 && next == active) return true;
    active = next;
    free_sorted.clear();
    fixed_idx.clear();
    Vector z_fixed = Vector::Zero(n);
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
    if (nf == 0 && nw > 0) return false;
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
      if (singular(llt)) return false;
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
      if (!z.allFinite() || !y.allFinite()) return false;
      mu.setZero();
      for (Index a = 0; a < na; ++a) mu[fixed_idx[a]] = lambda[a];
      continue;
    }
    if (!move_factor(ctx.chol, is_free, free_sorted)) return false;
    const std::vector<Index>& F = ctx.chol.free();
    if (nf > 0) {
      const Vector hz_fixed = H * z_fixed;  // H_·A z_A
      Vector zf(nf);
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
        if (singular(schur)) return false;
        const Vector r2 = e - E * z_fixed;
        y = schur.solve(Ef * zf - r2);
        zf.noalias() -= Z * y;
      }
      for (Index a = 0; a < nf; ++a) z[F[a]] = zf[a];
    }
    if (!z.allFinite() || !y.allFinite()) return false;
    mu.noalias() = -(H * z + g);
    if (nw > 0) mu.noalias() -= E.transpose() * y;
    for (Index i : F) mu[i] = 0;
  }
  return false;
}

/// Goldfarb–Idnani dual active-set method with the active bounds eliminated.
///
/// The variables split into fixed ones A (at a bound, σ_i = ±1) and free ones F. With
/// H_FF = LLᵀ (updated as variables move between A and F) and the active rows W with signed
/// normals N (restricted to F), U = L⁻¹N. Adding a violated constraint p with normal n_p and
/// w = L⁻¹n_p, raising its multiplier by t moves
///   z_F ← z_F − t L⁻ᵀ(I − U S⁻¹Uᵀ)w,   u_W ← u_W − t S⁻¹Uᵀw,   S = UᵀU,
/// keeping A and W at equality and lowering n_pᵀz at rate |(I − US⁻¹Uᵀ)w|². The multipliers
/// of A are implicit, u_i = −σ_i ∂_iℒ. The step stops where the first multiplier (of W or A)
/// reaches 0 — that constraint leaves: a row leaves W, a bound's variable joins F — or where p
/// is satisfied: a row joins W, a bound's variable joins A. Every iterate minimizes the
/// objective subject to its active set with all multipliers ≥ 0, so when no constraint is
/// violated the KKT conditions hold (Goldfarb & Idnani 1983).
class DualActiveSet {
 public:
  /// Starts from z with `fixed` (σ per variable, 0 = free; chol factors H_FF) and the active
  /// rows `rows` with multipliers `u`. If `z_is_minimiser`, z minimises the objective subject
  /// to that active set with all multipliers ≥ 0 (a KKT point of the problem restricted to
  /// it); otherwise `rows` must be empty and z_F is computed.
  DualActiveSet(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                const std::vector<RowBlock>& blocks, const QpSettings& settings,
                std::vector<int> fixed, SubsetCholesky& chol, Vector& z,
                const std::vector<Constraint>& rows, const Vector& u)
      : H_(H), g_(g), lb_(lb), ub_(ub), blocks_(blocks), s_(settings), sigma_(std::move(fixed)),
        chol_(chol), z_(z), n_(H.rows()), cand_(blocks, H.rows()) {
    row_sign_.resize(blocks.size());
    for (size_t b = 0; b < blocks.size(); ++b) row_sign_[b].assign(blocks[b].lo.size(), 0);
    U_.resize(n_, std::max<Index>(8, 2 * static_cast<Index>(rows.size())));
    for (size_t j = 0; j < rows.size(); ++j) {
      Vector w = normal_on_free(rows[j]);
      chol_.lower().solveInPlace(w);
      U_.col(static_cast<Index>(j)).head(nf_()) = w;
      rows_.push_back(rows[j]);
      row_sign_[rows[j].block][rows[j].index] = static_cast<char>(rows[j].sign);
    }
    u_ = u.cwiseMax(0.0);
  }

  QpStatus run(bool z_is_minimiser, int& iterations, int& row_checks) {
    if (!z_is_minimiser) {
      if (!set_reduced_minimiser()) return QpStatus::NotFinite;
      // Fixed variables whose multipliers are negative are released (A only shrinks).
      while (true) {
        const Vector grad = H_ * z_ + g_;
        std::vector<Index> release;
        for (Index i = 0; i < n_; ++i)
          if (sigma_[i] != 0 && -sigma_[i] * grad[i] < 0) release.push_back(i);
        if (release.empty()) break;
        Vector l;
        double lambda = 0;
        for (Index i : release) {
          if (--iterations < 0) return QpStatus::MaxIterations;
          if (!chol_.append(i, l, lambda)) return QpStatus::Failed;
          sigma_[i] = 0;
        }
        if (!set_reduced_minimiser()) return QpStatus::NotFinite;
      }
    }
    set_lagrangian_gradient();
    bool checked = false;
    while (true) {
      Constraint p{};
      if (!most_violated(p)) {
        if (checked || full_row_check(row_checks)) return QpStatus::Solved;
        checked = true;
        continue;
      }
      checked = false;
      const QpStatus st = add(p, iterations);
      if (st != QpStatus::Solved) return st;
    }
  }

  const std::vector<Constraint>& active_rows() const { return rows_; }
  const Vector& row_multipliers() const { return u_; }
  const std::vector<int>& fixed() const { return sigma_; }

 private:
  Index nf_() const { return chol_.size(); }
  Index q_() const { return static_cast<Index>(rows_.size()); }

  /// z_F = H_FF⁻¹(−g_F − H_FA z_A) (no active rows).
  bool set_reduced_minimiser() {
    const std::vector<Index>& F = chol_.free();
    Vector z_fixed = z_;
    for (Index i : F) z_fixed[i] = 0;
    const Vector hz = H_ * z_fixed;
    Vector r(nf_());
    for (Index a = 0; a < nf_(); ++a) r[a] = -g_[F[a]] - hz[F[a]];
    chol_.solve_in_place(r);
    for (Index a = 0; a < nf_(); ++a) z_[F[a]] = r[a];
    return z_.allFinite();
  }

  double normal_entry(const Constraint& c, Index i) const {
    if (c.block < 0) return i == c.index ? c.sign : 0.0;
    return c.sign * (*blocks_[c.block].rows)(c.index, i);
  }

  Vector normal_on_free(const Constraint& c) const {
    const std::vector<Index>& F = chol_.free();
    Vector v(nf_());
    if (c.block < 0) {
      v.setZero();
      v[chol_.pos(c.index)] = c.sign;
    } else {
      const auto row = blocks_[c.block].rows->row(c.index);
      for (Index a = 0; a < nf_(); ++a) v[a] = c.sign * row[F[a]];
    }
    return v;
  }

  double violation(const Constraint& c) const {
    if (c.block < 0) {
      const Index i = c.index;
      return c.sign > 0 ? z_[i] - ub_[i] : lb_[i] - z_[i];
    }
    const RowBlock& blk = blocks_[c.block];
    const double cz = blk.rows->row(c.index).dot(z_);
    return c.sign > 0 ? cz - blk.hi[c.index] : blk.lo[c.index] - cz;
  }

  /// The most violated bound of a free variable or candidate row (rows measured per unit
  /// Euclidean norm). False when none is violated beyond the tolerances.
  bool most_violated(Constraint& p) const {
    double best = 0;
    bool found = false;
    for (Index i : chol_.free()) {
      const double up = z_[i] - ub_[i], down = lb_[i] - z_[i];
      if (up > s_.box_violation_tol && up > best) best = up, p = {-1, i, 1}, found = true;
      if (down > s_.box_violation_tol && down > best) best = down, p = {-1, i, -1}, found = true;
    }
    const auto in_w = [this](int b, Index r) { return row_sign_[b][r] != 0; };
    if (cand_.most_violated(z_, s_.row_violation_tol, in_w, best, p)) found = true;
    return found;
  }

  bool full_row_check(int& row_checks) {
    ++row_checks;
    const auto in_w = [this](int b, Index r) { return row_sign_[b][r] != 0; };
    return cand_.full_check(z_, s_.row_violation_tol, in_w);
  }

  /// Frees fixed variable i (appended to F), extending U and the transformed normal w of p.
  bool free_variable(Index i, Vector& w, const Constraint& p) {
    Vector l;
    double lambda = 0;
    const Index nf = nf_(), q = q_();
    if (!chol_.append(i, l, lambda)) return false;
    for (Index j = 0; j < q; ++j)
      U_(nf, j) = (normal_entry(rows_[j], i) - l.dot(U_.col(j).head(nf))) / lambda;
    const double wi = (normal_entry(p, i) - l.dot(w)) / lambda;
    w.conservativeResize(nf + 1);
    w[nf] = wi;
    sigma_[i] = 0;
    return true;
  }

  void fix_variable(Index i, int sign) {
    chol_.remove(i, &U_, q_());
    sigma_[i] = sign;
    z_[i] = sign > 0 ? ub_[i] : lb_[i];
  }

  void remove_row(Index j) {
    const Index q = q_(), nf = nf_();
    row_sign_[rows_[j].block][rows_[j].index] = 0;
    for (Index c = j; c + 1 < q; ++c) U_.col(c).head(nf) = U_.col(c + 1).head(nf);
    for (Index c = j; c + 1 < q; ++c) u_[c] = u_[c + 1];
    u_.conservativeResize(q - 1);
    rows_.erase(rows_.begin() + j);
  }

  /// ∂ℒ = Hz + g + Σ_W u_w n_w at the current point (kept for the fixed variables between
  /// steps by adding t·rate).
  void set_lagrangian_gradient() {
    grad_ = H_ * z_ + g_;
    for (Index j = 0; j < q_(); ++j)
      for (Index i = 0; i < n_; ++i)
        if (sigma_[i] != 0) grad_[i] += u_[j] * normal_entry(rows_[j], i);
  }

  /// Adds violated constraint p, releasing constraints on the way. Solved = p joined.
  QpStatus add(const Constraint& p, int& iterations) {
    Vector w = normal_on_free(p);
    chol_.lower().solveInPlace(w);
    double u_p = 0;
    // Implicit multipliers of A, u_i = −σ_i ∂_iℒ, ∂ℒ = Hz + g + Σ_W u_w n_w + u_p n_p, advanced
    // along the step with their rates d∂ℒ/dt = H dz + Σ_W du_w n_w + n_p.
    std::vector<Index> fixed_idx;
    for (Index i = 0; i < n_; ++i)
      if (sigma_[i] != 0) fixed_idx.push_back(i);
    Vector& grad = grad_;
    Vector rate(n_), dz_full(n_);
    while (true) {
      if (--iterations < 0) return QpStatus::MaxIterations;
      const Index nf = nf_(), q = q_();
      const std::vector<Index>& F = chol_.free();
      // du = −S⁻¹Uᵀw, w⊥ = w + U du, with one refinement step (near-parallel rows).
      Vector du, w_perp = w;
      if (q > 0) {
        const auto U = U_.topLeftCorner(nf, q);
        Eigen::LDLT<Matrix> S(U.transpose() * U);
        du = -S.solve(U.transpose() * w);
        w_perp.noalias() += U * du;
        const Vector corr = -S.solve(U.transpose() * w_perp);
        du += corr;
        w_perp.noalias() += U * corr;
      }
      const double rho2 = w_perp.squaredNorm();
      const bool dependent = std::sqrt(rho2) <= s_.dependence_tol * w.norm();
      Vector dz_free = Vector::Zero(nf);
      if (!dependent) {
        dz_free = -w_perp;
        chol_.upper().solveInPlace(dz_free);
      }
      double t_dual = kInf;
      int drop_kind = 0;  // 1 = row of W, 2 = fixed variable
      Index drop = -1;
      for (Index j = 0; j < q; ++j)
        if (du[j] < 0) {
          const double t = u_[j] / -du[j];
          if (t < t_dual) t_dual = t, drop = j, drop_kind = 1;
        }
      if (!fixed_idx.empty()) {
        // (H dz)_i = Σ_F H(F_a, i) dz_a (H symmetric: column i is contiguous); the gathered sum
        // costs |F| per fixed variable, the full dot product n.
        const bool gather = 2 * nf < n_;
        if (!gather) {
          dz_full.setZero();
          for (Index a = 0; a < nf; ++a) dz_full[F[a]] = dz_free[a];
        }
        for (Index i : fixed_idx) {
          double hdz = 0;
          if (gather) {
            const double* col = H_.col(i).data();
            for (Index a = 0; a < nf; ++a) hdz += col[F[a]] * dz_free[a];
          } else {
            hdz = H_.col(i).dot(dz_full);
          }
          double r = hdz + normal_entry(p, i);
          for (Index j = 0; j < q; ++j) r += du[j] * normal_entry(rows_[j], i);
          rate[i] = r;
          const double u_i = std::max(-sigma_[i] * grad[i], 0.0), r_i = -sigma_[i] * r;
          if (r_i < 0) {
            const double t = u_i / -r_i;
            if (t < t_dual) t_dual = t, drop = i, drop_kind = 2;
          }
        }
      }
      const double s_p = violation(p);
      const double t_primal = dependent ? kInf : std::max(s_p, 0.0) / rho2;
      if (!std::isfinite(t_dual) && !std::isfinite(t_primal)) return QpStatus::Infeasible;
      const double t = std::min(t_dual, t_primal);
      if (!dependent && t > 0)
        for (Index a = 0; a < nf; ++a) z_[F[a]] += t * dz_free[a];
      if (q > 0) u_.head(q) += t * du;
      u_p += t;
      for (Index i : fixed_idx) grad[i] += t * rate[i];
      if (!std::isfinite(u_p) || !z_.allFinite()) return QpStatus::NotFinite;
      if (!dependent && t_primal <= t_dual) {
        if (p.block < 0) {
          fix_variable(p.index, p.sign);
          grad_[p.index] = -p.sign * u_p;  // its multiplier is u_p
        } else {
          if (q >= U_.cols()) U_.conservativeResize(n_, 2 * U_.cols());
          U_.col(q).head(nf) = w;
          u_.conservativeResize(q + 1);
          u_[q] = u_p;
          rows_.push_back(p);
          row_sign_[p.block][p.index] = static_cast<char>(p.sign);
        }
        return QpStatus::Solved;
      }
      if (drop_kind == 1) {
        remove_row(drop);
      } else {
        if (!free_variable(drop, w, p)) return QpStatus::Failed;
        fixed_idx.erase(std::find(fixed_idx.begin(), fixed_idx.end(), drop));
      }
    }
  }

  const Matrix& H_;
  const Vector& g_;
  const Vector& lb_;
  const Vector& ub_;
  const std::vector<RowBlock>& blocks_;
  const QpSettings& s_;
  std::vector<int> sigma_;  // per variable: +1 fixed at ub, −1 at lb, 0 free
  SubsetCholesky& chol_;    // factor of H_FF
  Vector& z_;
  Index n_;
  Matrix U_;                      // top-left |F|×|W|: L⁻¹N
  std::vector<Constraint> rows_;  // W
  Vector u_;                      // multipliers of W
  Vector grad_;                   // ∂ℒ, valid on the fixed variables
  std::vector<std::vector<char>> row_sign_;  // sign of each row in W, 0 outside
  RowCandidates cand_;
};

/// Fills the objective and the residual violations of a finished solve.
void finish(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
            const std::vector<RowBlock>& blocks, QpResult& res) {
  const Vector& z = res.z;
  res.objective = 0.5 * z.dot(H * z) + g.dot(z);
  res.max_box_violation = std::max(0.0, std::max((z - ub).maxCoeff(), (lb - z).maxCoeff()));
  res.max_row_violation = 0;
  for (const auto& blk : blocks) {
    if (blk.lo.size() == 0) continue;
    const Vector cz = (*blk.rows) * z;
    res.max_row_violation = std::max(
        res.max_row_violation, std::max((cz - blk.hi).maxCoeff(), (blk.lo - cz).maxCoeff()));
  }
}

/// State of the block phase at its last KKT point of a restricted problem: box bounds decided
/// by PDAS, the rows of W at equality with multipliers ≥ 0.
struct BlockState {
  Vector z;
  std::vector<int> active;
  std::vector<Constraint> rows;
  Vector y;
  bool valid = false;
};

}  // namespace

struct QpSolver::Impl {
  const Matrix& H;
  const Vector& g;
  Matrix L;  // H = LLᵀ (lower triangle)
  bool finite = false, factored = false;
  Vector z_unconstrained;
  Impl(const Matrix& H_, const Vector& g_) : H(H_), g(g_) {
    finite = H.allFinite() && g.allFinite();
    if (!finite) return;
    Eigen::LLT<Matrix> llt(H);
    factored = llt.info() == Eigen::Success;
    if (factored) z_unconstrained = -llt.solve(g);
    L = llt.matrixLLT();
    factored = factored && z_unconstrained.allFinite();
  }

  /// Block phase for problems with much of the box active: PDAS decides the bounds (many at
  /// once) while the rows are handled by an outer primal-dual active-set loop — the rows of W
  /// are equalities of the PDAS problem; a row whose multiplier has the wrong sign leaves W,
  /// the most violated row joins it. True with `res` filled when it ends at a KKT point of the
  /// full problem; otherwise `last` holds its last restricted KKT point (if any).
  /// The previous solve's solution and active sets (same H, g and rows; another box): the
  /// block phase starts from them when the trust-region loop re-solves with a smaller radius.
  struct WarmStart {
    Vector z;
    std::vector<int> active;
    std::vector<Constraint> rows;
    bool valid = false;
  } warm;

  void remember(const QpResult& res, const Vector& lb, const Vector& ub) {
    const Index n = H.rows();
    warm.z = res.z;
    warm.active.assign(n, 0);
    for (Index i = 0; i < n; ++i) warm.active[i] = res.z[i] >= ub[i] ? 1 : res.z[i] <= lb[i] ? -1 : 0;
    warm.rows.clear();
    for (size_t b = 0; b < res.row_duals.size(); ++b)
      for (Index r = 0; r < res.row_duals[b].size(); ++r)
        if (res.row_duals[b][r] != 0)
          warm.rows.push_back({static_cast<int>(b), r, res.row_duals[b][r] > 0 ? 1 : -1});
    warm.valid = true;
  }

  bool block_phase(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                   const QpSettings& settings, SubsetCholesky& chol, BlockState& last,
                   QpResult& res, bool use_warm) const {
    const Index n = H.rows();
    Vector z = z_unconstrained.cwiseMax(lb).cwiseMin(ub);
    std::vector<Constraint> W;
    Matrix E(0, n);
    Vector e(0), y;
    std::vector<int> active(n);
    for (Index i = 0; i < n; ++i)
      active[i] = z_unconstrained[i] > ub[i] ? 1 : z_unconstrained[i] < lb[i] ? -1 : 0;
    std::vector<std::vector<char>> in_w(blocks.size());
    for (size_t b = 0; b < blocks.size(); ++b) in_w[b].assign(blocks[b].lo.size(), 0);
    if (use_warm) {
      z = warm.z.cwiseMax(lb).cwiseMin(ub);
      active = warm.active;
      for (const Constraint& c : warm.rows) {
        const RowBlock& blk = blocks[c.block];
        const Index k = E.rows();
        E.conservativeResize(k + 1, n);
        e.conservativeResize(k + 1);
        E.row(k) = c.sign * blk.rows->row(c.index);
        e[k] = c.sign > 0 ? blk.hi[c.index] : -blk.lo[c.index];
        W.push_back(c);
        in_w[c.block][c.index] = 1;
      }
      y = Vector::Zero(E.rows());
    }
    RowCandidates cand(blocks, n);
    UnitSolves units(L);
    PdasContext ctx{L, z_unconstrained, chol, units};
    const double dual_tol = settings.dual_tol * std::max(1.0, g.lpNorm<Eigen::Infinity>());
    for (int round = 0; round < settings.max_block_rounds; ++round) {
      if (!pdas(H, g, lb, ub, E, e, z, y, active, settings.pdas_max_iter,
                settings.pdas_dual_scale, ctx, res.iterations))
        return false;
      Index worst = -1;
      for (Index j = 0; j < y.size(); ++j)
        if (y[j] < -dual_tol && (worst < 0 || y[j] < y[worst])) worst = j;
      if (worst >= 0) {
        in_w[W[worst].block][W[worst].index] = 0;
        W.erase(W.begin() + worst);
        const Index m = E.rows();
        for (Index j = worst; j + 1 < m; ++j) {
          E.row(j) = E.row(j + 1);
          e[j] = e[j + 1];
          y[j] = y[j + 1];
        }
        E.conservativeResize(m - 1, n);
        e.conservativeResize(m - 1);
        y.conservativeResize(m - 1);
        continue;
      }
      last = {z, active, W, y, true};
      // The most violated candidate joins W; when none is violated, a full check.
      const auto excluded = [&in_w](int b, Index r) { return in_w[b][r] != 0; };
      Constraint join{};
      double best = 0;
      bool found = cand.most_violated(z, settings.row_violation_tol, excluded, best, join);
      if (!found) {
        ++res.row_checks;
        cand.full_check(z, settings.row_violation_tol, excluded);
        found = cand.most_violated(z, settings.row_violation_tol, excluded, best, join);
      }
      if (found) {
        const RowBlock& blk = blocks[join.block];
        const Index k = E.rows();
        E.conservativeResize(k + 1, n);
        e.conservativeResize(k + 1);
        y.conservativeResize(k + 1);
        E.row(k) = join.sign * blk.rows->row(join.index);
        e[k] = join.sign > 0 ? blk.hi[join.index] : -blk.lo[join.index];
        y[k] = 0;
        W.push_back(join);
        in_w[join.block][join.index] = 1;
        continue;
      }
      res.status = QpStatus::Solved;
      res.z = z;
      Vector grad = H * z + g;
      if (E.rows() > 0) grad.noalias() += E.transpose() * y;
      for (Index i = 0; i < n; ++i)
        if (active[i] != 0) {
          res.box_duals[i] = -grad[i];
          ++res.active_bounds;
        }
      for (size_t j = 0; j < W.size(); ++j)
        res.row_duals[W[j].block][W[j].index] = W[j].sign * y[static_cast<Index>(j)];
      res.active_rows = static_cast<int>(W.size());
      finish(H, g, lb, ub, blocks, res);
      return true;
    }
    return false;
  }
};

QpSolver::QpSolver(const Matrix& H, const Vector& g) : impl_(std::make_unique<Impl>(H, g)) {}
QpSolver::~QpSolver() = default;

QpResult QpSolver::solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                         const QpSettings& settings) {
  const Matrix& H = impl_->H;
  const Vector& g = impl_->g;
  const Index n = H.rows();
  QpResult res;
  res.row_duals.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) res.row_duals[b] = Vector::Zero(blocks[b].lo.size());
  res.box_duals = Vector::Zero(n);
  res.z = Vector::Zero(n);
  if (!impl_->finite) {
    res.status = QpStatus::NotFinite;
    return res;
  }
  if (!impl_->factored) {
    res.status = QpStatus::Failed;  // H is not numerically positive definite
    return res;
  }
  Index outside = 0;
  for (Index i = 0; i < n; ++i)
    outside += impl_->z_unconstrained[i] > ub[i] || impl_->z_unconstrained[i] < lb[i];

  SubsetCholesky chol(H);
  BlockState last;
  if (settings.max_block_rounds > 0 &&
      static_cast<double>(outside) > settings.box_pass_fraction * static_cast<double>(n)) {
    res.used_box_pass = true;
    // From the previous solve's active sets if there is one, else (or if that fails) cold.
    bool solved = impl_->warm.valid &&
                  impl_->block_phase(lb, ub, blocks, settings, chol, last, res, true);
    if (!solved) {
      last = BlockState{};
      solved = impl_->block_phase(lb, ub, blocks, settings, chol, last, res, false);
    }
    if (solved) {
      impl_->remember(res, lb, ub);
      return res;
    }
  }
  // Exact phase: from the block phase's last restricted KKT point, or from the unconstrained
  // minimiser.
  Vector z;
  std::vector<int> fixed(n, 0);
  std::vector<Constraint> rows;
  Vector u;
  if (last.valid) {
    z = last.z;
    fixed = last.active;
    rows = last.rows;
    u = last.y;
    std::vector<char> is_free(n);
    std::vector<Index> free_sorted;
    for (Index i = 0; i < n; ++i)
      if ((is_free[i] = fixed[i] == 0)) free_sorted.push_back(i);
    if (!move_factor(chol, is_free, free_sorted)) {
      res.status = QpStatus::Failed;
      return res;
    }
  } else {
    z = impl_->z_unconstrained;
    if (chol.size() != n) chol.assign_full(impl_->L);
  }
  DualActiveSet das(H, g, lb, ub, blocks, settings, fixed, chol, z, rows, u);
  int budget = settings.max_iterations;
  res.status = das.run(last.valid, budget, res.row_checks);
  res.iterations += settings.max_iterations - std::max(budget, 0);
  if (res.status != QpStatus::Solved) {
    res.z = z.allFinite() ? Vector(z.cwiseMax(lb).cwiseMin(ub)) : Vector::Zero(n);
    return res;
  }
  // Duals: rows of W enter with y = sign·u; the box duals close the Lagrangian on A.
  Vector grad = H * z + g;
  for (size_t j = 0; j < das.active_rows().size(); ++j) {
    const Constraint& c = das.active_rows()[j];
    const double y = c.sign * das.row_multipliers()[static_cast<Index>(j)];
    grad.noalias() += y * blocks[c.block].rows->row(c.index).transpose();
    res.row_duals[c.block][c.index] = y;
  }
  res.active_rows = static_cast<int>(das.active_rows().size());
  for (Index i = 0; i < n; ++i)
    if (das.fixed()[i] != 0) {
      res.box_duals[i] = -grad[i];
      ++res.active_bounds;
    }
  res.z = z;
  finish(H, g, lb, ub, blocks, res);
  impl_->remember(res, lb, ub);
  return res;
}

QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const QpSettings& settings) {
  QpSolver solver(H, g);
  return solver.solve(lb, ub, blocks, settings);
}

}  // namespace hygipo
