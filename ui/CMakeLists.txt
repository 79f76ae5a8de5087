# The desktop application: Qt 6 widgets and the VTK panes, behind the project's own Qt 6
# widget for VTK. The only module that knows Qt Widgets and VTK rendering.
find_package(PkgConfig REQUIRED)
pkg_check_modules(QRENCODE REQUIRED IMPORTED_TARGET libqrencode)

piazza_add_library(piazza_ui
  SOURCES
    cloud_loader.cc
    cloud_loader.h
    dense_pane.cc
    dense_pane.h
    deviation_pane.cc
    deviation_pane.h
    gui.cc
    hub_controller.cc
    hub_controller.h
    main_window.cc
    main_window.h
    palette.cc
    point_cells.cc
    qr_code.cc
    sparse_pane.cc
    sparse_pane.h
    vtk_view.cc
    vtk_view.h
  PUBLIC
    piazza_compare
    piazza_hub
    piazza_sfm
    piazza_scene
    Qt6::Widgets
    ${PIAZZA_VTK_TARGETS}
  PRIVATE
    piazza_net
    piazza_synthetic
    piazza_util
    PkgConfig::QRENCODE
)
set_target_properties(piazza_ui PROPERTIES AUTOMOC ON)
vtk_module_autoinit(TARGETS piazza_ui MODULES ${PIAZZA_VTK_TARGETS})

# What `piazza gui` loads (app/gui_command.cc).
piazza_add_module(gui SOURCES gui_module.cc LIBS piazza_ui)
