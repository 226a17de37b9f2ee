find_package(GTest REQUIRED)
include(GoogleTest)

# One executable per area; each test file is named after the header it covers.
function(bfa_add_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE bfa::bfa GTest::gtest GTest::gtest_main bfa_project_options)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    BFA_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data"
    BFA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST
    PROPERTIES ENVIRONMENT "BFA_TEST_TMP=${CMAKE_CURRENT_BINARY_DIR}/tmp")
endfunction()

# --- test executables (one line per area) ---
