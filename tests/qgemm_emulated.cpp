// The AVX-512 VNNI and BF16 head kernels (src/kernels/qgemm_avx512x.inc) built for
// emulation through SIMDe, so that tests/precision_test.cpp checks them on CPUs without
// those instructions: bfa::kernels::avx512x_emulated::quant_table, both extensions in one
// table. Compiled with AVX2 (SIMDe emulates the 512-bit instructions with it) and
// -ffp-contract=off, as the kernel objects are.
#define BFA_KERNEL_ISA avx512x_emulated
#define BFA_QGEMM_VNNI 1
#define BFA_QGEMM_BF16 1
#define BFA_QGEMM_SIMDE 1
#include "../src/kernels/qgemm_avx512x.inc"
