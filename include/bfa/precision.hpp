#pragma once
/// @file precision.hpp
/// `HeadPrecision`: the arithmetic of the heads' GEMMs (opt-in reduced precision).
///
/// fp32 is the default and the reference. bf16 rounds both operands of every head GEMM to
/// bfloat16 and accumulates in fp32; int8 quantises the weights per output channel (at
/// configuration) and the activations per row (at each call) and accumulates exactly in
/// int32 (detail/quant.hpp has the formulas). Both apply to the GEMM layers; the one-output
/// last layer of the intra head (a dot product fused with the activation), the
/// activations, the sigmoid and the selection stay in the heads' Scalar. What each costs in
/// kept tokens is in docs/performance.md; a Pruner re-scores the few tokens nearest its
/// cut with the fp32 intra head by default (PrunerOptions::rescore_fraction).
///
/// **Fallback (the option asks for speed).** A reduced precision runs only where this
/// CPU's kernel set runs it faster than fp32; elsewhere the heads run in fp32, unless
/// `PrunerOptions::force_head_precision` asks for the reduced arithmetic anyway (to
/// measure its answers). `running_head_precision` says which runs; Pruner::head_precision()
/// says what a Pruner runs. Today:
/// - int8 runs on the AVX2 and AVX-512 sets (`vpmaddubsw` kernels, 1.8-2.0x fp32 here;
///   on CPUs with AVX-512 VNNI the AVX-512 set runs a `vpdpbusd` kernel instead, with the
///   same bits) and falls back on the baseline set (plain integer code, 0.07x fp32); on
///   AArch64 it runs on the NEON set where the CPU has the dot-product extension (an
///   `sdot` kernel) and falls back on NEON without it (widening multiplies) and on the
///   baseline set (not timed on ARM hardware: docs/performance.md);
/// - bf16 runs on the AVX-512 set of CPUs with AVX-512 BF16 (a `vdpbf16ps` kernel: bf16
///   operands, fp32 accumulation) and falls back everywhere else: there the emulation
///   (operands rounded to bf16, then the fp32 GEMM) is slower than fp32 (0.93x). Forced
///   on a set without the kernel, it runs the emulation.
/// So the answers of bf16 and int8 depend on the CPU: bf16's are fp32's wherever it falls
/// back, int8's are fp32's where it falls back. int8's are the same on every set where it
/// runs, forced or not (exact int32 sums). bf16's differ between the `vdpbf16ps` kernel and the
/// emulation, both from the same bf16-rounded operands: the kernel adds the products in
/// another order (depth pairs, each output's sum in one fp32 lane), and `vdpbf16ps` reads
/// bf16 denormals (|x| < 2⁻¹²⁶) as zero and flushes denormal results. Each stays within
/// (depth + 2)·2⁻²⁴·Σ|terms| of the exact sum of the rounded operands, plus the flushed
/// denormals' share (tests/precision_test.cpp). docs/performance.md has the measurements.

#include <string_view>

#include "bfa/error.hpp"

namespace bfa {

enum class HeadPrecision {
  fp32,  ///< the heads' Scalar throughout (default)
  bf16,  ///< bfloat16 operands, fp32 accumulation
  int8,  ///< int8 weights (per channel) and activations (per row), int32 accumulation
};

inline const char* to_string(HeadPrecision p) noexcept {
  switch (p) {
    case HeadPrecision::fp32:
      return "fp32";
    case HeadPrecision::bf16:
      return "bf16";
    case HeadPrecision::int8:
      return "int8";
  }
  return "?";
}

/// Parses "fp32", "bf16" and "int8".
/// @throws InvalidArgument naming the value and the accepted ones.
inline HeadPrecision parse_head_precision(std::string_view name) {
  if (name == "fp32") return HeadPrecision::fp32;
  if (name == "bf16") return HeadPrecision::bf16;
  if (name == "int8") return HeadPrecision::int8;
  detail::fail<InvalidArgument>(
      detail::concat("head precision '", name, "' is unknown (fp32, bf16, int8 are)"));
}

/// The arithmetic the heads run for `requested` on this CPU, with the kernel set active
/// now (detail/dispatch.hpp, `BFA_ISA`): `requested` when it is fp32, when `force` is
/// true, or when the set runs it faster than fp32; fp32 otherwise (see above).
HeadPrecision running_head_precision(HeadPrecision requested, bool force = false);

}  // namespace bfa
