// The few BLAS-3 calls the update needs. The BLAS itself runs single-threaded; the update
// parallelizes over fixed column panels, so results do not depend on the thread count.
#pragma once

#include <string>

#include "hygipo/types.hpp"

namespace hygipo {

/// Width of the column panels of syrk_lower_add: fixed, so the summation order of every entry
/// is the same for any thread count.
inline constexpr int kSyrkPanel = 256;

/// Lower triangle of C += alpha · AᵀA. Only the lower triangle of C is referenced. Computed
/// panel by panel (dsyrk on the diagonal block, dgemm below it), the panels spread over
/// `threads` OpenMP threads; bitwise the same result for every `threads`.
void syrk_lower_add(const Matrix& A, double alpha, Matrix& C, int threads = 1);
/// The same on raw column-major storage: A is rows × cols with leading dimension lda, C is
/// cols × cols with leading dimension ldc (blocks of larger buffers).
void syrk_lower_add(const double* A, Index rows, Index cols, Index lda, double alpha, double* C,
                    Index ldc, int threads);
/// The same in single precision (OpenBLAS ssyrk/sgemm, the same fixed panels): about twice the
/// double rate; each entry is a float32 sum, so it differs from the double one by about
/// √rows · 2⁻²⁴ of √(C_ii C_jj) (LearnerSettings::hessian_precision).
void syrk_lower_add(const float* A, Index rows, Index cols, Index lda, float alpha, float* C,
                    Index ldc, int threads);
/// A = LLᵀ in place (LAPACK dpotrf): on success the lower triangle of A holds L, the strict
/// upper triangle is left as it was. False when A is not square or not (numerically) positive
/// definite. Unlike Eigen's blocked LLT for large A, it takes no heap memory: OpenBLAS packs into
/// its own preallocated buffers.
bool cholesky_lower_in_place(Matrix& A);
/// The same on the n × n matrix at `data` with leading dimension lda (a block of a buffer),
/// blocked right-looking in fixed panels of kSyrkPanel (dpotrf on the diagonal block, dtrsm on
/// the panel below in fixed row chunks, the trailing update as in syrk_lower_add), the panels'
/// pieces spread over `threads` OpenMP threads: bitwise the same factor for every `threads`.
bool cholesky_lower_in_place(double* data, Index n, Index lda, int threads);
/// The same in single precision (spotrf, strsm, ssyrk, sgemm): about twice the double rate.
bool cholesky_lower_in_place(float* data, Index n, Index lda, int threads);
/// H⁻¹ from its Cholesky factor: `data` (n × n, leading dimension lda) holds L in its lower
/// triangle on entry and H⁻¹ = L⁻ᵀL⁻¹ in full (both triangles) on return (LAPACK dpotri,
/// 2n³/3 flops, then the lower triangle mirrored). False when L is singular.
bool cholesky_inverse_in_place(double* data, Index n, Index lda);
/// The kernel OpenBLAS runs in this process ("Haswell", "SkylakeX", "Cooperlake", …): a
/// DYNAMIC_ARCH OpenBLAS picks it when it loads, from OPENBLAS_CORETYPE if set, else from the
/// CPU. It sets the last bits of every BLAS result, so runs on two machines (or with two
/// OPENBLAS_CORETYPE values) agree only to roundoff; `hygipo train` records it in run.json.
std::string blas_kernel_name();
/// Makes OpenBLAS single-threaded for the whole process: OpenBLAS splits its work by its thread
/// count, which changes the last bits of the result (issue 10 #17). Process state: the program
/// calls it once at start (the CLI, the Python module via run_train, the benchmarks).
void use_single_threaded_blas();

}  // namespace hygipo
