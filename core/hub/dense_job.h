#pragma once
// Densification of a job's model in the background (POST /jobs/{id}/dense): one run at a
// time per job on its own thread, progress published as events, the latest cloud kept as
// JOB_DIR/dense/dense.ply with the model version it was computed from (dense/version.txt,
// written after the cloud, so a version on disk always has its cloud).

#include <atomic>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>

#include "core/dense/densify.h"
#include "core/hub/events.h"
#include "core/scene/reconstruction.h"

namespace piazza::hub {

struct DenseStatus {
  bool running = false;
  uint64_t running_version = 0;  // Model version of the run going on.
  std::string stage;             // Of the run going on, e.g. "photometric depth maps".
  size_t done = 0, total = 0;
  bool has_cloud = false;  // A finished cloud is available.
  uint64_t version = 0;    // Model version of the finished cloud.
  size_t points = 0;       // In the finished cloud (0 when unknown after a restart).
  std::string error;       // Why the last run failed; empty after a success.
};

class DenseJob {
 public:
  DenseJob(EventBus& events, row_t job_id, std::filesystem::path job_dir,
           dense::DenseOptions options);
  ~DenseJob();  // Cancels a run going on and waits for it.
  DenseJob(const DenseJob&) = delete;
  DenseJob& operator=(const DenseJob&) = delete;

  // Starts a run on `model`; HubError(kConflict) when one is going on.
  void Start(Reconstruction model, uint64_t version, dense::ImageLocator locate);
  DenseStatus Status() const;
  // Stops a run going on at its next safe point (finished maps stay for the next run).
  void Cancel();
  std::filesystem::path CloudPath() const { return dir_ / "dense.ply"; }

 private:
  void Run(Reconstruction model, uint64_t version, dense::ImageLocator locate);
  void Publish(const char* type, nlohmann::json data);

  EventBus& events_;
  const row_t job_id_;
  const std::filesystem::path dir_;  // JOB_DIR/dense
  const dense::DenseOptions options_;
  mutable std::mutex mutex_;
  DenseStatus status_;
  CancelToken cancel_;
  std::thread thread_;
};

}  // namespace piazza::hub
