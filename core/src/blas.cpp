#include "hygipo/blas.hpp"

#include <algorithm>
#include <atomic>
#include <thread>
#include <vector>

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
void spotrf_(const char* uplo, const int* n, float* a, const int* lda, int* info);
void dtrsm_(const char* side, const char* uplo, const char* transa, const char* diag, const int* m,
            const int* n, const double* alpha, const double* a, const int* lda, double* b,
            const int* ldb);
void strsm_(const char* side, const char* uplo, const char* transa, const char* diag, const int* m,
            const int* n, const float* alpha, const float* a, const int* lda, float* b,
            const int* ldb);
void dpotri_(const char* uplo, const int* n, double* a, const int* lda, int* info);
void openblas_set_num_threads(int num_threads);
char* openblas_get_corename();
}

namespace hygipo {

void use_single_threaded_blas() { openblas_set_num_threads(1); }

std::string blas_kernel_name() {
  const char* name = openblas_get_corename();
  return name ? name : "";
}

namespace {

// The LAPACK/BLAS calls in each precision, so that one panel code (syrk_lower_add's and the
// factorization's) serves both.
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

void potrf_call(const int* n, double* a, const int* lda, int* info) {
  dpotrf_("L", n, a, lda, info);
}
void potrf_call(const int* n, float* a, const int* lda, int* info) {
  spotrf_("L", n, a, lda, info);
}
void trsm_rlt_call(const int* m, const int* n, const double* alpha, const double* a,
                   const int* lda, double* b, const int* ldb) {
  dtrsm_("R", "L", "T", "N", m, n, alpha, a, lda, b, ldb);
}
void trsm_rlt_call(const int* m, const int* n, const float* alpha, const float* a, const int* lda,
                   float* b, const int* ldb) {
  strsm_("R", "L", "T", "N", m, n, alpha, a, lda, b, ldb);
}
void syrk_ln_call(const int* n, const int* k, const double* alpha, const double* a,
                  const int* lda, const double* beta, double* c, const int* ldc) {
  dsyrk_("L", "N", n, k, alpha, a, lda, beta, c, ldc);
}
void syrk_ln_call(const int* n, const int* k, const float* alpha, const float* a, const int* lda,
                  const float* beta, float* c, const int* ldc) {
  ssyrk_("L", "N", n, k, alpha, a, lda, beta, c, ldc);
}
void gemm_nt_call(const int* m, const int* n, const int* k, const double* alpha, const double* a,
                  const int* lda, const double* b, const int* ldb, const double* beta, double* c,
                  const int* ldc) {
  dgemm_("N", "T", m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}
void gemm_nt_call(const int* m, const int* n, const int* k, const float* alpha, const float* a,
                  const int* lda, const float* b, const int* ldb, const float* beta, float* c,
                  const int* ldc) {
  sgemm_("N", "T", m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

/// The blocked factorization's operations, on panels of kSyrkPanel columns: at step k the
/// diagonal block is factored (potrf), the panel below it solved in fixed row chunks (trsm),
/// and the trailing column panels updated one by one (update). Each operation is one fixed
/// sequence of BLAS calls, so the factor depends neither on the order in which independent
/// ones run nor on the thread count.
template <class Scalar>
struct CholeskyPanels {
  Scalar* data;
  Index n, lda;
  int ld;
  Index panels() const { return (n + kSyrkPanel - 1) / kSyrkPanel; }
  Index first(Index k) const { return k * kSyrkPanel; }
  int width(Index k) const { return static_cast<int>(std::min<Index>(kSyrkPanel, n - first(k))); }
  /// Rows below step k's diagonal block, and the row chunks (= trailing panels) they form.
  int below(Index k) const { return static_cast<int>(n - first(k) - width(k)); }
  int chunks(Index k) const { return (below(k) + kSyrkPanel - 1) / kSyrkPanel; }
  Scalar* diagonal(Index k) const { return data + first(k) * lda + first(k); }

  bool potrf(Index k) const {
    const int b = width(k);
    int info = 0;
    potrf_call(&b, diagonal(k), &ld, &info);
    return info == 0;
  }
  /// Chunk c of the panel P below step k's diagonal block ← itself · L_kkᵀ⁻¹.
  void trsm(Index k, int c) const {
    const Scalar one = 1;
    const int b = width(k), r0 = c * kSyrkPanel, rows = std::min(kSyrkPanel, below(k) - r0);
    trsm_rlt_call(&rows, &b, &one, diagonal(k), &ld, diagonal(k) + b + r0, &ld);
  }
  /// Trailing column panel k + 1 + p ← itself − P Pᵀ on its lower part (dsyrk on its diagonal
  /// block, dgemm below it).
  void update(Index k, int p) const {
    const Scalar one = 1, minus_one = -1;
    const int b = width(k), rows_below = below(k);
    const Scalar* P = diagonal(k) + b;
    Scalar* T = data + (first(k) + b) * lda + (first(k) + b);
    const int j0 = p * kSyrkPanel, w = std::min(kSyrkPanel, rows_below - j0);
    const int rest = rows_below - j0 - w;
    Scalar* diagonal_block = T + static_cast<Index>(j0) * lda + j0;
    syrk_ln_call(&w, &b, &minus_one, P + j0, &ld, &one, diagonal_block, &ld);
    if (rest > 0)
      gemm_nt_call(&rest, &w, &b, &minus_one, P + j0 + w, &ld, P + j0, &ld, &one,
                   diagonal_block + w, &ld);
  }
};

/// One operation of CholeskyPanels: kind 0 = potrf(k), 1 = trsm(k, c), 2 = update(k, c).
struct CholeskyTask {
  int kind;
  Index k;
  int c;
};

}  // namespace

template <class Scalar>
bool blocked_cholesky(Scalar* data, Index n, Index lda, int threads) {
  const CholeskyPanels<Scalar> f{data, n, lda, static_cast<int>(lda)};
  const Index P = f.panels();
  if (threads <= 1 || P <= 1) {
    for (Index k = 0; k < P; ++k) {
      if (!f.potrf(k)) return false;
      for (int c = 0; c < f.chunks(k); ++c) f.trsm(k, c);
      for (int c = 0; c < f.chunks(k); ++c) f.update(k, c);
    }
    return true;
  }
  // Dependencies: potrf(k) after update(k−1, 0) (the last change to panel k); trsm(k, c)
  // after potrf(k); update(k, p) after trsm(k, c) for every c ≥ p and after update(k−1, p + 1)
  // (the previous change to the same panel). The operations are listed step by step with
  // lookahead (step k + 1's potrf and trsm right after update(k, 0)); each thread runs the
  // first free operation of the list whose inputs are done (state 0 free, 1 taken, 2 done).
  // Storage is the calling thread's, kept between calls (no allocation at a repeated size);
  // the team's threads reach it through these references.
  thread_local std::vector<CholeskyTask> tasks_storage;
  thread_local std::vector<Index> index_storage;
  thread_local std::vector<std::atomic<char>> state_storage;
  std::vector<CholeskyTask>& tasks = tasks_storage;
  std::vector<Index>& index = index_storage;
  std::vector<std::atomic<char>>& state = state_storage;
  const Index stride = P + 1;  // index of (kind, k, c): (kind · P + k) · stride + c
  tasks.clear();
  index.assign(static_cast<size_t>(3 * P * stride), -1);
  const auto push = [&](int kind, Index k, int c) {
    index[static_cast<size_t>((kind * P + k) * stride + c)] = static_cast<Index>(tasks.size());
    tasks.push_back({kind, k, c});
  };
  const auto factor_step = [&](Index k) {
    push(0, k, 0);
    for (int c = 0; c < f.chunks(k); ++c) push(1, k, c);
  };
  factor_step(0);
  for (Index k = 0; k + 1 < P; ++k) {
    push(2, k, 0);
    factor_step(k + 1);
    for (int c = 1; c < f.chunks(k); ++c) push(2, k, c);
  }
  const auto count = static_cast<Index>(tasks.size());
  if (static_cast<Index>(state.size()) < count)
    state = std::vector<std::atomic<char>>(static_cast<size_t>(count));
  for (Index i = 0; i < count; ++i)
    state[static_cast<size_t>(i)].store(0, std::memory_order_relaxed);
  const auto is_done = [&](int kind, Index k, int c) {
    const Index i = index[static_cast<size_t>((kind * P + k) * stride + c)];
    return state[static_cast<size_t>(i)].load(std::memory_order_acquire) == 2;
  };
  const auto ready = [&](const CholeskyTask& t) {
    if (t.kind == 0) return t.k == 0 || is_done(2, t.k - 1, 0);
    if (t.kind == 1) return is_done(0, t.k, 0);
    for (int c = t.c; c < f.chunks(t.k); ++c)
      if (!is_done(1, t.k, c)) return false;
    return t.k == 0 || is_done(2, t.k - 1, t.c + 1);
  };
  std::atomic<Index> started{0}, first_open{0};  // every operation before first_open is taken
  std::atomic<bool> failed{false};
#pragma omp parallel num_threads(threads)
  {
    while (started.load(std::memory_order_relaxed) < count) {
      bool ran = false;
      Index open = first_open.load(std::memory_order_relaxed);
      while (open < count &&
             state[static_cast<size_t>(open)].load(std::memory_order_relaxed) != 0)
        ++open;
      for (Index seen = first_open.load(std::memory_order_relaxed);
           seen < open && !first_open.compare_exchange_weak(seen, open);) {
      }
      for (Index i = open; i < count && !ran; ++i) {
        std::atomic<char>& st = state[static_cast<size_t>(i)];
        const CholeskyTask& t = tasks[static_cast<size_t>(i)];
        if (st.load(std::memory_order_relaxed) != 0 || !ready(t)) continue;
        char expected = 0;
        if (!st.compare_exchange_strong(expected, 1)) continue;
        started.fetch_add(1, std::memory_order_relaxed);
        if (!failed.load(std::memory_order_relaxed)) {
          if (t.kind == 0) {
            if (!f.potrf(t.k)) failed.store(true);
          } else if (t.kind == 1) {
            f.trsm(t.k, t.c);
          } else {
            f.update(t.k, t.c);
          }
        }
        st.store(2, std::memory_order_release);
        ran = true;
      }
      if (!ran) std::this_thread::yield();
    }
  }
  return !failed.load();
}

bool cholesky_lower_in_place(double* data, Index n, Index lda, int threads) {
  return blocked_cholesky(data, n, lda, threads);
}

bool cholesky_lower_in_place(float* data, Index n, Index lda, int threads) {
  return blocked_cholesky(data, n, lda, threads);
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
