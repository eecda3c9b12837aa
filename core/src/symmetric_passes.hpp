// Internal: the elementwise passes over a k × k symmetric matrix that the dense update makes
// between its BLAS calls (widening the float32 Hessian, adding the damping, mirroring the lower
// triangle, the QP's copy into its factor). At k = 1859 each is a pass over 14–28 MB; they are
// spread over the update's threads in column chunks. Every entry is computed by the same
// expression on any thread count, so the results are bitwise those of the plain Eigen loops.
#pragma once

#include <algorithm>

#include "hygipo/types.hpp"
#include "parallel.hpp"

namespace hygipo::detail {

/// Columns per chunk of the lower-triangle passes (taken dynamically: chunks to the left hold
/// more of the triangle) and the tile edge of the mirror.
inline constexpr Index kSymmetricPassChunk = 64;

/// f(j0, j1) for the column chunks [j0, j1) of an n-column matrix, on `threads` threads.
template <class F>
void for_column_chunks(Index n, int threads, F&& f) {
  const Index chunks = (n + kSymmetricPassChunk - 1) / kSymmetricPassChunk;
  parallel_for(
      threads, static_cast<int>(chunks),
      [&](int c) {
        const Index j0 = c * kSymmetricPassChunk;
        f(j0, std::min(n, j0 + kSymmetricPassChunk));
      },
      /*dynamic_schedule=*/true);
}

/// Lower triangle (diagonal included) of dst ← op(lower triangle of the sources): `op(i, j)`
/// returns entry (i, j) for i ≥ j. dst must be n × n already.
template <class Op>
void assign_lower(Matrix& dst, int threads, Op&& op) {
  const Index n = dst.cols();
  for_column_chunks(n, threads, [&](Index j0, Index j1) {
    for (Index j = j0; j < j1; ++j) {
      double* col = dst.col(j).data();
      for (Index i = j; i < n; ++i) col[i] = op(i, j);
    }
  });
}

/// Strict upper triangle of the square A ← its strict lower triangle transposed, tile by tile
/// (a plain transposed copy reads a row per column, one cache line per entry).
inline void mirror_lower_to_upper(Matrix& A, int threads) {
  const Index n = A.cols();
  constexpr Index T = kSymmetricPassChunk;
  for_column_chunks(n, threads, [&](Index j0, Index j1) {
    // Columns [j0, j1) of the upper triangle hold rows 0 … j − 1: row tiles [i0, i0 + T).
    for (Index i0 = 0; i0 < j1; i0 += T) {
      const Index i1 = std::min(i0 + T, j1);
      for (Index j = j0; j < j1; ++j)
        for (Index i = i0; i < std::min(i1, j); ++i) A(i, j) = A(j, i);
    }
  });
}

}  // namespace hygipo::detail
