#pragma once
// Test hook, not part of the API (in src/, not installed): runs bfa on kernel tables
// built outside the library (the tests' emulated AVX-512 set,
// cmake/BfaEmulatedKernels.cmake). Only dispatch.cpp and qgemm_dispatch.cpp (which
// implement it) and the tests include it; the only cost on the normal path is one atomic
// load in quant_kernels().

#include "bfa/detail/dispatch.hpp"

namespace bfa::detail {

struct QuantKernels;  // detail/quant.hpp

/// From now on kernels() returns *k and quant_kernels() *q (both, or neither: nullptr,
/// nullptr goes back to the set BFA_ISA or the CPU chose), until the next call or
/// set_isa. Like set_isa, not to be called while other threads run bfa.
void use_kernel_tables(const Kernels* k, const QuantKernels* q) noexcept;

/// The quantised kernels given to use_kernel_tables, or nullptr.
const QuantKernels* used_quant_kernels() noexcept;

}  // namespace bfa::detail
