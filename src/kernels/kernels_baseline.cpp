// The baseline kernels: the portable code, without intrinsics (kernels_impl.inc), for any
// architecture; SSE2 on x86-64 and Advanced SIMD on AArch64 is what the compiler makes of
// its 16-byte vectors. 16 registers on every architecture: the float pass groups its views
// and tiles alike, so the baseline set gives the same bits everywhere. Flags in
// CMakeLists.txt (bfa_kernels).
#define BFA_KERNEL_ISA baseline
#define BFA_KERNEL_BYTES 16
#define BFA_KERNEL_REGS 16
#define BFA_KERNEL_ENUM ::bfa::Isa::baseline
#include "kernels_impl.inc"
