// The reduced-precision kernels' table (include/bfa/detail/quant.hpp), chosen with the
// other kernels' set, and the int8 weight packing done at configuration.
#include <cstdint>

#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/quant.hpp"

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

namespace detail {

const QuantKernels& quant_kernels() {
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
  return round_up(out, 16) * round_up(in, 4);
}

PackedInt8 pack_int8(const float* w, KIndex out, KIndex in, std::int8_t* weights,
                     std::int32_t* comp, float* scale) noexcept {
  const KIndex po = round_up(out, 16), pi = round_up(in, 4), k4s = pi / 4;
  for (KIndex n = 0; n < po; ++n) {
    const float* row = w + n * in;
    float m = 0.0f;
    if (n < out)
      for (KIndex k = 0; k < in; ++k) {
        const float a = row[k] < 0.0f ? -row[k] : row[k];
        m = a > m ? a : m;
      }
    const float inv = m > 0.0f ? 63.0f / m : 0.0f;
    scale[n] = m > 0.0f ? m / 63.0f : 0.0f;
    std::int32_t sum = 0;
    for (KIndex k = 0; k < pi; ++k) {
      int q = 0;
      if (n < out && k < in) {
        float t = row[k] * inv;
        t = t > -63.0f ? t : -63.0f;
        t = t < 63.0f ? t : 63.0f;
        q = int(__builtin_rintf(t));
      }
      sum += q;
      weights[((n / 8 * k4s + k / 4) * 8 + n % 8) * 4 + k % 4] = std::int8_t(q);
    }
    comp[n] = 128 * sum;
  }
  return PackedInt8{weights, comp, scale, out, in, po, pi};
}

}  // namespace detail
}  // namespace bfa
