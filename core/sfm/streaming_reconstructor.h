#pragma once
// The streaming reconstruction pipeline: frames arrive one at a time, from any device and
// session, and each is merged into the model as soon as it arrives. The same object runs
// synchronously in tests and in `piazza reconstruct`, and on a job thread in the hub.
//
// Policy lives here (which images to match, when to initialise, when to run global bundle
// adjustment, when to retry deferred frames); the algorithms live in IncrementalMapper and
// core/features. Not thread-safe: one thread calls AddFrame/Finish; any thread may call
// LatestSnapshot().

#include <opencv2/core.hpp>

#include <atomic>
#include <filesystem>
#include <functional>
#include <future>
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
#include "core/sfm/incremental_mapper.h"
#include "core/util/progress.h"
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
  int local_ba_max_iterations = 10;
  // Global adjustments while the model grows stop earlier than the final one.
  int global_ba_max_iterations = 50;
  double global_ba_function_tolerance = 1e-5;
  int global_ba_min_images = 5;
  // Global adjustments of the growing model run on a copy of it, on their own thread, while
  // frames keep arriving. The result is taken in once `background_ba_apply_after` times the
  // model's size (at least 2) frames have arrived since it started, waiting for it then if
  // need be, so the outcome does not depend on timing; images and points added meanwhile move
  // with their best-connected adjusted neighbour. It is dropped when models merged or lost
  // images meanwhile (a merge starts a new one). Those in Finish run in place.
  bool background_global_ba = true;
  double background_ba_apply_after = 0.15;
  int background_ba_threads = 1;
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

struct FrameResult {
  image_t image_id = kInvalidImageId;
  bool registered = false;  // Registered on arrival (it may still register later).
  std::string status;       // "registered", "initialised", "deferred: ..."
  size_t num_features = 0;
  size_t num_verified_pairs = 0;
  // From arrival to the first snapshot that shows the frame in the largest model (published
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
  // The largest model: its registered images and points.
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

class StreamingReconstructor {
 public:
  explicit StreamingReconstructor(const StreamingOptions& options = {});
  ~StreamingReconstructor();  // Stops a background adjustment and waits for it.
  StreamingReconstructor(const StreamingReconstructor&) = delete;
  StreamingReconstructor& operator=(const StreamingReconstructor&) = delete;

  // Processes one frame: features, retrieval, matching and verification, then initialise or
  // register (or defer), triangulate, adjust; retries deferred frames after a change and
  // publishes a snapshot. Throws CheckError for an empty image or a duplicate name.
  FrameResult AddFrame(const FrameInput& frame, const Progress& progress = {});
  // Final global adjustment, a last retry of deferred frames, filtering.
  void Finish(const Progress& progress = {});

  std::shared_ptr<const ModelSnapshot> LatestSnapshot() const;
  // Called on the thread that runs AddFrame/Finish right after each new snapshot (the hub
  // tells phones and viewers then, without waiting for the rest of AddFrame).
  void OnSnapshot(std::function<void()> listener) { on_snapshot_ = std::move(listener); }

  // Checkpoints: everything needed to go on later, in `dir`. Each frame's features are
  // written once (features/<image id>.bin); the rest (model, matches, pending frames) to
  // state.bin, last and atomically, so an interrupted save leaves the previous checkpoint
  // usable. SIFT descriptors are stored as 16-bit floats, ORB ones as their bytes. Throws
  // IoError when it cannot write.
  void SaveCheckpoint(const std::filesystem::path& dir);
  // Restores a reconstructor saved by SaveCheckpoint, with `options` (normally those it
  // ran with), except the feature type, which is the checkpoint's (new frames must be
  // matched with the old ones). Throws IoError naming the file for a missing, truncated or
  // corrupt checkpoint.
  static std::unique_ptr<StreamingReconstructor> LoadCheckpoint(
      const std::filesystem::path& dir, const StreamingOptions& options = {});
  // Every frame, with the images of all models registered (each model in its own frame).
  const Reconstruction& reconstruction() const { return reconstruction_; }
  size_t NumModels() const { return mapper_.ModelSizes().size(); }
  // Model `rank` (0 = the largest) alone: a copy in which only its images are registered.
  Reconstruction Model(size_t rank = 0) const;
  const StageTimes& stage_times() const { return times_; }
  FeatureType feature_type() const { return options_.features.type; }
  // Frames not registered (yet), with the last reason.
  std::map<image_t, std::string> PendingFrames() const { return pending_; }

 private:
  static std::unique_ptr<StreamingReconstructor> LoadCheckpointUnchecked(
      const std::filesystem::path& dir, const StreamingOptions& options);
  device_t DeviceFor(const Device& device);
  camera_t CameraFor(const FrameInput& frame, device_t device_id);
  // Matches and verifies the image against the candidates; returns the pairs verified.
  size_t MatchAgainst(image_t image_id, const std::vector<image_t>& candidates);
  // Frames not in the largest model: pending ones and those of other models.
  std::set<image_t> Unplaced() const;
  // Re-matches a few unplaced frames (pending, or in a model other than the largest);
  // true if that may let frames register.
  bool RematchPending();
  // Matches one frame with the most similar registered images it was not matched with.
  bool RematchImage(image_t image_id);
  bool TryRegister(image_t image_id);
  void AfterRegistration(image_t image_id);
  // Starts a model from the best pair among `candidates` (unregistered images).
  bool TryInitialise(const std::set<image_t>& candidates);
  // The image and its pending (unregistered) neighbours in the graph.
  std::set<image_t> PendingNeighbourhood(image_t image_id) const;
  // Merges the image's model with the other model it links to most, when enough.
  bool TryMerge(image_t image_id);
  bool MergePair(model_t a, model_t b);
  bool HasModel() const { return mapper_.NumRegisteredImages() > 0; }
  void RetryPending();
  // Unregisters images whose poses disagree with their neighbours' two-view rotations (the
  // worst first, re-checking after each), among `among` (all when empty); they go back to
  // the pending frames. Returns how many.
  size_t DropInconsistentImages(const std::set<image_t>& among = {});
  void MaybeGlobalAdjust(bool force);
  // Filtering, pose checks and retriangulation after a global adjustment.
  void AfterGlobalAdjustment();
  void StartBackgroundAdjustment();
  // Waits for the background adjustment and takes its result in (unless `discard`, or the
  // models changed meanwhile).
  void CollectBackgroundAdjustment(bool discard);
  void PublishSnapshot();
  bool InLargestModel(image_t image_id) const;
  std::vector<model_t> ModelsBySize() const;  // Largest first.
  std::array<uint8_t, 3> ColorOf(const Point3D& point) const;

  StreamingOptions options_;
  Reconstruction reconstruction_;
  CorrespondenceGraph graph_;
  IncrementalMapper mapper_;
  ImageRetrieval retrieval_;
  CalibrationGroups groups_;
  std::map<image_t, cv::Mat> descriptors_;
  std::map<image_t, std::vector<std::array<uint8_t, 3>>> colors_;
  std::map<image_t, bool> camera_known_;  // Intrinsics given (not guessed) for the image.
  std::set<image_t> features_saved_;      // Feature files already in the checkpoint folder.
  std::map<device_t, std::vector<image_t>> device_frames_;
  std::map<std::string, image_t> names_;
  std::map<image_t, std::string> pending_;
  std::map<image_t, std::set<image_t>> matched_;  // Pairs already tried, both ways.
  // Registered images when a deferred frame was last re-matched.
  std::map<image_t, size_t> rematched_at_;
  size_t rematch_cursor_ = 0;
  size_t images_at_last_global_ba_ = 0;
  StageTimes times_;
  // The frame AddFrame is working on, and when it arrived.
  image_t arriving_ = kInvalidImageId;
  Timer arrival_;
  double arriving_seconds_to_snapshot_ = 0.0;

  mutable std::mutex snapshot_mutex_;
  std::shared_ptr<const ModelSnapshot> snapshot_;
  uint64_t version_ = 0;
  std::function<void()> on_snapshot_;

  struct BackgroundAdjustment {
    Reconstruction model;  // The copy being adjusted.
    BundleAdjustmentConfig config;
    std::future<BundleAdjustmentSummary> done;
    std::atomic<bool> stop{false};
    size_t apply_at_frames = 0;  // Taken in when this many frames have arrived.
    uint64_t structure = 0;      // structure_changes_ when it started.
    size_t previous_images = 0;  // images_at_last_global_ba_ before it started.
  };
  std::unique_ptr<BackgroundAdjustment> background_;
  uint64_t structure_changes_ = 0;  // Merges, and registered images removed.
  bool finishing_ = false;          // In Finish: adjustments run in place.
};

}  // namespace piazza
