#pragma once
// Parsing of what clients send in request bodies: JSON objects with typed fields, and frame
// uploads (multipart parts "metadata" and "image"). Pure functions: the fuzz target drives
// them with arbitrary bytes. Every failure is a ParseError naming the field.

#include <nlohmann/json.hpp>

#include <string>
#include <string_view>
#include <vector>

#include "core/hub/frame_upload.h"
#include "net/http_message.h"

namespace piazza::net {

// Limits of every JSON document a client sends (bodies and the upload's metadata part).
inline constexpr size_t kMaxJsonBytes = 1u << 20;
inline constexpr int kMaxJsonDepth = 32;
// Throws ParseError for a document over kMaxJsonBytes or nested deeper than kMaxJsonDepth
// (checked without recursion, before anything parses it).
void CheckJsonShape(std::string_view body);
// Parses a JSON body into an object; throws ParseError for malformed JSON or a non-object,
// and as CheckJsonShape.
nlohmann::json ParseJsonObject(const std::string& body);
// Parses an upload's multipart parts ("metadata": JSON, "image": the file) into a
// FrameUpload. Throws ParseError naming the missing or malformed field.
hub::FrameUpload ParseFrameUpload(const std::vector<MultipartPart>& parts);

const nlohmann::json& Field(const nlohmann::json& object, const char* name);
std::string StringField(const nlohmann::json& object, const char* name);
std::string OptionalString(const nlohmann::json& object, const char* name);  // "" when absent.
int64_t IntegerField(const nlohmann::json& object, const char* name);
double NumberField(const nlohmann::json& object, const char* name);  // Finite.

}  // namespace piazza::net
