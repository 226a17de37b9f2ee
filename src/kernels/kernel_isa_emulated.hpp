#pragma once
// The emulated AVX-512 intrinsics that SIMDe 0.7.4 (Debian bookworm's libsimde-dev) lacks
// or emulates with other bits than the hardware, built here from AVX2 + FMA. Included by
// kernel_isa.hpp after SIMDe when a file is compiled emulated (BFA_EMULATE_AVX512*),
// never otherwise. Internal linkage only (static inline): the kernel files' isolation
// rules (kernels_impl.inc) hold.
//
// Missing from SIMDe 0.7.4 (a kernel using one fails to compile emulated, "target
// specific option mismatch", until it is added here): _mm512_cvtepi32_ps,
// _mm512_maskz_loadu_ps, _mm512_mask_storeu_ps (added below) and, among others,
// _mm512_reduce_add_ps (not added: its order of additions is the compiler's, GCC and
// Clang differ; write the reduction out), _mm512_extractf32x8_ps, _mm512_cvtepi16_epi32.
// Note: SIMDe 0.7.4 maps _mm512_cvtepu32_epi32 to its cvtepu32_ps and defines no
// _mm512_cvtepu32_ps alias.
//
// Emulated by SIMDe with other bits than the hardware, so replaced below with the Intel
// SDM's definitions:
// - _mm512_dpbf16_ps (vdpbf16ps): per lane, two FMAs in order, the odd bf16 pair first
//   (srcdest += a[2i+1]·b[2i+1], then += a[2i]·b[2i]), each rounded to nearest even with
//   denormal inputs read as zero and denormal results flushed to zero. SIMDe adds the
//   two products first, then adds that to srcdest, and keeps denormals.
// - _mm512_cvtneps_pbh, _mm512_cvtne2ps_pbh (vcvtneps2bf16, vcvtne2ps2bf16): missing in
//   SIMDe 0.7.4. Round to nearest even, zero and denormals to a zero of the same sign,
//   infinity truncated, NaN truncated and made quiet (bit 6).
// - _mm512_cvtpbh_ps (bf16 to fp32, exact): missing.
// - _mm512_dpbusd_epi32, _mm512_dpbusds_epi32 and their 256-bit forms (vpdpbusd[s]):
//   SIMDe's bits are right, but it adds in signed int32 vector arithmetic, whose overflow
//   is undefined (UBSan stops on it); the instruction wraps (dpbusd) or saturates
//   (dpbusds). Replaced by exact 16-bit products summed with _mm256_madd_epi16 and a
//   wrapping or saturating add.
// NaN payloads: where the hardware picks which NaN input to return (the SDM's priority
// table), these return the one AVX2's FMA picks; bfa's kernels see no NaN there.

#if BFA_KERNEL_EMULATED

namespace bfa_emulated {

// Two 256-bit halves of a 512-bit value, and back.
static inline void bfa_emu_split(const void* v, __m256i* lo, __m256i* hi) {
  __builtin_memcpy(lo, v, 32);
  __builtin_memcpy(hi, static_cast<const char*>(v) + 32, 32);
}
static inline __m512 bfa_emu_join_ps(__m256 lo, __m256 hi) {
  __m512 r;
  __builtin_memcpy(&r, &lo, 32);
  __builtin_memcpy(reinterpret_cast<char*>(&r) + 32, &hi, 32);
  return r;
}
// x with a zero exponent (zero or denormal) replaced by the zero of its sign: DAZ on an
// input, FTZ on a result.
static inline __m256 bfa_emu_flush(__m256 x) {
  const __m256i bits = _mm256_castps_si256(x);
  const __m256i tiny = _mm256_cmpeq_epi32(_mm256_and_si256(bits, _mm256_set1_epi32(0x7f800000)),
                                          _mm256_setzero_si256());
  const __m256i keep = _mm256_or_si256(_mm256_andnot_si256(tiny, _mm256_set1_epi32(-1)),
                                       _mm256_set1_epi32(int(0x80000000u)));
  return _mm256_castsi256_ps(_mm256_and_si256(bits, keep));
}

static inline __m512 bfa_emu_cvtepi32_ps(__m512i a) {
  __m256i lo, hi;
  bfa_emu_split(&a, &lo, &hi);
  return bfa_emu_join_ps(_mm256_cvtepi32_ps(lo), _mm256_cvtepi32_ps(hi));
}

// Lanes 8·half .. 8·half + 7 of a 16-bit mask as AVX2 lane masks.
static inline __m256i bfa_emu_lane_mask(unsigned k, int half) {
  const __m256i bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
  const __m256i m = _mm256_set1_epi32(int((k >> (8 * half)) & 0xffu));
  return _mm256_cmpeq_epi32(_mm256_and_si256(m, bit), bit);
}
// Masked-off lanes are not read or written (AVX2's maskload/maskstore do not fault there
// either).
static inline __m512 bfa_emu_maskz_loadu_ps(unsigned short k, const void* p) {
  const float* f = static_cast<const float*>(p);
  return bfa_emu_join_ps(_mm256_maskload_ps(f, bfa_emu_lane_mask(k, 0)),
                         _mm256_maskload_ps(f + 8, bfa_emu_lane_mask(k, 1)));
}
static inline void bfa_emu_mask_storeu_ps(void* p, unsigned short k, __m512 v) {
  float* f = static_cast<float*>(p);
  __m256i lo, hi;
  bfa_emu_split(&v, &lo, &hi);
  _mm256_maskstore_ps(f, bfa_emu_lane_mask(k, 0), _mm256_castsi256_ps(lo));
  _mm256_maskstore_ps(f + 8, bfa_emu_lane_mask(k, 1), _mm256_castsi256_ps(hi));
}

// vdpbf16ps on 8 lanes: a and b hold 8 bf16 pairs each (pair i in 32-bit lane i).
static inline __m256 bfa_emu_dpbf16_half(__m256 src, __m256i a, __m256i b) {
  const __m256i high = _mm256_set1_epi32(int(0xffff0000u));
  const __m256 a_odd = bfa_emu_flush(_mm256_castsi256_ps(_mm256_and_si256(a, high)));
  const __m256 b_odd = bfa_emu_flush(_mm256_castsi256_ps(_mm256_and_si256(b, high)));
  const __m256 a_even = bfa_emu_flush(_mm256_castsi256_ps(_mm256_slli_epi32(a, 16)));
  const __m256 b_even = bfa_emu_flush(_mm256_castsi256_ps(_mm256_slli_epi32(b, 16)));
  __m256 t = bfa_emu_flush(src);
  t = bfa_emu_flush(_mm256_fmadd_ps(a_odd, b_odd, t));
  return bfa_emu_flush(_mm256_fmadd_ps(a_even, b_even, t));
}
static inline __m512 bfa_emu_dpbf16_ps(__m512 src, __m512bh a, __m512bh b) {
  __m256i s0, s1, a0, a1, b0, b1;
  bfa_emu_split(&src, &s0, &s1);
  bfa_emu_split(&a, &a0, &a1);
  bfa_emu_split(&b, &b0, &b1);
  return bfa_emu_join_ps(bfa_emu_dpbf16_half(_mm256_castsi256_ps(s0), a0, b0),
                         bfa_emu_dpbf16_half(_mm256_castsi256_ps(s1), a1, b1));
}

// fp32 to bf16 (the SDM's convert_fp32_to_bfloat16), 8 lanes into the low 16 bits of
// each 32-bit lane.
static inline __m256i bfa_emu_to_bf16(__m256 x) {
  const __m256i bits = _mm256_castps_si256(x);
  const __m256i exp_mask = _mm256_set1_epi32(0x7f800000);
  const __m256i exp = _mm256_and_si256(bits, exp_mask);
  const __m256i tiny = _mm256_cmpeq_epi32(exp, _mm256_setzero_si256());
  const __m256i special = _mm256_cmpeq_epi32(exp, exp_mask);  // inf or NaN
  const __m256i nan =
      _mm256_andnot_si256(_mm256_cmpeq_epi32(_mm256_and_si256(bits, _mm256_set1_epi32(0x007fffff)),
                                             _mm256_setzero_si256()),
                          special);
  const __m256i lsb = _mm256_and_si256(_mm256_srli_epi32(bits, 16), _mm256_set1_epi32(1));
  const __m256i rounded = _mm256_srli_epi32(
      _mm256_add_epi32(bits, _mm256_add_epi32(_mm256_set1_epi32(0x7fff), lsb)), 16);
  const __m256i truncated = _mm256_srli_epi32(bits, 16);
  const __m256i zero = _mm256_and_si256(truncated, _mm256_set1_epi32(0x8000));
  const __m256i quiet = _mm256_or_si256(truncated, _mm256_set1_epi32(0x40));
  __m256i r = _mm256_blendv_epi8(rounded, truncated, special);
  r = _mm256_blendv_epi8(r, quiet, nan);
  return _mm256_blendv_epi8(r, zero, tiny);
}
// 8 + 8 lanes of 16 bits (low halves of lo's and hi's 32-bit lanes) packed in order.
static inline __m256i bfa_emu_pack16(__m256i lo, __m256i hi) {
  const __m256i packed = _mm256_packus_epi32(lo, hi);  // per 128-bit lane: lo0-3 hi0-3 lo4-7 hi4-7
  return _mm256_permute4x64_epi64(packed, 0xd8);
}
static inline __m256bh bfa_emu_cvtneps_pbh(__m512 a) {
  __m256i lo, hi;
  bfa_emu_split(&a, &lo, &hi);
  const __m256i r = bfa_emu_pack16(bfa_emu_to_bf16(_mm256_castsi256_ps(lo)),
                                   bfa_emu_to_bf16(_mm256_castsi256_ps(hi)));
  __m256bh out;
  __builtin_memcpy(&out, &r, 32);
  return out;
}
// Lanes 0..15 from b, 16..31 from a (as the instruction).
static inline __m512bh bfa_emu_cvtne2ps_pbh(__m512 a, __m512 b) {
  const __m256bh lo = bfa_emu_cvtneps_pbh(b), hi = bfa_emu_cvtneps_pbh(a);
  __m512bh out;
  __builtin_memcpy(&out, &lo, 32);
  __builtin_memcpy(reinterpret_cast<char*>(&out) + 32, &hi, 32);
  return out;
}
static inline __m512 bfa_emu_cvtpbh_ps(__m256bh a) {
  __m128i h[2];
  __builtin_memcpy(h, &a, 32);
  return bfa_emu_join_ps(_mm256_castsi256_ps(_mm256_slli_epi32(_mm256_cvtepu16_epi32(h[0]), 16)),
                         _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_cvtepu16_epi32(h[1]), 16)));
}

// vpdpbusd on 8 lanes without the accumulator: Σ_j a[4i + j]·b[4i + j], a unsigned and b
// signed bytes, exact (|sum| ≤ 4·255·128, no int16 or int32 step can overflow).
static inline __m256i bfa_emu_dpbu_sums(__m256i a, __m256i b) {
  const __m256i low = _mm256_set1_epi16(0x00ff);
  const __m256i a_even = _mm256_and_si256(a, low), a_odd = _mm256_srli_epi16(a, 8);
  const __m256i b_even = _mm256_srai_epi16(_mm256_slli_epi16(b, 8), 8),
                b_odd = _mm256_srai_epi16(b, 8);
  return _mm256_add_epi32(_mm256_madd_epi16(a_even, b_even), _mm256_madd_epi16(a_odd, b_odd));
}
// src + sums, saturated to int32 (sums is small: only one bound can be passed).
static inline __m256i bfa_emu_add_saturated(__m256i src, __m256i sums) {
  const __m256i r = _mm256_add_epi32(src, sums);
  // Overflow where src and sums have one sign and r the other.
  const __m256i over = _mm256_srai_epi32(
      _mm256_andnot_si256(_mm256_xor_si256(src, sums), _mm256_xor_si256(src, r)), 31);
  const __m256i bound =
      _mm256_xor_si256(_mm256_srai_epi32(sums, 31), _mm256_set1_epi32(0x7fffffff));  // max or min
  return _mm256_blendv_epi8(r, bound, over);
}
static inline __m256i bfa_emu_dpbusd_256(__m256i src, __m256i a, __m256i b) {
  return _mm256_add_epi32(src, bfa_emu_dpbu_sums(a, b));
}
static inline __m256i bfa_emu_dpbusds_256(__m256i src, __m256i a, __m256i b) {
  return bfa_emu_add_saturated(src, bfa_emu_dpbu_sums(a, b));
}
static inline __m512i bfa_emu_join_si(__m256i lo, __m256i hi) {
  __m512i r;
  __builtin_memcpy(&r, &lo, 32);
  __builtin_memcpy(reinterpret_cast<char*>(&r) + 32, &hi, 32);
  return r;
}
// A 512-bit operation as its 256-bit form on each half.
template <__m256i (*Half)(__m256i, __m256i, __m256i)>
static inline __m512i bfa_emu_by_halves(__m512i src, __m512i a, __m512i b) {
  __m256i s0, s1, a0, a1, b0, b1;
  bfa_emu_split(&src, &s0, &s1);
  bfa_emu_split(&a, &a0, &a1);
  bfa_emu_split(&b, &b0, &b1);
  return bfa_emu_join_si(Half(s0, a0, b0), Half(s1, a1, b1));
}
static inline __m512i bfa_emu_dpbusd(__m512i src, __m512i a, __m512i b) {
  return bfa_emu_by_halves<bfa_emu_dpbusd_256>(src, a, b);
}
static inline __m512i bfa_emu_dpbusds(__m512i src, __m512i a, __m512i b) {
  return bfa_emu_by_halves<bfa_emu_dpbusds_256>(src, a, b);
}

}  // namespace bfa_emulated

#undef _mm512_dpbusd_epi32
#define _mm512_dpbusd_epi32(src, a, b) ::bfa_emulated::bfa_emu_dpbusd(src, a, b)
#undef _mm512_dpbusds_epi32
#define _mm512_dpbusds_epi32(src, a, b) ::bfa_emulated::bfa_emu_dpbusds(src, a, b)
#undef _mm256_dpbusd_epi32
#define _mm256_dpbusd_epi32(src, a, b) ::bfa_emulated::bfa_emu_dpbusd_256(src, a, b)
#undef _mm256_dpbusds_epi32
#define _mm256_dpbusds_epi32(src, a, b) ::bfa_emulated::bfa_emu_dpbusds_256(src, a, b)

#undef _mm512_cvtepi32_ps
#define _mm512_cvtepi32_ps(a) ::bfa_emulated::bfa_emu_cvtepi32_ps(a)
#undef _mm512_maskz_loadu_ps
#define _mm512_maskz_loadu_ps(k, p) ::bfa_emulated::bfa_emu_maskz_loadu_ps(k, p)
#undef _mm512_mask_storeu_ps
#define _mm512_mask_storeu_ps(p, k, v) ::bfa_emulated::bfa_emu_mask_storeu_ps(p, k, v)
#undef _mm512_dpbf16_ps
#define _mm512_dpbf16_ps(src, a, b) ::bfa_emulated::bfa_emu_dpbf16_ps(src, a, b)
#undef _mm512_cvtneps_pbh
#define _mm512_cvtneps_pbh(a) ::bfa_emulated::bfa_emu_cvtneps_pbh(a)
#undef _mm512_cvtne2ps_pbh
#define _mm512_cvtne2ps_pbh(a, b) ::bfa_emulated::bfa_emu_cvtne2ps_pbh(a, b)
#undef _mm512_cvtpbh_ps
#define _mm512_cvtpbh_ps(a) ::bfa_emulated::bfa_emu_cvtpbh_ps(a)

#endif
