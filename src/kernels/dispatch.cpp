// The choice of the kernel set (include/bfa/detail/dispatch.hpp): once, from the CPU or
// BFA_ISA, at the first call. Compiled with the library's own flags.
#include "bfa/detail/dispatch.hpp"
#include "kernel_override.hpp"

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <string>

#include "bfa/error.hpp"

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
    default:
      return &kernels::baseline::table;
  }
}

Isa parse_isa(const char* name) {
  if (std::strcmp(name, "baseline") == 0) return Isa::baseline;
  if (std::strcmp(name, "avx2") == 0) return Isa::avx2;
  if (std::strcmp(name, "avx512") == 0) return Isa::avx512;
  detail::fail<InvalidArgument>(
      detail::concat("BFA_ISA='", name, "' is unknown (baseline, avx2, avx512 are)"));
}

std::atomic<const detail::Kernels*> g_forced{nullptr};
std::atomic<const detail::QuantKernels*> g_forced_quant{nullptr};  // use_kernel_tables

const detail::Kernels* from_environment() {
  const char* env = std::getenv("BFA_ISA");
  Isa isa = detected_isa();
  if (env != nullptr && *env != '\0') {
    isa = parse_isa(env);
    BFA_CHECK(isa_supported(isa), "BFA_ISA=", env, " but this CPU runs at most ",
              to_string(detected_isa()));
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
#endif
  return Isa::baseline;
}

bool isa_supported(Isa isa) noexcept {
  return int(isa) <= int(detected_isa());
}

void set_isa(Isa isa) {
  BFA_CHECK(isa_supported(isa), "set_isa(", to_string(isa), ") but this CPU runs at most ",
            to_string(detected_isa()));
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
