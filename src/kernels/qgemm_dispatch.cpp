// The reduced-precision kernels' table (include/bfa/detail/quant.hpp), chosen with the
// other kernels' set, and the int8 weight packing done at configuration.
#include <cstdint>

#include "bfa/detail/dispatch.hpp"
#include "kernel_override.hpp"
#include "bfa/detail/quant.hpp"
#include "bfa/precision.hpp"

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
#endif
}  // namespace kernels

// Which reduced precisions the active set runs faster than fp32 (precision.hpp). The
// baseline set's int8 is plain integer code (no u8·s8 multiply-add before SSSE3), about
// 12x slower than the fp32 GEMM it would replace; no set has a bf16-instruction kernel.
HeadPrecision running_head_precision(HeadPrecision requested, bool force) {
  if (force || requested == HeadPrecision::fp32) return requested;
  if (requested == HeadPrecision::int8 && active_isa() != Isa::baseline) return requested;
  return HeadPrecision::fp32;
}

namespace detail {

const QuantKernels& quant_kernels() {
  if (const QuantKernels* q = used_quant_kernels()) return *q;  // a test's tables
  switch (kernels().isa) {
#if BFA_X86_KERNELS
    case Isa::avx512:
      return kernels::avx512::quant_table;
    case Isa::avx2:
      return kernels::avx2::quant_table;
#endif
    default:
      return kernels::baseline::quant_table;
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
                     std::int32_t* comp, float* scale) noexcept {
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
      weights[((n / 8 * k4s + k / 4) * 8 + n % 8) * 4 + k % 4] = std::int8_t(q);
    }
    comp[n] = kInt8ActOffset * sum;
  }
  return PackedInt8{weights, comp, scale, out, in, po, pi};
}

}  // namespace detail
}  // namespace bfa
