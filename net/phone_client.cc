// The phone client (see phone_client.h).

#include "net/phone_client.h"

#include <algorithm>
#include <chrono>
#include <fstream>
#include <mutex>
#include <set>
#include <sstream>
#include <stdexcept>
#include <thread>
#include <vector>

#include "core/capture/frame_selector.h"
#include "core/capture/video.h"
#include "core/hub/events.h"
#include "core/image/codec.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "core/util/progress.h"
#include "net/client.h"

namespace piazza::net {
namespace fs = std::filesystem;

namespace {

struct ImuSample {
  double time;
  double ax, ay, az;
};

// "time,ax,ay,az" per line (a header line is skipped), phone axes, m/s^2.
std::vector<ImuSample> ReadImu(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw IoError(path, "cannot open");
  std::vector<ImuSample> samples;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (line.empty() || line[0] == '#' || std::isalpha(static_cast<unsigned char>(line[0]))) {
      continue;
    }
    std::replace(line.begin(), line.end(), ',', ' ');
    std::istringstream fields(line);
    ImuSample sample{};
    if (!(fields >> sample.time >> sample.ax >> sample.ay >> sample.az)) {
      throw IoError(path, "line " + std::to_string(number) + ": expected time,ax,ay,az");
    }
    samples.push_back(sample);
  }
  return samples;
}

// A frame id part made of the characters the hub accepts.
std::string Sanitise(const std::string& text) {
  std::string out;
  for (const char c : text) {
    out.push_back(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' ? c : '_');
  }
  return out.substr(0, 80);
}

}  // namespace

class PhoneClient::Impl {
 public:
  Impl(PhoneOptions options, ProgressHandler on_progress)
      : options_(std::move(options)), on_progress_(std::move(on_progress)), client_(options_.hub) {
    SplitDevice(options_.device);  // Refuse a malformed device before connecting.
    if (options_.video.empty() == options_.images.empty()) {
      throw std::invalid_argument("give either a video or an image folder");
    }
    if (!options_.fingerprint.empty()) {
      client_.PinFingerprint(options_.fingerprint);
    } else if (client_.tls()) {
      spdlog::warn("the hub's certificate is not checked: pass its fingerprint as it prints it");
    }
    progress_.device = options_.device;
  }

  ~Impl() {
    if (events_) events_->Close();
  }

  void Cancel() { cancel_.Cancel(); }

  PhoneProgress Run() {
    Connect();
    if (!options_.imu.empty()) imu_ = ReadImu(options_.imu);
    start_ = std::chrono::steady_clock::now();
    if (!options_.video.empty()) {
      const std::unique_ptr<VideoReader> video = OpenVideo(options_.video);
      const double fps = video->fps() > 0 ? video->fps() : 30.0;
      FrameSelector selector;
      cv::Mat frame;
      for (int index = 0; video->Read(&frame); ++index) {
        ThrowIfCancelled();
        Count([](PhoneProgress& p) { ++p.offered; });
        const double time = index / fps;
        const FrameDecision decision = selector.Offer(frame, time);
        if (!decision.selected) continue;
        const std::vector<uint8_t> jpeg = EncodeJpeg(frame, options_.jpeg_quality);
        Send("v" + std::to_string(index), time, std::string(jpeg.begin(), jpeg.end()));
      }
    } else {
      std::vector<fs::path> files;
      for (const auto& entry : fs::directory_iterator(options_.images)) {
        std::string extension = entry.path().extension().string();
        std::transform(extension.begin(), extension.end(), extension.begin(), ::tolower);
        if (entry.is_regular_file() &&
            (extension == ".jpg" || extension == ".jpeg" || extension == ".png")) {
          files.push_back(entry.path());
        }
      }
      std::sort(files.begin(), files.end());
      if (files.empty()) throw IoError(options_.images, "holds no JPEG or PNG images");
      for (size_t i = 0; i < files.size(); ++i) {
        ThrowIfCancelled();
        Count([](PhoneProgress& p) { ++p.offered; });
        Send(Sanitise(files[i].stem().string()), static_cast<double>(i) / options_.fps,
             ReadFileToString(files[i]));
      }
    }
    const auto end = client_.PostJson(JobPath() + "/sessions/" + std::to_string(session_) + "/end",
                                      nlohmann::json::object());
    if (end.status != 200) spdlog::warn("ending the session: {}", end.ErrorMessage());
    WaitForRegistration();
    if (events_) events_->Close();
    PhoneProgress final_progress = Snapshot();
    final_progress.done = true;
    final_progress.message = "offered " + std::to_string(final_progress.offered) + ", sent " +
                             std::to_string(final_progress.sent) + ", failed " +
                             std::to_string(final_progress.failed) + ", registered " +
                             std::to_string(final_progress.registered);
    Report(final_progress);
    return final_progress;
  }

 private:
  std::string JobPath() const { return "/api/v1/jobs/" + std::to_string(job_id_); }

  void ThrowIfCancelled() const {
    if (cancel_.IsCancelled()) throw Cancelled();
  }

  // Sleeps for `seconds`, waking early (and throwing) when cancelled.
  void SleepFor(double seconds) const {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < until) {
      ThrowIfCancelled();
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ThrowIfCancelled();
  }

  template <typename Change>
  void Count(Change change) {
    std::lock_guard lock(mutex_);
    change(progress_);
  }

  PhoneProgress Snapshot() {
    std::lock_guard lock(mutex_);
    PhoneProgress copy = progress_;
    copy.registered = 0;
    for (const int64_t id : sent_) copy.registered += registered_.count(id);
    copy.sent = sent_.size();
    return copy;
  }

  void Report(const PhoneProgress& progress) const {
    if (on_progress_) on_progress_(progress);
  }

  void Report(const std::string& message) {
    PhoneProgress progress = Snapshot();
    progress.message = message;
    Report(progress);
  }

  // Retries `call` on connection errors and 5xx/408 answers, with exponential back-off.
  template <typename Call>
  ClientResponse WithRetry(const std::string& what, Call call) {
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::duration<double>(options_.retry_seconds);
    double delay = 0.2;
    while (true) {
      ThrowIfCancelled();
      std::string problem;
      try {
        ClientResponse response = call();
        if (response.status < 500 && response.status != 408) return response;
        problem = "HTTP " + std::to_string(response.status) + " " + response.ErrorMessage();
      } catch (const ConnectionError& error) {
        problem = error.what();
      }
      if (std::chrono::steady_clock::now() > deadline) {
        throw std::runtime_error(what + ": hub unreachable: " + problem);
      }
      spdlog::warn("{}: {}; retrying in {:.1f} s", what, problem, delay);
      SleepFor(delay);
      delay = std::min(delay * 2, 5.0);
    }
  }

  static void Expect(const ClientResponse& response, std::initializer_list<int> ok,
                     const std::string& what) {
    if (std::find(ok.begin(), ok.end(), response.status) == ok.end()) {
      throw std::runtime_error(what + ": HTTP " + std::to_string(response.status) + ": " +
                               response.ErrorMessage());
    }
  }

  void Connect() {
    const auto login = WithRetry("log in", [&] {
      return client_.PostJson("/api/v1/login",
                              {{"name", options_.user}, {"password", options_.password}});
    });
    Expect(login, {200}, "log in");
    client_.SetToken(login.Json()["token"].get<std::string>());
    if (!options_.invitation.empty()) {
      const auto accept = WithRetry("accept invitation", [&] {
        return client_.PostJson("/api/v1/invitations/" + options_.invitation + "/accept",
                                nlohmann::json::object());
      });
      Expect(accept, {200}, "accept invitation");
    }
    const auto parts = SplitDevice(options_.device);
    const auto device = WithRetry("register device", [&] {
      return client_.PostJson("/api/v1/devices",
                              {{"manufacturer", parts[0]}, {"model", parts[1]}, {"os", parts[2]}});
    });
    Expect(device, {201}, "register device");
    device_id_ = device.Json()["id"].get<int64_t>();
    job_id_ = FindJob();
    if (job_id_ == 0) {
      const auto created = WithRetry("create job", [&] {
        return client_.PostJson("/api/v1/jobs", {{"name", options_.job}});
      });
      // 409: the name exists; another phone may have created it a moment ago.
      if (created.status == 409) job_id_ = FindJob();
      if (created.status == 409 && job_id_ == 0) {
        throw std::runtime_error("job '" + options_.job +
                                 "' exists but is not shared with you: ask its owner for an "
                                 "invitation (--invitation CODE)");
      }
      if (job_id_ == 0) {
        Expect(created, {201}, "create job");
        job_id_ = created.Json()["id"].get<int64_t>();
      }
    }
    const auto session = WithRetry("start session", [&] {
      return client_.PostJson(JobPath() + "/sessions", {{"device", device_id_}});
    });
    Expect(session, {201}, "start session");
    session_ = session.Json()["id"].get<int64_t>();
    prefix_ = "d" + std::to_string(device_id_) + "-";
    ConnectEvents();
    Report("job '" + options_.job + "' (" + std::to_string(job_id_) + "), session " +
           std::to_string(session_));
  }

  // (Re)connects the event stream, e.g. after the hub restarted; progress falls back to
  // polling while there is none.
  void ConnectEvents() {
    if (events_ && events_->open()) return;
    events_.reset();
    try {
      events_ = std::make_unique<EventStream>(
          client_, JobPath() + "/events", [this](const std::string& message) { OnEvent(message); });
    } catch (const ConnectionError& error) {
      spdlog::warn("no event stream ({}); progress comes from polling", error.what());
    }
  }

  // The id of the job named options_.job among those the user sees, or 0.
  int64_t FindJob() {
    const auto jobs = WithRetry("list jobs", [&] { return client_.Get("/api/v1/jobs"); });
    Expect(jobs, {200}, "list jobs");
    const nlohmann::json list = jobs.Json();  // Kept alive: the loop walks into it.
    // value() and find(): a const json's operator[] on a missing key is undefined.
    for (const auto& job : list.value("jobs", nlohmann::json::array())) {
      if (job.value("name", "") == options_.job) return job.value("id", int64_t{0});
    }
    return 0;
  }

  void OnEvent(const std::string& message) {
    const nlohmann::json event = nlohmann::json::parse(message, nullptr, false);
    if (!event.is_object()) return;
    std::lock_guard lock(mutex_);
    if (event.value("type", "") == hub::event_type::kFramesRegistered) {
      for (const auto& id : event.value("frames", nlohmann::json::array())) {
        if (id.is_number_integer()) registered_.insert(id.get<int64_t>());
      }
    } else if (event.value("type", "") == hub::event_type::kModelUpdated) {
      progress_.cameras = event.value("cameras", 0);
      progress_.points = event.value("points", 0);
    }
  }

  nlohmann::json Metadata(const std::string& frame_id, double time) const {
    nlohmann::json meta = {{"frame_id", frame_id}, {"session", session_}, {"capture_time", time}};
    if (options_.focal_px > 0) meta["focal_px"] = options_.focal_px;
    nlohmann::json samples = nlohmann::json::array();
    for (const ImuSample& sample : imu_) {
      if (std::abs(sample.time - time) <= 0.1) samples.push_back({sample.ax, sample.ay, sample.az});
    }
    if (!samples.empty()) meta["accelerometer"] = samples;
    return meta;
  }

  void Send(const std::string& name, double time, const std::string& bytes) {
    if (options_.realtime) {
      const double wait =
          time - std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
      if (wait > 0) SleepFor(wait);
    }
    const std::string frame_id = prefix_ + name;
    // Content type and body (not a structured binding: clang 14 cannot capture those).
    const std::pair<std::string, std::string> multipart =
        BuildMultipart({{"metadata", "", "application/json", Metadata(frame_id, time).dump()},
                        {"image", name + ".jpg", "image/jpeg", bytes}});
    const auto response = WithRetry("upload " + frame_id, [&] {
      return client_.Post(JobPath() + "/frames", multipart.first, multipart.second);
    });
    if (response.status != 201 && response.status != 200) {
      Count([](PhoneProgress& p) { ++p.failed; });
      spdlog::error("upload {}: HTTP {}: {}", frame_id, response.status, response.ErrorMessage());
      return;
    }
    {
      std::lock_guard lock(mutex_);
      sent_.push_back(response.Json()["id"].get<int64_t>());
    }
    if (!events_ || !events_->open()) ConnectEvents();
    const PhoneProgress now = Snapshot();
    Report("sent " + std::to_string(now.sent) + ", registered " + std::to_string(now.registered) +
           ", model " + std::to_string(now.cameras) + " cameras " + std::to_string(now.points) +
           " points");
  }

  // Polls the job's frames until every sent frame is registered, the hub's reconstruction
  // of the job is idle (nothing queued, final adjustment done: frames still pending will
  // not register without new frames), or the wait is over.
  void WaitForRegistration() {
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::duration<double>(options_.wait_seconds);
    int idle_polls = 0;
    size_t last_reported = 0;
    while (std::chrono::steady_clock::now() < deadline) {
      ThrowIfCancelled();
      try {
        const auto job = client_.Get(JobPath());
        if (job.status == 200) {
          const nlohmann::json status = job.Json();
          const bool idle = status.value("idle", false) && status.value("queue", 1) == 0;
          idle_polls = idle ? idle_polls + 1 : 0;
        }
        const auto frames = client_.Get(JobPath() + "/frames");
        if (frames.status == 200) {
          std::lock_guard lock(mutex_);
          const nlohmann::json list = frames.Json();
          for (const auto& frame : list.value("frames", nlohmann::json::array())) {
            if (frame.value("state", "") == "registered") {
              registered_.insert(frame.value("id", int64_t{0}));
            }
          }
        }
        ConnectEvents();
      } catch (const ConnectionError&) {  // The hub may be restarting: keep waiting.
      }
      const PhoneProgress now = Snapshot();
      if (now.registered != last_reported) {
        last_reported = now.registered;
        Report("registered " + std::to_string(now.registered) + " of " + std::to_string(now.sent) +
               ", model " + std::to_string(now.cameras) + " cameras " + std::to_string(now.points) +
               " points");
      }
      if (now.registered == now.sent) return;
      if (idle_polls >= 3) {
        Report("the hub is idle with " + std::to_string(now.sent - now.registered) +
               " of this phone's frames not registered");
        return;
      }
      SleepFor(0.5);
    }
  }

  PhoneOptions options_;
  ProgressHandler on_progress_;
  HubClient client_;
  CancelToken cancel_;
  std::vector<ImuSample> imu_;
  std::unique_ptr<EventStream> events_;
  std::chrono::steady_clock::time_point start_;
  int64_t device_id_ = 0, job_id_ = 0, session_ = 0;
  std::string prefix_;
  std::mutex mutex_;
  PhoneProgress progress_;
  std::vector<int64_t> sent_;
  std::set<int64_t> registered_;
};

PhoneClient::PhoneClient(PhoneOptions options, ProgressHandler on_progress)
    : impl_(std::make_unique<Impl>(std::move(options), std::move(on_progress))) {}
PhoneClient::~PhoneClient() = default;
PhoneProgress PhoneClient::Run() { return impl_->Run(); }
void PhoneClient::Cancel() { impl_->Cancel(); }

std::array<std::string, 3> PhoneClient::SplitDevice(const std::string& text) {
  std::istringstream in(text);
  std::vector<std::string> words;
  for (std::string word; in >> word;) words.push_back(word);
  if (words.size() < 2) {
    throw std::invalid_argument(
        "expected \"MAKE MODEL OS\" for the device, e.g. \"Google "
        "Pixel7 Android14\"");
  }
  std::array<std::string, 3> parts{words.front(), "", words.size() >= 3 ? words.back() : ""};
  const size_t model_end = words.size() >= 3 ? words.size() - 1 : words.size();
  for (size_t i = 1; i < model_end; ++i) parts[1] += (i > 1 ? " " : "") + words[i];
  return parts;
}

}  // namespace piazza::net
