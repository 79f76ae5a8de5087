#include "net/request_parsing.h"

#include <cmath>

namespace piazza::net {

using nlohmann::json;

const json& Field(const json& object, const char* name) {
  if (!object.contains(name)) throw ParseError(std::string("missing field '") + name + "'");
  return object[name];
}

std::string StringField(const json& object, const char* name) {
  const json& value = Field(object, name);
  if (!value.is_string()) throw ParseError(std::string("field '") + name + "' must be a string");
  return value.get<std::string>();
}

std::string OptionalString(const json& object, const char* name) {
  return object.contains(name) ? StringField(object, name) : std::string();
}

int64_t IntegerField(const json& object, const char* name) {
  const json& value = Field(object, name);
  if (!value.is_number_integer()) {
    throw ParseError(std::string("field '") + name + "' must be an integer");
  }
  return value.get<int64_t>();
}

double NumberField(const json& object, const char* name) {
  const json& value = Field(object, name);
  if (!value.is_number() || !std::isfinite(value.get<double>())) {
    throw ParseError(std::string("field '") + name + "' must be a finite number");
  }
  return value.get<double>();
}

namespace {

void CheckVector3(const json& value, const std::string& what) {
  if (!value.is_array() || value.size() != 3) throw ParseError(what + " must be [x, y, z]");
  for (const json& v : value) {
    if (!v.is_number() || !std::isfinite(v.get<double>())) {
      throw ParseError(what + " must hold finite numbers");
    }
  }
}

}  // namespace

void CheckJsonShape(std::string_view body) {
  if (body.size() > kMaxJsonBytes) {
    throw ParseError("the JSON is " + std::to_string(body.size()) + " bytes; at most " +
                     std::to_string(kMaxJsonBytes) + " are accepted");
  }
  // One pass, no recursion: the depth of brackets outside strings.
  int depth = 0;
  bool in_string = false, escaped = false;
  for (const char c : body) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > kMaxJsonDepth) {
        throw ParseError("the JSON is nested deeper than " + std::to_string(kMaxJsonDepth) +
                         " levels");
      }
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
}

nlohmann::json ParseJsonObject(const std::string& body) {
  CheckJsonShape(body);  // Parsing, printing and freeing a deep document recurse.
  json parsed = json::parse(body, nullptr, false);
  if (parsed.is_discarded()) throw ParseError("the body is not valid JSON");
  if (!parsed.is_object()) throw ParseError("the body must be a JSON object");
  return parsed;
}

hub::FrameUpload ParseFrameUpload(const std::vector<MultipartPart>& parts) {
  const MultipartPart* metadata = nullptr;
  const MultipartPart* image = nullptr;
  for (const MultipartPart& part : parts) {
    if (part.name == "metadata") metadata = &part;
    if (part.name == "image") image = &part;
  }
  if (!metadata) throw ParseError("the upload has no 'metadata' part");
  if (!image) throw ParseError("the upload has no 'image' part");
  const json meta = ParseJsonObject(metadata->data);
  hub::FrameUpload upload;
  upload.client_id = StringField(meta, "frame_id");
  upload.session_id = IntegerField(meta, "session");
  upload.capture_time = meta.contains("capture_time") ? NumberField(meta, "capture_time") : 0.0;
  if (meta.contains("focal_px")) {
    upload.focal_px = NumberField(meta, "focal_px");
    if (*upload.focal_px <= 0) throw ParseError("field 'focal_px' must be positive");
  }
  if (meta.contains("gravity")) CheckVector3(meta["gravity"], "field 'gravity'");
  if (meta.contains("accelerometer")) {
    const json& samples = meta["accelerometer"];
    if (!samples.is_array() || samples.size() > 10000) {
      throw ParseError("field 'accelerometer' must be an array of at most 10000 samples");
    }
    for (const json& sample : samples) CheckVector3(sample, "each accelerometer sample");
  }
  upload.metadata = meta.dump();
  upload.bytes = image->data;
  return upload;
}

}  // namespace piazza::net
