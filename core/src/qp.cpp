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
    Matrix S(nf, nf);
    for (Index b = 0; b < nf; ++b)
      for (Index a = b; a < nf; ++a) S(a, b) = H_(free_[a], free_[b]);
    Eigen::LLT<Eigen::Ref<Matrix>> llt(S);
    if (llt.info() != Eigen::Success) return false;
    L_.topLeftCorner(nf, nf).triangularView<Eigen::Lower>() = S;
    return true;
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

/// Brings the factor from its free set to `target` (any order), by updates when few indices
/// change and by a fresh factorization otherwise.
bool move_factor(SubsetCholesky& chol, const std::vector<char>& is_free_target,
                 const std::vector<Index>& target) {
  const Index n = static_cast<Index>(is_free_target.size());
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
  (void)n;
  return true;
}

/// Primal-dual active-set method (Hintermüller, Ito & Kunisch 2002) for the box problem with
/// equality rows,  min ½zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub,  E z = e.
/// With μ = −(Hz + g + Eᵀy), index i is active at ub when z_i + cμ_i > ub_i (at lb when < lb_i);
/// each iteration solves the equality-constrained problem on the free set F,
///   [H_FF  E_Fᵀ] [z_F]   [−g_F − H_FA z_A]
///   [E_F   0   ] [y  ] = [e − E_A z_A    ],
/// by the Cholesky factor of H_FF (updated as F changes) and the Schur complement. A fixed
/// point satisfies the KKT conditions. `active` holds σ per variable (+1 ub, −1 lb, 0 free).
/// Returns false when the active set does not settle within max_iter or the rows cannot be
/// met with the fixed variables (Schur complement numerically singular).
bool pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub, const Matrix& E,
          const Vector& e, Vector& z, Vector& y, std::vector<int>& active, int max_iter,
          double c_scale, SubsetCholesky& chol, int& iterations) {
  const Index n = H.rows(), nw = E.rows();
  const double c = c_scale / std::max(H.diagonal().mean(), 1e-300);
  if (y.size() != nw) y = Vector::Zero(nw);
  Vector mu = -(H * z + g);
  if (nw > 0) mu.noalias() -= E.transpose() * y;
  for (Index i = 0; i < n; ++i)
    if (active[i] == 0) mu[i] = 0;
  std::vector<int> next(n);
  std::vector<char> is_free(n);
  std::vector<Index> free_sorted;
  for (int it = 0; it < max_iter; ++it) {
    ++iterations;
    for (Index i = 0; i < n; ++i) {
      const double trial = z[i] + c * mu[i];
      next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
    }
    if (it > 0 && next == active) return true;
    active = next;
    free_sorted.clear();
    Vector z_fixed = Vector::Zero(n);
    for (Index i = 0; i < n; ++i) {
      is_free[i] = active[i] == 0;
      if (active[i] == 0)
        free_sorted.push_back(i);
      else
        z[i] = z_fixed[i] = active[i] > 0 ? ub[i] : lb[i];
    }
    if (free_sorted.empty() && nw > 0) return false;
    if (!move_factor(chol, is_free, free_sorted)) return false;
    const Index nf = chol.size();
    const std::vector<Index>& F = chol.free();
    if (nf > 0) {
      const Vector hz_fixed = H * z_fixed;  // H_·A z_A
      Vector zf(nf);
      for (Index a = 0; a < nf; ++a) zf[a] = -g[F[a]] - hz_fixed[F[a]];
      chol.solve_in_place(zf);
      if (nw > 0) {
        // Z = H_FF⁻¹E_Fᵀ, S = E_F Z, y = S⁻¹(E_F H_FF⁻¹ r1 − r2), z_F = H_FF⁻¹r1 − Z y.
        Matrix Z(nf, nw);
        for (Index a = 0; a < nf; ++a) Z.row(a) = E.col(F[a]).transpose();
        const Matrix Ef = Z.transpose();
        chol.lower().solveInPlace(Z);
        const Matrix S = Z.transpose() * Z;
        chol.upper().solveInPlace(Z);
        Eigen::LLT<Matrix> schur(S);
        if (schur.info() != Eigen::Success) return false;
        const Vector d = schur.matrixLLT().diagonal();
        if (d.minCoeff() <= 1e-7 * d.maxCoeff()) return false;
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
        chol_(chol), z_(z), n_(H.rows()) {
    in_cand_.resize(blocks.size());
    row_sign_.resize(blocks.size());
    for (size_t b = 0; b < blocks.size(); ++b) {
      in_cand_[b].assign(blocks[b].lo.size(), 0);
      row_sign_[b].assign(blocks[b].lo.size(), 0);
    }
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
    if (!cand_.empty()) {
      const Vector values = cand_rows_ * z_;
      for (size_t c = 0; c < cand_.size(); ++c) {
        const auto [b, row] = cand_[c];
        if (row_sign_[b][row] != 0) continue;
        const RowBlock& blk = blocks_[b];
        const double cz = values[static_cast<Index>(c)];
        const double up = cz - blk.hi[row], down = blk.lo[row] - cz;
        const double scale = cand_norm_[c];
        if (up > s_.row_violation_tol && up / scale > best)
          best = up / scale, p = {b, row, 1}, found = true;
        if (down > s_.row_violation_tol && down / scale > best)
          best = down / scale, p = {b, row, -1}, found = true;
      }
    }
    return found;
  }

  /// Evaluates every row at z; the peak of each run of violated time steps becomes a candidate.
  /// True when no row is violated.
  bool full_row_check(int& row_checks) {
    ++row_checks;
    bool clean = true;
    for (size_t b = 0; b < blocks_.size(); ++b) {
      const RowBlock& blk = blocks_[b];
      const Index m = blk.lo.size();
      if (m == 0) continue;
      const Vector cz = (*blk.rows) * z_;
      Vector viol(m);
      for (Index r = 0; r < m; ++r) {
        viol[r] = row_sign_[b][r] != 0 ? 0.0 : std::max(cz[r] - blk.hi[r], blk.lo[r] - cz[r]);
        if (viol[r] > s_.row_violation_tol) clean = false;
      }
      const Index stride = blk.stride > 0 ? blk.stride : m;
      for (Index c = 0; c < stride; ++c) {
        Index best = -1;
        for (Index r = c;; r += stride) {
          const bool on = r < m && viol[r] > s_.row_violation_tol;
          if (on && (best < 0 || viol[r] > viol[best])) best = r;
          if ((!on || blk.stride <= 0) && best >= 0) {
            if (!in_cand_[b][best]) add_candidate(static_cast<int>(b), best);
            best = -1;
          }
          if (r >= m) break;
        }
      }
    }
    return clean;
  }

  void add_candidate(int b, Index row) {
    in_cand_[b][row] = 1;
    const auto k = static_cast<Index>(cand_.size());
    cand_rows_.conservativeResize(k + 1, n_);
    cand_rows_.row(k) = blocks_[b].rows->row(row);
    cand_.push_back({b, row});
    cand_norm_.push_back(std::max(cand_rows_.row(k).norm(), 1e-300));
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

  /// Adds violated constraint p, releasing constraints on the way. Solved = p joined.
  QpStatus add(const Constraint& p, int& iterations) {
    Vector w = normal_on_free(p);
    chol_.lower().solveInPlace(w);
    double u_p = 0;
    std::vector<Index> fixed_idx;
    Matrix zd(n_, 2);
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
      // Implicit multipliers of A and their rates: u_i = −σ_i ∂_iℒ with
      // ∂ℒ = Hz + g + Σ_W u_w n_w + u_p n_p and d∂ℒ/dt = H dz + Σ_W du_w n_w + n_p.
      fixed_idx.clear();
      for (Index i = 0; i < n_; ++i)
        if (sigma_[i] != 0) fixed_idx.push_back(i);
      if (!fixed_idx.empty()) {
        zd.col(0) = z_;
        zd.col(1).setZero();
        for (Index a = 0; a < nf; ++a) zd(F[a], 1) = dz_free[a];
        const Matrix hzd = H_ * zd;  // one pass over H for H z and H dz
        for (Index i : fixed_idx) {
          double grad = hzd(i, 0) + g_[i] + u_p * normal_entry(p, i);
          double rate = hzd(i, 1) + normal_entry(p, i);
          for (Index j = 0; j < q; ++j) {
            const double nij = normal_entry(rows_[j], i);
            grad += u_[j] * nij;
            rate += du[j] * nij;
          }
          const double u_i = std::max(-sigma_[i] * grad, 0.0), r_i = -sigma_[i] * rate;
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
      if (!std::isfinite(u_p) || !z_.allFinite()) return QpStatus::NotFinite;
      if (!dependent && t_primal <= t_dual) {
        if (p.block < 0) {
          fix_variable(p.index, p.sign);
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
      } else if (!free_variable(drop, w, p)) {
        return QpStatus::Failed;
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
  std::vector<std::vector<char>> in_cand_, row_sign_;
  std::vector<std::pair<int, Index>> cand_;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> cand_rows_;
  std::vector<double> cand_norm_;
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

/// The most violated row at z (per unit row norm) not yet in W; false if none.
bool most_violated_row(const std::vector<RowBlock>& blocks,
                       const std::vector<std::vector<char>>& in_w, const Vector& z,
                       double tol, Constraint& out) {
  double best = 0;
  bool found = false;
  for (size_t b = 0; b < blocks.size(); ++b) {
    const RowBlock& blk = blocks[b];
    const Index m = blk.lo.size();
    if (m == 0) continue;
    const Vector cz = (*blk.rows) * z;
    for (Index r = 0; r < m; ++r) {
      if (in_w[b][r]) continue;
      const double up = cz[r] - blk.hi[r], down = blk.lo[r] - cz[r];
      const double v = std::max(up, down);
      if (v <= tol) continue;
      const double scaled = v / std::max(blk.rows->row(r).norm(), 1e-300);
      if (scaled > best) best = scaled, out = {static_cast<int>(b), r, up >= down ? 1 : -1},
                         found = true;
    }
  }
  return found;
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
  bool block_phase(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                   const QpSettings& settings, SubsetCholesky& chol, BlockState& last,
                   QpResult& res) const {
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
    const double dual_tol = settings.dual_tol * std::max(1.0, g.lpNorm<Eigen::Infinity>());
    for (int round = 0; round < settings.max_block_rounds; ++round) {
      if (!pdas(H, g, lb, ub, E, e, z, y, active, settings.pdas_max_iter,
                settings.pdas_dual_scale, chol, res.iterations))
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
      ++res.row_checks;
      Constraint join{};
      if (most_violated_row(blocks, in_w, z, settings.row_violation_tol, join)) {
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
  chol.assign_full(impl_->L);
  BlockState last;
  if (settings.max_block_rounds > 0 &&
      static_cast<double>(outside) > settings.box_pass_fraction * static_cast<double>(n)) {
    res.used_box_pass = true;
    if (impl_->block_phase(lb, ub, blocks, settings, chol, last, res)) return res;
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
  return res;
}

QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const QpSettings& settings) {
  QpSolver solver(H, g);
  return solver.solve(lb, ub, blocks, settings);
}

}  // namespace hygipo
