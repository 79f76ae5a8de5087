#pragma once
// Source views and depth ranges for multi-view stereo, from the sparse model: a reference
// view is matched against the views that see most of the same sparse points from a useful
// angle (neither nearly the same ray nor a grazing one), and searches depths between the
// near and far sparse points it sees.

#include <vector>

#include "core/scene/reconstruction.h"

namespace piazza::dense {

struct ViewSelectionOptions {
  int max_source_views = 5;              // Per reference view.
  int min_shared_points = 10;            // A source shares at least this many sparse points.
  double min_triangulation_deg = 1.0;    // Median ray angle of a useful pair, at least.
  double ideal_triangulation_deg = 5.0;  // The weight of a shared point peaks here.
  int min_depth_points = 10;             // Points a view needs to bound its depth range.
  double depth_margin = 0.25;            // The depth range grows by this fraction each way.
  bool Check() const {
    return max_source_views >= 1 && min_shared_points >= 1 && min_triangulation_deg >= 0 &&
           ideal_triangulation_deg > 0 && min_depth_points >= 1 && depth_margin >= 0;
  }
};

struct ViewSelection {
  image_t image_id = kInvalidImageId;
  std::vector<image_t> sources;  // Best first.
  std::vector<double> scores;    // One per source.
  double depth_min = 0.0;        // Metres (model units) along the optical axis.
  double depth_max = 0.0;
  // False when the view has no source or too few sparse points for a depth range; such a
  // view gets no depth map and the reason says why.
  bool usable = false;
  std::string reason;
};

// One entry per registered image of `model`, in image id order.
std::vector<ViewSelection> SelectViews(const Reconstruction& model,
                                       const ViewSelectionOptions& options);

}  // namespace piazza::dense
