piazza_add_executable(piazza
  SOURCES
    compare_commands.cc
    dense_command.cc
    gui_command.cc
    hub_commands.cc
    main.cc
    model_commands.cc
    phone_command.cc
    reconstruct_command.cc
    synth_commands.cc
  LIBS
    piazza_compare
    piazza_dense
    piazza_scene
    piazza_synthetic
    piazza_sfm
    piazza_hub
    piazza_net
    piazza_capture
    piazza_image
    nlohmann_json::nlohmann_json
    piazza_util
    CLI11::CLI11
    Ceres::ceres
)
target_compile_definitions(piazza PRIVATE PIAZZA_VERSION="${PROJECT_VERSION}")
# The modules it loads when a command needs them (core/util/module.h) are built with it.
add_dependencies(piazza piazza_gui piazza_video)
install(TARGETS piazza RUNTIME DESTINATION bin)
