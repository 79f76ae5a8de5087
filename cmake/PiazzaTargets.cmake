# Helpers that give every Piazza target the same shape.

# piazza_add_library(<name> SOURCES ... [PUBLIC ...] [PRIVATE ...])
# One static library per module; includes are from the repository root
# (#include "core/util/check.h"); PUBLIC/PRIVATE links show the dependency ladder.
function(piazza_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;PUBLIC;PRIVATE" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC "${PROJECT_SOURCE_DIR}")
  target_compile_options(${name} PRIVATE ${PIAZZA_WARNING_FLAGS})
  target_link_libraries(${name} PUBLIC ${ARG_PUBLIC} PRIVATE ${ARG_PRIVATE})
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

# piazza_add_module(<name> SOURCES ... [LIBS ...])
# A part only some commands need, loaded when first used (core/util/module.h):
# libpiazza_<name>.so, built beside the piazza program and installed in lib/piazza.
set(PIAZZA_MODULE_OUTPUT_DIR "${PROJECT_BINARY_DIR}/app")
function(piazza_add_module name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_library(piazza_${name} MODULE ${ARG_SOURCES})
  target_include_directories(piazza_${name} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(piazza_${name} PRIVATE ${PIAZZA_WARNING_FLAGS})
  target_link_libraries(piazza_${name} PRIVATE ${ARG_LIBS})
  # Only the entry points (marked visibility default) are exported; a module's own copy of
  # the project's static libraries stays private to it.
  set_target_properties(piazza_${name} PROPERTIES
    LIBRARY_OUTPUT_DIRECTORY "${PIAZZA_MODULE_OUTPUT_DIR}"
    CXX_VISIBILITY_PRESET hidden
    VISIBILITY_INLINES_HIDDEN ON)
  target_link_options(piazza_${name} PRIVATE "LINKER:--exclude-libs,ALL")
  if(NOT PIAZZA_SANITIZE AND NOT PIAZZA_FUZZ)
    # Every symbol resolved at link time (sanitizer runtimes live in the program instead).
    target_link_options(piazza_${name} PRIVATE "LINKER:--no-undefined")
  endif()
  install(TARGETS piazza_${name} LIBRARY DESTINATION lib/piazza)
  set_property(GLOBAL APPEND PROPERTY PIAZZA_MODULES piazza_${name})
endfunction()

# piazza_add_executable(<name> SOURCES ... [LIBS ...])
function(piazza_add_executable name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_include_directories(${name} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(${name} PRIVATE ${PIAZZA_WARNING_FLAGS})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS})
endfunction()

# piazza_add_gtest(<name> SOURCES ... [LIBS ...] [LABELS ...])
# A GoogleTest executable whose tests are registered one by one with CTest. The
# environment variable PIAZZA_DATASETS points tests at ../shared/datasets.
# SERIAL: the tests run alone (ctest -j runs nothing beside them), for end-to-end tests of
# several processes whose timing a second heavy test on a 2-core machine would distort.
function(piazza_add_gtest name)
  cmake_parse_arguments(ARG "SERIAL" "" "SOURCES;LIBS;LABELS" ${ARGN})
  piazza_add_executable(${name} SOURCES ${ARG_SOURCES} LIBS ${ARG_LIBS} GTest::gtest GTest::gtest_main)
  set(serial)
  if(ARG_SERIAL)
    set(serial RUN_SERIAL TRUE)
  endif()
  gtest_discover_tests(${name}
    DISCOVERY_TIMEOUT 60
    # gtest_discover_tests writes each list item as its own word, so every property value
    # here must be a single item: one variable in ENVIRONMENT, the next one set through
    # ENVIRONMENT_MODIFICATION.
    PROPERTIES ${serial}
               LABELS "${ARG_LABELS}"
               ENVIRONMENT "PIAZZA_DATASETS=${PIAZZA_DATASETS_DIR}"
               ENVIRONMENT_MODIFICATION "PIAZZA_MODULE_DIR=set:${PIAZZA_MODULE_OUTPUT_DIR}")
endfunction()
