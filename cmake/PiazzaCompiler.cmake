# Compiler set-up shared by every Piazza target: ccache, sanitizers, warning flags.

find_program(PIAZZA_CCACHE ccache)
if(PIAZZA_CCACHE)
  set(CMAKE_C_COMPILER_LAUNCHER "${PIAZZA_CCACHE}")
  set(CMAKE_CXX_COMPILER_LAUNCHER "${PIAZZA_CCACHE}")
endif()

# The fuzz preset instruments every library for libFuzzer's coverage and for ASan + UBSan;
# the fuzz targets add libFuzzer's main (tests/fuzz).
if(PIAZZA_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

if(PIAZZA_SANITIZE)
  list(JOIN PIAZZA_SANITIZE "," _piazza_sanitizers)
  add_compile_options(-fsanitize=${_piazza_sanitizers} -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${_piazza_sanitizers})
endif()

# Warnings for Piazza's own code only; third-party headers come in as SYSTEM includes
# through their imported targets.
set(PIAZZA_WARNING_FLAGS -Wall -Wextra -Wpedantic -Wnon-virtual-dtor)
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  list(APPEND PIAZZA_WARNING_FLAGS -Wshadow-uncaptured-local)
else()
  # -Wrestrict: GCC 12 at -O3 (the release preset) reports overlapping memcpy inside
  # libstdc++'s std::string operator+ where there is none (GCC bug 105329).
  list(APPEND PIAZZA_WARNING_FLAGS -Wshadow=local -Wno-restrict)
endif()
if(PIAZZA_WERROR)
  list(APPEND PIAZZA_WARNING_FLAGS -Werror)
endif()
