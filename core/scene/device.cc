#include "core/scene/device.h"

#include <algorithm>
#include <cctype>

#include "core/util/check.h"

namespace piazza {
namespace {

std::string Normalise(const std::string& text) {
  const auto first = std::find_if_not(text.begin(), text.end(), ::isspace);
  const auto last = std::find_if_not(text.rbegin(), text.rend(), ::isspace).base();
  std::string result = first < last ? std::string(first, last) : std::string();
  std::transform(result.begin(), result.end(), result.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return result;
}

}  // namespace

std::string Device::StableKey() const {
  return Normalise(account) + "|" + Normalise(manufacturer) + "|" + Normalise(model) + "|" +
         Normalise(os);
}

std::string Device::DisplayName() const {
  if (manufacturer.empty()) return model;
  if (model.empty()) return manufacturer;
  return manufacturer + " " + model;
}

const char* CalibrationPolicyName(CalibrationPolicy policy) {
  return policy == CalibrationPolicy::kPerImage ? "per-image" : "per-device";
}

CalibrationPolicy CalibrationPolicyFromName(const std::string& name) {
  if (name == "per-device" || name == "per-device-session") {
    return CalibrationPolicy::kPerDeviceSession;
  }
  if (name == "per-image") return CalibrationPolicy::kPerImage;
  PZ_CHECK(false) << "unknown calibration policy '" << name
                  << "' (expected per-device or per-image)";
  return CalibrationPolicy::kPerDeviceSession;
}

camera_t CalibrationGroups::Find(device_t device, session_t session) const {
  if (policy_ == CalibrationPolicy::kPerImage) return kInvalidCameraId;
  const auto it = groups_.find({device, session});
  return it == groups_.end() ? kInvalidCameraId : it->second;
}

void CalibrationGroups::Assign(device_t device, session_t session, camera_t camera) {
  if (policy_ == CalibrationPolicy::kPerImage) return;
  groups_[{device, session}] = camera;
}

}  // namespace piazza
