# Command-line tests of the real `piazza` program (and of `colmap` reading its output).

function(piazza_cli_test name)
  cmake_parse_arguments(ARG "FAIL" "REGEX" "ARGS" ${ARGN})
  add_test(NAME cli.${name} COMMAND $<TARGET_FILE:piazza> ${ARG_ARGS})
  set_tests_properties(cli.${name} PROPERTIES LABELS cli
                       ENVIRONMENT "PIAZZA_DATA=${CMAKE_CURRENT_BINARY_DIR}/data")
  if(ARG_FAIL)
    set_tests_properties(cli.${name} PROPERTIES WILL_FAIL ON)
  endif()
  if(ARG_REGEX)
    # A failing command must still print the expected message: check it in a second test.
    add_test(NAME cli.${name}.message
      COMMAND ${CMAKE_COMMAND} -DREGEX=${ARG_REGEX} "-DCOMMAND=$<TARGET_FILE:piazza>;${ARG_ARGS}"
              -P ${CMAKE_CURRENT_SOURCE_DIR}/expect_output.cmake)
    set_tests_properties(cli.${name}.message PROPERTIES LABELS cli)
  endif()
endfunction()

piazza_cli_test(help ARGS --help)
piazza_cli_test(version ARGS version REGEX "piazza ${PROJECT_VERSION}")
piazza_cli_test(synth_help ARGS synth --help REGEX "--output")
piazza_cli_test(unknown_subcommand FAIL ARGS frobnicate REGEX "frobnicate")
piazza_cli_test(synth_without_output FAIL ARGS synth REGEX "--output is required")
piazza_cli_test(synth_bad_preset FAIL ARGS synth --output x --preset castle REGEX "castle")
piazza_cli_test(synth_bad_devices FAIL ARGS synth --output x --devices 0 REGEX "devices")
piazza_cli_test(info_missing_model FAIL ARGS info /nonexistent/model REGEX "no COLMAP model")
piazza_cli_test(convert_bad_format FAIL ARGS convert --input a --output b --format ply REGEX "ply")

# A test that runs `script`.cmake with PIAZZA and a work folder of its own.
function(piazza_cli_script_test name script)
  cmake_parse_arguments(ARG "" "TIMEOUT" "LABELS" ${ARGN})
  add_test(NAME cli.${name}
    COMMAND ${CMAKE_COMMAND}
            -DPIAZZA=$<TARGET_FILE:piazza>
            -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/${name}
            -P ${CMAKE_CURRENT_SOURCE_DIR}/${script}.cmake)
  set_tests_properties(cli.${name} PROPERTIES LABELS "${ARG_LABELS}" TIMEOUT ${ARG_TIMEOUT})
endfunction()

# End to end: synthesise a small scene, then check that `colmap model_analyzer` reads the
# true model we wrote and reports the same figures as `piazza info`, in binary and text.
add_test(NAME cli.synth_colmap_roundtrip
  COMMAND ${CMAKE_COMMAND}
          -DPIAZZA=$<TARGET_FILE:piazza>
          -DCOLMAP=${PIAZZA_COLMAP_EXECUTABLE}
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/synth_roundtrip
          -P ${CMAKE_CURRENT_SOURCE_DIR}/synth_colmap_roundtrip.cmake)
set_tests_properties(cli.synth_colmap_roundtrip PROPERTIES LABELS "cli;colmap" TIMEOUT 300)

# Folders given relative to the working directory (with and without a trailing slash).
add_test(NAME cli.reconstruct_relative_folder
  COMMAND ${CMAKE_COMMAND}
          -DPIAZZA=$<TARGET_FILE:piazza>
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/relative_folder
          -P ${CMAKE_CURRENT_SOURCE_DIR}/reconstruct_relative_folder.cmake)
set_tests_properties(cli.reconstruct_relative_folder PROPERTIES LABELS cli TIMEOUT 300)

# A full ring around an object: every pose right, the worst bounded.
piazza_cli_script_test(ring_closes ring_closes LABELS cli TIMEOUT 300)

# The built-in default without a display: `piazza` with no arguments makes the demo scene in
# the data folder and streams its three phones through a loopback hub into one model.
add_test(NAME cli.default_demo
  COMMAND ${CMAKE_COMMAND} -E env --unset=DISPLAY --unset=WAYLAND_DISPLAY
          PIAZZA_DATA=${CMAKE_CURRENT_BINARY_DIR}/default_data $<TARGET_FILE:piazza>)
set_tests_properties(cli.default_demo PROPERTIES LABELS cli TIMEOUT 600
                     PASS_REGULAR_EXPRESSION "registered images: (5[0-9]|60), from 3 devices")

# align, compare and clean with relative paths, and their refusals of bad input.
piazza_cli_script_test(compare_tools compare_tools LABELS cli TIMEOUT 300)

# piazza dense and reconstruct --dense on a small synthetic capture.
add_test(NAME cli.dense_command
  COMMAND ${CMAKE_COMMAND}
          -DPIAZZA=$<TARGET_FILE:piazza>
          -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/dense_command
          -P ${CMAKE_CURRENT_SOURCE_DIR}/dense_command.cmake)
set_tests_properties(cli.dense_command PROPERTIES LABELS "cli;dense" TIMEOUT 600)
