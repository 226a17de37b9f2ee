#pragma once
/// @file detail/quant.hpp
/// The reduced-precision head GEMMs' kernels (bf16, int8), compiled once per instruction
/// set in src/kernels/qgemm_kernels_<set>.cpp and chosen with the other kernels
/// (detail/dispatch.hpp: `BFA_ISA`, `set_isa`).
///
/// int8: y[m, n] += (float(Σ_k u[m, k]·w[n, k] − comp[n]) · w_scale[n]) · a_scale[m], with
///   u = q_a + kInt8ActOffset (the activations quantised per row to [−kInt8ActLevels,
///   kInt8ActLevels], stored as unsigned bytes) and w the weights quantised per output
///   channel to [−kInt8WeightLevels, kInt8WeightLevels] at configuration.
///   comp[n] = kInt8ActOffset·Σ_k w[n, k] removes the offset. The sum is exact in int32
///   (kInt8MaxDepth bounds the depth) and every float step is one rounded operation in a
///   fixed order, so every set gives the same bits.
///
///   Why these ranges (the AVX2 kernel's proof of exactness): `vpmaddubsw` multiplies
///   u8 by s8 and adds adjacent pairs into a saturating int16, and the kernel adds two
///   such results (depths k..k+3 and k+4..k+7) with a wrapping `vpaddw` before
///   `vpmaddwd` widens them to int32. Each int16 lane is then a sum of 4 products with
///   0 ≤ u ≤ kInt8ActLevels + kInt8ActOffset = 127 and |w| ≤ 64, so |lane| ≤ 4·127·64 =
///   32512 < 32767: neither instruction saturates or wraps (static_assert below;
///   tests/precision_test.cpp drives every lane to this bound). Two products per int16
///   instead of four would allow 8-bit activations (the previous kernel), but cost one
///   `vpmaddwd` per `vpmaddubsw` instead of one per two: the GEMM at 1.9x OpenBLAS's
///   fp32 instead of 2.4x (docs/performance.md also has the accuracy of each).
/// bf16: round-to-nearest-even to bfloat16, kept in float (the GEMM itself is fp32 on the
///   rounded operands: a bf16 product is exact in float, so this is the arithmetic of a
///   bf16 dot product that accumulates in fp32, up to the order of the sum).
///
/// Only plain structs and function pointers cross this header (see dispatch.hpp).

#include <cstdint>

#include "bfa/detail/dispatch.hpp"

namespace bfa::detail {

inline constexpr int kInt8ActLevels = 63;     ///< activations: q_a ∈ [−63, 63] per row
inline constexpr int kInt8ActOffset = 64;     ///< stored as u = q_a + 64 ∈ [1, 127]
inline constexpr int kInt8WeightLevels = 64;  ///< weights: q_w ∈ [−64, 64] per channel
inline constexpr KIndex kInt8DepthStep = 8;   ///< the depth is padded to a multiple of this
static_assert(4 * (kInt8ActLevels + kInt8ActOffset) * kInt8WeightLevels <= 32767,
              "four u8·s8 products must fit an int16 lane (see above)");
static_assert(kInt8ActOffset >= kInt8ActLevels && kInt8ActLevels + kInt8ActOffset <= 255,
              "u = q_a + offset must be an unsigned byte");
/// The deepest int8 layer whose sums fit int32: depth·127·64 ≤ 2³¹ − 1.
inline constexpr KIndex kInt8MaxDepth =
    KIndex(2147483647) / ((kInt8ActLevels + kInt8ActOffset) * kInt8WeightLevels);

/// Weights of one layer in the int8 kernel's layout (caller-owned buffers).
struct PackedInt8 {
  const std::int8_t* weights;    ///< [padded_out / 8][padded_in / 4][8][4], 32-byte aligned
  const std::int32_t* comp;      ///< [padded_out] kInt8ActOffset·Σ_k w[n, k]
  const float* scale;            ///< [padded_out] per-channel weight scale (0 for a zero row)
  KIndex out, in;                ///< the layer's shape
  KIndex padded_out, padded_in;  ///< out rounded up to 16, in to kInt8DepthStep
};

struct QuantKernels {
  Isa isa;
  /// Quantises rows x cols floats (row stride `stride`) per row, L = kInt8ActLevels:
  /// scale[r] = max|x|/L, dst[r·padded_cols + c] = clamp(rint(x·(L/max|x|)), −L, L) +
  /// kInt8ActOffset; columns cols..padded_cols hold the offset (zero). A row of zeros
  /// gets scale 0 and the offset throughout; NaN is ignored by the max and quantises to −L.
  void (*quantize_rows)(const float* x, KIndex stride, KIndex rows, KIndex cols, KIndex padded_cols,
                        std::uint8_t* dst, float* scale);
  /// y[m, n] += the int8 product above, for m < rows, n < w.out.
  void (*gemm_int8)(const std::uint8_t* a, KIndex rows, const float* a_scale, const PackedInt8& w,
                    float* y, KIndex y_stride);
  /// dst[r, c] = bf16(src[r, c]) (round to nearest even; NaN stays NaN), as float.
  void (*round_bf16)(const float* src, KIndex src_stride, KIndex rows, KIndex cols, float* dst,
                     KIndex dst_stride);
};

/// The set chosen with detail::kernels().
const QuantKernels& quant_kernels();

/// Bytes of the packed weights of a layer [out, in].
KIndex packed_int8_bytes(KIndex out, KIndex in) noexcept;

/// Quantises w [out, in] (row stride in) per output channel into `weights`
/// (packed_int8_bytes(out, in) bytes, 32-byte aligned), `comp` and `scale` (padded_out
/// entries each), and returns the description.
PackedInt8 pack_int8(const float* w, KIndex out, KIndex in, std::int8_t* weights,
                     std::int32_t* comp, float* scale) noexcept;

}  // namespace bfa::detail
