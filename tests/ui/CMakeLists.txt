# Desktop app tests, all under Xvfb: off-screen renders of the VTK panes against baselines,
# a GUI test of the whole flow (QTest), and the installed program starting with no arguments.
find_program(PIAZZA_XVFB_RUN xvfb-run)
if(NOT PIAZZA_XVFB_RUN)
  message(WARNING "xvfb-run not found: the desktop app tests are not registered")
  return()
endif()
set(PIAZZA_XVFB ${PIAZZA_XVFB_RUN} -a -s "-screen 0 1600x1000x24")

piazza_add_executable(piazza_render_check
  SOURCES render_check.cc
  LIBS piazza_ui piazza_synthetic Qt6::Widgets)

# piazza_add_render_test(<case>): renders <case> and compares it with baselines/<case>.png;
# a mismatch leaves <case>-candidate.png and <case>-difference.png in render_output/.
# Regenerate a baseline (after checking the candidate by eye) with
#   xvfb-run -a build/dev/tests/ui/piazza_render_check <case> tests/ui/baselines/<case>.png /tmp --update
function(piazza_add_render_test name)
  add_test(NAME render.${name}
    COMMAND ${PIAZZA_XVFB} $<TARGET_FILE:piazza_render_check> ${name}
            ${CMAKE_CURRENT_SOURCE_DIR}/baselines/${name}.png
            ${CMAKE_CURRENT_BINARY_DIR}/render_output)
  set_tests_properties(render.${name} PROPERTIES LABELS render TIMEOUT 300)
endfunction()
piazza_add_render_test(sparse-devices)
piazza_add_render_test(sparse-rgb)
piazza_add_render_test(dense)
add_test(NAME render.widget-hidpi
  COMMAND ${PIAZZA_XVFB} $<TARGET_FILE:piazza_render_check> widget-hidpi)
set_tests_properties(render.widget-hidpi PROPERTIES LABELS render TIMEOUT 300
  ENVIRONMENT "QT_SCALE_FACTOR=2")

piazza_add_executable(piazza_gui_test
  SOURCES gui_test.cc
  LIBS piazza_ui piazza_hub piazza_dense piazza_synthetic Qt6::Widgets Qt6::Test)
set_target_properties(piazza_gui_test PROPERTIES AUTOMOC ON)
add_test(NAME gui.main_window COMMAND ${PIAZZA_XVFB} $<TARGET_FILE:piazza_gui_test>)
# QtTest's own limit per test function (300 s by default) is raised: streamIntoWindow takes
# 250-360 s on two cores when heavy tests run beside it; ctest's TIMEOUT still bounds it
# (the whole test took 1176 s once on a loaded machine, before its live dense maps were made
# smaller).
set_tests_properties(gui.main_window PROPERTIES LABELS gui TIMEOUT 1800
  ENVIRONMENT "XDG_CONFIG_HOME=${CMAKE_CURRENT_BINARY_DIR}/gui_config;QTEST_FUNCTION_TIMEOUT=900000")

# The installed program, started with no arguments, shows its main window.
add_test(NAME gui.installed_starts
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/installed_starts.sh ${PROJECT_BINARY_DIR}
          ${CMAKE_CURRENT_BINARY_DIR}/installed ${PIAZZA_XVFB_RUN})
set_tests_properties(gui.installed_starts PROPERTIES LABELS gui TIMEOUT 300)
