// The AVX-512 set's reduced-precision head kernels (src/kernels/qgemm_kernels_avx512.cpp's
// macros), emulated as kernels_avx512emu.cpp: bfa::kernels::avx512emu::quant_table.
#define BFA_KERNEL_ISA avx512emu
#define BFA_KERNEL_ENUM ::bfa::Isa::avx512
#include "qgemm_impl.inc"
