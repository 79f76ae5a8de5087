#include "net/http_message.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstring>
#include <random>

namespace piazza::net {
namespace {

std::string Lower(std::string_view text) {
  std::string lower(text);
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return lower;
}

std::string_view Trim(std::string_view text) {
  while (!text.empty() && (text.front() == ' ' || text.front() == '\t')) text.remove_prefix(1);
  while (!text.empty() && (text.back() == ' ' || text.back() == '\t' || text.back() == '\r')) {
    text.remove_suffix(1);
  }
  return text;
}

// The value of parameter `key` in a header such as `form-data; name="image"; filename="a.jpg"`.
std::string HeaderParameter(std::string_view header, std::string_view key) {
  size_t pos = 0;
  while (pos < header.size()) {
    size_t end = pos;
    bool quoted = false;
    while (end < header.size() && (quoted || header[end] != ';')) {
      if (header[end] == '"') quoted = !quoted;
      ++end;
    }
    std::string_view item = Trim(header.substr(pos, end - pos));
    const size_t equals = item.find('=');
    if (equals != std::string_view::npos && Lower(Trim(item.substr(0, equals))) == key) {
      std::string_view value = Trim(item.substr(equals + 1));
      if (value.size() >= 2 && value.front() == '"' && value.back() == '"') {
        value = value.substr(1, value.size() - 2);
      }
      return std::string(value);
    }
    pos = end + 1;
  }
  return {};
}

int HexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

std::string HttpRequest::Header(const std::string& lower_name) const {
  const auto it = headers.find(lower_name);
  return it == headers.end() ? std::string() : it->second;
}

std::vector<std::string> Target::Segments() const {
  std::vector<std::string> segments;
  size_t pos = 0;
  while (pos <= path.size()) {
    const size_t end = std::min(path.find('/', pos), path.size());
    if (end > pos) segments.push_back(path.substr(pos, end - pos));
    pos = end + 1;
  }
  return segments;
}

std::string PercentDecode(std::string_view text, bool plus_is_space) {
  std::string out;
  out.reserve(text.size());
  for (size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '%') {
      if (i + 2 >= text.size()) {
        throw ParseError("truncated percent escape in the request target");
      }
      const int high = HexValue(text[i + 1]), low = HexValue(text[i + 2]);
      if (high < 0 || low < 0) throw ParseError("bad percent escape in the request target");
      out.push_back(static_cast<char>(high * 16 + low));
      i += 2;
    } else if (plus_is_space && text[i] == '+') {
      out.push_back(' ');
    } else {
      out.push_back(text[i]);
    }
  }
  return out;
}

Target ParseTarget(std::string_view target) {
  if (target.empty() || target.front() != '/') {
    throw ParseError("the request target must be an absolute path");
  }
  Target parsed;
  const size_t question = target.find('?');
  parsed.path = PercentDecode(target.substr(0, question), false);
  if (question == std::string_view::npos) return parsed;
  std::string_view query = target.substr(question + 1);
  while (!query.empty()) {
    const size_t amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    if (!item.empty()) {
      const size_t equals = item.find('=');
      const std::string key = PercentDecode(item.substr(0, equals), true);
      parsed.query[key] = equals == std::string_view::npos
                              ? std::string()
                              : PercentDecode(item.substr(equals + 1), true);
    }
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return parsed;
}

std::string LoggablePath(std::string_view target) {
  std::string_view path = target.substr(0, target.find('?'));
  std::string out;
  constexpr std::string_view kSecretAfter = "/invitations/";
  const size_t secret = path.find(kSecretAfter);
  if (secret != std::string_view::npos) {
    const size_t begin = secret + kSecretAfter.size();
    const size_t end = std::min(path.find('/', begin), path.size());
    out = std::string(path.substr(0, std::min(end, begin + 4)));
    if (end > begin + 4) out += "...";
    out += path.substr(end);
  } else {
    out = std::string(path);
  }
  for (char& c : out) {
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7e) c = '?';
  }
  if (out.size() > 120) out = out.substr(0, 117) + "...";
  return out;
}

std::vector<MultipartPart> ParseMultipart(std::string_view content_type, std::string_view body) {
  if (Lower(Trim(content_type.substr(0, content_type.find(';')))) != "multipart/form-data") {
    throw ParseError("expected Content-Type multipart/form-data");
  }
  const std::string boundary = HeaderParameter(content_type, "boundary");
  if (boundary.empty() || boundary.size() > 70) {
    throw ParseError("the multipart Content-Type has no valid boundary");
  }
  const std::string delimiter = "--" + boundary;
  size_t pos = body.find(delimiter);
  if (pos == std::string_view::npos) throw ParseError("the multipart body has no boundary line");
  std::vector<MultipartPart> parts;
  while (true) {
    pos += delimiter.size();
    if (body.substr(pos, 2) == "--") return parts;  // Closing delimiter.
    if (body.substr(pos, 2) != "\r\n") throw ParseError("malformed multipart boundary line");
    pos += 2;
    const size_t headers_end = body.find("\r\n\r\n", pos);
    if (headers_end == std::string_view::npos) {
      throw ParseError("a multipart part has no end of headers");
    }
    MultipartPart part;
    std::string_view headers = body.substr(pos, headers_end - pos);
    while (!headers.empty()) {
      const size_t eol = headers.find("\r\n");
      const std::string_view line = headers.substr(0, eol);
      const size_t colon = line.find(':');
      if (colon == std::string_view::npos) throw ParseError("malformed multipart part header");
      const std::string name = Lower(Trim(line.substr(0, colon)));
      const std::string_view value = Trim(line.substr(colon + 1));
      if (name == "content-disposition") {
        part.name = HeaderParameter(value, "name");
        part.filename = HeaderParameter(value, "filename");
      } else if (name == "content-type") {
        part.content_type = std::string(value);
      }
      if (eol == std::string_view::npos) break;
      headers.remove_prefix(eol + 2);
    }
    if (part.name.empty()) throw ParseError("a multipart part has no name");
    const size_t data_begin = headers_end + 4;
    const size_t next = body.find("\r\n" + delimiter, data_begin);
    if (next == std::string_view::npos) {
      throw ParseError("the multipart body is truncated (no closing boundary)");
    }
    part.data = std::string(body.substr(data_begin, next - data_begin));
    parts.push_back(std::move(part));
    if (parts.size() > 64) throw ParseError("too many multipart parts");
    pos = next + 2;
  }
}

std::pair<std::string, std::string> BuildMultipart(const std::vector<MultipartPart>& parts) {
  static thread_local std::mt19937_64 random{std::random_device{}()};
  std::string boundary;
  for (size_t attempt = 0;; ++attempt) {
    char buffer[40];
    std::snprintf(buffer, sizeof buffer, "piazza-%016llx",
                  static_cast<unsigned long long>(random()));
    boundary = buffer;
    bool clash = false;
    for (const MultipartPart& part : parts) clash |= part.data.find(boundary) != std::string::npos;
    if (!clash || attempt > 8) break;
  }
  std::string body;
  for (const MultipartPart& part : parts) {
    body += "--" + boundary + "\r\nContent-Disposition: form-data; name=\"" + part.name + "\"";
    if (!part.filename.empty()) body += "; filename=\"" + part.filename + "\"";
    body += "\r\n";
    if (!part.content_type.empty()) body += "Content-Type: " + part.content_type + "\r\n";
    body += "\r\n" + part.data + "\r\n";
  }
  body += "--" + boundary + "--\r\n";
  return {"multipart/form-data; boundary=" + boundary, std::move(body)};
}

std::string MakeTar(const std::vector<std::pair<std::string, std::string>>& files) {
  std::string tar;
  for (const auto& [name, contents] : files) {
    char header[512] = {};
    std::strncpy(header, name.c_str(), 99);
    std::snprintf(header + 100, 8, "%07o", 0644);
    std::snprintf(header + 108, 8, "%07o", 0);
    std::snprintf(header + 116, 8, "%07o", 0);
    std::snprintf(header + 124, 12, "%011llo", static_cast<unsigned long long>(contents.size()));
    std::snprintf(header + 136, 12, "%011o", 0);
    header[156] = '0';
    std::memcpy(header + 257, "ustar", 6);
    std::memcpy(header + 263, "00", 2);
    std::memset(header + 148, ' ', 8);
    unsigned checksum = 0;
    for (const char c : header) checksum += static_cast<unsigned char>(c);
    std::snprintf(header + 148, 8, "%06o", checksum);
    tar.append(header, sizeof header);
    tar += contents;
    tar.append((512 - contents.size() % 512) % 512, '\0');
  }
  tar.append(1024, '\0');
  return tar;
}

}  // namespace piazza::net
