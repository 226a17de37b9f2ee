# ctest driver of one consumer build: configure, build and run tests/cmake/consumer.
# -DMODE=package|subdirectory -DSOURCE=... -DWORK=... [-DPREFIX=...] [-DBFA_SOURCE_DIR=...]
# [-DFLAGS=<program flags>] [-DLIB_FLAGS=<library flags, subdirectory mode>]
# [-DVIZ=<BFA_VIZ of the bfa added, subdirectory mode: ON or OFF as the build under test>]
# [-DEXPECT_VIZ=<whether bfa::viz is there>]
file(REMOVE_RECURSE ${WORK})
# Debug with line tables only (-g1): enough for a sanitizer report, cheaper to build.
set(args -S ${SOURCE} -B ${WORK} -DBFA_CONSUMER_MODE=${MODE} -DCMAKE_BUILD_TYPE=Debug
    -DCMAKE_CXX_FLAGS_DEBUG=-g1
    "-DBFA_CONSUMER_FLAGS=${FLAGS}" "-DBFA_CONSUMER_LIB_FLAGS=${LIB_FLAGS}")
if(DEFINED EXPECT_VIZ)
  list(APPEND args -DBFA_CONSUMER_EXPECT_VIZ=${EXPECT_VIZ})
endif()
if(MODE STREQUAL "package")
  list(APPEND args -DCMAKE_PREFIX_PATH=${PREFIX})
else()
  list(APPEND args -DBFA_SOURCE_DIR=${BFA_SOURCE_DIR})
  if(DEFINED VIZ)
    list(APPEND args -DBFA_VIZ=${VIZ})
  endif()
endif()
foreach(step IN ITEMS configure build run)
  if(step STREQUAL "configure")
    execute_process(COMMAND ${CMAKE_COMMAND} ${args} RESULT_VARIABLE rc)
  elseif(step STREQUAL "build")
    # Only the program and what it links (not bfa::viz): the test is about the ABI.
    execute_process(COMMAND ${CMAKE_COMMAND} --build ${WORK} --target consumer --parallel 2
                    RESULT_VARIABLE rc)
  else()
    execute_process(COMMAND ${WORK}/consumer RESULT_VARIABLE rc)
  endif()
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "consumer (${MODE}) failed at ${step}: ${rc}")
  endif()
endforeach()
