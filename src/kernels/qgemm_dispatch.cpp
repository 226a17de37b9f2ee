// The reduced-precision kernels' table (include/bfa/detail/quant.hpp), chosen with the
// other kernels' set, and the int8 weight packing done at configuration.
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/quant.hpp"
#include "bfa/precision.hpp"
#include "kernel_override.hpp"

#if BFA_AARCH64_KERNELS && defined(__linux__)
#include <sys/auxv.h>  // getauxval(AT_HWCAP)
#endif

namespace bfa {
namespace kernels {
namespace baseline {
extern const detail::QuantKernels quant_table;
}
#if BFA_X86_KERNELS
namespace avx2 {
extern const detail::QuantKernels quant_table;
}
namespace avx512 {
extern const detail::QuantKernels quant_table;
}
namespace avx512vnni {  // extension tables (qgemm_avx512x.inc)
extern const detail::QuantKernels quant_table;
}
namespace avx512bf16 {
extern const detail::QuantKernels quant_table;
}
#endif
#if BFA_AARCH64_KERNELS
namespace neon {
extern const detail::QuantKernels quant_table;
}
namespace neondot {  // extension table (qgemm_kernels_neondot.cpp)
extern const detail::QuantKernels quant_table;
}
#endif
}  // namespace kernels

// Which reduced precisions the active set runs faster than fp32 (precision.hpp). The
// baseline set's int8 is plain integer code (no u8·s8 multiply-add before SSSE3), about
// 12x slower than the fp32 GEMM it would replace; bf16 runs where the table has the
// `vdpbf16ps` kernel (the AVX-512 set on CPUs with AVX-512 BF16). On AArch64 int8 runs
// where the NEON set has the `sdot` kernel (16 multiply-adds an instruction, against 4 for
// an fp32 FMA); the widening-multiply kernel without it does about 5, before the
// quantisation, not clearly faster than fp32 for its cost in kept tokens, so fp32 runs
// there unless int8 is forced (neither kernel is timed on ARM hardware:
// docs/performance.md).
namespace {
bool int8_faster_than_fp32() {
  switch (active_isa()) {
    case Isa::avx2:
    case Isa::avx512:
      return true;
    case Isa::neon: {
      const detail::QuantKernels* dot = detail::dotprod_int8_kernels();
      return dot != nullptr && detail::quant_kernels().gemm_int8 == dot->gemm_int8;
    }
    default:
      return false;
  }
}
}  // namespace

HeadPrecision running_head_precision(HeadPrecision requested, bool force) {
  if (force || requested == HeadPrecision::fp32) return requested;
  if (requested == HeadPrecision::int8 && int8_faster_than_fp32()) return requested;
  if (requested == HeadPrecision::bf16 && detail::quant_kernels().gemm_bf16 != nullptr)
    return requested;
  return HeadPrecision::fp32;
}

namespace detail {

namespace {
// The names of the kernels every set's own table runs.
QuantKernels named(const QuantKernels& t, const char* int8) noexcept {
  QuantKernels k = t;
  k.int8_kernel = int8;
  k.bf16_kernel = "emulated (bf16-rounded operands, fp32 GEMM)";
  return k;
}

#if BFA_X86_KERNELS
// libgcc's checks (GCC 12 knows both names) include the operating system's support for
// the AVX-512 registers; the AVX-512 set is only chosen where that holds.
bool cpu_has_vnni() noexcept {
  return __builtin_cpu_supports("avx512vnni");
}
bool cpu_has_bf16() noexcept {
  return __builtin_cpu_supports("avx512bf16");
}

// BFA_HEAD_KERNELS=plain keeps the AVX-512 set's own kernels on a CPU with VNNI / BF16
// (to measure what the extensions gain; bf16 then falls back again).
QuantKernels avx512_table() noexcept {
  QuantKernels k = plain_quant_kernels(Isa::avx512);
  const char* env = std::getenv("BFA_HEAD_KERNELS");
  if (env != nullptr && std::strcmp(env, "plain") == 0) return k;
  if (const QuantKernels* v = vnni_int8_kernels()) k = extend_quant_kernels(k, *v);
  if (const QuantKernels* b = bf16_kernels()) k = extend_quant_kernels(k, *b);
  return k;
}
#endif

#if BFA_AARCH64_KERNELS
bool cpu_has_dotprod() noexcept {
#if defined(__linux__) && defined(HWCAP_ASIMDDP)
  return (getauxval(AT_HWCAP) & HWCAP_ASIMDDP) != 0;
#else
  return false;  // no portable way to ask: the widening-multiply kernel runs
#endif
}

// BFA_HEAD_KERNELS=plain keeps the NEON set's own int8 kernel on a CPU with `sdot`.
QuantKernels neon_table() noexcept {
  QuantKernels k = plain_quant_kernels(Isa::neon);
  const char* env = std::getenv("BFA_HEAD_KERNELS");
  if (env != nullptr && std::strcmp(env, "plain") == 0) return k;
  if (const QuantKernels* d = dotprod_int8_kernels()) k = extend_quant_kernels(k, *d);
  return k;
}
#endif
}  // namespace

const QuantKernels* dotprod_int8_kernels() noexcept {
#if BFA_AARCH64_KERNELS
  if (isa_supported(Isa::neon) && cpu_has_dotprod()) return &kernels::neondot::quant_table;
#endif
  return nullptr;
}

const QuantKernels* vnni_int8_kernels() noexcept {
#if BFA_X86_KERNELS
  if (isa_supported(Isa::avx512) && cpu_has_vnni()) return &kernels::avx512vnni::quant_table;
#endif
  return nullptr;
}

const QuantKernels* bf16_kernels() noexcept {
#if BFA_X86_KERNELS
  if (isa_supported(Isa::avx512) && cpu_has_bf16()) return &kernels::avx512bf16::quant_table;
#endif
  return nullptr;
}

QuantKernels extend_quant_kernels(const QuantKernels& base, const QuantKernels& ext) noexcept {
  QuantKernels k = base;
  if (ext.quantize_rows != nullptr) k.quantize_rows = ext.quantize_rows;
  if (ext.gemm_int8 != nullptr) {
    k.gemm_int8 = ext.gemm_int8;
    k.int8_panel = ext.int8_panel;
    k.int8_kernel = ext.int8_kernel;
  }
  if (ext.gemm_bf16 != nullptr) {
    k.to_bf16 = ext.to_bf16;
    k.gemm_bf16 = ext.gemm_bf16;
    k.bf16_kernel = ext.bf16_kernel;
  }
  return k;
}

const QuantKernels& quant_kernels() {
  if (const QuantKernels* q = used_quant_kernels()) return *q;  // a test's tables
  const Isa isa = kernels().isa;
#if BFA_X86_KERNELS
  if (isa == Isa::avx512) {
    static const QuantKernels t = avx512_table();
    return t;
  }
#endif
#if BFA_AARCH64_KERNELS
  if (isa == Isa::neon) {
    static const QuantKernels t = neon_table();
    return t;
  }
#endif
  return plain_quant_kernels(isa);
}

const QuantKernels& plain_quant_kernels(Isa isa) noexcept {
  switch (isa) {
#if BFA_X86_KERNELS
    case Isa::avx512: {
      static const QuantKernels t =
          named(kernels::avx512::quant_table, "vpmaddubsw (AVX2), 3 rows x 16 channels");
      return t;
    }
    case Isa::avx2: {
      static const QuantKernels t =
          named(kernels::avx2::quant_table, "vpmaddubsw (AVX2), 3 rows x 16 channels");
      return t;
    }
#endif
#if BFA_AARCH64_KERNELS
    case Isa::neon: {
      static const QuantKernels t =
          named(kernels::neon::quant_table, "smull/smlal/sadalp (NEON), 2 rows x 16 channels");
      return t;
    }
#endif
    default: {
      static const QuantKernels t = named(kernels::baseline::quant_table, "plain integer code");
      return t;
    }
  }
}

namespace {
KIndex round_up(KIndex x, KIndex m) noexcept {
  return (x + m - 1) / m * m;
}
}  // namespace

KIndex packed_int8_bytes(KIndex out, KIndex in) noexcept {
  return round_up(out, 16) * round_up(in, kInt8DepthStep);
}

PackedInt8 pack_int8(const float* w, KIndex out, KIndex in, std::int8_t* weights,
                     std::int32_t* comp, float* scale, KIndex panel) noexcept {
  const KIndex po = round_up(out, 16), pi = round_up(in, kInt8DepthStep), k4s = pi / 4;
  const float levels = float(kInt8WeightLevels);
  for (KIndex n = 0; n < po; ++n) {
    const float* row = w + n * in;
    float m = 0.0f;
    if (n < out)
      for (KIndex k = 0; k < in; ++k) {
        const float a = row[k] < 0.0f ? -row[k] : row[k];
        m = a > m ? a : m;
      }
    const float inv = m > 0.0f ? levels / m : 0.0f;
    scale[n] = m > 0.0f ? m / levels : 0.0f;
    std::int32_t sum = 0;
    for (KIndex k = 0; k < pi; ++k) {
      int q = 0;
      if (n < out && k < in) {
        float t = row[k] * inv;
        t = t > -levels ? t : -levels;
        t = t < levels ? t : levels;
        q = int(__builtin_rintf(t));
      }
      sum += q;
      weights[((n / panel * k4s + k / 4) * panel + n % panel) * 4 + k % 4] = std::int8_t(q);
    }
    comp[n] = kInt8ActOffset * sum;
  }
  return PackedInt8{weights, comp, scale, out, in, po, pi, panel};
}

KIndex packed_bf16_elems(KIndex out, KIndex in) noexcept {
  return round_up(out, 16) * round_up(in, kBf16DepthStep);
}

PackedBf16 pack_bf16(const float* w, KIndex out, KIndex in, std::uint16_t* weights) noexcept {
  const KIndex po = round_up(out, 16), pi = round_up(in, kBf16DepthStep), k2s = pi / 2;
  for (KIndex n = 0; n < po; ++n)
    for (KIndex k = 0; k < pi; ++k) {
      std::uint16_t b = 0;
      if (n < out && k < in) {
        unsigned u;
        __builtin_memcpy(&u, w + n * in + k, 4);
        // round_bf16's rounding (to nearest even; NaN quiet and NaN), kept as its top half.
        b = (u & 0x7fffffffu) > 0x7f800000u ? std::uint16_t((u | 0x00400000u) >> 16)
                                            : std::uint16_t((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
      }
      weights[((n / 16 * k2s + k / 2) * 16 + n % 16) * 2 + k % 2] = b;
    }
  return PackedBf16{weights, out, in, po, pi};
}

}  // namespace detail
}  // namespace bfa
