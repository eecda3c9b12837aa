// The few BLAS-3 calls the update needs, on the multithreaded OpenBLAS.
#pragma once

#include "hygipo/types.hpp"

namespace hygipo {

/// Lower triangle of C += alpha · AᵀA (dsyrk). Only the lower triangle of C is referenced.
void syrk_lower_add(const Matrix& A, double alpha, Matrix& C, int threads);
/// Sets OpenBLAS's thread count (no effect with a single-threaded BLAS).
void set_blas_threads(int threads);

}  // namespace hygipo
