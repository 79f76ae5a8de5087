#pragma once
// A phone, in software: logs in to a hub, registers its device, opens (or creates) a job,
// starts an acquisition session and uploads frames from a video (through the frame
// selector) or an image folder with their metadata, retrying with exponential back-off while
// the hub is away, and follows the hub's events for progress. Used by `piazza phone`, the
// desktop app's local phones and its demo, and the tests.

#include <array>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>

namespace piazza::net {

struct PhoneOptions {
  std::string hub;  // URL, e.g. "http://192.168.1.10:8080" or "https://...".
  std::string user;
  std::string password;
  std::string job;               // Joined, or created when the user sees no job of that name.
  std::string device;            // "MAKE MODEL OS", e.g. "Google Pixel7 Android14".
  std::filesystem::path video;   // Either a video ...
  std::filesystem::path images;  // ... or a folder of JPEG/PNG frames.
  std::filesystem::path imu;     // Optional accelerometer CSV: time,ax,ay,az.
  std::string invitation;        // Accepted first when set.
  std::string fingerprint;       // Pinned SHA-256 of the hub's certificate (https).
  bool realtime = false;         // Send frames at their capture times.
  double fps = 2.0;              // Capture rate assumed for an image folder.
  double focal_px = 0;           // Reported focal length (0: none).
  double retry_seconds = 120;    // How long to keep retrying while the hub is away.
  double wait_seconds = 120;     // How long to wait at the end for registration.
  int jpeg_quality = 92;         // For frames selected from a video.
};

struct PhoneProgress {
  std::string device;
  size_t offered = 0;           // Frames read from the video or folder.
  size_t sent = 0;              // Acknowledged by the hub.
  size_t failed = 0;            // Refused by the hub (4xx).
  size_t registered = 0;        // Of the frames sent, registered in the model.
  int cameras = 0, points = 0;  // Model size from the latest event.
  bool done = false;            // The last report of a run.
  std::string message;          // What happened, for a log line.
};

class PhoneClient {
 public:
  using ProgressHandler = std::function<void(const PhoneProgress&)>;
  // `on_progress` is called on the thread that runs Run().
  explicit PhoneClient(PhoneOptions options, ProgressHandler on_progress = {});
  ~PhoneClient();
  PhoneClient(const PhoneClient&) = delete;
  PhoneClient& operator=(const PhoneClient&) = delete;

  // Sends everything and waits for registration. Throws std::runtime_error when the hub
  // refuses the login or the job, IoError for unreadable input, Cancelled after Cancel().
  PhoneProgress Run();
  // Stops Run() at the next frame or retry (thread-safe).
  void Cancel();

  // Splits "MAKE MODEL ... OS" into manufacturer, model and OS; throws std::invalid_argument
  // for fewer than two words.
  static std::array<std::string, 3> SplitDevice(const std::string& text);

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace piazza::net
