#include "core/geometry/similarity.h"

#include <Eigen/SVD>

#include "core/util/check.h"

namespace piazza {

std::optional<Sim3d> EstimateSim3d(std::span<const Eigen::Vector3d> src,
                                   std::span<const Eigen::Vector3d> dst, bool estimate_scale) {
  PZ_CHECK_EQ(src.size(), dst.size());
  const size_t n = src.size();
  if (n < 3) return std::nullopt;

  Eigen::Vector3d src_mean = Eigen::Vector3d::Zero();
  Eigen::Vector3d dst_mean = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < n; ++i) {
    src_mean += src[i];
    dst_mean += dst[i];
  }
  src_mean /= static_cast<double>(n);
  dst_mean /= static_cast<double>(n);

  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  double src_variance = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d a = src[i] - src_mean;
    const Eigen::Vector3d b = dst[i] - dst_mean;
    covariance += b * a.transpose();
    src_variance += a.squaredNorm();
  }
  covariance /= static_cast<double>(n);
  src_variance /= static_cast<double>(n);
  if (src_variance < 1e-300) return std::nullopt;

  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(covariance,
                                              Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d singular = svd.singularValues();
  // Two vanishing singular values mean collinear (or coincident) points: rotation undefined.
  if (singular(1) < 1e-12 * std::max(singular(0), 1e-300)) return std::nullopt;

  Eigen::Vector3d signs = Eigen::Vector3d::Ones();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) signs(2) = -1.0;
  const Eigen::Matrix3d rotation = svd.matrixU() * signs.asDiagonal() * svd.matrixV().transpose();
  const double scale = estimate_scale ? singular.dot(signs) / src_variance : 1.0;
  if (!(scale > 0) || !std::isfinite(scale)) return std::nullopt;

  Sim3d b_from_a;
  b_from_a.scale = scale;
  b_from_a.rotation = Eigen::Quaterniond(rotation).normalized();
  b_from_a.translation = dst_mean - scale * (rotation * src_mean);
  return b_from_a;
}

}  // namespace piazza
