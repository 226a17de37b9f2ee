// The AVX-512 VNNI int8 and BF16 head kernels (src/kernels/qgemm_avx512x.inc) emulated as
// kernels_avx512emu.cpp, both in one extension table (FEATURES AVX512_VNNI AVX512_BF16):
// bfa::kernels::avx512xemu::quant_table. tests/isa_environment.hpp lays it
// over the emulated AVX-512 set's table (the avx512xemu set).
#define BFA_KERNEL_ISA avx512xemu
#include "qgemm_avx512x.inc"

#if !BFA_KERNEL_AVX512_VNNI || !BFA_KERNEL_AVX512_BF16
#error "both extensions must compile here (src/kernels/kernel_isa.hpp)"
#endif
