// piazza phone: acts as a phone. Takes frames from a video (through the frame selector) or
// an image folder, and uploads them to a hub with their metadata, retrying with back-off
// when the hub is away; prints progress from the hub's events.

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "app/commands.h"
#include "core/capture/frame_selector.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "net/client.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

struct PhoneArgs {
  std::string hub;
  std::string user;
  std::string password;
  fs::path password_file;
  std::string job;
  std::string device;
  fs::path video;
  fs::path images;
  fs::path imu;
  std::string invitation;
  std::string fingerprint;
  bool realtime = false;
  double fps = 2.0;  // Capture rate assumed for an image folder.
  double focal_px = 0;
  double retry_seconds = 120;
  double wait_seconds = 120;
  int jpeg_quality = 92;
};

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

// Splits "MAKE MODEL ... OS" into manufacturer, model and OS.
std::array<std::string, 3> SplitDevice(const std::string& text) {
  std::istringstream in(text);
  std::vector<std::string> words;
  for (std::string word; in >> word;) words.push_back(word);
  if (words.size() < 2) {
    throw CLI::ValidationError("--device",
                               "expected \"MAKE MODEL OS\", e.g. \"Google Pixel7 Android14\"");
  }
  std::array<std::string, 3> parts{words.front(), "", words.size() >= 3 ? words.back() : ""};
  const size_t model_end = words.size() >= 3 ? words.size() - 1 : words.size();
  for (size_t i = 1; i < model_end; ++i) parts[1] += (i > 1 ? " " : "") + words[i];
  return parts;
}

std::string Sanitise(const std::string& text) {
  std::string out;
  for (const char c : text) {
    out.push_back(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' ? c : '_');
  }
  return out.substr(0, 80);
}

class Phone {
 public:
  explicit Phone(const PhoneArgs& args) : args_(args), client_(args.hub) {
    if (!args.fingerprint.empty()) {
      client_.PinFingerprint(args.fingerprint);
    } else if (client_.tls()) {
      spdlog::warn("the hub's certificate is not checked: pass --fingerprint as the hub prints it");
    }
  }

  int Run() {
    Connect();
    if (!args_.imu.empty()) imu_ = ReadImu(args_.imu);
    start_ = std::chrono::steady_clock::now();
    size_t offered = 0;
    if (!args_.video.empty()) {
      cv::VideoCapture video(args_.video.string());
      if (!video.isOpened()) throw IoError(args_.video, "cannot open as a video");
      double fps = video.get(cv::CAP_PROP_FPS);
      if (!(fps > 0 && fps < 1000)) fps = 30;
      FrameSelector selector;
      cv::Mat frame;
      for (int index = 0; video.read(frame); ++index) {
        ++offered;
        const double time = index / fps;
        const FrameDecision decision = selector.Offer(frame, time);
        if (!decision.selected) continue;
        std::vector<uchar> jpeg;
        cv::imencode(".jpg", frame, jpeg, {cv::IMWRITE_JPEG_QUALITY, args_.jpeg_quality});
        Send("v" + std::to_string(index), time, std::string(jpeg.begin(), jpeg.end()));
      }
    } else {
      std::vector<fs::path> files;
      for (const auto& entry : fs::directory_iterator(args_.images)) {
        std::string extension = entry.path().extension().string();
        std::transform(extension.begin(), extension.end(), extension.begin(), ::tolower);
        if (entry.is_regular_file() &&
            (extension == ".jpg" || extension == ".jpeg" || extension == ".png")) {
          files.push_back(entry.path());
        }
      }
      std::sort(files.begin(), files.end());
      if (files.empty()) throw IoError(args_.images, "holds no JPEG or PNG images");
      for (size_t i = 0; i < files.size(); ++i) {
        ++offered;
        Send(Sanitise(files[i].stem().string()), static_cast<double>(i) / args_.fps,
             ReadFileToString(files[i]));
      }
    }
    const auto end = client_.PostJson(JobPath() + "/sessions/" + std::to_string(session_) + "/end",
                                      nlohmann::json::object());
    if (end.status != 200) spdlog::warn("ending the session: {}", end.ErrorMessage());
    WaitForRegistration();
    if (events_) events_->Close();
    std::printf("phone %s: offered %zu, sent %zu, failed %zu, registered %zu\n",
                args_.device.c_str(), offered, sent_.size(), failed_, NumRegistered());
    return failed_ == 0 ? 0 : 3;
  }

 private:
  std::string JobPath() const { return "/api/v1/jobs/" + std::to_string(job_id_); }

  // Retries `call` on connection errors and 5xx/408 answers, with exponential back-off.
  template <typename Call>
  net::ClientResponse WithRetry(const std::string& what, Call call) {
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::duration<double>(args_.retry_seconds);
    double delay = 0.2;
    while (true) {
      std::string problem;
      try {
        net::ClientResponse response = call();
        if (response.status < 500 && response.status != 408) return response;
        problem = "HTTP " + std::to_string(response.status) + " " + response.ErrorMessage();
      } catch (const net::ConnectionError& error) {
        problem = error.what();
      }
      if (std::chrono::steady_clock::now() > deadline) {
        throw std::runtime_error(what + ": hub unreachable: " + problem);
      }
      spdlog::warn("{}: {}; retrying in {:.1f} s", what, problem, delay);
      std::this_thread::sleep_for(std::chrono::duration<double>(delay));
      delay = std::min(delay * 2, 5.0);
    }
  }

  static void Expect(const net::ClientResponse& response, std::initializer_list<int> ok,
                     const std::string& what) {
    if (std::find(ok.begin(), ok.end(), response.status) == ok.end()) {
      throw std::runtime_error(what + ": HTTP " + std::to_string(response.status) + ": " +
                               response.ErrorMessage());
    }
  }

  void Connect() {
    const auto login = WithRetry("log in", [&] {
      return client_.PostJson("/api/v1/login",
                              {{"name", args_.user}, {"password", args_.password}});
    });
    Expect(login, {200}, "log in");
    client_.SetToken(login.Json()["token"].get<std::string>());
    if (!args_.invitation.empty()) {
      const auto accept = WithRetry("accept invitation", [&] {
        return client_.PostJson("/api/v1/invitations/" + args_.invitation + "/accept",
                                nlohmann::json::object());
      });
      Expect(accept, {200}, "accept invitation");
    }
    const auto parts = SplitDevice(args_.device);
    const auto device = WithRetry("register device", [&] {
      return client_.PostJson("/api/v1/devices",
                              {{"manufacturer", parts[0]}, {"model", parts[1]}, {"os", parts[2]}});
    });
    Expect(device, {201}, "register device");
    device_id_ = device.Json()["id"].get<int64_t>();
    job_id_ = FindJob();
    if (job_id_ == 0) {
      const auto created = WithRetry("create job", [&] {
        return client_.PostJson("/api/v1/jobs", {{"name", args_.job}});
      });
      // 409: the name exists; another phone may have created it a moment ago.
      if (created.status == 409) job_id_ = FindJob();
      if (created.status == 409 && job_id_ == 0) {
        throw std::runtime_error("job '" + args_.job +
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
    std::printf("phone %s: job '%s' (%lld), session %lld\n", args_.device.c_str(),
                args_.job.c_str(), static_cast<long long>(job_id_),
                static_cast<long long>(session_));
  }

  // (Re)connects the event stream, e.g. after the hub restarted; progress falls back to
  // polling while there is none.
  void ConnectEvents() {
    if (events_ && events_->open()) return;
    events_.reset();
    try {
      events_ = std::make_unique<net::EventStream>(
          client_, JobPath() + "/events", [this](const std::string& message) { OnEvent(message); });
    } catch (const net::ConnectionError& error) {
      spdlog::warn("no event stream ({}); progress comes from polling", error.what());
    }
  }

  // The id of the job named args_.job among those the user sees, or 0.
  int64_t FindJob() {
    const auto jobs = WithRetry("list jobs", [&] { return client_.Get("/api/v1/jobs"); });
    Expect(jobs, {200}, "list jobs");
    const nlohmann::json list = jobs.Json();  // Kept alive: the loop walks into it.
    for (const auto& job : list["jobs"]) {
      if (job["name"] == args_.job) return job["id"].get<int64_t>();
    }
    return 0;
  }

  void OnEvent(const std::string& message) {
    const nlohmann::json event = nlohmann::json::parse(message, nullptr, false);
    if (!event.is_object()) return;
    std::lock_guard lock(mutex_);
    if (event.value("type", "") == "frames_registered") {
      for (const auto& id : event["frames"]) registered_.insert(id.get<int64_t>());
    } else if (event.value("type", "") == "model_updated") {
      cameras_ = event.value("cameras", 0);
      points_ = event.value("points", 0);
    }
  }

  size_t NumRegistered() {
    std::lock_guard lock(mutex_);
    size_t count = 0;
    for (const int64_t id : sent_) count += registered_.count(id);
    return count;
  }

  nlohmann::json Metadata(const std::string& frame_id, double time) const {
    nlohmann::json meta = {{"frame_id", frame_id}, {"session", session_}, {"capture_time", time}};
    if (args_.focal_px > 0) meta["focal_px"] = args_.focal_px;
    nlohmann::json samples = nlohmann::json::array();
    for (const ImuSample& sample : imu_) {
      if (std::abs(sample.time - time) <= 0.1) samples.push_back({sample.ax, sample.ay, sample.az});
    }
    if (!samples.empty()) meta["accelerometer"] = samples;
    return meta;
  }

  void Send(const std::string& name, double time, const std::string& bytes) {
    if (args_.realtime) {
      std::this_thread::sleep_until(start_ + std::chrono::duration_cast<std::chrono::nanoseconds>(
                                                 std::chrono::duration<double>(time)));
    }
    const std::string frame_id = prefix_ + name;
    const auto [content_type, body] =
        net::BuildMultipart({{"metadata", "", "application/json", Metadata(frame_id, time).dump()},
                             {"image", name + ".jpg", "image/jpeg", bytes}});
    const auto response = WithRetry("upload " + frame_id, [&] {
      return client_.Post(JobPath() + "/frames", content_type, body);
    });
    if (response.status != 201 && response.status != 200) {
      ++failed_;
      spdlog::error("upload {}: HTTP {}: {}", frame_id, response.status, response.ErrorMessage());
      return;
    }
    {
      std::lock_guard lock(mutex_);
      sent_.push_back(response.Json()["id"].get<int64_t>());
    }
    if (!events_ || !events_->open()) ConnectEvents();
    std::printf("phone %s: sent %zu, registered %zu, model %d cameras %d points\n",
                args_.device.c_str(), sent_.size(), NumRegistered(), cameras_.load(),
                points_.load());
    std::fflush(stdout);
  }

  // Polls the job's frames until every sent frame is registered, the hub's reconstruction
  // of the job is idle (nothing queued, final adjustment done: frames still pending will
  // not register without new frames), or the wait is over.
  void WaitForRegistration() {
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::duration<double>(args_.wait_seconds);
    int idle_polls = 0;
    while (std::chrono::steady_clock::now() < deadline) {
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
          for (const auto& frame : list["frames"]) {
            if (frame["state"] == "registered") registered_.insert(frame["id"].get<int64_t>());
          }
        }
        ConnectEvents();
      } catch (const net::ConnectionError&) {  // The hub may be restarting: keep waiting.
      }
      if (NumRegistered() == sent_.size()) return;
      if (idle_polls >= 3) {
        std::printf("phone %s: the hub is idle with %zu of this phone's frames not registered\n",
                    args_.device.c_str(), sent_.size() - NumRegistered());
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(500));
    }
  }

  PhoneArgs args_;
  net::HubClient client_;
  std::vector<ImuSample> imu_;
  std::unique_ptr<net::EventStream> events_;
  std::chrono::steady_clock::time_point start_;
  int64_t device_id_ = 0, job_id_ = 0, session_ = 0;
  std::string prefix_;
  std::mutex mutex_;
  std::vector<int64_t> sent_;
  std::set<int64_t> registered_;
  std::atomic<int> cameras_{0}, points_{0};
  size_t failed_ = 0;
};

}  // namespace

void RegisterPhoneCommand(CLI::App& app) {
  auto args = std::make_shared<PhoneArgs>();
  CLI::App* command =
      app.add_subcommand("phone", "Act as a phone: select frames and stream them to a hub");
  command->add_option("--hub", args->hub, "Hub URL, e.g. http://192.168.1.10:8080")->required();
  command->add_option("--user", args->user, "User name")->required();
  auto* password = command->add_option("--password", args->password, "Password");
  auto* password_file = command
                            ->add_option("--password-file", args->password_file,
                                         "File whose first line is the password")
                            ->check(CLI::ExistingFile);
  password->excludes(password_file);
  command->add_option("--job", args->job, "Job to join (created when it does not exist)")
      ->required();
  command->add_option("--device", args->device, "\"MAKE MODEL OS\" of the phone")->required();
  auto* video =
      command->add_option("--video", args->video, "Video file to replay")->check(CLI::ExistingFile);
  auto* images = command->add_option("--images", args->images, "Folder of frames to send")
                     ->check(CLI::ExistingDirectory);
  video->excludes(images);
  command->add_option("--imu", args->imu, "Accelerometer samples: CSV time,ax,ay,az (phone axes)")
      ->check(CLI::ExistingFile);
  command->add_option("--invitation", args->invitation, "Invitation code to accept first");
  command->add_option("--fingerprint", args->fingerprint,
                      "SHA-256 fingerprint of the hub's certificate (https), as it prints it");
  command->add_flag("--realtime", args->realtime, "Send frames at their capture times");
  command->add_option("--fps", args->fps, "Frame rate assumed for --images")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  command->add_option("--focal-px", args->focal_px, "Focal length to report, pixels");
  command
      ->add_option("--retry-seconds", args->retry_seconds,
                   "How long to keep retrying when the hub is away")
      ->capture_default_str();
  command
      ->add_option("--wait-seconds", args->wait_seconds,
                   "How long to wait at the end for frames to register")
      ->capture_default_str();
  command->callback([args] {
    if (args->video.empty() && args->images.empty()) {
      throw CLI::ValidationError("--video/--images", "give a video or an image folder");
    }
    if (!args->password_file.empty()) {
      args->password = ReadSecretFile(args->password_file);
    }
    if (args->password.empty()) throw CLI::ValidationError("--password", "a password is needed");
    Phone phone(*args);
    if (const int status = phone.Run()) throw CLI::RuntimeError(status);
  });
}

}  // namespace piazza::app
