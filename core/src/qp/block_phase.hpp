// The block phase of the QP solver (internal): the box pass with the rows handled in groups by
// an outer active-set loop, and the warm start carried between solves.
#pragma once

#include <vector>

#include "hygipo/qp.hpp"
#include "box_pass.hpp"
#include "row_candidates.hpp"
#include "subset_cholesky.hpp"

namespace hygipo::qp_detail {

/// State of the block phase at its last KKT point of a restricted problem: box bounds decided
/// by PDAS, and the rows of W that hold (multipliers > 0), at equality.
struct BlockState {
  Vector z;
  std::vector<int> active;
  std::vector<Constraint> rows;
  /// Multipliers of `rows` in the first rows.size() entries (storage that only grows, so a
  /// changing row count does not allocate).
  Vector y;
  bool valid = false;
};

/// The previous solve's solution and active sets (same H, g and rows; another box): the
/// block phase starts from them when the trust-region loop re-solves with a smaller radius.
struct WarmStart {
  Vector z;
  std::vector<int> active;
  std::vector<Constraint> rows;
  bool valid = false;
};

/// Storage for fill_objective_and_violations.
struct ObjectiveWorkspace {
  Vector hz;  // Hz
};

/// Records res (a solved problem with box [lb, ub]) as the next solve's warm start.
void remember(WarmStart& warm, const QpResult& res, const Vector& lb, const Vector& ub);

/// Storage of the block phase, kept between calls.
struct BlockPhaseWorkspace {
  RowCandidates candidates;
  BoxPassWorkspace box_pass;
  ObjectiveWorkspace objective;
  Vector z, gradient;
  std::vector<Constraint> W;
  std::vector<int> active;
  std::vector<std::vector<char>> in_w;
  /// Working-set rows E z = e with multipliers y: the first W.size() rows of these buffers
  /// (capacity grows, never shrinks, so row changes do not allocate in steady state).
  Matrix E_rows;
  Vector e_rows, y_rows;
};

/// The problem data shared by all solves after one setup (all borrowed).
struct BlockPhaseInput {
  const Matrix* H;
  const Vector* g;
  const Matrix* L;                ///< H = LLᵀ (lower triangle)
  const Vector* z_unconstrained;  ///< −H⁻¹g
  UnitSolves* units;              ///< L⁻¹e_i of L, kept for every solve of one setup
  InverseHessian* inverse;        ///< H⁻¹, likewise
  int threads = 1;                ///< for the box pass's dense kernels (setup()'s count)
};

/// Block phase for problems with much of the box active: PDAS decides the bounds (many at
/// once) and, at each of its iterations, which rows of the working set W hold (W's rows are
/// inequalities of the PDAS problem); an outer loop adds the most violated rows to W
/// (kRowsPerRound at a time) until none is violated. W only grows. Starts from `warm` when
/// given, else from the unconstrained minimiser clipped to the box. Returns None with `res` filled when it ends at a KKT point of
/// the full problem; otherwise why it stopped, with `last` holding its last restricted KKT
/// point (if any).
QpFailure block_phase(const BlockPhaseInput& in, const WarmStart* warm, const Vector& lb,
                      const Vector& ub, const std::vector<RowBlock>& blocks,
                      const QpSettings& settings, SubsetCholesky& chol,
                      BlockPhaseWorkspace& ws, BlockState& last, QpResult& res);

/// Fills the objective and the residual violations of a finished solve from hz = H·res.z (which
/// the caller has formed for the duals); `rows` (begun on the solve's blocks) evaluates the
/// rows that its full checks cannot clear.
void fill_objective_and_violations(const Vector& hz, const Vector& g, const Vector& lb,
                                   const Vector& ub, RowCandidates& rows, QpResult& res);

}  // namespace hygipo::qp_detail
