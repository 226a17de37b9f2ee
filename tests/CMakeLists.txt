find_package(GTest REQUIRED)
include(GoogleTest)

# BFA_TEST_SET: all, or core (the library's kernel, selection, heads, pruner, precision and
# allocation suites, and the kernel objects' isolation check): the AArch64 cross build
# (the aarch64 preset) runs core under an emulator, where the rest would cost minutes.
set(BFA_TEST_SET all CACHE STRING "Tests to build: all, or core (see tests/CMakeLists.txt)")
set_property(CACHE BFA_TEST_SET PROPERTY STRINGS all core)
# The kernel sets ctest forces on a copy of the core and allocation suites (BFA_ISA): every
# set of this architecture but its best, which the plain run takes.
set(bfa_forced_isas "")
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(bfa_forced_isas baseline avx2)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "^(aarch64|arm64|ARM64)$")
  set(bfa_forced_isas baseline)
endif()
# Under qemu (the cross build's CMAKE_CROSSCOMPILING_EMULATOR, cmake/aarch64-linux-gnu.cmake)
# the emulated CPU decides which AArch64 kernels run, as the library reads it from
# getauxval(AT_HWCAP): the plain run emulates a Neoverse N1 (with the dot product: the NEON
# set with its sdot int8 kernel), and a copy of the core and allocation suites a
# Cortex-A72 (NEON without the dot product): nodotprod.*. BFA_TEST_EXPECT_DOTPROD tells the
# tests which, so that a wrong detection fails. (The aarch64 test preset leaves out the
# copies' Precision.KeptTokensStayWithinTheBoundAtPi0, ~30 s each under the emulator: its
# int8 and emulated bf16 heads give the same bits on every set, which Dispatch.* and
# Precision.* check on every set in each run.)
set(bfa_qemu_aarch64 OFF)
set(bfa_test_env "")
if(CMAKE_CROSSCOMPILING AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(aarch64|arm64|ARM64)$" AND
   CMAKE_CROSSCOMPILING_EMULATOR MATCHES "qemu")
  set(bfa_qemu_aarch64 ON)
  set(bfa_test_env ";QEMU_CPU=neoverse-n1;BFA_TEST_EXPECT_DOTPROD=1")
endif()

# One executable per area; each test file is named after the header it covers.
function(bfa_add_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE bfa::bfa GTest::gtest GTest::gtest_main bfa_project_options)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    BFA_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data"
    BFA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST
    PROPERTIES ENVIRONMENT
      "BFA_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp;LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/lsan.supp${bfa_test_env}")
endfunction()

# Downstream use, both ways: add_subdirectory of the source tree, and find_package after
# installing this build tree into a scratch prefix. Each also mixes instruction sets under
# the sanitizers: the installed library (this build's flags, baseline by default) linked
# from a -march=native program, and a -march=native library (added from source) linked
# from a baseline program; the ABI must not depend on either side's flags.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-march=native BFA_HAS_MARCH_NATIVE)
option(BFA_CONSUMER_TESTS "Build a consumer project against bfa as part of the suite" ON)
if(BFA_CONSUMER_TESTS AND BFA_TEST_SET STREQUAL "all")
  set(consumer_src ${CMAKE_CURRENT_SOURCE_DIR}/cmake/consumer)
  set(consumer_work ${CMAKE_CURRENT_BINARY_DIR}/consumer)
  set(consumer_asan "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer")
  set(consumer_native "")
  if(BFA_HAS_MARCH_NATIVE)
    set(consumer_native "-march=native")
  endif()
  add_test(NAME consumer.add_subdirectory
           COMMAND ${CMAKE_COMMAND} -DMODE=subdirectory -DSOURCE=${consumer_src}
                   -DWORK=${consumer_work}/subdirectory -DBFA_SOURCE_DIR=${PROJECT_SOURCE_DIR}
                   "-DFLAGS=${consumer_asan}" "-DLIB_FLAGS=${consumer_native}"
                   -DVIZ=${BFA_USE_VIZ} -DEXPECT_VIZ=${BFA_USE_VIZ}
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/run_consumer.cmake)
  add_test(NAME consumer.install
           COMMAND ${CMAKE_COMMAND} --install ${PROJECT_BINARY_DIR} --prefix ${consumer_work}/prefix)
  add_test(NAME consumer.find_package
           COMMAND ${CMAKE_COMMAND} -DMODE=package -DSOURCE=${consumer_src}
                   -DWORK=${consumer_work}/package -DPREFIX=${consumer_work}/prefix
                   "-DFLAGS=${consumer_native} ${consumer_asan}" -DEXPECT_VIZ=${BFA_USE_VIZ}
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/run_consumer.cmake)
  # The public headers, as installed, against their recorded list.
  add_test(NAME consumer.installed_headers
           COMMAND ${CMAKE_COMMAND} -DPREFIX=${consumer_work}/prefix
                   -DLISTING=${CMAKE_CURRENT_SOURCE_DIR}/cmake/installed_headers.txt
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/check_installed_headers.cmake)
  set(consumer_checks consumer.find_package consumer.installed_headers)
  # The Python package, as installed: its files, `import bfa` without torch, bfa.torch.
  if(TARGET bfa_python AND BFA_INSTALL)
    add_test(NAME consumer.python_package
             COMMAND ${BFA_PYTHON_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cmake/check_installed_python.py
                     ${consumer_work}/prefix/${BFA_PYTHON_INSTALL_DIR}/bfa ${PROJECT_SOURCE_DIR}/python/bfa)
    set_tests_properties(consumer.python_package PROPERTIES
                         SKIP_REGULAR_EXPRESSION "skipped:" ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1")
    list(APPEND consumer_checks consumer.python_package)
  endif()
  set_tests_properties(consumer.install PROPERTIES FIXTURES_SETUP bfa_installed)
  set_tests_properties(${consumer_checks} PROPERTIES FIXTURES_REQUIRED bfa_installed)
  set_tests_properties(consumer.add_subdirectory consumer.find_package PROPERTIES TIMEOUT 900)
endif()

# --- test executables (one line per area) ---
if(BFA_TEST_SET STREQUAL "all")
  bfa_add_test(bfa_io_tests safetensors_test.cpp file_test.cpp)
  # file_test writes and reads PNGs through the viz library (atomic writes, FIFO refusal),
  # where it is built (BFA_VIZ).
  if(TARGET bfa::viz)
    target_link_libraries(bfa_io_tests PRIVATE bfa::viz)
    target_compile_definitions(bfa_io_tests PRIVATE BFA_TEST_VIZ=1)
    bfa_add_test(bfa_viz_tests viz_test.cpp)
    target_link_libraries(bfa_viz_tests PRIVATE bfa::viz PNG::PNG)
  endif()
endif()
bfa_add_test(bfa_core_tests
  tensor_test.cpp mlp_test.cpp heads_test.cpp spatial_weighting_test.cpp selection_test.cpp
  pruner_test.cpp limits_test.cpp dispatch_test.cpp precision_test.cpp)
# Unity translation units of up to five files (see the end of this file).
set_target_properties(bfa_core_tests PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 5)
# The thread-safety contract. Header-only (its own instantiations), so that the tsan
# preset builds this one file and not the library.
if(BFA_TEST_SET STREQUAL "all")
  add_executable(bfa_concurrency_tests concurrency_test.cpp $<TARGET_OBJECTS:bfa_kernels>)
  target_include_directories(bfa_concurrency_tests PRIVATE ${PROJECT_SOURCE_DIR}/include)
  target_link_libraries(bfa_concurrency_tests PRIVATE Eigen3::Eigen Threads::Threads GTest::gtest
                                                      GTest::gtest_main bfa_project_options)
  target_compile_definitions(bfa_concurrency_tests PRIVATE ${BFA_ABI_DEFINITIONS})
  gtest_discover_tests(bfa_concurrency_tests DISCOVERY_MODE PRE_TEST PROPERTIES TIMEOUT 120)
endif()
# The core suite again on each forced kernel set (src/kernels/, BFA_ISA); the plain run
# above takes the best set of the machine, and a set the machine lacks skips.
foreach(isa IN LISTS bfa_forced_isas)
  gtest_discover_tests(bfa_core_tests DISCOVERY_MODE PRE_TEST TEST_PREFIX "${isa}."
    PROPERTIES ENVIRONMENT
      "BFA_ISA=${isa};BFA_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp${bfa_test_env}")
endforeach()
# Its own executable: it replaces the C allocator to count allocations.
bfa_add_test(bfa_alloc_tests alloc_test.cpp)
# isa_environment.hpp's test hook (src/kernels/kernel_override.hpp, not installed).
foreach(t bfa_core_tests bfa_alloc_tests)
  target_include_directories(${t} PRIVATE ${PROJECT_SOURCE_DIR}/src/kernels)
endforeach()
foreach(isa IN LISTS bfa_forced_isas)
  gtest_discover_tests(bfa_alloc_tests DISCOVERY_MODE PRE_TEST TEST_PREFIX "${isa}."
    PROPERTIES ENVIRONMENT "BFA_ISA=${isa}${bfa_test_env}")
endforeach()
if(bfa_qemu_aarch64)
  gtest_discover_tests(bfa_core_tests DISCOVERY_MODE PRE_TEST TEST_PREFIX "nodotprod."
    PROPERTIES ENVIRONMENT
      "QEMU_CPU=cortex-a72;BFA_TEST_EXPECT_DOTPROD=0;BFA_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp")
  gtest_discover_tests(bfa_alloc_tests DISCOVERY_MODE PRE_TEST TEST_PREFIX "nodotprod."
    PROPERTIES ENVIRONMENT "QEMU_CPU=cortex-a72;BFA_TEST_EXPECT_DOTPROD=0")
endif()
# The AVX-512 kernels run on any x86-64 CPU with AVX2 + FMA, emulated (SIMDe builds their
# _mm512 operations from AVX2: cmake/BfaEmulatedKernels.cmake, src/kernels/kernel_isa.hpp),
# for their bits and kept indices. The emulated tables go into the core and allocation
# suites: the dispatch tests compare them with every native set, and each suite runs once
# more on them in full (avx512emu.*, BFA_TEST_KERNELS=avx512emu: Selector,
# SpatialWeighting, Pruner, the int8 and bf16 heads against their oracles).
include(BfaEmulatedKernels)
bfa_add_emulated_kernels(bfa_kernels_avx512emu emulated/kernels_avx512emu.cpp
                         emulated/qgemm_kernels_avx512emu.cpp FEATURES AVX512)
# The VNNI int8 and BF16 head kernels (src/kernels/qgemm_avx512x.inc), emulated in one
# extension table; precision_test compares them with every set and with their oracles.
bfa_add_emulated_kernels(bfa_kernels_avx512xemu emulated/qgemm_kernels_avx512xemu.cpp
                         FEATURES AVX512_VNNI AVX512_BF16)
set(bfa_kernel_objects_checked $<TARGET_OBJECTS:bfa_kernels>)
# The whole-suite copies cost ~17 s of CI under ASan (the asan preset turns them off with
# BFA_EMULATED_SUITE; its Dispatch.* and Emulation.* still run the emulated set there).
option(BFA_EMULATED_SUITE "Run the core and allocation suites once more on the emulated AVX-512 set" ON)
if(TARGET bfa_kernels_avx512emu)
  foreach(t bfa_core_tests bfa_alloc_tests)
    target_sources(${t} PRIVATE $<TARGET_OBJECTS:bfa_kernels_avx512emu>
                                $<TARGET_OBJECTS:bfa_kernels_avx512xemu>)
    target_compile_definitions(${t} PRIVATE BFA_TEST_AVX512EMU=1)
    if(BFA_EMULATED_SUITE)
      gtest_discover_tests(${t} DISCOVERY_MODE PRE_TEST TEST_PREFIX "avx512emu."
        PROPERTIES ENVIRONMENT
          "BFA_TEST_KERNELS=avx512emu;BFA_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp")
    endif()
  endforeach()
  list(APPEND bfa_kernel_objects_checked $<TARGET_OBJECTS:bfa_kernels_avx512emu>
                                         $<TARGET_OBJECTS:bfa_kernels_avx512xemu>)
  # The emulation's VNNI and BF16 operations against the instructions' definitions.
  bfa_add_emulated_kernels(bfa_intrinsics_avx512emu emulated/intrinsics_avx512emu.cpp
                           FEATURES AVX512_VNNI AVX512_BF16)
  target_sources(bfa_core_tests PRIVATE emulation_test.cpp
                                        $<TARGET_OBJECTS:bfa_intrinsics_avx512emu>)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  message(STATUS "bfa: the emulated AVX-512 kernel tests are skipped (SIMDe, Debian "
                 "libsimde-dev, not found, BFA_EMULATED_TESTS off, or not x86-64 GCC/Clang)")
  add_test(NAME avx512emu.skipped
           COMMAND ${CMAKE_COMMAND} -E echo
                   "skipped: the emulated AVX-512 kernels need SIMDe (libsimde-dev, scripts/install-deps.sh) and BFA_EMULATED_TESTS=ON")
  set_tests_properties(avx512emu.skipped PROPERTIES SKIP_REGULAR_EXPRESSION "skipped:")
endif()
# The per-instruction-set kernel objects (the emulated ones too) define nothing another
# object could share.
if(CMAKE_NM)
  add_test(NAME kernels.objects_are_isolated
           COMMAND ${CMAKE_COMMAND} -DNM=${CMAKE_NM} "-DOBJECTS=${bfa_kernel_objects_checked}"
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/check_kernel_objects.cmake)
endif()
if(NOT BFA_TEST_SET STREQUAL "all")
  # The CLI where the full suite does not run (the cross build): it starts, runs the demo's
  # whole pipeline on a tiny scene, and says what it cannot draw without the pictures.
  if(TARGET bfa_cli)
    add_test(NAME cli.smoke.version COMMAND bfa_cli --version)
    add_test(NAME cli.smoke.demo
             COMMAND bfa_cli demo --frames 8 --train-episodes 1 --heldout-episodes 1 --epochs 0
                     --dim 8 --output ${CMAKE_CURRENT_BINARY_DIR}/tmp/cli_smoke_demo)
    set_tests_properties(cli.smoke.version PROPERTIES PASS_REGULAR_EXPRESSION "^[0-9]+\\.[0-9]+")
    set_tests_properties(cli.smoke.demo PROPERTIES PASS_REGULAR_EXPRESSION "Held-out quality at K=")
    if(NOT TARGET bfa::viz)
      add_test(NAME cli.smoke.no_pictures COMMAND bfa_cli viz overlay --output x.png)
      set_tests_properties(cli.smoke.no_pictures PROPERTIES
        PASS_REGULAR_EXPRESSION "bfa: viz: this bfa was built without the pictures")
    endif()
  endif()
  return()
endif()
bfa_add_test(bfa_annotate_tests annotate_test.cpp)
bfa_add_test(bfa_train_tests train_test.cpp)
bfa_add_test(bfa_weights_tests weights_test.cpp)
if(TARGET bfa_cli)
  bfa_add_test(bfa_cli_tests cli_test.cpp)
  target_link_libraries(bfa_cli_tests PRIVATE nlohmann_json::nlohmann_json)
  target_compile_definitions(bfa_cli_tests PRIVATE BFA_CLI_PATH="$<TARGET_FILE:bfa_cli>")
  add_dependencies(bfa_cli_tests bfa_cli)
  bfa_add_test(bfa_cli_pipeline_tests cli_pipeline_test.cpp)
  target_link_libraries(bfa_cli_pipeline_tests PRIVATE nlohmann_json::nlohmann_json)
  target_compile_definitions(bfa_cli_pipeline_tests PRIVATE BFA_CLI_PATH="$<TARGET_FILE:bfa_cli>")
  add_dependencies(bfa_cli_pipeline_tests bfa_cli)
  # Where the pictures are built, the CLI draws them and the tests compare them; without,
  # `bfa viz` says so and the tests check that.
  if(TARGET bfa::viz)
    target_link_libraries(bfa_cli_pipeline_tests PRIVATE bfa::viz)
    target_compile_definitions(bfa_cli_tests PRIVATE BFA_TEST_VIZ=1)
    target_compile_definitions(bfa_cli_pipeline_tests PRIVATE BFA_TEST_VIZ=1)
  endif()
  # docs/walkthrough.md followed as a user would: every command run, every output shown
  # compared (walkthrough_test.py says how); the matcher's own check that it can fail.
  # (The walkthrough draws pictures: not in a build without them.)
  find_program(BFA_DOC_PYTHON python3 PATHS /usr/bin NO_DEFAULT_PATH)
  if(BFA_DOC_PYTHON)
    if(TARGET bfa::viz)
      add_test(NAME walkthrough.doc
               COMMAND ${BFA_DOC_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/walkthrough_test.py
                       --bfa $<TARGET_FILE:bfa_cli> --doc ${PROJECT_SOURCE_DIR}/docs/walkthrough.md
                       --work ${CMAKE_CURRENT_BINARY_DIR}/tmp/walkthrough)
      set_tests_properties(walkthrough.doc PROPERTIES TIMEOUT 300)
    endif()
    add_test(NAME walkthrough.matcher
             COMMAND ${BFA_DOC_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/walkthrough_test.py --self-test)
  endif()
endif()
# The kernels with an AVX-512 path (SAW, the float pass, the k-th largest) and the heads'
# chunked pass (whose bits depend on the GEMM's register blocks) again, built for this
# machine's instruction set: the suite above is built for the baseline ISA, so without
# this only their portable paths would be tested. It does not link the library: it has
# its own instantiations, compiled alike (one instruction set per program: Eigen's
# alignment depends on it).
option(BFA_NATIVE_TESTS "Also build the vector-kernel tests with -march=native" ON)
if(BFA_NATIVE_TESTS AND BFA_HAS_MARCH_NATIVE AND NOT BFA_NATIVE)
  add_executable(bfa_native_tests spatial_weighting_test.cpp selection_test.cpp heads_test.cpp
                                  $<TARGET_OBJECTS:bfa_kernels>
                                  native_instantiations.cpp)
  target_include_directories(bfa_native_tests PRIVATE ${PROJECT_SOURCE_DIR}/include
                                                      ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(bfa_native_tests PRIVATE Eigen3::Eigen Threads::Threads GTest::gtest
                                                 GTest::gtest_main bfa_project_options)
  # GCC 12 warns on uninitialised values inside its own AVX-512 intrinsics headers.
  target_compile_definitions(bfa_native_tests PRIVATE ${BFA_ABI_DEFINITIONS})
  target_compile_options(bfa_native_tests PRIVATE -march=native -Wno-uninitialized
                                                 -Wno-maybe-uninitialized)
  gtest_discover_tests(bfa_native_tests DISCOVERY_MODE PRE_TEST TEST_PREFIX "native.")
endif()
bfa_add_test(bfa_strategy_tests strategies_test.cpp synthetic_test.cpp)

# The executables of several files compile as unity translation units of up to five
# files: each file spends most of its compile time on the same headers (gtest, Eigen,
# bfa), and CI has two cores. Test files keep their helpers' names distinct for this.
set_target_properties(bfa_io_tests bfa_strategy_tests PROPERTIES
  UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 5)
if(TARGET bfa_native_tests)
  set_target_properties(bfa_native_tests PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 5)
  # Explicit instantiations stay in a file of their own.
  set_source_files_properties(native_instantiations.cpp PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
endif()
bfa_add_test(bfa_quality_tests quality_test.cpp)
target_link_libraries(bfa_quality_tests PRIVATE nlohmann_json::nlohmann_json)
# The fuzz harnesses (tests/fuzz/) replayed without libFuzzer, by any compiler and under
# the asan preset's sanitizers: every kept corpus input plus a bounded number of seeded
# mutations (replay_main.cpp). scripts/fuzz.sh runs the coverage-guided fuzzer.
foreach(h safetensors loaders text)
  add_executable(fuzz_replay_${h} fuzz/fuzz_${h}.cpp fuzz/replay_main.cpp)
  target_link_libraries(fuzz_replay_${h} PRIVATE bfa::bfa bfa_project_options)
endforeach()
add_test(NAME fuzz.replay.safetensors
         COMMAND fuzz_replay_safetensors --mutations 3000 ${CMAKE_CURRENT_SOURCE_DIR}/data/malformed
                 ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/loaders)
add_test(NAME fuzz.replay.loaders
         COMMAND fuzz_replay_loaders --mutations 3000 ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/loaders)
add_test(NAME fuzz.replay.text
         COMMAND fuzz_replay_text --mutations 3000 ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/text)
