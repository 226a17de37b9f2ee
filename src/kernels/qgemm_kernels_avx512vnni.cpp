// The int8 head GEMM with AVX-512 VNNI (`vpdpbusd`), an extension of the AVX-512 set's
// table chosen where the CPU has VNNI; flags in CMakeLists.txt (only this file gets
// -mavx512vnni).
#define BFA_KERNEL_ISA avx512vnni
#include "qgemm_avx512x.inc"
