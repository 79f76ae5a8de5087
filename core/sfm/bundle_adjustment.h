#pragma once
// Bundle adjustment with Ceres: joint refinement of camera poses, shared intrinsics
// (calibration groups = cameras) and 3D points by minimising robustified reprojection errors
// (Triggs et al., "Bundle Adjustment — A Modern Synthesis", 1999).

#include <array>
#include <functional>
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "core/scene/reconstruction.h"

namespace piazza {

struct BundleAdjustmentOptions {
  enum class Loss { kTrivial, kHuber, kCauchy };
  Loss loss = Loss::kCauchy;   // Robust loss on each reprojection residual.
  double loss_scale_px = 1.0;  // Pixels at which the robust loss starts to down-weight.
  bool refine_focal_length = true;
  // The principal point is refined always with `refine_principal_point`; otherwise, with the
  // focal length, for a camera with at least `min_images_to_refine_principal_point` images
  // in the problem whose observations fix it, apart from the poses, the points and the focal
  // length, to within `max_principal_point_uncertainty` pixels per pixel of the
  // observations' noise (see PrincipalPointEvidence). A shift of the principal point looks
  // like a small turn of every camera, and the points follow; only the perspective of views
  // that differ in more than one turn tells the two apart. Measured: a ring or arc of views
  // turned about one axis at one height (a critical motion for self-calibration) gives
  // thousands, the synthetic phones' walks 0.7 to 3, the Middlebury temple's narrow lens 4 to
  // 7.6 (refined, its poses are 0.19 deg off the truth at the median against 0.71 held), a
  // real phone's 97 photos around an object 0.5 to 0.6.
  bool refine_principal_point = false;
  int min_images_to_refine_principal_point = 10;
  double max_principal_point_uncertainty = 10.0;
  bool refine_extra_params = true;  // Distortion terms.
  // Cameras with fewer registered images in the problem than this keep their intrinsics,
  // except the distortion of those whose focal length was given
  // (BundleAdjustmentConfig::SetFocalLengthGiven).
  int min_images_to_refine_intrinsics = 3;
  // Distortion is refined only where the problem holds evidence of it (see RadialEvidence):
  // fitted from observations near the image's centre, a distortion term trades against the
  // focal length (a wrong k1 with a wrong focal fit the centre to a fraction of a pixel) and
  // invents distortion at the edges that nothing observed. A camera's first term (k, k1) is
  // refined once its observations in the problem would fix the distortion it adds at the
  // image's corner to within this fraction of the observations' noise; the further terms
  // (k2, tangential ones) once they fix the second radial term so. Terms held keep their
  // value (0 for a new calibration group). Infinity: always refined.
  double max_distortion_uncertainty = 0.25;
  int max_num_iterations = 100;
  double function_tolerance = 1e-6;
  double gradient_tolerance = 1e-10;
  double parameter_tolerance = 1e-8;
  int num_threads = -1;  // <= 0: one per hardware core.
  // Gravity prior (images with a measured gravity, see BundleAdjustmentConfig::AddGravity):
  // the angle between an image's measured and its model's gravity direction that weighs as
  // much as one pixel of reprojection error, degrees.
  double gravity_sigma_deg = 2.0;
  // Asked after every iteration; true stops the solve (the result is then not usable).
  std::function<bool()> should_stop;
  bool Check() const;
};

// What the problem contains. Every observation of a listed image is a residual (its point
// is variable unless listed as constant); variable points listed explicitly also bring
// their observations in other images, whose poses are then held constant.
class BundleAdjustmentConfig {
 public:
  void AddImage(image_t image_id) { images_.insert(image_id); }
  void SetConstantPose(image_t image_id) { constant_poses_.insert(image_id); }
  void SetConstantIntrinsics(camera_t camera_id) { constant_intrinsics_.insert(camera_id); }
  // A camera whose focal length was given (EXIF, device registry, calibration), not guessed:
  // with fewer images than min_images_to_refine_intrinsics it keeps its focal length and
  // principal point, but its distortion is refined where the observations fix it with the
  // focal length held (see RadialEvidence). A guessed focal length held would pass its error
  // to the distortion.
  void SetFocalLengthGiven(camera_t camera_id) { focal_given_.insert(camera_id); }
  void AddVariablePoint(point3D_t point3D_id) { variable_points_.insert(point3D_id); }
  void AddConstantPoint(point3D_t point3D_id) { constant_points_.insert(point3D_id); }
  // Fixes the gauge (similarity freedom) of a problem where every pose is variable: the
  // pose of `first` and the largest translation coordinate of `second` are held constant.
  // Called once per independent model when the problem holds several.
  void FixGauge(image_t first, image_t second) {
    gauge_first_.insert(first);
    gauge_second_.insert(second);
  }
  // Gravity measured in the image's camera frame (unit vector pointing down, from the
  // accelerometer): constrains its roll and pitch. Images of one `group` (one per independent
  // model) share a world gravity direction, estimated with the poses.
  void AddGravity(image_t image_id, const Eigen::Vector3d& gravity_in_cam, uint32_t group = 0) {
    gravity_[image_id] = {gravity_in_cam.normalized(), group};
  }
  const std::map<image_t, std::pair<Eigen::Vector3d, uint32_t>>& gravity() const {
    return gravity_;
  }
  bool IsGaugeFirst(image_t image_id) const { return gauge_first_.count(image_id) > 0; }
  bool IsGaugeSecond(image_t image_id) const { return gauge_second_.count(image_id) > 0; }

  const std::set<image_t>& images() const { return images_; }
  const std::set<image_t>& constant_poses() const { return constant_poses_; }
  const std::set<camera_t>& constant_intrinsics() const { return constant_intrinsics_; }
  bool IsFocalLengthGiven(camera_t camera_id) const { return focal_given_.count(camera_id) > 0; }
  const std::set<point3D_t>& variable_points() const { return variable_points_; }
  const std::set<point3D_t>& constant_points() const { return constant_points_; }

 private:
  std::set<image_t> images_;
  std::set<image_t> constant_poses_;
  std::set<camera_t> constant_intrinsics_;
  std::set<camera_t> focal_given_;
  std::set<point3D_t> variable_points_;
  std::set<point3D_t> constant_points_;
  std::map<image_t, std::pair<Eigen::Vector3d, uint32_t>> gravity_;
  std::set<image_t> gauge_first_;
  std::set<image_t> gauge_second_;
};

struct BundleAdjustmentSummary {
  bool usable = false;  // Ceres reported a usable solution (converged or hit a limit).
  std::string message;  // Ceres' termination message.
  int num_residual_blocks = 0;
  int num_iterations = 0;
  double initial_rms_px = 0.0;  // Root mean square reprojection error before and after
  double final_rms_px = 0.0;    // (of the robustified problem's residuals), pixels.
  double seconds = 0.0;
};

// How well a camera's observations fix its radial distortion apart from its focal length.
// Radially, an observation at normalised radius r sits at f r (1 + k1 r^2 + k2 r^4): the
// columns f, f k1, f k2 of that linear problem are r, r^3, r^5. Measured in u = r / R, the
// fraction of the half-diagonal R (normalised) from the principal point, the standard
// deviation of the distortion a term adds at the corner (u = 1), the lower terms and the
// focal length estimated with it, is the noise over sqrt of the Schur complement of the
// Gram matrix of u, u^3 (first term) or u, u^3, u^5 (second term): independent of the focal
// length and of the image size. With the focal length held, the u column drops out: u^3
// alone (first term), u^3, u^5 (second). Poses and points are left out (they add freedom),
// so the figures are a lower bound.
class RadialEvidence {
 public:
  // An observation `u` half-diagonals from the principal point.
  void Add(double u);
  // Standard deviations at the corner, in units of the observations' noise (infinity when
  // the observations cannot tell the term from the lower ones).
  double FirstTermUncertainty() const;
  double SecondTermUncertainty() const;
  // The same with the focal length held.
  double FirstTermUncertaintyFocalHeld() const;
  double SecondTermUncertaintyFocalHeld() const;

 private:
  std::array<double, 6> sums_{};  // Sums of u^2, u^4, ... u^12.
};

// How well the observations fix each camera's principal point apart from everything else an
// adjustment frees: the poses of the images, the points they see and, when it is refined, the
// focal length. A shift of the principal point looks like a small turn of every camera of its
// group, and the points move with them; only the perspective of wide views tells the two
// apart. The Gauss-Newton information of the linearised projection (pixels) over the images
// given, each point eliminated as it is added (Schur complement), the gauge (the similarity
// freedom of the model, which moves no principal point) damped by a ridge relative to each
// pose's diagonal; the principal point's covariance is read from the inverse. Distortion is
// left out (the figure is a lower bound where it is refined too).
class PrincipalPointEvidence {
 public:
  PrincipalPointEvidence(const std::vector<image_t>& images, const std::vector<camera_t>& cameras,
                         bool focal_length_free);
  // One observation of a point: by `image_id` (rotation cam_from_world `rotation`) through
  // camera `camera_id` of focal length `focal_px`, at `point_in_camera` (camera frame).
  struct View {
    image_t image_id = kInvalidImageId;
    camera_t camera_id = kInvalidCameraId;
    Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
    Eigen::Vector3d point_in_camera = Eigen::Vector3d::Zero();
    double focal_px = 0.0;
  };
  // A point and its views; views of images not given, or behind the camera, are left out
  // (a view through a camera not given counts with that camera's intrinsics held), and a
  // point with fewer than two views left tells nothing.
  void AddPoint(const std::vector<View>& views);
  // The standard deviation of each camera's principal point along its worst-fixed direction,
  // in pixels per pixel of noise (infinity when the observations cannot tell it apart).
  std::map<camera_t, double> Uncertainties() const;

 private:
  int intrinsics_size_ = 2;  // Principal point (2), then the focal length when free.
  std::map<image_t, int> image_column_;
  std::map<camera_t, int> camera_column_;
  Eigen::MatrixXd information_;
};

// Refines `reconstruction` in place. Point errors of the adjusted points are updated.
BundleAdjustmentSummary RunBundleAdjustment(const BundleAdjustmentOptions& options,
                                            const BundleAdjustmentConfig& config,
                                            Reconstruction* reconstruction);

}  // namespace piazza
