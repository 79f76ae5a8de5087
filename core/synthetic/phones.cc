#include "core/synthetic/phones.h"

#include <cmath>
#include <random>

#include "core/util/check.h"

namespace piazza::synthetic {
namespace {

struct PhoneModel {
  const char* manufacturer;
  const char* model;
  const char* os;
  size_t width;
  size_t height;
  double focal_factor;  // Focal length in units of the longer image side.
  double k1;
  double k2;
  double pp_dx;  // Principal point offset from the centre, pixels.
  double pp_dy;
};

// Landscape and portrait devices of different resolutions and lenses.
constexpr PhoneModel kPhoneModels[] = {
    {"Fairphone", "FP4", "Android 13", 1280, 720, 0.82, -0.045, 0.012, 6.0, -4.0},
    {"Apple", "iPhone 12", "iOS 17", 720, 1280, 0.90, 0.030, -0.010, -3.0, 5.0},
    {"Samsung", "Galaxy A54", "Android 14", 1024, 768, 0.78, -0.080, 0.020, 4.0, 3.0},
    {"Google", "Pixel 7", "Android 14", 960, 540, 0.85, -0.020, 0.004, -5.0, -2.0},
    {"Xiaomi", "Redmi Note 12", "Android 13", 540, 960, 0.80, 0.050, -0.015, 2.0, -6.0},
};

}  // namespace

Rigid3d LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d forward = (target - center).normalized();
  Eigen::Vector3d right = forward.cross(Eigen::Vector3d::UnitZ());
  PZ_CHECK_GT(right.norm(), 1e-9) << "LookAt: view direction is vertical";
  right.normalize();
  const Eigen::Vector3d down = forward.cross(right);
  Eigen::Matrix3d cam_from_world_rotation;
  cam_from_world_rotation.row(0) = right;
  cam_from_world_rotation.row(1) = down;
  cam_from_world_rotation.row(2) = forward;
  Rigid3d pose;
  pose.rotation = Eigen::Quaterniond(cam_from_world_rotation).normalized();
  pose.translation = -(pose.rotation * center);
  return pose;
}

std::vector<VirtualPhone> MakePhones(const Scene& scene, const PhoneOptions& options) {
  PZ_CHECK(options.Check()) << "invalid phone options";
  std::mt19937 rng(options.seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  constexpr size_t kNumModels = std::size(kPhoneModels);

  std::vector<VirtualPhone> phones;
  for (int i = 0; i < options.num_phones; ++i) {
    const PhoneModel& model = kPhoneModels[i % kNumModels];
    VirtualPhone phone;
    phone.device.device_id = static_cast<device_t>(i + 1);
    phone.device.account = "surveyor" + std::to_string(i + 1);
    phone.device.manufacturer = model.manufacturer;
    phone.device.model = model.model;
    if (i >= static_cast<int>(kNumModels)) {
      phone.device.model += " #" + std::to_string(i / kNumModels + 1);
    }
    phone.device.os = model.os;

    // Repeated models get slightly different lenses, as real units do.
    const double unit_variation = i >= static_cast<int>(kNumModels) ? 0.03 * gauss(rng) : 0.0;
    const double focal = model.focal_factor * (1.0 + unit_variation) *
                         static_cast<double>(std::max(model.width, model.height));
    phone.camera.camera_id = static_cast<camera_t>(i + 1);
    phone.camera.model_id = CameraModelId::kRadial;
    phone.camera.width = model.width;
    phone.camera.height = model.height;
    phone.camera.params = {focal, 0.5 * model.width + model.pp_dx, 0.5 * model.height + model.pp_dy,
                           model.k1, model.k2};

    // The walk: an arc around the focus at a radius that keeps the subject in view, with a
    // slow change of distance and eye height, the gaze wandering over the subject.
    const double fov_factor = focal / static_cast<double>(std::min(model.width, model.height));
    const double radius =
        std::max(1.9 * scene.subject_radius, 1.1 * scene.subject_radius * fov_factor) *
        (0.95 + 0.1 * uniform(rng));
    const double start = options.start_degrees * M_PI / 180.0 +
                         2.0 * M_PI * i / options.num_phones + 0.2 * (uniform(rng) - 0.5);
    const double span = options.arc_degrees * M_PI / 180.0;
    const double shake = options.hand_shake_deg * M_PI / 180.0;
    for (int f = 0; f < options.frames_per_phone; ++f) {
      const double a = options.frames_per_phone > 1
                           ? static_cast<double>(f) / (options.frames_per_phone - 1)
                           : 0.0;
      const double angle = start + span * a;
      const double r = radius * (1.0 + 0.08 * std::sin(3.0 * angle + i));
      const double height = scene.camera_height * (1.0 + 0.1 * std::sin(5.0 * angle + 2 * i));
      const Eigen::Vector3d center(scene.focus.x() + r * std::cos(angle),
                                   scene.focus.y() + r * std::sin(angle), height);
      Eigen::Vector3d target = scene.focus;
      target.z() += 0.25 * scene.subject_radius * std::sin(2.0 * angle + i);
      Rigid3d pose = LookAt(center, target);
      // Hand shake: small random rotation about the camera axes, including roll.
      const Eigen::Vector3d jitter(shake * gauss(rng), shake * gauss(rng), shake * gauss(rng));
      const Eigen::Quaterniond wobble(Eigen::AngleAxisd(
          jitter.norm(), jitter.norm() > 0 ? jitter.normalized() : Eigen::Vector3d::UnitZ()));
      pose.rotation = (wobble * pose.rotation).normalized();
      pose.translation = -(pose.rotation * center);
      phone.cams_from_world.push_back(pose);
      phone.capture_times.push_back(options.frame_interval_s * f + 0.013 * i);
      phone.gravity_in_cam.push_back(pose.rotation * Eigen::Vector3d(0, 0, -1));
    }
    phones.push_back(std::move(phone));
  }
  return phones;
}

}  // namespace piazza::synthetic
