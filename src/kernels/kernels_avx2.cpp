// The kernels for AVX2 + FMA; flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA avx2
#define BFA_KERNEL_BYTES 32
#define BFA_KERNEL_REGS 16
#define BFA_KERNEL_ENUM ::bfa::Isa::avx2
#include "kernels_impl.inc"
