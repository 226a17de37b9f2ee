// The reduced-precision head kernels for the baseline set: plain C++ for any architecture;
// flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA baseline
#define BFA_KERNEL_ENUM ::bfa::Isa::baseline
#include "qgemm_impl.inc"
