// piazza reconstruct: feeds image folders through the streaming engine in capture order and
// writes the model and a report.

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cstdio>
#include <iostream>

#include "app/commands.h"
#include "core/scene/colmap_io.h"
#include "core/sfm/streaming_reconstructor.h"
#include "core/util/file.h"
#include "core/util/timer.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

struct ReconstructArgs {
  std::vector<fs::path> images;
  std::vector<std::string> devices;
  fs::path output;
  std::string camera_model = "RADIAL";
  std::string calibration = "per-device";
  double focal_px = 0.0;
  int max_image_size = 1600;
  int max_features = 3000;
  bool force = false;
};

bool IsImageFile(const fs::path& path) {
  std::string extension = path.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(), ::tolower);
  return extension == ".jpg" || extension == ".jpeg" || extension == ".png" ||
         extension == ".tif" || extension == ".tiff" || extension == ".ppm" ||
         extension == ".pgm" || extension == ".bmp";
}

std::vector<fs::path> ImagesIn(const fs::path& dir) {
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (entry.is_regular_file() && IsImageFile(entry.path())) files.push_back(entry.path());
  }
  std::sort(files.begin(), files.end());
  return files;
}

struct Source {
  std::string device;
  fs::path root;  // Names are relative to it.
  std::vector<fs::path> files;
};

// Each --images folder is a device; a folder without images of its own whose subfolders
// hold images (as `piazza synth` writes them) contributes one device per subfolder.
std::vector<Source> CollectSources(const ReconstructArgs& args) {
  std::vector<Source> sources;
  for (size_t i = 0; i < args.images.size(); ++i) {
    const fs::path& dir = args.images[i];
    if (!fs::is_directory(dir)) throw IoError(dir, "is not a folder");
    std::vector<fs::path> files = ImagesIn(dir);
    if (!files.empty()) {
      const std::string device =
          i < args.devices.size() ? args.devices[i] : dir.filename().string();
      sources.push_back({device, dir.parent_path(), std::move(files)});
      continue;
    }
    std::vector<fs::path> subfolders;
    for (const auto& entry : fs::directory_iterator(dir)) {
      if (entry.is_directory()) subfolders.push_back(entry.path());
    }
    std::sort(subfolders.begin(), subfolders.end());
    for (const fs::path& sub : subfolders) {
      std::vector<fs::path> sub_files = ImagesIn(sub);
      if (!sub_files.empty())
        sources.push_back({sub.filename().string(), dir, std::move(sub_files)});
    }
    if (sources.empty() || sources.back().root != dir) {
      throw IoError(dir, "holds no images (.jpg, .png, .tif, ...) nor folders of images");
    }
  }
  return sources;
}

// Splits "MAKE MODEL OS" loosely: the first word is the manufacturer.
Device DeviceFromName(const std::string& name) {
  Device device;
  device.account = "local";
  const size_t space = name.find(' ');
  device.manufacturer = space == std::string::npos ? name : name.substr(0, space);
  device.model = space == std::string::npos ? "" : name.substr(space + 1);
  return device;
}

void RunReconstruct(const ReconstructArgs& args) {
  const std::optional<CameraModelId> model = CameraModelFromName(args.camera_model);
  if (!model)
    throw CLI::ValidationError("--camera-model", "unknown camera model " + args.camera_model);
  if (fs::exists(args.output / "sparse") && !args.force) {
    throw IoError(args.output / "sparse", "exists; choose a new output folder or pass --force");
  }
  const std::vector<Source> sources = CollectSources(args);

  StreamingOptions options;
  options.camera_model = *model;
  options.calibration = CalibrationPolicyFromName(args.calibration);
  options.features.max_image_size = args.max_image_size;
  options.features.max_num_features = args.max_features;
  StreamingReconstructor reconstructor(options);

  // Capture order: devices interleaved, each in name order.
  std::vector<std::pair<const Source*, const fs::path*>> order;
  size_t longest = 0;
  for (const Source& source : sources) longest = std::max(longest, source.files.size());
  for (size_t i = 0; i < longest; ++i) {
    for (const Source& source : sources) {
      if (i < source.files.size()) order.emplace_back(&source, &source.files[i]);
    }
  }

  const Timer timer;
  nlohmann::json failures = nlohmann::json::array();
  nlohmann::json frames = nlohmann::json::array();  // Per frame: latency and model size.
  size_t done = 0;
  for (const auto& [source, file] : order) {
    ++done;
    FrameInput frame;
    frame.name = fs::relative(*file, source->root).generic_string();
    frame.image = cv::imread(file->string(), cv::IMREAD_COLOR);
    if (frame.image.empty()) {
      std::fprintf(stderr, "[%zu/%zu] %s: unreadable image, skipped\n", done, order.size(),
                   frame.name.c_str());
      failures.push_back({{"name", frame.name}, {"reason", "unreadable image"}});
      continue;
    }
    frame.device = DeviceFromName(source->device);
    frame.capture_time = static_cast<double>(done);
    if (args.focal_px > 0) frame.focal_px = args.focal_px;
    const FrameResult result = reconstructor.AddFrame(frame);
    const auto snapshot = reconstructor.LatestSnapshot();
    frames.push_back({{"name", frame.name},
                      {"status", result.status},
                      {"seconds", result.seconds},
                      {"model_images", snapshot->cameras.size()}});
    std::fprintf(
        stderr,
        "[%zu/%zu] %s: %s (%zu features, %zu pairs, %.2f s); model %zu images, %zu points\n", done,
        order.size(), frame.name.c_str(), result.status.c_str(), result.num_features,
        result.num_verified_pairs, result.seconds, snapshot->cameras.size(),
        snapshot->points.size());
  }
  reconstructor.Finish(Progress(MakeConsoleProgress(), CancelToken()));

  // The largest model goes to sparse/; models that could not be merged with it (frames with
  // no overlap) to sparse_extra/1, 2, ... in their own frames.
  const size_t num_models = reconstructor.NumModels();
  const Reconstruction model_out = num_models > 0 ? reconstructor.Model(0) : Reconstruction();
  WriteColmapModel(model_out, args.output / "sparse", ModelFormat::kBinary);
  std::filesystem::remove_all(args.output / "sparse_extra");  // From an earlier (--force) run.
  nlohmann::json extra_models = nlohmann::json::array();
  for (size_t rank = 1; rank < num_models; ++rank) {
    const Reconstruction extra = reconstructor.Model(rank);
    const std::filesystem::path path = args.output / "sparse_extra" / std::to_string(rank);
    EnsureDirectory(path);
    WriteColmapModel(extra, path, ModelFormat::kBinary);
    extra_models.push_back(
        {{"path", path.string()}, {"images_registered", extra.Statistics().num_registered_images}});
  }
  const ModelStatistics stats = model_out.Statistics();
  for (const auto& [id, image] : reconstructor.reconstruction().Images()) {
    if (image.registered && !model_out.GetImage(id).registered) {
      failures.push_back({{"name", image.name}, {"reason", "in a separate model"}});
    }
  }
  for (const auto& [id, reason] : reconstructor.PendingFrames()) {
    failures.push_back(
        {{"name", reconstructor.reconstruction().GetImage(id).name}, {"reason", reason}});
  }
  const StageTimes& t = reconstructor.stage_times();
  nlohmann::json report = {
      {"images_total", order.size()},
      {"images_registered", stats.num_registered_images},
      {"points", stats.num_points3D},
      {"observations", stats.num_observations},
      {"mean_track_length", stats.mean_track_length},
      {"mean_reprojection_error_px", stats.mean_reprojection_error},
      {"seconds_total", timer.ElapsedSeconds()},
      {"seconds_per_stage",
       {{"extraction", t.extraction},
        {"retrieval", t.retrieval},
        {"matching_cpu", t.matching},
        {"verification_cpu", t.verification},
        {"registration", t.registration},
        {"triangulation", t.triangulation},
        {"local_ba", t.local_ba},
        {"global_ba", t.global_ba},
        {"filtering", t.filtering}}},
      {"failed", failures},
      {"extra_models", extra_models},
      {"frames", frames},
  };
  nlohmann::json cameras = nlohmann::json::array();
  for (const auto& [id, camera] : model_out.Cameras()) {
    cameras.push_back({{"camera_id", id},
                       {"model", camera.ModelName()},
                       {"width", camera.width},
                       {"height", camera.height},
                       {"params", camera.params}});
  }
  report["cameras"] = cameras;
  WriteFileAtomic(args.output / "report.json", report.dump(2) + "\n");
  std::printf("registered %zu of %zu images, %zu points, mean reprojection error %.3f px, %.1f s\n",
              stats.num_registered_images, order.size(), stats.num_points3D,
              stats.mean_reprojection_error, timer.ElapsedSeconds());
  std::printf("model: %s\nreport: %s\n", (args.output / "sparse").string().c_str(),
              (args.output / "report.json").string().c_str());
}

}  // namespace

void RegisterReconstructCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "reconstruct", "Reconstruct image folders with the streaming engine (one device per folder)");
  auto args = std::make_shared<ReconstructArgs>();
  command->add_option("--images", args->images, "Image folder (repeat for several devices)")
      ->required();
  command->add_option("--device", args->devices, "Device name for the matching --images folder");
  command->add_option("--output", args->output, "Output folder (model in sparse/, report.json)")
      ->required();
  command->add_option("--camera-model", args->camera_model, "SIMPLE_RADIAL, RADIAL, OPENCV, ...")
      ->capture_default_str();
  command->add_option("--calibration", args->calibration, "per-device or per-image")
      ->check(CLI::IsMember({"per-device", "per-image"}))
      ->capture_default_str();
  command->add_option("--focal-px", args->focal_px, "Focal length prior in pixels")
      ->check(CLI::PositiveNumber);
  command->add_option("--max-image-size", args->max_image_size, "Longer side for features")
      ->check(CLI::Range(64, 100000))
      ->capture_default_str();
  command->add_option("--max-features", args->max_features, "Features per image")
      ->check(CLI::Range(50, 100000))
      ->capture_default_str();
  command->add_flag("--force", args->force, "Overwrite an existing model in the output folder");
  command->callback([args] { RunReconstruct(*args); });
}

}  // namespace piazza::app
