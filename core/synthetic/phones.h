#pragma once
// Virtual phones filming a synthetic scene: each has its own intrinsics (focal length,
// principal point, two radial terms; landscape or portrait; its own resolution) and walks
// its own arc around the subject, looking at it with a little hand shake.

#include <cstdint>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"
#include "core/scene/device.h"
#include "core/synthetic/scene.h"

namespace piazza::synthetic {

struct PhoneOptions {
  int num_phones = 3;         // Virtual devices, >= 1.
  int frames_per_phone = 20;  // Frames along each trajectory, >= 1.
  // Arc walked by each phone around the subject, degrees. Phone i starts at
  // start_degrees + i * 360 / num_phones, so arcs wider than 360 / num_phones overlap their
  // neighbours'.
  double arc_degrees = 200.0;
  double start_degrees = 0.0;
  double frame_interval_s = 0.5;  // Capture time between consecutive frames of a phone.
  double hand_shake_deg = 1.0;    // Random jitter of the viewing direction (std dev).
  uint32_t seed = 1;
  bool Check() const {
    return num_phones >= 1 && frames_per_phone >= 1 && arc_degrees > 0 && arc_degrees <= 360 &&
           frame_interval_s > 0 && hand_shake_deg >= 0;
  }
};

struct VirtualPhone {
  Device device;
  Camera camera;                         // True intrinsics (RADIAL model: f, cx, cy, k1, k2).
  std::vector<Rigid3d> cams_from_world;  // True pose of each frame.
  std::vector<double> capture_times;     // Seconds since the start of the session.
  // Gravity in the camera frame at each frame (unit vector, what an accelerometer at rest
  // measures, pointing down).
  std::vector<Eigen::Vector3d> gravity_in_cam;
};

// The phones for `scene`; deterministic from options.seed. Throws CheckError for invalid
// options.
std::vector<VirtualPhone> MakePhones(const Scene& scene, const PhoneOptions& options);

// The camera pose at `center` looking at `target` with the image x axis horizontal
// (no roll) and y pointing down; world +Z is up.
Rigid3d LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target);

}  // namespace piazza::synthetic
