// The kernels for baseline x86-64 (SSE2); flags in CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA baseline
#define BFA_KERNEL_BYTES 16
#define BFA_KERNEL_REGS 16
#define BFA_KERNEL_ENUM ::bfa::Isa::baseline
#include "kernels_impl.inc"
