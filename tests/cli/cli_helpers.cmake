# Helpers of the command-line test scripts (include()d by them).

# Runs a command in `dir`; stops the test with its output when it fails. Sets `output`.
function(run dir)
  execute_process(COMMAND ${ARGN} WORKING_DIRECTORY ${dir} OUTPUT_VARIABLE out
                  ERROR_VARIABLE err RESULT_VARIABLE status)
  if(NOT status EQUAL 0)
    message(FATAL_ERROR "failed (${status}): ${ARGN}\n${out}\n${err}")
  endif()
  set(output "${out}${err}" PARENT_SCOPE)
endfunction()

# Runs a command in `dir` that must fail with output matching `regex`.
function(expect_failure dir regex)
  execute_process(COMMAND ${ARGN} WORKING_DIRECTORY ${dir} OUTPUT_VARIABLE out
                  ERROR_VARIABLE err RESULT_VARIABLE status)
  if(status EQUAL 0)
    message(FATAL_ERROR "expected a failure: ${ARGN}\n${out}\n${err}")
  endif()
  if(NOT "${out}${err}" MATCHES "${regex}")
    message(FATAL_ERROR "expected '${regex}' from: ${ARGN}\n${out}\n${err}")
  endif()
endfunction()
