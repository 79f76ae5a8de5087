#include "core/dense/densify.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cstring>
#include <functional>
#include <map>
#include <set>
#include <sstream>

#include "core/compare/cloud_io.h"
#include "core/dense/map_reuse.h"
#include "core/dense/undistortion.h"
#include "core/image/codec.h"
#include "core/scene/colmap_io.h"
#include "core/scene/dense_map_io.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "core/util/timer.h"

namespace piazza::dense {
namespace fs = std::filesystem;
namespace {

DenseMap ToDenseMap(const cv::Mat& mat) {
  PZ_CHECK(mat.depth() == CV_32F);
  DenseMap map(mat.cols, mat.rows, mat.channels());
  for (int y = 0; y < mat.rows; ++y) {
    const float* row = mat.ptr<float>(y);
    for (int x = 0; x < mat.cols; ++x) {
      for (int c = 0; c < mat.channels(); ++c) map.At(y, x, c) = row[x * mat.channels() + c];
    }
  }
  return map;
}

cv::Mat FromDenseMap(const DenseMap& map) {
  cv::Mat mat(map.height, map.width, CV_32FC(map.channels));
  for (int y = 0; y < map.height; ++y) {
    float* row = mat.ptr<float>(y);
    for (int x = 0; x < map.width; ++x) {
      for (int c = 0; c < map.channels; ++c) row[x * map.channels + c] = map.At(y, x, c);
    }
  }
  return mat;
}

void WriteMat(const fs::path& path, const cv::Mat& mat) {
  EnsureDirectory(path.parent_path());
  WriteDenseMap(path, ToDenseMap(mat));
}

// The map at `path` if it exists with the expected size and channels; empty otherwise.
cv::Mat ReadMatIfValid(const fs::path& path, cv::Size size, int channels) {
  if (!fs::exists(path)) return {};
  try {
    const DenseMap map = ReadDenseMap(path);
    if (map.width != size.width || map.height != size.height || map.channels != channels) return {};
    return FromDenseMap(map);
  } catch (const IoError& error) {
    spdlog::warn("recomputing {}: {}", path.string(), error.what());
    return {};
  }
}

cv::Mat ReadMat(const fs::path& path, cv::Size size, int channels) {
  cv::Mat mat = ReadMatIfValid(path, size, channels);
  if (mat.empty()) {
    std::error_code ignored;
    fs::remove(path, ignored);  // So the next run sees it missing and computes it again.
    throw IoError(path, "missing or damaged dense map (removed: the next run recomputes it)");
  }
  return mat;
}

// The three maps a pass writes for a view: depth, normal, photometric cost.
struct MapFiles {
  fs::path depth, normal, cost;
};

// True when all three are on disk, whole and of the view's size.
bool HasMaps(const MapFiles& files, cv::Size size) {
  return IsWholeDenseMap(files.depth, size.width, size.height, 1) &&
         IsWholeDenseMap(files.normal, size.width, size.height, 3) &&
         IsWholeDenseMap(files.cost, size.width, size.height, 1);
}

DepthNormalMap ReadMaps(const MapFiles& files, cv::Size size) {
  DepthNormalMap map;
  map.depth = ReadMat(files.depth, size, 1);
  map.normal = ReadMat(files.normal, size, 3);
  map.cost = ReadMat(files.cost, size, 1);
  return map;
}

// The depth map last: a depth map on disk means its normal and cost maps are there too.
void WriteMaps(const MapFiles& files, const DepthNormalMap& map) {
  WriteMat(files.normal, map.normal);
  WriteMat(files.cost, map.cost);
  WriteMat(files.depth, map.depth);
}

struct ViewState {
  const Image* image = nullptr;
  const Camera* camera = nullptr;  // Undistorted.
  ViewSelection selection;
  cv::Mat gray;  // CV_8UC1, undistorted.
  StereoView Stereo() const {
    StereoView view;
    gray.convertTo(view.gray, CV_32FC1);
    Eigen::Matrix3d k = camera->CalibrationMatrix();
    k(0, 2) -= 0.5;  // COLMAP pixel centres at +0.5, OpenCV's at the integer.
    k(1, 2) -= 0.5;
    view.calibration = k.cast<float>();
    view.rotation = image->cam_from_world.rotation.toRotationMatrix().cast<float>();
    view.translation = image->cam_from_world.translation.cast<float>();
    return view;
  }
};

// Stamp of the options every map depends on: a change of any recomputes them all.
std::string OptionsStamp(const DenseOptions& options) {
  std::ostringstream out;
  out.precision(17);
  const PatchMatchOptions& p = options.patch_match;
  const ViewSelectionOptions& s = options.selection;
  out << "piazza-dense 2\n"
      << "max_image_size " << options.max_image_size << "\n"
      << "selection " << s.max_source_views << " " << s.min_shared_points << " "
      << s.min_triangulation_deg << " " << s.ideal_triangulation_deg << " " << s.min_depth_points
      << " " << s.depth_margin << "\n"
      << "patch_match " << p.window_radius << " " << p.window_step << " " << p.sigma_spatial << " "
      << p.sigma_color << " " << p.num_iterations << " " << p.num_fine_iterations << " "
      << p.num_geometric_iterations << " " << p.coarse_max_size << " " << p.good_cost << " "
      << p.bad_cost << " " << p.min_good << " " << p.max_bad << " " << p.weight_sigma << " "
      << p.perturbation << " " << p.geom_weight << " " << p.geom_max_error << "\n"
      << "filter " << options.filter.max_cost << " " << options.filter.min_consistent_views << " "
      << options.filter.max_reprojection_px << " " << options.filter.max_relative_depth << "\n";
  return Stamp(out.str());
}

// Keeps only sources that get a depth map themselves (the geometric pass reads theirs); a
// view left without a source gets none either, which may in turn remove it elsewhere.
void KeepUsableSources(std::vector<ViewSelection>* selections) {
  for (bool changed = true; changed;) {
    changed = false;
    std::set<image_t> usable;
    for (const ViewSelection& selection : *selections) {
      if (selection.usable) usable.insert(selection.image_id);
    }
    for (ViewSelection& selection : *selections) {
      if (!selection.usable) continue;
      for (size_t i = selection.sources.size(); i-- > 0;) {
        if (usable.count(selection.sources[i])) continue;
        selection.sources.erase(selection.sources.begin() + static_cast<long>(i));
        selection.scores.erase(selection.scores.begin() + static_cast<long>(i));
      }
      if (selection.sources.empty()) {
        selection.usable = false;
        selection.reason = "none of its source views gets a depth map";
        changed = true;
      }
    }
  }
}

}  // namespace

DenseSummary Densify(const Reconstruction& input, const fs::path& images_root,
                     const fs::path& workspace, const DenseOptions& options,
                     const Progress& progress) {
  return Densify(
      input, [&images_root](const Image& image) { return images_root / image.name; }, workspace,
      options, progress);
}

DenseSummary Densify(const Reconstruction& input, const ImageLocator& locate,
                     const fs::path& workspace, const DenseOptions& options,
                     const Progress& progress) {
  PZ_CHECK(options.Check());
  Timer timer;
  DenseSummary summary;
  const fs::path stereo = workspace / "stereo";
  EnsureDirectory(stereo);
  const fs::path records_path = stereo / "piazza-views.json";
  ViewRecords records = ReadViewRecords(records_path);
  const std::string options_stamp = OptionsStamp(options);
  if (records.options != options_stamp) {
    for (const char* sub : {"depth_maps", "normal_maps", "cost_maps", "raw"}) {
      fs::remove_all(stereo / sub);
    }
    fs::remove(stereo / "piazza-dense.txt");  // What earlier versions kept instead.
    records = ViewRecords();
    records.options = options_stamp;
  }

  // Where every registered view is now; in live mode a view that has moved since the last
  // run (or is new) waits for the next one.
  Reconstruction settled = input;
  std::map<std::string, ViewGeometry> current;
  for (const auto& [id, image] : input.Images()) {
    if (!image.registered) continue;
    ++summary.num_views;
    const Camera& camera = input.GetCamera(image.camera_id);
    const double scale =
        static_cast<double>(UndistortedCamera(camera, options.max_image_size).width) /
        static_cast<double>(camera.width);
    const ViewGeometry geometry = GeometryOf(input, image, scale);
    ViewRecord& record = records.views[image.name];
    if (options.only_settled &&
        !(record.seen && PixelShift(*record.seen, geometry) <= options.reuse_tolerance_px)) {
      settled.GetImage(id).registered = false;
      ++summary.num_unsettled;
    }
    record.seen = geometry;
    current[image.name] = geometry;
  }
  WriteViewRecords(records_path, records);  // What was seen counts even if this run fails.

  const Reconstruction model = UndistortReconstruction(settled, options.max_image_size);
  if (model.Images().size() < 2) {
    throw NotEnoughViews(
        "dense matching needs at least 2 registered views; the model has " +
        std::to_string(model.Images().size()) +
        (summary.num_unsettled > 0
             ? " whose poses have settled (" + std::to_string(summary.num_unsettled) + " moved)"
             : std::string()));
  }
  // Undistort every view (the images are needed whole: each is a source for others).
  std::vector<ViewState> views;
  std::map<image_t, size_t> index_of;
  progress.BeginStage("undistorting images", model.Images().size());
  for (const auto& [id, image] : model.Images()) {
    progress.ThrowIfCancelled();
    const fs::path source_path = locate(image);
    if (!fs::exists(source_path)) throw IoError(source_path, "image of the model not found");
    const cv::Mat original = ReadImage(source_path);
    const Camera& camera = input.GetCamera(image.camera_id);
    if (static_cast<size_t>(original.cols) != camera.width ||
        static_cast<size_t>(original.rows) != camera.height) {
      throw IoError(source_path, "image is " + std::to_string(original.cols) + "x" +
                                     std::to_string(original.rows) + " but its camera " +
                                     std::to_string(camera.camera_id) + " is " +
                                     std::to_string(camera.width) + "x" +
                                     std::to_string(camera.height));
    }
    const Camera& pinhole = model.GetCamera(image.camera_id);
    const cv::Mat undistorted = UndistortImage(original, camera, pinhole);
    const fs::path out_path = workspace / "images" / image.name;
    EnsureDirectory(out_path.parent_path());
    // In the source's format (by its name; PNG for a name without a known extension).
    const std::vector<uint8_t> encoded =
        FormatOfExtension(image.name).value_or(ImageFormat::kPng) == ImageFormat::kJpeg
            ? EncodeJpeg(undistorted, 95)
            : EncodePng(undistorted);
    WriteFileAtomic(
        out_path, std::string_view(reinterpret_cast<const char*>(encoded.data()), encoded.size()));
    ViewState view;
    view.image = &image;
    view.camera = &pinhole;
    cv::cvtColor(undistorted, view.gray, cv::COLOR_BGR2GRAY);
    index_of[id] = views.size();
    views.push_back(std::move(view));
    progress.Advance();
  }
  progress.EndStage();
  WriteColmapModel(model, workspace / "sparse", ModelFormat::kBinary);

  std::vector<ViewSelection> selections = SelectViews(model, options.selection);
  KeepUsableSources(&selections);
  std::map<std::string, image_t> usable_by_name;
  for (const ViewSelection& selection : selections) {
    if (selection.usable)
      usable_by_name[model.GetImage(selection.image_id).name] = selection.image_id;
  }
  for (ViewSelection& selection : selections) {
    // A full list of sources the maps on disk were computed with stays while all of them
    // are still there: a slightly better source is not worth recomputing the view.
    const MapRecord& map = records.views[model.GetImage(selection.image_id).name].photometric;
    std::vector<std::string> recorded;  // The sources the photometric map was computed with.
    for (size_t i = 1; i < map.used.size(); ++i) recorded.push_back(map.used[i].first);
    if (selection.usable && !map.token.empty() &&
        static_cast<int>(recorded.size()) == options.selection.max_source_views &&
        std::all_of(recorded.begin(), recorded.end(),
                    [&](const std::string& name) { return usable_by_name.count(name) > 0; })) {
      selection.sources.clear();
      for (const std::string& name : recorded) selection.sources.push_back(usable_by_name.at(name));
      selection.scores.assign(selection.sources.size(), 0.0);
    }
    views[index_of.at(selection.image_id)].selection = selection;
  }
  {
    std::string patch_match_cfg, fusion_cfg;
    for (const ViewState& view : views) {
      if (!view.selection.usable) {
        summary.skipped.push_back(view.image->name + ": " + view.selection.reason);
        continue;
      }
      patch_match_cfg += view.image->name + "\n";
      for (size_t i = 0; i < view.selection.sources.size(); ++i) {
        patch_match_cfg += (i ? ", " : "") + model.GetImage(view.selection.sources[i]).name;
      }
      patch_match_cfg += "\n";
      fusion_cfg += view.image->name + "\n";
    }
    WriteFileAtomic(stereo / "patch-match.cfg", patch_match_cfg);
    WriteFileAtomic(stereo / "fusion.cfg", fusion_cfg);
  }
  auto map_path = [&](const char* kind, const std::string& name, const char* pass) {
    return stereo / kind / (name + "." + pass + ".bin");
  };
  // Photometric and geometric (filtered) maps in COLMAP's folders; raw (unfiltered
  // geometric) ones in Piazza's.
  auto pass_files = [&](const std::string& name, const char* pass) {
    return MapFiles{map_path("depth_maps", name, pass), map_path("normal_maps", name, pass),
                    map_path("cost_maps", name, pass)};
  };
  auto raw_files = [&](const std::string& name) {
    return MapFiles{map_path("raw", name, "depth"), map_path("raw", name, "normal"),
                    map_path("raw", name, "cost")};
  };
  auto sources_of = [&](const ViewState& view) {
    std::vector<const ViewState*> sources;
    for (const image_t id : view.selection.sources) sources.push_back(&views[index_of.at(id)]);
    return sources;
  };
  // A view's sources as stereo views, each with its depth map of `kind`/`pass` when given.
  auto stereo_sources = [&](const ViewState& view, const char* kind = nullptr,
                            const char* pass = nullptr) {
    std::vector<StereoView> sources;
    for (const ViewState* source : sources_of(view)) {
      StereoView stereo_source = source->Stereo();
      if (kind != nullptr) {
        stereo_source.depth =
            ReadMat(map_path(kind, source->image->name, pass), source->gray.size(), 1);
      }
      sources.push_back(std::move(stereo_source));
    }
    return sources;
  };
  std::vector<ViewState*> usable;
  for (ViewState& view : views) {
    if (view.selection.usable) usable.push_back(&view);
  }

  // Whether a pass's maps of a view can be kept: see map_reuse.h. `inputs` are the tokens of
  // the maps the pass reads, as they are on disk now.
  const auto geometries_used = [&](const ViewState* view) {
    std::vector<std::pair<std::string, ViewGeometry>> used = {
        {view->image->name, current.at(view->image->name)}};
    for (const ViewState* source : sources_of(*view)) {
      used.emplace_back(source->image->name, current.at(source->image->name));
    }
    return used;
  };
  std::vector<double> moved;  // The largest shift of each map dropped for a move, pixels.
  const auto reusable = [&](const MapRecord& map, const ViewState* view,
                            const std::vector<std::string>& inputs, const MapFiles& files) {
    if (map.token.empty() || map.inputs != inputs || !HasMaps(files, view->gray.size())) {
      return false;
    }
    const auto now = geometries_used(view);
    if (map.used.size() != now.size()) return false;
    double worst = 0.0;
    for (size_t i = 0; i < now.size(); ++i) {
      if (map.used[i].first != now[i].first) return false;  // Other sources.
      worst = std::max(worst, PixelShift(map.used[i].second, now[i].second));
    }
    if (worst <= options.reuse_tolerance_px) return true;
    moved.push_back(worst);
    return false;
  };
  // Computes a pass's maps of a view unless they can be kept; the record is cleared on disk
  // before the files are replaced, so a half-replaced map is never taken for the old one.
  const auto run_pass = [&](MapRecord ViewRecord::*pass, ViewState* view,
                            const std::vector<std::string>& inputs, const MapFiles& files,
                            const std::function<void()>& compute) {
    MapRecord& map = records.views[view->image->name].*pass;
    if (reusable(map, view, inputs, files)) return false;
    if (!map.token.empty()) {
      map = MapRecord();
      WriteViewRecords(records_path, records);
    }
    compute();
    map.token = NewToken();
    map.used = geometries_used(view);
    map.inputs = inputs;
    WriteViewRecords(records_path, records);
    return true;
  };
  // The tokens a pass of `view` reads: its own map of the previous pass, then its sources'.
  const auto tokens_of = [&](MapRecord ViewRecord::*pass, const ViewState* view) {
    std::vector<std::string> tokens = {(records.views[view->image->name].*pass).token};
    for (const ViewState* source : sources_of(*view)) {
      tokens.push_back((records.views[source->image->name].*pass).token);
    }
    return tokens;
  };

  // Photometric pass.
  progress.BeginStage("photometric depth maps", usable.size());
  for (ViewState* view : usable) {
    progress.ThrowIfCancelled();
    const std::string& name = view->image->name;
    if (run_pass(&ViewRecord::photometric, view, {}, pass_files(name, "photometric"), [&] {
          const DepthNormalMap map = EstimateDepthMap(
              view->Stereo(), stereo_sources(*view), static_cast<float>(view->selection.depth_min),
              static_cast<float>(view->selection.depth_max), options.patch_match, progress);
          WriteMaps(pass_files(name, "photometric"), map);
        })) {
      ++summary.num_photometric_computed;
    }
    progress.Advance();
  }
  progress.EndStage();

  // Geometric pass against the sources' photometric depths, kept raw until every view has
  // one, then filtered against the sources' raw geometric depths.
  progress.BeginStage("geometric depth maps", usable.size());
  for (ViewState* view : usable) {
    progress.ThrowIfCancelled();
    const std::string& name = view->image->name;
    const cv::Size size = view->gray.size();
    if (run_pass(&ViewRecord::raw, view, tokens_of(&ViewRecord::photometric, view), raw_files(name),
                 [&] {
                   const std::vector<StereoView> sources =
                       stereo_sources(*view, "depth_maps", "photometric");
                   DepthNormalMap initial;
                   initial.depth = ReadMat(map_path("depth_maps", name, "photometric"), size, 1);
                   initial.normal = ReadMat(map_path("normal_maps", name, "photometric"), size, 3);
                   const DepthNormalMap map =
                       RefineGeometric(view->Stereo(), sources, initial,
                                       static_cast<float>(view->selection.depth_min),
                                       static_cast<float>(view->selection.depth_max),
                                       options.patch_match, progress);
                   WriteMaps(raw_files(name), map);
                 })) {
      ++summary.num_geometric_computed;
    }
    progress.Advance();
  }
  progress.EndStage();

  progress.BeginStage("filtering depth maps", usable.size());
  double valid_sum = 0.0;
  for (ViewState* view : usable) {
    progress.ThrowIfCancelled();
    const std::string& name = view->image->name;
    const cv::Size size = view->gray.size();
    const MapFiles final_files = pass_files(name, "geometric");
    cv::Mat final_depth;
    if (run_pass(&ViewRecord::filtered, view, tokens_of(&ViewRecord::raw, view), final_files, [&] {
          DepthNormalMap map = ReadMaps(raw_files(name), size);
          const std::vector<StereoView> sources = stereo_sources(*view, "raw", "depth");
          FilterDepthMap(&map, view->Stereo(), sources, options.filter);
          WriteMaps(final_files, map);
          final_depth = map.depth;
        })) {
      ++summary.num_filtered_computed;
    } else {
      final_depth = ReadMat(final_files.depth, size, 1);
      ++summary.num_reused;
    }
    valid_sum += static_cast<double>(cv::countNonZero(final_depth > 0)) /
                 static_cast<double>(final_depth.total());
    progress.Advance();
  }
  progress.EndStage();
  if (!moved.empty()) {
    std::sort(moved.begin(), moved.end());
    spdlog::info("dense: {} maps recomputed because a view moved (median {:.2f} px, max {:.2f} px)",
                 moved.size(), moved[moved.size() / 2], moved.back());
  }
  summary.num_depth_maps = usable.size();
  summary.mean_valid_fraction = usable.empty() ? 0.0 : valid_sum / usable.size();
  // Fusion over each view's sources and the views that use it as a source.
  std::vector<FusionView> fusion_views;
  std::map<image_t, int> fusion_index;
  for (ViewState* view : usable) {
    fusion_index[view->image->image_id] = static_cast<int>(fusion_views.size());
    const std::string& name = view->image->name;
    const cv::Size size = view->gray.size();
    const StereoView stereo_view = view->Stereo();
    FusionView fusion;
    fusion.calibration = stereo_view.calibration;
    fusion.rotation = stereo_view.rotation;
    fusion.translation = stereo_view.translation;
    DepthNormalMap maps = ReadMaps(pass_files(name, "geometric"), size);
    fusion.depth = std::move(maps.depth);
    fusion.normal = std::move(maps.normal);
    fusion.cost = std::move(maps.cost);
    fusion.color = ReadImage(workspace / "images" / name);
    if (fusion.color.size() != size)
      throw IoError(workspace / "images" / name, "undistorted image unreadable");
    fusion.device_id = view->image->device_id;
    fusion_views.push_back(std::move(fusion));
  }
  for (ViewState* view : usable) {
    FusionView& fusion = fusion_views[fusion_index.at(view->image->image_id)];
    for (const image_t source : view->selection.sources) {
      if (!fusion_index.count(source)) continue;
      const int j = fusion_index.at(source);
      auto& mine = fusion.neighbors;
      if (std::find(mine.begin(), mine.end(), j) == mine.end()) mine.push_back(j);
      auto& theirs = fusion_views[j].neighbors;
      const int i = fusion_index.at(view->image->image_id);
      if (std::find(theirs.begin(), theirs.end(), i) == theirs.end()) theirs.push_back(i);
    }
  }
  const PointCloud cloud = FuseDepthMaps(fusion_views, options.fusion, progress);
  summary.num_points = cloud.size();
  summary.cloud = workspace / "dense.ply";
  if (cloud.empty()) {
    throw NotEnoughViews("fusion found no point seen consistently by " +
                         std::to_string(options.fusion.min_num_views) + " views");
  }
  WriteCloud(summary.cloud, cloud);
  summary.seconds = timer.ElapsedSeconds();
  return summary;
}

}  // namespace piazza::dense
