#pragma once
// Undistortion of registered views to pinhole images, the first step of multi-view stereo:
// PatchMatch and fusion assume straight lines stay straight, so every view is resampled to
// a PINHOLE camera with the same focal lengths and principal point (scaled when the image
// is larger than the dense resolution), as `colmap image_undistorter` does for COLMAP's
// dense workspace.

#include <opencv2/core.hpp>

#include "core/scene/camera.h"
#include "core/scene/reconstruction.h"

namespace piazza::dense {

// The PINHOLE camera `camera` is undistorted to: the longer side scaled down to at most
// `max_image_size` pixels (<= 0: full size), focal lengths and principal point scaled with it.
Camera UndistortedCamera(const Camera& camera, int max_image_size);

// Resamples `image` (taken with `camera`, of the camera's size) into `pinhole`'s image
// (bilinear; area-averaged first when shrinking by more than 1.5x). Pixels that fall outside
// the source image are black. Throws CheckError when the image size disagrees with the
// camera.
cv::Mat UndistortImage(const cv::Mat& image, const Camera& camera, const Camera& pinhole);

// The registered part of `model` with each camera replaced by UndistortedCamera() and every
// keypoint moved to where it lies in the undistorted image; tracks keep only registered
// images and points with fewer than two observations left are dropped.
Reconstruction UndistortReconstruction(const Reconstruction& model, int max_image_size);

}  // namespace piazza::dense
