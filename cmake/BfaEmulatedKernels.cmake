# bfa_add_emulated_kernels(<target> <source>... [FEATURES <feature>...])
#
# Builds kernel files (each defines BFA_KERNEL_ISA, BFA_KERNEL_ENUM, ... and includes one of
# src/kernels/*.inc, as src/kernels/kernels_<set>.cpp do) into an object library <target>
# whose AVX-512 branches are emulated: compiled with -mavx2 -mfma (the emulation's own
# floor) and -DBFA_EMULATE_<feature>, the _mm512 intrinsics taken from SIMDe
# (src/kernels/kernel_isa.hpp). For tests only, on CPUs without AVX-512: the objects run
# the AVX-512 code's logic, for its bits and indices, never its speed, and never go into
# the library. Give each file's BFA_KERNEL_ISA a namespace of its own (avx512emu, ...).
#
# FEATURES: AVX512 (F/DQ/BW/VL, as kernels_avx512.cpp is built; the default), AVX512_VNNI,
# AVX512_BF16. Needs SIMDe's headers (Debian libsimde-dev; BFA_SIMDE_INCLUDE_DIR) and an
# x86-64 GCC or Clang: otherwise no target is made, so callers test if(TARGET <target>).
include_guard(GLOBAL)
find_path(BFA_SIMDE_INCLUDE_DIR simde/x86/avx512.h
          DOC "SIMDe headers (libsimde-dev): the tests' emulated AVX-512 kernels")

function(bfa_add_emulated_kernels target)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "" "FEATURES")
  if(NOT BFA_SIMDE_INCLUDE_DIR OR
     NOT CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$" OR
     NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    return()
  endif()
  set(features ${arg_FEATURES})
  if(NOT features)
    set(features AVX512)
  endif()
  list(TRANSFORM features PREPEND BFA_EMULATE_)
  add_library(${target} OBJECT ${arg_UNPARSED_ARGUMENTS})
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR}/include
                                               ${PROJECT_SOURCE_DIR}/src/kernels)
  target_include_directories(${target} SYSTEM PRIVATE ${BFA_SIMDE_INCLUDE_DIR})
  target_compile_features(${target} PRIVATE cxx_std_17)
  target_compile_definitions(${target} PRIVATE ${features})
  # The flags of bfa_kernels (src/kernels/CMakeLists.txt) but AVX2 + FMA for AVX-512.
  # -Wno-psabi: 64-byte vectors passed between the files' internal functions without
  # AVX-512 registers (a note about the calling convention, which nothing outside uses).
  target_compile_options(${target} PRIVATE -mavx2 -mfma -ffp-contract=off -Wall -Wextra
                                           -Wno-psabi)
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()
