# libFuzzer targets (configure with the `fuzz` preset, which uses clang and instruments every
# library; see cmake/PiazzaCompiler.cmake). Each reads what a client or a file could hand the
# hub; their seed corpora are in tests/fuzz/corpus/<target>, and packaging/test.sh runs each
# for a bounded time.
function(piazza_add_fuzzer name)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  add_executable(${name} ${name}.cc fuzz_files.h)
  target_include_directories(${name} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(${name} PRIVATE ${PIAZZA_WARNING_FLAGS})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${name} PRIVATE ${ARG_LIBS})
endfunction()

# The hub's request parsing: target, multipart, frame metadata, JSON bodies (its two sources
# only, not the whole network library).
piazza_add_fuzzer(fuzz_request LIBS nlohmann_json::nlohmann_json)
target_sources(fuzz_request PRIVATE ${PROJECT_SOURCE_DIR}/net/http_message.cc
                                    ${PROJECT_SOURCE_DIR}/net/request_parsing.cc)
# Point clouds: PLY (ASCII and binary) and XYZ text.
piazza_add_fuzzer(fuzz_ply LIBS piazza_scene)
# COLMAP models, text and binary.
piazza_add_fuzzer(fuzz_colmap LIBS piazza_scene)
# The EXIF block of a JPEG.
piazza_add_fuzzer(fuzz_exif LIBS piazza_scene)
# The engine's checkpoints (state and features files).
piazza_add_fuzzer(fuzz_checkpoint LIBS piazza_sfm)
