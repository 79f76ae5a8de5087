#pragma once
// The demo's virtual phones: each phone folder of the demo scene (images/phone<k>) is
// streamed into one job through a hub by its own PhoneClient, all at once, as a team filming
// together would. Used by `piazza demo` and the desktop app's Help > Run demo.

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/util/progress.h"
#include "net/phone_client.h"

namespace piazza::net {

struct DemoOptions {
  std::string hub_url;  // e.g. "http://127.0.0.1:8080"
  std::string user, password;
  std::string fingerprint;          // For an https hub.
  std::filesystem::path scene_dir;  // Holds images/phone<k>/ (see EnsureDemoScene).
  std::string job = "demo";
  bool realtime = false;  // Frames at their capture times (fps below) rather than at once.
  double fps = 2.0;
  double wait_seconds = 300;
};

// Streams every phone folder concurrently and returns each phone's final progress, in phone
// order. `on_progress(phone index, progress)` is called from the phones' threads. Throws
// IoError when the scene holds no phone folder, Cancelled when `cancel` fires, and the first
// phone's error otherwise (the other phones are stopped).
std::vector<PhoneProgress> StreamDemoPhones(
    const DemoOptions& options,
    const std::function<void(size_t, const PhoneProgress&)>& on_progress,
    const CancelToken& cancel = {});

}  // namespace piazza::net
