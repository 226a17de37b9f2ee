// The bf16 head GEMM with AVX-512 BF16 (`vdpbf16ps`), an extension of the AVX-512 set's
// table chosen where the CPU has AVX-512 BF16; flags in CMakeLists.txt (only this file gets
// -mavx512bf16).
#define BFA_KERNEL_ISA avx512bf16
#include "qgemm_avx512x.inc"
