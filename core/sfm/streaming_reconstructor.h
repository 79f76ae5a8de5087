#pragma once
// The streaming reconstruction pipeline: frames arrive one at a time, from any device and
// session, and each is merged into the model as soon as it arrives. The same object runs
// synchronously in tests and in `piazza reconstruct`, and on a job thread in the hub.
//
// Policy lives here (which images to match, when to initialise, when to run global bundle
// adjustment, when to retry deferred frames); the algorithms live in IncrementalMapper and
// core/features. It is one flat loop: Submit and SubmitFinish queue steps (PipelineAction),
// Step runs the next one, which may queue follow-ups, and hands back what it published
// (FrameOutcome). Not thread-safe: one thread submits and steps; any thread may call
// LatestSnapshot().

#include <opencv2/core.hpp>

#include <atomic>
#include <deque>
#include <filesystem>
#include <functional>
#include <future>
#include <initializer_list>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "core/features/extraction.h"
#include "core/features/matching.h"
#include "core/features/retrieval.h"
#include "core/features/two_view_geometry.h"
#include "core/scene/device.h"
#include "core/scene/reconstruction.h"
#include "core/sfm/bundle_adjustment.h"
#include "core/sfm/correspondence_graph.h"
#include "core/sfm/descriptor_cache.h"
#include "core/sfm/incremental_mapper.h"
#include "core/util/progress.h"
#include "core/util/thread_pool.h"
#include "core/util/timer.h"

namespace piazza {

struct StreamingOptions {
  FeatureOptions features;
  MatchOptions matching;
  TwoViewOptions two_view;
  RetrievalOptions retrieval;
  MapperOptions mapper;
  BundleAdjustmentOptions bundle_adjustment;
  CameraModelId camera_model = CameraModelId::kRadial;  // Model of new calibration groups.
  CalibrationPolicy calibration = CalibrationPolicy::kPerDeviceSession;
  // Focal length prior, in units of the longer image side, when a frame brings none.
  double default_focal_factor = 1.2;
  int num_retrieved_images = 8;   // Most similar images (any device) matched per frame.
  int num_sequential_images = 3;  // Latest frames of the same device matched per frame.
  // Global bundle adjustment after the model grew by this factor since the last one.
  double global_ba_growth = 1.3;
  // Deferred frames re-matched per incoming frame against images they were not matched
  // with yet (most similar first), so a frame that arrived before its neighbours joins later.
  int max_rematched_per_frame = 2;
  int rematch_after_new_images = 4;  // ... once this many images registered since its last try.
  // Local adjustments start from a pose and points that already fit: a few iterations take
  // most of the reduction (measured: 5 instead of 10 halves their time, same final poses).
  int local_ba_max_iterations = 5;
  // Global adjustments while the model grows stop earlier than the final one (which runs to
  // convergence): they keep the growing model from drifting, the final one makes it exact.
  int global_ba_max_iterations = 20;
  double global_ba_function_tolerance = 1e-4;
  int global_ba_min_images = 5;
  // Global adjustments of the growing model run on a copy of it, on their own thread, while
  // frames keep arriving. The result is taken in once `background_ba_apply_after` times the
  // model's size (at least 2) frames have arrived since it started, waiting for it then if
  // need be, so the outcome does not depend on timing; images and points added meanwhile move
  // with their best-connected adjusted neighbour. It is dropped when models merged or lost
  // images meanwhile (a merge starts a new one). Those in Finish run in place.
  // Two models that overlap (a frame of one links merge_min_num_points of the other's
  // points) but whose shared points no similarity explains: the smaller, when it has at most
  // this many images, gives its frames back to register one by one into the larger.
  int reregister_max_images = 60;
  bool background_global_ba = true;
  double background_ba_apply_after = 0.15;
  int background_ba_threads = 1;
  // Descriptors of frames whose features are in the checkpoint folder kept in memory beyond
  // that (least recently matched leave first; see DescriptorCache). 64 MiB: about 85
  // frames of 3000 SIFT features. Without checkpoints every frame's stay in memory.
  size_t descriptor_memory_bytes = size_t{64} << 20;
  bool Check() const;
};

// One frame as it arrives from a phone or a folder.
struct FrameInput {
  std::string name;  // Unique within the job, e.g. "phone1/frame_0003.jpg".
  cv::Mat image;     // 8-bit BGR or grey.
  Device device;     // device_id is ignored: devices are keyed by StableKey().
  session_t session = 1;
  double capture_time = 0.0;
  std::optional<double> focal_px;  // From EXIF or the device registry.
  // Full intrinsics when known (e.g. a calibrated camera); overrides focal_px.
  std::optional<Camera> camera;
  // Gravity in the camera frame (COLMAP axes: x right, y down, z forward), pointing down: the
  // mean accelerometer sample while the phone is steady. A prior on roll and pitch.
  std::optional<Eigen::Vector3d> gravity;
};

// What became of a frame once its steps ran.
enum class FrameStatus {
  kNotRun,        // Its steps have not run (yet).
  kRegistered,    // Registered into a model.
  kStartedModel,  // Started a new model with another frame.
  kDeferred,      // Not registered (it may still register later): FrameResult::reason says why.
};
const char* FrameStatusName(FrameStatus status);  // "registered", "started a model", ...

struct FrameResult {
  image_t image_id = kInvalidImageId;
  bool registered = false;  // Registered once its steps ran (it may still register later).
  FrameStatus status = FrameStatus::kNotRun;
  std::string reason;  // Why a deferred frame is not registered.
  // "registered", "started a model", "deferred: <reason>": for logs and reports.
  std::string Describe() const;
  size_t num_features = 0;
  size_t num_verified_pairs = 0;
  // From arrival to the first snapshot that shows the frame (published
  // as soon as it is registered and its points triangulated, before the local adjustment
  // refines it); 0 when no snapshot during AddFrame showed it.
  double seconds_to_snapshot = 0.0;
  double seconds = 0.0;  // The whole of AddFrame: adjustments, retries and merges included.
};

// A compact, immutable view of the model for readers (GUI, web, phones).
struct ModelSnapshot {
  struct CameraView {
    image_t image_id;
    std::string name;
    device_t device_id;
    session_t session_id;
    Rigid3d cam_from_world;
    Camera camera;
  };
  struct PointView {
    point3D_t id;
    Eigen::Vector3d xyz;
    std::array<uint8_t, 3> color;
    std::vector<device_t> devices;  // Distinct devices observing the point, sorted.
    std::vector<image_t> images;    // Distinct images observing the point, sorted.
    uint32_t track_length;          // Observations.
    float error;                    // Mean reprojection error, pixels.
  };
  uint64_t version = 0;
  // The largest checked model (one with a camera whose focal length was given or that has
  // enough images to fix one): its registered images and points.
  std::vector<CameraView> cameras;
  std::vector<PointView> points;
  size_t num_models = 0;  // Independent models so far (1 once everything is merged).
  std::map<device_t, Device> devices;
  size_t num_frames = 0;  // Frames received.
};

// The snapshot of a whole model (e.g. one read from a COLMAP folder): every registered image
// and every point, colours as stored.
std::shared_ptr<ModelSnapshot> SnapshotOfModel(const Reconstruction& model);
// One point of a model as a snapshot shows it (devices and images from its track).
ModelSnapshot::PointView MakePointView(const Reconstruction& model, point3D_t id,
                                       const Point3D& point);

// Per-stage wall time, seconds.
struct StageTimes {
  double extraction = 0, retrieval = 0, matching = 0, verification = 0, registration = 0,
         triangulation = 0, local_ba = 0, global_ba = 0, filtering = 0, snapshot = 0;
  // Global adjustments on the background thread (not in any frame's time, except for the
  // wait in global_ba when a frame had to wait for one), and how many were taken in.
  double global_ba_background = 0;
  size_t background_adjustments_applied = 0;
};

// The steps of the pipeline loop. Each runs on its own, may queue follow-up steps, and
// never calls another step directly.
enum class PipelineAction : uint8_t {
  kExtract,             // Features of the next submitted frame; its image joins the job.
  kMatch,               // Candidates (retrieval + the device's latest), matching, verification.
  kRegister,            // PnP into the model it sees most, triangulation, an early snapshot.
  kInitialise,          // A new model from the best pair of the image's pending neighbourhood.
  kLocalAdjust,         // Local bundle adjustment around a new image, filtering, pose checks.
  kMerge,               // The image's model with the model it links to most, when they agree.
  kMergeAny,            // Any two models that overlap (when finishing).
  kGlobalAdjust,        // When due (always after a merge): on a copy in the background while
                        // streaming, in place when finishing.
  kCollectAdjustment,   // Takes a background adjustment in once it is due.
  kRetriangulate,       // After a global adjustment: pose checks, filtering, retriangulation.
  kRetry,               // Registers the deferred frame with the most 2D-3D correspondences.
  kRematch,             // Re-matches a few unplaced frames against images they have not seen.
  kReleaseSmallModels,  // (Finish) frames of models that did not merge go back to pending.
  kFinalRematch,        // (Finish) every unplaced frame re-matched, retried or initialised.
  kFinalAdjust,         // (Finish) the last global adjustment, filtering, point colours.
  kPublish,             // A snapshot of the largest checked model.
};
const char* PipelineActionName(PipelineAction action);

struct PipelineTask {
  PipelineAction action = PipelineAction::kPublish;
  image_t image_id = kInvalidImageId;  // The image the step is about, if any.
  uint32_t count = 0;                  // kGlobalAdjust: 1 = forced; kFinalRematch: round.
};

// The pipeline's own bookkeeping beside the model: what a checkpoint must hold to go on
// exactly where it stopped. Serialised by one function for save and load (checkpoint.cc).
struct PipelineState {
  std::map<image_t, std::string> pending;        // Frames not registered, with the last reason.
  std::map<image_t, std::set<image_t>> matched;  // Pairs already tried, both ways.
  std::map<image_t, uint64_t> rematched_at;      // Registered images at an image's last re-match.
  uint64_t rematch_cursor = 0;                   // Round-robin position among due re-matches.
  uint64_t images_at_last_global_ba = 0;
  uint64_t structure_changes = 0;  // Merges, and registered images removed.
  uint64_t snapshot_version = 0;
  bool finishing = false;       // Finish is running: adjustments run in place.
  uint64_t final_progress = 0;  // Pending frames + models at the last final re-matching round.
  // Registration attempts per frame since the last frame arrived (bounds the retries).
  std::map<image_t, uint32_t> attempts;
  StageTimes times;
};

// A frame's state as readers see it: in the model snapshots show, or waiting with the reason.
struct FrameStateChange {
  image_t image_id = kInvalidImageId;
  std::string name;
  bool registered = false;  // In the model snapshots show (the largest checked one).
  std::string reason;       // Why not, when not.
  bool operator==(const FrameStateChange&) const = default;
};

// What one step of the loop produced, for the caller to pass on (the hub writes frame
// states to its store and tells viewers). Filled only when the step published a snapshot.
struct FrameOutcome {
  PipelineAction action = PipelineAction::kPublish;
  std::shared_ptr<const ModelSnapshot> snapshot;  // New since the last step, else null.
  std::vector<FrameStateChange> changes;          // Frames whose state changed since then.
};

// The values a global adjustment computed on a copy of the model: what is taken in.
struct AdjustedValues {
  std::map<image_t, Rigid3d> poses;                    // cam_from_world of adjusted images.
  std::map<camera_t, std::vector<double>> intrinsics;  // Cameras with an adjusted image.
  std::map<point3D_t, Eigen::Vector3d> points;
};
// The values of `adjusted` (a copy after its adjustment) for the images of `config` (those in
// the problem), their cameras, and every point of the copy.
AdjustedValues ValuesOfAdjustment(const Reconstruction& adjusted,
                                  const BundleAdjustmentConfig& config);
// Takes an adjustment's values into `live`, which went on growing meanwhile: adjusted images,
// cameras and points take their values; images registered meanwhile keep their pose relative
// to their best-connected adjusted neighbour of the same model (`model_of`, `neighbours`),
// and points added meanwhile move with their first corrected observer. Cameras that were not
// in the adjustment (first registered meanwhile) keep their live intrinsics.
// Returns the images registered meanwhile that it moved.
std::set<image_t> TakeInAdjustment(const AdjustedValues& adjusted,
                                   const std::function<model_t(image_t)>& model_of,
                                   const CorrespondenceGraph& graph, Reconstruction* live);
// After TakeInAdjustment: adjusts the images it moved and the points made meanwhile (whose
// observers were all adjusted or moved) with the adjusted poses, points and intrinsics held.
BundleAdjustmentSummary SettleTakenIn(const AdjustedValues& adjusted,
                                      const std::set<image_t>& moved,
                                      const BundleAdjustmentOptions& options, Reconstruction* live);

class StreamingReconstructor {
 public:
  explicit StreamingReconstructor(const StreamingOptions& options = {});
  ~StreamingReconstructor();  // Stops a background adjustment and waits for it.
  StreamingReconstructor(const StreamingReconstructor&) = delete;
  StreamingReconstructor& operator=(const StreamingReconstructor&) = delete;

  // --- the loop ---------------------------------------------------------------------------
  // Queues a frame. Its features are extracted at once on a thread of their own, while the
  // steps of frames submitted before it run; its first step takes them (and rethrows what the
  // extraction threw). So a caller that submits the next frame before draining the steps of
  // the current one keeps both cores busy; the results do not depend on it. Throws CheckError
  // for an empty image, a non-finite gravity or a duplicate name.
  void Submit(FrameInput frame);
  // Queues the final steps: models that did not merge give their frames back, every
  // deferred frame is re-matched and retried, models are merged, a last global adjustment.
  void SubmitFinish();
  // Runs the next step; false when nothing was queued. `outcome` (optional) receives what it
  // published. Steps of a submitted frame run in order before the next frame's.
  bool Step(FrameOutcome* outcome = nullptr);
  bool Idle() const { return queue_.empty(); }
  // The step Step() runs next (none when idle).
  std::optional<PipelineAction> NextAction() const {
    return queue_.empty() ? std::nullopt : std::optional(queue_.front().action);
  }
  // Frames submitted whose first step has not run yet, in order.
  size_t NumWaitingFrames() const { return inbox_.size(); }
  // The frames' descriptors: how many bytes are in memory, how many were read back.
  const DescriptorCache& descriptor_cache() const { return descriptors_; }
  std::vector<std::string> WaitingFrames() const;
  // Drops the queued steps (after a step threw): the frame being processed stays pending.
  void DropQueued();
  // Frame states against the latest snapshot that changed since the last call (every frame
  // on the first call); Step hands them out with each snapshot.
  std::vector<FrameStateChange> FrameStateChanges();
  // The result so far of the frame whose steps run (or ran last): complete once they ran.
  const FrameResult& last_frame() const { return arriving_; }
  // The name of that frame (empty before the first): when a step throws, the frame it failed.
  const std::string& current_frame() const { return current_frame_; }

  // Submit + steps until idle: features, retrieval, matching and verification, then
  // initialise or register (or defer), triangulate, adjust, merge, retry deferred frames and
  // publish a snapshot. Cancellation (checked between steps) drops the frame's queued steps
  // and throws; the frame stays pending.
  FrameResult AddFrame(const FrameInput& frame, const Progress& progress = {});
  // SubmitFinish + steps until idle.
  void Finish(const Progress& progress = {});

  std::shared_ptr<const ModelSnapshot> LatestSnapshot() const;

  // Checkpoints: everything needed to go on later, in `dir`. Each frame's features are
  // written once (features/<image id>.bin); the rest (model, matches, the pipeline state and
  // a background adjustment not taken in yet) to state.bin, last and atomically, so an
  // interrupted save leaves the previous checkpoint usable. SIFT descriptors are stored as
  // 16-bit floats (they are rounded so on extraction, so a resumed run matches as the
  // uninterrupted one does), ORB ones as their bytes. Only between frames (Idle()). A
  // background adjustment still running is waited for when `wait_for_adjustment` (so the
  // resumed run equals the uninterrupted one), else left out (the resumed run adjusts again;
  // the frame path does not wait). Throws IoError when it cannot write. Always the same
  // folder (the one it was loaded from, if so): each frame's features are written once, and
  // descriptors over the memory budget are read back from there (CheckError otherwise).
  void SaveCheckpoint(const std::filesystem::path& dir, bool wait_for_adjustment = true);
  // Restores a reconstructor saved by SaveCheckpoint, with `options` (normally those it
  // ran with), except the feature type, which is the checkpoint's (new frames must be
  // matched with the old ones). Throws IoError naming the file for a missing, truncated or
  // corrupt checkpoint.
  static std::unique_ptr<StreamingReconstructor> LoadCheckpoint(
      const std::filesystem::path& dir, const StreamingOptions& options = {});
  // Every frame, with the images of all models registered (each model in its own frame).
  const Reconstruction& reconstruction() const { return reconstruction_; }
  size_t NumModels() const { return mapper_.ModelSizes().size(); }
  // Model `rank` (see RankedModels: 0 = the shown model when one is checked) alone: a copy in
  // which only its images are registered.
  Reconstruction Model(size_t rank = 0) const;
  const StageTimes& stage_times() const { return state_.times; }
  const PipelineState& state() const { return state_; }
  FeatureType feature_type() const { return options_.features.type; }
  // Frames not registered (yet), with the last reason.
  const std::map<image_t, std::string>& PendingFrames() const { return state_.pending; }

 private:
  // A global adjustment running on a copy of the model beside the frames.
  struct BackgroundAdjustment {
    Reconstruction model;  // The copy being adjusted.
    BundleAdjustmentConfig config;
    std::future<BundleAdjustmentSummary> done;
    std::atomic<bool> stop{false};
    uint64_t apply_at_frames = 0;  // Taken in when this many frames have arrived.
    uint64_t structure = 0;        // PipelineState::structure_changes when it started.
    uint64_t previous_images = 0;  // PipelineState::images_at_last_global_ba before it started.
    // Once finished (Wait), or as restored from a checkpoint.
    std::optional<BundleAdjustmentSummary> summary;
    AdjustedValues values;
    // Waits for the result and keeps its values (the copy is released).
    void Wait();
  };
  struct CheckpointState;
  static std::unique_ptr<StreamingReconstructor> LoadCheckpointUnchecked(
      const std::filesystem::path& dir, const StreamingOptions& options);

  // --- the steps (see PipelineAction) -------------------------------------------------------
  void RunExtract();
  void RunMatch(image_t image_id);
  void RunRegister(image_t image_id);
  void RunInitialise(image_t image_id);
  void RunLocalAdjust(image_t image_id);
  void RunMerge(image_t image_id);
  void RunMergeAny();
  void RunGlobalAdjust(bool force);
  void RunCollectAdjustment(bool wait);
  void RunRetriangulate();
  void RunRetry();
  void RunRematch();
  void RunReleaseSmallModels();
  void RunFinalRematch(uint32_t round);
  void RunFinalAdjust();
  // Follow-up steps run next, in the order given (depth first, as nested calls would).
  void Then(std::initializer_list<PipelineTask> tasks);

  // --- helpers the steps share ---------------------------------------------------------------
  device_t DeviceFor(const Device& device);
  camera_t CameraFor(const FrameInput& frame, device_t device_id);
  // Matches and verifies the image against the candidates; returns the pairs verified.
  size_t MatchAgainst(image_t image_id, const std::vector<image_t>& candidates);
  // Matches one frame with the most similar registered images it was not matched with.
  bool RematchImage(image_t image_id);
  // Frames not in the largest model: pending ones and those of other models.
  std::set<image_t> Unplaced() const;
  // The image and its pending (unregistered) neighbours in the graph.
  std::set<image_t> PendingNeighbourhood(image_t image_id) const;
  // Unregisters every image of the model; they go back to the pending frames with `reason`
  // and may register again one by one.
  void ReleaseModel(model_t model, const std::string& reason);
  // Merges models a and b (the smaller into the larger); false when they do not agree.
  bool MergePair(model_t a, model_t b);
  bool HasModel() const { return mapper_.NumRegisteredImages() > 0; }
  // Unregisters images whose poses disagree with their neighbours' two-view rotations (the
  // worst first, re-checking after each), among `among` (all when empty); they go back to
  // the pending frames. Returns how many.
  size_t DropInconsistentImages(const std::set<image_t>& among = {});
  // After the final adjustment: unregisters the models whose intrinsics are all unchecked
  // guesses (see the definition).
  void DropUnverifiableModels();
  // The models whose poses can be checked: one of their cameras has a given focal length
  // or enough registered images for adjustment to fix it (IncrementalMapper::CheckedModels).
  // Snapshots show the largest of them; the finished job keeps only them.
  std::set<model_t> CheckedModels() const;
  void StartBackgroundAdjustment();
  void DiscardBackgroundAdjustment();
  void PublishSnapshot();
  // The model snapshots show: the largest of CheckedModels() (kNoModel when none).
  model_t ShownModel() const;
  bool InShownModel(image_t image_id) const;
  // Checked models (CheckedModels) first, each group largest first: the first is the one
  // snapshots show, the one the others merge or register into, the one kept at the end.
  std::vector<model_t> RankedModels() const;
  std::array<uint8_t, 3> ColorOf(const Point3D& point) const;

  StreamingOptions options_;
  Reconstruction reconstruction_;
  CorrespondenceGraph graph_;
  IncrementalMapper mapper_;
  ImageRetrieval retrieval_;
  CalibrationGroups groups_;
  PipelineState state_;
  // SIFT descriptors as 16-bit floats (extraction rounds them so: exact, and half the memory
  // of 32-bit ones, the largest part of a frame's share), ORB ones as their bytes; those in
  // the checkpoint's feature files are read back from there once over the memory budget.
  DescriptorCache descriptors_;
  // An image's descriptors as matching and retrieval take them (32-bit floats or bytes).
  cv::Mat Descriptors(image_t image_id) const { return descriptors_.Get(image_id); }
  // The descriptors in a checkpoint's features file (checkpoint.cc, with the format).
  static cv::Mat LoadCheckpointDescriptors(image_t image_id, const std::filesystem::path& file);
  std::map<image_t, std::vector<std::array<uint8_t, 3>>> colors_;
  std::set<image_t> features_saved_;      // Feature files already in the checkpoint folder.
  std::filesystem::path checkpoint_dir_;  // That folder, once known.
  std::map<device_t, std::vector<image_t>> device_frames_;
  std::map<std::string, image_t> names_;

  // The loop: steps to run, frames waiting for their features.
  std::deque<PipelineTask> queue_;
  std::vector<PipelineTask> follow_ups_;
  struct Submitted {
    FrameInput frame;
    std::future<std::pair<FeatureSet, double>> features;  // With the extraction's seconds.
  };
  std::deque<Submitted> inbox_;
  // Extractions run here, one at a time, on one long-lived thread (a thread per frame gave
  // each its own allocator arena: 0.3 GB more peak memory over 90 frames). The first Submit
  // starts it, so it inherits the submitting thread's priority (the hub's runtime runs at a
  // lower one than the network threads).
  std::unique_ptr<ThreadPool> extractor_;
  std::string current_frame_;
  bool published_ = false;                        // The running step published a snapshot.
  std::map<image_t, FrameStateChange> reported_;  // Frame states last handed out.

  // The frame being processed (AddFrame's result) and when it was submitted.
  FrameResult arriving_;
  Timer arrival_;

  mutable std::mutex snapshot_mutex_;
  std::shared_ptr<const ModelSnapshot> snapshot_;
  std::unique_ptr<BackgroundAdjustment> background_;
};

}  // namespace piazza
