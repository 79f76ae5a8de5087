#pragma once
// Densification of a job's model in the background (POST /jobs/{id}/dense): one run at a
// time per job on its own thread, progress published as events, the latest cloud kept as
// JOB_DIR/dense/dense.ply with the model version it was computed from (dense/version.txt,
// written after the cloud, so a version on disk always has its cloud).
//
// Live mode (`piazza serve --live-dense`): a loop of its own, at the lowest CPU priority,
// densifies the job's model again whenever it has changed (at most once per interval),
// with DenseOptions::only_settled: views whose poses still move wait, and only the maps of
// views that moved (or whose sources moved) are recomputed. Each round republishes the
// cloud (dense_finished).

#include <atomic>
#include <condition_variable>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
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
  bool live = false;       // Live densification is on for the job.
};

// What a run densifies: a copy of the model, its version, where its images are.
struct DenseInput {
  Reconstruction model;
  uint64_t version = 0;
  dense::ImageLocator locate;
};
// Takes the job's current model; throws when there is none.
using DenseSource = std::function<DenseInput()>;

class DenseJob {
 public:
  DenseJob(EventBus& events, row_t job_id, std::filesystem::path job_dir,
           dense::DenseOptions options);
  ~DenseJob();  // Cancels a run going on and waits for it.
  DenseJob(const DenseJob&) = delete;
  DenseJob& operator=(const DenseJob&) = delete;

  // Starts a run on `model`; HubError(kConflict) when one is going on. In live mode the
  // model is not used: the loop is asked for a round now.
  void Start(Reconstruction model, uint64_t version, dense::ImageLocator locate);
  // Turns live mode on (see above): rounds on `source`'s model, woken by the job's
  // model_updated events, at least `interval_s` apart. Does nothing when already on.
  void StartLive(DenseSource source, double interval_s);
  // Turns live mode off: cancels the round going on and waits for the loop to end.
  void StopLive();
  bool Live() const;
  DenseStatus Status() const;
  // Stops a run going on at its next safe point (finished maps stay for the next run); in
  // live mode only the round going on.
  void Cancel();
  std::filesystem::path CloudPath() const { return dir_ / "dense.ply"; }

 private:
  // One run; the number of views left out because they moved, or nullopt on failure.
  std::optional<size_t> Run(const Reconstruction& model, uint64_t version,
                            const dense::ImageLocator& locate, const dense::DenseOptions& options,
                            bool live);
  struct Wake;
  void LiveLoop(std::shared_ptr<Wake> wake, DenseSource source, double interval_s);
  // Shared with the event handler, which may still run after the job is gone.
  struct Wake {
    std::mutex mutex;
    std::condition_variable cv;
    bool model_changed = true;  // A first round on start: the model may be newer.
    bool requested = false;     // Start() asked for a round.
    bool stopping = false;
  };
  void Publish(const char* type, nlohmann::json data);

  EventBus& events_;
  const row_t job_id_;
  const std::filesystem::path dir_;  // JOB_DIR/dense
  const dense::DenseOptions options_;
  mutable std::mutex mutex_;
  DenseStatus status_;
  CancelToken cancel_;
  std::thread thread_;
  std::shared_ptr<Wake> wake_ = std::make_shared<Wake>();
  uint64_t subscription_ = 0;
  std::thread live_thread_;
  bool live_stopping_ = false;  // StopLive is waiting for the loop (under mutex_).
};

}  // namespace piazza::hub
