# bfa_bench: Google Benchmark at the VLA shapes (pi0, RDT), plus the sweep of cost growth.
# bench/run_compare.sh runs it next to the PyTorch version (compare_torch.py) and prints
# one table of ratios; docs/performance.md has the numbers and the commands.
if(NOT TARGET benchmark::benchmark)
  find_package(benchmark REQUIRED)
endif()

add_executable(bfa_bench
  bench_main.cpp
  bench_selection.cpp
  bench_heads.cpp
  bench_pruner.cpp
  bench_scaling.cpp
  # The hot templates are instantiated once in the library (src/instantiations.cpp),
  # which is compiled with the user's flags, not with BFA_NATIVE's. Compiling the same
  # file here gives the benchmark its own copy built with the benchmark's flags: the code
  # measured is then the code an -march=native user build runs, and every Eigen object
  # is allocated and freed under one alignment setting (Eigen's alignment follows the
  # instruction set: 16 bytes for SSE2, 64 for AVX-512).
  ${PROJECT_SOURCE_DIR}/src/instantiations.cpp
)
target_link_libraries(bfa_bench PRIVATE bfa::bfa benchmark::benchmark bfa_project_options
                                        ${CMAKE_DL_LIBS})
