#include "hygipo/blas.hpp"

#include <algorithm>

extern "C" {
void dsyrk_(const char* uplo, const char* trans, const int* n, const int* k, const double* alpha,
            const double* a, const int* lda, const double* beta, double* c, const int* ldc);
void dgemm_(const char* transa, const char* transb, const int* m, const int* n, const int* k,
            const double* alpha, const double* a, const int* lda, const double* b, const int* ldb,
            const double* beta, double* c, const int* ldc);
void dpotrf_(const char* uplo, const int* n, double* a, const int* lda, int* info);
void openblas_set_num_threads(int num_threads);
}

namespace hygipo {

void use_single_threaded_blas() { openblas_set_num_threads(1); }

bool cholesky_lower_in_place(double* data, Index n, Index lda) {
  const int ni = static_cast<int>(n), ldi = static_cast<int>(lda);
  if (n == 0) return true;
  int info = 0;
  dpotrf_("L", &ni, data, &ldi, &info);
  return info == 0;
}

bool cholesky_lower_in_place(Matrix& A) {
  const int n = static_cast<int>(A.rows()), lda = static_cast<int>(A.outerStride());
  if (A.cols() != A.rows()) return false;
  if (n == 0) return true;
  int info = 0;
  dpotrf_("L", &n, A.data(), &lda, &info);
  return info == 0;
}

void syrk_lower_add(const Matrix& A, double alpha, Matrix& C, int threads, Index rows) {
  const int n = static_cast<int>(A.cols()), k = static_cast<int>(rows >= 0 ? rows : A.rows());
  const int lda = static_cast<int>(A.outerStride()), ldc = static_cast<int>(C.outerStride());
  const double beta = 1.0;
  if (n == 0 || k == 0) return;
  // Column panel p of the lower triangle: its diagonal block by dsyrk, the block below it by
  // dgemm. Each panel is one single-threaded BLAS call whatever thread runs it, so every entry
  // of C is summed in the same order for any thread count.
  const int panels = (n + kSyrkPanel - 1) / kSyrkPanel;
  auto panel = [&](int p) {
    const int j0 = p * kSyrkPanel, w = std::min(kSyrkPanel, n - j0), below = n - j0 - w;
    const double* Aj = A.data() + static_cast<Index>(j0) * lda;
    double* Cjj = C.data() + static_cast<Index>(j0) * ldc + j0;
    dsyrk_("L", "T", &w, &k, &alpha, Aj, &lda, &beta, Cjj, &ldc);
    if (below > 0)
      dgemm_("T", "N", &below, &w, &k, &alpha, Aj + static_cast<Index>(w) * lda, &lda, Aj, &lda,
             &beta, Cjj + w, &ldc);
  };
  if (threads <= 1 || panels == 1) {
    for (int p = 0; p < panels; ++p) panel(p);
    return;
  }
#pragma omp parallel for num_threads(std::min(threads, panels)) schedule(dynamic, 1)
  for (int p = 0; p < panels; ++p) panel(p);
}

}  // namespace hygipo
