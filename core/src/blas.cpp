#include "hygipo/blas.hpp"

#include <algorithm>

extern "C" {
void dsyrk_(const char* uplo, const char* trans, const int* n, const int* k, const double* alpha,
            const double* a, const int* lda, const double* beta, double* c, const int* ldc);
void dgemm_(const char* transa, const char* transb, const int* m, const int* n, const int* k,
            const double* alpha, const double* a, const int* lda, const double* b, const int* ldb,
            const double* beta, double* c, const int* ldc);
void ssyrk_(const char* uplo, const char* trans, const int* n, const int* k, const float* alpha,
            const float* a, const int* lda, const float* beta, float* c, const int* ldc);
void sgemm_(const char* transa, const char* transb, const int* m, const int* n, const int* k,
            const float* alpha, const float* a, const int* lda, const float* b, const int* ldb,
            const float* beta, float* c, const int* ldc);
void dpotrf_(const char* uplo, const int* n, double* a, const int* lda, int* info);
void dtrsm_(const char* side, const char* uplo, const char* transa, const char* diag, const int* m,
            const int* n, const double* alpha, const double* a, const int* lda, double* b,
            const int* ldb);
void dpotri_(const char* uplo, const int* n, double* a, const int* lda, int* info);
void openblas_set_num_threads(int num_threads);
}

namespace hygipo {

void use_single_threaded_blas() { openblas_set_num_threads(1); }

bool cholesky_lower_in_place(double* data, Index n, Index lda, int threads) {
  const int ld = static_cast<int>(lda);
  const double one = 1.0, minus_one = -1.0;
  for (Index k0 = 0; k0 < n; k0 += kSyrkPanel) {
    const int b = static_cast<int>(std::min<Index>(kSyrkPanel, n - k0));
    const int below = static_cast<int>(n - k0 - b);
    double* Akk = data + k0 * lda + k0;
    int info = 0;
    dpotrf_("L", &b, Akk, &ld, &info);
    if (info != 0) return false;
    if (below == 0) break;
    // Panel below: P ← P · L_kkᵀ⁻¹, in fixed row chunks.
    double* P = Akk + b;
    const int chunks = (below + kSyrkPanel - 1) / kSyrkPanel;
    auto solve_chunk = [&](int c) {
      const int r0 = c * kSyrkPanel, rows = std::min(kSyrkPanel, below - r0);
      dtrsm_("R", "L", "T", "N", &rows, &b, &one, Akk, &ld, P + r0, &ld);
    };
    // Trailing lower triangle T ← T − P Pᵀ, by column panels of T (dsyrk on the diagonal
    // block, dgemm below it).
    double* T = data + (k0 + b) * lda + (k0 + b);
    auto update_panel = [&](int p) {
      const int j0 = p * kSyrkPanel, w = std::min(kSyrkPanel, below - j0), rest = below - j0 - w;
      dsyrk_("L", "N", &w, &b, &minus_one, P + j0, &ld, &one, T + static_cast<Index>(j0) * lda + j0, &ld);
      if (rest > 0)
        dgemm_("N", "T", &rest, &w, &b, &minus_one, P + j0 + w, &ld, P + j0, &ld, &one,
               T + static_cast<Index>(j0) * lda + j0 + w, &ld);
    };
    if (threads <= 1 || chunks == 1) {
      for (int c = 0; c < chunks; ++c) solve_chunk(c);
      for (int c = 0; c < chunks; ++c) update_panel(c);
    } else {
#pragma omp parallel num_threads(std::min(threads, chunks))
      {
#pragma omp for schedule(dynamic, 1)
        for (int c = 0; c < chunks; ++c) solve_chunk(c);
#pragma omp for schedule(dynamic, 1)
        for (int c = 0; c < chunks; ++c) update_panel(c);
      }
    }
  }
  return true;
}

bool cholesky_inverse_in_place(double* data, Index n, Index lda) {
  if (n == 0) return true;
  const int nn = static_cast<int>(n), ld = static_cast<int>(lda);
  int info = 0;
  dpotri_("L", &nn, data, &ld, &info);
  if (info != 0) return false;
  for (Index j = 1; j < n; ++j)
    for (Index i = 0; i < j; ++i) data[j * lda + i] = data[i * lda + j];
  return true;
}

bool cholesky_lower_in_place(Matrix& A) {
  const int n = static_cast<int>(A.rows()), lda = static_cast<int>(A.outerStride());
  if (A.cols() != A.rows()) return false;
  if (n == 0) return true;
  int info = 0;
  dpotrf_("L", &n, A.data(), &lda, &info);
  return info == 0;
}

void syrk_lower_add(const Matrix& A, double alpha, Matrix& C, int threads) {
  syrk_lower_add(A.data(), A.rows(), A.cols(), A.outerStride(), alpha, C.data(), C.outerStride(),
                 threads);
}

namespace {
// The BLAS-3 pair of each precision, so that one panel loop serves both.
void syrk_call(const int* n, const int* k, const double* alpha, const double* a, const int* lda,
               const double* beta, double* c, const int* ldc) {
  dsyrk_("L", "T", n, k, alpha, a, lda, beta, c, ldc);
}
void syrk_call(const int* n, const int* k, const float* alpha, const float* a, const int* lda,
               const float* beta, float* c, const int* ldc) {
  ssyrk_("L", "T", n, k, alpha, a, lda, beta, c, ldc);
}
void gemm_tn_call(const int* m, const int* n, const int* k, const double* alpha, const double* a,
                  const int* lda, const double* b, const int* ldb, const double* beta, double* c,
                  const int* ldc) {
  dgemm_("T", "N", m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}
void gemm_tn_call(const int* m, const int* n, const int* k, const float* alpha, const float* a,
                  const int* lda, const float* b, const int* ldb, const float* beta, float* c,
                  const int* ldc) {
  sgemm_("T", "N", m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

template <class Scalar>
void panel_syrk_lower_add(const Scalar* A_data, Index rows, Index cols, Index lda_in, Scalar alpha,
                          Scalar* C_data, Index ldc_in, int threads) {
  const int n = static_cast<int>(cols), k = static_cast<int>(rows);
  const int lda = static_cast<int>(lda_in), ldc = static_cast<int>(ldc_in);
  const Scalar beta = 1;
  if (n == 0 || k == 0) return;
  // Column panel p of the lower triangle: its diagonal block by ?syrk, the block below it by
  // ?gemm. Each panel is one single-threaded BLAS call whatever thread runs it, so every entry
  // of C is summed in the same order for any thread count.
  const int panels = (n + kSyrkPanel - 1) / kSyrkPanel;
  auto panel = [&](int p) {
    const int j0 = p * kSyrkPanel, w = std::min(kSyrkPanel, n - j0), below = n - j0 - w;
    const Scalar* Aj = A_data + static_cast<Index>(j0) * lda;
    Scalar* Cjj = C_data + static_cast<Index>(j0) * ldc + j0;
    syrk_call(&w, &k, &alpha, Aj, &lda, &beta, Cjj, &ldc);
    if (below > 0)
      gemm_tn_call(&below, &w, &k, &alpha, Aj + static_cast<Index>(w) * lda, &lda, Aj, &lda, &beta,
                   Cjj + w, &ldc);
  };
  if (threads <= 1 || panels == 1) {
    for (int p = 0; p < panels; ++p) panel(p);
    return;
  }
#pragma omp parallel for num_threads(std::min(threads, panels)) schedule(dynamic, 1)
  for (int p = 0; p < panels; ++p) panel(p);
}
}  // namespace

void syrk_lower_add(const double* A, Index rows, Index cols, Index lda, double alpha, double* C,
                    Index ldc, int threads) {
  panel_syrk_lower_add(A, rows, cols, lda, alpha, C, ldc, threads);
}

void syrk_lower_add(const float* A, Index rows, Index cols, Index lda, float alpha, float* C,
                    Index ldc, int threads) {
  panel_syrk_lower_add(A, rows, cols, lda, alpha, C, ldc, threads);
}

}  // namespace hygipo
