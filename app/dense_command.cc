// piazza dense: multi-view stereo on a sparse model (the work is core/dense's Densify).

#include <cstdio>

#include "app/commands.h"
#include "core/compare/cloud_io.h"
#include "core/dense/densify.h"
#include "core/dense/mesh.h"
#include "core/scene/colmap_io.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

void PrintDenseSummary(const dense::DenseSummary& summary) {
  for (const std::string& skipped : summary.skipped) {
    std::fprintf(stderr, "no depth map: %s\n", skipped.c_str());
  }
  std::printf(
      "depth maps %zu of %zu views (%zu reused), %.1f %% of pixels kept after "
      "filtering; fused %zu points in %.1f s\ncloud: %s\n",
      summary.num_depth_maps, summary.num_views, summary.num_reused,
      100.0 * summary.mean_valid_fraction, summary.num_points, summary.seconds,
      summary.cloud.string().c_str());
}

}  // namespace

void AddDenseOptions(CLI::App* command, DenseArgs* args, const std::string& prefix) {
  command
      ->add_option(prefix + "max-image-size", args->max_image_size,
                   "Longer side of the undistorted images the depth maps are computed on")
      ->check(CLI::Range(64, 100000))
      ->capture_default_str();
  command->add_option(prefix + "views", args->views, "Source views per depth map")
      ->check(CLI::Range(1, 32))
      ->capture_default_str();
  command->add_option(prefix + "threads", args->threads, "Threads (0: one per core)")
      ->check(CLI::Range(0, 1024))
      ->capture_default_str();
}

void RunDense(const fs::path& sparse, const fs::path& images, const fs::path& output,
              const DenseArgs& args) {
  if (!fs::is_directory(images)) throw IoError(images, "image folder not found");
  const Reconstruction model = ReadColmapModel(sparse);
  dense::DenseOptions options;
  options.max_image_size = args.max_image_size;
  options.selection.max_source_views = args.views;
  options.patch_match.threads = args.threads;
  const dense::DenseSummary summary = dense::Densify(
      model, images, output, options, Progress(MakeConsoleProgress(), CancelToken()));
  PrintDenseSummary(summary);
}

void RegisterDenseCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "dense", "Dense point cloud from a sparse model: PatchMatch stereo and fusion on the CPU");
  struct Args {
    fs::path sparse, images, output;
    DenseArgs dense;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--sparse", args->sparse, "COLMAP model folder (text or binary)")->required();
  command
      ->add_option("--images", args->images,
                   "Folder the model's image names are relative to (e.g. phoneA/frame_0001.jpg)")
      ->required();
  command
      ->add_option("--output", args->output,
                   "Workspace (COLMAP's dense layout); the cloud is OUTPUT/dense.ply. A rerun "
                   "reuses the depth maps it finished")
      ->required();
  AddDenseOptions(command, &args->dense, "--");
  command->callback([args] { RunDense(args->sparse, args->images, args->output, args->dense); });
}

void RegisterMeshCommand(CLI::App& app) {
  CLI::App* command = app.add_subcommand(
      "mesh", "Surface mesh from a dense cloud: screened Poisson, trimmed by sample density");
  struct Args {
    fs::path input, output;
    dense::MeshOptions options;
  };
  auto args = std::make_shared<Args>();
  command->add_option("--input", args->input, "Cloud with normals (PLY, e.g. dense.ply)")
      ->required();
  command->add_option("--output", args->output, "Mesh to write (PLY)")->required();
  command->add_option("--depth", args->options.depth, "Octree depth of the Poisson solve")
      ->check(CLI::Range(4, 14))
      ->capture_default_str();
  command
      ->add_option("--trim", args->options.trim_min_points,
                   "Keep a vertex when at least this many cloud points lie within two point "
                   "spacings of it (0: no trimming)")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  command->callback([args] {
    const PointCloud cloud = ReadCloud(args->input);
    dense::MeshSummary summary;
    const dense::Mesh mesh = dense::PoissonMesh(cloud, args->options, &summary,
                                                Progress(MakeConsoleProgress(), CancelToken()));
    if (mesh.faces.empty()) {
      throw CheckError("trimming left no face; lower --trim or densify more views");
    }
    dense::WriteMeshPly(args->output, mesh);
    std::printf(
        "mesh: %zu vertices, %zu faces (Poisson %zu vertices, %zu faces before "
        "trimming; point spacing %.4g)\n%s\n",
        mesh.vertices.size(), mesh.faces.size(), summary.poisson_vertices, summary.poisson_faces,
        summary.point_spacing, args->output.string().c_str());
  });
}

}  // namespace piazza::app
