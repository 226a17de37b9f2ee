# bfa_bench: Google Benchmark at the VLA shapes (pi0, RDT), plus the sweep of cost growth.
# bench/run_compare.sh runs it next to the PyTorch version (compare_torch.py) and prints
# one table of ratios; docs/performance.md has the numbers and the commands. The release
# presets set BFA_NATIVE, which compiles the library itself (and so the measured hot
# templates of src/instantiations.cpp) with -O3 -march=native.
if(NOT TARGET benchmark::benchmark)
  find_package(benchmark REQUIRED)
endif()

add_executable(bfa_bench
  bench_main.cpp
  bench_selection.cpp
  bench_heads.cpp
  bench_pruner.cpp
  bench_scaling.cpp
)
target_link_libraries(bfa_bench PRIVATE bfa::bfa benchmark::benchmark bfa_project_options
                                        ${CMAKE_DL_LIBS})

# The accuracy cost of the reduced-precision heads (docs/performance.md): kept tokens and
# scores against fp32 at the VLA shapes, and the demo's held-out recall. Not a timing.
add_executable(bfa_precision_accuracy precision_accuracy.cpp)
target_link_libraries(bfa_precision_accuracy PRIVATE bfa::bfa benchmark::benchmark
                                                     bfa_project_options)
