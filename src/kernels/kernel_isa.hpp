#pragma once
// Which instruction-set branches a kernel file compiles, and the intrinsics header they
// use (none for the baseline set, which is plain C++ with GCC vector extensions and
// builds for any architecture). Each kernel file includes this first and tests these
// macros, never the compiler's __AVX512*__ macros, so that the same source compiles two
// ways:
//
// - natively: a macro is 1 when the file's flags enable that set (kernels_avx512.cpp:
//   -mavx512f -mavx512dq -mavx512bw -mavx512vl);
// - emulated (tests only, never in the library): BFA_EMULATE_AVX512 (F/DQ/BW/VL),
//   BFA_EMULATE_AVX512_VNNI and BFA_EMULATE_AVX512_BF16 turn the branches on in a file
//   compiled with -mavx2 -mfma, and the _mm512 intrinsics and mask types come from SIMDe
//   (header-only; its native aliases keep the _mm512 names). The AVX2 and FMA intrinsics
//   stay the compiler's own, and SIMDe builds each _mm512 operation from them (two
//   256-bit halves where it can: _mm512_fmadd_ps stays fused). The CMake function
//   bfa_add_emulated_kernels (cmake/BfaEmulatedKernels.cmake) builds such a file.
//
// Emulation runs the AVX-512 branches' logic (lanes, masks, compresses, tile shapes) on a
// CPU without AVX-512, for their bits and indices; it says nothing about their speed.

#if defined(BFA_EMULATE_AVX512) || defined(BFA_EMULATE_AVX512_VNNI) || \
    defined(BFA_EMULATE_AVX512_BF16)
#if defined(__AVX512F__)
#error "BFA_EMULATE_AVX512*: compile with -mavx2 -mfma, not with AVX-512 flags"
#endif
#if !defined(__AVX2__) || !defined(__FMA__)
#error "BFA_EMULATE_AVX512*: needs -mavx2 -mfma (SIMDe builds the 512-bit operations on them)"
#endif
#define BFA_KERNEL_EMULATED 1
#define SIMDE_ENABLE_NATIVE_ALIASES
#include <simde/x86/avx512.h>

#include "kernel_isa_emulated.hpp"  // what SIMDe lacks, and the bf16 bits of the SDM
#else
#define BFA_KERNEL_EMULATED 0
#if defined(__AVX2__) || defined(__AVX512F__) || defined(__FMA__)
#include <immintrin.h>
#endif
#endif

// AArch64 Advanced SIMD (NEON): the NEON set's files (kernels_neon.cpp,
// qgemm_kernels_neon*.cpp) define BFA_KERNEL_NEON 1 before including this header. NEON is
// part of every AArch64 CPU, so the compiler's __ARM_NEON is defined in the baseline
// file too; the baseline set stays free of intrinsics by never testing it.
#if !defined(BFA_KERNEL_NEON)
#define BFA_KERNEL_NEON 0
#endif
#if BFA_KERNEL_NEON
#if !defined(__aarch64__) || !defined(__ARM_NEON)
#error "BFA_KERNEL_NEON: an AArch64 target with Advanced SIMD"
#endif
#include <arm_neon.h>
#endif
// The dot-product extension (sdot/udot, Armv8.2-A FEAT_DotProd) on top of it: only the
// file compiled with -march=armv8.2-a+dotprod (qgemm_kernels_neondot.cpp).
#if BFA_KERNEL_NEON && defined(__ARM_FEATURE_DOTPROD)
#define BFA_KERNEL_NEON_DOTPROD 1
#else
#define BFA_KERNEL_NEON_DOTPROD 0
#endif

// AVX-512 F/DQ/BW/VL: the kernels' AVX-512 set.
#if defined(BFA_EMULATE_AVX512) || (defined(__AVX512F__) && defined(__AVX512DQ__) && \
                                    defined(__AVX512BW__) && defined(__AVX512VL__))
#define BFA_KERNEL_AVX512 1
#else
#define BFA_KERNEL_AVX512 0
#endif
// AVX-512 VNNI (vpdpbusd) on top of it.
#if BFA_KERNEL_AVX512 && (defined(BFA_EMULATE_AVX512_VNNI) || defined(__AVX512VNNI__))
#define BFA_KERNEL_AVX512_VNNI 1
#else
#define BFA_KERNEL_AVX512_VNNI 0
#endif
// AVX-512 BF16 (vdpbf16ps) on top of it.
#if BFA_KERNEL_AVX512 && (defined(BFA_EMULATE_AVX512_BF16) || defined(__AVX512BF16__))
#define BFA_KERNEL_AVX512_BF16 1
#else
#define BFA_KERNEL_AVX512_BF16 0
#endif
