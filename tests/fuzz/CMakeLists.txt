# libFuzzer target for the hub's request parsing (configure with the `fuzz` preset, which
# uses clang). It compiles the parsers from source, so it needs no other Piazza library.
add_executable(fuzz_request
  fuzz_request.cc
  ${PROJECT_SOURCE_DIR}/net/http_message.cc
  ${PROJECT_SOURCE_DIR}/net/request_parsing.cc)
target_include_directories(fuzz_request PRIVATE "${PROJECT_SOURCE_DIR}")
target_compile_options(fuzz_request PRIVATE ${PIAZZA_WARNING_FLAGS} -fsanitize=fuzzer,address,undefined)
target_link_options(fuzz_request PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_libraries(fuzz_request PRIVATE nlohmann_json::nlohmann_json)
