#include "bfa/precision.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "bfa/detail/quant.hpp"
#include "bfa/heads.hpp"
#include "bfa/mlp.hpp"
#include "bfa/pruner.hpp"
#include "isa_environment.hpp"
#include "kernel_override.hpp"
#include "oracle.hpp"

// The reduced-precision heads (precision.hpp, detail/quant.hpp): the kernels against a
// naive oracle of their formulas on random shapes, hand-worked cases, and what the
// precision costs the Pruner in kept tokens. ctest runs this suite once per kernel set
// (BFA_ISA), and every set must give the oracle's bits.

namespace bfa {
namespace {

using detail::KIndex;

float bf16_oracle(float x) {
  if (std::isnan(x)) return x;
  // Round to nearest even at 8 significant bits, by the definition: the two bf16
  // neighbours and the distance to each (double holds both exactly).
  std::uint32_t u;
  std::memcpy(&u, &x, 4);
  const std::uint32_t down_bits = u & 0xffff0000u;
  float down, up;
  std::memcpy(&down, &down_bits, 4);
  const std::uint32_t up_bits = down_bits + 0x10000u;
  std::memcpy(&up, &up_bits, 4);
  const double dd = std::abs(double(x) - double(down)), du = std::abs(double(up) - double(x));
  if (dd < du) return down;
  if (du < dd) return up;
  return (down_bits & 0x10000u) ? up : down;
}

std::vector<float> random_floats(std::mt19937_64& rng, std::size_t n, float lo, float hi) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) x = u(rng);
  return v;
}

// Quantisation by definition: per row, q = clamp(round-half-even(w·levels/max|w|)) (64
// levels for weights, 63 for activations).
std::vector<int> quantize_oracle(const float* row, KIndex n, int levels, float* scale) {
  float m = 0;
  for (KIndex k = 0; k < n; ++k) m = std::max(m, std::abs(row[k]));
  *scale = m > 0 ? m / float(levels) : 0.0f;
  const float inv = m > 0 ? float(levels) / m : 0.0f;
  std::vector<int> q(static_cast<std::size_t>(n));
  for (KIndex k = 0; k < n; ++k) {
    const float t = std::min(std::max(row[k] * inv, -float(levels)), float(levels));
    q[std::size_t(k)] = int(std::nearbyint(t));
  }
  return q;
}

struct Int8Layer {
  KIndex out, in;
  std::vector<std::int8_t, Eigen::aligned_allocator<std::int8_t>> w;
  std::vector<std::int32_t> comp;
  std::vector<float> scale;
  detail::PackedInt8 packed;
  Int8Layer(const std::vector<float>& weights, KIndex o, KIndex i)
      : out(o),
        in(i),
        w(std::size_t(detail::packed_int8_bytes(o, i))),
        comp(std::size_t((o + 15) / 16 * 16)),
        scale(comp.size()) {
    packed = detail::pack_int8(weights.data(), o, i, w.data(), comp.data(), scale.data());
  }
};

TEST(Precision, ParsesAndNamesTheThreePrecisions) {
  for (HeadPrecision p : {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8})
    EXPECT_EQ(parse_head_precision(to_string(p)), p);
  try {
    parse_head_precision("fp16");
    FAIL() << "fp16 was accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("'fp16'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("int8"), std::string::npos) << e.what();
  }
}

TEST(Precision, Bf16RoundingHandWorked) {
  auto bits = [](std::uint32_t u) {
    float f;
    std::memcpy(&f, &u, 4);
    return f;
  };
  auto round = [](float x) {
    float y;
    detail::quant_kernels().round_bf16(&x, 1, 1, 1, &y, 1);
    return y;
  };
  EXPECT_EQ(round(1.0f), 1.0f);
  EXPECT_EQ(round(bits(0x3f808000u)), 1.0f);               // 1 + 2^-8: a tie, to even (down)
  EXPECT_EQ(round(bits(0x3f818000u)), bits(0x3f820000u));  // a tie with an odd last bit: up
  EXPECT_EQ(round(bits(0x3f808001u)), bits(0x3f810000u));  // just above the tie: up
  EXPECT_EQ(round(-3.0f), -3.0f);
  EXPECT_TRUE(std::isnan(round(std::nanf(""))));
  EXPECT_EQ(round(bits(0x7f7fffffu)), std::numeric_limits<float>::infinity());  // FLT_MAX
}

TEST(Precision, Bf16RoundingAgreesWithTheDefinition) {
  std::mt19937_64 rng(3);
  for (int trial = 0; trial < 20; ++trial) {
    const KIndex rows = 1 + KIndex(rng() % 9), cols = 1 + KIndex(rng() % 70), stride = cols + 3;
    std::vector<float> src = random_floats(rng, std::size_t(rows * stride), -50, 50);
    for (std::size_t i = 0; i < src.size(); i += 7) src[i] *= 1e-30f;  // small and subnormal
    std::vector<float> dst(std::size_t(rows * cols), -1);
    detail::quant_kernels().round_bf16(src.data(), stride, rows, cols, dst.data(), cols);
    for (KIndex r = 0; r < rows; ++r)
      for (KIndex c = 0; c < cols; ++c)
        ASSERT_EQ(dst[std::size_t(r * cols + c)], bf16_oracle(src[std::size_t(r * stride + c)]))
            << "trial " << trial << " at " << r << ", " << c;
  }
}

TEST(Precision, Int8HandWorked) {
  // w = [1, -2, 0.515625]: max 2, q = rint(w·64/2) = [32, -64, 16 (16.5: half to even)].
  // x = [1, 2, -4]: max 4, q = rint(x·63/4) = [16 (15.75), 32 (31.5: half to even), -63],
  // stored + 64. Σ q_x·q_w = 512 − 2048 − 1008 = −2544; y = bias + (−2544·(2/64))·(4/63)
  // ≈ −5.048 + bias (the exact product is 1 − 4 − 2.0625 = −5.0625).
  const std::vector<float> w{1.0f, -2.0f, 0.515625f};
  Int8Layer layer(w, 1, 3);
  ASSERT_EQ(layer.packed.padded_in, 8);  // the depth is padded to 8
  EXPECT_EQ(layer.w[0], 32);
  EXPECT_EQ(layer.w[1], -64);
  EXPECT_EQ(layer.w[2], 16);
  EXPECT_EQ(layer.w[3], 0);  // depth padding
  EXPECT_EQ(layer.comp[0], 64 * (32 - 64 + 16));
  const float x[3] = {1.0f, 2.0f, -4.0f};
  std::uint8_t a[8];
  float as = 0;
  const auto& k = detail::quant_kernels();
  k.quantize_rows(x, 3, 1, 3, 8, a, &as);
  EXPECT_EQ(a[0], 64 + 16);
  EXPECT_EQ(a[1], 64 + 32);
  EXPECT_EQ(a[2], 64 - 63);
  for (int c = 3; c < 8; ++c) EXPECT_EQ(a[c], 64) << c;
  EXPECT_EQ(as, 4.0f / 63.0f);
  float y = 0.25f;
  k.gemm_int8(a, 1, &as, layer.packed, &y, 1);
  EXPECT_EQ(y, 0.25f + (-2544.0f * (2.0f / 64.0f)) * (4.0f / 63.0f));
  EXPECT_NEAR(y, 0.25f - 5.0625f, 0.05f);
}

TEST(Precision, Int8ZeroRowsAndPeaks) {
  // A zero activation row has scale 0 and contributes nothing; a zero weight row too.
  const std::vector<float> w{0, 0, 0, 0, 0, 3, -3, 1};
  Int8Layer layer(w, 2, 4);
  EXPECT_EQ(layer.scale[0], 0.0f);
  const float x[8] = {0, 0, 0, 0, -1, 0.5f, 0.25f, 1};
  std::uint8_t a[16];
  float as[2];
  detail::quant_kernels().quantize_rows(x, 4, 2, 4, 8, a, as);
  EXPECT_EQ(as[0], 0.0f);
  for (int i = 0; i < 8; ++i) EXPECT_EQ(a[i], 64);
  EXPECT_EQ(a[8], 1);     // −1 → −63
  EXPECT_EQ(a[11], 127);  // +1 → 63
  float y[4] = {1, 2, 3, 4};
  detail::quant_kernels().gemm_int8(a, 2, as, layer.packed, y, 2);
  EXPECT_EQ(y[0], 1.0f);
  EXPECT_EQ(y[1], 2.0f);
  EXPECT_EQ(y[2], 3.0f);
  // Row 1 · w row 1: q_w = [0, 64, −64, 21 (21.33)], q_x = [−63, 32 (31.5), 16 (15.75), 63].
  const int sum = 64 * 32 - 64 * 16 + 21 * 63;
  EXPECT_EQ(y[3], 4.0f + (float(sum) * (3.0f / 64.0f)) * (1.0f / 63.0f));
}

// NaN activations (detail/quant.hpp): ignored by the row's max, quantised to −63. The
// vector kernels keep several running maxima, one per lane; a max that let a NaN into its
// lane would lose the larger values that lane saw before it or sees after it, so the rows
// put a NaN and the row's largest value in the same lane of every kernel's layout (16 and
// 32 floats apart), either one first, at lengths with and without vector tails. Every set.
TEST(Precision, Int8QuantisationIgnoresNaNInTheMaxOnEverySet) {
  std::mt19937_64 rng(23);
  for (const testing::KernelSet& set : testing::kernel_sets()) {
    SCOPED_TRACE(set.name);
    testing::ForcedSet forced(set);
    const auto& k = detail::quant_kernels();
    for (KIndex cols : {KIndex(1), KIndex(5), KIndex(17), KIndex(33), KIndex(64), KIndex(100)})
      for (int trial = 0; trial < 6; ++trial) {
        std::vector<float> x = random_floats(rng, std::size_t(cols), -1, 1);
        // In the first 16 columns, so that both lie in the kernels' vector bodies.
        const std::size_t first = std::size_t(rng() % std::uint64_t(std::min<KIndex>(cols, 16)));
        const std::size_t later = first + (trial % 2 ? 16 : 32);
        const float peak = trial % 3 ? 5.0f : -5.0f;
        x[first] = trial < 2 ? std::nanf("") : peak;
        if (later < x.size()) x[later] = trial < 2 ? peak : std::nanf("");
        if (trial == 5) x.assign(x.size(), std::nanf(""));  // all NaN: scale 0
        const KIndex padded = (cols + 7) / 8 * 8;
        std::vector<std::uint8_t> a(static_cast<std::size_t>(padded));
        float scale = -1;
        k.quantize_rows(x.data(), cols, 1, cols, padded, a.data(), &scale);
        std::vector<float> finite = x;
        for (float& v : finite)
          if (std::isnan(v)) v = 0;
        float want_scale = 0;
        const std::vector<int> q = quantize_oracle(finite.data(), cols, 63, &want_scale);
        ASSERT_EQ(scale, want_scale) << "cols " << cols << ", trial " << trial;
        for (std::size_t c = 0; c < x.size(); ++c)
          ASSERT_EQ(int(a[c]), std::isnan(x[c]) ? 64 - 63 : 64 + q[c]) << "column " << c;
      }
  }
}

// detail/quant.hpp's bound, reached: rows of +1 (u = 127) against channels of +1 and −1
// (q_w = ±64) put 4·127·64 = 32512 into every int16 lane of the AVX2 kernel, and rows of
// −1 (u = 1) and mixed signs the other corners. A lane that saturated (as 8-bit
// activations, u up to 255, would) or wrapped would change the sums: the bits must be the
// oracle's, at depths with every tail.
TEST(Precision, Int8SixteenBitSumsReachTheirBoundWithoutSaturating) {
  const auto& k = detail::quant_kernels();
  for (KIndex in : {KIndex(8), KIndex(13), KIndex(1152)}) {
    const KIndex out = 18, rows = 4;
    std::vector<float> w(std::size_t(out * in));
    for (KIndex n = 0; n < out; ++n)
      for (KIndex c = 0; c < in; ++c)
        w[std::size_t(n * in + c)] = n % 3 == 0   ? 1.0f
                                     : n % 3 == 1 ? -1.0f
                                                  : (c % 2 ? 1.0f : -1.0f);
    std::vector<float> x(std::size_t(rows * in));
    for (KIndex r = 0; r < rows; ++r)
      for (KIndex c = 0; c < in; ++c)
        x[std::size_t(r * in + c)] = r == 0   ? 1.0f
                                     : r == 1 ? -1.0f
                                     : r == 2 ? (c % 2 ? 1.0f : -1.0f)
                                              : (c % 4 < 2 ? 1.0f : -1.0f);
    Int8Layer layer(w, out, in);
    const KIndex pin = layer.packed.padded_in;
    std::vector<std::uint8_t> a(std::size_t(rows * pin));
    std::vector<float> as(static_cast<std::size_t>(rows));
    k.quantize_rows(x.data(), in, rows, in, pin, a.data(), as.data());
    EXPECT_EQ(int(a[0]), 127);
    std::vector<float> y(std::size_t(rows * out), 0.0f);
    k.gemm_int8(a.data(), rows, as.data(), layer.packed, y.data(), out);
    for (KIndex r = 0; r < rows; ++r)
      for (KIndex n = 0; n < out; ++n) {
        long long s = 0;
        for (KIndex c = 0; c < in; ++c)
          s += (x[std::size_t(r * in + c)] > 0 ? 63LL : -63LL) *
               (w[std::size_t(n * in + c)] > 0 ? 64LL : -64LL);
        const float want = 0.0f + (float(s) * (1.0f / 64.0f)) * (1.0f / 63.0f);
        ASSERT_EQ(y[std::size_t(r * out + n)], want) << "in " << in << " at " << r << ", " << n;
      }
  }
}

TEST(Precision, Int8RefusesLayersTooDeepForInt32Sums) {
  const auto mlp = Mlp<float>::random({detail::kInt8MaxDepth + 1, 1}, Activation::gelu, 1);
  try {
    mlp.make_workspace(1, HeadPrecision::int8);
    FAIL() << "a layer of " << detail::kInt8MaxDepth + 1 << " inputs was accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(std::to_string(detail::kInt8MaxDepth + 1)),
              std::string::npos)
        << e.what();
    EXPECT_NE(std::string(e.what()).find(std::to_string(detail::kInt8MaxDepth)), std::string::npos)
        << e.what();
  }
  EXPECT_NO_THROW(mlp.make_workspace(1, HeadPrecision::bf16));
}

// The int8 GEMM against the formulas of detail/quant.hpp computed from scratch (no
// offset, no packing), on random shapes with every kind of tail: the bits must agree.
TEST(Precision, Int8GemmAgreesWithTheOracleBitForBit) {
  std::mt19937_64 rng(11);
  const auto& k = detail::quant_kernels();
  for (int trial = 0; trial < 40; ++trial) {
    const KIndex rows = 1 + KIndex(rng() % 140), in = 1 + KIndex(rng() % 300),
                 out = 1 + KIndex(rng() % 70);
    const KIndex x_stride = in + KIndex(rng() % 5), y_stride = out + KIndex(rng() % 4);
    const std::vector<float> w = random_floats(rng, std::size_t(out * in), -1, 1);
    std::vector<float> x = random_floats(rng, std::size_t(rows * x_stride), -3, 3);
    if (trial % 5 == 0) x[std::size_t(rng() % x.size())] = 40.0f;  // an outlier
    std::vector<float> y0 = random_floats(rng, std::size_t(rows * y_stride), -1, 1);
    Int8Layer layer(w, out, in);
    const KIndex pin = layer.packed.padded_in;
    ASSERT_EQ(pin % detail::kInt8DepthStep, 0);
    ASSERT_GE(pin, in);
    std::vector<std::uint8_t> a(static_cast<std::size_t>(rows * pin));
    std::vector<float> as(static_cast<std::size_t>(rows));
    k.quantize_rows(x.data(), x_stride, rows, in, pin, a.data(), as.data());
    std::vector<float> y = y0;
    k.gemm_int8(a.data(), rows, as.data(), layer.packed, y.data(), y_stride);
    std::vector<std::vector<int>> qw;
    std::vector<float> sw(static_cast<std::size_t>(out));
    for (KIndex n = 0; n < out; ++n)
      qw.push_back(quantize_oracle(w.data() + n * in, in, 64, &sw[std::size_t(n)]));
    for (KIndex m = 0; m < rows; ++m) {
      float sx = 0;
      const std::vector<int> qx = quantize_oracle(x.data() + m * x_stride, in, 63, &sx);
      ASSERT_EQ(as[std::size_t(m)], sx);
      for (KIndex c = 0; c < in; ++c)
        ASSERT_EQ(int(a[std::size_t(m * pin + c)]), qx[std::size_t(c)] + 64);
      for (KIndex c = in; c < pin; ++c) ASSERT_EQ(int(a[std::size_t(m * pin + c)]), 64);
      for (KIndex n = 0; n < out; ++n) {
        long long s = 0;
        for (KIndex c = 0; c < in; ++c)
          s += (long long)qx[std::size_t(c)] * qw[std::size_t(n)][std::size_t(c)];
        const float r = float(s) * sw[std::size_t(n)];
        const float want = y0[std::size_t(m * y_stride + n)] + r * sx;
        ASSERT_EQ(y[std::size_t(m * y_stride + n)], want)
            << "trial " << trial << " (" << rows << " x " << in << " -> " << out << ") at " << m
            << ", " << n;
      }
      for (KIndex n = out; n < y_stride; ++n)  // the stride's gap is not written
        ASSERT_EQ(y[std::size_t(m * y_stride + n)], y0[std::size_t(m * y_stride + n)]);
    }
  }
}

// --- The extension kernels: AVX-512 VNNI and BF16 (src/kernels/qgemm_avx512x.inc), AArch64
// sdot (src/kernels/qgemm_kernels_neondot.cpp) ---
// round_bf16 of one value (the rounding the tests above check against the definition;
// it also overflows to infinity above the largest bf16's half step).
float round_bf16_of(float x) {
  float y;
  detail::quant_kernels().round_bf16(&x, 1, 1, 1, &y, 1);
  return y;
}

// The builds of these kernels this binary can run: the CPU's own, where it has the
// instructions (laid over the active set's table; sdot over the NEON set's), and the
// emulated build (tests/emulated/qgemm_kernels_avx512xemu.cpp, SIMDe over AVX2: the
// avx512xemu set of isa_environment.hpp), where SIMDe was found and the CPU has AVX2.
struct ExtensionTable {
  const char* name;
  detail::QuantKernels table;
  const char* instruction;  ///< what its kernel's name says it runs
};

const testing::KernelSet* emulated_extended_set() {
  static const std::vector<testing::KernelSet> sets = testing::emulated_kernel_sets();
  for (const testing::KernelSet& k : sets)
    if (std::strcmp(k.name, "avx512xemu") == 0 && isa_supported(Isa::avx2)) return &k;
  return nullptr;
}

std::vector<ExtensionTable> extension_tables(bool int8) {
  std::vector<ExtensionTable> out;
  const char* x86 = int8 ? "vpdpbusd" : "vdpbf16ps";
  if (const detail::QuantKernels* native =
          int8 ? detail::vnni_int8_kernels() : detail::bf16_kernels())
    out.push_back({"native", detail::extend_quant_kernels(detail::quant_kernels(), *native), x86});
  if (const detail::QuantKernels* dot = int8 ? detail::dotprod_int8_kernels() : nullptr)
    out.push_back({"sdot",
                   detail::extend_quant_kernels(detail::plain_quant_kernels(Isa::neon), *dot),
                   "sdot"});
  if (const testing::KernelSet* e = emulated_extended_set())
    out.push_back({"emulated", *e->quant, x86});
  return out;
}

TEST(Precision, TheExtensionKernelsAreTested) {
#if BFA_TEST_AVX512EMU
  if (isa_supported(Isa::avx2)) {
    ASSERT_NE(emulated_extended_set(), nullptr);
    EXPECT_FALSE(extension_tables(true).empty());
    EXPECT_FALSE(extension_tables(false).empty());
  }
#endif
  // Where the CPU has the instructions, the AVX-512 set runs them, and the NEON set sdot
  // (the library's own tables; a run on an emulated set has that set's).
  if (detail::used_quant_kernels() == nullptr) {
    const bool avx512 = active_isa() == Isa::avx512, neon = active_isa() == Isa::neon;
    EXPECT_EQ(detail::quant_kernels().int8_panel,
              (avx512 && detail::vnni_int8_kernels() != nullptr) ||
                      (neon && detail::dotprod_int8_kernels() != nullptr)
                  ? 16
                  : 8);
    EXPECT_EQ(detail::quant_kernels().gemm_bf16 != nullptr,
              avx512 && detail::bf16_kernels() != nullptr);
  }
  // Under an emulator the tests know which CPU it emulates (tests/CMakeLists.txt): the
  // library must have read the same from the operating system.
  if (const char* want = std::getenv("BFA_TEST_EXPECT_DOTPROD")) {
    EXPECT_EQ(detected_isa(), Isa::neon);
    EXPECT_EQ(detail::dotprod_int8_kernels() != nullptr, std::strcmp(want, "1") == 0) << want;
    if (std::strcmp(want, "1") == 0) {
      EXPECT_FALSE(extension_tables(true).empty());
    }
  }
#if defined(__aarch64__)
  EXPECT_EQ(detail::vnni_int8_kernels(), nullptr);
  EXPECT_EQ(detail::bf16_kernels(), nullptr);
#else
  EXPECT_EQ(detail::dotprod_int8_kernels(), nullptr);
#endif
  for (const ExtensionTable& e : extension_tables(true)) {
    EXPECT_EQ(e.table.int8_panel, 16) << e.name;
    EXPECT_NE(std::string(e.table.int8_kernel).find(e.instruction), std::string::npos) << e.name;
  }
  for (const ExtensionTable& e : extension_tables(false)) {
    ASSERT_NE(e.table.gemm_bf16, nullptr) << e.name;
    EXPECT_NE(std::string(e.table.bf16_kernel).find("vdpbf16ps"), std::string::npos) << e.name;
  }
}

// y = y0 + the int8 product of x [rows, in] and w [out, in] through table k (its own
// packing), y's row stride y_stride.
std::vector<float> int8_product(const detail::QuantKernels& k, const std::vector<float>& w,
                                KIndex out, KIndex in, const std::vector<float>& x, KIndex x_stride,
                                KIndex rows, std::vector<float> y, KIndex y_stride) {
  const KIndex po = (out + 15) / 16 * 16;
  std::vector<std::int8_t, Eigen::aligned_allocator<std::int8_t>> packed(
      std::size_t(detail::packed_int8_bytes(out, in)));
  std::vector<std::int32_t> comp(static_cast<std::size_t>(po));
  std::vector<float> scale(static_cast<std::size_t>(po));
  const detail::PackedInt8 p =
      detail::pack_int8(w.data(), out, in, packed.data(), comp.data(), scale.data(), k.int8_panel);
  EXPECT_EQ(p.panel, k.int8_panel);
  std::vector<std::uint8_t> a(static_cast<std::size_t>(rows * p.padded_in));
  std::vector<float> as(static_cast<std::size_t>(rows));
  k.quantize_rows(x.data(), x_stride, rows, in, p.padded_in, a.data(), as.data());
  k.gemm_int8(a.data(), rows, as.data(), p, y.data(), y_stride);
  return y;
}

// The VNNI and sdot kernels' sums are exact int32 like every set's: their y must be the
// bits of every plain set this CPU runs (the baseline's plain integer code, the AVX2
// `vpmaddubsw` kernel, NEON's widening multiplies), on random shapes with every tail (rows
// past the 4-, 6- and 96-row blocks, channels past the 16- and 64-channel blocks, depths
// past the 256-input block) and at the extreme lanes (every sum at ±depth·63·64).
TEST(Precision, Int8ExtensionKernelsGiveTheBitsOfEveryPlainSet) {
  std::mt19937_64 rng(17);
  std::vector<Isa> plain;
  for (Isa isa : testing::kAllIsas)
    if (isa_supported(isa)) plain.push_back(isa);
  const auto tables = extension_tables(true);
  for (int trial = 0; trial < 24; ++trial) {
    KIndex rows = 1 + KIndex(rng() % 110), in = 1 + KIndex(rng() % 600),
           out = 1 + KIndex(rng() % 150);
    if (trial == 0) rows = 97, in = 520, out = 80;  // every block with a tail
    const KIndex x_stride = in + KIndex(rng() % 3), y_stride = out + KIndex(rng() % 3);
    std::vector<float> w = random_floats(rng, std::size_t(out * in), -1, 1);
    std::vector<float> x = random_floats(rng, std::size_t(rows * x_stride), -3, 3);
    if (trial % 4 == 1) {  // the extreme lanes: ±1 everywhere (q = ±63 and ±64)
      for (KIndex n = 0; n < out; ++n)
        for (KIndex c = 0; c < in; ++c)
          w[std::size_t(n * in + c)] = n % 3 == 0   ? 1.0f
                                       : n % 3 == 1 ? -1.0f
                                                    : (c % 2 ? 1.0f : -1.0f);
      for (KIndex r = 0; r < rows; ++r)
        for (KIndex c = 0; c < in; ++c)
          x[std::size_t(r * x_stride + c)] = r % 3 == 0   ? 1.0f
                                             : r % 3 == 1 ? -1.0f
                                                          : (c % 4 < 2 ? 1.0f : -1.0f);
    }
    if (trial % 5 == 2) x[std::size_t(rng() % x.size())] = 40.0f;  // an outlier
    const std::vector<float> y0 = random_floats(rng, std::size_t(rows * y_stride), -1, 1);
    std::vector<float> want;
    for (Isa isa : plain) {
      const std::vector<float> y = int8_product(detail::plain_quant_kernels(isa), w, out, in, x,
                                                x_stride, rows, y0, y_stride);
      if (want.empty()) want = y;
      ASSERT_EQ(std::memcmp(y.data(), want.data(), y.size() * sizeof(float)), 0)
          << to_string(isa) << " vs " << to_string(plain.front()) << ", trial " << trial;
    }
    for (const ExtensionTable& e : tables) {
      const std::vector<float> y =
          int8_product(e.table, w, out, in, x, x_stride, rows, y0, y_stride);
      for (std::size_t i = 0; i < y.size(); ++i)
        ASSERT_EQ(y[i], want[i]) << e.name << ", trial " << trial << " (" << rows << " x " << in
                                 << " -> " << out << ") at " << KIndex(i) / y_stride << ", "
                                 << KIndex(i) % y_stride;
    }
  }
}

// y0 + Σ_k bf16(x)·bf16(w) in double, and the bound on the kernel's distance from it:
// (padded_in + 1) fp32 additions, each within 2⁻²⁴ of the running sum, so |y − want| ≤
// (padded_in + 2)·2⁻²⁴·(|y0| + Σ|products|); `vdpbf16ps` reads bf16 denormals as zero
// and flushes denormal results, which adds the products of denormal operands and
// 2⁻¹²⁶ per addition.
struct Bf16Oracle {
  double want, bound;
};
// x and w already rounded (round_bf16).
Bf16Oracle bf16_expected(const float* x, const float* w, KIndex in, float y0) {
  double s = y0, mag = std::abs(double(y0)), flushed = 0;
  for (KIndex k = 0; k < in; ++k) {
    const float a = x[k], b = w[k];
    const double p = double(a) * double(b);
    s += p;
    mag += std::abs(p);
    if (std::fpclassify(a) == FP_SUBNORMAL || std::fpclassify(b) == FP_SUBNORMAL)
      flushed += std::abs(p);
  }
  const double steps = double(in + in % 2 + 1);
  return {s, (steps + 1) * std::ldexp(1.0, -24) * mag + flushed + steps * std::ldexp(1.0, -126)};
}

// y += bf16 product of x and w through table k (pack_bf16, to_bf16, gemm_bf16).
std::vector<float> bf16_product(const detail::QuantKernels& k, const std::vector<float>& w,
                                KIndex out, KIndex in, const std::vector<float>& x, KIndex x_stride,
                                KIndex rows, std::vector<float> y, KIndex y_stride) {
  std::vector<std::uint16_t, Eigen::aligned_allocator<std::uint16_t>> packed(
      std::size_t(detail::packed_bf16_elems(out, in)));
  const detail::PackedBf16 p = detail::pack_bf16(w.data(), out, in, packed.data());
  EXPECT_EQ(p.padded_in % 2, 0);
  std::vector<std::uint16_t> a(static_cast<std::size_t>(rows * p.padded_in), 0xffff);
  k.to_bf16(x.data(), x_stride, rows, in, p.padded_in, a.data());
  k.gemm_bf16(a.data(), rows, p, y.data(), y_stride);
  return y;
}

float from_bf16_bits(std::uint16_t b) {
  const std::uint32_t u = std::uint32_t(b) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// The operands: to_bf16 (activations, per call) and pack_bf16 (weights, at configuration)
// round as round_bf16 does, ties to even, NaN quiet, denormals kept, FLT_MAX to infinity.
TEST(Precision, Bf16KernelOperandsAreRoundBf16sBits) {
  std::mt19937_64 rng(19);
  auto bits = [](std::uint32_t u) {
    float f;
    std::memcpy(&f, &u, 4);
    return f;
  };
  std::vector<float> x = random_floats(rng, 61 * 3, -50, 50);
  const float special[] = {bits(0x3f808000u),
                           bits(0x3f818000u),
                           bits(0x3f808001u),
                           bits(0x7f7fffffu),
                           bits(0x00008000u),
                           bits(0x00018000u),
                           bits(0x807f8000u),
                           std::nanf(""),
                           -std::numeric_limits<float>::infinity(),
                           bits(0x7f800001u),
                           -0.0f};
  for (std::size_t i = 0; i < sizeof special / sizeof special[0]; ++i) x[i * 5] = special[i];
  for (std::size_t i = 3; i < x.size(); i += 7) x[i] *= 1e-39f;  // subnormal
  for (const ExtensionTable& e : extension_tables(false)) {
    const KIndex rows = 3, cols = 59, stride = 61, padded = 60;
    std::vector<std::uint16_t> a(std::size_t(rows * padded), 0xffff);
    e.table.to_bf16(x.data(), stride, rows, cols, padded, a.data());
    for (KIndex r = 0; r < rows; ++r) {
      for (KIndex c = 0; c < cols; ++c) {
        const float src = x[std::size_t(r * stride + c)],
                    got = from_bf16_bits(a[std::size_t(r * padded + c)]);
        const float want = round_bf16_of(src);
        if (std::isnan(src)) {
          EXPECT_TRUE(std::isnan(got)) << e.name << " at " << r << ", " << c;
        } else {
          ASSERT_EQ(std::memcmp(&got, &want, 4), 0)  // the sign of zero too
              << e.name << " at " << r << ", " << c << ": " << src;
        }
      }
      EXPECT_EQ(a[std::size_t(r * padded + cols)], 0) << e.name;  // depth padding
    }
  }
  // The packed weights: [out/16][in/2][16][2], zero padding.
  const KIndex out = 19, in = 7;
  const std::vector<float> w(x.begin(), x.begin() + out * in);
  std::vector<std::uint16_t, Eigen::aligned_allocator<std::uint16_t>> packed(
      std::size_t(detail::packed_bf16_elems(out, in)));
  ASSERT_EQ(KIndex(packed.size()), 32 * 8);
  const detail::PackedBf16 p = detail::pack_bf16(w.data(), out, in, packed.data());
  EXPECT_EQ(p.padded_out, 32);
  EXPECT_EQ(p.padded_in, 8);
  for (KIndex n = 0; n < p.padded_out; ++n)
    for (KIndex k = 0; k < p.padded_in; ++k) {
      const std::uint16_t b = packed[std::size_t(((n / 16 * 4 + k / 2) * 16 + n % 16) * 2 + k % 2)];
      if (n >= out || k >= in) {
        EXPECT_EQ(b, 0) << n << ", " << k;
        continue;
      }
      const float src = w[std::size_t(n * in + k)], got = from_bf16_bits(b);
      if (std::isnan(src)) {
        EXPECT_TRUE(std::isnan(got));
      } else {
        const float want = round_bf16_of(src);
        EXPECT_EQ(std::memcmp(&got, &want, 4), 0) << n << ", " << k << ": " << src;
      }
    }
}

TEST(Precision, Bf16KernelHandWorked) {
  // x = [1 + 2⁻⁸ (a tie: rounds to 1), 2, −3], w = [[0.5, 0.25, 1], [−1, 1.5, 2 + 2⁻⁶]]:
  // every product and sum exact in fp32, y = y0 + [0.5 + 0.5 − 3, −1 + 3 − 6.046875].
  const std::vector<float> x{1.00390625f, 2.0f, -3.0f};
  const std::vector<float> w{0.5f, 0.25f, 1.0f, -1.0f, 1.5f, 2.015625f};
  for (const ExtensionTable& e : extension_tables(false)) {
    const std::vector<float> y = bf16_product(e.table, w, 2, 3, x, 3, 1, {1.0f, 10.0f, 7.0f}, 3);
    EXPECT_EQ(y[0], 1.0f - 2.0f) << e.name;
    EXPECT_EQ(y[1], 10.0f - 4.046875f) << e.name;
    EXPECT_EQ(y[2], 7.0f) << e.name;  // the stride's gap is not written
    // A NaN input makes its row NaN and leaves the other rows alone.
    const std::vector<float> x2{1.0f, std::nanf(""), 0.0f, 1.0f, 1.0f, 1.0f};
    const std::vector<float> y2 = bf16_product(e.table, w, 2, 3, x2, 3, 2, {0, 0, 0, 0}, 2);
    EXPECT_TRUE(std::isnan(y2[0]) && std::isnan(y2[1])) << e.name;
    EXPECT_EQ(y2[2], 1.75f) << e.name;
    EXPECT_EQ(y2[3], 2.515625f) << e.name;
  }
}

// The bf16 kernel against the double-precision oracle of its rounded operands, within the
// bound above, on random shapes with every tail (6-row, 96-row, 64-channel and 128-input
// blocks, odd depths); an exact sum where the bound is 0.
TEST(Precision, Bf16KernelAgreesWithTheOracleOfItsRoundedOperands) {
  std::mt19937_64 rng(23);
  for (const ExtensionTable& e : extension_tables(false)) {
    double worst = 0;
    for (int trial = 0; trial < 24; ++trial) {
      KIndex rows = 1 + KIndex(rng() % 110), in = 1 + KIndex(rng() % 400),
             out = 1 + KIndex(rng() % 150);
      if (trial == 0) rows = 97, in = 301, out = 80;
      const KIndex x_stride = in + KIndex(rng() % 3), y_stride = out + KIndex(rng() % 3);
      const std::vector<float> w = random_floats(rng, std::size_t(out * in), -1, 1);
      std::vector<float> x = random_floats(rng, std::size_t(rows * x_stride), -3, 3);
      if (trial % 6 == 3)
        for (std::size_t i = 0; i < x.size(); i += 5) x[i] *= 1e-38f;  // tiny and subnormal
      const std::vector<float> y0 = random_floats(rng, std::size_t(rows * y_stride), -1, 1);
      const std::vector<float> y =
          bf16_product(e.table, w, out, in, x, x_stride, rows, y0, y_stride);
      std::vector<float> xr(x.size()), wr(w.size());
      detail::quant_kernels().round_bf16(x.data(), 1, 1, KIndex(x.size()), xr.data(), 1);
      detail::quant_kernels().round_bf16(w.data(), 1, 1, KIndex(w.size()), wr.data(), 1);
      for (KIndex m = 0; m < rows; ++m) {
        for (KIndex n = 0; n < out; ++n) {
          const float got = y[std::size_t(m * y_stride + n)];
          const Bf16Oracle o = bf16_expected(xr.data() + m * x_stride, wr.data() + n * in, in,
                                             y0[std::size_t(m * y_stride + n)]);
          const double err = std::abs(double(got) - o.want);
          ASSERT_LE(err, o.bound) << e.name << ", trial " << trial << " (" << rows << " x " << in
                                  << " -> " << out << ") at " << m << ", " << n;
          worst = std::max(worst, err / o.bound);
        }
        for (KIndex n = out; n < y_stride; ++n)  // the stride's gap is not written
          ASSERT_EQ(y[std::size_t(m * y_stride + n)], y0[std::size_t(m * y_stride + n)]);
      }
    }
    EXPECT_GT(worst, 0.0) << e.name;  // it did round: not the oracle's double sums
    // Small integers (bf16 already): every partial sum exact, so exactly the oracle's.
    const KIndex rows = 7, in = 300, out = 70;
    std::vector<float> w(std::size_t(out * in)), x(std::size_t(rows * in));
    for (float& v : w) v = float(int(rng() % 9) - 4);
    for (float& v : x) v = float(int(rng() % 7) - 3);
    const std::vector<float> y = bf16_product(e.table, w, out, in, x, in, rows,
                                              std::vector<float>(std::size_t(rows * out)), out);
    for (KIndex m = 0; m < rows; ++m)
      for (KIndex n = 0; n < out; ++n)
        ASSERT_EQ(double(y[std::size_t(m * out + n)]),
                  bf16_expected(x.data() + m * in, w.data() + n * in, in, 0.0f).want)
            << e.name << " at " << m << ", " << n;
  }
}

// The heads' forward pass in each precision: near the fp32 logits, and in bf16 equal to
// the fp32 pass on bf16-rounded inputs and weights.
TEST(Precision, MlpForwardInEachPrecision) {
  std::mt19937_64 rng(5);
  const auto mlp = Mlp<float>::random({70, 33, 1}, Activation::gelu, 9);
  const Index rows = 50;
  RowMatrixXf x(rows, 70);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = random_floats(rng, 1, -1, 1)[0];
  auto run = [&](const Mlp<float>& m, const RowMatrixXf& in, HeadPrecision p) {
    auto ws = m.make_workspace(rows, p);
    EXPECT_EQ(ws.precision(), p);
    RowMatrixXf y(rows, 1);
    m.forward(in, y, ws);
    return y;
  };
  const RowMatrixXf ref = run(mlp, x, HeadPrecision::fp32);
  const RowMatrixXf b = run(mlp, x, HeadPrecision::bf16);
  const RowMatrixXf q = run(mlp, x, HeadPrecision::int8);
  const float range = ref.maxCoeff() - ref.minCoeff();
  EXPECT_GT(range, 0.1f);
  EXPECT_LT((b - ref).cwiseAbs().maxCoeff(), 0.02f * range);
  EXPECT_LT((q - ref).cwiseAbs().maxCoeff(), 0.05f * range);
  EXPECT_GT((q - ref).cwiseAbs().maxCoeff(), 0.0f);  // it did run in int8
  // bf16 = fp32 on rounded operands: the first layer's weights and inputs rounded.
  auto rounded = mlp;
  auto& w = rounded.layer(0).weight;
  detail::quant_kernels().round_bf16(w.data(), w.cols(), w.rows(), w.cols(), w.data(), w.cols());
  RowMatrixXf xr = x;
  detail::quant_kernels().round_bf16(xr.data(), 70, rows, 70, xr.data(), 70);
  const RowMatrixXf emulated = run(rounded, xr, HeadPrecision::fp32);
  // The vdpbf16ps kernel (AVX-512 BF16 CPUs, or a test's emulated set) adds the same
  // products in another order (and reads denormals as zero): a few more ulps apart.
  const float tolerance = detail::quant_kernels().gemm_bf16 != nullptr ? 1e-4f : 1e-5f;
  EXPECT_LT((b - emulated).cwiseAbs().maxCoeff(), tolerance * range);
}

TEST(Precision, DoubleHeadsRefuseReducedPrecision) {
  const auto heads = Heads<double>::random(8, 2, 8, {4}, {4}, Activation::gelu, 1);
  PrunerOptions o;
  o.head_precision = HeadPrecision::int8;
  try {
    Pruner<double> p(heads, ViewLayout::uniform(2, 3, 3), o);
    FAIL() << "Pruner<double> accepted int8";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("head_precision=int8"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("double"), std::string::npos) << e.what();
  }
  EXPECT_THROW(heads.intra.make_workspace(4, HeadPrecision::bf16), InvalidArgument);
}

// The accuracy cost's bound (docs/performance.md, "Reduced-precision heads") on seeded
// observations at the pi0 shape: 3 views of 16x16, D = 1152, the benchmarks' heads.
// Deterministic: the same kept tokens on every run, thread count and kernel set.
TEST(Precision, KeptTokensStayWithinTheBoundAtPi0) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  const Index D = 1152;
  const auto heads = Heads<float>::random(D, 3, D, {256}, {64}, Activation::gelu, 7);
  PrunerOptions o;
  o.selection.alpha = {0.3, 0.2, 0.2};
  Pruner<float> fp32(heads, layout, o);
  o.force_head_precision = true;  // their own arithmetic on every set, not the fallback
  o.head_precision = HeadPrecision::bf16;
  Pruner<float> bf16(heads, layout, o);
  o.head_precision = HeadPrecision::int8;
  Pruner<float> int8(heads, layout, o);
  ASSERT_EQ(bf16.head_precision(), HeadPrecision::bf16);
  ASSERT_EQ(int8.head_precision(), HeadPrecision::int8);
  const Index K = fp32.output_size();
  std::mt19937_64 rng(2024);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  RowMatrixXf t(layout.num_tokens(), D);
  const int observations = 4;
  Index diff_bf16 = 0, diff_int8 = 0;
  for (int obs = 0; obs < observations; ++obs) {
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = u(rng);
    const std::vector<Index> ref = fp32.select(token_map(t)).kept;
    ASSERT_EQ(Index(ref.size()), K);
    diff_bf16 += oracle::kept_differing(ref, bf16.select(token_map(t)).kept);
    diff_int8 += oracle::kept_differing(ref, int8.select(token_map(t)).kept);
  }
  // The targets: bf16 mean ≤ 1, int8 mean ≤ 3 differing tokens of K per observation.
  EXPECT_LE(diff_bf16, 1 * observations) << "K = " << K;
  EXPECT_LE(diff_int8, 3 * observations) << "K = " << K;
  // The selections ran in reduced precision: the scores differ from fp32's.
  const VectorX<float> s32 =
      Eigen::Map<const VectorX<float>>(fp32.select(token_map(t)).intra.data(), layout.num_tokens());
  const VectorX<float> s8 =
      Eigen::Map<const VectorX<float>>(int8.select(token_map(t)).intra.data(), layout.num_tokens());
  EXPECT_GT((s32 - s8).cwiseAbs().maxCoeff(), 0.0f);
}

// The fallback (precision.hpp): a reduced precision runs only where the active set runs it
// faster than fp32, else the fp32 heads run, with fp32's bits; forced, it always runs.
// ctest runs this once per kernel set, so both sides of the int8 rule are exercised.
TEST(Precision, FallsBackToFp32WhereTheSetRunsItSlower) {
  // int8 runs on the AVX2 and AVX-512 sets, and on the NEON set with the sdot kernel.
  const detail::QuantKernels* dot = detail::dotprod_int8_kernels();
  const bool int8_fast = active_isa() == Isa::avx2 || active_isa() == Isa::avx512 ||
                         (active_isa() == Isa::neon && dot != nullptr &&
                          detail::quant_kernels().gemm_int8 == dot->gemm_int8);
  EXPECT_EQ(running_head_precision(HeadPrecision::fp32), HeadPrecision::fp32);
  // bf16 runs where the table has the vdpbf16ps kernel (AVX-512 BF16 CPUs).
  EXPECT_EQ(
      running_head_precision(HeadPrecision::bf16),
      detail::quant_kernels().gemm_bf16 != nullptr ? HeadPrecision::bf16 : HeadPrecision::fp32);
  EXPECT_EQ(running_head_precision(HeadPrecision::int8),
            int8_fast ? HeadPrecision::int8 : HeadPrecision::fp32)
      << to_string(active_isa());
  for (HeadPrecision p : {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8})
    EXPECT_EQ(running_head_precision(p, true), p);

  const ViewLayout layout = ViewLayout::uniform(2, 6, 6);
  const Index D = 40;
  const auto heads = Heads<float>::random(D, 2, D, {24}, {8}, Activation::gelu, 4);
  PrunerOptions o;
  Pruner<float> fp32(heads, layout, o);
  EXPECT_EQ(fp32.head_precision(), HeadPrecision::fp32);
  std::mt19937_64 rng(8);
  const std::vector<float> v = random_floats(rng, std::size_t(layout.num_tokens() * D), -1, 1);
  const TokenMap<float> t(v.data(), layout.num_tokens(), D, D);
  const Selection ref = fp32.select(t);
  for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8}) {
    o.head_precision = p;
    o.force_head_precision = false;
    Pruner<float> asked(heads, layout, o);
    EXPECT_EQ(asked.options().head_precision, p);
    EXPECT_EQ(asked.head_precision(), running_head_precision(p)) << to_string(p);
    o.force_head_precision = true;
    Pruner<float> forced(heads, layout, o);
    EXPECT_EQ(forced.head_precision(), p);
    const Selection a = asked.select(t);
    const Selection f = forced.select(t);
    // The scores of the fallback are fp32's bits; those of the forced precision are not.
    const bool fell_back = asked.head_precision() == HeadPrecision::fp32;
    EXPECT_EQ(a.intra == ref.intra && a.inter == ref.inter, fell_back) << to_string(p);
    if (fell_back) {
      EXPECT_EQ(a.kept, ref.kept) << to_string(p);
    } else {
      EXPECT_EQ(a.intra, f.intra) << to_string(p);
    }
    EXPECT_NE(f.intra, ref.intra) << to_string(p);
  }
}

// --- The fp32 re-scoring of the cut tokens (PrunerOptions::rescore_fraction) ---

Pruner<float> rescoring_pruner(const Heads<float>& heads, const ViewLayout& layout, HeadPrecision p,
                               double fraction, Index batch = 1, Index threads = 1) {
  PrunerOptions o;
  o.head_precision = p;
  o.force_head_precision = true;  // the reduced arithmetic on every set
  o.rescore_fraction = fraction;
  o.max_batch = batch;
  o.threads = threads;
  return Pruner<float>(heads, layout, o);
}

// The cut tokens of a hand-worked selection. Two views of 1x4, keep 3 of each (M = 6),
// K = 3. Ŝ: view 0 [0.9, 0.1, 0.5, 0.7], view 1 [0.2, 0.8, 0.6, 0.4]; S_inter [1, 0.5].
// Extremes: 0 and 1 in view 0, 5 and 4 in view 1. Survivors by F: 0 (0.9), 3 (0.7),
// 2 (0.5), 5 (0.4), 6 (0.3), 7 (0.2). f = 0.1: r = ⌈0.6⌉ = 1, ranks K−1..K = 2 and 5.
TEST(Rescore, ListsTheTokensNearTheCutByRank) {
  const ViewLayout layout = ViewLayout::uniform(2, 1, 4);
  BasicSelection<float> s;
  s.refined = {0.9f, 0.1f, 0.5f, 0.7f, 0.2f, 0.8f, 0.6f, 0.4f};
  s.inter = {1.0f, 0.5f};
  const HierarchicalSelector global(layout, {0.25}, 0.5);
  ASSERT_EQ(global.output_size(), 3);
  EXPECT_EQ(detail::CutTokens::capacity(global, 0.1), 2 * 2 + 2 * 1);
  EXPECT_EQ(detail::CutTokens::capacity(global, 0.0), 0);
  detail::CutTokens cuts(global, 0.1);
  Index n = cuts.collect(global, s);
  EXPECT_EQ(std::vector<Index>(cuts.data(), cuts.data() + n), (std::vector<Index>{0, 1, 2, 4, 5}));
  // f = 0.5: r = 3, ranks 0..5 (every survivor), with the extremes all 8, none twice.
  detail::CutTokens wide(global, 0.5);
  n = wide.collect(global, s);
  EXPECT_EQ(std::vector<Index>(wide.data(), wide.data() + n),
            (std::vector<Index>{0, 1, 2, 3, 4, 5, 6, 7}));
  // β = 0 keeps every survivor: the local cuts decide, r = ⌈0.1·4⌉ = 1 per view, ranks
  // keep−1..keep by Ŝ: 2 and 1 in view 0, 7 and 4 in view 1.
  const HierarchicalSelector local(layout, {0.25}, 0.0);
  ASSERT_EQ(local.output_size(), local.survivors());
  EXPECT_EQ(detail::CutTokens::capacity(local, 0.1), 2 * (2 + 2));
  detail::CutTokens at_local(local, 0.1);
  n = at_local.collect(local, s);
  EXPECT_EQ(std::vector<Index>(at_local.data(), at_local.data() + n),
            (std::vector<Index>{0, 1, 2, 4, 5, 7}));
  // Ties rank by index, as the selection's: view 1 all 0.5, the best is 4, the worst 7.
  s.refined = {0.9f, 0.1f, 0.5f, 0.7f, 0.5f, 0.5f, 0.5f, 0.5f};
  n = at_local.collect(local, s);
  // view 0 as before {0, 1, 2}; view 1: extremes 4 and 7, ranks 2..3 are 6 and 7.
  EXPECT_EQ(std::vector<Index>(at_local.data(), at_local.data() + n),
            (std::vector<Index>{0, 1, 2, 4, 6, 7}));
}

// A constructed case: the seeded observations at 3 views of 8x8 (D = 256; M = 149
// survivors, K = 75) are searched, in order, for the first where int8 alone keeps a
// token that fp32 does not; there re-scoring the cut tokens (f = 0.2: 30 ranks on each
// side) gives fp32's kept tokens back. Over the 10 observations a narrower band (f =
// 0.05) mends some of the flips, and re-scoring every survivor (f = 1) all of them.
// Deterministic: the same case and counts on every run and kernel set.
TEST(Rescore, RestoresTheFp32AnswerWhereInt8AloneFlipsAToken) {
  const ViewLayout layout = ViewLayout::uniform(3, 8, 8);
  const Index D = 256;
  const auto heads = Heads<float>::random(D, 3, D, {64}, {16}, Activation::gelu, 11);
  Pruner<float> fp32(heads, layout);
  Pruner<float> alone = rescoring_pruner(heads, layout, HeadPrecision::int8, 0.0);
  Pruner<float> narrow = rescoring_pruner(heads, layout, HeadPrecision::int8, 0.05);
  Pruner<float> band = rescoring_pruner(heads, layout, HeadPrecision::int8, 0.2);
  Pruner<float> all = rescoring_pruner(heads, layout, HeadPrecision::int8, 1.0);
  ASSERT_EQ(fp32.hierarchy().survivors(), 149);
  std::mt19937_64 rng(5);
  RowMatrixXf t(layout.num_tokens(), D);
  int found = -1;
  Index flips_alone = 0, flips_narrow = 0, flips_all = 0;
  for (int obs = 0; obs < 10; ++obs) {
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(rng() >> 40) * 0x1.0p-24f * 2 - 1;
    const std::vector<Index> ref = fp32.select(token_map(t)).kept;
    const Index a = oracle::kept_differing(ref, alone.select(token_map(t)).kept);
    flips_alone += a;
    flips_narrow += oracle::kept_differing(ref, narrow.select(token_map(t)).kept);
    flips_all += oracle::kept_differing(ref, all.select(token_map(t)).kept);
    if (a > 0 && found < 0) {
      found = obs;
      EXPECT_EQ(band.select(token_map(t)).kept, ref) << "observation " << obs;
    }
  }
  ASSERT_GE(found, 0) << "no observation where int8 alone flips a token";
  EXPECT_LT(flips_narrow, flips_alone);
  EXPECT_EQ(flips_all, 0);
}

// rescore_fraction = 0 is the reduced precision alone, bit for bit: the scores of the
// int8 heads and the selection on them. A fraction re-scores a bounded few tokens: at
// most capacity() scores change, and the others keep their bits.
TEST(Rescore, ZeroIsTheReducedPrecisionAloneAndAFractionChangesFewScores) {
  const ViewLayout layout = ViewLayout::uniform(2, 6, 6);
  const Index D = 40;
  const auto heads = Heads<float>::random(D, 2, D, {24}, {8}, Activation::gelu, 4);
  std::mt19937_64 rng(8);
  const std::vector<float> v = random_floats(rng, std::size_t(layout.num_tokens() * D), -1, 1);
  const TokenMap<float> t(v.data(), layout.num_tokens(), D, D);
  for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8}) {
    auto ws = heads.make_workspace(layout, p);
    heads.score(layout, t.data(), D, static_cast<const float*>(nullptr), 0, ws);
    Selector<float> selector(layout, SelectionOptions{});
    const Selection want = selector.select(ws.intra().data(), ws.inter().data());
    Pruner<float> alone = rescoring_pruner(heads, layout, p, 0.0);
    const Selection got = alone.select(t);
    EXPECT_EQ(got.kept, want.kept) << to_string(p);
    EXPECT_EQ(got.intra, want.intra) << to_string(p);
    EXPECT_EQ(got.refined, want.refined) << to_string(p);
    EXPECT_EQ(got.inter, want.inter) << to_string(p);
    const double f = 0.1;
    Pruner<float> rescored = rescoring_pruner(heads, layout, p, f);
    const Selection r = rescored.select(t);
    EXPECT_EQ(r.inter, want.inter) << to_string(p);  // the inter head stays reduced
    Index changed = 0;
    for (std::size_t i = 0; i < r.intra.size(); ++i) changed += r.intra[i] != want.intra[i];
    EXPECT_GT(changed, 0) << to_string(p);
    EXPECT_LE(changed, detail::CutTokens::capacity(rescored.hierarchy(), f)) << to_string(p);
  }
}

// fp32 heads have nothing to re-score: any fraction gives fp32's bits, and so does a
// reduced precision that falls back to fp32 on this set.
TEST(Rescore, HasNoEffectWhereTheHeadsRunInFp32) {
  const ViewLayout layout = ViewLayout::uniform(2, 6, 6);
  const Index D = 40;
  const auto heads = Heads<float>::random(D, 2, D, {24}, {8}, Activation::gelu, 4);
  std::mt19937_64 rng(9);
  const std::vector<float> v = random_floats(rng, std::size_t(layout.num_tokens() * D), -1, 1);
  const TokenMap<float> t(v.data(), layout.num_tokens(), D, D);
  PrunerOptions o;
  o.rescore_fraction = 0.0;
  Pruner<float> ref(heads, layout, o);
  const Selection want = ref.select(t);
  o.rescore_fraction = 0.5;
  Pruner<float> wide(heads, layout, o);
  const Selection got = wide.select(t);
  EXPECT_EQ(got.kept, want.kept);
  EXPECT_EQ(got.intra, want.intra);
  EXPECT_EQ(got.refined, want.refined);
  o.head_precision = HeadPrecision::bf16;  // falls back on every set today
  o.force_head_precision = false;
  Pruner<float> asked(heads, layout, o);
  if (asked.head_precision() == HeadPrecision::fp32) {
    EXPECT_EQ(asked.select(t).intra, want.intra);
  }
  const auto dheads = Heads<double>::random(D, 2, D, {24}, {8}, Activation::gelu, 4);
  PrunerOptions od;
  od.rescore_fraction = 1.0;
  EXPECT_NO_THROW(Pruner<double>(dheads, layout, od));
}

// The cut tokens depend on the observation alone: prune_batch on one or two threads
// gives the selections of single calls, bit for bit.
TEST(Rescore, SameOnEveryThreadCountAndBatch) {
  const ViewLayout layout = ViewLayout::uniform(3, 6, 6);
  const Index D = 64, B = 4;
  const auto heads = Heads<float>::random(D, 3, D, {32}, {8}, Activation::gelu, 6);
  std::mt19937_64 rng(12);
  const std::vector<float> v = random_floats(rng, std::size_t(B * layout.num_tokens() * D), -1, 1);
  const TokenMap<float> all(v.data(), B * layout.num_tokens(), D, D);
  Pruner<float> single = rescoring_pruner(heads, layout, HeadPrecision::int8, 0.1);
  std::vector<Selection> want;
  for (Index b = 0; b < B; ++b)
    want.push_back(single.select(
        TokenMap<float>(v.data() + b * layout.num_tokens() * D, layout.num_tokens(), D, D)));
  for (Index threads : {1, 2}) {
    Pruner<float> batch = rescoring_pruner(heads, layout, HeadPrecision::int8, 0.1, B, threads);
    RowMatrixXf out(B * batch.output_size(), D);
    batch.prune_batch(B, all, mutable_token_map(out));
    for (Index b = 0; b < B; ++b) {
      EXPECT_EQ(batch.selection(b).kept, want[std::size_t(b)].kept) << threads << " " << b;
      EXPECT_EQ(batch.selection(b).intra, want[std::size_t(b)].intra) << threads << " " << b;
    }
  }
}

TEST(Rescore, RejectsAFractionOutsideZeroToOne) {
  const ViewLayout layout = ViewLayout::uniform(2, 3, 3);
  const auto heads = Heads<float>::random(8, 2, 8, {4}, {4}, Activation::gelu, 1);
  for (double f : {-0.01, 1.5, std::nan("")}) {
    PrunerOptions o;
    o.rescore_fraction = f;
    try {
      Pruner<float> p(heads, layout, o);
      FAIL() << "accepted rescore_fraction=" << f;
    } catch (const InvalidArgument& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("rescore_fraction="), std::string::npos) << m;
      EXPECT_NE(m.find("outside [0, 1]"), std::string::npos) << m;
    }
  }
  EXPECT_THROW(heads.make_workspace(layout, HeadPrecision::int8, -1), InvalidArgument);
}

// A Pruner on the extension kernels (chosen before configuration): the CPU's own AVX-512
// set where it has both instruction sets, and the emulated avx512xemu set. bf16 runs
// without being forced, and Pruner::head_precision says so; its kept tokens stay within
// the bf16 bound of fp32's, its scores are not fp32's; int8's selection is the plain
// set's, bit for bit.
TEST(Precision, PrunerRunsTheExtensionKernels) {
  std::vector<testing::KernelSet> sets;
  if (isa_supported(Isa::avx512) && detail::vnni_int8_kernels() != nullptr &&
      detail::bf16_kernels() != nullptr)
    sets.push_back({"avx512", Isa::avx512});
  if (const testing::KernelSet* e = emulated_extended_set()) sets.push_back(*e);
  const ViewLayout layout = ViewLayout::uniform(2, 8, 8);
  const Index D = 256;
  const auto heads = Heads<float>::random(D, 2, D, {64}, {16}, Activation::gelu, 6);
  PrunerOptions o;
  o.selection.alpha = {0.3, 0.2};
  Pruner<float> fp32(heads, layout, o);
  o.head_precision = HeadPrecision::int8;
  o.force_head_precision = true;  // int8 on the baseline set too
  Pruner<float> int8_plain(heads, layout, o);
  std::mt19937_64 rng(31);
  std::vector<std::vector<float>> obs;
  for (int i = 0; i < 4; ++i)
    obs.push_back(random_floats(rng, std::size_t(layout.num_tokens() * D), -1, 1));
  auto map = [&](const std::vector<float>& v) {
    return TokenMap<float>(v.data(), layout.num_tokens(), D, D);
  };
  const Index K = fp32.output_size();
  for (const testing::KernelSet& e : sets) {
    const testing::ForcedSet forced(e);
    ASSERT_NE(detail::quant_kernels().gemm_bf16, nullptr) << e.name;
    ASSERT_EQ(detail::quant_kernels().int8_panel, 16) << e.name;
    EXPECT_EQ(running_head_precision(HeadPrecision::bf16), HeadPrecision::bf16) << e.name;
    PrunerOptions ob;
    ob.selection.alpha = o.selection.alpha;
    ob.head_precision = HeadPrecision::bf16;
    Pruner<float> bf16(heads, layout, ob);
    EXPECT_EQ(bf16.head_precision(), HeadPrecision::bf16) << e.name;
    Pruner<float> int8(heads, layout, o);
    ASSERT_EQ(int8.head_precision(), HeadPrecision::int8);
    Index differ = 0;
    bool scores_differ = false;
    for (const std::vector<float>& v : obs) {
      const Selection ref = fp32.select(map(v));
      const Selection b = bf16.select(map(v));
      scores_differ = scores_differ || b.intra != ref.intra;
      ASSERT_EQ(Index(b.kept.size()), K) << e.name;
      differ += oracle::kept_differing(ref.kept, b.kept);
      const Selection q = int8.select(map(v));
      const Selection qp = int8_plain.select(map(v));
      EXPECT_EQ(q.intra, qp.intra) << e.name;
      EXPECT_EQ(q.inter, qp.inter) << e.name;
      EXPECT_EQ(q.kept, qp.kept) << e.name;
    }
    EXPECT_LE(differ, Index(obs.size())) << e.name << ", K = " << K;  // bf16: mean ≤ 1
    EXPECT_TRUE(scores_differ) << e.name;
  }
}

}  // namespace
}  // namespace bfa
