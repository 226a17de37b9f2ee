// The int8 head GEMM with the AArch64 dot-product extension (`sdot`, Armv8.2-A
// FEAT_DotProd), an extension of the NEON set's table chosen where the CPU has it
// (getauxval(AT_HWCAP) & HWCAP_ASIMDDP, qgemm_dispatch.cpp); flags in CMakeLists.txt (only
// this file gets -march=armv8.2-a+dotprod). The isolation rules of kernels_impl.inc hold
// here too (no standard-library templates, everything in bfa::kernels::neondot).
//
// `sdot` multiplies four signed bytes by four and adds the four products into one int32
// lane, exactly. The activations u = q_a + kInt8ActOffset lie in [1, 127], valid signed
// bytes, so the signed form takes them as they are (`udot` would need unsigned weights,
// and the mixed-sign `usdot` needs the later I8MM extension). The int32 sums are therefore
// those of every other set, and the epilogue is the same three rounded operations in the
// same order: the same bits.
//
// Block: 4 rows x 16 channels (one panel of 16), two depth steps of 4 a time: 16
// accumulators, 8 weight vectors and 4 activation halves of the 32 vector registers; each
// weight vector serves 4 rows. (Not timed: chosen for the register count only.)
#define BFA_KERNEL_NEON 1
#include "bfa/detail/quant.hpp"
#include "kernel_isa.hpp"

#if !BFA_KERNEL_NEON_DOTPROD
#error "qgemm_kernels_neondot.cpp: compile with -march=armv8.2-a+dotprod"
#endif

namespace bfa::kernels::neondot {
namespace {

using detail::KIndex;
using detail::PackedInt8;

constexpr KIndex kPanel = 16;  // channels per panel of the packed weights
constexpr int kMr = 4;
constexpr KIndex kMb = 64;

// y[n0 + j] += (float(sums[j] − comp) · scale) · a_scale for the columns below w.out.
inline void dequantize16(const std::int32_t* sums, const PackedInt8& w, KIndex n0, float a_scale,
                         float* y) {
  if (n0 + 16 <= w.out) {
    const float32x4_t as = vdupq_n_f32(a_scale);
    for (int q = 0; q < 16; q += 4) {
      const float32x4_t r =
          vmulq_f32(vcvtq_f32_s32(vsubq_s32(vld1q_s32(sums + q), vld1q_s32(w.comp + n0 + q))),
                    vld1q_f32(w.scale + n0 + q));
      vst1q_f32(y + n0 + q, vaddq_f32(vld1q_f32(y + n0 + q), vmulq_f32(r, as)));
    }
    return;
  }
  for (KIndex j = 0; j < 16 && n0 + j < w.out; ++j) {
    const float r = float(sums[j] - w.comp[n0 + j]) * w.scale[n0 + j];
    y[n0 + j] = y[n0 + j] + r * a_scale;
  }
}

// MR rows x the 16 channels of one panel ([k4s][16][4] bytes) over the whole depth.
template <int MR>
void micro(const std::uint8_t* a, KIndex lda, const std::int8_t* panel, KIndex k4s,
           const float* a_scale, const PackedInt8& w, KIndex n0, float* y, KIndex y_stride) {
  int32x4_t acc[MR][4];  // acc[i][q]: channels 4q..4q + 3 of row i
  for (int i = 0; i < MR; ++i)
    for (int q = 0; q < 4; ++q) acc[i][q] = vdupq_n_s32(0);
  for (KIndex k = 0; k < k4s; k += 2) {  // k4s is even: the depth is padded to 8
    const std::int8_t* p = panel + k * 64;
    int8x16_t wa[4], wb[4];  // steps k and k + 1
    for (int q = 0; q < 4; ++q) {
      wa[q] = vld1q_s8(p + 16 * q);
      wb[q] = vld1q_s8(p + 64 + 16 * q);
    }
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      // Bytes 0-3: step k's activations, 4-7: step k + 1's.
      const int8x8_t x = vreinterpret_s8_u8(vld1_u8(a + i * lda + k * 4));
#pragma GCC unroll 4
      for (int q = 0; q < 4; ++q) {
        acc[i][q] = vdotq_lane_s32(acc[i][q], wa[q], x, 0);
        acc[i][q] = vdotq_lane_s32(acc[i][q], wb[q], x, 1);
      }
    }
  }
  for (int i = 0; i < MR; ++i) {
    std::int32_t sums[16];
    for (int q = 0; q < 4; ++q) vst1q_s32(sums + 4 * q, acc[i][q]);
    dequantize16(sums, w, n0, a_scale[i], y + i * y_stride);
  }
}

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
    for (KIndex n0 = 0; n0 < w.padded_out; n0 += kPanel) {
      const std::int8_t* panel = w.weights + (n0 / kPanel) * k4s * kPanel * 4;
      for (KIndex m = m0; m < m1; m += kMr) {
        const int r = int(m1 - m < kMr ? m1 - m : kMr);
        micro_rows<kMr>(a + m * lda, lda, r, panel, k4s, a_scale + m, w, n0, y + m * y_stride,
                        y_stride);
      }
    }
  }
}

}  // namespace

extern const detail::QuantKernels quant_table;
const detail::QuantKernels quant_table = {::bfa::Isa::neon,
                                          nullptr,  // quantize_rows: the NEON set's own
                                          &gemm_int8,
                                          nullptr,  // round_bf16
                                          kPanel,   // int8_panel
                                          nullptr,  // to_bf16: no bf16 instructions here
                                          nullptr,  // gemm_bf16
                                          "sdot (AArch64 dot product), 4 rows x 16 channels",
                                          nullptr};

}  // namespace bfa::kernels::neondot
