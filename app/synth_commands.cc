// piazza synth | demo, and the built-in default (the demo) when no display is available.

#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <set>

#include "app/commands.h"
#include "core/capture/video.h"
#include "core/hub/hub.h"
#include "core/image/codec.h"
#include "core/scene/colmap_io.h"
#include "core/synthetic/dataset.h"
#include "core/util/file.h"
#include "core/util/progress.h"
#include "core/util/timer.h"
#include "net/demo.h"
#include "net/server.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

struct SynthArgs {
  fs::path output;
  std::string preset = "building";
  int devices = 3;
  int frames = 20;
  uint32_t seed = 1;
  double arc_degrees = 200.0;
  double start_degrees = 0.0;
  bool blurred = false;
  bool video = false;
  bool no_depth = false;
  bool force = false;
};

bool IsNonEmptyDirectory(const fs::path& dir) {
  return fs::is_directory(dir) && fs::directory_iterator(dir) != fs::directory_iterator();
}

// videos/<phone>.avi (Motion JPEG): each frame of the phone held for three video frames, the
// first of them motion-blurred when blurred copies exist, so a replay through the frame
// selector meets blurred, repeated and novel frames as it would in a real video.
void WriteVideos(const synthetic::SyntheticDataset& dataset, const fs::path& dir) {
  EnsureDirectory(dir / "videos");
  constexpr int kRepeat = 3;
  for (size_t p = 0; p < dataset.phones.size(); ++p) {
    const Camera& camera = dataset.phones[p].camera;
    const double interval = dataset.options.phones.frame_interval_s;
    const fs::path path = dir / "videos" / ("phone" + std::to_string(p + 1) + ".avi");
    const std::unique_ptr<VideoWriter> writer = CreateMotionJpegVideo(
        path, kRepeat / interval,
        cv::Size(static_cast<int>(camera.width), static_cast<int>(camera.height)));
    for (const synthetic::SyntheticFrame& frame : dataset.frames) {
      if (frame.phone != static_cast<int>(p)) continue;
      const cv::Mat image = ReadImage(dir / "images" / frame.name);
      const fs::path blurred_path = dir / "blurred" / frame.name;
      const cv::Mat blurred = fs::exists(blurred_path) ? ReadImage(blurred_path) : cv::Mat();
      for (int k = 0; k < kRepeat; ++k) writer->Write(k == 0 && !blurred.empty() ? blurred : image);
    }
  }
}

void RunSynth(const SynthArgs& args) {
  if (fs::exists(args.output) && !fs::is_directory(args.output)) {
    throw IoError(args.output, "exists and is not a folder");
  }
  if (IsNonEmptyDirectory(args.output) && !args.force) {
    throw IoError(args.output, "is not empty; choose a new folder or pass --force");
  }
  synthetic::SyntheticOptions options;
  options.preset = args.preset;
  options.seed = args.seed;
  options.phones.num_phones = args.devices;
  options.phones.frames_per_phone = args.frames;
  options.phones.arc_degrees = args.arc_degrees;
  options.phones.start_degrees = args.start_degrees;
  options.write_blurred = args.blurred;
  options.write_depth = !args.no_depth;

  Timer timer;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const Progress progress(MakeConsoleProgress(), CancelToken());
  const synthetic::WriteSummary summary =
      synthetic::WriteSyntheticDataset(dataset, args.output, progress);

  if (args.video) WriteVideos(dataset, args.output);

  const ModelStatistics stats = dataset.truth.Statistics();
  std::printf("synthetic scene '%s' (seed %u) written to %s\n", args.preset.c_str(), args.seed,
              args.output.string().c_str());
  for (const synthetic::VirtualPhone& phone : dataset.phones) {
    const Camera& camera = phone.camera;
    std::printf("  device %u: %s, %zux%zu, f=%.1f px, k1=%.3f, k2=%.3f, %zu frames\n",
                phone.device.device_id, phone.device.DisplayName().c_str(), camera.width,
                camera.height, camera.params[0], camera.params[3], camera.params[4],
                phone.cams_from_world.size());
  }
  std::printf("  images/   %zu JPEG frames (%.2f s per frame to render)\n", summary.num_frames,
              summary.render_seconds / std::max<size_t>(1, summary.num_frames));
  if (options.write_depth) std::printf("  depth/    true depth maps (COLMAP .bin layout)\n");
  if (options.write_blurred) std::printf("  blurred/  motion-blurred copies\n");
  if (args.video) std::printf("  videos/   one Motion JPEG video per phone\n");
  std::printf("  sparse/   true model: %zu cameras, %zu images, %zu points, %zu observations\n",
              stats.num_cameras, stats.num_registered_images, stats.num_points3D,
              stats.num_observations);
  std::printf("  surface.ply  %zu true surface samples\n", summary.num_surface_points);
  std::printf("done in %.1f s\n", timer.ElapsedSeconds());
}

}  // namespace

void RegisterSynthCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "synth", "Render a synthetic scene filmed by virtual phones, with its true model");
  auto args = std::make_shared<SynthArgs>();
  command->add_option("--output", args->output, "Folder to write (new or empty)")->required();
  command
      ->add_option("--preset", args->preset,
                   "Scene: building, object, cube (repeated walls) or weak (faint texture)")
      ->check(CLI::IsMember(synthetic::ScenePresets()))
      ->capture_default_str();
  command->add_option("--devices", args->devices, "Number of virtual phones")
      ->check(CLI::Range(1, 32))
      ->capture_default_str();
  command->add_option("--frames", args->frames, "Frames per phone")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  command->add_option("--seed", args->seed, "Random seed")->capture_default_str();
  command->add_option("--arc", args->arc_degrees, "Degrees walked around the subject per phone")
      ->check(CLI::Range(1.0, 360.0))
      ->capture_default_str();
  command->add_option("--start", args->start_degrees, "Where the first phone starts, degrees")
      ->check(CLI::Range(-360.0, 360.0))
      ->capture_default_str();
  command->add_flag("--blurred", args->blurred, "Also write motion-blurred frames");
  command->add_flag("--video", args->video,
                    "Also write one video per phone (videos/phoneN.avi), for piazza phone --video");
  command->add_flag("--no-depth", args->no_depth, "Do not write depth maps");
  command->add_flag("--force", args->force, "Write into a non-empty folder");
  command->callback([args] { RunSynth(*args); });
}

fs::path DefaultDataDir() {
  if (const char* data = std::getenv("PIAZZA_DATA"); data && *data) return data;
  if (const char* xdg = std::getenv("XDG_DATA_HOME"); xdg && *xdg) return fs::path(xdg) / "piazza";
  if (const char* home = std::getenv("HOME"); home && *home) {
    return fs::path(home) / ".local" / "share" / "piazza";
  }
  return fs::current_path() / "piazza-data";
}

namespace {

// The demo: renders the demo scene once, then streams its three virtual phones into the job
// "demo" through a real hub on loopback (the data folder's), as Help > Run demo does in the
// desktop app, and compares the model with the truth.
int RunDemo(const fs::path& data_dir) {
  const fs::path demo_dir = data_dir / "demo";
  EnsureDirectory(data_dir);
  std::printf("Piazza demo: three virtual phones film a building (data folder %s)\n",
              data_dir.string().c_str());
  std::fflush(stdout);  // Before the progress lines on stderr.
  const Progress progress(MakeConsoleProgress(), CancelToken());
  if (!synthetic::EnsureDemoScene(demo_dir, progress)) {
    std::printf("demo scene already present in %s\n", demo_dir.string().c_str());
  }
  const Reconstruction truth = ReadColmapModel(demo_dir / "sparse");
  std::cout << "\nTrue model of the demo scene:\n" << FormatStatistics(truth.Statistics());

  hub::HubOptions hub_options;
  hub_options.data_dir = data_dir;
  hub::Hub hub(hub_options);
  const hub::LocalAccount account = hub.EnsureLocalAccount();
  net::ServerOptions server_options;
  server_options.address = "127.0.0.1";
  server_options.port = 0;
  net::HubServer server(hub, server_options);
  server.Start();
  std::printf("\nhub on %s: streaming the three phones into job 'demo'\n", server.url().c_str());
  std::fflush(stdout);
  net::DemoOptions demo;
  demo.hub_url = server.url();
  demo.user = account.user.name;
  demo.password = account.password;
  demo.scene_dir = demo_dir;
  const auto results =
      net::StreamDemoPhones(demo, [](size_t phone, const net::PhoneProgress& state) {
        std::printf("phone %zu: %s\n", phone + 1, state.message.c_str());
        std::fflush(stdout);
      });
  const hub::Job job = hub.OpenJobByName(account.user, demo.job);
  hub.WaitIdle(job.id, 120);
  const auto snapshot = hub.Snapshot(account.user, job.id);
  server.Stop();
  hub.Stop();
  std::set<device_t> devices;
  if (snapshot) {
    for (const auto& camera : snapshot->cameras) devices.insert(camera.device_id);
  }
  std::printf("\nStreamed model of job 'demo' (hub data in %s):\n", data_dir.string().c_str());
  size_t sent = 0;
  for (const net::PhoneProgress& phone : results) sent += phone.sent;
  std::printf("  frames sent: %zu, received: %zu\n", sent, snapshot ? snapshot->num_frames : 0);
  std::printf("  registered images: %zu, from %zu devices\n",
              snapshot ? snapshot->cameras.size() : 0, devices.size());
  std::printf("  points: %zu\n", snapshot ? snapshot->points.size() : 0);
  std::printf("  models: %zu\n", snapshot ? snapshot->num_models : 0);
  std::printf(
      "Open it in the desktop app (piazza gui) or export it with\n"
      "  piazza export --data %s --job demo --format colmap-bin --output DIR\n",
      data_dir.string().c_str());
  return 0;
}

}  // namespace

void RegisterDemoCommand(CLI::App& app) {
  CLI::App* command =
      app.add_subcommand("demo", "Generate the demo scene in the local data folder");
  auto data = std::make_shared<fs::path>();
  command->add_option("--data", *data,
                      "Data folder (default: $PIAZZA_DATA or ~/.local/share/piazza)");
  command->callback([data] { RunDemo(data->empty() ? DefaultDataDir() : *data); });
}

int RunHeadlessDemo() { return RunDemo(DefaultDataDir()); }

}  // namespace piazza::app
