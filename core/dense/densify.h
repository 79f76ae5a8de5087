#pragma once
// The dense pipeline behind `piazza dense`: undistortion into a COLMAP dense workspace,
// source-view selection, photometric then geometric PatchMatch per view, filtering, and
// fusion into DIR/dense.ply.
//
// The workspace is COLMAP's layout, so COLMAP's own tools read it:
//   images/NAME                       undistorted images
//   sparse/                           the undistorted model (PINHOLE cameras, binary)
//   stereo/patch-match.cfg, fusion.cfg
//   stereo/depth_maps/NAME.photometric.bin, NAME.geometric.bin
//   stereo/normal_maps/NAME.photometric.bin, NAME.geometric.bin
// plus Piazza's own stereo/cost_maps/ (photometric cost per pixel), stereo/raw/ (geometric
// maps before filtering) and stereo/piazza-views.json (what each map was computed from: a
// rerun recomputes only the maps of views that moved, or whose sources moved, by more than
// a pixel; see map_reuse.h).

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/dense/fusion.h"
#include "core/dense/patch_match.h"
#include "core/dense/view_selection.h"
#include "core/scene/reconstruction.h"
#include "core/util/check.h"
#include "core/util/progress.h"

namespace piazza::dense {

struct DenseOptions {
  int max_image_size = 1600;  // Longer side of the undistorted images, pixels (<= 0: full).
  ViewSelectionOptions selection;
  PatchMatchOptions patch_match;
  DepthFilterOptions filter;
  FusionOptions fusion;
  // A view's maps are kept while it and its sources have moved less than this from the
  // geometry the maps were computed with (dense-image pixels; see map_reuse.h).
  double reuse_tolerance_px = 1.0;
  // Live mode: a view that is new or has moved more than the tolerance since the last run
  // waits for a later one, so maps are spent on poses that have settled.
  bool only_settled = false;
  bool Check() const {
    return reuse_tolerance_px >= 0 && selection.Check() && patch_match.Check() && filter.Check() &&
           fusion.Check();
  }
};

struct DenseSummary {
  size_t num_views = 0;       // Registered views of the model.
  size_t num_depth_maps = 0;  // Views that got a depth map.
  size_t num_reused = 0;      // Of those, maps a previous run had finished.
  size_t num_unsettled = 0;   // Views left out because they moved (only_settled).
  // Maps computed by this run, per pass (the rest were reused).
  size_t num_photometric_computed = 0, num_geometric_computed = 0, num_filtered_computed = 0;
  std::vector<std::string> skipped;  // "NAME: reason" for views without a depth map.
  size_t num_points = 0;             // In the fused cloud.
  double mean_valid_fraction = 0.0;  // Pixels kept after filtering, mean over maps.
  double seconds = 0.0;
  std::filesystem::path cloud;  // workspace / "dense.ply"
};

// Too few views to densify: fewer than two registered (or settled, in live mode), or no
// point seen consistently by enough of them. A CheckError, told apart from a broken one.
class NotEnoughViews : public CheckError {
 public:
  using CheckError::CheckError;
};

// Runs the pipeline on `model` (image names relative to `images_root`). Throws IoError for
// an image that is missing, unreadable or of another size than its camera, CheckError for a
// model with fewer than two registered views or invalid options, and Cancelled when
// cancelled (finished maps stay for the next run).
DenseSummary Densify(const Reconstruction& model, const std::filesystem::path& images_root,
                     const std::filesystem::path& workspace, const DenseOptions& options,
                     const Progress& progress = {});

// Where the file of an image of the model is (the hub stores frames under other names).
using ImageLocator = std::function<std::filesystem::path(const Image& image)>;
DenseSummary Densify(const Reconstruction& model, const ImageLocator& locate,
                     const std::filesystem::path& workspace, const DenseOptions& options,
                     const Progress& progress = {});

}  // namespace piazza::dense
