// The choice of the kernel set (include/bfa/detail/dispatch.hpp): once, from the CPU or
// BFA_ISA, at the first call. Compiled with the library's own flags.
#include "bfa/detail/dispatch.hpp"
#include "kernel_override.hpp"

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <string>

#include "bfa/error.hpp"

#if BFA_AARCH64_KERNELS && defined(__linux__)
#include <sys/auxv.h>  // getauxval(AT_HWCAP)
#endif

namespace bfa {
namespace kernels {
namespace baseline {
extern const detail::Kernels table;
}
#if BFA_X86_KERNELS
namespace avx2 {
extern const detail::Kernels table;
}
namespace avx512 {
extern const detail::Kernels table;
}
#endif
#if BFA_AARCH64_KERNELS
namespace neon {
extern const detail::Kernels table;
}
#endif
}  // namespace kernels

namespace {

const detail::Kernels* table_of(Isa isa) noexcept {
  switch (isa) {
#if BFA_X86_KERNELS
    case Isa::avx512:
      return &kernels::avx512::table;
    case Isa::avx2:
      return &kernels::avx2::table;
#endif
#if BFA_AARCH64_KERNELS
    case Isa::neon:
      return &kernels::neon::table;
#endif
    default:
      return &kernels::baseline::table;
  }
}

Isa parse_isa(const char* name) {
  if (std::strcmp(name, "baseline") == 0) return Isa::baseline;
  if (std::strcmp(name, "avx2") == 0) return Isa::avx2;
  if (std::strcmp(name, "avx512") == 0) return Isa::avx512;
  if (std::strcmp(name, "neon") == 0) return Isa::neon;
  detail::fail<InvalidArgument>(
      detail::concat("BFA_ISA='", name, "' is unknown (baseline, avx2, avx512, neon are)"));
}

// The sets this CPU runs, in words (for the refusals).
const char* supported_sets() noexcept {
  switch (detected_isa()) {
    case Isa::avx512:
      return "baseline, avx2, avx512";
    case Isa::avx2:
      return "baseline, avx2";
    case Isa::neon:
      return "baseline, neon";
    default:
      return "baseline";
  }
}

std::atomic<const detail::Kernels*> g_forced{nullptr};
std::atomic<const detail::QuantKernels*> g_forced_quant{nullptr};  // use_kernel_tables

const detail::Kernels* from_environment() {
  const char* env = std::getenv("BFA_ISA");
  Isa isa = detected_isa();
  if (env != nullptr && *env != '\0') {
    isa = parse_isa(env);
    BFA_CHECK(isa_supported(isa), "BFA_ISA=", env, " but this CPU runs only ", supported_sets());
  }
  return table_of(isa);
}

}  // namespace

const char* to_string(Isa isa) noexcept {
  switch (isa) {
    case Isa::baseline:
      return "baseline";
    case Isa::avx2:
      return "avx2";
    case Isa::avx512:
      return "avx512";
    case Isa::neon:
      return "neon";
  }
  return "?";
}

Isa detected_isa() noexcept {
#if BFA_X86_KERNELS
  // libgcc's checks include the operating system's support for the wider registers.
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl"))
    return Isa::avx512;
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return Isa::avx2;
#elif BFA_AARCH64_KERNELS
  // Advanced SIMD is part of every AArch64 CPU; Linux reports it (HWCAP_ASIMD) all the
  // same, and the baseline set runs where an operating system does not.
#if defined(__linux__) && defined(HWCAP_ASIMD)
  if ((getauxval(AT_HWCAP) & HWCAP_ASIMD) == 0) return Isa::baseline;
#endif
  return Isa::neon;
#endif
  return Isa::baseline;
}

bool isa_supported(Isa isa) noexcept {
  switch (isa) {
    case Isa::baseline:
      return true;
    case Isa::avx2:
    case Isa::avx512: {
      const Isa d = detected_isa();
      return (d == Isa::avx2 || d == Isa::avx512) && int(isa) <= int(d);
    }
    case Isa::neon:
      return detected_isa() == Isa::neon;
  }
  return false;
}

void set_isa(Isa isa) {
  BFA_CHECK(isa_supported(isa), "set_isa(", to_string(isa), ") but this CPU runs only ",
            supported_sets());
  g_forced_quant.store(nullptr, std::memory_order_release);
  g_forced.store(table_of(isa), std::memory_order_release);
}

Isa active_isa() {
  return detail::kernels().isa;
}

namespace detail {

const Kernels& kernels() {
  if (const Kernels* k = g_forced.load(std::memory_order_acquire)) return *k;
  static const Kernels* const chosen = from_environment();
  return *chosen;
}

void use_kernel_tables(const Kernels* k, const QuantKernels* q) noexcept {
  g_forced_quant.store(k != nullptr ? q : nullptr, std::memory_order_release);
  g_forced.store(q != nullptr ? k : nullptr, std::memory_order_release);
}

const QuantKernels* used_quant_kernels() noexcept {
  return g_forced_quant.load(std::memory_order_acquire);
}

}  // namespace detail
}  // namespace bfa
