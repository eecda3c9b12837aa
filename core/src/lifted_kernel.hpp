// Register-blocked product for the lifted recursion (internal to lifted.cpp).
//
// One step of the recursion maps every θ-column j of the workspace independently:
//   X(:, j) ← C · [X(0:n, j); H(:, j)],
// with C = [A | ∂f_A/∂u; rows for the kept inputs] of size R × (n + m) (R ≤ 32) and
// H = ∂h/∂θ (m × k). Column j of the result needs column j of the input only, so the update is
// done in place, one pass over X per step: a block of columns is accumulated in registers
// (C's columns come from L1, each input entry is broadcast once) and stored over its input.
// The summation order is fixed (l = 0 … n + m − 1, one fused multiply-add each), so results do
// not depend on the thread count or on the column blocking.
#pragma once

#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
#include <immintrin.h>
#endif

#include <cstdint>

#include "hygipo/types.hpp"

namespace hygipo::detail {

#if defined(__AVX512F__)
struct Packet {
  using type = __m512d;
  static constexpr int width = 8;
  static type zero() { return _mm512_setzero_pd(); }
  static type load(const double* p) { return _mm512_loadu_pd(p); }
  static void store(double* p, type v) { _mm512_storeu_pd(p, v); }
  static type broadcast(double x) { return _mm512_set1_pd(x); }
  static type fma(type a, type b, type c) { return _mm512_fmadd_pd(a, b, c); }
};
inline constexpr bool kBlockedLiftedKernel = true;
#elif defined(__AVX2__) && defined(__FMA__)
struct Packet {
  using type = __m256d;
  static constexpr int width = 4;
  static type zero() { return _mm256_setzero_pd(); }
  static type load(const double* p) { return _mm256_loadu_pd(p); }
  static void store(double* p, type v) { _mm256_storeu_pd(p, v); }
  static type broadcast(double x) { return _mm256_set1_pd(x); }
  static type fma(type a, type b, type c) { return _mm256_fmadd_pd(a, b, c); }
};
inline constexpr bool kBlockedLiftedKernel = true;
#else
struct Packet {
  static constexpr int width = 1;
};
inline constexpr bool kBlockedLiftedKernel = false;
#endif

/// Most packets per column that the kernel holds in registers: 32 rows either way (AVX-512:
/// 4 of 32 registers' worth per column; AVX2: up to 8 of its 16, one column at a time).
inline constexpr int kMaxLiftedPackets = 32 / Packet::width;

/// Rows of the padded workspace for R product rows, or 0 if the kernel cannot take them.
inline Index blocked_lifted_rows(Index R) {
  if (!kBlockedLiftedKernel || R <= 0) return 0;
  const Index packets = (R + Packet::width - 1) / Packet::width;
  return packets <= kMaxLiftedPackets ? packets * Packet::width : 0;
}

#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
/// Columns j … j + CB − 1 of X (leading dimension V·width) ← C (V·width × (n + m), same
/// leading dimension) times [X(0:n, ·); H(·)] (H: m × k, leading dimension m).
template <int V, int CB>
inline void lifted_column_block(const double* C, int n, int m, double* X, const double* H) {
  constexpr int ld = V * Packet::width;
  typename Packet::type acc[CB][V];
  for (int b = 0; b < CB; ++b)
    for (int v = 0; v < V; ++v) acc[b][v] = Packet::zero();
  for (int l = 0; l < n; ++l) {
    typename Packet::type c[V];
    for (int v = 0; v < V; ++v) c[v] = Packet::load(C + l * ld + v * Packet::width);
    for (int b = 0; b < CB; ++b) {
      const auto x = Packet::broadcast(X[b * ld + l]);
      for (int v = 0; v < V; ++v) acc[b][v] = Packet::fma(c[v], x, acc[b][v]);
    }
  }
  for (int l = 0; l < m; ++l) {
    typename Packet::type c[V];
    for (int v = 0; v < V; ++v) c[v] = Packet::load(C + (n + l) * ld + v * Packet::width);
    for (int b = 0; b < CB; ++b) {
      const auto h = Packet::broadcast(H[b * m + l]);
      for (int v = 0; v < V; ++v) acc[b][v] = Packet::fma(c[v], h, acc[b][v]);
    }
  }
  for (int b = 0; b < CB; ++b)
    for (int v = 0; v < V; ++v) Packet::store(X + b * ld + v * Packet::width, acc[b][v]);
}

template <int V>
inline void lifted_columns_fixed(const double* C, int n, int m, double* X, const double* H,
                                 Index first, Index last) {
  // Column blocks of at most kAccumulators accumulators, which leave registers for C's column
  // and the broadcasts (16 vector registers with AVX2, 32 with AVX-512).
  constexpr int kAccumulators = Packet::width == 8 ? 24 : 12;
  constexpr int CB = V == 1 ? 8 : (kAccumulators / V > 0 ? kAccumulators / V : 1);
  constexpr int ld = V * Packet::width;
  Index j = first;
  for (; j + CB <= last; j += CB) lifted_column_block<V, CB>(C, n, m, X + j * ld, H + j * m);
  for (; j < last; ++j) lifted_column_block<V, 1>(C, n, m, X + j * ld, H + j * m);
}

/// X(:, first:last) ← C · [X(0:n, ·); H(:, ·)] in place; `rows` = blocked_lifted_rows(R) > 0.
inline void lifted_columns(Index rows, const double* C, int n, int m, double* X,
                           const double* H, Index first, Index last) {
  switch (rows / Packet::width) {
    case 1: lifted_columns_fixed<1>(C, n, m, X, H, first, last); break;
    case 2: lifted_columns_fixed<2>(C, n, m, X, H, first, last); break;
    case 3: lifted_columns_fixed<3>(C, n, m, X, H, first, last); break;
    case 4: lifted_columns_fixed<4>(C, n, m, X, H, first, last); break;
#if !defined(__AVX512F__)
    case 5: lifted_columns_fixed<5>(C, n, m, X, H, first, last); break;
    case 6: lifted_columns_fixed<6>(C, n, m, X, H, first, last); break;
    case 7: lifted_columns_fixed<7>(C, n, m, X, H, first, last); break;
    case 8: lifted_columns_fixed<8>(C, n, m, X, H, first, last); break;
#endif
    default: break;  // excluded by blocked_lifted_rows
  }
}
#else
inline void lifted_columns(Index, const double*, int, int, double*, const double*, Index,
                           Index) {}
#endif

/// dst[0 … count) ← src[0 … count). With AVX2/AVX-512 and a vector-aligned dst, by streaming
/// (non-temporal) stores: the lifted outputs are tens of MB, written once and next read after
/// the whole batch, so write-allocating their lines would only read them from memory first and
/// evict the workspace. The caller issues finish_streaming_copies() before the data is read
/// by another thread.
inline void copy_streaming(const double* src, double* dst, Index count) {
  Index i = 0;
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
  constexpr auto bytes = static_cast<std::uintptr_t>(Packet::width * sizeof(double));
  if (reinterpret_cast<std::uintptr_t>(dst) % bytes == 0) {
    for (; i + Packet::width <= count; i += Packet::width) {
#if defined(__AVX512F__)
      _mm512_stream_pd(dst + i, _mm512_loadu_pd(src + i));
#else
      _mm256_stream_pd(dst + i, _mm256_loadu_pd(src + i));
#endif
    }
  }
#endif
  for (; i < count; ++i) dst[i] = src[i];
}

/// Orders the streaming stores before any later store (and so before the data is handed on).
inline void finish_streaming_copies() {
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
  _mm_sfence();
#endif
}

}  // namespace hygipo::detail
