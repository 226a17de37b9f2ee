// The emulated AVX-512 VNNI and BF16 intrinsics (src/kernels/kernel_isa.hpp: SIMDe, and
// kernel_isa_emulated.hpp where SIMDe lacks them or gives other bits), one 512-bit
// operation per function on plain arrays, for tests/emulation_test.cpp to compare with
// the instructions' definitions.
#include <cstdint>

#include "kernel_isa.hpp"

#if !BFA_KERNEL_AVX512_VNNI || !BFA_KERNEL_AVX512_BF16
#error "compile with FEATURES AVX512_VNNI AVX512_BF16 (cmake/BfaEmulatedKernels.cmake)"
#endif

namespace bfa::testing::emulated {

void dpbusd(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
            std::int32_t* out) {
  const __m512i r =
      _mm512_dpbusd_epi32(_mm512_loadu_si512(src), _mm512_loadu_si512(a), _mm512_loadu_si512(b));
  _mm512_storeu_si512(out, r);
}

void dpbusds(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
             std::int32_t* out) {
  const __m512i r =
      _mm512_dpbusds_epi32(_mm512_loadu_si512(src), _mm512_loadu_si512(a), _mm512_loadu_si512(b));
  _mm512_storeu_si512(out, r);
}

void dpbusd_256(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
                std::int32_t* out) {
  const __m256i r = _mm256_dpbusd_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(src)),
                                        _mm256_loadu_si256(reinterpret_cast<const __m256i*>(a)),
                                        _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b)));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(out), r);
}

void dpbf16(const float* src, const std::uint16_t* a, const std::uint16_t* b, float* out) {
  __m512bh va, vb;
  __builtin_memcpy(&va, a, 64);
  __builtin_memcpy(&vb, b, 64);
  _mm512_storeu_ps(out, _mm512_dpbf16_ps(_mm512_loadu_ps(src), va, vb));
}

void cvtne2ps(const float* a, const float* b, std::uint16_t* out) {
  const __m512bh r = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(a), _mm512_loadu_ps(b));
  __builtin_memcpy(out, &r, 64);
}

void cvtneps(const float* a, std::uint16_t* out) {
  const __m256bh r = _mm512_cvtneps_pbh(_mm512_loadu_ps(a));
  __builtin_memcpy(out, &r, 32);
}

void cvtpbh(const std::uint16_t* a, float* out) {
  __m256bh v;
  __builtin_memcpy(&v, a, 32);
  _mm512_storeu_ps(out, _mm512_cvtpbh_ps(v));
}

void cvtepi32(const std::int32_t* a, float* out) {
  _mm512_storeu_ps(out, _mm512_cvtepi32_ps(_mm512_loadu_si512(a)));
}

void masked_copy(unsigned short k, const float* src, float* dst) {
  _mm512_mask_storeu_ps(dst, k, _mm512_maskz_loadu_ps(k, src));
}

}  // namespace bfa::testing::emulated
