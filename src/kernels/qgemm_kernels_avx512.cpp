// The reduced-precision head kernels for the AVX-512 set (its AVX2 code); flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA avx512
#define BFA_KERNEL_ENUM ::bfa::Isa::avx512
#include "qgemm_impl.inc"
