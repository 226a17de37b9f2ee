#pragma once
/// @file detail/quant.hpp
/// The reduced-precision head GEMMs' kernels (bf16, int8), compiled once per instruction
/// set in src/kernels/qgemm_kernels_<set>.cpp and chosen with the other kernels
/// (detail/dispatch.hpp: `BFA_ISA`, `set_isa`).
///
/// int8: y[m, n] += (float(Σ_k u[m, k]·w[n, k] − comp[n]) · w_scale[n]) · a_scale[m], with
///   u = q_a + 128 (the activations quantised per row to [−127, 127], stored as unsigned
///   bytes 1..255) and w the weights quantised per output channel to [−63, 63] at
///   configuration (7 bits: a pair of u8·s8 products, ≤ 2·255·63 = 32130, never saturates
///   AVX2's 16-bit `vpmaddubsw` sums). comp[n] = 128·Σ_k w[n, k] removes the offset. The
///   sum is exact in int32 and every float step is one rounded operation in a fixed order,
///   so every set gives the same bits.
/// bf16: round-to-nearest-even to bfloat16, kept in float (the GEMM itself is fp32 on the
///   rounded operands: a bf16 product is exact in float, so this is the arithmetic of a
///   bf16 dot product that accumulates in fp32, up to the order of the sum).
///
/// Only plain structs and function pointers cross this header (see dispatch.hpp).

#include <cstdint>

#include "bfa/detail/dispatch.hpp"

namespace bfa::detail {

/// Weights of one layer in the int8 kernel's layout (caller-owned buffers).
struct PackedInt8 {
  const std::int8_t* weights;    ///< [padded_out / 8][padded_in / 4][8][4], 32-byte aligned
  const std::int32_t* comp;      ///< [padded_out] 128·Σ_k w[n, k]
  const float* scale;            ///< [padded_out] per-channel weight scale (0 for a zero row)
  KIndex out, in;                ///< the layer's shape
  KIndex padded_out, padded_in;  ///< out rounded up to 16, in to 4
};

struct QuantKernels {
  Isa isa;
  /// Quantises rows x cols floats (row stride `stride`) per row: scale[r] = max|x|/127,
  /// dst[r·padded_cols + c] = clamp(rint(x·127/max|x|), −127, 127) + 128; columns
  /// cols..padded_cols are 128 (zero). A row of zeros gets scale 0 and all 128.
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
