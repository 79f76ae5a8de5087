piazza_add_executable(piazza
  SOURCES
    compare_commands.cc
    gui_command.cc
    hub_commands.cc
    main.cc
    model_commands.cc
    phone_command.cc
    reconstruct_command.cc
    synth_commands.cc
  LIBS
    piazza_compare
    piazza_scene
    piazza_synthetic
    piazza_sfm
    piazza_hub
    piazza_net
    piazza_capture
    piazza_ui
    opencv_videoio
    opencv_imgcodecs
    nlohmann_json::nlohmann_json
    piazza_util
    CLI11::CLI11
    Ceres::ceres
)
target_compile_definitions(piazza PRIVATE PIAZZA_VERSION="${PROJECT_VERSION}")
install(TARGETS piazza RUNTIME DESTINATION bin)
