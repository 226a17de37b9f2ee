// The reduced-precision head kernels (include/bfa/detail/quant.hpp), compiled once per
// instruction set: src/kernels/qgemm_kernels_<set>.cpp define BFA_KERNEL_ISA and
// BFA_KERNEL_ENUM, include this file and are compiled with that set's flags and
// -ffp-contract=off. The isolation rules of kernels_impl.inc hold here too: no Eigen, no
// standard-library templates or inline functions, everything in an anonymous namespace
// inside bfa::kernels::<set> (tests/cmake/check_kernel_objects.cmake checks the object).
//
// The int8 product is an exact int32 sum on every set (detail/quant.hpp proves that the
// AVX2 kernel's int16 steps cannot saturate), and the float epilogue is the same three
// rounded operations in the same order, so every set gives the same bits. The AVX-512 set
// runs the AVX2 code (its flags include AVX2): AVX-512 BW would double the lanes but not
// the multiplies per cycle on the cores measured, and without VNNI there is no fused
// u8·s8 dot product to gain from. The NEON set (BFA_KERNEL_NEON) has its own branches:
// the quantisation four lanes a step, the int8 product by widening multiplies (smull,
// smlal, sadalp: exact as below); qgemm_kernels_neondot.cpp adds `sdot` where the CPU has
// the dot-product extension.
#include "bfa/detail/quant.hpp"
#include "kernel_isa.hpp"  // BFA_KERNEL_AVX512* and the intrinsics (native or emulated)

namespace bfa::kernels::BFA_KERNEL_ISA {
namespace {

using detail::KIndex;
using detail::PackedInt8;

// max(x, m) with the SSE/AVX rule: m when x is NaN.
inline float max_rule(float x, float m) {
  return x > m ? x : m;
}
inline float min_rule(float x, float m) {
  return x < m ? x : m;
}
inline float abs_bits(float x) {
  unsigned u;
  __builtin_memcpy(&u, &x, 4);
  u &= 0x7fffffffu;
  __builtin_memcpy(&x, &u, 4);
  return x;
}
constexpr float kLevels = float(detail::kInt8ActLevels);

inline std::uint8_t quantize_one(float x, float inv) {
  float t = x * inv;
  t = max_rule(t, -kLevels);
  t = min_rule(t, kLevels);
  return std::uint8_t(int(__builtin_rintf(t)) + detail::kInt8ActOffset);
}

void quantize_rows(const float* x, KIndex stride, KIndex rows, KIndex cols, KIndex padded_cols,
                   std::uint8_t* dst, float* scale) {
  for (KIndex r = 0; r < rows; ++r) {
    const float* row = x + r * stride;
    std::uint8_t* out = dst + r * padded_cols;
    KIndex c = 0;
    float m = 0.0f;
#if defined(__AVX2__)
    // Four running maxima (the order of a max does not change it), then the tail.
    const __m256 sign = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
    __m256 m0 = _mm256_setzero_ps(), m1 = m0, m2 = m0, m3 = m0;
    for (; c + 32 <= cols; c += 32) {
      m0 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(row + c), sign), m0);
      m1 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(row + c + 8), sign), m1);
      m2 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(row + c + 16), sign), m2);
      m3 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(row + c + 24), sign), m3);
    }
    for (; c + 8 <= cols; c += 8)
      m0 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(row + c), sign), m0);
    const __m256 mv = _mm256_max_ps(_mm256_max_ps(m0, m1), _mm256_max_ps(m2, m3));
    float lanes[8];
    _mm256_storeu_ps(lanes, mv);
    for (int i = 0; i < 8; ++i) m = max_rule(lanes[i], m);
#elif BFA_KERNEL_NEON
    // max_rule lane by lane (a compare and a select: FMAX would return NaN, FMAXNM a
    // signalling NaN's quiet copy), four running maxima, then the tail.
    float32x4_t m0 = vdupq_n_f32(0.0f), m1 = m0, m2 = m0, m3 = m0;
    const auto vmax_rule = [](float32x4_t x, float32x4_t mv) {
      return vbslq_f32(vcgtq_f32(x, mv), x, mv);
    };
    for (; c + 16 <= cols; c += 16) {
      m0 = vmax_rule(vabsq_f32(vld1q_f32(row + c)), m0);
      m1 = vmax_rule(vabsq_f32(vld1q_f32(row + c + 4)), m1);
      m2 = vmax_rule(vabsq_f32(vld1q_f32(row + c + 8)), m2);
      m3 = vmax_rule(vabsq_f32(vld1q_f32(row + c + 12)), m3);
    }
    for (; c + 4 <= cols; c += 4) m0 = vmax_rule(vabsq_f32(vld1q_f32(row + c)), m0);
    const float32x4_t mv = vmax_rule(vmax_rule(m0, m1), vmax_rule(m2, m3));
    for (int i = 0; i < 4; ++i) m = max_rule(mv[i], m);
#endif
    for (; c < cols; ++c) m = max_rule(abs_bits(row[c]), m);
    const float inv = m > 0.0f ? kLevels / m : 0.0f;
    scale[r] = m > 0.0f ? m / kLevels : 0.0f;
    c = 0;
#if defined(__AVX2__)
    // clamp, round to int32, pack with signed saturation (a no-op: |q| ≤ 63) to bytes,
    // then add the offset bytewise.
    const __m256 vinv = _mm256_set1_ps(inv), lo = _mm256_set1_ps(-kLevels),
                 hi = _mm256_set1_ps(kLevels);
    const __m256i off = _mm256_set1_epi8(char(detail::kInt8ActOffset));
    const __m256i order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    auto q8 = [&](const float* p) {
      __m256 t = _mm256_mul_ps(_mm256_loadu_ps(p), vinv);
      t = _mm256_min_ps(_mm256_max_ps(t, lo), hi);
      return _mm256_cvtps_epi32(t);
    };
    for (; c + 32 <= cols; c += 32) {
      const __m256i ab = _mm256_packs_epi32(q8(row + c), q8(row + c + 8));
      const __m256i cd = _mm256_packs_epi32(q8(row + c + 16), q8(row + c + 24));
      const __m256i bytes = _mm256_permutevar8x32_epi32(_mm256_packs_epi16(ab, cd), order);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + c), _mm256_add_epi8(bytes, off));
    }
#elif BFA_KERNEL_NEON
    // clamp (max_rule, min_rule: NaN becomes −L), round to nearest even (fcvtns, rintf's
    // rounding), narrow to bytes (no saturation needed: |q| ≤ 63), add the offset.
    const float32x4_t vinv = vdupq_n_f32(inv), lo = vdupq_n_f32(-kLevels),
                      hi = vdupq_n_f32(kLevels);
    const int8x16_t off = vdupq_n_s8(std::int8_t(detail::kInt8ActOffset));
    const auto q4 = [&](const float* p) {
      float32x4_t t = vmulq_f32(vld1q_f32(p), vinv);
      t = vbslq_f32(vcgtq_f32(t, lo), t, lo);
      t = vbslq_f32(vcltq_f32(t, hi), t, hi);
      return vmovn_s32(vcvtnq_s32_f32(t));
    };
    for (; c + 16 <= cols; c += 16) {
      const int8x8_t ab = vmovn_s16(vcombine_s16(q4(row + c), q4(row + c + 4)));
      const int8x8_t cd = vmovn_s16(vcombine_s16(q4(row + c + 8), q4(row + c + 12)));
      vst1q_u8(out + c, vreinterpretq_u8_s8(vaddq_s8(vcombine_s8(ab, cd), off)));
    }
#endif
    for (; c < cols; ++c) out[c] = quantize_one(row[c], inv);
    for (; c < padded_cols; ++c) out[c] = std::uint8_t(detail::kInt8ActOffset);
  }
}

// y[m, n0..n0+16) += the dequantised sums acc[m][0..16) (columns below w.out only).
inline void store_row(const std::int32_t* acc, const PackedInt8& w, KIndex n0, float a_scale,
                      float* y) {
  for (KIndex j = 0; j < 16 && n0 + j < w.out; ++j) {
    const float r = float(acc[j] - w.comp[n0 + j]) * w.scale[n0 + j];
    y[n0 + j] = y[n0 + j] + r * a_scale;
  }
}

#if defined(__AVX2__)
// MR rows x 16 output channels (two packets of 8) over the whole depth, 8 deep per step:
// the products of depths k..k+3 and k+4..k+7 (two `vpmaddubsw`) are added in int16 and
// widened once (one `vpmaddwd`); detail/quant.hpp has why no lane can saturate.
template <int MR>
void micro(const std::uint8_t* a, KIndex lda, const std::int8_t* panel, KIndex k4s,
           const float* a_scale, const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  __m256i acc[MR][2];
  for (int i = 0; i < MR; ++i) acc[i][0] = acc[i][1] = _mm256_setzero_si256();
  const __m256i ones = _mm256_set1_epi16(1);
  const __m256i* p0 = reinterpret_cast<const __m256i*>(panel);
  const __m256i* p1 = reinterpret_cast<const __m256i*>(panel + k4s * 32);
  for (KIndex k = 0; k < k4s; k += 2) {  // k4s is even: the depth is padded to 8
    const __m256i w0 = _mm256_load_si256(p0 + k), v0 = _mm256_load_si256(p0 + k + 1);
    const __m256i w1 = _mm256_load_si256(p1 + k), v1 = _mm256_load_si256(p1 + k + 1);
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      int lo, hi;
      __builtin_memcpy(&lo, a + i * lda + k * 4, 4);
      __builtin_memcpy(&hi, a + i * lda + k * 4 + 4, 4);
      const __m256i b = _mm256_set1_epi32(lo), c = _mm256_set1_epi32(hi);
      const __m256i s0 = _mm256_add_epi16(_mm256_maddubs_epi16(b, w0), _mm256_maddubs_epi16(c, v0));
      const __m256i s1 = _mm256_add_epi16(_mm256_maddubs_epi16(b, w1), _mm256_maddubs_epi16(c, v1));
      acc[i][0] = _mm256_add_epi32(acc[i][0], _mm256_madd_epi16(s0, ones));
      acc[i][1] = _mm256_add_epi32(acc[i][1], _mm256_madd_epi16(s1, ones));
    }
  }
  const bool full = n0 + 16 <= w.out;
  const __m256i c0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(w.comp + n0));
  const __m256i c1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(w.comp + n0 + 8));
  const __m256 s0 = _mm256_loadu_ps(w.scale + n0), s1 = _mm256_loadu_ps(w.scale + n0 + 8);
  for (int i = 0; i < MR; ++i) {
    float* yr = y + i * y_stride;
    const __m256 as = _mm256_set1_ps(a_scale[i]);
    const __m256 r0 = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(acc[i][0], c0)), s0);
    const __m256 r1 = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(acc[i][1], c1)), s1);
    if (full) {
      _mm256_storeu_ps(yr + n0, _mm256_add_ps(_mm256_loadu_ps(yr + n0), _mm256_mul_ps(r0, as)));
      _mm256_storeu_ps(yr + n0 + 8,
                       _mm256_add_ps(_mm256_loadu_ps(yr + n0 + 8), _mm256_mul_ps(r1, as)));
    } else {
      std::int32_t sums[16];
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(sums), acc[i][0]);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(sums + 8), acc[i][1]);
      store_row(sums, w, n0, a_scale[i], yr);
    }
  }
}

// Rows per register block: 6 accumulators, 4 weight packets, 2 broadcasts, 2 sums and the
// ones fit the 16 registers (6 rows of 2 packets spilled accumulators to the stack).
constexpr int kMr = 3;
constexpr KIndex kMb = 64;  // rows per cache block: 64 rows of 1152 bytes, and all the
                            // weights (295 KB at 1152 x 256), stay in L2

template <int MR>
void micro_rows(const std::uint8_t* a, KIndex lda, int rows, const std::int8_t* panel, KIndex k4s,
                const float* a_scale, const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  if constexpr (MR > 1) {
    if (rows < MR) {
      micro_rows<MR - 1>(a, lda, rows, panel, k4s, a_scale, w, n0, y, y_stride);
      return;
    }
  }
  micro<MR>(a, lda, panel, k4s, a_scale, w, n0, y, y_stride);
}

void gemm_int8(const std::uint8_t* a, KIndex rows, const float* a_scale, const PackedInt8& w,
               float* y, KIndex y_stride) {
  const KIndex k4s = w.padded_in / 4, lda = w.padded_in;
  for (KIndex m0 = 0; m0 < rows; m0 += kMb) {
    const KIndex m1 = m0 + kMb < rows ? m0 + kMb : rows;
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += 16) {
      const std::int8_t* panel = w.weights + (n0 / 8) * k4s * 32;
      for (KIndex m = m0; m < m1; m += kMr) {
        const int r = int(m1 - m < kMr ? m1 - m : kMr);
        micro_rows<kMr>(a + m * lda, lda, r, panel, k4s, a_scale + m, w, n0, y + m * y_stride,
                        y_stride);
      }
    }
  }
}
#elif BFA_KERNEL_NEON
// MR rows x 16 output channels (two panels of 8) over the whole depth, two depth steps of
// 4 at a time: per pair of channels, `smull` multiplies the 8 bytes of step k (the
// activations are at most 127, so they are valid signed bytes) into int16 lanes, `smlal`
// adds step k + 1's products, and `sadalp` adds adjacent lanes into int32. Each int16 lane
// holds two products, |lane| ≤ 2·127·64 = 16256: nothing saturates or wraps, and the
// int32 sums are exact, the sums of every other set.
template <int MR>
void micro(const std::uint8_t* a, KIndex lda, const std::int8_t* panel, KIndex k4s,
           const float* a_scale, const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  // acc[i][2q], acc[i][2q + 1]: channels 4q, 4q + 1 and 4q + 2, 4q + 3 of row i, each
  // channel in two lanes (depths 0-1 and 2-3 of every step).
  int32x4_t acc[MR][8];
  for (int i = 0; i < MR; ++i)
    for (int h = 0; h < 8; ++h) acc[i][h] = vdupq_n_s32(0);
  const std::int8_t* p0 = panel;
  const std::int8_t* p1 = panel + k4s * 32;
  for (KIndex k = 0; k < k4s; k += 2) {  // k4s is even: the depth is padded to 8
    int8x16_t wa[4], wb[4];  // channels 0-3, 4-7 (first panel), 8-11, 12-15; steps k, k + 1
    wa[0] = vld1q_s8(p0 + k * 32), wa[1] = vld1q_s8(p0 + k * 32 + 16);
    wa[2] = vld1q_s8(p1 + k * 32), wa[3] = vld1q_s8(p1 + k * 32 + 16);
    wb[0] = vld1q_s8(p0 + k * 32 + 32), wb[1] = vld1q_s8(p0 + k * 32 + 48);
    wb[2] = vld1q_s8(p1 + k * 32 + 32), wb[3] = vld1q_s8(p1 + k * 32 + 48);
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      std::uint32_t lo, hi;
      __builtin_memcpy(&lo, a + i * lda + k * 4, 4);
      __builtin_memcpy(&hi, a + i * lda + k * 4 + 4, 4);
      const int8x16_t x0 = vreinterpretq_s8_u32(vdupq_n_u32(lo));
      const int8x16_t x1 = vreinterpretq_s8_u32(vdupq_n_u32(hi));
#pragma GCC unroll 4
      for (int q = 0; q < 4; ++q) {
        const int16x8_t l = vmlal_s8(vmull_s8(vget_low_s8(x0), vget_low_s8(wa[q])),
                                     vget_low_s8(x1), vget_low_s8(wb[q]));
        const int16x8_t h = vmlal_high_s8(vmull_high_s8(x0, wa[q]), x1, wb[q]);
        acc[i][2 * q] = vpadalq_s16(acc[i][2 * q], l);
        acc[i][2 * q + 1] = vpadalq_s16(acc[i][2 * q + 1], h);
      }
    }
  }
  const bool full = n0 + 16 <= w.out;
  for (int i = 0; i < MR; ++i) {
    float* yr = y + i * y_stride;
    std::int32_t sums[16];
    for (int q = 0; q < 4; ++q) vst1q_s32(sums + 4 * q, vpaddq_s32(acc[i][2 * q], acc[i][2 * q + 1]));
    if (!full) {
      store_row(sums, w, n0, a_scale[i], yr);
      continue;
    }
    // The three rounded operations of store_row, four channels at a time.
    const float32x4_t as = vdupq_n_f32(a_scale[i]);
    for (int q = 0; q < 16; q += 4) {
      const float32x4_t r = vmulq_f32(
          vcvtq_f32_s32(vsubq_s32(vld1q_s32(sums + q), vld1q_s32(w.comp + n0 + q))),
          vld1q_f32(w.scale + n0 + q));
      vst1q_f32(yr + n0 + q, vaddq_f32(vld1q_f32(yr + n0 + q), vmulq_f32(r, as)));
    }
  }
}

// Rows per register block: 16 accumulators, 8 weight vectors and 4 broadcasts of the 32
// vector registers.
constexpr int kMr = 2;
constexpr KIndex kMb = 64;

template <int MR>
void micro_rows(const std::uint8_t* a, KIndex lda, int rows, const std::int8_t* panel, KIndex k4s,
                const float* a_scale, const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  if constexpr (MR > 1) {
    if (rows < MR) {
      micro_rows<MR - 1>(a, lda, rows, panel, k4s, a_scale, w, n0, y, y_stride);
      return;
    }
  }
  micro<MR>(a, lda, panel, k4s, a_scale, w, n0, y, y_stride);
}

void gemm_int8(const std::uint8_t* a, KIndex rows, const float* a_scale, const PackedInt8& w,
               float* y, KIndex y_stride) {
  const KIndex k4s = w.padded_in / 4, lda = w.padded_in;
  for (KIndex m0 = 0; m0 < rows; m0 += kMb) {
    const KIndex m1 = m0 + kMb < rows ? m0 + kMb : rows;
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += 16) {
      const std::int8_t* panel = w.weights + (n0 / 8) * k4s * 32;
      for (KIndex m = m0; m < m1; m += kMr) {
        const int r = int(m1 - m < kMr ? m1 - m : kMr);
        micro_rows<kMr>(a + m * lda, lda, r, panel, k4s, a_scale + m, w, n0, y + m * y_stride,
                        y_stride);
      }
    }
  }
}
#else
// The same sums in plain integer code (the baseline set, on every architecture).
void gemm_int8(const std::uint8_t* a, KIndex rows, const float* a_scale, const PackedInt8& w,
               float* y, KIndex y_stride) {
  const KIndex k4s = w.padded_in / 4, lda = w.padded_in;
  for (KIndex m = 0; m < rows; ++m) {
    const std::uint8_t* ar = a + m * lda;
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += 16) {
      std::int32_t acc[16] = {};
      for (int half = 0; half < 2; ++half) {
        const std::int8_t* panel = w.weights + (n0 / 8 + half) * k4s * 32;
        std::int32_t* s = acc + half * 8;
        for (KIndex k = 0; k < k4s; ++k) {
          const std::uint8_t* ak = ar + k * 4;
          const std::int8_t* wk = panel + k * 32;
          for (int j = 0; j < 8; ++j)
            s[j] += int(ak[0]) * wk[j * 4] + int(ak[1]) * wk[j * 4 + 1] +
                    int(ak[2]) * wk[j * 4 + 2] + int(ak[3]) * wk[j * 4 + 3];
        }
      }
      store_row(acc, w, n0, a_scale[m], y + m * y_stride);
    }
  }
}
#endif

void round_bf16(const float* src, KIndex src_stride, KIndex rows, KIndex cols, float* dst,
                KIndex dst_stride) {
  for (KIndex r = 0; r < rows; ++r) {
    const float* s = src + r * src_stride;
    float* d = dst + r * dst_stride;
    for (KIndex c = 0; c < cols; ++c) {
      unsigned u;
      __builtin_memcpy(&u, s + c, 4);
      if ((u & 0x7fffffffu) > 0x7f800000u) {
        u = (u | 0x00400000u) & 0xffff0000u;  // NaN: quiet, and stays NaN
      } else {
        u = (u + 0x7fffu + ((u >> 16) & 1u)) & 0xffff0000u;
      }
      __builtin_memcpy(d + c, &u, 4);
    }
  }
}

}  // namespace

extern const detail::QuantKernels quant_table;
const detail::QuantKernels quant_table = {BFA_KERNEL_ENUM, &quantize_rows, &gemm_int8, &round_bf16};

}  // namespace bfa::kernels::BFA_KERNEL_ISA
