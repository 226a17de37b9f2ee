# The hot kernels, compiled once per instruction set and chosen at run time
# (include/bfa/detail/dispatch.hpp). An object library of its own, so that the library's
# own flags (BFA_NATIVE's -march=native among them) never reach the per-set objects: the
# baseline set stays baseline. -ffp-contract=off: no multiply-add is fused unless the
# code asks for it by name (the float pass's FMA intrinsics), so every set gives the
# double sums' bits.
#
# The baseline set is portable C++ (GCC vector extensions, no intrinsics) and builds on
# any architecture GCC or Clang targets; the x86-64 sets are compiled on x86-64 only, the
# NEON set and its `sdot` int8 kernel on AArch64 only.
set(bfa_kernel_sources dispatch.cpp kernels_baseline.cpp
  qgemm_dispatch.cpp qgemm_kernels_baseline.cpp)
set(bfa_x86 OFF)
set(bfa_aarch64 OFF)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$" AND
   CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  set(bfa_x86 ON)
  list(APPEND bfa_kernel_sources kernels_avx2.cpp kernels_avx512.cpp
    qgemm_kernels_avx2.cpp qgemm_kernels_avx512.cpp
    qgemm_kernels_avx512vnni.cpp qgemm_kernels_avx512bf16.cpp)
  set_source_files_properties(kernels_avx2.cpp qgemm_kernels_avx2.cpp PROPERTIES
    COMPILE_OPTIONS "-mavx2;-mfma")
  set_source_files_properties(kernels_avx512.cpp qgemm_kernels_avx512.cpp PROPERTIES COMPILE_OPTIONS
    "-mavx512f;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma")
  # The AVX-512 set's extensions (qgemm_avx512x.inc), chosen only where the CPU has them.
  set_source_files_properties(qgemm_kernels_avx512vnni.cpp PROPERTIES COMPILE_OPTIONS
    "-mavx512f;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma;-mavx512vnni")
  set_source_files_properties(qgemm_kernels_avx512bf16.cpp PROPERTIES COMPILE_OPTIONS
    "-mavx512f;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma;-mavx512bf16")
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "^(aarch64|arm64|ARM64)$" AND
       CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  set(bfa_aarch64 ON)
  # NEON is part of the AArch64 baseline: no flags. The dot-product extension (Armv8.2-A)
  # for its one file, chosen at run time where the CPU has it.
  list(APPEND bfa_kernel_sources kernels_neon.cpp qgemm_kernels_neon.cpp
    qgemm_kernels_neondot.cpp)
  set_source_files_properties(qgemm_kernels_neondot.cpp PROPERTIES COMPILE_OPTIONS
    "-march=armv8.2-a+dotprod")
endif()
add_library(bfa_kernels OBJECT ${bfa_kernel_sources})
target_include_directories(bfa_kernels PRIVATE ${PROJECT_SOURCE_DIR}/include)
target_compile_features(bfa_kernels PRIVATE cxx_std_17)
target_compile_definitions(bfa_kernels PRIVATE BFA_X86_KERNELS=$<BOOL:${bfa_x86}>
                                               BFA_AARCH64_KERNELS=$<BOOL:${bfa_aarch64}>)
set_target_properties(bfa_kernels PROPERTIES POSITION_INDEPENDENT_CODE ON)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(bfa_kernels PRIVATE -ffp-contract=off -Wall -Wextra)
endif()
