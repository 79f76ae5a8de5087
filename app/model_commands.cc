// piazza version | info | convert

#include <ceres/version.h>
#include <Eigen/Core>
#include <opencv2/core/version.hpp>

#include <cstdio>
#include <iostream>

#include "app/commands.h"
#include "core/scene/colmap_io.h"
#include "core/scene/model_comparison.h"
#include "core/util/check.h"
#include "core/util/file.h"

#ifndef PIAZZA_VERSION
#define PIAZZA_VERSION "unknown"
#endif

namespace piazza::app {
namespace fs = std::filesystem;

void RegisterVersionCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand("version", "Print the version and library versions");
  command->callback([] {
    std::printf("piazza %s\n", PIAZZA_VERSION);
    std::printf("  OpenCV %s, Eigen %d.%d.%d, Ceres %s\n", CV_VERSION, EIGEN_WORLD_VERSION,
                EIGEN_MAJOR_VERSION, EIGEN_MINOR_VERSION, CERES_VERSION_STRING);
  });
}

void RegisterInfoCommand(CLI::App& app) {
  CLI::App* command =
      app.add_subcommand("info", "Print the statistics of a COLMAP model (text or binary)");
  auto model_dir = std::make_shared<fs::path>();
  command->add_option("MODEL_DIR", *model_dir, "Folder with cameras, images, points3D")->required();
  command->callback([model_dir] {
    const Reconstruction model = ReadColmapModel(*model_dir);
    std::cout << FormatStatistics(model.Statistics());
    if (!model.Devices().empty()) {
      std::cout << "Devices: " << model.Devices().size() << "\n";
      for (const auto& [id, device] : model.Devices()) {
        size_t count = 0;
        for (const auto& [image_id, image] : model.Images()) count += image.device_id == id;
        std::cout << "  " << id << ": " << device.DisplayName() << " (" << device.os << "), "
                  << count << " images\n";
      }
    }
  });
}

void RegisterEvaluateCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "evaluate",
      "Compare a model's camera poses with a reference model (truth or another program's)");
  struct Args {
    fs::path model;
    fs::path reference;
    double inlier_fraction = 0.05;
    size_t worst = 8;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--model", args->model, "Folder holding the model to check")->required();
  command->add_option("--reference", args->reference, "Folder holding the reference model")
      ->required();
  command
      ->add_option("--inlier-fraction", args->inlier_fraction,
                   "Centres within this fraction of the reference's spread agree (alignment)")
      ->check(CLI::Range(1e-6, 1.0));
  command->add_option("--worst", args->worst, "Images listed, worst rotation first");
  command->callback([args] {
    const Reconstruction model = ReadColmapModel(args->model);
    const Reconstruction reference = ReadColmapModel(args->reference);
    PoseComparisonOptions options;
    options.inlier_fraction = args->inlier_fraction;
    const PoseComparison comparison = ComparePoses(model, reference, options);
    std::cout << FormatPoseComparison(comparison, args->worst);
    const ModelStatistics a = model.Statistics(), b = reference.Statistics();
    std::printf("model: %zu points, mean track %.3f, mean error %.3f px\n", a.num_points3D,
                a.mean_track_length, a.mean_reprojection_error);
    std::printf("reference: %zu points, mean track %.3f, mean error %.3f px\n", b.num_points3D,
                b.mean_track_length, b.mean_reprojection_error);
    if (!comparison.reference_from_model) throw CheckError("the models could not be aligned");
  });
}

void RegisterConvertCommand(CLI::App& app) {
  CLI::App* command =
      app.add_subcommand("convert", "Convert a COLMAP model between text and binary");
  struct Args {
    fs::path input;
    fs::path output;
    std::string format;
    bool force = false;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--input", args->input, "Folder holding the model")->required();
  command->add_option("--output", args->output, "Folder to write the model to")->required();
  command->add_option("--format", args->format, "Output format")
      ->required()
      ->check(CLI::IsMember({"txt", "bin"}));
  command->add_flag("--force", args->force, "Overwrite a model already in the output folder");
  command->callback([args] {
    const ModelFormat format = args->format == "txt" ? ModelFormat::kText : ModelFormat::kBinary;
    const Reconstruction model = ReadColmapModel(args->input);
    const char* extension = format == ModelFormat::kText ? ".txt" : ".bin";
    for (const char* name : {"cameras", "images", "points3D"}) {
      const fs::path target = args->output / (std::string(name) + extension);
      if (fs::exists(target) && !args->force) {
        throw IoError(target, "exists; pass --force to overwrite it");
      }
    }
    WriteColmapModel(model, args->output, format);
    const ModelStatistics stats = model.Statistics();
    std::printf("wrote %s model to %s: %zu cameras, %zu images, %zu points\n", args->format.c_str(),
                args->output.string().c_str(), stats.num_cameras, stats.num_registered_images,
                stats.num_points3D);
  });
}

}  // namespace piazza::app
