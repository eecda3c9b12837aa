// The few BLAS-3 calls the update needs, on the multithreaded OpenBLAS.
#pragma once

#include "hygipo/types.hpp"

namespace hygipo {

/// Lower triangle of C += alpha · AᵀA (dsyrk). Only the lower triangle of C is referenced.
/// Runs on the BLAS's own threads (set once per process with set_blas_threads).
void syrk_lower_add(const Matrix& A, double alpha, Matrix& C);
/// Sets OpenBLAS's thread count for the whole process (no effect with a single-threaded BLAS).
/// Process state: the program calls it once at start (the CLI after reading --threads, the
/// Python module in train()), never the library's inner loops.
void set_blas_threads(int threads);

}  // namespace hygipo
