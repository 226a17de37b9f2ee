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
/// AVX-512 VNNI and AVX-512 BF16 (src/kernels/qgemm_avx512x.inc): where the CPU has them,
/// the AVX-512 set's table gains a `vpdpbusd` int8 kernel (the same sums, exact in int32,
/// so the same bits; its weights are packed in panels of 16 channels instead of 8) and a
/// `vdpbf16ps` bf16 kernel (`gemm_bf16`: bf16 operands in memory, fp32 accumulation in
/// another order than the emulation's fp32 GEMM, and bf16 denormals read as zero; see
/// precision.hpp). A layer keeps the table it was configured with (LayerGemm).
///
/// AArch64 (src/kernels/qgemm_impl.inc, qgemm_kernels_neondot.cpp): the NEON set's int8
/// product multiplies with widening instructions (`smull`, `smlal`, then `sadalp`; two
/// products per int16 lane, so nothing saturates); where the CPU has the dot-product
/// extension (Linux: getauxval(AT_HWCAP) & HWCAP_ASIMDDP) its table gains an `sdot`
/// kernel (four u·w products into one exact int32 lane; u ≤ 127 is a valid signed byte),
/// packed in panels of 16 channels. Both give every set's bits. bf16 runs emulated there.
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
  /// [padded_out / panel][padded_in / 4][panel][4], 32-byte aligned
  const std::int8_t* weights;
  const std::int32_t* comp;      ///< [padded_out] kInt8ActOffset·Σ_k w[n, k]
  const float* scale;            ///< [padded_out] per-channel weight scale (0 for a zero row)
  KIndex out, in;                ///< the layer's shape
  KIndex padded_out, padded_in;  ///< out rounded up to 16, in to kInt8DepthStep
  KIndex panel = 8;              ///< channels per panel: QuantKernels::int8_panel of its kernel
};

inline constexpr KIndex kBf16DepthStep = 2;  ///< bf16: the depth is padded to pairs

/// Weights of one layer in the `vdpbf16ps` kernel's layout (caller-owned buffer).
struct PackedBf16 {
  /// [padded_out / 16][padded_in / 2][16][2] bf16 bits (round to nearest even), 64-byte
  /// aligned; the padding is zero
  const std::uint16_t* weights;
  KIndex out, in;                ///< the layer's shape
  KIndex padded_out, padded_in;  ///< out rounded up to 16, in to kBf16DepthStep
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
  /// Channels per panel of the packed weights gemm_int8 reads (pack_int8).
  KIndex int8_panel = 8;
  /// dst[r·padded_cols + c] = the bf16 bits of src[r·stride + c] (as round_bf16), zeros in
  /// columns cols..padded_cols. Null where gemm_bf16 is.
  void (*to_bf16)(const float* src, KIndex stride, KIndex rows, KIndex cols, KIndex padded_cols,
                  std::uint16_t* dst) = nullptr;
  /// y[m, n] += Σ_k a[m, k]·w[n, k] for m < rows, n < w.out, from bf16 operands (a: rows x
  /// w.padded_in, from to_bf16), accumulated in fp32. Null: this set has no bf16
  /// instructions, and bf16 runs emulated (round_bf16, then the fp32 GEMM).
  void (*gemm_bf16)(const std::uint16_t* a, KIndex rows, const PackedBf16& w, float* y,
                    KIndex y_stride) = nullptr;
  /// What gemm_int8 and the bf16 product run, in words (bfa_bench's context line).
  const char* int8_kernel = nullptr;
  const char* bf16_kernel = nullptr;
};

/// The set chosen with detail::kernels(): on the AVX-512 set, with the VNNI int8 and the
/// BF16 kernels where the CPU has those instructions, on the NEON set with the `sdot`
/// int8 kernel where it has the dot-product extension, unless the environment variable
/// `BFA_HEAD_KERNELS=plain` (read once) keeps the set's own; or a test's table
/// (src/kernels/kernel_override.hpp).
const QuantKernels& quant_kernels();

/// A set's own table, without the VNNI / BF16 extensions (tests compare with it). The
/// caller checks that the CPU runs `isa` (isa_supported).
const QuantKernels& plain_quant_kernels(Isa isa) noexcept;

/// The extension tables of the AVX-512 VNNI int8 kernel and of the AVX-512 BF16 kernels
/// (only their own entries set), or nullptr where this build or CPU lacks the instructions.
const QuantKernels* vnni_int8_kernels() noexcept;
const QuantKernels* bf16_kernels() noexcept;

/// The extension table of the AArch64 `sdot` int8 kernel (over the NEON set's), or
/// nullptr where this build or CPU lacks the dot-product extension.
const QuantKernels* dotprod_int8_kernels() noexcept;

/// `base` with the entries `ext` sets (non-null: gemm_int8 with its int8_panel and
/// int8_kernel, quantize_rows, to_bf16 with gemm_bf16 and bf16_kernel) in their place.
QuantKernels extend_quant_kernels(const QuantKernels& base, const QuantKernels& ext) noexcept;

/// Bytes of the packed weights of a layer [out, in].
KIndex packed_int8_bytes(KIndex out, KIndex in) noexcept;

/// Quantises w [out, in] (row stride in) per output channel into `weights`
/// (packed_int8_bytes(out, in) bytes, 32-byte aligned, in panels of `panel` = 8 or 16
/// channels: the int8_panel of the kernel that will read them), `comp` and `scale`
/// (padded_out entries each), and returns the description.
PackedInt8 pack_int8(const float* w, KIndex out, KIndex in, std::int8_t* weights,
                     std::int32_t* comp, float* scale,
                     KIndex panel = quant_kernels().int8_panel) noexcept;

/// Elements (uint16) of the packed bf16 weights of a layer [out, in].
KIndex packed_bf16_elems(KIndex out, KIndex in) noexcept;

/// Rounds w [out, in] (row stride in) to bf16 into `weights` (packed_bf16_elems(out, in)
/// elements, 64-byte aligned) and returns the description.
PackedBf16 pack_bf16(const float* w, KIndex out, KIndex in, std::uint16_t* weights) noexcept;

}  // namespace bfa::detail
