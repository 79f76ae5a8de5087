#pragma once
// One job's reconstruction at run time: a thread that owns the job's StreamingReconstructor,
// feeds it the job's stored frames in arrival order, writes each frame's state back to the
// store, publishes events, and checkpoints to the job folder. A restarted hub resumes from
// the checkpoint and queues the stored frames the checkpoint does not hold, so no frame the
// hub acknowledged is forgotten.

#include <condition_variable>
#include <deque>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "core/hub/events.h"
#include "core/hub/export.h"
#include "core/hub/model_versions.h"
#include "core/hub/store.h"
#include "core/sfm/streaming_reconstructor.h"

namespace piazza::hub {

// The hub's engine options: phones send video frames, whatever their resolution (a 4K frame
// is 8 MP), so every frame gets the video feature budget; the photo budget is for folders of
// photos (`piazza reconstruct`).
inline StreamingOptions HubStreamingOptions() {
  StreamingOptions options;
  options.features.max_num_features_photo = options.features.max_num_features;
  return options;
}

struct RuntimeOptions {
  StreamingOptions streaming = HubStreamingOptions();
  int checkpoint_every_frames = 10;  // Also on idle and on stop.
  // When no frame arrived for this long, the final adjustment (Finish) runs on the model.
  double finish_after_idle_s = 2.0;
  // Nice value of the reconstruction thread, so uploads are answered first (0: unchanged).
  int nice = 10;
};

struct RuntimeStatus {
  size_t queued = 0;     // Frames waiting.
  size_t processed = 0;  // Frames fed to the reconstructor since the start.
  size_t registered = 0;
  uint64_t version = 0;  // Of the latest snapshot.
  bool idle = true;      // Nothing queued, nothing running, final adjustment done.
};

class JobRuntime {
 public:
  JobRuntime(HubStore& store, EventBus& events, Job job, std::filesystem::path job_dir,
             RuntimeOptions options);
  ~JobRuntime();
  JobRuntime(const JobRuntime&) = delete;
  JobRuntime& operator=(const JobRuntime&) = delete;

  // Restores the checkpoint (a damaged one is set aside and the job re-run from its frames)
  // and starts the thread with every stored frame the checkpoint lacks queued.
  void Start();
  void Enqueue(row_t frame_id);
  // Finishes the frame in progress, checkpoints and joins the thread. Queued frames stay
  // stored and are picked up by the next Start().
  void Stop();

  std::shared_ptr<const ModelSnapshot> Snapshot() const;
  RuntimeStatus Status() const;
  // Blocks until idle (see RuntimeStatus::idle) or the timeout; true when idle.
  bool WaitIdle(double timeout_s) const;
  // Writes the largest model, on the runtime thread; blocks until written. Throws what the
  // writer throws.
  void Export(ExportFormat format, const std::filesystem::path& path);
  // A copy of the largest model, taken on the job's thread between frames, and the version
  // of the latest snapshot then.
  std::pair<Reconstruction, uint64_t> CopyModel();
  const Job& job() const { return job_; }
  const std::filesystem::path& dir() const { return dir_; }
  // The intermediate models kept so far (see model_versions.h).
  const ModelVersions& versions() const { return versions_; }

 private:
  void Run();
  void Guarded(const std::string& what, const std::function<void()>& work);
  // Feeds queued frames to the engine and runs its steps, until the queue is empty, a
  // checkpoint is due, or a stop or an export waits.
  void ProcessQueued();
  // The next queued frame (counted as processed), or none when the run should end.
  std::optional<row_t> TakeQueued();
  // Loads and submits a stored frame; false (the frame marked failed) when it cannot.
  bool SubmitFrame(row_t frame_id);
  void MarkFailed(row_t frame_id, const std::string& why);
  void FinishModel();
  // Runs the engine's queued steps, applying each outcome.
  void RunSteps();
  // Writes changed frame states to the store and publishes the events of one outcome.
  void Apply(const FrameOutcome& outcome);
  // Keeps the latest snapshot as a model version when one is due (idle: the final model).
  void KeepVersion(bool idle);
  void Checkpoint(bool wait_for_adjustment = true);
  FrameInput LoadFrame(const FrameRecord& record);

  HubStore& store_;
  EventBus& events_;
  Job job_;
  std::filesystem::path dir_;
  RuntimeOptions options_;
  std::unique_ptr<StreamingReconstructor> reconstructor_;
  ModelVersions versions_;
  std::map<std::string, row_t> frame_of_name_;  // Engine image name -> frame row.
  std::map<row_t, FrameStateUpdate> states_;    // Last written, by frame.
  std::map<row_t, DeviceRecord> devices_;
  std::map<row_t, std::string> device_accounts_;

  mutable std::mutex mutex_;
  mutable std::condition_variable wake_, idle_changed_;
  std::deque<row_t> queue_;
  std::deque<std::function<void()>> tasks_;
  bool stopping_ = false;
  bool busy_ = false;
  bool finished_ = true;  // Final adjustment done since the last frame.
  size_t processed_ = 0;
  uint64_t announced_version_ = 0;  // Model version of the last "model_updated" event.
  size_t since_checkpoint_ = 0;
  std::thread thread_;
};

// The engine's image name for a stored frame.
std::string EngineImageName(const FrameRecord& frame);

}  // namespace piazza::hub
