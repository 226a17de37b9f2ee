// The AVX-512 kernels (src/kernels/kernels_avx512.cpp's macros) with their _mm512 code
// emulated on AVX2 + FMA, for the tests (cmake/BfaEmulatedKernels.cmake):
// bfa::kernels::avx512emu::table, isa = Isa::avx512.
#define BFA_KERNEL_ISA avx512emu
#define BFA_KERNEL_BYTES 64
#define BFA_KERNEL_REGS 32
#define BFA_KERNEL_ENUM ::bfa::Isa::avx512
#include "kernels_impl.inc"

#if !BFA_KERNEL_AVX512
#error "the AVX-512 branches must compile here (src/kernels/kernel_isa.hpp)"
#endif
