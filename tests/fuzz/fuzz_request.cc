// libFuzzer target for what the hub parses from clients: request targets, multipart bodies,
// frame metadata and JSON bodies. Input layout: the first line is the request target, the
// second the Content-Type header, the rest the body. Any outcome but a ParseError (or a
// clean parse) is a bug: a crash, a sanitizer report or another exception type.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "net/http_message.h"
#include "net/request_parsing.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const size_t first = input.find('\n');
  const std::string_view target = input.substr(0, first);
  std::string_view rest =
      first == std::string_view::npos ? std::string_view() : input.substr(first + 1);
  const size_t second = rest.find('\n');
  const std::string_view content_type = rest.substr(0, second);
  const std::string_view body =
      second == std::string_view::npos ? std::string_view() : rest.substr(second + 1);
  try {
    const piazza::net::Target parsed = piazza::net::ParseTarget(target);
    (void)parsed.Segments();
  } catch (const piazza::net::ParseError&) {
  }
  try {
    const auto parts = piazza::net::ParseMultipart(content_type, body);
    (void)piazza::net::ParseFrameUpload(parts);
  } catch (const piazza::net::ParseError&) {
  }
  try {
    (void)piazza::net::ParseJsonObject(std::string(body));
  } catch (const piazza::net::ParseError&) {
  }
  return 0;
}
