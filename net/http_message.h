#pragma once
// Transport-independent HTTP messages, parsers for what arrives in them (request targets,
// multipart/form-data bodies) and a small tar writer for downloads of several files. Pure
// functions of their input: the fuzz target drives them directly.

#include <map>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace piazza::net {

// Malformed input from a client; answered with 400 and the message.
class ParseError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct HttpRequest {
  std::string method;  // "GET", "POST", ...
  std::string target;  // Path and query, e.g. "/api/v1/jobs/3/model?since=7".
  std::map<std::string, std::string> headers;  // Lower-case names.
  std::string body;
  std::string Header(const std::string& lower_name) const;
};

struct HttpResponse {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  // Extra headers.
};

struct Target {
  std::string path;                           // Percent-decoded.
  std::map<std::string, std::string> query;   // Percent-decoded; the last value wins.
  std::vector<std::string> Segments() const;  // Path split at '/', empty parts dropped.
};
// Throws ParseError for a target that is not an absolute path or has bad escapes.
Target ParseTarget(std::string_view target);
std::string PercentDecode(std::string_view text, bool plus_is_space);
// What of a request target may go to the log: the path without its query (a query may carry
// a token), secrets in the path (the code of /invitations/CODE/...) cut to their first four
// characters, bytes outside printable ASCII as '?', at most 120 characters.
std::string LoggablePath(std::string_view target);

struct MultipartPart {
  std::string name;          // From Content-Disposition.
  std::string filename;      // Empty when not a file.
  std::string content_type;  // Empty when not given.
  std::string data;
};
// Parses a multipart/form-data body. `content_type` is the request's Content-Type header,
// which carries the boundary. Throws ParseError saying what is wrong.
std::vector<MultipartPart> ParseMultipart(std::string_view content_type, std::string_view body);
// Builds a multipart/form-data body; returns {content type, body}.
std::pair<std::string, std::string> BuildMultipart(const std::vector<MultipartPart>& parts);

// An uncompressed POSIX (ustar) archive of the given files (name, contents).
std::string MakeTar(const std::vector<std::pair<std::string, std::string>>& files);

}  // namespace piazza::net
