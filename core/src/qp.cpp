#include "hygipo/qp.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <limits>
#include <cmath>
#include <proxsuite/proxqp/dense/dense.hpp>

namespace hygipo {

void QpSettings::validate() const {
  if (!(eps_abs > 0)) throw InputError("qp.eps_abs must be > 0 (e.g. 1e-9)");
  if (!(eps_rel >= 0)) throw InputError("qp.eps_rel must be >= 0");
  if (max_iter < 1) throw InputError("qp.max_iter must be >= 1");
  if (max_working_set_rounds < 1) throw InputError("qp.max_working_set_rounds must be >= 1");
  if (fallback_rounds < 1) throw InputError("qp.fallback_rounds must be >= 1");
  if (!(row_violation_tol >= 0)) throw InputError("qp.row_violation_tol must be >= 0");
  if (!(activation_margin >= 0 && activation_margin < 1))
    throw InputError("qp.activation_margin must be in [0, 1)");
  if (pdas_max_iter < 1) throw InputError("qp.pdas_max_iter must be >= 1");
  if (!(pdas_dual_scale > 0)) throw InputError("qp.pdas_dual_scale must be > 0");
  if (!(dual_tol >= 0)) throw InputError("qp.dual_tol must be >= 0");
  if (!(row_penalty > 0)) throw InputError("qp.row_penalty must be > 0");
}

std::string to_string(QpStatus s) {
  switch (s) {
    case QpStatus::Solved: return "solved";
    case QpStatus::MaxIterations: return "max_iterations";
    case QpStatus::WorkingSetLimit: return "working_set_limit";
    case QpStatus::NotFinite: return "not_finite";
    case QpStatus::Failed: return "failed";
  }
  return "unknown";
}

namespace {

struct RowRef {
  int block;
  Index row;
};

/// Primal-dual active-set method (Hintermüller, Ito & Kunisch 2002) for
///   min ½zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub,  lo ≤ C z ≤ hi   (H positive definite, C = the rows of W).
/// With the box multiplier μ = −(Hz + g + Cᵀy) and row multipliers y, index i is active at ub
/// when z_i + cμ_i > ub_i (at lb when < lb_i), row w at hi when C_w z + c_w y_w > hi_w (at lo when
/// < lo_w). Each iteration solves the equality-constrained QP on the active sets,
///   [H_FF  C_RFᵀ] [z_F]   [−g_F − H_FA z_A ]
///   [C_RF  0    ] [y_R] = [b_R − C_RA z_A  ],
/// by Cholesky of H_FF and of the Schur complement. A fixed point of the iteration satisfies the
/// KKT conditions. Returns false when the active sets do not settle or a factorization fails.
/// Cholesky factor of H_FF for the free set it was computed on (reused while F is unchanged).
struct FreeFactor {
  std::vector<Index> free;
  Eigen::LLT<Matrix> llt;
  bool valid = false;
};

bool pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub, const Matrix& C,
          const Vector& lo, const Vector& hi, Vector& z, Vector& y, Vector& mu,
          std::vector<int>& active, int max_iter, double c_scale, FreeFactor& factor,
          int& iterations) {
  const Index n = H.rows(), nw = C.rows();
  const double c = c_scale / std::max(H.diagonal().mean(), 1e-300);
  Vector c_row(nw);
  for (Index w = 0; w < nw; ++w) c_row[w] = c * std::max(C.row(w).squaredNorm(), 1e-300);
  if (y.size() != nw) y = Vector::Zero(nw);
  mu = -(H * z + g);
  if (nw > 0) mu.noalias() -= C.transpose() * y;
  std::vector<int> row_active(nw, 0), next(n), next_row(nw);
  std::vector<Index> free_idx, fixed_idx, rows_idx;
  Matrix Hff, Crf, Z, S;
  Vector r1, r2;
  for (int it = 0; it < max_iter; ++it) {
    iterations = it + 1;
    for (Index i = 0; i < n; ++i) {
      const double trial = z[i] + c * mu[i];
      next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
    }
    const Vector cz = nw > 0 ? Vector(C * z) : Vector();
    for (Index w = 0; w < nw; ++w) {
      const double trial = cz[w] + c_row[w] * y[w];
      next_row[w] = trial > hi[w] ? 1 : trial < lo[w] ? -1 : 0;
    }
    if (it > 0 && next == active && next_row == row_active) return true;
    active = next;
    row_active = next_row;
    free_idx.clear();
    fixed_idx.clear();
    rows_idx.clear();
    for (Index i = 0; i < n; ++i) {
      if (active[i] == 0) {
        free_idx.push_back(i);
      } else {
        z[i] = active[i] > 0 ? ub[i] : lb[i];
        fixed_idx.push_back(i);
      }
    }
    for (Index w = 0; w < nw; ++w)
      if (row_active[w] != 0) rows_idx.push_back(w);
    const auto nf = static_cast<Index>(free_idx.size());
    const auto nr = static_cast<Index>(rows_idx.size());
    y.setZero();
    if (nf > 0) {
      r1.resize(nf);
      for (Index a = 0; a < nf; ++a) {
        double r = -g[free_idx[a]];
        for (Index j : fixed_idx) r -= H(free_idx[a], j) * z[j];
        r1[a] = r;
      }
      if (!factor.valid || factor.free != free_idx) {
        Hff.resize(nf, nf);
        for (Index b = 0; b < nf; ++b)
          for (Index a = 0; a < nf; ++a) Hff(a, b) = H(free_idx[a], free_idx[b]);
        factor.llt.compute(Hff);
        factor.free = free_idx;
        factor.valid = factor.llt.info() == Eigen::Success;
        if (!factor.valid) return false;
      }
      const Eigen::LLT<Matrix>& llt = factor.llt;
      if (nr > 0) {
        Crf.resize(nr, nf);
        r2.resize(nr);
        for (Index q = 0; q < nr; ++q) {
          const Index w = rows_idx[q];
          double fixed_part = 0;
          for (Index j : fixed_idx) fixed_part += C(w, j) * z[j];
          for (Index a = 0; a < nf; ++a) Crf(q, a) = C(w, free_idx[a]);
          r2[q] = (row_active[w] > 0 ? hi[w] : lo[w]) - fixed_part;
        }
        Z = llt.solve(Crf.transpose());  // H_FF⁻¹ C_RFᵀ
        S = Crf * Z;
        // Active rows of neighbouring time steps are nearly parallel, so S is often numerically
        // semi-definite: a relative ridge keeps the factorization defined (the fixed-point
        // test and the final row check still decide exactness).
        S.diagonal().array() += 1e-10 * std::max(S.diagonal().maxCoeff(), 1e-300);
        Eigen::LDLT<Matrix> schur(S);
        if (schur.info() != Eigen::Success) return false;
        const Vector zf0 = llt.solve(r1);
        const Vector yr = schur.solve(Crf * zf0 - r2);
        const Vector zf = zf0 - Z * yr;
        for (Index a = 0; a < nf; ++a) z[free_idx[a]] = zf[a];
        for (Index q = 0; q < nr; ++q) y[rows_idx[q]] = yr[q];
      } else {
        const Vector zf = llt.solve(r1);
        for (Index a = 0; a < nf; ++a) z[free_idx[a]] = zf[a];
      }
    } else if (nr > 0) {
      return false;  // rows active with every variable fixed: leave it to the safe phase
    }
    if (!z.allFinite()) return false;
    mu.noalias() = -(H * z + g);
    if (nw > 0) mu.noalias() -= C.transpose() * y;
    for (Index i : free_idx) mu[i] = 0;
  }
  return false;
}

}  // namespace

QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const Vector& z_warm,
                  const QpSettings& settings) {
  namespace pq = proxsuite::proxqp;
  const Index n = H.rows();
  QpResult res;
  res.row_duals.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) res.row_duals[b] = Vector::Zero(blocks[b].lo.size());
  res.box_duals = Vector::Zero(n);
  res.z = Vector::Zero(n);
  if (!H.allFinite() || !g.allFinite()) {
    res.status = QpStatus::NotFinite;
    return res;
  }
  std::vector<RowRef> working;
  std::vector<std::vector<char>> in_w(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) in_w[b].assign(blocks[b].lo.size(), 0);
  // Adds every row violated (or within the activation margin) at z; returns how many.
  // Adds rows violated at z (beyond the tolerance, or within the activation margin). Rows of a
  // block with a `stride` form sequences r, r + stride, … (one component over time): of each
  // run of consecutive violated rows only the most violated joins W, since neighbours are
  // nearly parallel and one of them usually pulls the others in. Returns how many were added.
  auto grow_working_set = [&](const Vector& zc, double& max_violation) {
    int added = 0;
    max_violation = 0;
    for (size_t b = 0; b < blocks.size(); ++b) {
      const auto& blk = blocks[b];
      const Index m = blk.lo.size();
      if (m == 0) continue;
      const Vector cz = (*blk.rows) * zc;
      Vector viol(m);
      std::vector<char> want(m, 0);
      for (Index r = 0; r < m; ++r) {
        viol[r] = std::max(cz[r] - blk.hi[r], blk.lo[r] - cz[r]);
        max_violation = std::max(max_violation, viol[r]);
        const double range = blk.hi[r] - blk.lo[r];
        const double margin = std::isfinite(range) ? settings.activation_margin * range : 0.0;
        want[r] = !in_w[b][r] && viol[r] > settings.row_violation_tol - margin;
      }
      const Index stride = blk.stride > 0 ? blk.stride : m;
      for (Index c = 0; c < stride; ++c) {
        Index best = -1;
        for (Index r = c; r <= m; r += stride) {
          const bool on = r < m && want[r];
          if (on && (best < 0 || viol[r] > viol[best])) best = r;
          if ((!on || blk.stride <= 0) && best >= 0) {
            in_w[b][best] = 1;
            working.push_back({static_cast<int>(b), best});
            ++added;
            best = -1;
          }
          if (r == m) break;
        }
      }
    }
    return added;
  };

  // Phase 1: PDAS on the box and the rows of W, growing W with the rows violated at its
  // solution. Usually exact and fast: most variables sit at their bounds.
  Vector z = z_warm.cwiseMax(lb).cwiseMin(ub);
  std::vector<int> active;
  double max_violation = 0;
  grow_working_set(z, max_violation);
  bool pdas_ok = false;
  {
    Vector y, mu;
    FreeFactor factor;
    // Total PDAS iterations per solve: when it cycles, every iteration refactors H_FF.
    int pdas_budget = 4 * settings.pdas_max_iter;
    for (int round = 0; round < settings.max_working_set_rounds; ++round) {
      const auto nw = static_cast<Index>(working.size());
      Matrix C(nw, n);
      Vector lo(nw), hi(nw);
      for (Index w = 0; w < nw; ++w) {
        const auto& ref = working[w];
        C.row(w) = blocks[ref.block].rows->row(ref.row);
        lo[w] = blocks[ref.block].lo[ref.row];
        hi[w] = blocks[ref.block].hi[ref.row];
      }
      if (y.size() < nw) y.conservativeResizeLike(Vector::Zero(nw));
      // PDAS can cycle; a different weight c in the activity test usually breaks the cycle.
      const Vector z_round = z, y_round = y;
      pdas_ok = false;
      const std::vector<int> active_round = active;
      // Attempts: warm start with the default weight, then a cold start with a larger weight.
      for (int attempt = 0; attempt < 2 && pdas_budget > 0; ++attempt) {
        const double scale = attempt == 0 ? 1.0 : 10.0;
        z = attempt == 0 ? z_round : Vector::Zero(n).cwiseMax(lb).cwiseMin(ub);
        y = attempt == 0 ? y_round : Vector::Zero(nw);
        active = attempt == 0 ? active_round : std::vector<int>();
        int iters = 0;
        pdas_ok = pdas(H, g, lb, ub, C, lo, hi, z, y, mu, active,
                       std::min(settings.pdas_max_iter, pdas_budget),
                       settings.pdas_dual_scale * scale, factor, iters);
        res.iterations += iters;
        pdas_budget -= iters;
        if (pdas_ok) break;
      }
      res.rounds = round + 1;
      if (!pdas_ok) break;
      if (grow_working_set(z, max_violation) == 0) {
        res.status = QpStatus::Solved;
        res.z = z;
        res.box_duals = mu;
        for (Index w = 0; w < nw; ++w) res.row_duals[working[w].block][working[w].row] = y[w];
        res.working_set = static_cast<int>(nw);
        res.max_row_violation = max_violation;
        res.objective = 0.5 * z.dot(H * z) + g.dot(z);
        return res;
      }
    }
  }
  // PDAS did not settle (or W kept growing): keep its bounds as the starting fixed set.
  res.used_fallback = true;
  z = z.cwiseMax(lb).cwiseMin(ub);
  pdas_ok = false;
  grow_working_set(z, max_violation);

  // Phase 2 (safe): an active-set loop over the fixed variables A (at a bound) and the rows W. The QP
  // restricted to the free variables F, with their box and the rows of W, goes to ProxQP; a
  // fixed variable whose gradient points into the box is freed, violated rows join W. At exit
  // the reduced KKT conditions plus these sign checks are the KKT conditions of the full QP.
  Vector grad(n), y_w;
  double max_slack = 0;
  Vector free_box_duals;  // ProxQP's box duals of the free variables in the last reduced solve
  std::vector<Index> free_idx, fixed_idx;
  const double dual_tol = settings.dual_tol * std::max(1.0, g.lpNorm<Eigen::Infinity>());
  for (int round = 0; round < settings.fallback_rounds; ++round) {
    res.rounds = round + 1;
    free_idx.clear();
    fixed_idx.clear();
    for (Index i = 0; i < n; ++i) (active[i] == 0 ? free_idx : fixed_idx).push_back(i);
    const auto nf = static_cast<Index>(free_idx.size());
    const auto nw = static_cast<Index>(working.size());
    if (pdas_ok && nw == 0 && round == 0) {
      y_w.resize(0);
      free_box_duals = Vector::Zero(nf);  // PDAS free variables are strictly inside
    } else if (nf > 0) {
      // Reduced problem in [z_F, s]: rows of W are softened by slacks s ≥ 0 with the exact
      // penalty ρ·1ᵀs (lo ≤ C z + s, C z − s ≤ hi), so it is feasible whatever the fixed
      // variables; ρ exceeds any multiplier the hard problem needs, so s = 0 whenever the
      // hard problem is feasible with the final fixed set.
      const Index nv = nf + nw;
      Matrix Hr = Matrix::Zero(nv, nv), Cr = Matrix::Zero(2 * nw, nv);
      Vector gr(nv), lr(2 * nw), ur(2 * nw), lbr(nv), ubr(nv), zr(nv);
      for (Index a = 0; a < nf; ++a) {
        const Index i = free_idx[a];
        for (Index b = 0; b < nf; ++b) Hr(a, b) = H(i, free_idx[b]);
        double r = g[i];
        for (Index j : fixed_idx) r += H(i, j) * z[j];
        gr[a] = r;
        lbr[a] = lb[i];
        ubr[a] = ub[i];
        zr[a] = z[i];
      }
      double min_row_norm = std::numeric_limits<double>::infinity();
      for (Index w = 0; w < nw; ++w) {
        const auto& ref = working[w];
        const auto row = blocks[ref.block].rows->row(ref.row);
        min_row_norm = std::min(min_row_norm, row.norm());
        double fixed_part = 0;
        for (Index j : fixed_idx) fixed_part += row[j] * z[j];
        for (Index a = 0; a < nf; ++a) Cr(w, a) = Cr(nw + w, a) = row[free_idx[a]];
        Cr(w, nf + w) = -1.0;
        Cr(nw + w, nf + w) = 1.0;
        // ProxQP wants finite bounds: ±1e20 stands for "none".
        lr[w] = -1e20;
        ur[w] = std::min(blocks[ref.block].hi[ref.row] - fixed_part, 1e20);
        lr[nw + w] = std::max(blocks[ref.block].lo[ref.row] - fixed_part, -1e20);
        ur[nw + w] = 1e20;
        const double viol = std::max({0.0, (Cr.row(w).head(nf) * zr.head(nf)).value() - ur[w],
                                      lr[nw + w] - (Cr.row(w).head(nf) * zr.head(nf)).value()});
        zr[nf + w] = viol;
        lbr[nf + w] = 0.0;
        ubr[nf + w] = 1e20;
      }
      const double rho = settings.row_penalty * std::max(1.0, g.lpNorm<Eigen::Infinity>()) /
                         std::max(min_row_norm, 1e-300);
      gr.tail(nw).setConstant(rho);
      pq::dense::QP<double> qp(nv, 0, 2 * nw, true);
      qp.settings.eps_abs = settings.eps_abs;
      qp.settings.eps_rel = settings.eps_rel;
      qp.settings.max_iter = settings.max_iter;
      qp.settings.verbose = false;
      // The softened problem is feasible by construction; ProxQP's infeasibility test misfires
      // on its ±1e20 one-sided bounds, so it is made unreachable.
      qp.settings.eps_primal_inf = 1e-300;
      qp.settings.initial_guess = pq::InitialGuessStatus::WARM_START;
      qp.init(Hr, gr, proxsuite::nullopt, proxsuite::nullopt, Cr, lr, ur, lbr, ubr);
      // Primal warm start only: ProxQP 0.8's dual warm start with box constraints replaces the
      // dual vector by one of size n_in and then scales its (missing) box part.
      qp.solve(zr, proxsuite::nullopt, proxsuite::nullopt);
      res.iterations += static_cast<int>(qp.results.info.iter);
      const auto status = qp.results.info.status;
      if (!qp.results.x.allFinite()) {
        res.status = QpStatus::NotFinite;
        return res;
      }
      if (status != pq::QPSolverOutput::PROXQP_SOLVED) {
        res.status = status == pq::QPSolverOutput::PROXQP_MAX_ITER_REACHED
                         ? QpStatus::MaxIterations
                         : QpStatus::Failed;
        return res;
      }
      for (Index a = 0; a < nf; ++a) z[free_idx[a]] = qp.results.x[a];
      free_box_duals = qp.results.z.size() == 2 * nw + nv ? Vector(qp.results.z.segment(2 * nw, nf))
                                                           : Vector::Zero(nf);
      max_slack = nw > 0 ? qp.results.x.tail(nw).maxCoeff() : 0.0;
      y_w = qp.results.z.head(nw) + qp.results.z.segment(nw, nw);
    } else {
      y_w = Vector::Zero(nw);  // everything fixed: rows of W are satisfied or get freed below
    }
    // Full gradient of the Lagrangian without the box part.
    grad.noalias() = H * z + g;
    for (Index w = 0; w < static_cast<Index>(y_w.size()); ++w)
      grad.noalias() += y_w[w] * blocks[working[w].block].rows->row(working[w].row).transpose();
    bool changed = false;
    for (Index i : fixed_idx) {
      // At ub the box dual −grad_i must be ≥ 0, at lb ≤ 0; otherwise the variable wants inside.
      if ((active[i] > 0 && grad[i] > dual_tol) || (active[i] < 0 && grad[i] < -dual_tol)) {
        active[i] = 0;
        changed = true;
      }
    }
    if (grow_working_set(z, max_violation) > 0) changed = true;
    if (!changed) {
      res.status = QpStatus::Solved;
      res.box_duals = -grad;  // fixed variables: y_box = −∇
      for (size_t a = 0; a < free_idx.size(); ++a)
        res.box_duals[free_idx[a]] = free_box_duals.size() ? free_box_duals[static_cast<Index>(a)] : 0.0;
      for (Index w = 0; w < static_cast<Index>(y_w.size()); ++w)
        res.row_duals[working[w].block][working[w].row] = y_w[w];
      break;
    }
    res.status = QpStatus::WorkingSetLimit;
  }
  res.z = z;
  res.working_set = static_cast<int>(working.size());
  res.max_row_violation = max_violation;
  res.max_box_violation = std::max(0.0, std::max((z - ub).maxCoeff(), (lb - z).maxCoeff()));
  res.objective = 0.5 * z.dot(H * z) + g.dot(z);
  return res;
}

}  // namespace hygipo
