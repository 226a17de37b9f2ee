# The LibTorch runtime example: pi0- and RDT-shaped TorchScript policies with bfa between
# the vision encoder and the backbone (policy_step), its check against a Python reference
# (ctest: libtorch_policy_step), and the end-to-end benchmark (bench/run_e2e.sh).
find_package(Torch QUIET)
if(NOT Torch_FOUND)
  message(STATUS "bfa: LibTorch not found (libtorch-dev); examples/libtorch is skipped")
  return()
endif()
if(NOT TARGET PkgConfig::BFA_CAIRO)  # found with the pictures' libraries (BFA_VIZ)
  message(STATUS "bfa: Cairo not found (libcairo2-dev); examples/libtorch, which draws its "
                 "prune-ratio curve, is skipped")
  return()
endif()
set(BFA_LIBTORCH_PYTHON "/usr/bin/python3" CACHE FILEPATH
    "Python with torch (Debian python3-torch) for the LibTorch example's check")

add_executable(bfa_libtorch_policy_step
  policy_step.cpp  # the commands (check, bench, sweep) and main
  options.cpp      # the command line
  policy.cpp       # the TorchScript policy and its step
  bfa_step.cpp     # bfa on LibTorch's tensors: prune, or select from scores and gather
  timing.cpp)      # times, medians, the composed step, the reports
# One translation unit to compile (LibTorch's headers alone cost ~10 s of CPU per unit);
# the files keep their file-local helpers under distinct names, which a unity build needs.
set_target_properties(bfa_libtorch_policy_step PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
# The prune-ratio curve is drawn with Cairo (found for bfa::viz).
target_link_libraries(bfa_libtorch_policy_step PRIVATE bfa::bfa bfa_project_options
                      PkgConfig::BFA_CAIRO ${TORCH_LIBRARIES})
# Counts heap allocations inside bfa's part of the step (the test helper interposes malloc).
target_compile_definitions(bfa_libtorch_policy_step PRIVATE BFA_COUNT_ALLOCATIONS)
target_include_directories(bfa_libtorch_policy_step PRIVATE ${PROJECT_SOURCE_DIR}/tests)
# LibTorch's headers warn under the project's warning set; they are not ours to fix.
target_compile_options(bfa_libtorch_policy_step PRIVATE -Wno-unused-parameter -Wno-shadow)

if(BFA_BUILD_TESTS)
  add_test(NAME libtorch_policy_step
           COMMAND ${CMAKE_COMMAND} -E env Python3_EXECUTABLE=${BFA_LIBTORCH_PYTHON}
                   sh ${CMAKE_CURRENT_SOURCE_DIR}/check_step.sh
                   $<TARGET_FILE:bfa_libtorch_policy_step> ${CMAKE_CURRENT_BINARY_DIR}/check)
  set_tests_properties(libtorch_policy_step PROPERTIES TIMEOUT 600)
endif()
