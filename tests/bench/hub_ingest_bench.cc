// Ingest benchmark: N concurrent clients upload 1080p JPEGs to a real hub on loopback while
// its job runtime reconstructs. Reports frames accepted per second and the acknowledgement
// latency (request sent -> answer received, each upload on its own connection as phones
// do), p50 / p99 / max. Usage:
//   hub_ingest_bench [--clients 10] [--frames-per-client 30] [--data DIR] [--no-reconstruction]
// The hub persists every frame (file fsync + SQLite commit) before answering, as in
// production; the data folder is removed at the end unless --data is given.

#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <unistd.h>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <thread>

#include "core/util/logging.h"
#include "net/client.h"
#include "net/server.h"

namespace {

using Clock = std::chrono::steady_clock;

// A 1920x1080 frame that JPEG-compresses like a photo (about half a megabyte): smooth noise
// plus shapes, different for every seed.
std::string Frame1080p(int seed) {
  cv::Mat image(1080, 1920, CV_8UC3);
  cv::RNG rng(seed);
  rng.fill(image, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(image, image, cv::Size(0, 0), 1.2);
  for (int i = 0; i < 300; ++i) {
    cv::circle(image, {rng.uniform(0, 1920), rng.uniform(0, 1080)}, rng.uniform(4, 60),
               cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)),
               cv::FILLED);
  }
  std::vector<uchar> bytes;
  cv::imencode(".jpg", image, bytes, {cv::IMWRITE_JPEG_QUALITY, 90});
  return std::string(bytes.begin(), bytes.end());
}

double Percentile(std::vector<double> values, double p) {
  if (values.empty()) return 0;
  std::sort(values.begin(), values.end());
  return values[std::min(values.size() - 1, static_cast<size_t>(p * (values.size() - 1) + 0.5))];
}

}  // namespace

int main(int argc, char** argv) {
  int clients = 10, frames_per_client = 30;
  std::filesystem::path data;
  bool reconstruct = true;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--no-reconstruction")) reconstruct = false;
  }
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--clients")) clients = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--frames-per-client")) frames_per_client = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--data")) data = argv[i + 1];
  }
  const bool keep = !data.empty();
  if (data.empty()) {
    data = std::filesystem::temp_directory_path() / ("piazza_ingest_" + std::to_string(getpid()));
  }
  piazza::InitLogging("warn");
  piazza::hub::HubOptions options;
  options.data_dir = data;
  options.start_runtimes = reconstruct;  // Without: frames are stored, not reconstructed.
  piazza::hub::Hub hub(options);
  piazza::net::ServerOptions server_options;
  server_options.address = "127.0.0.1";
  server_options.port = 0;
  piazza::net::HubServer server(hub, server_options);
  server.Start();

  std::printf("preparing %d distinct 1080p JPEGs...\n", 20);
  // Serially, so that OpenCV's worker pool is not started here at normal priority: as in
  // `piazza serve`, the reconstruction thread starts it and its workers inherit its nice.
  const int cv_threads = cv::getNumThreads();
  cv::setNumThreads(1);
  std::vector<std::string> images;
  for (int i = 0; i < 20; ++i) images.push_back(Frame1080p(i));
  cv::setNumThreads(cv_threads);
  size_t mean_bytes = 0;
  for (const std::string& image : images) mean_bytes += image.size() / images.size();

  struct ClientState {
    piazza::net::HubClient client;
    int64_t job = 0, session = 0;
  };
  std::vector<std::unique_ptr<ClientState>> states;
  // One surveyor's job, one phone (device and session) per client: the job's single
  // reconstruction thread works on the frames while they arrive.
  const std::string name = "surveyor";
  hub.AddUser(name, name + "-password", "");
  int64_t job = 0;
  for (int c = 0; c < clients; ++c) {
    auto state =
        std::make_unique<ClientState>(ClientState{piazza::net::HubClient(server.url()), 0, 0});
    auto& client = state->client;
    client.SetToken(
        client.PostJson("/api/v1/login", {{"name", name}, {"password", name + "-password"}})
            .Json()["token"]
            .get<std::string>());
    if (job == 0) job = client.PostJson("/api/v1/jobs", {{"name", "bench"}}).Json()["id"];
    state->job = job;
    const auto device = client.PostJson(
        "/api/v1/devices", {{"manufacturer", "Bench"}, {"model", "phone" + std::to_string(c)}});
    state->session = client
                         .PostJson("/api/v1/jobs/" + std::to_string(state->job) + "/sessions",
                                   {{"device", device.Json()["id"]}})
                         .Json()["id"];
    states.push_back(std::move(state));
  }

  std::mutex mutex;
  std::vector<double> latencies;
  size_t accepted = 0, refused = 0;
  const auto start = Clock::now();
  std::vector<std::thread> threads;
  for (int c = 0; c < clients; ++c) {
    threads.emplace_back([&, c] {
      ClientState& state = *states[c];
      for (int f = 0; f < frames_per_client; ++f) {
        const nlohmann::json meta = {
            {"frame_id", "c" + std::to_string(c) + "-" + std::to_string(f)},
            {"session", state.session},
            {"capture_time", f * 0.5}};
        const auto [type, body] = piazza::net::BuildMultipart(
            {{"metadata", "", "application/json", meta.dump()},
             {"image", "frame.jpg", "image/jpeg", images[(c * 7 + f) % images.size()]}});
        const auto sent = Clock::now();
        const auto response =
            state.client.Post("/api/v1/jobs/" + std::to_string(state.job) + "/frames", type, body);
        const double seconds = std::chrono::duration<double>(Clock::now() - sent).count();
        std::lock_guard lock(mutex);
        latencies.push_back(seconds);
        (response.status == 201 ? accepted : refused) += 1;
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  const double wall = std::chrono::duration<double>(Clock::now() - start).count();
  piazza::hub::RuntimeStatus status;
  if (reconstruct) status = hub.StatusOf(job);
  const size_t queued = status.queued, processed = status.processed;
  std::printf(
      "clients %d, frames %zu accepted, %zu refused, mean JPEG %.0f KB, wall %.2f s\n"
      "accepted %.1f frames/s; ack latency p50 %.1f ms, p99 %.1f ms, max %.1f ms\n"
      "reconstruction meanwhile: %zu frames processed, %zu still queued\n",
      clients, accepted, refused, mean_bytes / 1024.0, wall, accepted / wall,
      1e3 * Percentile(latencies, 0.5), 1e3 * Percentile(latencies, 0.99),
      1e3 * Percentile(latencies, 1.0), processed, queued);
  server.Stop();
  hub.Stop();
  if (!keep) std::filesystem::remove_all(data);
  return refused == 0 ? 0 : 1;
}
