# The Python module `bfa._bfa` (pybind11, for Debian's /usr/bin/python3) and the package
# `bfa` around it (python/bfa/*.py). docs/python.md describes the layout:
#
#   build tree   ${PROJECT_BINARY_DIR}/python/bfa/   the extension and links to python/bfa/*.py
#                (PYTHONPATH=${PROJECT_BINARY_DIR}/python)
#   install      ${CMAKE_INSTALL_PREFIX}/${BFA_PYTHON_INSTALL_DIR}/bfa/
#
# One binding file per concept, named after the header it binds (layout.cpp binds
# include/bfa/layout.hpp, io.cpp the files of include/bfa/io/ and the CLI's episode files),
# with arrays.cpp (array exchange) and module.cpp (PYBIND11_MODULE, calling each file's
# bind_* in order); module.hpp declares them. The CLI's episode files come from
# bfa_episode_files, shared with the CLI, so the module reads what the CLI writes.
set(BFA_PYTHON_EXECUTABLE /usr/bin/python3 CACHE FILEPATH
    "Python interpreter the module is built for (Debian's, with numpy)")
set(BFA_PYTHON_INSTALL_DIR lib/python3/dist-packages CACHE STRING
    "Install directory of the bfa package, relative to CMAKE_INSTALL_PREFIX")

set(Python_EXECUTABLE ${BFA_PYTHON_EXECUTABLE} CACHE FILEPATH "" FORCE)
set(PYBIND11_FINDPYTHON ON)
find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
if(NOT TARGET pybind11::module)
  find_package(pybind11 2.6 CONFIG REQUIRED)
endif()
find_path(BFA_DLPACK_INCLUDE_DIR dlpack/dlpack.h REQUIRED)
if(NOT TARGET CLI11::CLI11)
  find_package(CLI11 CONFIG REQUIRED)
endif()

set(package_dir ${PROJECT_BINARY_DIR}/python/bfa)
pybind11_add_module(bfa_python MODULE
  annotate.cpp
  arrays.cpp
  error.cpp
  heads.cpp
  io.cpp
  layout.cpp
  module.cpp
  pruner.cpp
  selection.cpp
  strategies.cpp
  train.cpp)
# bfa.viz where the pictures are built (BFA_VIZ); otherwise a submodule that says why not.
if(TARGET bfa::viz)
  target_sources(bfa_python PRIVATE viz.cpp)
  target_link_libraries(bfa_python PRIVATE bfa::viz)
else()
  target_sources(bfa_python PRIVATE viz_absent.cpp)
endif()
set_target_properties(bfa_python PROPERTIES
  OUTPUT_NAME _bfa
  LIBRARY_OUTPUT_DIRECTORY ${package_dir}
  UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 6)
target_include_directories(bfa_python PRIVATE
  ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/src/cli ${BFA_DLPACK_INCLUDE_DIR})
target_link_libraries(bfa_python PRIVATE bfa_episode_files bfa::bfa CLI11::CLI11 nlohmann_json::nlohmann_json)
target_compile_options(bfa_python PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra>)

# The pure-Python files, python/bfa/**/*.py (subpackages such as bfa.torch included), each
# linked at its place next to the extension (edits show without a rebuild; a new file is
# picked up at the next build through CONFIGURE_DEPENDS, and a link whose file is gone is
# removed) and installed at the same place under the package.
set(python_source_dir ${PROJECT_SOURCE_DIR}/python/bfa)
file(GLOB_RECURSE bfa_python_sources RELATIVE ${python_source_dir} CONFIGURE_DEPENDS
     ${python_source_dir}/*.py)
file(MAKE_DIRECTORY ${package_dir})
file(GLOB_RECURSE bfa_python_links LIST_DIRECTORIES false ${package_dir}/*.py)
foreach(link IN LISTS bfa_python_links)
  if(IS_SYMLINK ${link} AND NOT EXISTS ${link})
    file(REMOVE ${link})
  endif()
endforeach()
foreach(rel IN LISTS bfa_python_sources)
  get_filename_component(subdir ${rel} DIRECTORY)
  file(MAKE_DIRECTORY ${package_dir}/${subdir})
  file(CREATE_LINK ${python_source_dir}/${rel} ${package_dir}/${rel} SYMBOLIC)
endforeach()

if(BFA_INSTALL)
  install(TARGETS bfa_python LIBRARY DESTINATION ${BFA_PYTHON_INSTALL_DIR}/bfa)
  foreach(rel IN LISTS bfa_python_sources)
    get_filename_component(subdir ${rel} DIRECTORY)
    install(FILES ${python_source_dir}/${rel} DESTINATION ${BFA_PYTHON_INSTALL_DIR}/bfa/${subdir})
  endforeach()
endif()

# The pytest suite (tests/python), run by ctest with the build tree on PYTHONPATH. pytest
# exits 5 when it collects nothing, which ctest counts as a failure.
if(BFA_BUILD_TESTS AND BUILD_TESTING)
  add_test(NAME python.pytest
           COMMAND ${BFA_PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider
                   ${PROJECT_SOURCE_DIR}/tests/python
           WORKING_DIRECTORY ${PROJECT_BINARY_DIR})
  set(python_test_env
      "PYTHONPATH=${PROJECT_BINARY_DIR}/python"
      "BFA_TEST_DATA_DIR=${PROJECT_SOURCE_DIR}/tests/data")
  if(TARGET bfa_cli)
    list(APPEND python_test_env "BFA_CLI=$<TARGET_FILE:bfa_cli>")
  endif()
  set_tests_properties(python.pytest PROPERTIES ENVIRONMENT "${python_test_env}" TIMEOUT 600)
endif()
