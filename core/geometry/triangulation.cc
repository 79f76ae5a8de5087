#include "core/geometry/triangulation.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>

#include <cmath>

#include "core/util/check.h"

namespace piazza {
namespace {

std::optional<Eigen::Vector3d> Dehomogenise(const Eigen::Vector4d& point) {
  if (std::abs(point.w()) < 1e-12 * point.head<3>().norm()) return std::nullopt;
  const Eigen::Vector3d result = point.head<3>() / point.w();
  if (!result.allFinite()) return std::nullopt;
  return result;
}

}  // namespace

std::optional<Eigen::Vector3d> TriangulatePoint(const Matrix3x4d& cam1_from_world,
                                                const Matrix3x4d& cam2_from_world,
                                                const Eigen::Vector2d& uv1,
                                                const Eigen::Vector2d& uv2) {
  Eigen::Matrix4d a;
  a.row(0) = uv1.x() * cam1_from_world.row(2) - cam1_from_world.row(0);
  a.row(1) = uv1.y() * cam1_from_world.row(2) - cam1_from_world.row(1);
  a.row(2) = uv2.x() * cam2_from_world.row(2) - cam2_from_world.row(0);
  a.row(3) = uv2.y() * cam2_from_world.row(2) - cam2_from_world.row(1);
  const Eigen::JacobiSVD<Eigen::Matrix4d> svd(a, Eigen::ComputeFullV);
  return Dehomogenise(svd.matrixV().col(3));
}

std::optional<Eigen::Vector3d> TriangulateMultiViewPoint(
    std::span<const Matrix3x4d> cams_from_world, std::span<const Eigen::Vector2d> uvs) {
  PZ_CHECK_EQ(cams_from_world.size(), uvs.size());
  PZ_CHECK_GE(uvs.size(), 2u);
  Eigen::Matrix4d a = Eigen::Matrix4d::Zero();
  for (size_t i = 0; i < uvs.size(); ++i) {
    const Eigen::Vector3d ray = uvs[i].homogeneous().normalized();
    const Matrix3x4d term = cams_from_world[i] - ray * ray.transpose() * cams_from_world[i];
    a += term.transpose() * term;
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> solver(a);
  const std::optional<Eigen::Vector3d> linear = Dehomogenise(solver.eigenvectors().col(0));
  if (!linear) return std::nullopt;
  return RefineTriangulatedPoint(cams_from_world, uvs, *linear);
}

Eigen::Vector3d RefineTriangulatedPoint(std::span<const Matrix3x4d> cams_from_world,
                                        std::span<const Eigen::Vector2d> uvs,
                                        const Eigen::Vector3d& point, int max_iterations) {
  auto cost = [&](const Eigen::Vector3d& x) {
    double sum = 0.0;
    for (size_t i = 0; i < uvs.size(); ++i) {
      const Eigen::Vector3d p = cams_from_world[i] * x.homogeneous();
      if (p.z() <= 0) return std::numeric_limits<double>::infinity();
      sum += (p.hnormalized() - uvs[i]).squaredNorm();
    }
    return sum;
  };
  Eigen::Vector3d x = point;
  double current = cost(x);
  for (int iteration = 0; iteration < max_iterations && std::isfinite(current); ++iteration) {
    Eigen::Matrix3d jtj = Eigen::Matrix3d::Zero();
    Eigen::Vector3d jtr = Eigen::Vector3d::Zero();
    for (size_t i = 0; i < uvs.size(); ++i) {
      const Eigen::Vector3d p = cams_from_world[i] * x.homogeneous();
      const double inv_z = 1.0 / p.z();
      const Eigen::Vector2d r = p.hnormalized() - uvs[i];
      Eigen::Matrix<double, 2, 3> d_proj;
      d_proj << inv_z, 0, -p.x() * inv_z * inv_z, 0, inv_z, -p.y() * inv_z * inv_z;
      const Eigen::Matrix<double, 2, 3> j = d_proj * cams_from_world[i].leftCols<3>();
      jtj += j.transpose() * j;
      jtr += j.transpose() * r;
    }
    const Eigen::Vector3d step = jtj.ldlt().solve(-jtr);
    if (!step.allFinite()) break;
    const Eigen::Vector3d candidate = x + step;
    const double candidate_cost = cost(candidate);
    if (!(candidate_cost < current)) break;
    x = candidate;
    const bool converged = current - candidate_cost < 1e-14 * (1.0 + current);
    current = candidate_cost;
    if (converged) break;
  }
  return x;
}

double TriangulationAngle(const Eigen::Vector3d& center1, const Eigen::Vector3d& center2,
                          const Eigen::Vector3d& point) {
  const Eigen::Vector3d ray1 = (center1 - point).normalized();
  const Eigen::Vector3d ray2 = (center2 - point).normalized();
  return std::acos(std::clamp(ray1.dot(ray2), -1.0, 1.0));
}

bool HasPositiveDepth(const Matrix3x4d& cam_from_world, const Eigen::Vector3d& point_in_world) {
  return cam_from_world.row(2).dot(point_in_world.homogeneous()) >
         std::numeric_limits<double>::epsilon();
}

}  // namespace piazza
