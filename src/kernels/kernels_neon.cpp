// The kernels for AArch64 Advanced SIMD (NEON, on every AArch64 CPU): the portable code's
// 16-byte vectors with the 32 registers of the architecture, the float pass fused, and the
// passes that pack indices with NEON; no flags of its own (CMakeLists.txt, bfa_kernels).
#define BFA_KERNEL_NEON 1
#define BFA_KERNEL_ISA neon
#define BFA_KERNEL_BYTES 16
#define BFA_KERNEL_REGS 32
#define BFA_KERNEL_ENUM ::bfa::Isa::neon
#include "kernels_impl.inc"
