#include "hygipo/blas.hpp"

extern "C" {
void dsyrk_(const char* uplo, const char* trans, const int* n, const int* k, const double* alpha,
            const double* a, const int* lda, const double* beta, double* c, const int* ldc);
void openblas_set_num_threads(int num_threads);
}

namespace hygipo {

void set_blas_threads(int threads) { openblas_set_num_threads(threads); }

void syrk_lower_add(const Matrix& A, double alpha, Matrix& C) {
  const int n = static_cast<int>(A.cols()), k = static_cast<int>(A.rows());
  const int lda = static_cast<int>(A.outerStride()), ldc = static_cast<int>(C.outerStride());
  const double beta = 1.0;
  if (n == 0 || k == 0) return;
  dsyrk_("L", "T", &n, &k, &alpha, A.data(), &lda, &beta, C.data(), &ldc);
}

}  // namespace hygipo
