// The update QPs in a solver-neutral form (docs/benchmarks.md, "Peer QP solvers"), as OSQP
// states a QP:  min ½ xᵀ P x + qᵀ x  s.t.  l ≤ A x ≤ u,  with A = [C; I] and (l, u) the row
// bounds followed by the trust-region box. One directory per QP:
//   P.npy (k×k), q.npy (k), C.npy (r×k), l.npy, u.npy (r), box_l.npy, box_u.npy (k),
//   x.npy (hygipo's solution, k), meta.json (objective ½xᵀPx + qᵀx, status, iterations,
//   active sets, setup and solve seconds, and what the caller adds: trial, update, attempt).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "hygipo/learner.hpp"

namespace hygipo::io {

/// NumPy .npy file (format 1.0, little-endian float64) of a column-major rows×cols matrix.
void write_npy(const std::string& path, const double* data, Index rows, Index cols, bool vector);

/// The row blocks of an update QP as one matrix: C = [C_1; C_2; …] (r × k) with its bounds, in
/// block order (blocks without a matrix are skipped).
struct StackedRows {
  Matrix C;
  Vector lo, hi;
};
StackedRows stack_rows(const std::vector<RowBlock>& blocks, Index k);

/// Writes the QP of `s` into the new directory `dir` (created; files written atomically).
void write_qp_snapshot(const std::string& dir, const QpSnapshot& s, nlohmann::json meta);

}  // namespace hygipo::io
