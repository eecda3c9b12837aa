#include "block_phase.hpp"

#include <algorithm>


namespace hygipo::qp_detail {

void fill_objective_and_violations(const Vector& hz, const Vector& g, const Vector& lb,
                                   const Vector& ub, RowCandidates& rows, QpResult& res) {
  const Vector& z = res.z;
  res.objective = 0.5 * z.dot(hz) + g.dot(z);
  res.max_box_violation = std::max(0.0, std::max((z - ub).maxCoeff(), (lb - z).maxCoeff()));
  res.max_row_violation = rows.max_violation(z);
}

void remember(WarmStart& warm, const QpResult& res, const Vector& lb, const Vector& ub) {
  const Index n = res.z.size();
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

QpFailure block_phase(const BlockPhaseInput& in, const WarmStart* warm, const Vector& lb,
                      const Vector& ub, const std::vector<RowBlock>& blocks,
                      const QpSettings& settings, SubsetCholesky& chol,
                      BlockPhaseWorkspace& ws, BlockState& last, QpResult& res) {
  const Matrix& H = *in.H;
  const Vector& g = *in.g;
  const Vector& z_unconstrained = *in.z_unconstrained;
  const Index n = H.rows();
  Vector& z = ws.z;
  z = z_unconstrained.cwiseMax(lb).cwiseMin(ub);
  std::vector<Constraint>& W = ws.W;
  W.clear();
  // The working set's rows live in ws.E_rows / e_rows / y_rows; m of them are in use.
  Index m_rows = 0;
  auto ensure_rows = [&](Index rows) {
    if (ws.E_rows.rows() < rows || ws.E_rows.cols() != n) {
      const Index cap = std::max<Index>(rows, 2 * ws.E_rows.rows());
      ws.E_rows.conservativeResize(cap, n);
      ws.e_rows.conservativeResize(cap);
      ws.y_rows.conservativeResize(cap);
    }
  };
  auto E = [&] { return ws.E_rows.topRows(m_rows); };
  auto e = [&] { return ws.e_rows.head(m_rows); };
  auto y = [&] { return ws.y_rows.head(m_rows); };
  std::vector<int>& active = ws.active;
  active.resize(static_cast<size_t>(n));
  for (Index i = 0; i < n; ++i)
    active[i] = z_unconstrained[i] > ub[i] ? 1 : z_unconstrained[i] < lb[i] ? -1 : 0;
  std::vector<std::vector<char>>& in_w = ws.in_w;
  in_w.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) in_w[b].assign(blocks[b].lo.size(), 0);
  if (warm) {
    z = warm->z.cwiseMax(lb).cwiseMin(ub);
    active = warm->active;
    // E and e are sized once and filled row by row (every row is written).
    ensure_rows(static_cast<Index>(warm->rows.size()));
    m_rows = static_cast<Index>(warm->rows.size());
    for (const Constraint& c : warm->rows) {
      const RowBlock& blk = blocks[c.block];
      const auto k = static_cast<Index>(W.size());
      ws.E_rows.row(k) = c.sign * blk.rows->row(c.index);
      ws.e_rows[k] = c.sign > 0 ? blk.hi[c.index] : -blk.lo[c.index];
      W.push_back(c);
      in_w[c.block][c.index] = 1;
    }
    y().setZero();
  }
  RowCandidates& cand = ws.candidates;
  cand.begin(blocks, n);
  PdasContext ctx{*in.L, z_unconstrained, chol, *in.units, *in.inverse, ws.box_pass, in.threads};
  ws.box_pass.forget_row_columns();
  for (int round = 0; round < settings.max_block_rounds; ++round) {
    const QpFailure failure = pdas(H, g, lb, ub, E(), e(), z, y(), active, settings, ctx, res.iterations);
    res.used_inverse = res.used_inverse || ctx.used_inverse;
    if (failure != QpFailure::None) return failure;
    // Copied member by member so that last keeps its storage. Only the rows that hold (y > 0)
    // are active at this point: the box pass treats W's rows as inequalities, and a row with
    // y = 0 may lie inside its bound, where the exact phase must not start with it active.
    last.z = z;
    last.active = active;
    last.rows.clear();
    if (last.y.size() < m_rows) last.y.resize(std::max(m_rows, 2 * last.y.size()));
    for (Index j = 0; j < m_rows; ++j)
      if (ws.y_rows[j] > 0) {
        last.y[static_cast<Index>(last.rows.size())] = ws.y_rows[j];
        last.rows.push_back(W[static_cast<size_t>(j)]);
      }
    last.valid = true;
    // The most violated candidates join W (up to kRowsPerRound); when none is violated, a
    // full check.
    const auto excluded = [&in_w](int b, Index r) { return in_w[b][r] != 0; };
    Constraint join{};
    double best = 0;
    bool found = cand.most_violated(z, settings.row_violation_tol, excluded, best, join);
    if (!found) {
      ++res.row_checks;
      cand.full_check(z, settings.row_violation_tol, excluded);
      found = cand.most_violated(z, settings.row_violation_tol, excluded, best, join);
    }
    const auto add_working = [&](const Constraint& c) {
      const RowBlock& blk = blocks[c.block];
      const Index k = m_rows;
      ensure_rows(k + 1);
      m_rows = k + 1;
      ws.E_rows.row(k) = c.sign * blk.rows->row(c.index);
      ws.e_rows[k] = c.sign > 0 ? blk.hi[c.index] : -blk.lo[c.index];
      ws.y_rows[k] = 0;
      W.push_back(c);
      in_w[c.block][c.index] = 1;
    };
    if (found) {
      for (int joined = 0; found && joined < kRowsPerRound; ++joined) {
        add_working(join);
        best = 0;
        found = cand.most_violated(z, settings.row_violation_tol, excluded, best, join);
      }
      continue;
    }
    // A working row holds one side of its bounds as an inequality, and the checks above skip
    // it: with y = 0 it may have passed its other bound (z moved through the interval). It then
    // holds that side instead (its multiplier is 0, so the box pass's point is unchanged; with
    // both sides in W their rows ±C_r would make its KKT systems singular). W rows are few.
    bool flipped = false;
    for (Index j = 0; j < m_rows; ++j) {
      Constraint& c = W[static_cast<size_t>(j)];
      const RowBlock& blk = blocks[c.block];
      const double value = blk.rows->row(c.index).dot(z);
      if (!passes_other_bound(blk, c, value, settings.row_violation_tol) || ws.y_rows[j] != 0)
        continue;
      c.sign = -c.sign;
      ws.E_rows.row(j) = -ws.E_rows.row(j);
      ws.e_rows[j] = c.sign > 0 ? blk.hi[c.index] : -blk.lo[c.index];
      ws.box_pass.negate_row_column(j);
      flipped = true;
    }
    if (flipped) continue;
    res.status = QpStatus::Solved;
    res.z = z;
    Vector& hz = ws.objective.hz;
    hz.noalias() = H * z;
    Vector& grad = ws.gradient;
    grad = hz;
    grad += g;
    if (m_rows > 0) grad.noalias() += E().transpose() * y();
    for (Index i = 0; i < n; ++i)
      if (active[i] != 0) {
        res.box_duals[i] = -grad[i];
        ++res.active_bounds;
      }
    for (size_t j = 0; j < W.size(); ++j)
      res.row_duals[W[j].block][W[j].index] += W[j].sign * ws.y_rows[static_cast<Index>(j)];
    for (Index j = 0; j < m_rows; ++j) res.active_rows += ws.y_rows[j] != 0;
    fill_objective_and_violations(hz, g, lb, ub, cand, res);
    return QpFailure::None;
  }
  return QpFailure::BlockRoundLimit;
}

}  // namespace hygipo::qp_detail
