// The update QP  min ½ zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub (trust region),  lo ≤ C z ≤ hi (state and
// input rows), H symmetric positive definite. Solved exactly by a dual active-set method
// (Goldfarb & Idnani 1983) in its range-space form, specialised to this problem class
// (docs/algorithm.md, "The QP solver"):
//  - H is factored once (H = LLᵀ) and the factor is reused for every trust radius tried in an
//    update: only the box changes between tighten-and-resolve attempts;
//  - the method starts at the unconstrained minimiser and adds one violated constraint at a
//    time (dropping constraints whose multipliers would turn negative), so its cost grows with
//    the number of *active* constraints — a few dozen of the ~10⁴ rows — not with the rows;
//  - when much of the box is active (early updates), a primal-dual active-set pass on the box
//    alone (globalized by one projected Newton search when it cycles or does not settle)
//    first fixes those variables and the dual method runs on the remaining ones; fixed
//    variables whose multipliers have the wrong sign at the end are freed and the reduced
//    problem re-solved, so the result is a KKT point of the full problem;
//  - rows are checked against z with one matrix product per block only when the candidate rows
//    are all satisfied; of each run of consecutive violated time steps only the peak becomes a
//    candidate (neighbouring rows are nearly parallel).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "hygipo/types.hpp"

namespace hygipo {

struct QpSettings {
  /// Dual active-set iterations (constraint additions plus drops) per solve; ~1–3 ms each at
  /// n = 1859. An unsolved QP makes the trust region shrink and re-optimize.
  int max_iterations = 20000;
  /// PDAS iterations per box pass (it settles in 2–8 on the paper's updates, in up to ~60 with
  /// most bounds active and fewer cost rows than parameters). It stops earlier when an active
  /// set repeats (a cycle); a pass with rows then hands over to the exact phase.
  int pdas_max_iter = 200;
  /// A box pass without rows that has not settled after this many PDAS iterations (or cycles)
  /// runs projected Newton once and resumes PDAS from its active set; ≥ pdas_max_iter turns
  /// projected Newton off (the box pass before it existed).
  int box_newton_after = 15;
  /// Iterations of that projected Newton search (it settles in ~10 on update QPs).
  int box_newton_max_iter = 200;
  /// Newton iterations per working-row round of the low-rank form (hygipo/qp_low_rank.hpp);
  /// it converges in ~5–30 on update QPs.
  int low_rank_max_newton = 200;
  /// Precision of the low-rank form's Newton matrix I + A_F D_F⁻¹ A_Fᵀ (its Gram updates and
  /// factorization): "single" (float32, about twice the double rate; the solver switches to
  /// double until the next setup() if a float32 matrix is not positive definite) or "double".
  /// φ and its gradient, and so the stopping test and the solution, are double either way.
  std::string low_rank_newton_precision = "single";
  /// The box pass forms H⁻¹ (2n³/3 flops) for its range-space solves once its steps since setup
  /// have cost this many times as much more than they would have with it (rent or buy); 0
  /// forms it at the first step that it would make cheaper, +∞ never.
  double inverse_after = 1.0;
  /// PDAS weight c = pdas_dual_scale / mean(diag H) in the activity test z + cμ ≷ bound.
  double pdas_dual_scale = 1e-3;
  /// Rounds of the block phase (PDAS on the bounds, rows added and dropped in groups) before
  /// the exact one-at-a-time phase takes over.
  int max_block_rounds = 20;
  /// The block phase runs first when more than this fraction of the unconstrained minimiser's
  /// entries lie outside the box (below it, the dual method adds those bounds one by one).
  /// 0: whenever any entry does (docs/algorithm.md, "Solver"; 0.05 until session 21).
  double box_pass_fraction = 0.0;
  double row_violation_tol = 1e-7; ///< a row is violated when outside [lo − tol, hi + tol]
  double box_violation_tol = 1e-12; ///< a bound is violated when passed by more than this
  /// A fixed variable is freed when its gradient points inside by more than
  /// dual_tol · max(1, |g|∞).
  double dual_tol = 1e-10;
  /// A new constraint counts as linearly dependent on the active ones when the part of
  /// L⁻¹n orthogonal to them is below this fraction of |L⁻¹n|.
  double dependence_tol = 1e-10;
  /// A box-pass KKT system (range-space VᵀV or null-space Schur complement) counts as singular
  /// when its smallest Cholesky pivot is below this fraction of its largest.
  double box_pass_pivot_tol = 1e-7;
  /// Bordering H_FF by variable i fails when the new pivot² H_ii − |L⁻¹H_Fi|² is below this
  /// fraction of H_ii (the reduced Hessian is numerically singular).
  double factor_pivot_tol = 1e-14;
  /// Throws InputError naming the violated rule.
  void validate() const;
};

/// Caller-owned storage for one block's row norms |C_r|₂, which the solvers' row checks use to
/// skip rows that cannot be violated. With `valid` false, the next solve that checks the block
/// computes them (during its first product over the rows) and stores them here; with `valid`
/// true they are used as stored, by every later solve and by both phases of the dense solver.
/// Whoever changes the rows resets `valid`.
struct RowNormCache {
  Vector norms;
  bool valid = false;
};

/// Row constraints lo ≤ rows·z ≤ hi, given in blocks so the caller need not concatenate.
struct RowBlock {
  const Matrix* rows = nullptr;
  Vector lo, hi;
  /// > 0: rows r, r + stride, r + 2·stride, … are one quantity over consecutive time steps (only
  /// the peak of a run of violations becomes a candidate); 0: rows are unrelated.
  Index stride = 0;
  /// Optional (one per block): keeps the row norms from one solve to the next. Null: each
  /// solve computes them again.
  RowNormCache* norm_cache = nullptr;
};

enum class QpStatus { Solved, MaxIterations, Infeasible, NotFinite, Failed };
std::string to_string(QpStatus s);

/// Why a solve (or its block phase) stopped short of a KKT point. Each reason maps to one
/// QpStatus (status_of); several reasons share `Failed`.
enum class QpFailure {
  None,                     ///< a KKT point was found
  NonFiniteData,            ///< H or g holds a NaN or infinity (NotFinite)
  NotPositiveDefinite,      ///< the Cholesky factorization of H failed (Failed)
  ReducedNotPositiveDefinite,  ///< factoring or bordering H_FF failed (factor_pivot_tol) (Failed)
  NonFiniteIterate,         ///< an iterate or multiplier became non-finite (NotFinite)
  IterationLimit,           ///< max_iterations dual active-set iterations used up (MaxIterations)
  InfeasibleConstraints,    ///< a violated constraint depends on the active ones and no
                            ///< multiplier can drop: the constraints are infeasible (Infeasible)
  // Block-phase exits (the exact phase then takes over; reported in QpResult::block_phase_exit).
  BoxPassNoConvergence,     ///< the box pass's active set did not settle in pdas_max_iter
  BoxPassCycle,             ///< the box pass returned to an active set it had tried before
  DependentConstraints,     ///< a box-pass KKT system was singular (box_pass_pivot_tol)
  RowsWithoutFreeVariables, ///< working-set rows with every variable at a bound
  BlockRoundLimit,          ///< max_block_rounds rounds without a KKT point
  // Low-rank form only (hygipo/qp_low_rank.hpp).
  DualLineSearch,           ///< no step along the dual Newton direction increased φ (Failed)
};
std::string to_string(QpFailure f);
/// The status a solve ending for reason f reports.
QpStatus status_of(QpFailure f);

struct QpResult {
  Vector z;
  QpStatus status = QpStatus::Failed;
  /// Why the solve ended: None when Solved, otherwise the specific reason behind `status`.
  QpFailure failure = QpFailure::None;
  /// Why the block phase handed over to the exact phase (None when it finished the solve or
  /// did not run); the outcome of the solve is `failure`.
  QpFailure block_phase_exit = QpFailure::None;
  double objective = 0;       ///< ½ zᵀHz + gᵀz
  int iterations = 0;         ///< dual active-set iterations plus box-pass iterations
  int active_rows = 0;        ///< rows in the final active set
  int active_bounds = 0;      ///< variables at a bound in the final active set
  int row_checks = 0;         ///< full passes over all rows
  bool used_box_pass = false;
  bool used_inverse = false;  ///< a range-space step gathered its Gram matrix from H⁻¹
  /// Low-rank form: its Newton matrices were formed in double (low_rank_newton_precision
  /// "double", or a float32 one was not positive definite since the last setup()).
  bool used_double_newton = false;
  double max_row_violation = 0;
  double max_box_violation = 0;
  /// Duals at the solution: row duals per block (0 when inactive) and box duals, in the
  /// Lagrangian Hz + g + Cᵀ y + y_box = 0 with y ≥ 0 at upper and y ≤ 0 at lower bounds.
  std::vector<Vector> row_duals;
  Vector box_duals;
};

/// Holds the factorization of H (and the unconstrained minimiser) so that the QP can be solved
/// for several boxes and row sets at the cost of the active constraints only.
///
/// Lifecycle: construct (optionally with the size n to preallocate), setup(H, g) once per
/// Hessian and gradient, then solve() any number of times (each solve after the first starts
/// from the previous solution's active sets). Workspace is kept across calls: once a setup()
/// and solve() have run at a size n and row-block shape, further setup() + solve(…, out) calls
/// at that size and shape reuse it — the setup and the exact phase allocate no heap memory, the
/// box pass still a few matrices whose shape changes per iteration (tests/test_qp_alloc.cpp
/// counts them).
///
/// Borrowing: setup() keeps references to H and g, not copies: they must stay alive and
/// unchanged until the next setup() or the solver's destruction. The row matrices of `blocks`
/// are read only during the solve() call they are passed to; the warm start assumes that
/// consecutive solves after one setup() see the same rows (only the box changes).
class QpSolver {
 public:
  /// An empty solver: setup() must run before solve().
  QpSolver();
  /// An empty solver with workspace for n variables.
  explicit QpSolver(Index n);
  /// QpSolver(H.rows()) followed by setup(H, g); H and g are borrowed as for setup().
  QpSolver(const Matrix& H, const Vector& g);
  ~QpSolver();
  QpSolver(const QpSolver&) = delete;
  QpSolver& operator=(const QpSolver&) = delete;

  /// Factors H (H = LLᵀ) and computes the unconstrained minimiser −H⁻¹g; forgets the previous
  /// solve's warm start. H (symmetric positive definite) and g are borrowed until the next
  /// setup() or destruction. Problems with H or g are reported by solve(), not thrown.
  /// The factorization runs on `threads` threads over fixed panels (the same factor, bitwise,
  /// for any thread count).
  void setup(const Matrix& H, const Vector& g, int threads = 1);
  /// Whether the last setup() factored H (finite data, positive definite to working accuracy).
  bool factored() const;

  /// Solves the QP with the box lb ≤ z ≤ ub and the rows of `blocks`, writing into `out`
  /// (every field is overwritten; its vectors keep their storage when the sizes match).
  void solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
             const QpSettings& settings, QpResult& out);
  /// As above, returning a fresh result.
  QpResult solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                 const QpSettings& settings);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// One-shot convenience: QpSolver(H, g).solve(lb, ub, blocks, settings).
QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const QpSettings& settings);

}  // namespace hygipo
