#pragma once
/// @file precision.hpp
/// `HeadPrecision`: the arithmetic of the heads' GEMMs (opt-in reduced precision).
///
/// fp32 is the default and the reference. bf16 rounds both operands of every head GEMM to
/// bfloat16 and accumulates in fp32; int8 quantises the weights per output channel (at
/// configuration) and the activations per row (at each call) and accumulates exactly in
/// int32 (detail/quant.hpp has the formulas). Both apply to the GEMM layers; the one-output
/// last layer of the intra head (a dot product fused with the activation), the
/// activations, the sigmoid and the selection stay in the heads' Scalar. Answers are the
/// same on every kernel set; what each costs in kept tokens is in docs/performance.md.
///
/// On a CPU with AVX2 (this one) int8 runs `vpmaddubsw`/`vpmaddwd` kernels; bf16 has no
/// instruction to gain from without AVX-512 BF16 and runs the fp32 GEMM on the rounded
/// operands (the accuracy of bf16 at the speed of fp32, plus the rounding pass).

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

}  // namespace bfa
