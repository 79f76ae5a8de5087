#pragma once
// The reprojection residual of bundle adjustment with its Jacobians written out: projected
// minus observed pixel of one observation. Parameter blocks: the pose (Eigen quaternion x, y,
// z, w, then the translation; 7 values), the point (3) and the camera parameters in the
// model's order.
//
// The chain rule is done by hand for the pose and the point (the rotation's derivative in
// closed form); only the camera model, a small polynomial, is differentiated with
// forward-mode jets over its own inputs (u, v and its parameters). Against Ceres' automatic
// differentiation of the whole residual this halves the size of the jets and skips the
// rotation of dual numbers, which made the residual the largest single cost of an
// adjustment. tests/sfm/sfm_test.cc (ReprojectionCostTest) checks the Jacobians with Ceres'
// GradientChecker.

#include <ceres/jet.h>
#include <ceres/sized_cost_function.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/geometry/camera_models.h"

namespace piazza {

template <typename CameraModel>
class ReprojectionCost final : public ceres::SizedCostFunction<2, 7, 3, CameraModel::kNumParams> {
 public:
  static constexpr int kNumParams = CameraModel::kNumParams;

  explicit ReprojectionCost(const Eigen::Vector2d& observed) : observed_(observed) {}

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const Eigen::Map<const Eigen::Quaterniond> q(parameters[0]);
    const Eigen::Map<const Eigen::Vector3d> t(parameters[0] + 4);
    const Eigen::Map<const Eigen::Vector3d> x(parameters[1]);
    const double* params = parameters[2];
    const Eigen::Vector3d in_cam = q * x + t;
    const double inv_z = 1.0 / in_cam.z();
    const double u = in_cam.x() * inv_z;
    const double v = in_cam.y() * inv_z;
    if (jacobians == nullptr) {
      double px, py;
      CameraModel::ImgFromCam(params, u, v, &px, &py);
      residuals[0] = px - observed_.x();
      residuals[1] = py - observed_.y();
      return true;
    }

    // The camera model with derivatives over (u, v, params).
    using Jet = ceres::Jet<double, 2 + kNumParams>;
    Jet jet_params[kNumParams];
    for (int i = 0; i < kNumParams; ++i) jet_params[i] = Jet(params[i], 2 + i);
    Jet px, py;
    CameraModel::ImgFromCam(jet_params, Jet(u, 0), Jet(v, 1), &px, &py);
    residuals[0] = px.a - observed_.x();
    residuals[1] = py.a - observed_.y();

    // d pixel / d in_cam = d pixel / d(u, v) * d(u, v) / d in_cam.
    Eigen::Matrix<double, 2, 3> d_cam;
    for (int r = 0; r < 2; ++r) {
      const Jet& p = r == 0 ? px : py;
      d_cam(r, 0) = p.v[0] * inv_z;
      d_cam(r, 1) = p.v[1] * inv_z;
      d_cam(r, 2) = -(p.v[0] * u + p.v[1] * v) * inv_z;
    }
    if (jacobians[0] != nullptr) {
      // Rotation by a unit quaternion (w, vec), as Eigen computes it:
      // R x = x + 2 w (vec x x) + 2 vec x (vec x x). Its derivative over (vec, w):
      //   d/d vec = -2 w [x]_x + 2 ((vec . x) I + vec x^T - 2 x vec^T),  d/dw = 2 vec x x.
      const Eigen::Vector3d vec = q.vec();
      const double w = q.w();
      Eigen::Matrix3d skew_x;
      skew_x << 0, -x.z(), x.y(), x.z(), 0, -x.x(), -x.y(), x.x(), 0;
      Eigen::Matrix<double, 3, 4> d_rot;
      d_rot.leftCols<3>() =
          -2.0 * w * skew_x + 2.0 * (vec.dot(x) * Eigen::Matrix3d::Identity() +
                                     vec * x.transpose() - 2.0 * x * vec.transpose());
      d_rot.col(3) = 2.0 * vec.cross(x);
      Eigen::Map<Eigen::Matrix<double, 2, 7, Eigen::RowMajor>> j_pose(jacobians[0]);
      j_pose.leftCols<4>() = d_cam * d_rot;
      j_pose.rightCols<3>() = d_cam;
    }
    if (jacobians[1] != nullptr) {
      Eigen::Map<Eigen::Matrix<double, 2, 3, Eigen::RowMajor>> j_point(jacobians[1]);
      j_point = d_cam * q.toRotationMatrix();
    }
    if (jacobians[2] != nullptr) {
      for (int i = 0; i < kNumParams; ++i) {
        jacobians[2][i] = px.v[2 + i];
        jacobians[2][kNumParams + i] = py.v[2 + i];
      }
    }
    return true;
  }

 private:
  Eigen::Vector2d observed_;
};

}  // namespace piazza
