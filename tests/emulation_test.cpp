// The AVX-512 emulation itself (src/kernels/kernel_isa.hpp, kernel_isa_emulated.hpp): the
// VNNI and BF16 operations a head kernel would use, emulated on AVX2, against scalar
// transcriptions of the instructions' definitions (Intel SDM: vpdpbusd, vdpbf16ps,
// vcvtne2ps2bf16, vcvtneps2bf16), on random values and hand-worked cases. Built where
// SIMDe is (tests/CMakeLists.txt); the kernels' own emulated set is in dispatch_test.cpp.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

namespace bfa::testing::emulated {
void dpbusd(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
            std::int32_t* out);
void dpbusds(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
             std::int32_t* out);
void dpbusd_256(const std::int32_t* src, const std::uint8_t* a, const std::int8_t* b,
                std::int32_t* out);
void dpbf16(const float* src, const std::uint16_t* a, const std::uint16_t* b, float* out);
void cvtne2ps(const float* a, const float* b, std::uint16_t* out);
void cvtneps(const float* a, std::uint16_t* out);
void cvtpbh(const std::uint16_t* a, float* out);
void cvtepi32(const std::int32_t* a, float* out);
void masked_copy(unsigned short k, const float* src, float* dst);
}  // namespace bfa::testing::emulated

namespace bfa {
namespace {

namespace emu = testing::emulated;

std::uint32_t emu_bits(float x) {
  std::uint32_t b;
  std::memcpy(&b, &x, 4);
  return b;
}
float emu_float(std::uint32_t b) {
  float x;
  std::memcpy(&x, &b, 4);
  return x;
}
// DAZ / FTZ: a zero exponent reads as the zero of the same sign.
float flushed(float x) {
  const std::uint32_t b = emu_bits(x);
  return (b & 0x7f800000u) == 0 ? emu_float(b & 0x80000000u) : x;
}
float from_bf16(std::uint16_t h) {
  return emu_float(std::uint32_t(h) << 16);
}
// convert_fp32_to_bfloat16 of the SDM, written out.
std::uint16_t to_bf16(float x) {
  const std::uint32_t b = emu_bits(x);
  const std::uint32_t exp = b & 0x7f800000u, man = b & 0x007fffffu;
  if (exp == 0) return std::uint16_t((b >> 16) & 0x8000u);
  if (exp == 0x7f800000u && man == 0) return std::uint16_t(b >> 16);
  if (exp == 0x7f800000u) return std::uint16_t((b >> 16) | 0x40u);
  const std::uint32_t lsb = (b >> 16) & 1u;
  return std::uint16_t((b + 0x7fffu + lsb) >> 16);
}
// vdpbf16ps, one lane: the odd pair first, then the even one, each an FMA rounded to
// nearest even with DAZ on its inputs and FTZ on its result.
float dpbf16_lane(float src, std::uint16_t a0, std::uint16_t a1, std::uint16_t b0,
                  std::uint16_t b1) {
  float t = flushed(src);
  t = flushed(std::fma(flushed(from_bf16(a1)), flushed(from_bf16(b1)), t));
  return flushed(std::fma(flushed(from_bf16(a0)), flushed(from_bf16(b0)), t));
}

// Floats of every kind: normal over a wide range, ±0, denormal, ±inf, NaN (with payloads
// only in the low bits, which truncation would lose), ties of the bf16 rounding.
float any_float(std::mt19937_64& rng) {
  switch (rng() % 10) {
    case 0:
      return emu_float(std::uint32_t(rng()) & 0x807fffffu);  // zero or denormal
    case 1:
      return rng() % 2 ? std::numeric_limits<float>::infinity()
                       : -std::numeric_limits<float>::infinity();
    case 2:
      return emu_float(0x7f800000u | (std::uint32_t(rng()) & 0x007fffffu) | 1u);  // NaN
    case 3:
      return emu_float((std::uint32_t(rng()) & 0xffff0000u) | 0x8000u);  // a tie
    default:
      return std::ldexp(float(std::int32_t(rng() >> 40)) / 8388608.0f, int(rng() % 60) - 30);
  }
}

TEST(Emulation, Bf16ConversionsAreTheInstructionsDefinition) {
  std::mt19937_64 rng(16);
  for (int trial = 0; trial < 200; ++trial) {
    std::vector<float> a(16), b(16);
    for (float& x : a) x = any_float(rng);
    for (float& x : b) x = any_float(rng);
    std::vector<std::uint16_t> two(32), one(16);
    emu::cvtne2ps(a.data(), b.data(), two.data());
    emu::cvtneps(a.data(), one.data());
    for (int i = 0; i < 16; ++i) {
      ASSERT_EQ(two[std::size_t(i)], to_bf16(b[std::size_t(i)])) << "b " << b[std::size_t(i)];
      ASSERT_EQ(two[std::size_t(16 + i)], to_bf16(a[std::size_t(i)])) << "a " << a[std::size_t(i)];
      ASSERT_EQ(one[std::size_t(i)], to_bf16(a[std::size_t(i)])) << "a " << a[std::size_t(i)];
    }
    std::vector<float> back(16);
    emu::cvtpbh(one.data(), back.data());
    for (int i = 0; i < 16; ++i)
      ASSERT_EQ(emu_bits(back[std::size_t(i)]), std::uint32_t(one[std::size_t(i)]) << 16);
  }
  // Hand-worked: ties to even (1 + 2⁻⁸ down, 1 + 3·2⁻⁸ up), a denormal to −0, a NaN whose
  // payload lies below bit 16 stays NaN (quiet bit set), infinity stays.
  std::vector<float> a = {1.0f + 0x1p-8f,
                          1.0f + 3 * 0x1p-8f,
                          -0x1p-140f,
                          emu_float(0x7f800001u),
                          std::numeric_limits<float>::infinity(),
                          3.0f,
                          -0.0f,
                          0x1p-126f};
  a.resize(16, 0.0f);
  std::vector<std::uint16_t> got(16);
  emu::cvtneps(a.data(), got.data());
  EXPECT_EQ(got[0], 0x3f80);
  EXPECT_EQ(got[1], 0x3f82);
  EXPECT_EQ(got[2], 0x8000);
  EXPECT_EQ(got[3], 0x7fc0);
  EXPECT_EQ(got[4], 0x7f80);
  EXPECT_EQ(got[5], 0x4040);
  EXPECT_EQ(got[6], 0x8000);
  EXPECT_EQ(got[7], 0x0080);  // the smallest normal is no denormal
}

TEST(Emulation, Bf16DotProductIsTheInstructionsDefinition) {
  std::mt19937_64 rng(17);
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<float> src(16), out(16);
    std::vector<std::uint16_t> a(32), b(32);
    for (float& x : src)
      x = trial % 3 ? std::ldexp(float(rng() % 1000) - 500.0f, -int(rng() % 30)) : any_float(rng);
    for (std::size_t i = 0; i < 32; ++i) {
      a[i] = to_bf16(trial % 4 ? std::ldexp(float(std::int32_t(rng() >> 40)), -20 - int(rng() % 12))
                               : any_float(rng));
      b[i] = to_bf16(trial % 4 ? std::ldexp(float(std::int32_t(rng() >> 40)), -20 - int(rng() % 12))
                               : any_float(rng));
    }
    emu::dpbf16(src.data(), a.data(), b.data(), out.data());
    for (std::size_t i = 0; i < 16; ++i) {
      const float want = dpbf16_lane(src[i], a[2 * i], a[2 * i + 1], b[2 * i], b[2 * i + 1]);
      if (std::isnan(want)) {
        ASSERT_TRUE(std::isnan(out[i])) << "lane " << i;
      } else {
        ASSERT_EQ(emu_bits(out[i]), emu_bits(want))
            << "lane " << i << ": " << out[i] << " against " << want;
      }
    }
  }
  // Hand-worked: 1 + 2⁻²⁴ (odd pair) rounds back to 1, and so does the even pair's; adding
  // the two products first (2⁻²³) would give 1 + 2⁻²³. A denormal product is flushed.
  std::vector<float> src(16, 1.0f), out(16);
  std::vector<std::uint16_t> a(32, 0), b(32, 0);
  a[0] = a[1] = to_bf16(0x1p-12f);
  b[0] = b[1] = to_bf16(0x1p-12f);
  src[1] = 0.0f;
  a[2] = to_bf16(0x1p-70f);
  b[2] = to_bf16(0x1p-70f);  // 2⁻¹⁴⁰: denormal, flushed to 0
  a[5] = to_bf16(3.0f);
  b[5] = to_bf16(-2.0f);  // lane 2: 1 + 3·(−2) = −5
  emu::dpbf16(src.data(), a.data(), b.data(), out.data());
  EXPECT_EQ(out[0], 1.0f);
  EXPECT_EQ(emu_bits(out[1]), 0u);
  EXPECT_EQ(out[2], -5.0f);
  EXPECT_EQ(out[3], 1.0f);
}

TEST(Emulation, Int8DotProductIsTheInstructionsDefinition) {
  // vpdpbusd: src + Σ of four u8·s8 products per lane, wrapping; vpdpbusds saturates.
  std::mt19937_64 rng(18);
  const std::int64_t lo = std::numeric_limits<std::int32_t>::min(),
                     hi = std::numeric_limits<std::int32_t>::max();
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<std::int32_t> src(16), out(16), sat(16), half(8);
    std::vector<std::uint8_t> a(64);
    std::vector<std::int8_t> b(64);
    for (std::size_t i = 0; i < 16; ++i)  // near both bounds (overflow), or anywhere
      src[i] = trial % 5 == 0   ? std::int32_t(hi - std::int64_t(rng() % 70000))
               : trial % 5 == 1 ? std::int32_t(lo + std::int64_t(rng() % 70000))
                                : std::int32_t(std::uint32_t(rng()));
    for (std::size_t i = 0; i < 64; ++i) {
      a[i] = trial % 7 == 0 ? 255 : std::uint8_t(rng());
      b[i] = trial % 7 == 0 ? std::int8_t(trial % 2 ? -128 : 127) : std::int8_t(rng());
    }
    emu::dpbusd(src.data(), a.data(), b.data(), out.data());
    emu::dpbusds(src.data(), a.data(), b.data(), sat.data());
    emu::dpbusd_256(src.data(), a.data(), b.data(), half.data());
    for (std::size_t i = 0; i < 16; ++i) {
      std::int64_t s = src[i];
      for (std::size_t j = 0; j < 4; ++j)
        s += std::int64_t(a[4 * i + j]) * std::int64_t(b[4 * i + j]);
      const std::int32_t wrapped = std::int32_t(std::uint32_t(std::uint64_t(s)));
      ASSERT_EQ(out[i], wrapped) << "lane " << i;
      ASSERT_EQ(sat[i], std::int32_t(s < lo ? lo : s > hi ? hi : s)) << "lane " << i;
      if (i < 8) {
        ASSERT_EQ(half[i], wrapped) << "lane " << i;
      }
    }
  }
}

TEST(Emulation, ConversionAndMaskedMovesOfTheEmulation) {
  std::vector<std::int32_t> n = {0,  1,        -1, 16777217, -16777219, 2147483647, -2147483647 - 1,
                                 7,  33554435, 9,  10,       11,        12,         13,
                                 14, 15};
  std::vector<float> f(16);
  emu::cvtepi32(n.data(), f.data());
  for (std::size_t i = 0; i < 16; ++i) ASSERT_EQ(f[i], float(n[i])) << "i " << i;
  // Only the masked lanes are read and written: the source ends at the last masked lane
  // (ASan sees any read past it), the other destination lanes keep their values.
  for (unsigned k : {0x0001u, 0x00ffu, 0x8001u, 0x7fffu, 0xffffu, 0x0aa5u}) {
    int last = 15;
    while (!((k >> last) & 1u)) --last;
    std::vector<float> src(std::size_t(last + 1));
    for (std::size_t i = 0; i < src.size(); ++i) src[i] = float(i) + 0.5f;
    std::vector<float> dst(16, -1.0f);
    emu::masked_copy(static_cast<unsigned short>(k), src.data(), dst.data());
    for (int i = 0; i < 16; ++i)
      ASSERT_EQ(dst[std::size_t(i)], (k >> i) & 1u ? float(i) + 0.5f : -1.0f)
          << "k " << k << " i " << i;
  }
}

}  // namespace
}  // namespace bfa
