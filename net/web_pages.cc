#include "net/web_pages.h"

#include <unistd.h>

#include <array>
#include <climits>
#include <string>

#include "core/util/file.h"

namespace piazza::net {
namespace {

namespace fs = std::filesystem;

constexpr const char* kPageSecurityPolicy =
    "default-src 'none'; script-src 'self'; worker-src 'self'; style-src 'self'; "
    "img-src 'self' data: blob:; media-src 'self' blob: mediastream:; connect-src 'self'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'";
// The selector worker: OpenCV.js builds its bindings with new Function(), so it needs eval;
// in return it may fetch nothing and open no socket.
constexpr const char* kWorkerSecurityPolicy =
    "default-src 'none'; script-src 'self' 'unsafe-eval' 'wasm-unsafe-eval'";

const char* ContentType(const std::string& extension) {
  static const std::array<std::pair<const char*, const char*>, 9> kTypes = {{
      {".html", "text/html; charset=utf-8"},
      {".js", "text/javascript; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},
      {".json", "application/json"},
      {".png", "image/png"},
      {".svg", "image/svg+xml"},
      {".wasm", "application/wasm"},
      {".map", "application/json"},
      {".txt", "text/plain; charset=utf-8"},
  }};
  for (const auto& [ext, type] : kTypes) {
    if (extension == ext) return type;
  }
  return nullptr;
}

bool IsAssetName(const std::string& name) {
  return !name.empty() && name.size() <= 100 && name[0] != '.' &&
         name.find_first_not_of(
             "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-") ==
             std::string::npos;
}

HttpResponse NotFound(const std::string& message) {
  HttpResponse response;
  response.status = 404;
  response.content_type = "text/plain; charset=utf-8";
  response.body = message + "\n";
  return response;
}

}  // namespace

std::optional<HttpResponse> WebPages::Serve(const Target& target) const {
  const std::vector<std::string> segments = target.Segments();
  std::string file;
  if (segments.empty() || (segments.size() == 2 && segments[0] == "jobs" &&
                           segments[1].find_first_not_of("0123456789") == std::string::npos)) {
    file = "viewer.html";
  } else if (segments.size() == 1 && (segments[0] == "capture" || segments[0] == "join")) {
    file = "capture.html";  // /join: the address older QR codes opened.
  } else if (segments.size() == 1 && segments[0] == "invite") {
    file = "viewer.html";  // Accepts the invitation in the fragment after a log-in.
  } else if (segments.size() == 2 && segments[0] == "assets" && IsAssetName(segments[1])) {
    file = "assets/" + segments[1];
  } else if (segments.size() == 1 && segments[0] == "favicon.ico") {
    return NotFound("no icon");
  } else {
    return std::nullopt;
  }
  const fs::path path = root_ / file;
  const char* type = ContentType(path.extension().string());
  std::error_code error;
  if (root_.empty() || !type || !fs::is_regular_file(path, error)) {
    if (file.rfind("assets/", 0) == 0) return NotFound("no such file: /" + file);
    return NotFound(
        "The hub's web pages are not built. Build the 'piazza_web' target (it needs node and "
        "npm, installed by packaging/install-deps.sh) or start piazza serve --web-root DIR.");
  }
  HttpResponse response;
  response.status = 200;
  response.content_type = type;
  response.body = ReadFileToString(path);
  const bool worker = path.filename() == "selector-worker.js";
  response.headers.emplace_back("Content-Security-Policy",
                                worker ? kWorkerSecurityPolicy : kPageSecurityPolicy);
  response.headers.emplace_back("X-Content-Type-Options", "nosniff");
  response.headers.emplace_back("Referrer-Policy", "no-referrer");
  response.headers.emplace_back("Cache-Control", "no-cache");
  return response;
}

fs::path DefaultWebRoot() {
  std::array<char, PATH_MAX> buffer{};
  const ssize_t n = ::readlink("/proc/self/exe", buffer.data(), buffer.size() - 1);
  if (n <= 0) return {};
  const fs::path dir = fs::path(std::string(buffer.data(), static_cast<size_t>(n))).parent_path();
  std::error_code error;
  for (const fs::path& candidate : {dir / "web", dir.parent_path() / "share" / "piazza" / "web"}) {
    if (fs::is_regular_file(candidate / "capture.html", error)) return candidate;
  }
  return {};
}

}  // namespace piazza::net
