// The kernels for AVX-512; flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA avx512
#define BFA_KERNEL_BYTES 64
#define BFA_KERNEL_REGS 32
#define BFA_KERNEL_ENUM ::bfa::Isa::avx512
#include "kernels_impl.inc"

#if !BFA_KERNEL_AVX512
#error "the AVX-512 branches must compile here (src/kernels/kernel_isa.hpp)"
#endif
