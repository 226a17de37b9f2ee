#pragma once
// Which instruction-set branches a kernel file compiles, and the intrinsics header they
// use. Each kernel file includes this first and tests these macros, never the compiler's
// __AVX512*__ macros, so that the same source compiles two ways:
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
#else
#include <emmintrin.h>
#endif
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
