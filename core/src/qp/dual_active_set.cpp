#include "dual_active_set.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>

namespace hygipo::qp_detail {

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();
}  // namespace

void DualActiveSetWorkspace::begin(Index n, const std::vector<RowBlock>& blocks,
                                   Index initial_rows) {
  for (Vector* v : {&w, &w_perp, &dz_free, &dz_full, &rate, &z_fixed, &hz, &reduced_rhs, &grad,
                    &hdz_all, &added_normal})
    if (v->size() != n) v->resize(n);
  const Index capacity = std::max(kInitialRowCapacity, 2 * initial_rows);
  if (U.rows() != n || U.cols() < capacity) U.resize(n, capacity);
  if (normals_t.cols() != n || normals_t.rows() < capacity) normals_t.resize(capacity, n);
  row_sign.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b)
    row_sign[b].assign(static_cast<size_t>(blocks[b].lo.size()), 0);
  rows.clear();
  rows.reserve(static_cast<size_t>(capacity));
  fixed_idx.reserve(static_cast<size_t>(n));
  release.reserve(static_cast<size_t>(n));
  candidates.begin(blocks, n);
}

DualActiveSetWorkspace::Gram& DualActiveSetWorkspace::gram(Index q) {
  if (static_cast<Index>(grams.size()) <= q) grams.resize(static_cast<size_t>(q) + 1);
  auto& entry = grams[static_cast<size_t>(q)];
  if (!entry) {
    entry = std::make_unique<Gram>(q);
  }
  return *entry;
}

namespace {

/// Eigen's blocking of a matrix product with its packing buffers taken from `packed_lhs` and
/// `packed_rhs` (grown as needed) instead of allocated per product; the block sizes are
/// Eigen's own for these dimensions, so the product is computed exactly as Eigen computes it.
class BorrowedGemmBlocking : public Eigen::internal::level3_blocking<double, double> {
 public:
  BorrowedGemmBlocking(Index rows, Index cols, Index depth, Vector& packed_lhs,
                       Vector& packed_rhs) {
    m_mc = rows;
    m_nc = cols;
    m_kc = depth;
    Eigen::internal::computeProductBlockingSizes<double, double, 1>(m_kc, m_mc, m_nc, Index{1});
    if (packed_lhs.size() < m_mc * m_kc) packed_lhs.resize(m_mc * m_kc);
    if (packed_rhs.size() < m_kc * m_nc) packed_rhs.resize(m_kc * m_nc);
    m_blockA = packed_lhs.data();
    m_blockB = packed_rhs.data();
  }
};

/// gram = UᵀU for the nf×q block U of a column-major matrix, bitwise as
/// `gram.noalias() = U.transpose() * U` but with the packing buffers of the workspace: Eigen's
/// product takes its coefficient-wise or matrix-vector paths (which allocate nothing) for small
/// or single-column shapes, and otherwise its blocked kernel, which allocates its packing buffers
/// on the heap once they exceed EIGEN_STACK_ALLOCATION_LIMIT.
template <class Block>
void gram_product(const Block& U, Matrix& gram, Vector& packed_lhs, Vector& packed_rhs) {
  const Index nf = U.rows(), q = U.cols();
  if (nf + 2 * q < EIGEN_GEMM_TO_COEFFBASED_THRESHOLD || nf == 0 || q <= 1) {
    gram.noalias() = U.transpose() * U;
    return;
  }
  gram.setZero();
  BorrowedGemmBlocking blocking(q, q, nf, packed_lhs, packed_rhs);
  // Uᵀ is row-major with U's outer stride; the result is column-major.
  Eigen::internal::general_matrix_matrix_product<Index, double, Eigen::RowMajor, false, double,
                                                 Eigen::ColMajor, false, Eigen::ColMajor, 1>::
      run(q, q, nf, U.data(), U.outerStride(), U.data(), U.outerStride(), gram.data(), 1,
          gram.outerStride(), 1.0, blocking, nullptr);
}

/// Grows a row-quantity vector (multipliers and their steps) to hold `size` entries,
/// keeping its contents.
void reserve_rows(Vector& v, Index size) {
  if (v.size() < size) v.conservativeResize(std::max<Index>(size, 2 * v.size()));
}

}  // namespace

DualActiveSet::DualActiveSet(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                             const std::vector<RowBlock>& blocks, const QpSettings& settings,
                             const std::vector<int>& fixed, SubsetCholesky& chol, Vector& z,
                             const std::vector<Constraint>& rows, const Eigen::Ref<const Vector>& u,
                             DualActiveSetWorkspace& workspace)
    : H_(H), g_(g), lb_(lb), ub_(ub), blocks_(blocks), s_(settings), ws_(workspace),
      sigma_(workspace.sigma), chol_(chol), z_(z), n_(H.rows()), U_(workspace.U),
      rows_(workspace.rows), u_(workspace.u), grad_(workspace.grad),
      row_sign_(workspace.row_sign), cand_(workspace.candidates), w_(workspace.w) {
  ws_.begin(n_, blocks, static_cast<Index>(rows.size()));
  sigma_.assign(fixed.begin(), fixed.end());
  for (size_t j = 0; j < rows.size(); ++j) {
    normal_on_free(rows[j]);
    auto w = w_.head(nf_());
    chol_.lower().solveInPlace(w);
    U_.col(static_cast<Index>(j)).head(nf_()) = w;
    set_normal_row(static_cast<Index>(j), rows[j]);
    rows_.push_back(rows[j]);
    row_sign_[rows[j].block][rows[j].index] = static_cast<char>(rows[j].sign);
  }
  const auto q = static_cast<Index>(rows.size());
  reserve_rows(u_, std::max<Index>(q, kInitialRowCapacity));
  u_.head(q) = u.cwiseMax(0.0);
}

QpFailure DualActiveSet::run(bool z_is_minimiser, int& iterations, int& row_checks) {
  if (!z_is_minimiser) {
    if (!set_reduced_minimiser()) return QpFailure::NonFiniteIterate;
    // Fixed variables whose multipliers are negative are released (A only shrinks).
    while (true) {
      // ∂_i f = (Hz + g)_i, in ws_.hz.
      Vector& grad = ws_.hz;
      grad.noalias() = H_ * z_;
      grad += g_;
      std::vector<Index>& release = ws_.release;
      release.clear();
      for (Index i = 0; i < n_; ++i)
        if (sigma_[i] != 0 && -sigma_[i] * grad[i] < 0) release.push_back(i);
      if (release.empty()) break;
      double lambda = 0;
      for (Index i : release) {
        if (--iterations < 0) return QpFailure::IterationLimit;
        if (!chol_.append(i, lambda)) return QpFailure::ReducedNotPositiveDefinite;
        sigma_[i] = 0;
      }
      if (!set_reduced_minimiser()) return QpFailure::NonFiniteIterate;
    }
  }
  set_lagrangian_gradient();
  bool checked = false;
  while (true) {
    Constraint p{};
    if (!most_violated(p)) {
      if (checked || full_row_check(row_checks)) return QpFailure::None;
      checked = true;
      continue;
    }
    checked = false;
    const QpFailure failure = add(p, iterations);
    if (failure != QpFailure::None) return failure;
  }
}

bool DualActiveSet::set_reduced_minimiser() {
  const std::vector<Index>& F = chol_.free();
  Vector& z_fixed = ws_.z_fixed;
  z_fixed = z_;
  for (Index i : F) z_fixed[i] = 0;
  Vector& hz = ws_.hz;
  hz.noalias() = H_ * z_fixed;
  auto r = ws_.reduced_rhs.head(nf_());
  for (Index a = 0; a < nf_(); ++a) r[a] = -g_[F[a]] - hz[F[a]];
  chol_.solve_in_place(r);
  for (Index a = 0; a < nf_(); ++a) z_[F[a]] = r[a];
  return z_.allFinite();
}

double DualActiveSet::normal_entry(const Constraint& c, Index i) const {
  if (c.block < 0) return i == c.index ? c.sign : 0.0;
  return c.sign * (*blocks_[c.block].rows)(c.index, i);
}

void DualActiveSet::normal_on_free(const Constraint& c) {
  const std::vector<Index>& F = chol_.free();
  auto v = w_.head(nf_());
  if (c.block < 0) {
    v.setZero();
    v[chol_.pos(c.index)] = c.sign;
  } else {
    const auto row = blocks_[c.block].rows->row(c.index);
    for (Index a = 0; a < nf_(); ++a) v[a] = c.sign * row[F[a]];
  }
}

double DualActiveSet::violation(const Constraint& c) const {
  if (c.block < 0) {
    const Index i = c.index;
    return c.sign > 0 ? z_[i] - ub_[i] : lb_[i] - z_[i];
  }
  const RowBlock& blk = blocks_[c.block];
  const double cz = blk.rows->row(c.index).dot(z_);
  return c.sign > 0 ? cz - blk.hi[c.index] : blk.lo[c.index] - cz;
}

bool DualActiveSet::most_violated(Constraint& p) {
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

bool DualActiveSet::full_row_check(int& row_checks) {
  ++row_checks;
  const auto in_w = [this](int b, Index r) { return row_sign_[b][r] != 0; };
  return cand_.full_check(z_, s_.row_violation_tol, in_w);
}

bool DualActiveSet::free_variable(Index i, const Constraint& p) {
  double lambda = 0;
  const Index nf = nf_(), q = q_();
  if (!chol_.append(i, lambda)) return false;
  const auto l = chol_.border();
  for (Index j = 0; j < q; ++j)
    U_(nf, j) = (normal_entry(rows_[j], i) - l.dot(U_.col(j).head(nf))) / lambda;
  const double wi = (normal_entry(p, i) - l.dot(w_.head(nf))) / lambda;
  w_[nf] = wi;
  sigma_[i] = 0;
  return true;
}

void DualActiveSet::fix_variable(Index i, int sign) {
  chol_.remove(i, &U_, q_());
  sigma_[i] = sign;
  z_[i] = sign > 0 ? ub_[i] : lb_[i];
}

void DualActiveSet::set_normal_row(Index j, const Constraint& c) {
  Matrix& nt = ws_.normals_t;
  if (j >= nt.rows()) nt.conservativeResize(std::max<Index>(2 * nt.rows(), j + 1), n_);
  const auto row = blocks_[c.block].rows->row(c.index);
  for (Index i = 0; i < n_; ++i) nt(j, i) = c.sign * row[i];
}

void DualActiveSet::remove_row(Index j) {
  const Index q = q_(), nf = nf_();
  row_sign_[rows_[j].block][rows_[j].index] = 0;
  for (Index c = j; c + 1 < q; ++c) U_.col(c).head(nf) = U_.col(c + 1).head(nf);
  Matrix& nt = ws_.normals_t;
  for (Index i = 0; i < n_; ++i)
    for (Index c = j; c + 1 < q; ++c) nt(c, i) = nt(c + 1, i);
  for (Index c = j; c + 1 < q; ++c) u_[c] = u_[c + 1];
  rows_.erase(rows_.begin() + j);
}

void DualActiveSet::set_lagrangian_gradient() {
  // Only the fixed variables' entries are read (their implicit multipliers); a variable that
  // becomes fixed later gets its entry then.
  if (std::all_of(sigma_.begin(), sigma_.end(), [](int s) { return s == 0; })) return;
  grad_.noalias() = H_ * z_;
  grad_ += g_;
  for (Index j = 0; j < q_(); ++j)
    for (Index i = 0; i < n_; ++i)
      if (sigma_[i] != 0) grad_[i] += u_[j] * normal_entry(rows_[j], i);
}

QpFailure DualActiveSet::add(const Constraint& p, int& iterations) {
  normal_on_free(p);
  chol_.lower().solveInPlace(w_.head(nf_()));
  double u_p = 0;
  // Implicit multipliers of A, u_i = −σ_i ∂_iℒ, ∂ℒ = Hz + g + Σ_W u_w n_w + u_p n_p, advanced
  // along the step with their rates d∂ℒ/dt = H dz + Σ_W du_w n_w + n_p.
  std::vector<Index>& fixed_idx = ws_.fixed_idx;
  fixed_idx.clear();
  for (Index i = 0; i < n_; ++i)
    if (sigma_[i] != 0) fixed_idx.push_back(i);
  Vector& grad = grad_;
  Vector& rate = ws_.rate;
  Vector& dz_full = ws_.dz_full;
  Vector& hdz_all = ws_.hdz_all;
  // n_p over all variables: a bound's normal is e_i (i free while p is added, so 0 on A).
  Vector& p_normal = ws_.added_normal;
  if (p.block >= 0) {
    const auto row = blocks_[p.block].rows->row(p.index);
    for (Index i = 0; i < n_; ++i) p_normal[i] = p.sign * row[i];
  }
  const auto p_entry = [&](Index i) { return p.block < 0 ? normal_entry(p, i) : p_normal[i]; };
  while (true) {
    if (--iterations < 0) return QpFailure::IterationLimit;
    const Index nf = nf_(), q = q_();
    const std::vector<Index>& F = chol_.free();
    // du = −S⁻¹Uᵀw, w⊥ = w + U du, with one refinement step (near-parallel rows).
    const auto w = w_.head(nf);
    auto w_perp = ws_.w_perp.head(nf);
    w_perp = w;
    reserve_rows(ws_.du, q);
    auto du = ws_.du.head(q);
    if (q > 0) {
      const auto U = U_.topLeftCorner(nf, q);
      DualActiveSetWorkspace::Gram& gram = ws_.gram(q);
      gram_product(U, gram.product, ws_.gemm_packed_lhs, ws_.gemm_packed_rhs);
      Eigen::LDLT<Matrix>& S = gram.ldlt;
      S.compute(gram.product);
      reserve_rows(ws_.gram_rhs, q);
      reserve_rows(ws_.gram_solution, q);
      reserve_rows(ws_.correction, q);
      auto rhs = ws_.gram_rhs.head(q);
      auto solution = ws_.gram_solution.head(q);
      rhs.noalias() = U.transpose() * w;
      solution = S.solve(rhs);
      du = -solution;
      w_perp.noalias() += U * du;
      rhs.noalias() = U.transpose() * w_perp;
      solution = S.solve(rhs);
      auto corr = ws_.correction.head(q);
      corr = -solution;
      du += corr;
      w_perp.noalias() += U * corr;
    }
    const double rho2 = w_perp.squaredNorm();
    const bool dependent = std::sqrt(rho2) <= s_.dependence_tol * w.norm();
    auto dz_free = ws_.dz_free.head(nf);
    dz_free.setZero();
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
      // (H dz)_i = Σ_F H(i, F_a) dz_a, summed in the order of F. With |F| < n/2 (so most
      // variables fixed): the |F| columns H(·, F_a), read contiguously, accumulated into every
      // i at once (H symmetric, so each term is the one the gathered sum over column i would
      // add, in the same order). Otherwise a dot product of column i with dz per fixed i.
      const bool by_free_columns = 2 * nf < n_;
      if (by_free_columns) {
        hdz_all.setZero();
        double* out = hdz_all.data();
        for (Index a = 0; a < nf; ++a) {
          const double* col = H_.col(F[a]).data();
          const double d = dz_free[a];
          for (Index i = 0; i < n_; ++i) out[i] += col[i] * d;
        }
      } else {
        dz_full.setZero();
        for (Index a = 0; a < nf; ++a) dz_full[F[a]] = dz_free[a];
      }
      for (Index i : fixed_idx) {
        const double hdz = by_free_columns ? hdz_all[i] : H_.col(i).dot(dz_full);
        double r = hdz + p_entry(i);
        const double* normals_i = ws_.normals_t.col(i).data();  // W's normals at i
        for (Index j = 0; j < q; ++j) r += du[j] * normals_i[j];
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
    if (!std::isfinite(t_dual) && !std::isfinite(t_primal)) return QpFailure::InfeasibleConstraints;
    const double t = std::min(t_dual, t_primal);
    if (!dependent && t > 0)
      for (Index a = 0; a < nf; ++a) z_[F[a]] += t * dz_free[a];
    if (q > 0) u_.head(q) += t * du;
    u_p += t;
    for (Index i : fixed_idx) grad[i] += t * rate[i];
    if (!std::isfinite(u_p) || !z_.allFinite()) return QpFailure::NonFiniteIterate;
    if (!dependent && t_primal <= t_dual) {
      if (p.block < 0) {
        fix_variable(p.index, p.sign);
        grad_[p.index] = -p.sign * u_p;  // its multiplier is u_p
      } else {
        if (q >= U_.cols()) U_.conservativeResize(n_, 2 * U_.cols());
        U_.col(q).head(nf) = w;
        set_normal_row(q, p);
        reserve_rows(u_, q + 1);
        u_[q] = u_p;
        rows_.push_back(p);
        row_sign_[p.block][p.index] = static_cast<char>(p.sign);
      }
      return QpFailure::None;
    }
    if (drop_kind == 1) {
      remove_row(drop);
    } else {
      if (!free_variable(drop, p)) return QpFailure::ReducedNotPositiveDefinite;
      fixed_idx.erase(std::find(fixed_idx.begin(), fixed_idx.end(), drop));
    }
  }
}

}  // namespace hygipo::qp_detail
