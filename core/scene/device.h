#pragma once
// Devices (phones) and calibration groups.

#include <map>
#include <string>
#include <utility>

#include "core/scene/types.h"

namespace piazza {

// A capturing device. Its stable key is built from the account and the hardware
// description, so the same phone used by the same account maps to the same device.
struct Device {
  device_t device_id = kInvalidDeviceId;
  std::string account;       // User account that registered the device.
  std::string manufacturer;  // e.g. "Apple".
  std::string model;         // e.g. "iPhone 4S".
  std::string os;            // e.g. "iOS 9.3".

  // "account|manufacturer|model|os", lower-cased and trimmed.
  std::string StableKey() const;
  // "manufacturer model" for display.
  std::string DisplayName() const;
  bool operator==(const Device&) const = default;
};

// Which images share intrinsics. Images of one device in one session share a camera
// (focal, principal point, distortion) under kPerDeviceSession; under kPerImage every image
// has its own.
enum class CalibrationPolicy { kPerDeviceSession, kPerImage };

const char* CalibrationPolicyName(CalibrationPolicy policy);
// Accepts "per-device" / "per-device-session" and "per-image"; throws CheckError otherwise.
CalibrationPolicy CalibrationPolicyFromName(const std::string& name);

// Maps (device, session) to the camera that holds the group's intrinsics.
class CalibrationGroups {
 public:
  explicit CalibrationGroups(CalibrationPolicy policy = CalibrationPolicy::kPerDeviceSession)
      : policy_(policy) {}

  CalibrationPolicy policy() const { return policy_; }
  // The camera shared by the group, or kInvalidCameraId when the group has none yet (always
  // under kPerImage, where every image gets a new camera).
  camera_t Find(device_t device, session_t session) const;
  void Assign(device_t device, session_t session, camera_t camera);
  size_t size() const { return groups_.size(); }

 private:
  CalibrationPolicy policy_;
  std::map<std::pair<device_t, session_t>, camera_t> groups_;
};

}  // namespace piazza
