cmake_minimum_required(VERSION 3.25)

# C is enabled because VTK's CMake config asks for MPI::MPI_C (see cmake/PiazzaDependencies.cmake).
project(Piazza VERSION 0.1.0 DESCRIPTION "Collaborative 3D reconstruction from phones"
        LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(PIAZZA_WERROR "Treat warnings in Piazza's own code as errors" OFF)
option(PIAZZA_BUILD_TESTS "Build the test suite" ON)
option(PIAZZA_WEB "Build the hub's web pages (needs node and npm)" ON)
option(PIAZZA_FUZZ "Build the libFuzzer targets (clang only; see the fuzz preset)" OFF)
set(PIAZZA_SANITIZE "" CACHE STRING "Sanitizers to enable, e.g. address;undefined")

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(PiazzaCompiler)
include(PiazzaDependencies)
include(PiazzaTargets)

add_subdirectory(core)
add_subdirectory(net)
add_subdirectory(ui)
add_subdirectory(app)
if(PIAZZA_WEB)
  add_subdirectory(resources)
endif()
if(NOT PIAZZA_FUZZ)
  add_subdirectory(packaging)
endif()

if(PIAZZA_FUZZ)
  add_subdirectory(tests/fuzz)
elseif(PIAZZA_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
