# A downstream project, built by the consumer tests in both ways a user can take bfa:
# find_package after `cmake --install`, or add_subdirectory of the source tree.
cmake_minimum_required(VERSION 3.16)
project(bfa_consumer LANGUAGES CXX)

set(BFA_CONSUMER_MODE "package" CACHE STRING "package | subdirectory")
if(BFA_CONSUMER_MODE STREQUAL "subdirectory")
  add_subdirectory(${BFA_SOURCE_DIR} bfa)
  if(TARGET bfa_core_tests OR TARGET bfa_cli)
    message(FATAL_ERROR "bfa as a subproject must not add its tests or CLI to the parent")
  endif()
else()
  find_package(bfa 0.1 CONFIG REQUIRED)
endif()

add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE bfa::bfa)
