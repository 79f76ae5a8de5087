#pragma once
// Triangulation of 3D points from calibrated views. Observations are normalised image
// coordinates (u, v) = (x/z, y/z) in each camera; poses are 3x4 cam_from_world matrices.

#include <Eigen/Core>

#include <optional>
#include <span>

namespace piazza {

using Matrix3x4d = Eigen::Matrix<double, 3, 4>;

// Two-view linear triangulation (DLT, Hartley & Zisserman, Multiple View Geometry, 12.2).
// nullopt when the point lies at infinity (parallel rays).
std::optional<Eigen::Vector3d> TriangulatePoint(const Matrix3x4d& cam1_from_world,
                                                const Matrix3x4d& cam2_from_world,
                                                const Eigen::Vector2d& uv1,
                                                const Eigen::Vector2d& uv2);

// N-view linear triangulation minimising the sum of squared distances of the point to the
// viewing rays in each camera frame (the formulation of COLMAP's TriangulateMultiViewPoint),
// then refined by Gauss-Newton on the normalised reprojection error. Needs >= 2 views.
std::optional<Eigen::Vector3d> TriangulateMultiViewPoint(
    std::span<const Matrix3x4d> cams_from_world, std::span<const Eigen::Vector2d> uvs);

// Gauss-Newton refinement of `point` on the squared normalised reprojection error over all
// views; returns the refined point (or the input if a step fails).
Eigen::Vector3d RefineTriangulatedPoint(std::span<const Matrix3x4d> cams_from_world,
                                        std::span<const Eigen::Vector2d> uvs,
                                        const Eigen::Vector3d& point, int max_iterations = 10);

// Angle at `point` between the rays to the two projection centres, in radians.
double TriangulationAngle(const Eigen::Vector3d& center1, const Eigen::Vector3d& center2,
                          const Eigen::Vector3d& point);

// True if `point_in_world` lies in front of the camera (positive depth).
bool HasPositiveDepth(const Matrix3x4d& cam_from_world, const Eigen::Vector3d& point_in_world);

}  // namespace piazza
