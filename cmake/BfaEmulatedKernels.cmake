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
# FEATURES: AVX512 (F/DQ/BW/VL, as kernels_avx512.cpp is built; always on), AVX512_VNNI,
# AVX512_BF16. src/kernels/kernel_isa_emulated.hpp lists the _mm512 operations SIMDe
# 0.7.4 lacks or emulates with other bits than the hardware, and supplies some. Needs
# SIMDe's headers (Debian libsimde-dev; BFA_SIMDE_INCLUDE_DIR), an x86-64 GCC or Clang
# and BFA_EMULATED_TESTS (on by default): otherwise no target is made, so callers test
# if(TARGET <target>). For example (tests/CMakeLists.txt):
#
#   bfa_add_emulated_kernels(my_kernels_avx512emu emulated/my_kernels_avx512emu.cpp
#                            FEATURES AVX512_VNNI AVX512_BF16)
#   if(TARGET my_kernels_avx512emu)
#     target_sources(bfa_core_tests PRIVATE $<TARGET_OBJECTS:my_kernels_avx512emu>)
#   endif()
#
# where emulated/my_kernels_avx512emu.cpp defines the macros of the native file with
# BFA_KERNEL_ISA avx512emu (or another namespace) and includes its .inc.
include_guard(GLOBAL)
option(BFA_EMULATED_TESTS "Build the tests' emulated AVX-512 kernels (needs SIMDe)" ON)
find_path(BFA_SIMDE_INCLUDE_DIR simde/x86/avx512.h
          DOC "SIMDe headers (libsimde-dev): the tests' emulated AVX-512 kernels")

function(bfa_add_emulated_kernels target)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "" "FEATURES")
  if(NOT BFA_EMULATED_TESTS OR NOT BFA_SIMDE_INCLUDE_DIR OR
     NOT CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$" OR
     NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    return()
  endif()
  set(features AVX512 ${arg_FEATURES})  # VNNI and BF16 are on top of F/DQ/BW/VL
  list(REMOVE_DUPLICATES features)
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
  # -fno-exceptions: kernels throw nothing, and under ASan SIMDe's out-of-line helpers
  # would otherwise give the objects unwinding tables and a weak personality reference
  # (which the isolation check, tests/cmake/check_kernel_objects.cmake, refuses).
  target_compile_options(${target} PRIVATE -mavx2 -mfma -ffp-contract=off -fno-exceptions
                                           -Wall -Wextra -Wno-psabi)
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()
