#include "hygipo/qp.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <limits>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <proxsuite/proxqp/dense/dense.hpp>

namespace hygipo {

void QpSettings::validate() const {
  if (!(eps_abs > 0)) throw InputError("qp.eps_abs must be > 0 (e.g. 1e-9)");
  if (!(eps_rel >= 0)) throw InputError("qp.eps_rel must be >= 0");
  if (max_iter < 1) throw InputError("qp.max_iter must be >= 1");
  if (max_working_set_rounds < 1) throw InputError("qp.max_working_set_rounds must be >= 1");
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

/// Primal-dual active-set method (Hintermüller, Ito & Kunisch 2002) for the box-only QP
/// min ½zᵀHz + gᵀz, lb ≤ z ≤ ub, H positive definite. With μ = −(Hz + g), an index is active
/// at ub when z + cμ > ub, at lb when z + cμ < lb; the free part solves H_FF z_F = −g_F − H_FA z_A.
/// Returns whether the active sets settled; `active` holds −1/0/+1 per index.
bool box_pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub, Vector& z,
              std::vector<int>& active, int max_iter, double c_scale, int& iterations) {
  const Index n = H.rows();
  const double c = c_scale / std::max(H.diagonal().mean(), 1e-300);
  active.assign(n, 0);
  Vector mu = -(H * z + g);
  std::vector<Index> free_idx, fixed_idx;
  Matrix Hff;
  Vector rhs;
  for (int it = 0; it < max_iter; ++it) {
    iterations = it + 1;
    std::vector<int> next(n, 0);
    for (Index i = 0; i < n; ++i) {
      const double trial = z[i] + c * mu[i];
      next[i] = trial > ub[i] ? 1 : trial < lb[i] ? -1 : 0;
    }
    if (it > 0 && next == active) return true;
    active = next;
    free_idx.clear();
    fixed_idx.clear();
    for (Index i = 0; i < n; ++i) {
      if (active[i] == 0) {
        free_idx.push_back(i);
      } else {
        z[i] = active[i] > 0 ? ub[i] : lb[i];
        fixed_idx.push_back(i);
      }
    }
    const auto nf = static_cast<Index>(free_idx.size());
    if (nf > 0) {
      Hff.resize(nf, nf);
      rhs.resize(nf);
      for (Index a = 0; a < nf; ++a) {
        for (Index b = 0; b < nf; ++b) Hff(a, b) = H(free_idx[a], free_idx[b]);
        double r = -g[free_idx[a]];
        for (Index j : fixed_idx) r -= H(free_idx[a], j) * z[j];
        rhs[a] = r;
      }
      Eigen::LLT<Matrix> llt(Hff);
      if (llt.info() != Eigen::Success) return false;
      const Vector zf = llt.solve(rhs);
      for (Index a = 0; a < nf; ++a) z[free_idx[a]] = zf[a];
    }
    mu.noalias() = -(H * z + g);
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
  auto grow_working_set = [&](const Vector& zc, double& max_violation) {
    int added = 0;
    max_violation = 0;
    for (size_t b = 0; b < blocks.size(); ++b) {
      const auto& blk = blocks[b];
      if (blk.lo.size() == 0) continue;
      const Vector cz = (*blk.rows) * zc;
      for (Index r = 0; r < cz.size(); ++r) {
        const double viol = std::max(cz[r] - blk.hi[r], blk.lo[r] - cz[r]);
        max_violation = std::max(max_violation, viol);
        const double range = blk.hi[r] - blk.lo[r];
        const double margin = std::isfinite(range) ? settings.activation_margin * range : 0.0;
        if (!in_w[b][r] && viol > settings.row_violation_tol - margin) {
          in_w[b][r] = 1;
          working.push_back({static_cast<int>(b), r});
          ++added;
        }
      }
    }
    return added;
  };

  // Phase 1: the box-only problem by PDAS; it fixes most variables at their bounds.
  Vector z = z_warm.cwiseMax(lb).cwiseMin(ub);
  std::vector<int> active;
  int pdas_iter = 0;
  const bool pdas_ok = box_pdas(H, g, lb, ub, z, active, settings.pdas_max_iter,
                               settings.pdas_dual_scale, pdas_iter);
  res.iterations += pdas_iter;
  if (!pdas_ok) {
    // Keep the bounds PDAS reached as the starting fixed set; phase 2 corrects it.
    z = z.cwiseMax(lb).cwiseMin(ub);
  }
  double max_violation = 0;
  grow_working_set(z, max_violation);

  // Phase 2: an active-set loop over the fixed variables A (at a bound) and the rows W. The QP
  // restricted to the free variables F, with their box and the rows of W, goes to ProxQP; a
  // fixed variable whose gradient points into the box is freed, violated rows join W. At exit
  // the reduced KKT conditions plus these sign checks are the KKT conditions of the full QP.
  Vector grad(n), y_w;
  double max_slack = 0;
  Vector free_box_duals;  // ProxQP's box duals of the free variables in the last reduced solve
  std::vector<Index> free_idx, fixed_idx;
  const double dual_tol = settings.dual_tol * std::max(1.0, g.lpNorm<Eigen::Infinity>());
  for (int round = 0; round < settings.max_working_set_rounds; ++round) {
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
      if (std::getenv("HYGIPO_QP_DEBUG"))
        std::fprintf(stderr, "qp round %d nf %ld nw %ld status %d iter %ld pri %g dua %g\n", round,
                     (long)nf, (long)nw, (int)status, (long)qp.results.info.iter,
                     qp.results.info.pri_res, qp.results.info.dua_res);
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
      if (std::getenv("HYGIPO_QP_DEBUG")) {
        const Vector& zz = qp.results.z;
        Vector st = Hr * qp.results.x + gr + Cr.transpose() * zz.head(2 * nw);
        if (zz.size() == 2 * nw + nv) st += zz.tail(nv);
        std::fprintf(stderr, "  reduced stationarity %g (z size %ld, 2nw+nv %ld) rho %g\n",
                     st.lpNorm<Eigen::Infinity>(), (long)zz.size(), (long)(2 * nw + nv), rho);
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
