#pragma once
// Archive descriptions (core/util/archive.h) of the scene types that several Piazza files
// hold: poses, devices, cameras, and the 8-byte file signature. One description each, shared
// by the engine's checkpoints and the hub's model versions.

#include <Eigen/Geometry>

#include <cmath>
#include <cstring>
#include <string>

#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"
#include "core/scene/device.h"
#include "core/util/archive.h"

namespace piazza {

// The file's signature: 0 for the first of `magics`, 1 for the second, ...; throws if none.
template <typename Archive>
int SerializeMagic(Archive& ar, const char* const* magics, int count,
                   const char* kind = "checkpoint") {
  char found[8];
  if constexpr (!Archive::kLoading) {
    std::memcpy(found, magics[0], 8);
    for (char& c : found) ar.Value(c, "file signature");
    return 0;
  } else {
    for (char& c : found) ar.Value(c, "file signature");
    for (int i = 0; i < count; ++i) {
      if (std::memcmp(found, magics[i], 8) == 0) return i;
    }
    ar.Fail(std::string("not a Piazza ") + kind + " file (or a different version)");
  }
}

template <typename Archive>
void SerializeQuaternion(Archive& ar, Eigen::Quaterniond& q, const char* what) {
  for (int i = 0; i < 4; ++i) ar.Value(q.coeffs()[i], what);
  if constexpr (Archive::kLoading) {
    if (std::abs(q.norm() - 1.0) > 1e-6)
      ar.Fail(std::string("corrupt ") + what + " (not a unit quaternion)");
  }
}

template <typename Archive>
void SerializeVector3(Archive& ar, Eigen::Vector3d& v, const char* what) {
  for (int i = 0; i < 3; ++i) ar.Value(v[i], what);
}

template <typename Archive>
void Serialize(Archive& ar, Rigid3d& pose) {
  SerializeQuaternion(ar, pose.rotation, "rotation");
  SerializeVector3(ar, pose.translation, "translation");
}

template <typename Archive>
void Serialize(Archive& ar, Device& device) {
  ar.Value(device.device_id, "device id");
  ar.String(device.account, "device account");
  ar.String(device.manufacturer, "device manufacturer");
  ar.String(device.model, "device model");
  ar.String(device.os, "device os");
}

template <typename Archive>
void Serialize(Archive& ar, Camera& camera) {
  ar.Value(camera.camera_id, "camera id");
  int32_t model = static_cast<int32_t>(camera.model_id);
  ar.Value(model, "camera model");
  uint64_t width = camera.width, height = camera.height;
  ar.Value(width, "camera width");
  ar.Value(height, "camera height");
  SerializeVector(ar, camera.params, "camera parameters", sizeof(double),
                  [](Archive& a, double& p) { a.Value(p, "camera parameter"); });
  if constexpr (Archive::kLoading) {
    if (!IsValidCameraModelId(model)) ar.Fail("unknown camera model id");
    camera.model_id = static_cast<CameraModelId>(model);
    camera.width = width;
    camera.height = height;
    if (!camera.IsValid()) ar.Fail("invalid camera " + std::to_string(camera.camera_id));
  }
}

}  // namespace piazza
