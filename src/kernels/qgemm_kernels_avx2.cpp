// The reduced-precision head kernels for AVX2 + FMA; flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA avx2
#define BFA_KERNEL_ENUM ::bfa::Isa::avx2
#include "qgemm_impl.inc"
