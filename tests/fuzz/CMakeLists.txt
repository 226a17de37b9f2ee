# libFuzzer harnesses (BFA_BUILD_FUZZ=ON). Needs clang with libFuzzer (Debian: clang,
# libclang-rt-14-dev); scripts/fuzz.sh configures, builds and runs them.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "BFA_BUILD_FUZZ needs clang (libFuzzer): configure with "
                      "-DCMAKE_CXX_COMPILER=clang++, or run scripts/fuzz.sh")
endif()

set(BFA_FUZZ_FLAGS
  -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g)

# The reader's and the text parsers' sources, as the library lists them.
set(safetensors_sources
  ${PROJECT_SOURCE_DIR}/src/io/safetensors.cpp
  ${PROJECT_SOURCE_DIR}/src/io/safetensors_header.cpp
  ${PROJECT_SOURCE_DIR}/src/io/safetensors_dtypes.cpp
  ${PROJECT_SOURCE_DIR}/src/io/safetensors_writer.cpp)
set(annotate_sources
  ${PROJECT_SOURCE_DIR}/src/annotate/patch_labels.cpp
  ${PROJECT_SOURCE_DIR}/src/annotate/view_labels.cpp
  ${PROJECT_SOURCE_DIR}/src/annotate/text_files.cpp
  ${PROJECT_SOURCE_DIR}/src/annotate/episodes.cpp)

# The harness compiles the reader's sources itself rather than linking bfa::bfa, so the
# code under test (and the nlohmann parser it inlines) carries coverage instrumentation
# and sanitizers whatever flags the library is built with.
add_executable(fuzz_safetensors
  fuzz_safetensors.cpp
  ${PROJECT_SOURCE_DIR}/src/io/file.cpp
  ${safetensors_sources})
target_include_directories(fuzz_safetensors PRIVATE ${PROJECT_SOURCE_DIR}/include)
target_link_libraries(fuzz_safetensors PRIVATE
  Eigen3::Eigen nlohmann_json::nlohmann_json bfa_project_options)
target_compile_definitions(fuzz_safetensors PRIVATE ${BFA_ABI_DEFINITIONS})
target_compile_options(fuzz_safetensors PRIVATE ${BFA_FUZZ_FLAGS})
target_link_options(fuzz_safetensors PRIVATE ${BFA_FUZZ_FLAGS})

# The loaders on top of the reader (tokens, scores, heads) and the box/phase text parsers.
add_executable(fuzz_loaders
  fuzz_loaders.cpp
  ${PROJECT_SOURCE_DIR}/src/io/file.cpp
  ${safetensors_sources}
  ${PROJECT_SOURCE_DIR}/src/io/tokens.cpp
  ${PROJECT_SOURCE_DIR}/src/io/weights.cpp
  $<TARGET_OBJECTS:bfa_kernels>)  # the heads' kernels, for the float instantiations
target_compile_definitions(fuzz_loaders PRIVATE BFA_FUZZ_OWN_INSTANTIATIONS=1)
add_executable(fuzz_text
  fuzz_text.cpp
  ${annotate_sources}
  ${PROJECT_SOURCE_DIR}/src/io/file.cpp)
foreach(t fuzz_loaders fuzz_text)
  target_include_directories(${t} PRIVATE ${PROJECT_SOURCE_DIR}/include)
  target_compile_definitions(${t} PRIVATE ${BFA_ABI_DEFINITIONS})
  target_link_libraries(${t} PRIVATE Eigen3::Eigen nlohmann_json::nlohmann_json
                                     Threads::Threads bfa_project_options)
  target_compile_options(${t} PRIVATE ${BFA_FUZZ_FLAGS})
  target_link_options(${t} PRIVATE ${BFA_FUZZ_FLAGS})
endforeach()
