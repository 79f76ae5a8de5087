#include "core/sfm/bundle_adjustment.h"

#include <ceres/ceres.h>
#include <ceres/product_manifold.h>
#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <thread>
#include <unordered_map>
#include <unordered_set>

#include "core/sfm/reprojection_cost.h"
#include "core/util/check.h"
#include "core/util/timer.h"

namespace piazza {
namespace {

// Residual of a gravity measurement: the measured direction taken to the world by the
// image's rotation, minus the model's gravity direction, weighted. Parameter blocks: the
// pose (quaternion x, y, z, w, then the translation, which it does not use) and the world
// gravity direction (on the unit sphere).
struct GravityCost {
  GravityCost(const Eigen::Vector3d& gravity_in_cam, double weight)
      : gravity_in_cam_(gravity_in_cam), weight_(weight) {}

  template <typename T>
  bool operator()(const T* pose, const T* gravity_in_world, T* residuals) const {
    const Eigen::Map<const Eigen::Quaternion<T>> q(pose);
    const Eigen::Matrix<T, 3, 1> in_world = q.conjugate() * gravity_in_cam_.cast<T>();
    for (int i = 0; i < 3; ++i) residuals[i] = T(weight_) * (in_world[i] - gravity_in_world[i]);
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector3d& gravity_in_cam, double weight) {
    return new ceres::AutoDiffCostFunction<GravityCost, 3, 7, 3>(
        new GravityCost(gravity_in_cam, weight));
  }

 private:
  Eigen::Vector3d gravity_in_cam_;
  double weight_;
};

ceres::CostFunction* CreateReprojectionCost(CameraModelId model, const Eigen::Vector2d& xy) {
  return VisitCameraModel(model, [&](auto camera_model) -> ceres::CostFunction* {
    return new ReprojectionCost<decltype(camera_model)>(xy);
  });
}

ceres::LossFunction* CreateLoss(const BundleAdjustmentOptions& options) {
  switch (options.loss) {
    case BundleAdjustmentOptions::Loss::kTrivial:
      return nullptr;
    case BundleAdjustmentOptions::Loss::kHuber:
      return new ceres::HuberLoss(options.loss_scale_px);
    case BundleAdjustmentOptions::Loss::kCauchy:
      return new ceres::CauchyLoss(options.loss_scale_px);
  }
  return nullptr;
}

// Ends a solve early when its owner asks.
class StopCallback final : public ceres::IterationCallback {
 public:
  explicit StopCallback(const std::function<bool()>& should_stop) : should_stop_(should_stop) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    return should_stop_() ? ceres::SOLVER_ABORT : ceres::SOLVER_CONTINUE;
  }

 private:
  const std::function<bool()>& should_stop_;
};

// Images at most taken into the principal point's evidence (evenly spread over the problem's
// images by id, not per camera): fewer only take information away, and the dense reduced
// system grows with the cube of their number. Beyond it the figure is pessimistic: a track
// counts only where two chosen images see it, and a small group among many images gets few.
constexpr size_t kMaxPrincipalPointEvidenceImages = 120;

// The principal point's uncertainty (PrincipalPointEvidence) of each camera that could have
// it refined: focal length refined, enough images, intrinsics not held.
std::map<camera_t, double> PrincipalPointUncertainties(
    const BundleAdjustmentOptions& options, const BundleAdjustmentConfig& config,
    const std::set<image_t>& images_in_problem, const std::map<camera_t, int>& camera_image_count,
    const std::unordered_set<point3D_t>& points_in_problem, const Reconstruction& reconstruction) {
  if (options.refine_principal_point || !options.refine_focal_length) return {};
  std::vector<camera_t> cameras;
  for (const auto& [camera_id, count] : camera_image_count) {
    if (count >= options.min_images_to_refine_principal_point &&
        count >= options.min_images_to_refine_intrinsics &&
        !config.constant_intrinsics().count(camera_id)) {
      cameras.push_back(camera_id);
    }
  }
  if (cameras.empty()) return {};
  std::vector<image_t> images;
  const size_t stride = (images_in_problem.size() + kMaxPrincipalPointEvidenceImages - 1) /
                        kMaxPrincipalPointEvidenceImages;
  size_t index = 0;
  for (image_t image_id : images_in_problem) {
    if (index++ % stride == 0) images.push_back(image_id);
  }
  // What each chosen image lends every view of it: its pose (the rotation as a matrix once),
  // its camera and that camera's focal length.
  struct ChosenImage {
    const Image* image = nullptr;
    Eigen::Matrix3d rotation;
    double focal_px = 0.0;
  };
  std::unordered_map<image_t, ChosenImage> chosen;
  for (image_t image_id : images) {
    const Image& image = reconstruction.GetImage(image_id);
    chosen[image_id] = {&image, image.cam_from_world.rotation.toRotationMatrix(),
                        reconstruction.GetCamera(image.camera_id).MeanFocalLength()};
  }
  PrincipalPointEvidence evidence(images, cameras, /*focal_length_free=*/true);
  std::unordered_set<point3D_t> done;
  std::vector<PrincipalPointEvidence::View> views;
  for (image_t image_id : images) {
    for (const Point2D& point2D : reconstruction.GetImage(image_id).points2D) {
      // Points of the problem only (an image whose pose is held brings only the variable
      // points it sees).
      if (!point2D.HasPoint3D() || !points_in_problem.count(point2D.point3D_id) ||
          !done.insert(point2D.point3D_id).second) {
        continue;
      }
      const Point3D& point = reconstruction.GetPoint3D(point2D.point3D_id);
      views.clear();
      for (const TrackElement& element : point.track) {
        const auto it = chosen.find(element.image_id);
        if (it == chosen.end()) continue;
        const ChosenImage& source = it->second;
        PrincipalPointEvidence::View& view = views.emplace_back();
        view.image_id = element.image_id;
        view.camera_id = source.image->camera_id;
        view.rotation = source.rotation;
        view.point_in_camera = source.image->cam_from_world * point.xyz;
        view.focal_px = source.focal_px;
      }
      evidence.AddPoint(views);
    }
  }
  return evidence.Uncertainties();
}

}  // namespace

bool BundleAdjustmentOptions::Check() const {
  return loss_scale_px > 0 && gravity_sigma_deg > 0 && max_num_iterations > 0 &&
         function_tolerance >= 0 && min_images_to_refine_intrinsics >= 1 &&
         max_distortion_uncertainty > 0;
}

void RadialEvidence::Add(double u) {
  const double u2 = u * u;
  double power = u2;
  for (double& sum : sums_) {
    sum += power;
    power *= u2;
  }
}

double RadialEvidence::FirstTermUncertainty() const {
  // Columns u, u^3: Schur complement S6 - S4^2 / S2.
  const double s2 = sums_[0], s4 = sums_[1], s6 = sums_[2];
  if (s2 <= 0) return std::numeric_limits<double>::infinity();
  const double information = s6 - s4 * s4 / s2;
  return information > 0 ? 1.0 / std::sqrt(information) : std::numeric_limits<double>::infinity();
}

double RadialEvidence::FirstTermUncertaintyFocalHeld() const {
  // Column u^3 alone.
  const double s6 = sums_[2];
  return s6 > 0 ? 1.0 / std::sqrt(s6) : std::numeric_limits<double>::infinity();
}

double RadialEvidence::SecondTermUncertaintyFocalHeld() const {
  // Columns u^3, u^5: Schur complement S10 - S8^2 / S6.
  const double s6 = sums_[2], s8 = sums_[3], s10 = sums_[4];
  if (!(s6 > 0)) return std::numeric_limits<double>::infinity();
  const double information = s10 - s8 * s8 / s6;
  return information > 0 ? 1.0 / std::sqrt(information) : std::numeric_limits<double>::infinity();
}

double RadialEvidence::SecondTermUncertainty() const {
  // Columns u, u^3, u^5: det(G) / det(G without its last row and column).
  Eigen::Matrix3d gram;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) gram(i, j) = sums_[i + j];
  }
  const double minor = gram.topLeftCorner<2, 2>().determinant();
  if (!(minor > 0)) return std::numeric_limits<double>::infinity();
  const double information = gram.determinant() / minor;
  return information > 0 ? 1.0 / std::sqrt(information) : std::numeric_limits<double>::infinity();
}

PrincipalPointEvidence::PrincipalPointEvidence(const std::vector<image_t>& images,
                                               const std::vector<camera_t>& cameras,
                                               bool focal_length_free)
    : intrinsics_size_(focal_length_free ? 3 : 2) {
  int column = 0;
  for (image_t image_id : images) {
    if (image_column_.emplace(image_id, column).second) column += 6;
  }
  for (camera_t camera_id : cameras) {
    if (camera_column_.emplace(camera_id, column).second) column += intrinsics_size_;
  }
  information_.setZero(column, column);
}

void PrincipalPointEvidence::AddPoint(const std::vector<View>& views) {
  // Per view: the Jacobian of its pixel with respect to its image's pose (a small turn w,
  // X' = X + w x X, then the translation), the point (world frame) and the camera's
  // principal point (and focal length); the intrinsics' unused third column stays 0.
  struct Rows {
    int pose_column;
    int camera_column;  // -1: a camera not listed.
    Eigen::Matrix<double, 2, 6> pose;
    Eigen::Matrix<double, 2, 3> point;
    Eigen::Matrix<double, 2, 3> intrinsics;
  };
  thread_local std::vector<Rows> rows;
  rows.clear();
  const int k = intrinsics_size_;
  for (const View& view : views) {
    const auto image = image_column_.find(view.image_id);
    const auto camera = camera_column_.find(view.camera_id);
    const Eigen::Vector3d& p = view.point_in_camera;
    if (image == image_column_.end() || !(p.z() > 0) || !(view.focal_px > 0)) continue;
    const double iz = 1.0 / p.z(), x = p.x() * iz, y = p.y() * iz, f = view.focal_px;
    Rows& r = rows.emplace_back();
    r.pose_column = image->second;
    r.camera_column = camera == camera_column_.end() ? -1 : camera->second;
    Eigen::Matrix<double, 2, 3> projection;
    projection << f * iz, 0, -f * x * iz, 0, f * iz, -f * y * iz;
    r.pose << -f * x * y, f * (1 + x * x), -f * y, projection.row(0),  //
        -f * (1 + y * y), f * x * y, f * x, projection.row(1);
    r.point = projection * view.rotation;
    r.intrinsics << 1, 0, x, 0, 1, y;
    if (k < 3) r.intrinsics.col(2).setZero();
  }
  if (rows.size() < 2) return;
  Eigen::Matrix3d point_information = Eigen::Matrix3d::Zero();
  for (const Rows& r : rows) point_information.noalias() += r.point.transpose() * r.point;
  // A point whose position the views do not fix (rays near parallel) is left out altogether,
  // which only takes information away.
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen;
  eigen.computeDirect(point_information);
  const Eigen::Vector3d values = eigen.eigenvalues();
  if (eigen.info() != Eigen::Success || !(values(0) > 1e-6 * values(2))) return;
  const Eigen::Matrix3d inverse =
      eigen.eigenvectors() * values.cwiseInverse().asDiagonal() * eigen.eigenvectors().transpose();
  // The blocks the point touches (its views' poses and listed cameras), each with its
  // Jacobian rows stacked: J' J of the views, minus W' P^-1 W with W = J_point' J_block,
  // over every pair of touched blocks (the point eliminated).
  struct Block {
    int column;
    int width;
    Eigen::Matrix<double, 3, 6> w;  // J_point' J_block, the first `width` columns used.
  };
  thread_local std::vector<Block> blocks;
  blocks.clear();
  const auto block_of = [&](int column, int width) -> Block& {
    for (Block& b : blocks) {
      if (b.column == column) return b;
    }
    return blocks.emplace_back(Block{column, width, Eigen::Matrix<double, 3, 6>::Zero()});
  };
  for (const Rows& r : rows) {
    information_.block<6, 6>(r.pose_column, r.pose_column).noalias() += r.pose.transpose() * r.pose;
    block_of(r.pose_column, 6).w.noalias() += r.point.transpose() * r.pose;
    if (r.camera_column < 0) continue;
    // Only the upper triangle is kept (cameras' columns follow every image's).
    const Eigen::Matrix<double, 6, 3> cross = r.pose.transpose() * r.intrinsics;
    information_.block(r.pose_column, r.camera_column, 6, k) += cross.leftCols(k);
    information_.block(r.camera_column, r.camera_column, k, k) +=
        (r.intrinsics.transpose() * r.intrinsics).topLeftCorner(k, k);
    block_of(r.camera_column, k).w.leftCols<3>().noalias() += r.point.transpose() * r.intrinsics;
  }
  for (const Block& a : blocks) {
    const Eigen::Matrix<double, 6, 3> left = a.w.transpose() * inverse;
    for (const Block& b : blocks) {
      if (b.column < a.column) continue;  // The upper triangle only.
      information_.block(a.column, b.column, a.width, b.width).noalias() -=
          (left * b.w).topLeftCorner(a.width, b.width);
    }
  }
}

std::map<camera_t, double> PrincipalPointEvidence::Uncertainties() const {
  std::map<camera_t, double> result;
  if (camera_column_.empty()) return result;
  Eigen::MatrixXd damped = information_.selfadjointView<Eigen::Upper>();
  // The gauge: 7 directions of the poses (and points, eliminated) that no observation sees.
  // The intrinsics get the same relative ridge: a direction of a camera that nothing fixes
  // then comes out uncertain instead of failing the factorisation for every camera.
  for (const auto& [image_id, column] : image_column_) {
    for (int i = column; i < column + 6; ++i) damped(i, i) += 1e-9 * damped(i, i) + 1e-12;
  }
  for (const auto& [camera_id, column] : camera_column_) {
    for (int i = column; i < column + intrinsics_size_; ++i)
      damped(i, i) += 1e-9 * damped(i, i) + 1e-12;
  }
  const Eigen::LLT<Eigen::MatrixXd> llt(damped);
  for (const auto& [camera_id, column] : camera_column_) {
    Eigen::MatrixXd unit = Eigen::MatrixXd::Zero(damped.rows(), 2);
    unit(column, 0) = 1.0;
    unit(column + 1, 1) = 1.0;
    const Eigen::MatrixXd solved = llt.solve(unit);
    Eigen::Matrix2d covariance = solved.middleRows(column, 2);
    covariance = 0.5 * (covariance + covariance.transpose()).eval();
    const double largest =
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(covariance).eigenvalues()(1);
    result[camera_id] = llt.info() == Eigen::Success && std::isfinite(largest) && largest > 0
                            ? std::sqrt(largest)
                            : std::numeric_limits<double>::infinity();
  }
  return result;
}

BundleAdjustmentSummary RunBundleAdjustment(const BundleAdjustmentOptions& options,
                                            const BundleAdjustmentConfig& config,
                                            Reconstruction* reconstruction) {
  PZ_CHECK(options.Check()) << "invalid bundle adjustment options";
  const Timer timer;
  ceres::Problem::Options problem_options;
  problem_options.loss_function_ownership = ceres::TAKE_OWNERSHIP;
  problem_options.manifold_ownership = ceres::TAKE_OWNERSHIP;
  // The blocks are built here from the model, each once: Ceres' checks for aliased or
  // repeated blocks would only cost time.
  problem_options.disable_all_safety_checks = true;
  ceres::Problem problem(problem_options);

  // Each pose is one parameter block of 7 (rotation, then translation), copied out of the
  // model and back after the solve: one block per image instead of two halves the cells of
  // the reduced camera system that every point updates.
  std::map<image_t, std::array<double, 7>> poses;
  std::set<image_t> images_in_problem;
  std::unordered_set<point3D_t> points_in_problem;
  std::map<camera_t, int> camera_image_count;
  std::map<camera_t, RadialEvidence> camera_evidence;  // See max_distortion_uncertainty.
  int num_residuals = 0;
  ceres::LossFunction* loss = CreateLoss(options);  // Shared; the problem deletes it once.

  auto pose_of = [&](image_t image_id) -> double* {
    auto [it, added] = poses.try_emplace(image_id);
    if (added) {
      const Rigid3d& pose = reconstruction->GetImage(image_id).cam_from_world;
      std::copy_n(pose.rotation.coeffs().data(), 4, it->second.data());
      std::copy_n(pose.translation.data(), 3, it->second.data() + 4);
    }
    return it->second.data();
  };
  auto add_observation = [&](image_t image_id, point2D_t idx, point3D_t point3D_id) {
    Image& image = reconstruction->GetImage(image_id);
    Camera& camera = reconstruction->GetCamera(image.camera_id);
    Point3D& point = reconstruction->GetPoint3D(point3D_id);
    problem.AddResidualBlock(CreateReprojectionCost(camera.model_id, image.points2D[idx].xy), loss,
                             pose_of(image_id), point.xyz.data(), camera.params.data());
    ++num_residuals;
    if (images_in_problem.insert(image_id).second) camera_image_count[image.camera_id]++;
    const double half_diagonal =
        0.5 * std::hypot(static_cast<double>(camera.width), static_cast<double>(camera.height));
    const double radius = (image.points2D[idx].xy -
                           Eigen::Vector2d(camera.PrincipalPointX(), camera.PrincipalPointY()))
                              .norm();
    camera_evidence[image.camera_id].Add(radius / half_diagonal);
    points_in_problem.insert(point3D_id);
  };

  // Observations of the listed images.
  for (image_t image_id : config.images()) {
    const Image& image = reconstruction->GetImage(image_id);
    PZ_CHECK(image.registered) << "bundle adjustment of unregistered image " << image_id;
    for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
      if (image.points2D[idx].HasPoint3D())
        add_observation(image_id, idx, image.points2D[idx].point3D_id);
    }
  }
  // Variable points bring their observations in other images (with constant poses); a
  // constant point's other observations would constrain nothing.
  std::set<image_t> extra_images;
  for (point3D_t point3D_id : config.variable_points()) {
    for (const TrackElement& element : reconstruction->GetPoint3D(point3D_id).track) {
      if (config.images().count(element.image_id)) continue;
      add_observation(element.image_id, element.point2D_idx, point3D_id);
      extra_images.insert(element.image_id);
    }
  }
  if (num_residuals == 0) {
    delete loss;
    BundleAdjustmentSummary summary;
    summary.message = "no observations";
    return summary;
  }

  // Poses: a unit quaternion and a translation; the gauge's second image keeps its largest
  // translation coordinate.
  for (image_t image_id : images_in_problem) {
    double* pose = poses.at(image_id).data();
    if (extra_images.count(image_id) || config.constant_poses().count(image_id) ||
        config.IsGaugeFirst(image_id)) {
      problem.SetParameterBlockConstant(pose);
    } else if (config.IsGaugeSecond(image_id)) {
      int largest = 0;
      Eigen::Map<const Eigen::Vector3d>(pose + 4).cwiseAbs().maxCoeff(&largest);
      problem.SetManifold(
          pose, new ceres::ProductManifold<ceres::EigenQuaternionManifold, ceres::SubsetManifold>(
                    ceres::EigenQuaternionManifold(), ceres::SubsetManifold(3, {largest})));
    } else {
      problem.SetManifold(pose, new ceres::ProductManifold<ceres::EigenQuaternionManifold,
                                                           ceres::EuclideanManifold<3>>());
    }
  }
  // Points.
  for (point3D_t point3D_id : config.constant_points()) {
    if (points_in_problem.count(point3D_id)) {
      problem.SetParameterBlockConstant(reconstruction->GetPoint3D(point3D_id).xyz.data());
    }
  }
  // Intrinsics: shared by every image of a calibration group (camera).
  const std::map<camera_t, double> principal_point_uncertainty = PrincipalPointUncertainties(
      options, config, images_in_problem, camera_image_count, points_in_problem, *reconstruction);
  for (const auto& [camera_id, count] : camera_image_count) {
    Camera& camera = reconstruction->GetCamera(camera_id);
    std::vector<int> constant;
    const bool held = config.constant_intrinsics().count(camera_id) > 0;
    const bool refine = count >= options.min_images_to_refine_intrinsics && !held;
    const bool focal_held = !refine || !options.refine_focal_length;
    if (focal_held) {
      for (int idx : CameraModelFocalIdxs(camera.model_id)) constant.push_back(idx);
    }
    const bool principal_point_fixed_by_observations =
        options.refine_principal_point ||
        (principal_point_uncertainty.count(camera_id) > 0 &&
         principal_point_uncertainty.at(camera_id) <= options.max_principal_point_uncertainty);
    if (!refine || !principal_point_fixed_by_observations) {
      for (int idx : CameraModelPrincipalPointIdxs(camera.model_id)) constant.push_back(idx);
    }
    const std::vector<int> extra = CameraModelExtraIdxs(camera.model_id);
    const RadialEvidence& evidence = camera_evidence[camera_id];
    // A given focal length held: the distortion is told apart from it by the observations
    // alone, so also for a camera with few images (SetFocalLengthGiven).
    const bool given_focal_held = focal_held && config.IsFocalLengthGiven(camera_id);
    const bool refine_distortion = !held && (refine || given_focal_held);
    for (size_t k = 0; k < extra.size(); ++k) {
      double uncertainty = 0;
      if (given_focal_held) {
        uncertainty = k == 0 ? evidence.FirstTermUncertaintyFocalHeld()
                             : evidence.SecondTermUncertaintyFocalHeld();
      } else {
        uncertainty = k == 0 ? evidence.FirstTermUncertainty() : evidence.SecondTermUncertainty();
      }
      const bool fixed_by_observations = uncertainty <= options.max_distortion_uncertainty;
      if (!refine_distortion || !options.refine_extra_params || !fixed_by_observations) {
        constant.push_back(extra[k]);
      }
    }
    if (constant.size() == camera.params.size()) {
      problem.SetParameterBlockConstant(camera.params.data());
    } else if (!constant.empty()) {
      problem.SetManifold(
          camera.params.data(),
          new ceres::SubsetManifold(static_cast<int>(camera.params.size()), constant));
    }
  }

  // Gravity prior: one world direction per group, started at the mean of the measurements
  // taken to the world by the current rotations.
  std::map<uint32_t, Eigen::Vector3d> world_gravity;
  for (const auto& [image_id, entry] : config.gravity()) {
    if (!images_in_problem.count(image_id)) continue;
    const Image& image = reconstruction->GetImage(image_id);
    world_gravity.try_emplace(entry.second, Eigen::Vector3d::Zero()).first->second +=
        image.cam_from_world.rotation.conjugate() * entry.first;
  }
  const double gravity_weight = 1.0 / (options.gravity_sigma_deg * M_PI / 180.0);
  for (auto& [group, direction] : world_gravity) {
    if (direction.norm() < 1e-9) direction = -Eigen::Vector3d::UnitZ();
    direction.normalize();
    problem.AddParameterBlock(direction.data(), 3, new ceres::SphereManifold<3>());
  }
  for (const auto& [image_id, entry] : config.gravity()) {
    if (!images_in_problem.count(image_id)) continue;
    problem.AddResidualBlock(GravityCost::Create(entry.first, gravity_weight), nullptr,
                             poses.at(image_id).data(), world_gravity.at(entry.second).data());
  }

  ceres::Solver::Options solver_options;
  solver_options.max_num_iterations = options.max_num_iterations;
  solver_options.function_tolerance = options.function_tolerance;
  solver_options.gradient_tolerance = options.gradient_tolerance;
  solver_options.parameter_tolerance = options.parameter_tolerance;
  solver_options.num_threads =
      options.num_threads > 0 ? options.num_threads
                              : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  // Solver by problem size: dense Schur for small problems, sparse Schur (SuiteSparse or
  // Eigen) for medium ones, iterative Schur for large ones.
  const size_t num_images = images_in_problem.size();
  if (num_images <= 50) {
    solver_options.linear_solver_type = ceres::DENSE_SCHUR;
  } else if (num_images <= 1000 &&
             (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE) ||
              ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE))) {
    solver_options.linear_solver_type = ceres::SPARSE_SCHUR;
    solver_options.sparse_linear_algebra_library_type =
        ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE) ? ceres::SUITE_SPARSE
                                                                              : ceres::EIGEN_SPARSE;
  } else {
    solver_options.linear_solver_type = ceres::ITERATIVE_SCHUR;
    solver_options.preconditioner_type = ceres::SCHUR_JACOBI;
  }
  StopCallback stop(options.should_stop);
  if (options.should_stop) solver_options.callbacks.push_back(&stop);
  solver_options.logging_type = ceres::SILENT;
  solver_options.minimizer_progress_to_stdout = false;

  ceres::Solver::Summary ceres_summary;
  ceres::Solve(solver_options, &problem, &ceres_summary);
  for (const auto& [image_id, pose] : poses) {
    Rigid3d& cam_from_world = reconstruction->GetImage(image_id).cam_from_world;
    std::copy_n(pose.data(), 4, cam_from_world.rotation.coeffs().data());
    std::copy_n(pose.data() + 4, 3, cam_from_world.translation.data());
    cam_from_world.rotation.normalize();
  }

  BundleAdjustmentSummary summary;
  summary.usable = ceres_summary.IsSolutionUsable();
  summary.message = ceres_summary.message;
  summary.num_residual_blocks = num_residuals;
  summary.num_iterations = static_cast<int>(ceres_summary.iterations.size());
  const double n = 2.0 * num_residuals;
  summary.initial_rms_px = std::sqrt(2.0 * ceres_summary.initial_cost / n);
  summary.final_rms_px = std::sqrt(2.0 * ceres_summary.final_cost / n);
  summary.seconds = timer.ElapsedSeconds();

  // Update the errors of the adjusted points.
  for (point3D_t point3D_id : points_in_problem) {
    Point3D& point = reconstruction->GetPoint3D(point3D_id);
    double sum = 0.0;
    for (const TrackElement& element : point.track) {
      sum += reconstruction->ReprojectionError(point3D_id, element);
    }
    point.error = sum / static_cast<double>(point.track.size());
  }
  return summary;
}

}  // namespace piazza
