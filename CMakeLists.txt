cmake_minimum_required(VERSION 3.16)

# Top-level detection: tests, benchmarks, examples, the CLI and install rules default to
# on only when bfa is the project being built, not when a parent pulls it in.
if(NOT DEFINED PROJECT_NAME)
  set(BFA_IS_TOP_LEVEL ON)
else()
  set(BFA_IS_TOP_LEVEL OFF)
endif()

project(bfa VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "BFA++ hierarchical visual token pruning for multi-view VLA policies")

option(BFA_BUILD_TESTS "Build the test suite" ${BFA_IS_TOP_LEVEL})
option(BFA_BUILD_BENCH "Build the benchmarks (Google Benchmark)" OFF)
option(BFA_BUILD_EXAMPLES "Build the examples" ${BFA_IS_TOP_LEVEL})
option(BFA_BUILD_CLI "Build the bfa command-line tool" ${BFA_IS_TOP_LEVEL})
option(BFA_INSTALL "Generate install rules" ${BFA_IS_TOP_LEVEL})
option(BFA_NATIVE "Compile bfa and what links it with -O3 -march=native (opt-in)" OFF)
# The head GEMMs: OpenBLAS picks its kernel for the CPU at run time (Debian builds it for
# every x86-64 generation), so it is the default when found; Eigen's kernel is compiled
# for the build's instruction set only.
set(BFA_WITH_BLAS AUTO CACHE STRING
    "Head GEMMs through OpenBLAS: AUTO (when found), ON (required), OFF (Eigen's kernel)")
set_property(CACHE BFA_WITH_BLAS PROPERTY STRINGS AUTO ON OFF)
# The pictures (bfa::viz) need libpng and Cairo; nothing else in bfa does.
set(BFA_VIZ AUTO CACHE STRING
    "The pictures (bfa::viz, bfa viz, bfa.viz): AUTO (when libpng and Cairo are found), ON (required), OFF")
set_property(CACHE BFA_VIZ PROPERTY STRINGS AUTO ON OFF)
option(BFA_BUILD_FUZZ "Build the libFuzzer harnesses (needs clang)" OFF)
option(BFA_PYTHON "Build the Python module (pybind11, for /usr/bin/python3)" OFF)
option(BFA_LIBTORCH "Build the LibTorch runtime example and its end-to-end benchmark" OFF)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)

list(APPEND CMAKE_MODULE_PATH "${PROJECT_SOURCE_DIR}/cmake")
include(BfaDependencies)

add_subdirectory(src/kernels)
add_library(bfa
  src/version.cpp
  src/quality.cpp
  src/strategies.cpp
  src/synthetic.cpp
  src/train.cpp
  src/annotate/patch_labels.cpp
  src/annotate/view_labels.cpp
  src/annotate/text_files.cpp
  src/annotate/episodes.cpp
  src/io/file.cpp
  src/io/safetensors.cpp
  src/io/safetensors_header.cpp
  src/io/safetensors_dtypes.cpp
  src/io/safetensors_writer.cpp
  src/io/tokens.cpp
  src/io/weights.cpp
  src/instantiations.cpp
  $<TARGET_OBJECTS:bfa_kernels>
)
add_library(bfa::bfa ALIAS bfa)
# The annotation and safetensors sources are one file per concept to read, and one
# translation unit each to compile (unity groups), so that splitting them did not add
# compile work. Their file-local helpers have distinct names, which a unity build needs.
set_target_properties(bfa PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
set_source_files_properties(
  src/annotate/patch_labels.cpp src/annotate/view_labels.cpp src/annotate/text_files.cpp
  src/annotate/episodes.cpp
  PROPERTIES UNITY_GROUP annotate)
set_source_files_properties(
  src/io/safetensors.cpp src/io/safetensors_header.cpp src/io/safetensors_dtypes.cpp
  src/io/safetensors_writer.cpp
  PROPERTIES UNITY_GROUP safetensors)
target_compile_features(bfa PUBLIC cxx_std_17)
# Eigen's alignment is part of the ABI (include/bfa/detail/abi.hpp): fixed at 64 bytes for
# the library and for everything that links it, whatever instruction set each is built for.
set(BFA_ABI_DEFINITIONS EIGEN_MAX_ALIGN_BYTES=64 EIGEN_MAX_STATIC_ALIGN_BYTES=64)
target_compile_definitions(bfa PUBLIC ${BFA_ABI_DEFINITIONS})
target_include_directories(bfa PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(bfa
  PUBLIC Eigen3::Eigen Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json)
# No fused multiply-add but where the code asks for one (see bfa_project_options below).
target_compile_options(bfa PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-ffp-contract=off>)
set_target_properties(bfa PROPERTIES
  VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}
  POSITION_INDEPENDENT_CODE ON
  EXPORT_NAME bfa)
if(BFA_USE_BLAS)
  target_compile_definitions(bfa PUBLIC BFA_WITH_BLAS=1)
  target_link_libraries(bfa PUBLIC BLAS::BLAS)
endif()

# The pictures (include/bfa/viz.hpp): a library of their own, so that only its users need
# Cairo and libpng; bfa::bfa and its headers do not. Built where BFA_VIZ finds them
# (cmake/BfaDependencies.cmake); the CLI and the Python module then draw pictures
# (BFA_WITH_VIZ=1), and say that they cannot otherwise.
if(BFA_USE_VIZ)
  add_library(bfa_viz
    src/viz/image.cpp
    src/viz/canvas.cpp
    src/viz/selection_figures.cpp
    src/viz/timeline.cpp)
  add_library(bfa::viz ALIAS bfa_viz)
  target_link_libraries(bfa_viz PUBLIC bfa PRIVATE PNG::PNG PkgConfig::BFA_CAIRO)
  set_target_properties(bfa_viz PROPERTIES
    VERSION ${PROJECT_VERSION}
    SOVERSION ${PROJECT_VERSION_MAJOR}
    POSITION_INDEPENDENT_CODE ON
    EXPORT_NAME viz)
endif()

# Flags for bfa's own executables (tests, CLI, benchmarks): warnings, and optionally
# native code generation. Never applied to the library users link.
# -ffp-contract=off: GCC fuses a·b + c into one multiply-add in C++ wherever the target has
# one (every AArch64 CPU; x86-64 only with -mfma), so the tests' oracles, written as
# separately rounded sums, would be other sums there; bfa's own code is compiled unfused
# on every architecture (the library too, above), and fuses only where it says so.
add_library(bfa_project_options INTERFACE)
target_compile_options(bfa_project_options INTERFACE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic -ffp-contract=off>)
if(BFA_NATIVE)
  # Eigen's alignment follows the instruction set (64 bytes with AVX-512), so the library
  # and everything that links it must be compiled alike: the flags are PUBLIC on bfa.
  # Opt-in only; the default build uses the toolchain's baseline.
  target_compile_options(bfa PUBLIC -O3 -march=native)
endif()

# The CLI's episode files (src/cli/episode_files.cpp), which the Python module reads and
# writes too: compiled once, position-independent, and linked into both.
if(BFA_BUILD_CLI OR BFA_PYTHON)
  if(NOT TARGET CLI11::CLI11)
    find_package(CLI11 CONFIG REQUIRED)
  endif()
  add_library(bfa_episode_files OBJECT src/cli/episode_files.cpp)
  set_target_properties(bfa_episode_files PROPERTIES
    POSITION_INDEPENDENT_CODE ON
    CXX_VISIBILITY_PRESET hidden
    VISIBILITY_INLINES_HIDDEN ON)
  target_link_libraries(bfa_episode_files
    PUBLIC bfa CLI11::CLI11 nlohmann_json::nlohmann_json
    PRIVATE bfa_project_options)
endif()
if(BFA_BUILD_CLI)
  add_subdirectory(src/cli)
endif()
if(BFA_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(BFA_IS_TOP_LEVEL)
  include(CTest)
endif()
# Before tests/, whose consumer tests check the installed Python package (bfa_python).
if(BFA_PYTHON)
  add_subdirectory(src/python)
endif()
if(BFA_BUILD_TESTS AND BUILD_TESTING)
  add_subdirectory(tests)
endif()
if(BFA_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(BFA_LIBTORCH)
  add_subdirectory(examples/libtorch)
endif()
if(BFA_BUILD_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
if(BFA_INSTALL)
  include(BfaInstall)
endif()
