// The update QP  min ½ zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub (trust region),  lo ≤ C z ≤ hi (state and
// input rows), H positive definite. Solved exactly in two phases (docs/algorithm.md):
//  1. the box-only problem by a primal-dual active-set method (PDAS), which fixes most
//     variables at their bounds — the trust region is active on most of θ̂;
//  2. an active-set loop: the QP restricted to the free variables, with their box and a working
//     set W of rows, goes to ProxSuite's dense ProxQP; fixed variables whose gradient points into
//     the box are freed, rows violated at the new point join W (all rows are checked with one
//     product per block), until nothing changes — a KKT point of the full problem.
#pragma once

#include <string>
#include <vector>

#include "hygipo/types.hpp"

namespace hygipo {

struct QpSettings {
  double eps_abs = 1e-9;           ///< ProxQP absolute tolerance (primal and dual residuals)
  double eps_rel = 0.0;            ///< ProxQP relative tolerance
  int max_iter = 100;              ///< ProxQP iterations per round of the fallback phase
  /// Rounds of the fallback phase. Its cost is bounded on purpose: an unsolved QP makes the
  /// trust region shrink and re-optimize, where PDAS usually settles.
  int fallback_rounds = 3;
  int max_working_set_rounds = 12; ///< rounds of "solve, add violated rows"
  double row_violation_tol = 1e-7; ///< a row is violated when outside [lo − tol, hi + tol]
  /// Rows within this fraction of their slack range from a bound join W preemptively.
  double activation_margin = 0.0;
  int pdas_max_iter = 15;          ///< PDAS iterations per attempt (it settles in 2–8 when it does)
  /// PDAS weight c = pdas_dual_scale / mean(diag H) in the activity test z + cμ ≷ bound; small
  /// values avoid the cycling seen on the ill-conditioned update QPs.
  double pdas_dual_scale = 1e-3;
  /// A variable fixed at a bound is freed when its gradient points inside by more than
  /// dual_tol · max(1, |g|∞).
  double dual_tol = 1e-10;
  /// Exact-penalty weight on row violations, ρ = row_penalty · max(1, |g|∞) / min row norm.
  double row_penalty = 1e3;
  /// Throws InputError naming the violated rule.
  void validate() const;
};

/// Row constraints lo ≤ rows·z ≤ hi, given in blocks so the caller need not concatenate.
struct RowBlock {
  const Matrix* rows = nullptr;
  Vector lo, hi;
  /// > 0: rows r, r + stride, r + 2·stride, … are one quantity over consecutive time steps (the
  /// working set then adds one row per run of violations); 0: rows are unrelated.
  Index stride = 0;
};

enum class QpStatus { Solved, MaxIterations, WorkingSetLimit, NotFinite, Failed };
std::string to_string(QpStatus s);

struct QpResult {
  Vector z;
  QpStatus status = QpStatus::Failed;
  double objective = 0;      ///< ½ zᵀHz + gᵀz
  int iterations = 0;        ///< PDAS and ProxQP iterations summed over rounds
  int rounds = 0;            ///< working-set rounds
  int working_set = 0;       ///< |W| at the end
  bool used_fallback = false; ///< PDAS did not settle; the ProxQP phase finished the solve
  double max_row_violation = 0;
  double max_box_violation = 0;
  /// Duals at the solution: row duals per block (0 outside W) and box duals, in the Lagrangian
  /// Hz + g + Cᵀ y + y_box = 0 with y ≥ 0 at upper and y ≤ 0 at lower bounds.
  std::vector<Vector> row_duals;
  Vector box_duals;
};

/// Solves the QP. `z_warm` seeds the first round (clipped into the box). The H and g given are
/// used as they are (H symmetric positive semi-definite, both finite).
QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const Vector& z_warm,
                  const QpSettings& settings);

}  // namespace hygipo
