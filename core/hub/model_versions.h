#pragma once
// A job's intermediate models, kept so users can step through how the reconstruction grew
// and download any of them: jobs/ID/versions/V.pzver, one model snapshot each (cameras with
// device and session, points with colour, devices), written atomically.
//
// Not every snapshot is kept: a version is saved when the model holds at least 10 more
// registered frames than the last saved one and 25 % more (so a job of n frames keeps about
// 10 + 4.5 ln(n / 40) versions), and when the job goes idle; such an idle version is
// replaced by the next one, so a phone that pauses between frames does not leave a version
// per frame.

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
  bool milestone = true;  // Kept for growth; false: the model at idle, replaced by the next.
};

class ModelVersions {
 public:
  explicit ModelVersions(std::filesystem::path dir);
  // Saves `snapshot` when it is due (see above; `idle`: the job's final model). True when
  // saved. Throws IoError when the file cannot be written.
  bool MaybeSave(const ModelSnapshot& snapshot, bool idle);
  // Oldest first (read from the folder once, then kept up to date); files that do not read
  // are skipped (and logged).
  std::vector<ModelVersionInfo> List() const;
  // HubError(kNotFound) for a version that was not kept; IoError for a damaged file.
  std::shared_ptr<ModelSnapshot> Load(uint64_t version) const;
  static std::shared_ptr<ModelSnapshot> LoadFile(const std::filesystem::path& dir,
                                                 uint64_t version);
  // Drops versions newer than `version`: after a resume from an older checkpoint the engine
  // numbers its snapshots from there again.
  void DiscardAfter(uint64_t version);

 private:
  static std::vector<ModelVersionInfo> ReadFolder(const std::filesystem::path& dir);
  std::filesystem::path dir_;
  mutable std::mutex mutex_;
  std::vector<ModelVersionInfo> list_;
  uint64_t last_milestone_cameras_ = 0;  // Registered frames of the last growth version.
};

}  // namespace piazza::hub
