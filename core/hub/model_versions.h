#pragma once
// A job's intermediate models, kept so users can step through how the reconstruction grew
// and download any of them: jobs/ID/versions/V.pzver, one model snapshot each (cameras with
// device and session, points with colour, devices), written atomically.
//
// Not every snapshot is kept: a version is saved when the model holds at least 10 more
// registered frames than the last saved one and 25 % more (so a job of n frames keeps about
// 10 + 4.5 ln(n / 40) versions), and once more when the job goes idle.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <vector>

#include "core/sfm/streaming_reconstructor.h"

namespace piazza::hub {

struct ModelVersionInfo {
  uint64_t version = 0;
  double saved = 0;  // Seconds since the epoch.
  uint64_t cameras = 0, points = 0, models = 0, frames = 0;
};

class ModelVersions {
 public:
  explicit ModelVersions(std::filesystem::path dir);
  // Saves `snapshot` when it is due (see above; `idle`: the job's final model). True when
  // saved. Throws IoError when the file cannot be written.
  bool MaybeSave(const ModelSnapshot& snapshot, bool idle);
  // Oldest first; files that do not read are skipped (and logged).
  std::vector<ModelVersionInfo> List() const;
  // HubError(kNotFound) for a version that was not kept.
  std::shared_ptr<ModelSnapshot> Load(uint64_t version) const;

 private:
  std::filesystem::path PathOf(uint64_t version) const;
  std::filesystem::path dir_;
  mutable std::mutex mutex_;
  uint64_t last_cameras_ = 0;  // Registered frames of the last saved version.
  uint64_t last_version_ = 0;
};

}  // namespace piazza::hub
