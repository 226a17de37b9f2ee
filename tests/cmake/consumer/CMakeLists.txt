# A downstream project, built by the consumer tests in both ways a user can take bfa:
# find_package after `cmake --install`, or add_subdirectory of the source tree.
# BFA_CONSUMER_FLAGS: extra compile and link flags of the program (e.g. -march=native,
# sanitizers); BFA_CONSUMER_LIB_FLAGS: extra compile flags of the library itself
# (subdirectory mode only): the two may target different instruction sets.
cmake_minimum_required(VERSION 3.16)
project(bfa_consumer LANGUAGES CXX)

set(BFA_CONSUMER_MODE "package" CACHE STRING "package | subdirectory")
set(BFA_CONSUMER_FLAGS "" CACHE STRING "extra flags of the consumer program")
set(BFA_CONSUMER_LIB_FLAGS "" CACHE STRING "extra compile flags of bfa (subdirectory mode)")
if(BFA_CONSUMER_MODE STREQUAL "subdirectory")
  add_subdirectory(${BFA_SOURCE_DIR} bfa)
  if(TARGET bfa_core_tests OR TARGET bfa_cli)
    message(FATAL_ERROR "bfa as a subproject must not add its tests or CLI to the parent")
  endif()
  if(BFA_CONSUMER_LIB_FLAGS)
    separate_arguments(lib_flags UNIX_COMMAND "${BFA_CONSUMER_LIB_FLAGS}")
    target_compile_options(bfa PRIVATE ${lib_flags})
  endif()
else()
  find_package(bfa 0.1 CONFIG REQUIRED)
endif()

# The core library carries neither Cairo nor libpng (only bfa::viz, the pictures, does):
# a program that does not draw needs neither their headers nor their libraries.
get_target_property(core_libs bfa::bfa INTERFACE_LINK_LIBRARIES)
if(core_libs MATCHES "[Cc][Aa][Ii][Rr][Oo]|PNG")
  message(FATAL_ERROR "bfa::bfa depends on the pictures' libraries: ${core_libs}")
endif()
get_target_property(core_includes bfa::bfa INTERFACE_INCLUDE_DIRECTORIES)
if(core_includes MATCHES "cairo")
  message(FATAL_ERROR "bfa::bfa needs Cairo's headers: ${core_includes}")
endif()
# bfa::viz is there exactly where the bfa under test built the pictures (BFA_VIZ).
set(BFA_CONSUMER_EXPECT_VIZ ON CACHE BOOL "whether bfa::viz must be there")
if(BFA_CONSUMER_EXPECT_VIZ AND NOT TARGET bfa::viz)
  message(FATAL_ERROR "bfa::viz is missing, though bfa was built with the pictures")
elseif(NOT BFA_CONSUMER_EXPECT_VIZ AND TARGET bfa::viz)
  message(FATAL_ERROR "bfa::viz is there, though bfa was built without the pictures")
endif()

add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE bfa::bfa)
if(BFA_CONSUMER_FLAGS)
  separate_arguments(flags UNIX_COMMAND "${BFA_CONSUMER_FLAGS}")
  target_compile_options(consumer PRIVATE ${flags})
  target_link_options(consumer PRIVATE ${flags})
endif()
