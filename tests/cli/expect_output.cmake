# Runs COMMAND (a list) and fails unless its combined output matches REGEX.
list(GET COMMAND 0 program)
list(SUBLIST COMMAND 1 -1 arguments)
execute_process(COMMAND ${program} ${arguments} OUTPUT_VARIABLE out ERROR_VARIABLE err
                RESULT_VARIABLE status)
if(NOT "${out}${err}" MATCHES "${REGEX}")
  message(FATAL_ERROR "output does not match '${REGEX}' (exit ${status}):\n${out}${err}")
endif()
