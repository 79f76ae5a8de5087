#pragma once
// Rigid and similarity transforms. Names carry the frames: `cam_from_world * point_in_world`
// gives `point_in_cam`, and `(c_from_b * b_from_a)` is `c_from_a`.

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace piazza {

// x_b = R x_a + t.
struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Rigid3d() = default;
  Rigid3d(const Eigen::Quaterniond& r, const Eigen::Vector3d& t) : rotation(r), translation(t) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& point) const {
    return rotation * point + translation;
  }
  Rigid3d operator*(const Rigid3d& a_from_x) const {
    return {(rotation * a_from_x.rotation).normalized(),
            rotation * a_from_x.translation + translation};
  }
  Rigid3d Inverse() const {
    const Eigen::Quaterniond inverse = rotation.conjugate();
    return {inverse, -(inverse * translation)};
  }
  // The 3x4 matrix [R | t].
  Eigen::Matrix<double, 3, 4> ToMatrix() const {
    Eigen::Matrix<double, 3, 4> matrix;
    matrix.leftCols<3>() = rotation.toRotationMatrix();
    matrix.col(3) = translation;
    return matrix;
  }
};

// x_b = s R x_a + t.
struct Sim3d {
  double scale = 1.0;
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Sim3d() = default;
  Sim3d(double s, const Eigen::Quaterniond& r, const Eigen::Vector3d& t)
      : scale(s), rotation(r), translation(t) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& point) const {
    return scale * (rotation * point) + translation;
  }
  Sim3d operator*(const Sim3d& a_from_x) const {
    return {scale * a_from_x.scale, (rotation * a_from_x.rotation).normalized(),
            scale * (rotation * a_from_x.translation) + translation};
  }
  Sim3d Inverse() const {
    const Eigen::Quaterniond inverse = rotation.conjugate();
    return {1.0 / scale, inverse, -(inverse * translation) / scale};
  }
  Eigen::Matrix4d ToMatrix() const {
    Eigen::Matrix4d matrix = Eigen::Matrix4d::Identity();
    matrix.topLeftCorner<3, 3>() = scale * rotation.toRotationMatrix();
    matrix.topRightCorner<3, 1>() = translation;
    return matrix;
  }
};

// Moves a camera pose into another world frame. Given b_from_a (x_b = s R x_a + t) and
// cam_from_a, returns cam_from_b such that cam_from_b * (b_from_a * x) equals
// s * (cam_from_a * x): the camera keeps its orientation and lives in frame b's units.
inline Rigid3d TransformPose(const Sim3d& b_from_a, const Rigid3d& cam_from_a) {
  Rigid3d cam_from_b;
  cam_from_b.rotation = (cam_from_a.rotation * b_from_a.rotation.conjugate()).normalized();
  cam_from_b.translation =
      b_from_a.scale * cam_from_a.translation - cam_from_b.rotation * b_from_a.translation;
  return cam_from_b;
}

// Angle of the rotation between two orientations, in degrees.
inline double RotationAngleDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return a.angularDistance(b) * 180.0 / M_PI;
}

// Camera centre in the world frame for a cam_from_world pose.
inline Eigen::Vector3d ProjectionCenter(const Rigid3d& cam_from_world) {
  return cam_from_world.rotation.conjugate() * -cam_from_world.translation;
}

}  // namespace piazza
