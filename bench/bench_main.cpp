// Entry point of bfa_bench: Google Benchmark's, plus the context a reader of the numbers
// needs (GEMM backend, Eigen's instruction sets, the BLAS core and its thread count, the
// head kernels the reduced precisions run).
#include <benchmark/benchmark.h>
#include <dlfcn.h>

#include <cstdlib>
#include <string>

#include <Eigen/Core>

#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/quant.hpp"
#include "bfa/precision.hpp"

namespace {

// OpenBLAS's own queries, found at run time so that no BLAS header is needed (and so that
// an Eigen build, which links no BLAS, reports "none").
std::string blas_core() {
  using Name = char* (*)();
  if (auto f = reinterpret_cast<Name>(dlsym(RTLD_DEFAULT, "openblas_get_corename"))) return f();
  return "none";
}

void pin_blas_to_one_thread() {
  // Single-thread numbers: OpenBLAS would otherwise start its own team inside each GEMM.
  using SetThreads = void (*)(int);
  if (auto f = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) f(1);
}

std::string env_or(const char* name, const char* fallback) {
  const char* v = std::getenv(name);
  return v ? v : fallback;
}

}  // namespace

int main(int argc, char** argv) {
  pin_blas_to_one_thread();
#ifdef BFA_WITH_BLAS
  benchmark::AddCustomContext("bfa_gemm", "cblas (BFA_WITH_BLAS)");
#else
  benchmark::AddCustomContext("bfa_gemm", "eigen");
#endif
  benchmark::AddCustomContext("eigen_simd", Eigen::SimdInstructionSetsInUse());
  benchmark::AddCustomContext("bfa_isa", bfa::to_string(bfa::active_isa()));
  benchmark::AddCustomContext(
      "bfa_head_precision_run",
      std::string("bf16 -> ") +
          bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::bf16)) + ", int8 -> " +
          bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::int8)) +
          " (unless forced)");
  // Which kernels the reduced precisions run (the AVX-512 set's VNNI / BF16 kernels where
  // the CPU has them; bf16 forced on other sets runs emulated).
  benchmark::AddCustomContext("bfa_head_kernels",
                              std::string("int8: ") + bfa::detail::quant_kernels().int8_kernel +
                                  "; bf16: " + bfa::detail::quant_kernels().bf16_kernel);
  benchmark::AddCustomContext("blas_core", blas_core());
  benchmark::AddCustomContext("OPENBLAS_CORETYPE", env_or("OPENBLAS_CORETYPE", "(unset)"));
  benchmark::AddCustomContext("OPENBLAS_L2_SIZE", env_or("OPENBLAS_L2_SIZE", "(unset)"));
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
