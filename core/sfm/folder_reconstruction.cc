#include "core/sfm/folder_reconstruction.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <map>
#include <optional>
#include <span>

#include "core/image/codec.h"
#include "core/scene/colmap_io.h"
#include "core/scene/exif.h"
#include "core/sfm/streaming_reconstructor.h"
#include "core/util/file.h"
#include "core/util/timer.h"

namespace piazza {
namespace fs = std::filesystem;

bool IsImageFile(const fs::path& path) {
  std::string extension = path.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(), ::tolower);
  return extension == ".jpg" || extension == ".jpeg" || extension == ".png" ||
         extension == ".tif" || extension == ".tiff" || extension == ".ppm" ||
         extension == ".pgm" || extension == ".bmp";
}

namespace {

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
std::vector<Source> CollectSources(const FolderReconstructionOptions& args) {
  std::vector<Source> sources;
  for (size_t i = 0; i < args.images.size(); ++i) {
    if (!fs::is_directory(args.images[i])) throw IoError(args.images[i], "is not a folder");
    // Absolute, so that a folder given as "images" or "images/" has a parent to name its
    // frames from ("images/0001.jpg") and a name for its device.
    fs::path dir = fs::absolute(args.images[i]).lexically_normal();
    if (!dir.has_filename() && dir.has_parent_path()) dir = dir.parent_path();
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

}  // namespace

FolderReconstructionSummary ReconstructFolders(
    const FolderReconstructionOptions& args,
    const std::function<void(const FolderFrame&)>& on_frame, const Progress& progress) {
  if (fs::exists(args.output / "sparse") && !args.force) {
    throw IoError(args.output / "sparse", "exists; choose a new output folder or pass --force");
  }
  const std::vector<Source> sources = CollectSources(args);

  StreamingOptions options;
  options.camera_model = args.camera_model;
  options.calibration = args.calibration;
  options.features.max_image_size = args.max_image_size;
  if (args.max_features > 0) {
    options.features.max_num_features = args.max_features;
    options.features.max_num_features_photo = args.max_features;
  }
  options.features.type = args.features;
  options.mapper.guard_repeated_structure = args.guard_repeated_structure;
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
  // Reads the next readable frame of `order` (unreadable ones are reported and skipped).
  size_t next = 0;
  std::map<std::string, std::optional<double>> exif_focals;
  auto read_next = [&]() -> std::optional<FrameInput> {
    while (next < order.size()) {
      const auto& [source, file] = order[next++];
      FrameInput frame;
      frame.name = fs::relative(*file, source->root).generic_string();
      // Read once: the pixels, and the focal length the EXIF block records.
      std::string bytes;
      try {
        bytes = ReadFileToString(*file);
      } catch (const IoError&) {
        bytes.clear();
      }
      const std::span<const uint8_t> data(reinterpret_cast<const uint8_t*>(bytes.data()),
                                          bytes.size());
      if (!bytes.empty()) {
        try {
          frame.image = DecodeImage(data);
        } catch (const IoError&) {
          frame.image.release();
        }
      }
      if (frame.image.empty()) {
        failures.push_back({{"name", frame.name}, {"reason", "unreadable image"}});
        FolderFrame line;
        line.index = next;
        line.total = order.size();
        line.name = frame.name;
        line.unreadable = true;
        line.status = "unreadable image, skipped";
        if (on_frame) on_frame(line);
        continue;
      }
      frame.device = DeviceFromName(source->device);
      frame.capture_time = static_cast<double>(next);
      std::optional<double> exif_focal;
      if (const auto exif = ReadExifFocal(data)) {
        exif_focal = ExifFocalPx(*exif, static_cast<size_t>(frame.image.cols),
                                 static_cast<size_t>(frame.image.rows));
      }
      if (args.focal_px > 0) {
        frame.focal_px = args.focal_px;
      } else if (exif_focal) {
        frame.focal_px = exif_focal;
      }
      exif_focals[frame.name] = exif_focal;
      return frame;
    }
    return std::nullopt;
  };
  std::map<std::string, size_t> index_of;  // Frame name -> its position in `order`.
  // Reports the frame whose steps just ran.
  auto report_frame = [&] {
    const FrameResult& result = reconstructor.last_frame();
    const std::string& name = reconstructor.current_frame();
    const auto snapshot = reconstructor.LatestSnapshot();
    size_t registered = 0;  // In every model; the snapshot shows the largest.
    for (const auto& [id, image] : reconstructor.reconstruction().Images()) {
      registered += image.registered ? 1 : 0;
    }
    const std::optional<double>& exif_focal = exif_focals[name];
    frames.push_back({{"name", name},
                      {"status", result.Describe()},
                      {"seconds", result.seconds},
                      {"seconds_to_snapshot", result.seconds_to_snapshot},
                      {"exif_focal_px", exif_focal ? nlohmann::json(*exif_focal) : nullptr},
                      {"model_images", snapshot->cameras.size()},
                      {"models", snapshot->num_models},
                      {"registered_images", registered}});
    FolderFrame line;
    line.index = index_of[name];
    line.total = order.size();
    line.name = name;
    line.status = result.Describe();
    line.num_features = result.num_features;
    line.num_pairs = result.num_verified_pairs;
    line.seconds = result.seconds;
    line.model_images = snapshot->cameras.size();
    line.model_points = snapshot->points.size();
    if (on_frame) on_frame(line);
  };
  // The next frame is submitted as soon as the engine took up the previous one, so its
  // features are extracted while the previous one is matched, registered and adjusted.
  auto feed = [&] {
    if (reconstructor.NumWaitingFrames() > 0) return;
    if (std::optional<FrameInput> frame = read_next()) {
      index_of[frame->name] = next;
      reconstructor.Submit(std::move(*frame));
    }
  };
  try {
    feed();
    while (!reconstructor.Idle()) {
      progress.ThrowIfCancelled();
      // A frame's steps are done when the next frame's first step comes up.
      if (reconstructor.NextAction() == PipelineAction::kExtract &&
          !reconstructor.current_frame().empty()) {
        report_frame();
      }
      reconstructor.Step();
      feed();
    }
    if (!reconstructor.current_frame().empty()) report_frame();
  } catch (...) {
    reconstructor.DropQueued();
    throw;
  }
  reconstructor.Finish(progress);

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
      {"features", FeatureTypeName(args.features)},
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
        {"filtering", t.filtering},
        {"snapshot", t.snapshot},
        {"global_ba_background", t.global_ba_background}}},
      {"background_adjustments_applied", t.background_adjustments_applied},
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
  FolderReconstructionSummary summary;
  summary.images_total = order.size();
  summary.images_registered = stats.num_registered_images;
  summary.points = stats.num_points3D;
  summary.mean_reprojection_error_px = stats.mean_reprojection_error;
  summary.seconds = timer.ElapsedSeconds();
  summary.model_dir = args.output / "sparse";
  summary.report = args.output / "report.json";
  summary.images_root = sources.front().root;
  for (const Source& source : sources) {
    if (source.root != summary.images_root) summary.images_root.clear();
  }
  return summary;
}

}  // namespace piazza
