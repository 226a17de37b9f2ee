if(NOT TARGET CLI11::CLI11)
  find_package(CLI11 CONFIG REQUIRED)
endif()

add_executable(bfa_cli main.cpp select_prune.cpp selection_output.cpp eval.cpp
                       annotate_train.cpp episode_files.cpp viz_cmd.cpp demo.cpp)
set_target_properties(bfa_cli PROPERTIES OUTPUT_NAME bfa)
target_link_libraries(bfa_cli PRIVATE bfa::bfa bfa::viz CLI11::CLI11 nlohmann_json::nlohmann_json
                                      bfa_project_options)
