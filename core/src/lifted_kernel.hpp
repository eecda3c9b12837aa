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

#if defined(__AVX512F__)
/// The lower half of a Packet (4 doubles): the last packet of a column whose rows end in its
/// first half. On AVX-512 machines that split a 512-bit operation in two 256-bit ones (Zen 4),
/// it costs half a full packet's multiply-adds.
struct HalfPacket {
  using type = __m256d;
  static type zero() { return _mm256_setzero_pd(); }
  static type load(const double* p) { return _mm256_loadu_pd(p); }
  static void store(double* p, type v) { _mm256_storeu_pd(p, v); }
  static type broadcast(double x) { return _mm256_set1_pd(x); }
  static type fma(type a, type b, type c) { return _mm256_fmadd_pd(a, b, c); }
};
inline constexpr bool kHalfPackets = true;
#else
using HalfPacket = Packet;  // not used: kHalfPackets is false
inline constexpr bool kHalfPackets = false;
#endif

#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
/// Columns j … j + CB − 1 of X (leading dimension V·width) ← C (V·width × (n + m), same
/// leading dimension) times [X(0:n, ·); H(·)] (H: m × k, leading dimension m). Half: the last
/// packet's upper half (padding rows, which stay zero) is neither computed nor stored.
template <int V, int CB, bool Half>
inline void lifted_column_block(const double* C, int n, int m, double* X, const double* H) {
  constexpr int ld = V * Packet::width;
  constexpr int VF = Half ? V - 1 : V;  // full packets
  constexpr int VH = Half ? 1 : 0;      // its half packet
  constexpr int half_offset = VF * Packet::width;
  typename Packet::type acc[CB][VF > 0 ? VF : 1];
  typename HalfPacket::type acc_half[CB][1];
  for (int b = 0; b < CB; ++b) {
    for (int v = 0; v < VF; ++v) acc[b][v] = Packet::zero();
    if constexpr (VH) acc_half[b][0] = HalfPacket::zero();
  }
  // One column of C times broadcast(x[b]) into the accumulators, for every column b.
  const auto accumulate = [&](const double* c_col, const double* x, int x_stride) {
    typename Packet::type c[VF > 0 ? VF : 1];
    for (int v = 0; v < VF; ++v) c[v] = Packet::load(c_col + v * Packet::width);
    typename HalfPacket::type c_half{};
    if constexpr (VH) c_half = HalfPacket::load(c_col + half_offset);
    for (int b = 0; b < CB; ++b) {
      const double xb = x[b * x_stride];
      const auto xv = Packet::broadcast(xb);
      for (int v = 0; v < VF; ++v) acc[b][v] = Packet::fma(c[v], xv, acc[b][v]);
      if constexpr (VH)
        acc_half[b][0] = HalfPacket::fma(c_half, HalfPacket::broadcast(xb), acc_half[b][0]);
    }
  };
  for (int l = 0; l < n; ++l) accumulate(C + l * ld, X + l, ld);
  for (int l = 0; l < m; ++l) accumulate(C + (n + l) * ld, H + l, m);
  for (int b = 0; b < CB; ++b) {
    for (int v = 0; v < VF; ++v) Packet::store(X + b * ld + v * Packet::width, acc[b][v]);
    if constexpr (VH) HalfPacket::store(X + b * ld + half_offset, acc_half[b][0]);
  }
}

template <int V, bool Half>
inline void lifted_columns_fixed(const double* C, int n, int m, double* X, const double* H,
                                 Index first, Index last) {
  // Column blocks of at most kAccumulators accumulators, which leave registers for C's column
  // and the broadcasts (16 vector registers with AVX2, 32 with AVX-512).
  constexpr int kAccumulators = Packet::width == 8 ? 24 : 12;
  constexpr int CB = V == 1 ? 8 : (kAccumulators / V > 0 ? kAccumulators / V : 1);
  constexpr int ld = V * Packet::width;
  Index j = first;
  for (; j + CB <= last; j += CB) lifted_column_block<V, CB, Half>(C, n, m, X + j * ld, H + j * m);
  for (; j < last; ++j) lifted_column_block<V, 1, Half>(C, n, m, X + j * ld, H + j * m);
}

template <bool Half>
inline void lifted_columns_dispatch(Index rows, const double* C, int n, int m, double* X,
                                    const double* H, Index first, Index last) {
  switch (rows / Packet::width) {
    case 1: lifted_columns_fixed<1, Half>(C, n, m, X, H, first, last); break;
    case 2: lifted_columns_fixed<2, Half>(C, n, m, X, H, first, last); break;
    case 3: lifted_columns_fixed<3, Half>(C, n, m, X, H, first, last); break;
    case 4: lifted_columns_fixed<4, Half>(C, n, m, X, H, first, last); break;
#if !defined(__AVX512F__)
    case 5: lifted_columns_fixed<5, Half>(C, n, m, X, H, first, last); break;
    case 6: lifted_columns_fixed<6, Half>(C, n, m, X, H, first, last); break;
    case 7: lifted_columns_fixed<7, Half>(C, n, m, X, H, first, last); break;
    case 8: lifted_columns_fixed<8, Half>(C, n, m, X, H, first, last); break;
#endif
    default: break;  // excluded by blocked_lifted_rows
  }
}

/// X(:, first:last) ← C · [X(0:n, ·); H(:, ·)] in place; `rows` = blocked_lifted_rows(R) > 0
/// for the R product rows `used_rows` (the rest are zero padding). Every computed entry is the
/// same sum in the same order whichever packets compute it.
inline void lifted_columns(Index rows, Index used_rows, const double* C, int n, int m, double* X,
                           const double* H, Index first, Index last) {
  const Index in_last = used_rows - (rows - Packet::width);  // rows used of the last packet
  if (kHalfPackets && in_last <= Packet::width / 2)
    lifted_columns_dispatch<kHalfPackets>(rows, C, n, m, X, H, first, last);
  else
    lifted_columns_dispatch<false>(rows, C, n, m, X, H, first, last);
}
#else
inline void lifted_columns(Index, Index, const double*, int, int, double*, const double*, Index,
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
