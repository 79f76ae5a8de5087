#pragma once
// One frame as a client uploads it: the image file's bytes and its metadata. Kept apart from
// hub.h so that the protocol's parsers (and their fuzz target) need nothing else of the hub.

#include <cstdint>
#include <optional>
#include <string>

namespace piazza::hub {

struct FrameUpload {
  std::string client_id;  // [A-Za-z0-9._-], 1 to 128 characters.
  int64_t session_id = 0;
  double capture_time = 0;
  std::optional<double> focal_px;
  std::string metadata = "{}";  // The client's JSON, stored as sent.
  std::string bytes;            // JPEG or PNG.
};

}  // namespace piazza::hub
