// piazza align | compare | clean: survey clouds against a reference (core/compare).

#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "app/commands.h"
#include "core/compare/alignment.h"
#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/compare/m3c2.h"
#include "core/compare/workflows.h"
#include "core/scene/colmap_io.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/progress.h"
#include "core/util/timer.h"

namespace piazza::app {
namespace {

namespace fs = std::filesystem;

// "a,b,c" -> numbers; throws CLI::ValidationError naming the option.
std::vector<double> ParseList(const std::string& text, const std::string& option, size_t count) {
  std::vector<double> values;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t end = std::min(text.find(',', start), text.size());
    const std::string token = text.substr(start, end - start);
    char* stop = nullptr;
    const double value = std::strtod(token.c_str(), &stop);
    if (token.empty() || *stop != '\0' || !std::isfinite(value)) {
      throw CLI::ValidationError(option, "'" + text + "' is not a list of numbers");
    }
    values.push_back(value);
    start = end + 1;
  }
  if (count > 0 && values.size() != count) {
    throw CLI::ValidationError(option, "expects " + std::to_string(count) +
                                           " comma-separated "
                                           "numbers, got '" +
                                           text + "'");
  }
  return values;
}

// Progress lines of the workflows go to stderr.
void PrintLine(const std::string& line) { std::fprintf(stderr, "%s\n", line.c_str()); }

void RefuseOverwrite(const fs::path& output, bool force) {
  if (fs::exists(output) && !force) throw IoError(output, "exists; pass --force to overwrite it");
}

// Sensor positions: the camera centres of a COLMAP model folder, or the points of a cloud.
std::vector<Eigen::Vector3d> ReadSensors(const fs::path& path) {
  std::vector<Eigen::Vector3d> sensors;
  if (fs::is_directory(path)) {
    const Reconstruction model = ReadColmapModel(path);
    for (const auto& [id, image] : model.Images()) {
      if (image.registered) sensors.push_back(image.ProjectionCenter());
    }
    if (sensors.empty()) throw IoError(path, "the model has no registered camera");
    return sensors;
  }
  return ReadCloud(path).points;
}

void RegisterAlignCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "align", "Align a cloud to a reference survey: coarse fit, then ICP with scale");
  struct Args {
    fs::path reference, cloud, output, pairs, matrix;
    bool rigid = false;
    double overlap = 1.0;
    int iterations = 100;
    int point_to_plane = IcpOptions().point_to_plane_iterations;
    double min_scale = 1e-3, max_scale = 1e3;
    bool force = false;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--reference", args->reference, "Reference cloud (LAS, PLY, text)")
      ->required();
  command->add_option("--cloud", args->cloud, "Cloud to move onto the reference")->required();
  command->add_option("--output", args->output, "Aligned cloud (format by extension)")->required();
  command->add_option("--pairs", args->pairs,
                      "Point pairs for the coarse fit: lines 'x y z X Y Z' (cloud, reference)");
  command->add_flag("--rigid", args->rigid, "Keep the scale at 1 (default: estimate it)");
  command
      ->add_option("--overlap", args->overlap,
                   "Share of the cloud that overlaps the reference (trimmed ICP)")
      ->check(CLI::Range(0.01, 1.0))
      ->capture_default_str();
  command->add_option("--max-iterations", args->iterations)->capture_default_str();
  command
      ->add_option("--point-to-plane", args->point_to_plane,
                   "Point-to-plane iterations after the point-to-point ICP (0: none)")
      ->capture_default_str();
  command->add_option("--min-scale", args->min_scale)->capture_default_str();
  command->add_option("--max-scale", args->max_scale)->capture_default_str();
  command->add_option("--matrix", args->matrix,
                      "Also write the 4x4 matrix (CloudCompare's transformation text)");
  command->add_flag("--force", args->force, "Overwrite existing output files");
  command->callback([args] {
    RefuseOverwrite(args->output, args->force);
    if (!args->matrix.empty()) RefuseOverwrite(args->matrix, args->force);
    Timer timer;
    AlignFilesRequest request;
    request.reference = args->reference;
    request.cloud = args->cloud;
    request.output = args->output;
    request.pairs = args->pairs;
    request.matrix = args->matrix;
    request.icp.estimate_scale = !args->rigid;
    request.icp.overlap = args->overlap;
    request.icp.max_iterations = args->iterations;
    request.icp.point_to_plane_iterations = args->point_to_plane;
    request.icp.min_scale = args->min_scale;
    request.icp.max_scale = args->max_scale;
    const AlignFilesOutcome outcome =
        AlignCloudFiles(request, Progress(MakeConsoleProgress(), CancelToken()), PrintLine);
    std::printf("%s\n", outcome.result.Summary().c_str());
    std::printf("%s", FormatMatrix(outcome.result.reference_from_cloud.ToMatrix()).c_str());
    if (!outcome.written) throw std::runtime_error(outcome.refusal);
    std::printf("wrote %s (%.1f s)\n", args->output.string().c_str(), timer.ElapsedSeconds());
  });
}

void RegisterCompareCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "compare", "M3C2 distances between a reference and a compared cloud (CloudCompare's names)");
  struct Args {
    fs::path reference, compared, core, output, csv, sensors;
    double core_spacing = 0.0;
    std::vector<double> normal_radius, normal_diameter;
    double cylinder_radius = 0.0, projection_diameter = 0.0;
    double half_length = 0.0, max_depth = 0.0;
    std::string orientation = "+z";
    std::string origin;
    double registration_error = 0.0;
    bool median = false, single_pass = false, core_normals = false, force = false;
    int min_points = 5;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--reference", args->reference, "Cloud 1 (the reference epoch)")->required();
  command->add_option("--compared", args->compared, "Cloud 2 (the compared epoch)")->required();
  auto* core = command->add_option("--core", args->core, "Core points file");
  auto* spacing = command->add_option("--core-spacing", args->core_spacing,
                                      "Core points: the reference subsampled to this spacing");
  core->excludes(spacing);
  auto* nr = command->add_option("--normal-radius", args->normal_radius,
                                 "Normal scale as a RADIUS (several: multi-scale)");
  auto* nd = command->add_option("--normal-diameter", args->normal_diameter,
                                 "Normal scale as a DIAMETER (CloudCompare's 'normal scale')");
  nr->excludes(nd);
  auto* cr = command->add_option("--cylinder-radius", args->cylinder_radius,
                                 "Cylinder (projection) RADIUS");
  auto* pd = command->add_option("--projection-diameter", args->projection_diameter,
                                 "Cylinder DIAMETER (CloudCompare's 'projection scale')");
  cr->excludes(pd);
  auto* hl =
      command->add_option("--cylinder-half-length", args->half_length, "Cylinder HALF-length");
  auto* md = command->add_option("--max-depth", args->max_depth,
                                 "Cylinder half-length (CloudCompare's 'max depth')");
  hl->excludes(md);
  command
      ->add_option("--orientation", args->orientation,
                   "Normal orientation: +x -x +y -y +z -z origin away sensors")
      ->capture_default_str();
  command->add_option("--origin", args->origin, "X,Y,Z for --orientation origin/away");
  command->add_option("--sensors", args->sensors,
                      "Sensor positions for --orientation sensors: a COLMAP model folder (its "
                      "camera centres) or a cloud file");
  command
      ->add_option("--registration-error", args->registration_error,
                   "Added to the level of detection (same units as the clouds)")
      ->capture_default_str();
  command->add_flag("--median", args->median, "Median and interquartile range instead of mean");
  command->add_flag("--single-pass", args->single_pass,
                    "Search the whole cylinder at once (no progressive extension)");
  command->add_flag("--core-normals", args->core_normals,
                    "Estimate normals on the core points instead of the reference");
  command
      ->add_option("--min-points", args->min_points, "Points per cylinder for a level of detection")
      ->capture_default_str();
  command->add_option("--output", args->output, "Core points with the M3C2 fields (PLY, LAS, CSV)")
      ->required();
  command->add_option("--csv", args->csv, "Also write one CSV row per core point");
  command->add_flag("--force", args->force, "Overwrite existing output files");
  command->callback([args] {
    RefuseOverwrite(args->output, args->force);
    if (!args->csv.empty()) RefuseOverwrite(args->csv, args->force);
    M3c2Options options;
    if (!args->normal_radius.empty()) {
      options.normal_radii = args->normal_radius;
    } else if (!args->normal_diameter.empty()) {
      for (const double d : args->normal_diameter) options.normal_radii.push_back(d / 2.0);
    } else {
      throw CLI::ValidationError("--normal-radius", "give --normal-radius or --normal-diameter");
    }
    if (args->cylinder_radius > 0.0) {
      options.cylinder_radius = args->cylinder_radius;
    } else if (args->projection_diameter > 0.0) {
      options.cylinder_radius = args->projection_diameter / 2.0;
    } else {
      throw CLI::ValidationError("--cylinder-radius",
                                 "give a positive --cylinder-radius or --projection-diameter");
    }
    options.cylinder_half_length = args->half_length > 0.0 ? args->half_length : args->max_depth;
    if (!(options.cylinder_half_length > 0.0)) {
      throw CLI::ValidationError("--cylinder-half-length",
                                 "give a positive --cylinder-half-length or --max-depth");
    }
    options.orientation = ParseNormalOrientation(args->orientation);
    if (!args->origin.empty()) {
      const std::vector<double> o = ParseList(args->origin, "--origin", 3);
      options.origin = Eigen::Vector3d(o[0], o[1], o[2]);
    }
    if (options.orientation == NormalOrientation::kTowardsSensors) {
      if (args->sensors.empty()) {
        throw CLI::ValidationError("--sensors", "--orientation sensors needs --sensors");
      }
      options.sensors = ReadSensors(args->sensors);
    }
    options.registration_error = args->registration_error;
    options.median = args->median;
    options.progressive = !args->single_pass;
    options.normals_from_core = args->core_normals;
    options.min_points_for_stats = args->min_points;
    options.Check();

    Timer timer;
    M3c2FilesRequest request;
    request.reference = args->reference;
    request.compared = args->compared;
    request.output = args->output;
    request.core = args->core;
    request.core_spacing = args->core_spacing;
    request.csv = args->csv;
    request.options = options;
    const PointCloud result =
        CompareCloudFiles(request, Progress(MakeConsoleProgress(), CancelToken()), PrintLine);
    std::printf("%s", FormatM3c2Summary(SummarizeM3c2(result)).c_str());
    std::printf("wrote %s (%.1f s)\n", args->output.string().c_str(), timer.ElapsedSeconds());
  });
}

void RegisterCleanCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "clean", "Clean a cloud: crop, statistical and radius outlier removal, voxel subsampling");
  struct Args {
    fs::path input, output;
    std::string sor, radius, crop;
    double voxel = 0.0;
    bool force = false;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--input", args->input, "Cloud to clean (LAS, PLY, text)")->required();
  command->add_option("--output", args->output, "Cleaned cloud (format by extension)")->required();
  command->add_option("--crop", args->crop, "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX: keep inside the box");
  command->add_option("--sor", args->sor, "K,NSIGMA: statistical outlier removal");
  command->add_option("--radius", args->radius, "R,MIN: keep points with MIN neighbours in R");
  command->add_option("--voxel", args->voxel, "Keep one point per voxel of this size");
  command->add_flag("--force", args->force, "Overwrite an existing output file");
  command->callback([args] {
    RefuseOverwrite(args->output, args->force);
    // Parse every option before reading the cloud: a typo fails at once.
    std::vector<double> crop, sor, radius;
    if (!args->crop.empty()) crop = ParseList(args->crop, "--crop", 6);
    if (!args->sor.empty()) sor = ParseList(args->sor, "--sor", 2);
    if (!args->radius.empty()) radius = ParseList(args->radius, "--radius", 2);
    if (!sor.empty() &&
        (sor[0] < 1 || sor[0] > 10000 || sor[0] != std::floor(sor[0]) || sor[1] < 0)) {
      throw CLI::ValidationError("--sor",
                                 "K must be a positive integer up to 10000 and NSIGMA >= 0");
    }
    if (!radius.empty() && (radius[0] <= 0 || radius[1] < 0 || radius[1] > 1e6 ||
                            radius[1] != std::floor(radius[1]))) {
      throw CLI::ValidationError("--radius", "R must be positive and MIN a count up to 10^6");
    }
    if (args->voxel < 0.0) throw CLI::ValidationError("--voxel", "must be positive");
    Timer timer;
    CloudFile file = ReadCloudFile(args->input);
    const PointCloud& cloud = file.cloud;
    const Progress progress(MakeConsoleProgress(), CancelToken());
    CloudEdit edit(cloud.size());
    const auto report = [&](const char* step) {
      std::printf("%-22s %zu of %zu points kept\n", step, edit.Kept().size(), cloud.size());
    };
    // Neighbourhood filters see only the points still kept (a cropped-away point is no
    // neighbour): they run on the kept points and their answer is mapped back.
    // Every point still kept: the index is built on the cloud itself, not on a copy.
    const auto on_kept = [&](auto filter) {
      const bool all = edit.Kept().size() == cloud.size();
      std::vector<Eigen::Vector3d> kept_points;
      if (!all) {
        kept_points.reserve(edit.Kept().size());
        for (const size_t i : edit.Kept()) kept_points.push_back(cloud.points[i]);
      }
      const SpatialIndex index(all ? cloud.points : kept_points, GlobalShiftFor(cloud));
      Indices kept;
      for (const size_t k : filter(index)) kept.push_back(edit.Kept()[k]);
      edit.Apply(std::move(kept));
    };
    if (!crop.empty()) {
      edit.Apply(CropBoxFilter(cloud.points, {crop[0], crop[1], crop[2]},
                               {crop[3], crop[4], crop[5]}, &edit.Kept()));
      report("crop box:");
    }
    if (!sor.empty()) {
      on_kept([&](const SpatialIndex& index) {
        return StatisticalOutlierFilter(index, static_cast<int>(sor[0]), sor[1], nullptr, progress);
      });
      report("statistical outliers:");
    }
    if (!radius.empty()) {
      on_kept([&](const SpatialIndex& index) {
        return RadiusOutlierFilter(index, radius[0], static_cast<int>(radius[1]), nullptr,
                                   progress);
      });
      report("radius outliers:");
    }
    if (args->voxel > 0.0) {
      edit.Apply(VoxelFilter(cloud.points, args->voxel, &edit.Kept()));
      report("voxel subsampling:");
    }
    if (edit.Kept().empty()) {
      throw std::runtime_error("no point is left after cleaning; nothing written");
    }
    const size_t kept = edit.Kept().size();
    KeepOnly(&file.cloud, edit.Kept());  // In place: a 5 M-point cloud is not held twice.
    WriteCloud(args->output, file.cloud, file.las ? &*file.las : nullptr);
    std::printf("wrote %s, %zu points (%.1f s)\n", args->output.string().c_str(), kept,
                timer.ElapsedSeconds());
  });
}

}  // namespace

void RegisterCompareCommands(CLI::App& app) {
  RegisterAlignCommand(app);
  RegisterCompareCommand(app);
  RegisterCleanCommand(app);
}

}  // namespace piazza::app
