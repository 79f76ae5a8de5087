#pragma once
// The hub's own web pages: the phone capture page (/capture), the viewer (/ and /jobs/{id})
// and the invitation page (/invite), with their scripts under /assets/. The files are the
// bundle the build makes from resources/web (npm packages pinned by its lock file, bundled
// with esbuild); the hub serves them itself, nothing comes from a CDN.
//
// Every page is sent with a Content-Security-Policy that lets it run only the hub's own
// scripts and talk only to the hub. The frame selector's worker (OpenCV.js, whose bindings
// compile functions at run time) gets 'unsafe-eval', but no network access at all.

#include <filesystem>
#include <optional>

#include "net/http_message.h"

namespace piazza::net {

class WebPages {
 public:
  // `root` holds capture.html, viewer.html and assets/. An empty or missing root serves a
  // 404 that says how to build the pages.
  explicit WebPages(std::filesystem::path root) : root_(std::move(root)) {}
  // The answer for a GET of `target` outside /api/, or nullopt when it is not a page path.
  std::optional<HttpResponse> Serve(const Target& target) const;
  const std::filesystem::path& root() const { return root_; }

 private:
  std::filesystem::path root_;
};

// Where the built pages are: next to the executable (build trees: app/web) or in
// ../share/piazza/web (installed). Empty when neither exists.
std::filesystem::path DefaultWebRoot();

}  // namespace piazza::net
