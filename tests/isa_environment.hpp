#pragma once
// The kernel sets a test program can run, and the environment that picks one for a whole
// run.
//
// ctest runs some executables once per forced kernel set (BFA_ISA=baseline, avx2 on x86-64,
// baseline on AArch64; see tests/CMakeLists.txt) on every machine: a set this machine
// lacks skips the whole run instead of failing at the first configuration. Programs built
// with the emulated AVX-512 set (BFA_TEST_AVX512EMU: tests/emulated/,
// cmake/BfaEmulatedKernels.cmake) run it for the whole program with
// BFA_TEST_KERNELS=avx512emu (ctest's avx512emu.* copies): the AVX-512 code, its _mm512
// operations built from AVX2 by SIMDe, on a CPU without AVX-512.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <vector>

#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/quant.hpp"
#include "kernel_override.hpp"

#if BFA_TEST_AVX512EMU
namespace bfa::kernels::avx512emu {
extern const detail::Kernels table;
extern const detail::QuantKernels quant_table;
}  // namespace bfa::kernels::avx512emu
namespace bfa::kernels::avx512xemu {  // the VNNI int8 and BF16 kernels (an extension table)
extern const detail::QuantKernels quant_table;
}  // namespace bfa::kernels::avx512xemu
#endif

namespace bfa::testing {

/// One kernel set: the library's own (kernels == nullptr: chosen with set_isa) or one
/// compiled into the test program (emulated), chosen with detail::use_kernel_tables.
struct KernelSet {
  const char* name;  ///< "baseline", "avx2", "avx512", "neon", "avx512emu"
  Isa isa;           ///< what the set's table says (the emulated AVX-512 set: avx512)
  const detail::Kernels* kernels = nullptr;
  const detail::QuantKernels* quant = nullptr;
};

#if BFA_TEST_AVX512EMU
/// The emulated AVX-512 set's head kernels with the VNNI int8 and BF16 kernels laid over
/// them, as qgemm_dispatch.cpp does on CPUs with those instructions.
inline const detail::QuantKernels* avx512xemu_quant_kernels() {
  static const detail::QuantKernels t = detail::extend_quant_kernels(
      kernels::avx512emu::quant_table, kernels::avx512xemu::quant_table);
  return &t;
}
#endif

/// The emulated sets built into this program (none without SIMDe): the AVX-512 set, and
/// the AVX-512 set of a CPU with VNNI and BF16 (avx512xemu).
inline std::vector<KernelSet> emulated_kernel_sets() {
  std::vector<KernelSet> out;
#if BFA_TEST_AVX512EMU
  out.push_back(
      {"avx512emu", Isa::avx512, &kernels::avx512emu::table, &kernels::avx512emu::quant_table});
  out.push_back(
      {"avx512xemu", Isa::avx512, &kernels::avx512emu::table, avx512xemu_quant_kernels()});
#endif
  return out;
}

/// The library's kernel sets, of every architecture.
inline constexpr Isa kAllIsas[] = {Isa::baseline, Isa::avx2, Isa::avx512, Isa::neon};

/// Every set this machine runs natively, then the emulated ones.
inline std::vector<KernelSet> kernel_sets() {
  std::vector<KernelSet> out;
  for (Isa isa : kAllIsas)
    if (isa_supported(isa)) out.push_back({to_string(isa), isa});
  for (const KernelSet& s : emulated_kernel_sets()) out.push_back(s);
  return out;
}

/// Makes `set` the active one; restores the tables active before when the scope ends.
class ForcedSet {
 public:
  explicit ForcedSet(const KernelSet& set)
      : kernels_(&detail::kernels()), quant_(detail::used_quant_kernels()) {
    if (set.kernels != nullptr)
      detail::use_kernel_tables(set.kernels, set.quant);
    else
      set_isa(set.isa);
  }
  ~ForcedSet() {
    if (quant_ != nullptr)
      detail::use_kernel_tables(kernels_, quant_);
    else
      set_isa(kernels_->isa);
  }
  ForcedSet(const ForcedSet&) = delete;
  ForcedSet& operator=(const ForcedSet&) = delete;

 private:
  const detail::Kernels* kernels_;
  const detail::QuantKernels* quant_;
};

/// BFA_TEST_KERNELS when it names an emulated set of this program, else nullptr.
inline const char* emulated_set_requested() {
  const char* env = std::getenv("BFA_TEST_KERNELS");
  return env != nullptr && *env != '\0' ? env : nullptr;
}

class IsaEnvironment : public ::testing::Environment {
 public:
  void SetUp() override {
    if (const char* want = emulated_set_requested()) {
      for (const KernelSet& s : emulated_kernel_sets())
        if (std::strcmp(want, s.name) == 0) {
          detail::use_kernel_tables(s.kernels, s.quant);
          return;
        }
      GTEST_SKIP() << "BFA_TEST_KERNELS=" << want
                   << ": this program has no such emulated set (built without SIMDe?)";
    }
    const char* env = std::getenv("BFA_ISA");
    if (env == nullptr) return;
    for (Isa isa : kAllIsas)
      if (std::strcmp(env, to_string(isa)) == 0 && !isa_supported(isa))
        GTEST_SKIP() << "BFA_ISA=" << env << ": this CPU does not run it (its best set is "
                     << to_string(detected_isa()) << ")";
  }
};

inline ::testing::Environment* const kIsaEnvironment =
    ::testing::AddGlobalTestEnvironment(new IsaEnvironment);

}  // namespace bfa::testing
