#pragma once
// Compares the camera poses of a model with a reference (the truth of a synthetic scene,
// calibrated cameras, or another program's model): images are paired by name, the model is
// brought into the reference's frame by a similarity fitted to the camera centres, and every
// paired image gets its rotation and centre error. The fit is robust: a block of wrong poses
// must show as large errors, not bend the alignment until everything looks half wrong.

#include <optional>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/reconstruction.h"

namespace piazza {

struct PoseComparisonOptions {
  // A camera centre within this fraction of the spread (the median distance of the paired
  // reference centres from their centroid) counts as agreeing when the alignment is searched.
  // The fit uses camera centres only: centres along one line leave the rotation about it
  // undetermined.
  double inlier_fraction = 0.05;
  int num_trials = 500;  // Random triples of centres tried by the robust fit.
  uint32_t seed = 1;     // The fit is deterministic for a given seed.
  bool Check() const { return inlier_fraction > 0 && num_trials >= 1; }
};

struct ImagePoseError {
  std::string name;         // The reference's name for the image.
  double rotation_deg = 0;  // After the alignment.
  double center_error = 0;  // In the reference's units.
};

struct PoseComparison {
  size_t num_reference = 0;  // Registered images of the reference.
  size_t num_estimated = 0;  // Registered images of the model.
  size_t num_paired = 0;     // Registered in both.
  size_t num_inliers = 0;    // Paired images whose centres agree under the alignment.
  double spread = 0;         // The paired reference centres' spread (see inlier_fraction).
  std::optional<Sim3d> reference_from_model;  // Missing when fewer than 3 pairs agree.
  std::vector<ImagePoseError> errors;         // Paired images, worst rotation first.
  double max_rotation_deg = 0, median_rotation_deg = 0;
  double max_center_error = 0, median_center_error = 0;
};

// Pairs registered images by name, else (when no full name is shared) by file name; a name
// that two images of one side share pairs nothing.
// Throws CheckError for invalid options.
PoseComparison ComparePoses(const Reconstruction& model, const Reconstruction& reference,
                            const PoseComparisonOptions& options = {});

// A few lines for people: counts, max and median errors, the worst images.
std::string FormatPoseComparison(const PoseComparison& comparison, size_t num_worst = 8);

}  // namespace piazza
