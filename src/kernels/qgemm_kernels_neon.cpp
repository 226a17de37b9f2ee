// The reduced-precision head kernels for the NEON set (its own int8 product, widening
// multiplies); no flags of its own (CMakeLists.txt, bfa_kernels).
#define BFA_KERNEL_NEON 1
#define BFA_KERNEL_ISA neon
#define BFA_KERNEL_ENUM ::bfa::Isa::neon
#include "qgemm_impl.inc"
