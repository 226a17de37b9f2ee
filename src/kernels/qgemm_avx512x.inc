// The head GEMM kernels for AVX-512 CPUs with VNNI (`vpdpbusd`, int8) or BF16
// (`vdpbf16ps`, bf16), as extension tables of the AVX-512 set (include/bfa/detail/quant.hpp):
// only their own entries are set, and qgemm_dispatch.cpp lays them over the AVX-512 table
// where the CPU has the instructions. src/kernels/qgemm_kernels_avx512{vnni,bf16}.cpp
// define BFA_KERNEL_ISA and are the only files compiled with -mavx512vnni / -mavx512bf16:
// each builds the kernel its flags allow (BFA_KERNEL_AVX512_VNNI / _BF16, kernel_isa.hpp);
// the tests' emulated build (tests/emulated/qgemm_kernels_avx512xemu.cpp) builds both.
// The isolation rules of kernels_impl.inc hold here too (no standard-library templates,
// everything in bfa::kernels::<set>).
//
// Only intrinsics that SIMDe also provides are used in the vector code (the 512-bit loads,
// stores, integer adds, broadcasts, the two dot products and float adds), so that the same
// file compiles for emulation on CPUs without the instructions (tests); the per-row
// conversions and the int8 epilogue use AVX2, which every AVX-512 CPU has.
//
// Why these blocks (expected speed; nothing here was timed on a CPU with the instructions):
// - Register block: 6 rows x 4 panels of 16 channels. 24 zmm accumulators, 4 zmm of
//   weights and one broadcast row value fit the 32 zmm registers with none spilled; per
//   depth step the block issues 24 dot products for 4 weight loads and 6 broadcasts
//   (0.42 loads per dot product, below the 2-3 load ports' rate at 1-2 dot products per
//   cycle). One zmm `vpdpbusd` is 64 u8·s8 multiply-adds into exact int32 sums, one zmm
//   `vdpbf16ps` 32 bf16 multiply-adds, against 16 for a zmm fp32 FMA: at the same issue
//   rate the inner loops do 4x (int8) and 2x (bf16) the fp32 GEMM's work per cycle.
// - Depth block: 256 inputs (int8, 64 steps of 4) or 128 (bf16, 64 pairs), so the block's
//   weights (64 channels x 256 bytes = 16 KB) stay in L1 while every row of the row block
//   streams past them; partial sums of a row block (96 rows x 64 channels, 24 KB, on the
//   stack) carry the sums across depth blocks (int32 or fp32, stored exactly).
// - Row block: 96 rows, so one block's activations (96 x 1152 bytes at the pi0 shape) and
//   all the weights (295 KB int8, 590 KB bf16 at 1152 x 256) stay in L2 across the
//   channel blocks.
#include "bfa/detail/quant.hpp"
#include "kernel_isa.hpp"  // BFA_KERNEL_AVX512_* and the intrinsics (native or emulated)

#if !BFA_KERNEL_AVX512_VNNI && !BFA_KERNEL_AVX512_BF16
#error "qgemm_avx512x.inc: compile with -mavx512vnni or -mavx512bf16 (or emulated)"
#endif

namespace bfa::kernels::BFA_KERNEL_ISA {
namespace {

using detail::KIndex;

inline int load_u32(const void* p) {
  int v;
  __builtin_memcpy(&v, p, 4);
  return v;
}

constexpr int kMr = 6;         // rows per register block
constexpr int kNp = 4;         // panels of 16 channels per register block
constexpr KIndex kSteps = 64;  // depth steps per depth block (of 4 inputs int8, 2 bf16)
constexpr KIndex kMb = 96;     // rows per row block
constexpr KIndex kNb = kNp * 16;

#if BFA_KERNEL_AVX512_VNNI
using detail::PackedInt8;

// y[n0 + j] += (float(sums[j] − comp) · scale) · a_scale for the columns below w.out: the
// three rounded operations, in the order of every other set (qgemm_impl.inc).
inline void dequantize16(const std::int32_t* sums, const PackedInt8& w, KIndex n0, float a_scale,
                         float* y) {
  if (n0 + 16 <= w.out) {
    const __m256 as = _mm256_set1_ps(a_scale);
    for (int h = 0; h < 16; h += 8) {
      const __m256i s = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(sums + h));
      const __m256i c = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(w.comp + n0 + h));
      const __m256 r = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(s, c)),
                                     _mm256_loadu_ps(w.scale + n0 + h));
      _mm256_storeu_ps(y + n0 + h,
                       _mm256_add_ps(_mm256_loadu_ps(y + n0 + h), _mm256_mul_ps(r, as)));
    }
    return;
  }
  for (KIndex j = 0; j < 16 && n0 + j < w.out; ++j) {
    const float r = float(sums[j] - w.comp[n0 + j]) * w.scale[n0 + j];
    y[n0 + j] = y[n0 + j] + r * a_scale;
  }
}

// MR rows x NP panels over depth steps [k0, k1): from zero (first) or the partial sums,
// into the partial sums, or at the last depth block dequantised into y.
template <int MR, int NP>
void block_int8(const std::uint8_t* a, KIndex lda, const std::int8_t* panels, KIndex k4s, KIndex k0,
                KIndex k1, std::int32_t* part, bool first, bool last, const float* a_scale,
                const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  __m512i acc[MR][NP];
#pragma GCC unroll 8
  for (int i = 0; i < MR; ++i)
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j)
      acc[i][j] = first ? _mm512_setzero_si512() : _mm512_loadu_si512(part + i * kNb + j * 16);
  for (KIndex k = k0; k < k1; ++k) {
    __m512i wv[NP];
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j) wv[j] = _mm512_loadu_si512(panels + (j * k4s + k) * 64);
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      const __m512i b = _mm512_set1_epi32(load_u32(a + i * lda + k * 4));
#pragma GCC unroll 8
      for (int j = 0; j < NP; ++j) acc[i][j] = _mm512_dpbusd_epi32(acc[i][j], b, wv[j]);
    }
  }
#pragma GCC unroll 8
  for (int i = 0; i < MR; ++i)
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j) _mm512_storeu_si512(part + i * kNb + j * 16, acc[i][j]);
  if (!last) return;
#pragma GCC unroll 8
  for (int i = 0; i < MR; ++i)
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j)
      dequantize16(part + i * kNb + j * 16, w, n0 + j * 16, a_scale[i], y + i * y_stride);
}

using BlockInt8 = void (*)(const std::uint8_t*, KIndex, const std::int8_t*, KIndex, KIndex, KIndex,
                           std::int32_t*, bool, bool, const float*, const PackedInt8&, KIndex,
                           float*, KIndex);
template <int NP>
struct RowsInt8 {
  static constexpr BlockInt8 fn[kMr] = {&block_int8<1, NP>, &block_int8<2, NP>, &block_int8<3, NP>,
                                        &block_int8<4, NP>, &block_int8<5, NP>, &block_int8<6, NP>};
};
const BlockInt8* const kBlocksInt8[kNp] = {RowsInt8<1>::fn, RowsInt8<2>::fn, RowsInt8<3>::fn,
                                           RowsInt8<4>::fn};

// The weights come in panels of 16 channels (QuantKernels::int8_panel = 16).
void gemm_int8(const std::uint8_t* a, KIndex rows, const float* a_scale, const PackedInt8& w,
               float* y, KIndex y_stride) {
  const KIndex k4s = w.padded_in / 4, lda = w.padded_in;
  alignas(64) std::int32_t part[kMb * kNb];
  for (KIndex m0 = 0; m0 < rows; m0 += kMb) {
    const KIndex m1 = m0 + kMb < rows ? m0 + kMb : rows;
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += kNb) {
      const int np = int((w.padded_out - n0) / 16 < kNp ? (w.padded_out - n0) / 16 : kNp);
      const std::int8_t* panels = w.weights + (n0 / 16) * k4s * 64;
      for (KIndex k0 = 0; k0 < k4s; k0 += kSteps) {
        const KIndex k1 = k0 + kSteps < k4s ? k0 + kSteps : k4s;
        for (KIndex m = m0; m < m1; m += kMr) {
          const int r = int(m1 - m < kMr ? m1 - m : kMr);
          kBlocksInt8[np - 1][r - 1](a + m * lda, lda, panels, k4s, k0, k1, part + (m - m0) * kNb,
                                     k0 == 0, k1 == k4s, a_scale + m, w, n0, y + m * y_stride,
                                     y_stride);
        }
      }
    }
  }
}
#endif  // BFA_KERNEL_AVX512_VNNI

#if BFA_KERNEL_AVX512_BF16
using detail::PackedBf16;

// The bf16 bits of x, rounded to nearest even; NaN quiet and NaN (round_bf16's rule).
inline std::uint16_t bf16_bits(float x) {
  unsigned u;
  __builtin_memcpy(&u, &x, 4);
  if ((u & 0x7fffffffu) > 0x7f800000u) return std::uint16_t((u | 0x00400000u) >> 16);
  return std::uint16_t((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}

void to_bf16(const float* src, KIndex stride, KIndex rows, KIndex cols, KIndex padded_cols,
             std::uint16_t* dst) {
  const __m256i abs_mask = _mm256_set1_epi32(0x7fffffff), inf = _mm256_set1_epi32(0x7f800000);
  const __m256i bias = _mm256_set1_epi32(0x7fff), one = _mm256_set1_epi32(1),
                quiet = _mm256_set1_epi32(0x00400000);
  for (KIndex r = 0; r < rows; ++r) {
    const float* s = src + r * stride;
    std::uint16_t* d = dst + r * padded_cols;
    KIndex c = 0;
    // 16 floats: the integer rounding of bf16_bits on two packets, then packed to 16 bits
    // (an unsigned pack of values below 2¹⁶, lane order restored by the permute).
    auto round8 = [&](const float* p) {
      const __m256i u = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
      const __m256i nan = _mm256_cmpgt_epi32(_mm256_and_si256(u, abs_mask), inf);
      const __m256i lsb = _mm256_and_si256(_mm256_srli_epi32(u, 16), one);
      const __m256i rounded = _mm256_add_epi32(_mm256_add_epi32(u, bias), lsb);
      return _mm256_srli_epi32(_mm256_blendv_epi8(rounded, _mm256_or_si256(u, quiet), nan), 16);
    };
    for (; c + 16 <= cols; c += 16) {
      const __m256i packed = _mm256_packus_epi32(round8(s + c), round8(s + c + 8));
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(d + c),
                          _mm256_permute4x64_epi64(packed, 0xd8));
    }
    for (; c < cols; ++c) d[c] = bf16_bits(s[c]);
    for (; c < padded_cols; ++c) d[c] = 0;
  }
}

inline __m512bh as_bf16(__m512i x) {
  __m512bh r;
  __builtin_memcpy(&r, &x, 64);
  return r;
}

// MR rows x NP panels over depth pairs [k0, k1), as block_int8 (fp32 partial sums).
template <int MR, int NP>
void block_bf16(const std::uint16_t* a, KIndex lda, const std::uint16_t* panels, KIndex k2s,
                KIndex k0, KIndex k1, float* part, bool first, bool last, const PackedBf16& w,
                KIndex n0, float* y, KIndex y_stride) {
  __m512 acc[MR][NP];
#pragma GCC unroll 8
  for (int i = 0; i < MR; ++i)
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j)
      acc[i][j] = first ? _mm512_setzero_ps() : _mm512_loadu_ps(part + i * kNb + j * 16);
  for (KIndex k = k0; k < k1; ++k) {
    __m512bh wv[NP];
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j) wv[j] = as_bf16(_mm512_loadu_si512(panels + (j * k2s + k) * 32));
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      const __m512bh b = as_bf16(_mm512_set1_epi32(load_u32(a + i * lda + k * 2)));
#pragma GCC unroll 8
      for (int j = 0; j < NP; ++j) acc[i][j] = _mm512_dpbf16_ps(acc[i][j], wv[j], b);
    }
  }
  if (!last) {
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i)
#pragma GCC unroll 8
      for (int j = 0; j < NP; ++j) _mm512_storeu_ps(part + i * kNb + j * 16, acc[i][j]);
    return;
  }
#pragma GCC unroll 8
  for (int i = 0; i < MR; ++i) {
    float* yr = y + i * y_stride;
#pragma GCC unroll 8
    for (int j = 0; j < NP; ++j) {
      const KIndex n = n0 + j * 16;
      if (n + 16 <= w.out) {
        _mm512_storeu_ps(yr + n, _mm512_add_ps(_mm512_loadu_ps(yr + n), acc[i][j]));
      } else {
        float sums[16];
        _mm512_storeu_ps(sums, acc[i][j]);
        for (KIndex c = 0; c < 16 && n + c < w.out; ++c) yr[n + c] = yr[n + c] + sums[c];
      }
    }
  }
}

using BlockBf16 = void (*)(const std::uint16_t*, KIndex, const std::uint16_t*, KIndex, KIndex,
                           KIndex, float*, bool, bool, const PackedBf16&, KIndex, float*, KIndex);
template <int NP>
struct RowsBf16 {
  static constexpr BlockBf16 fn[kMr] = {&block_bf16<1, NP>, &block_bf16<2, NP>, &block_bf16<3, NP>,
                                        &block_bf16<4, NP>, &block_bf16<5, NP>, &block_bf16<6, NP>};
};
const BlockBf16* const kBlocksBf16[kNp] = {RowsBf16<1>::fn, RowsBf16<2>::fn, RowsBf16<3>::fn,
                                           RowsBf16<4>::fn};

void gemm_bf16(const std::uint16_t* a, KIndex rows, const PackedBf16& w, float* y,
               KIndex y_stride) {
  const KIndex k2s = w.padded_in / 2, lda = w.padded_in;
  alignas(64) float part[kMb * kNb];
  for (KIndex m0 = 0; m0 < rows; m0 += kMb) {
    const KIndex m1 = m0 + kMb < rows ? m0 + kMb : rows;
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += kNb) {
      const int np = int((w.padded_out - n0) / 16 < kNp ? (w.padded_out - n0) / 16 : kNp);
      const std::uint16_t* panels = w.weights + (n0 / 16) * k2s * 32;
      for (KIndex k0 = 0; k0 < k2s; k0 += kSteps) {
        const KIndex k1 = k0 + kSteps < k2s ? k0 + kSteps : k2s;
        for (KIndex m = m0; m < m1; m += kMr) {
          const int r = int(m1 - m < kMr ? m1 - m : kMr);
          kBlocksBf16[np - 1][r - 1](a + m * lda, lda, panels, k2s, k0, k1, part + (m - m0) * kNb,
                                     k0 == 0, k1 == k2s, w, n0, y + m * y_stride, y_stride);
        }
      }
    }
  }
}
#endif  // BFA_KERNEL_AVX512_BF16

}  // namespace

extern const detail::QuantKernels quant_table;
const detail::QuantKernels quant_table = {::bfa::Isa::avx512,
                                          nullptr,
#if BFA_KERNEL_AVX512_VNNI
                                          &gemm_int8,
#else
                                           nullptr,
#endif
                                          nullptr,
                                          16,
#if BFA_KERNEL_AVX512_BF16
                                          &to_bf16,
                                          &gemm_bf16,
#else
                                           nullptr,
                                           nullptr,
#endif
                                          "vpdpbusd (AVX-512 VNNI), 6 rows x 64 channels",
                                          "vdpbf16ps (AVX-512 BF16), 6 rows x 64 channels"};

}  // namespace bfa::kernels::BFA_KERNEL_ISA
