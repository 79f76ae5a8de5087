// piazza reconstruct: feeds image folders through the streaming engine in capture order and
// writes the model and a report (the work is ReconstructFolders, core/sfm).

#include <cstdio>

#include "app/commands.h"
#include "core/sfm/folder_reconstruction.h"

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
  int max_features = 0;  // 0: FeatureOptions' budgets (video frames / photos).
  bool guard_repeated_structure = false;
  std::string features = "sift";
  bool force = false;
  bool dense = false;
  DenseArgs dense_args;
};

void RunReconstruct(const ReconstructArgs& args) {
  const std::optional<CameraModelId> model = CameraModelFromName(args.camera_model);
  if (!model)
    throw CLI::ValidationError("--camera-model", "unknown camera model " + args.camera_model);
  FolderReconstructionOptions options;
  options.images = args.images;
  options.devices = args.devices;
  options.output = args.output;
  options.camera_model = *model;
  options.calibration = CalibrationPolicyFromName(args.calibration);
  options.focal_px = args.focal_px;
  options.max_image_size = args.max_image_size;
  options.max_features = args.max_features;
  options.guard_repeated_structure = args.guard_repeated_structure;
  options.features = *FeatureTypeFromName(args.features);  // Checked by CLI11.
  options.force = args.force;
  const FolderReconstructionSummary summary = ReconstructFolders(
      options,
      [](const FolderFrame& frame) {
        if (frame.unreadable) {
          std::fprintf(stderr, "[%zu/%zu] %s: %s\n", frame.index, frame.total, frame.name.c_str(),
                       frame.status.c_str());
          return;
        }
        std::fprintf(
            stderr,
            "[%zu/%zu] %s: %s (%zu features, %zu pairs, %.2f s); model %zu images, %zu points\n",
            frame.index, frame.total, frame.name.c_str(), frame.status.c_str(), frame.num_features,
            frame.num_pairs, frame.seconds, frame.model_images, frame.model_points);
      },
      Progress(MakeConsoleProgress(), CancelToken()));
  std::printf("registered %zu of %zu images, %zu points, mean reprojection error %.3f px, %.1f s\n",
              summary.images_registered, summary.images_total, summary.points,
              summary.mean_reprojection_error_px, summary.seconds);
  std::printf("model: %s\nreport: %s\n", summary.model_dir.string().c_str(),
              summary.report.string().c_str());
  if (args.dense) {
    if (summary.images_root.empty()) {
      throw CLI::ValidationError("--dense",
                                 "the --images folders have no common parent; run "
                                 "`piazza dense --images ROOT` on the model instead");
    }
    RunDense(summary.model_dir, summary.images_root, args.output / "dense", args.dense_args);
  }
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
  command
      ->add_option("--focal-px", args->focal_px,
                   "Focal length prior in pixels (default: from each photo's EXIF block, else 1.2 "
                   "x the longer side)")
      ->check(CLI::PositiveNumber);
  command->add_option("--max-image-size", args->max_image_size, "Longer side for features")
      ->check(CLI::Range(64, 100000))
      ->capture_default_str();
  command->add_flag("--guard-repeated-structure", args->guard_repeated_structure,
                    "Check every pose against its neighbours' matches and its neighbour in time "
                    "(repeated walls, windows, tiles); may refuse more frames");
  command
      ->add_option("--max-features", args->max_features,
                   "Features per image (default 3000, or 8192 for images of 4 MP or more)")
      ->check(CLI::Range(50, 100000));
  command
      ->add_option("--features", args->features,
                   "sift (accurate) or orb (extraction about ten times faster; less accurate, weak "
                   "on wide baselines)")
      ->check(CLI::IsMember({"sift", "orb"}))
      ->capture_default_str();
  command->add_flag("--force", args->force, "Overwrite an existing model in the output folder");
  command->add_flag("--dense", args->dense,
                    "Then compute the dense cloud (OUTPUT/dense/dense.ply, as `piazza dense`)");
  AddDenseOptions(command, &args->dense_args, "--dense-");
  command->callback([args] { RunReconstruct(*args); });
}

}  // namespace piazza::app
