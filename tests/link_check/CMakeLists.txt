# Proves that Qt6, VTK and PCL link into one program with no Qt5 library loaded (the traps
# handled in cmake/PiazzaDependencies.cmake), and that the program runs: it renders a VTK
# scene off-screen into a QImage and runs a PCL k-d tree query.
piazza_add_executable(piazza_link_check
  SOURCES link_check.cc
  LIBS Qt6::Widgets Qt6::OpenGLWidgets ${PIAZZA_VTK_TARGETS} ${PIAZZA_PCL_TARGETS})
vtk_module_autoinit(TARGETS piazza_link_check MODULES ${PIAZZA_VTK_TARGETS})

add_test(NAME link_check.no_qt5
  COMMAND ${CMAKE_COMMAND} -DBINARY=$<TARGET_FILE:piazza_link_check>
          -P ${CMAKE_CURRENT_SOURCE_DIR}/check_no_qt5.cmake)
find_program(PIAZZA_XVFB_RUN xvfb-run)
if(PIAZZA_XVFB_RUN)
  add_test(NAME link_check.run
    COMMAND ${PIAZZA_XVFB_RUN} -a -s "-screen 0 640x480x24" $<TARGET_FILE:piazza_link_check>)
  set_tests_properties(link_check.run PROPERTIES LABELS render TIMEOUT 120)
endif()
