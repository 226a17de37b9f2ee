if(NOT TARGET CLI11::CLI11)
  find_package(CLI11 CONFIG REQUIRED)
endif()

add_executable(bfa_cli main.cpp select_prune.cpp selection_output.cpp eval.cpp
                       annotate_train.cpp viz_cmd.cpp demo.cpp)
set_target_properties(bfa_cli PROPERTIES OUTPUT_NAME bfa)
target_link_libraries(bfa_cli PRIVATE bfa_episode_files bfa::bfa CLI11::CLI11 nlohmann_json::nlohmann_json
                                      bfa_project_options)
# The picture commands draw where bfa::viz is built (BFA_VIZ); otherwise they say why not.
if(TARGET bfa::viz)
  target_link_libraries(bfa_cli PRIVATE bfa::viz)
  target_compile_definitions(bfa_cli PRIVATE BFA_WITH_VIZ=1)
else()
  target_compile_definitions(bfa_cli PRIVATE BFA_WITH_VIZ=0)
endif()
# Every command's file includes CLI11, nlohmann-json and most of bfa's headers, whose
# parsing and inline code cost more than the commands themselves: the seven files compile
# as two unity translation units (the build's two jobs), not seven. The files keep their
# helpers in anonymous namespaces with distinct names, which a unity build needs.
set_target_properties(bfa_cli PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 4)
