piazza_add_executable(piazza
  SOURCES
    main.cc
    model_commands.cc
    reconstruct_command.cc
    synth_commands.cc
  LIBS
    piazza_scene
    piazza_synthetic
    piazza_sfm
    opencv_imgcodecs
    nlohmann_json::nlohmann_json
    piazza_util
    CLI11::CLI11
    Ceres::ceres
)
target_compile_definitions(piazza PRIVATE PIAZZA_VERSION="${PROJECT_VERSION}")
install(TARGETS piazza RUNTIME DESTINATION bin)
