#include "core/sfm/streaming_reconstructor.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>

#include "core/util/check.h"
#include "core/util/thread_pool.h"
#include "core/util/timer.h"

namespace piazza {
namespace {

// A frame registers at most this often between two arriving frames (a registration may
// unregister a neighbour through the pose checks, which may then unregister it in turn).
constexpr uint32_t kMaxAttemptsPerFrame = 3;
// Rounds of the final re-matching; each must place a frame or merge a model.
constexpr uint32_t kMaxFinalRounds = 10;
// Why the frames of a model resting on guessed intrinsics only are not shown or kept.
constexpr char kUncheckedModel[] =
    "no camera of its model has a known focal length or enough images to fix one, so its "
    "poses cannot be checked (give focal lengths: EXIF, --focal-px, or calibrate per device)";

PipelineTask Task(PipelineAction action, image_t image_id = kInvalidImageId, uint32_t count = 0) {
  return {action, image_id, count};
}

}  // namespace

const char* PipelineActionName(PipelineAction action) {
  switch (action) {
    case PipelineAction::kExtract:
      return "extract";
    case PipelineAction::kMatch:
      return "match";
    case PipelineAction::kRegister:
      return "register";
    case PipelineAction::kInitialise:
      return "initialise";
    case PipelineAction::kLocalAdjust:
      return "local adjustment";
    case PipelineAction::kMerge:
      return "merge";
    case PipelineAction::kMergeAny:
      return "merge any";
    case PipelineAction::kGlobalAdjust:
      return "global adjustment";
    case PipelineAction::kCollectAdjustment:
      return "collect adjustment";
    case PipelineAction::kRetriangulate:
      return "retriangulate";
    case PipelineAction::kRetry:
      return "retry";
    case PipelineAction::kRematch:
      return "rematch";
    case PipelineAction::kReleaseSmallModels:
      return "release small models";
    case PipelineAction::kFinalRematch:
      return "final rematch";
    case PipelineAction::kFinalAdjust:
      return "final adjustment";
    case PipelineAction::kPublish:
      return "publish";
  }
  return "unknown";
}

bool StreamingOptions::Check() const {
  return features.Check() && matching.Check() && two_view.Check() && retrieval.Check() &&
         mapper.Check() && bundle_adjustment.Check() && default_focal_factor > 0 &&
         num_retrieved_images >= 1 && num_sequential_images >= 0 && global_ba_growth > 1.0 &&
         global_ba_min_images >= 2 && max_rematched_per_frame >= 0 &&
         rematch_after_new_images >= 1 && local_ba_max_iterations >= 1 &&
         global_ba_max_iterations >= 1 && global_ba_function_tolerance >= 0 &&
         background_ba_apply_after > 0 && background_ba_threads >= 1 && reregister_max_images >= 0;
}

void StreamingReconstructor::BackgroundAdjustment::Wait() {
  if (summary) return;
  summary = done.get();
  if (summary->usable) values = ValuesOfAdjustment(model, config);
  model = Reconstruction();  // The values are all that is needed from here on.
}

AdjustedValues ValuesOfAdjustment(const Reconstruction& adjusted,
                                  const BundleAdjustmentConfig& config) {
  AdjustedValues values;
  for (const image_t id : config.images()) {
    const Image& image = adjusted.GetImage(id);
    values.poses[id] = image.cam_from_world;
    // Only cameras of images in the problem were adjusted; the copy's other cameras hold
    // what they had when it was taken (e.g. a focal length guess since searched).
    values.intrinsics[image.camera_id] = adjusted.GetCamera(image.camera_id).params;
  }
  for (const auto& [id, point] : adjusted.Points3D()) values.points[id] = point.xyz;
  return values;
}

std::set<image_t> TakeInAdjustment(const AdjustedValues& adjusted,
                                   const std::function<model_t(image_t)>& model_of,
                                   const CorrespondenceGraph& graph, Reconstruction* live) {
  // Each adjusted image moves its surroundings by new-world-from-old-world.
  std::map<image_t, Rigid3d> correction;
  for (const auto& [id, pose] : adjusted.poses) {
    if (!live->ExistsImage(id)) continue;
    Image& image = live->GetImage(id);
    if (!image.registered) continue;
    correction[id] = pose.Inverse() * image.cam_from_world;
    image.cam_from_world = pose;
  }
  // Images registered meanwhile keep their pose relative to their best-connected corrected
  // neighbour of the same model, adjusted or itself registered meanwhile (in rounds, so a
  // chain of new frames follows its adjusted end); none: a model started meanwhile, left as
  // it is.
  std::set<image_t> moved;
  for (bool grew = true; grew;) {
    grew = false;
    std::map<image_t, Rigid3d> added;
    for (const auto& [id, image] : live->Images()) {
      if (!image.registered || correction.count(id)) continue;
      const model_t model = model_of(id);
      image_t best = kInvalidImageId;
      size_t best_count = 0;
      for (const auto& [other, count] : graph.Neighbours(id)) {
        if (count > best_count && correction.count(other) && model_of(other) == model) {
          best = other;
          best_count = count;
        }
      }
      if (best == kInvalidImageId) continue;
      added[id] = correction.at(best);
      Rigid3d& pose = live->GetImage(id).cam_from_world;
      pose = pose * correction.at(best).Inverse();
      moved.insert(id);
      grew = true;
    }
    correction.merge(added);
  }
  for (const auto& [id, params] : adjusted.intrinsics) {
    if (live->ExistsCamera(id)) live->GetCamera(id).params = params;
  }
  // Points: the adjusted position, or (new ones) moved with their first corrected observer.
  for (const auto& [id, point] : live->Points3D()) {
    Point3D& target = live->GetPoint3D(id);
    if (const auto it = adjusted.points.find(id); it != adjusted.points.end()) {
      target.xyz = it->second;
      continue;
    }
    for (const TrackElement& e : point.track) {
      if (const auto it = correction.find(e.image_id); it != correction.end()) {
        target.xyz = it->second * target.xyz;
        break;
      }
    }
  }
  live->UpdatePointErrors();
  return moved;
}

BundleAdjustmentSummary SettleTakenIn(const AdjustedValues& adjusted,
                                      const std::set<image_t>& moved,
                                      const BundleAdjustmentOptions& options,
                                      Reconstruction* live) {
  // The adjustment moved its images and points non-rigidly (scale, bending); a rigid
  // correction leaves the images registered meanwhile and the points made meanwhile a few
  // pixels off. Adjust those alone against everything the adjustment fixed: its poses,
  // points and intrinsics stay as they are.
  BundleAdjustmentConfig config;
  for (const image_t id : moved) config.AddImage(id);
  for (const auto& [camera_id, camera] : live->Cameras()) config.SetConstantIntrinsics(camera_id);
  // A moved image that sees few adjusted points would be held by points made meanwhile
  // alone (its scale free): it keeps its corrected pose.
  constexpr size_t kMinHeldPoints = 20;
  for (const image_t id : moved) {
    size_t held = 0;
    for (const Point2D& p : live->GetImage(id).points2D) {
      held += p.HasPoint3D() && adjusted.points.count(p.point3D_id) > 0;
    }
    if (held < kMinHeldPoints) config.SetConstantPose(id);
  }
  size_t variable = 0;
  for (const auto& [id, point] : live->Points3D()) {
    bool anchored = true;  // Every observer adjusted or moved: the others were left alone.
    bool seen_by_moved = false;
    for (const TrackElement& e : point.track) {
      const bool is_moved = moved.count(e.image_id) > 0;
      seen_by_moved |= is_moved;
      anchored &= is_moved || adjusted.poses.count(e.image_id) > 0;
    }
    if (!anchored) continue;
    if (!adjusted.points.count(id)) {
      config.AddVariablePoint(id);
      ++variable;
    } else if (seen_by_moved) {
      config.AddConstantPoint(id);
    }
  }
  if (moved.empty() && variable == 0) return {};
  // Kept to undo an unusable solve (the rigid correction stays).
  std::map<image_t, Rigid3d> poses;
  for (const image_t id : moved) poses[id] = live->GetImage(id).cam_from_world;
  std::map<point3D_t, Eigen::Vector3d> points;
  for (const point3D_t id : config.variable_points()) points[id] = live->GetPoint3D(id).xyz;
  const BundleAdjustmentSummary summary = RunBundleAdjustment(options, config, live);
  if (!summary.usable) {
    for (const auto& [id, pose] : poses) live->GetImage(id).cam_from_world = pose;
    for (const auto& [id, xyz] : points) live->GetPoint3D(id).xyz = xyz;
    live->UpdatePointErrors();
  }
  return summary;
}

const char* FrameStatusName(FrameStatus status) {
  switch (status) {
    case FrameStatus::kNotRun:
      return "not run";
    case FrameStatus::kRegistered:
      return "registered";
    case FrameStatus::kStartedModel:
      return "started a model";
    case FrameStatus::kDeferred:
      return "deferred";
  }
  return "unknown";
}

std::string FrameResult::Describe() const {
  std::string text = FrameStatusName(status);
  if (status == FrameStatus::kDeferred && !reason.empty()) text += ": " + reason;
  return text;
}

StreamingReconstructor::StreamingReconstructor(const StreamingOptions& options)
    : options_(options),
      mapper_(&reconstruction_, &graph_),
      retrieval_(options.retrieval),
      groups_(options.calibration),
      descriptors_(options.descriptor_memory_bytes,
                   &StreamingReconstructor::LoadCheckpointDescriptors) {
  PZ_CHECK(options_.Check()) << "invalid streaming reconstruction options";
  PublishSnapshot();
}

StreamingReconstructor::~StreamingReconstructor() {
  if (background_ && !background_->summary) {
    background_->stop = true;
    background_->done.wait();
  }
}

// --- the loop -------------------------------------------------------------------------------

void StreamingReconstructor::Submit(FrameInput frame) {
  PZ_CHECK(!frame.image.empty()) << "frame " << frame.name << " has no pixels";
  PZ_CHECK(!frame.gravity || frame.gravity->allFinite())
      << "frame " << frame.name << " has a non-finite gravity";
  const bool queued = std::any_of(inbox_.begin(), inbox_.end(),
                                  [&](const Submitted& f) { return f.frame.name == frame.name; });
  PZ_CHECK(names_.count(frame.name) == 0 && !queued)
      << "frame " << frame.name << " was already added";
  Submitted submitted;
  if (!extractor_) extractor_ = std::make_unique<ThreadPool>(1);
  submitted.features = extractor_->Submit([image = frame.image, options = options_.features] {
    Timer timer;
    FeatureSet features = ExtractFeatures(image, options);
    return std::pair{std::move(features), timer.ElapsedSeconds()};
  });
  submitted.frame = std::move(frame);
  inbox_.push_back(std::move(submitted));
  queue_.push_back(Task(PipelineAction::kExtract));
}

void StreamingReconstructor::SubmitFinish() {
  state_.finishing = true;
  arriving_ = {};
  state_.attempts.clear();
  for (const PipelineTask& task : {
           Task(PipelineAction::kCollectAdjustment, kInvalidImageId, /*wait=*/1),
           Task(PipelineAction::kReleaseSmallModels),
           Task(PipelineAction::kRetry),
           Task(PipelineAction::kFinalRematch, kInvalidImageId, 0),
           Task(PipelineAction::kMergeAny),
           Task(PipelineAction::kGlobalAdjust, kInvalidImageId, /*force=*/1),
           Task(PipelineAction::kFinalAdjust),
           Task(PipelineAction::kPublish),
       }) {
    queue_.push_back(task);
  }
}

void StreamingReconstructor::Then(std::initializer_list<PipelineTask> tasks) {
  follow_ups_.insert(follow_ups_.end(), tasks.begin(), tasks.end());
}

bool StreamingReconstructor::Step(FrameOutcome* outcome) {
  if (queue_.empty()) return false;
  const PipelineTask task = queue_.front();
  queue_.pop_front();
  published_ = false;
  follow_ups_.clear();
  switch (task.action) {
    case PipelineAction::kExtract:
      RunExtract();
      break;
    case PipelineAction::kMatch:
      RunMatch(task.image_id);
      break;
    case PipelineAction::kRegister:
      RunRegister(task.image_id);
      break;
    case PipelineAction::kInitialise:
      RunInitialise(task.image_id);
      break;
    case PipelineAction::kLocalAdjust:
      RunLocalAdjust(task.image_id);
      break;
    case PipelineAction::kMerge:
      RunMerge(task.image_id);
      break;
    case PipelineAction::kMergeAny:
      RunMergeAny();
      break;
    case PipelineAction::kGlobalAdjust:
      RunGlobalAdjust(task.count != 0);
      break;
    case PipelineAction::kCollectAdjustment:
      RunCollectAdjustment(task.count != 0);
      break;
    case PipelineAction::kRetriangulate:
      RunRetriangulate();
      break;
    case PipelineAction::kRetry:
      RunRetry();
      break;
    case PipelineAction::kRematch:
      RunRematch();
      break;
    case PipelineAction::kReleaseSmallModels:
      RunReleaseSmallModels();
      break;
    case PipelineAction::kFinalRematch:
      RunFinalRematch(task.count);
      break;
    case PipelineAction::kFinalAdjust:
      RunFinalAdjust();
      break;
    case PipelineAction::kPublish:
      PublishSnapshot();
      break;
  }
  queue_.insert(queue_.begin(), follow_ups_.begin(), follow_ups_.end());
  follow_ups_.clear();
  if (outcome) {
    outcome->action = task.action;
    outcome->snapshot = published_ ? LatestSnapshot() : nullptr;
    outcome->changes = published_ ? FrameStateChanges() : std::vector<FrameStateChange>{};
  }
  return true;
}

std::vector<std::string> StreamingReconstructor::WaitingFrames() const {
  std::vector<std::string> names;
  for (const Submitted& submitted : inbox_) names.push_back(submitted.frame.name);
  return names;
}

void StreamingReconstructor::DropQueued() {
  queue_.clear();
  inbox_.clear();
  follow_ups_.clear();
  state_.finishing = false;
}

FrameResult StreamingReconstructor::AddFrame(const FrameInput& frame, const Progress& progress) {
  progress.ThrowIfCancelled();
  PZ_CHECK(Idle()) << "AddFrame while steps are queued";
  Submit(frame);
  try {
    while (!Idle()) {
      progress.ThrowIfCancelled();
      Step();
    }
  } catch (...) {
    DropQueued();
    throw;
  }
  return arriving_;
}

void StreamingReconstructor::Finish(const Progress& progress) {
  PZ_CHECK(Idle()) << "Finish while steps are queued";
  progress.BeginStage("final adjustment", 0);
  SubmitFinish();
  try {
    while (!Idle()) {
      progress.ThrowIfCancelled();
      Step();
      progress.Advance();
    }
  } catch (...) {
    DropQueued();
    throw;
  }
  progress.EndStage();
}

// --- the steps ------------------------------------------------------------------------------

void StreamingReconstructor::RunExtract() {
  PZ_CHECK(!inbox_.empty());
  Submitted submitted = std::move(inbox_.front());
  inbox_.pop_front();
  const FrameInput& frame = submitted.frame;
  current_frame_ = frame.name;
  arrival_.Restart();
  arriving_ = {};
  auto [features, extraction_seconds] = submitted.features.get();
  state_.times.extraction += extraction_seconds;
  arriving_.num_features = features.size();

  const device_t device_id = DeviceFor(frame.device);
  Image image;
  image.image_id = reconstruction_.NextImageId();
  image.name = frame.name;
  image.camera_id = CameraFor(frame, device_id);
  image.device_id = device_id;
  image.session_id = frame.session;
  image.capture_time = frame.capture_time;
  image.points2D.reserve(features.size());
  std::vector<std::array<uint8_t, 3>> colors;
  colors.reserve(features.size());
  for (const Eigen::Vector2d& xy : features.keypoints) {
    image.points2D.push_back({xy, kInvalidPoint3DId});
    const int x = std::clamp(static_cast<int>(xy.x()), 0, frame.image.cols - 1);
    const int y = std::clamp(static_cast<int>(xy.y()), 0, frame.image.rows - 1);
    if (frame.image.channels() == 3) {
      const cv::Vec3b bgr = frame.image.at<cv::Vec3b>(y, x);
      colors.push_back({bgr[2], bgr[1], bgr[0]});
    } else {
      const uint8_t grey = frame.image.at<uint8_t>(y, x);
      colors.push_back({grey, grey, grey});
    }
  }
  const image_t image_id = image.image_id;
  arriving_.image_id = image_id;
  reconstruction_.AddImage(std::move(image));
  graph_.AddImage(image_id, features.size());
  names_[frame.name] = image_id;
  // Kept in half precision, as checkpoints store them: a resumed job matches its new frames
  // against exactly the descriptors the uninterrupted one would.
  descriptors_.Add(image_id, features.descriptors);
  colors_[image_id] = std::move(colors);
  if (frame.gravity && frame.gravity->norm() > 0) {
    mapper_.SetGravity(image_id, frame.gravity->normalized());
  }
  state_.pending[image_id] = "not matched yet";
  Then({Task(PipelineAction::kMatch, image_id)});
}

void StreamingReconstructor::RunMatch(image_t image_id) {
  // Candidates: the most similar images of the job, whatever device took them, plus the
  // same device's latest frames and its latest registered ones (when recent frames are
  // deferred, the pose checks still need a neighbour in time). Small jobs match everything.
  Timer timer;
  const cv::Mat descriptors = Descriptors(image_id);
  std::set<image_t> candidates;
  if (static_cast<int>(retrieval_.size()) <
      std::max(options_.retrieval.min_training_images, options_.num_retrieved_images)) {
    for (const image_t other : descriptors_.Ids()) {
      if (other != image_id) candidates.insert(other);
    }
  } else {
    for (const auto& [other, score] :
         retrieval_.Query(descriptors, options_.num_retrieved_images)) {
      candidates.insert(other);
    }
  }
  std::vector<image_t>& own = device_frames_[reconstruction_.GetImage(image_id).device_id];
  for (size_t i = own.size() > static_cast<size_t>(options_.num_sequential_images)
                      ? own.size() - options_.num_sequential_images
                      : 0;
       i < own.size(); ++i) {
    candidates.insert(own[i]);
  }
  int registered_found = 0;
  for (size_t back = 0; options_.mapper.guard_repeated_structure && back < own.size() &&
                        back < 10 * static_cast<size_t>(options_.num_sequential_images) &&
                        registered_found < options_.num_sequential_images;
       ++back) {
    const image_t other = own[own.size() - 1 - back];
    if (reconstruction_.GetImage(other).registered) {
      candidates.insert(other);
      ++registered_found;
    }
  }
  own.push_back(image_id);
  retrieval_.Add(image_id, descriptors);
  state_.times.retrieval += timer.ElapsedSeconds();

  MatchAgainst(image_id, std::vector<image_t>(candidates.begin(), candidates.end()));
  arriving_.num_verified_pairs = graph_.Neighbours(image_id).size();
  state_.pending[image_id] = "no model yet";
  state_.attempts.clear();  // A new frame: every deferred frame may try again.
  // Register (or start a model), then re-match a few deferred frames, take in a finished
  // background adjustment when due, and show the result.
  Then({Task(PipelineAction::kRegister, image_id), Task(PipelineAction::kRematch),
        Task(PipelineAction::kCollectAdjustment), Task(PipelineAction::kPublish)});
}

void StreamingReconstructor::RunRegister(image_t image_id) {
  // Queued steps may be stale: the frame may have registered (or started a model) since.
  if (!state_.pending.count(image_id)) return;
  const bool arriving = image_id == arriving_.image_id && arriving_.status == FrameStatus::kNotRun;
  RegistrationResult registration;
  registration.reason = "no model yet";
  if (HasModel()) {
    ++state_.attempts[image_id];
    Timer timer;
    std::set<image_t> breaks;
    for (const auto& [pending_id, reason] : state_.pending) {
      if (IncrementalMapper::IsContinuityBreak(reason)) breaks.insert(pending_id);
    }
    mapper_.SetContinuityBreaks(std::move(breaks));
    registration = mapper_.RegisterImage(image_id, options_.mapper, options_.bundle_adjustment);
    state_.times.registration += timer.ElapsedSeconds();
  }
  if (!registration.success) {
    spdlog::debug("deferred {}: {}", reconstruction_.GetImage(image_id).name, registration.reason);
    state_.pending[image_id] = registration.reason;
    if (arriving) {
      arriving_.status = FrameStatus::kDeferred;
      // A frame that sees no model may start one with its pending neighbours.
      if (mapper_.NumVisibleCorrespondences(image_id) <
          static_cast<size_t>(options_.mapper.abs_pose_min_num_inliers)) {
        Then({Task(PipelineAction::kInitialise, image_id)});
      }
    } else {
      Then({Task(PipelineAction::kRetry)});  // The next candidate.
    }
    return;
  }
  state_.pending.erase(image_id);
  if (arriving) arriving_.status = FrameStatus::kRegistered;
  Timer timer;
  mapper_.TriangulateImage(image_id, options_.mapper);
  state_.times.triangulation += timer.ElapsedSeconds();
  // The arriving frame is shown at once with its pose from registration; the local
  // adjustment refines it and the frame's last snapshot shows that.
  if (image_id == arriving_.image_id && arriving_.seconds_to_snapshot == 0.0 &&
      InShownModel(image_id)) {
    PublishSnapshot();
  }
  Then({Task(PipelineAction::kLocalAdjust, image_id), Task(PipelineAction::kMerge, image_id),
        Task(PipelineAction::kRetry)});
}

void StreamingReconstructor::RunInitialise(image_t image_id) {
  std::set<image_t> candidates;
  if (image_id == kInvalidImageId) {  // Among every pending frame.
    for (const auto& [id, reason] : state_.pending) candidates.insert(id);
  } else if (state_.pending.count(image_id)) {
    candidates = PendingNeighbourhood(image_id);
  }
  if (candidates.size() < 2) return;
  Timer timer;
  const auto pair = mapper_.FindInitialPair(options_.mapper, options_.two_view, candidates);
  const bool started = pair && mapper_.InitializeFromPair(pair->first, pair->second,
                                                          options_.mapper, options_.two_view);
  state_.times.registration += timer.ElapsedSeconds();
  if (!started) return;
  spdlog::debug("model {} started from {} and {}", mapper_.ModelOf(pair->first),
                reconstruction_.GetImage(pair->first).name,
                reconstruction_.GetImage(pair->second).name);
  state_.pending.erase(pair->first);
  state_.pending.erase(pair->second);
  if (arriving_.image_id == pair->first || arriving_.image_id == pair->second) {
    arriving_.status = FrameStatus::kStartedModel;
  }
  // Adjust the new pair alone (the local set is the whole new model).
  timer.Restart();
  mapper_.AdjustLocalBundle(pair->second, options_.mapper, options_.bundle_adjustment);
  state_.times.local_ba += timer.ElapsedSeconds();
  std::set<point3D_t> points;
  for (const Point2D& p : reconstruction_.GetImage(pair->second).points2D) {
    if (p.HasPoint3D()) points.insert(p.point3D_id);
  }
  mapper_.FilterPoints(options_.mapper, points);
  if (state_.images_at_last_global_ba == 0) state_.images_at_last_global_ba = 2;
  Then({Task(PipelineAction::kRetry)});
}

void StreamingReconstructor::RunLocalAdjust(image_t image_id) {
  if (!reconstruction_.GetImage(image_id).registered) return;
  Timer timer;
  BundleAdjustmentOptions local_options = options_.bundle_adjustment;
  local_options.max_num_iterations = options_.local_ba_max_iterations;
  const BundleAdjustmentSummary local =
      mapper_.AdjustLocalBundle(image_id, options_.mapper, local_options);
  state_.times.local_ba += timer.ElapsedSeconds();
  spdlog::debug("local BA of {}: {} residuals, {} iterations, {:.3f} -> {:.3f} px, {:.3f} s",
                reconstruction_.GetImage(image_id).name, local.num_residual_blocks,
                local.num_iterations, local.initial_rms_px, local.final_rms_px, local.seconds);
  timer.Restart();
  const auto image_points = [this, image_id] {
    std::set<point3D_t> points;
    for (const Point2D& p : reconstruction_.GetImage(image_id).points2D) {
      if (p.HasPoint3D()) points.insert(p.point3D_id);
    }
    return points;
  };
  // The refined points may now reach keypoints they missed, and tracks split by an earlier
  // pose may join.
  mapper_.CompleteAndMergeTracks(options_.mapper, image_points());
  state_.times.triangulation += timer.ElapsedSeconds();
  timer.Restart();
  mapper_.FilterPoints(options_.mapper, image_points());
  state_.times.filtering += timer.ElapsedSeconds();
  // The new image may reveal that a neighbour registered earlier through wrong matches.
  std::set<image_t> neighbourhood{image_id};
  for (const auto& [other, count] : graph_.Neighbours(image_id)) neighbourhood.insert(other);
  DropInconsistentImages(neighbourhood);
  Then({Task(PipelineAction::kGlobalAdjust)});
}

void StreamingReconstructor::RunMerge(image_t image_id) {
  const model_t own = mapper_.ModelOf(image_id);
  if (own == kNoModel) return;
  const std::map<model_t, size_t> links = mapper_.LinksToOtherModels(image_id);
  const auto best = std::max_element(
      links.begin(), links.end(), [](const auto& a, const auto& b) { return a.second < b.second; });
  if (best == links.end()) return;
  spdlog::trace("{} (model {}) links {} points of model {}",
                reconstruction_.GetImage(image_id).name, own, best->second, best->first);
  if (static_cast<int>(best->second) < options_.mapper.merge_min_num_points) return;
  if (MergePair(own, best->first)) {
    Then({Task(PipelineAction::kGlobalAdjust, kInvalidImageId, /*force=*/1),
          Task(PipelineAction::kRetry)});
    return;
  }
  // The models overlap but no similarity explains their shared points within tolerance
  // (each model calibrated and drifted on its own). The smaller one gives its frames back:
  // they register one by one into the larger through the overlap, as they would have had
  // they arrived after it, so the model shown is whole while people are still capturing.
  const std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  const model_t smaller = sizes.at(own) <= sizes.at(best->first) ? own : best->first;
  const model_t larger = smaller == own ? best->first : own;
  if (static_cast<int>(sizes.at(smaller)) > options_.reregister_max_images) return;
  spdlog::debug(
      "model {} ({} images) overlaps model {} ({} images) but does not fit it: its "
      "frames register into it one by one",
      smaller, sizes.at(smaller), larger, sizes.at(larger));
  ReleaseModel(smaller, "joining the larger model it overlaps");
  Then({Task(PipelineAction::kRetry)});
}

void StreamingReconstructor::RunMergeAny() {
  // Models that overlap but were not merged on the way (the largest pairs first).
  const std::vector<model_t> ranked = RankedModels();
  for (size_t i = 0; i < ranked.size(); ++i) {
    for (size_t j = i + 1; j < ranked.size(); ++j) {
      if (MergePair(ranked[i], ranked[j])) {
        Then({Task(PipelineAction::kGlobalAdjust, kInvalidImageId, /*force=*/1),
              Task(PipelineAction::kRetry), Task(PipelineAction::kMergeAny)});
        return;
      }
    }
  }
}

void StreamingReconstructor::RunGlobalAdjust(bool force) {
  const size_t registered = mapper_.NumRegisteredImages();
  if (!force &&
      (static_cast<int>(registered) < options_.global_ba_min_images ||
       static_cast<double>(registered) <
           options_.global_ba_growth * static_cast<double>(state_.images_at_last_global_ba))) {
    return;
  }
  if (registered < 2) return;
  if (options_.background_global_ba && !state_.finishing) {
    // After a merge (forced) the running one started from models that no longer exist.
    if (force) DiscardBackgroundAdjustment();
    if (!background_) StartBackgroundAdjustment();
    return;
  }
  DiscardBackgroundAdjustment();  // This one supersedes it.
  Timer timer;
  BundleAdjustmentOptions growing = options_.bundle_adjustment;
  growing.max_num_iterations = options_.global_ba_max_iterations;
  growing.function_tolerance = options_.global_ba_function_tolerance;
  mapper_.AdjustGlobalBundle(growing);
  state_.times.global_ba += timer.ElapsedSeconds();
  state_.images_at_last_global_ba = registered;
  Then({Task(PipelineAction::kRetriangulate)});
}

void StreamingReconstructor::RunCollectAdjustment(bool wait) {
  if (!background_) return;
  if (!wait && names_.size() < background_->apply_at_frames) return;  // Not due yet.
  const std::unique_ptr<BackgroundAdjustment> job = std::move(background_);
  Timer timer;
  const bool waited = !job->summary;
  job->Wait();
  if (waited) {
    state_.times.global_ba += timer.ElapsedSeconds();  // What the frame path waited.
    state_.times.global_ba_background += job->summary->seconds;
    spdlog::debug("waited {:.2f} s for the background global adjustment", timer.ElapsedSeconds());
  }
  // A model started meanwhile whose calibration group the adjustment changed holds poses and
  // points for the old intrinsics: taking the new ones in would break it.
  std::set<model_t> adjusted_models;
  for (const auto& [id, pose] : job->values.poses) adjusted_models.insert(mapper_.ModelOf(id));
  bool shared_camera = false;
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (!image.registered || job->values.poses.count(id) ||
        adjusted_models.count(mapper_.ModelOf(id))) {
      continue;
    }
    const auto adjusted = job->values.intrinsics.find(image.camera_id);
    shared_camera |= adjusted != job->values.intrinsics.end() &&
                     adjusted->second != reconstruction_.GetCamera(image.camera_id).params;
  }
  if (!job->summary->usable || job->structure != state_.structure_changes || shared_camera) {
    spdlog::debug("background global adjustment dropped: {}",
                  !job->summary->usable ? job->summary->message
                  : shared_camera       ? "a model started meanwhile shares a camera it changed"
                                        : "models merged or lost images meanwhile");
    state_.images_at_last_global_ba = job->previous_images;  // Due again.
    return;
  }
  timer.Restart();
  const std::set<image_t> moved = TakeInAdjustment(
      job->values, [this](image_t id) { return mapper_.ModelOf(id); }, graph_, &reconstruction_);
  BundleAdjustmentOptions settle = options_.bundle_adjustment;
  settle.max_num_iterations = options_.local_ba_max_iterations;
  const BundleAdjustmentSummary settled =
      SettleTakenIn(job->values, moved, settle, &reconstruction_);
  state_.times.global_ba += timer.ElapsedSeconds();
  ++state_.times.background_adjustments_applied;
  spdlog::debug(
      "background global adjustment taken in: {} images, {:.3f} -> {:.3f} px, {:.2f} s; {} "
      "images registered meanwhile settled, {:.3f} -> {:.3f} px",
      job->values.poses.size(), job->summary->initial_rms_px, job->summary->final_rms_px,
      job->summary->seconds, moved.size(), settled.initial_rms_px, settled.final_rms_px);
  Then({Task(PipelineAction::kRetriangulate)});
}

void StreamingReconstructor::RunRetriangulate() {
  const size_t dropped = DropInconsistentImages();
  Timer timer;
  mapper_.FilterPoints(options_.mapper);
  state_.times.filtering += timer.ElapsedSeconds();
  // Keypoints that failed earlier checks may pass with refined poses.
  timer.Restart();
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (image.registered) mapper_.TriangulateImage(id, options_.mapper);
  }
  mapper_.CompleteAndMergeTracks(options_.mapper);
  state_.times.triangulation += timer.ElapsedSeconds();
  if (dropped > 0) Then({Task(PipelineAction::kRetry)});
}

void StreamingReconstructor::RunRetry() {
  if (!HasModel()) return;
  // The deferred frame with the most 2D-3D correspondences (ties: the later one) registers
  // next; a registration queues the next retry, so the rest are ranked again on the grown
  // model.
  image_t best = kInvalidImageId;
  size_t best_visible = 0;
  for (const auto& [id, reason] : state_.pending) {
    if (state_.attempts[id] >= kMaxAttemptsPerFrame) continue;
    const size_t visible = mapper_.NumVisibleCorrespondences(id);
    if (static_cast<int>(visible) >= options_.mapper.abs_pose_min_num_inliers &&
        visible >= best_visible) {
      best = id;
      best_visible = visible;
    }
  }
  if (best != kInvalidImageId) Then({Task(PipelineAction::kRegister, best)});
}

void StreamingReconstructor::RunRematch() {
  if (!HasModel()) return;
  const size_t registered = mapper_.NumRegisteredImages();
  std::vector<image_t> due;
  for (const image_t id : Unplaced()) {
    const auto it = state_.rematched_at.find(id);
    const size_t last = it == state_.rematched_at.end() ? 0 : it->second;
    if (registered >= last + static_cast<size_t>(options_.rematch_after_new_images)) {
      due.push_back(id);
    }
  }
  const size_t count = std::min<size_t>(options_.max_rematched_per_frame, due.size());
  bool retry = false;
  for (size_t n = 0; n < count; ++n) {
    const image_t id = due[(state_.rematch_cursor + n) % due.size()];
    // New pairs can let a pending frame register, or a secondary model merge.
    if (!RematchImage(id)) continue;
    if (state_.pending.count(id)) {
      retry = true;
    } else {
      Then({Task(PipelineAction::kMerge, id)});
    }
  }
  state_.rematch_cursor += count;
  if (retry) Then({Task(PipelineAction::kRetry)});
}

void StreamingReconstructor::RunReleaseSmallModels() {
  // Models that could not be merged with the first ranked (RankedModels) give their frames back:
  // one by one they may join it (registering needs fewer shared points than merging); the rest form
  // models again in the final re-matching.
  const std::vector<model_t> models = RankedModels();
  for (size_t rank = 1; rank < models.size(); ++rank) {
    ReleaseModel(models[rank], "in a model that did not merge");
  }
}

void StreamingReconstructor::ReleaseModel(model_t model, const std::string& reason) {
  std::vector<image_t> members;
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (mapper_.ModelOf(id) == model) members.push_back(id);
  }
  ++state_.structure_changes;
  for (const image_t member : members) {
    if (mapper_.ModelOf(member) == kNoModel) continue;  // Went with the model's last image.
    for (const image_t id : mapper_.DeregisterImage(member)) {
      state_.pending[id] = reason;
      state_.attempts.erase(id);
    }
  }
}

void StreamingReconstructor::RunFinalRematch(uint32_t round) {
  // Last chance for deferred frames: each is re-matched against the images it has not seen,
  // then retried; frames that still fit no model start new ones. Again while that places
  // frames or merges models (pending frames + models goes down).
  const uint64_t progress_measure = state_.pending.size() + mapper_.ModelSizes().size();
  if (round > 0 && progress_measure >= state_.final_progress) return;
  if (round >= kMaxFinalRounds) return;
  state_.final_progress = progress_measure;
  state_.attempts.clear();
  bool retry = false;
  for (const image_t id : Unplaced()) {
    if (!HasModel() || !RematchImage(id)) continue;
    if (state_.pending.count(id)) {
      retry = true;
    } else {
      Then({Task(PipelineAction::kMerge, id)});
    }
  }
  if (retry) Then({Task(PipelineAction::kRetry)});
  Then({Task(PipelineAction::kInitialise),
        Task(PipelineAction::kFinalRematch, kInvalidImageId, round + 1)});
}

void StreamingReconstructor::RunFinalAdjust() {
  if (HasModel()) {
    Timer timer;
    // After the forced global adjustment (and its retriangulation): tracks are extended into
    // the views that see their points but have no verified pair with their observers, and
    // this adjustment takes the longer tracks in.
    if (options_.mapper.complete_tracks_by_projection) {
      const size_t added = mapper_.CompleteTracksByProjection(
          options_.mapper, [this](image_t id) { return Descriptors(id); });
      state_.times.triangulation += timer.ElapsedSeconds();
      spdlog::debug("final track completion by projection: {} observations", added);
      timer.Restart();
    }
    mapper_.AdjustGlobalBundle(options_.bundle_adjustment);
    state_.times.global_ba += timer.ElapsedSeconds();
    DropUnverifiableModels();
    mapper_.FilterPoints(options_.mapper);
    // After the adjustment, which every match constrains: the poses keep what the pairs'
    // matches tell, the finished model only the points a third view or match confirms.
    if (options_.mapper.finish_without_two_view_points) {
      const size_t removed = mapper_.RemoveTwoViewPoints();
      spdlog::debug("finished model without {} two-view points", removed);
    }
  }
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    reconstruction_.GetPoint3D(id).color = ColorOf(point);
  }
  state_.finishing = false;
}

// --- helpers --------------------------------------------------------------------------------

void StreamingReconstructor::DropUnverifiableModels() {
  // A model none of whose cameras has a given focal length or enough images for adjustment
  // to fix one (min_images_to_refine_intrinsics) rests on guessed intrinsics that nothing
  // checked: every focal length searched against points triangulated with other guesses.
  // Measured on twelve phones' photos, a camera each, none with a focal length: such a model
  // held 7 of 24 frames up to 14.6 deg off. It is not kept.
  const std::set<model_t> checked = CheckedModels();
  std::vector<image_t> registered;
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (image.registered) registered.push_back(id);
  }
  for (const image_t id : registered) {
    if (!reconstruction_.GetImage(id).registered || checked.count(mapper_.ModelOf(id))) continue;
    for (const image_t removed : mapper_.DeregisterImage(id)) {
      state_.pending[removed] = std::string("unregistered: ") + kUncheckedModel;
      spdlog::debug("{} unregistered: {}", reconstruction_.GetImage(removed).name, kUncheckedModel);
    }
    ++state_.structure_changes;
  }
}

std::set<model_t> StreamingReconstructor::CheckedModels() const {
  return mapper_.CheckedModels(
      static_cast<size_t>(options_.bundle_adjustment.min_images_to_refine_intrinsics));
}

device_t StreamingReconstructor::DeviceFor(const Device& device) {
  const std::string key = device.StableKey();
  for (const auto& [id, known] : reconstruction_.Devices()) {
    if (known.StableKey() == key) return id;
  }
  Device added = device;
  added.device_id = reconstruction_.NextDeviceId();
  reconstruction_.AddDevice(added);
  return added.device_id;
}

camera_t StreamingReconstructor::CameraFor(const FrameInput& frame, device_t device_id) {
  const size_t width = static_cast<size_t>(frame.image.cols);
  const size_t height = static_cast<size_t>(frame.image.rows);
  const camera_t existing = groups_.Find(device_id, frame.session);
  if (existing != kInvalidCameraId) {
    const Camera& camera = reconstruction_.GetCamera(existing);
    if (camera.width == width && camera.height == height) return existing;
  }
  Camera camera;
  if (frame.camera) {
    camera = *frame.camera;
    PZ_CHECK(camera.width == width && camera.height == height)
        << "camera of frame " << frame.name << " does not match the image size";
  } else {
    const double focal = frame.focal_px.value_or(options_.default_focal_factor *
                                                 static_cast<double>(std::max(width, height)));
    camera = Camera::Create(0, options_.camera_model, focal, width, height);
  }
  camera.camera_id = reconstruction_.NextCameraId();
  reconstruction_.AddCamera(camera);
  if (!frame.camera && !frame.focal_px) mapper_.SetFocalLengthUnknown(camera.camera_id);
  groups_.Assign(device_id, frame.session, camera.camera_id);
  return camera.camera_id;
}

size_t StreamingReconstructor::MatchAgainst(image_t image_id,
                                            const std::vector<image_t>& candidates) {
  struct PairResult {
    std::vector<FeatureMatch> matches;
    TwoViewGeometry geometry;
    double match_seconds = 0, verify_seconds = 0;
  };
  std::vector<PairResult> results(candidates.size());
  const Image& image = reconstruction_.GetImage(image_id);
  const std::vector<Eigen::Vector2d> keypoints = image.KeypointPositions();
  const cv::Mat descriptors = Descriptors(image_id);
  ThreadPool::Shared().ParallelFor(0, candidates.size(), [&](size_t i) {
    const image_t other_id = candidates[i];
    Timer timer;
    results[i].matches = MatchFeatures(descriptors, Descriptors(other_id), options_.matching);
    results[i].match_seconds = timer.ElapsedSeconds();
    if (static_cast<int>(results[i].matches.size()) < options_.two_view.min_num_inliers) return;
    timer.Restart();
    const Image& other = reconstruction_.GetImage(other_id);
    const bool calibrated =
        mapper_.IsFocalLengthKnown(image.camera_id) && mapper_.IsFocalLengthKnown(other.camera_id);
    results[i].geometry = EstimateTwoViewGeometry(
        reconstruction_.GetCamera(image.camera_id), keypoints,
        reconstruction_.GetCamera(other.camera_id), other.KeypointPositions(), results[i].matches,
        calibrated, options_.two_view);
    results[i].verify_seconds = timer.ElapsedSeconds();
  });
  size_t verified = 0;
  for (size_t i = 0; i < candidates.size(); ++i) {
    // Summed over pairs: CPU time of the stage, not wall time.
    state_.times.matching += results[i].match_seconds;
    state_.times.verification += results[i].verify_seconds;
    state_.matched[image_id].insert(candidates[i]);
    state_.matched[candidates[i]].insert(image_id);
    const TwoViewGeometry& geometry = results[i].geometry;
    if (geometry.IsValid()) {
      // Relative rotations are kept for pairs with known intrinsics and parallax (for pose
      // checks); a pure rotation's essential matrix is meaningless.
      std::vector<Eigen::Quaterniond> rotations;
      if (geometry.median_triangulation_angle_deg > 1.0) rotations = geometry.relative_rotations;
      graph_.AddPair(image_id, candidates[i], geometry.inlier_matches, rotations);
      ++verified;
    }
  }
  return verified;
}

bool StreamingReconstructor::RematchImage(image_t image_id) {
  state_.rematched_at[image_id] = mapper_.NumRegisteredImages();
  const std::set<image_t>& tried = state_.matched[image_id];
  std::vector<image_t> exclude(tried.begin(), tried.end());
  exclude.push_back(image_id);
  std::vector<image_t> candidates;
  for (const auto& [other, score] :
       retrieval_.Query(Descriptors(image_id), options_.num_retrieved_images, exclude)) {
    if (reconstruction_.GetImage(other).registered) candidates.push_back(other);
  }
  return !candidates.empty() && MatchAgainst(image_id, candidates) > 0;
}

std::set<image_t> StreamingReconstructor::Unplaced() const {
  // Pending frames, and frames of models other than the first ranked (not merged yet).
  std::set<image_t> unplaced;
  for (const auto& [id, reason] : state_.pending) unplaced.insert(id);
  const std::vector<model_t> models = RankedModels();
  for (size_t rank = 1; rank < models.size(); ++rank) {
    for (const auto& [id, image] : reconstruction_.Images()) {
      if (mapper_.ModelOf(id) == models[rank]) unplaced.insert(id);
    }
  }
  return unplaced;
}

std::set<image_t> StreamingReconstructor::PendingNeighbourhood(image_t image_id) const {
  std::set<image_t> candidates{image_id};
  for (const auto& [other, count] : graph_.Neighbours(image_id)) {
    if (state_.pending.count(other)) candidates.insert(other);
  }
  return candidates;
}

bool StreamingReconstructor::MergePair(model_t a, model_t b) {
  // The smaller model moves into the larger's frame.
  std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  const model_t into = sizes[a] >= sizes[b] ? a : b;
  const model_t from = into == a ? b : a;
  Timer timer;
  const bool merged = mapper_.MergeModels(into, from, options_.mapper);
  state_.times.registration += timer.ElapsedSeconds();
  if (!merged) return false;
  ++state_.structure_changes;
  spdlog::debug("merged model {} ({} images) into model {} ({} images)", from, sizes[from], into,
                sizes[into]);
  return true;
}

size_t StreamingReconstructor::DropInconsistentImages(const std::set<image_t>& among) {
  size_t dropped = 0;
  for (;;) {
    const auto inconsistent = mapper_.FindInconsistentImages(options_.mapper, among);
    if (inconsistent.empty()) break;
    const auto worst =
        std::max_element(inconsistent.begin(), inconsistent.end(),
                         [](const auto& a, const auto& b) { return a.severity < b.severity; });
    const std::string reason = "unregistered: " + worst->reason;
    spdlog::debug("{} {}", reconstruction_.GetImage(worst->image_id).name, reason);
    ++state_.structure_changes;
    for (const image_t id : mapper_.DeregisterImage(worst->image_id)) {
      state_.pending[id] =
          id == worst->image_id ? reason : "unregistered: its model lost its other images";
      ++dropped;
    }
  }
  return dropped;
}

void StreamingReconstructor::StartBackgroundAdjustment() {
  const size_t registered = mapper_.NumRegisteredImages();
  auto job = std::make_unique<BackgroundAdjustment>();
  job->model = reconstruction_;
  job->config = mapper_.GlobalBundleConfig();
  job->structure = state_.structure_changes;
  job->previous_images = state_.images_at_last_global_ba;
  job->apply_at_frames =
      names_.size() +
      std::max<size_t>(2, static_cast<size_t>(std::ceil(options_.background_ba_apply_after *
                                                        static_cast<double>(registered))));
  state_.images_at_last_global_ba = registered;
  BundleAdjustmentOptions growing = options_.bundle_adjustment;
  growing.max_num_iterations = options_.global_ba_max_iterations;
  growing.function_tolerance = options_.global_ba_function_tolerance;
  growing.num_threads = options_.background_ba_threads;
  BackgroundAdjustment* raw = job.get();
  growing.should_stop = [raw] { return raw->stop.load(); };
  spdlog::debug("global adjustment of {} images started beside the frames, taken in at frame {}",
                registered, job->apply_at_frames);
  job->done = std::async(std::launch::async, [raw, growing] {
    return RunBundleAdjustment(growing, raw->config, &raw->model);
  });
  background_ = std::move(job);
}

void StreamingReconstructor::DiscardBackgroundAdjustment() {
  if (!background_) return;
  const std::unique_ptr<BackgroundAdjustment> job = std::move(background_);
  if (!job->summary) {
    job->stop = true;
    Timer timer;
    job->Wait();
    state_.times.global_ba += timer.ElapsedSeconds();
    state_.times.global_ba_background += job->summary->seconds;
  }
  spdlog::debug("background global adjustment dropped: superseded");
}

namespace {

// Mean colour of the keypoints observing the point; `colors_of(image_id)` gives an image's
// keypoint colours.
template <typename ColorsOf>
std::array<uint8_t, 3> MeanColor(const Point3D& point, const ColorsOf& colors_of) {
  std::array<int, 3> sum = {0, 0, 0};
  for (const TrackElement& e : point.track) {
    const auto& color = colors_of(e.image_id).at(e.point2D_idx);
    for (int c = 0; c < 3; ++c) sum[c] += color[c];
  }
  const int n = static_cast<int>(point.track.size());
  return {static_cast<uint8_t>(sum[0] / n), static_cast<uint8_t>(sum[1] / n),
          static_cast<uint8_t>(sum[2] / n)};
}

}  // namespace

std::array<uint8_t, 3> StreamingReconstructor::ColorOf(const Point3D& point) const {
  return MeanColor(
      point, [&](image_t id) -> const auto& { return colors_.at(id); });
}

namespace {

// The models' order (RankedModels, ShownModel): checked models first, each group largest
// first, the older model (smaller id) on ties.
bool RanksBefore(model_t a, model_t b, const std::map<model_t, size_t>& sizes,
                 const std::set<model_t>& checked) {
  const bool a_checked = checked.count(a) > 0, b_checked = checked.count(b) > 0;
  if (a_checked != b_checked) return a_checked;
  if (sizes.at(a) != sizes.at(b)) return sizes.at(a) > sizes.at(b);
  return a < b;
}

}  // namespace

std::vector<model_t> StreamingReconstructor::RankedModels() const {
  const std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  const std::set<model_t> checked = CheckedModels();
  std::vector<model_t> models;
  for (const auto& [model, size] : sizes) models.push_back(model);
  std::sort(models.begin(), models.end(),
            [&](model_t a, model_t b) { return RanksBefore(a, b, sizes, checked); });
  return models;
}

Reconstruction StreamingReconstructor::Model(size_t rank) const {
  const std::vector<model_t> models = RankedModels();
  PZ_CHECK_LT(rank, models.size()) << "there are " << models.size() << " models";
  return mapper_.ExtractModel(models[rank]);
}

std::shared_ptr<const ModelSnapshot> StreamingReconstructor::LatestSnapshot() const {
  std::lock_guard lock(snapshot_mutex_);
  return snapshot_;
}

namespace {

// A point's view, with each observing image's device from `device_of(image_id)`.
template <typename DeviceOf>
ModelSnapshot::PointView PointViewOf(point3D_t id, const Point3D& point,
                                     const DeviceOf& device_of) {
  ModelSnapshot::PointView view;
  view.id = id;
  view.xyz = point.xyz;
  view.color = point.color;
  view.error = static_cast<float>(point.error);
  view.track_length = static_cast<uint32_t>(point.track.size());
  view.devices.reserve(point.track.size());
  view.images.reserve(point.track.size());
  for (const TrackElement& e : point.track) {
    view.devices.push_back(device_of(e.image_id));
    view.images.push_back(e.image_id);
  }
  for (auto* list : {&view.devices, &view.images}) {
    std::sort(list->begin(), list->end());
    list->erase(std::unique(list->begin(), list->end()), list->end());
  }
  return view;
}

}  // namespace

ModelSnapshot::PointView MakePointView(const Reconstruction& model, point3D_t id,
                                       const Point3D& point) {
  return PointViewOf(id, point,
                     [&](image_t image_id) { return model.GetImage(image_id).device_id; });
}

std::shared_ptr<ModelSnapshot> SnapshotOfModel(const Reconstruction& model) {
  auto snapshot = std::make_shared<ModelSnapshot>();
  snapshot->version = 1;
  snapshot->devices = model.Devices();
  snapshot->num_frames = model.Images().size();
  snapshot->num_models = model.Images().empty() ? 0 : 1;
  for (const auto& [id, image] : model.Images()) {
    if (!image.registered) continue;
    snapshot->cameras.push_back({id, image.name, image.device_id, image.session_id,
                                 image.cam_from_world, model.GetCamera(image.camera_id)});
  }
  snapshot->points.reserve(model.Points3D().size());
  for (const auto& [id, point] : model.Points3D()) {
    snapshot->points.push_back(MakePointView(model, id, point));
  }
  return snapshot;
}

model_t StreamingReconstructor::ShownModel() const {
  // RankedModels().front() when it is checked, found in one pass.
  const std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  const std::set<model_t> checked = CheckedModels();
  model_t shown = kNoModel;
  for (const model_t model : checked) {
    if (sizes.count(model) && (shown == kNoModel || RanksBefore(model, shown, sizes, checked))) {
      shown = model;
    }
  }
  return shown;
}

bool StreamingReconstructor::InShownModel(image_t image_id) const {
  const model_t model = mapper_.ModelOf(image_id);
  return model != kNoModel && model == ShownModel();
}

void StreamingReconstructor::PublishSnapshot() {
  const Timer timer;
  auto snapshot = std::make_shared<ModelSnapshot>();
  snapshot->version = ++state_.snapshot_version;
  snapshot->devices = reconstruction_.Devices();
  snapshot->num_frames = reconstruction_.Images().size();
  // The largest model whose poses can be checked (CheckedModels); the others (not merged
  // yet, or resting on guessed intrinsics only) are only counted.
  snapshot->num_models = mapper_.ModelSizes().size();
  const model_t shown = ShownModel();
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (!image.registered || mapper_.ModelOf(id) != shown) continue;
    snapshot->cameras.push_back({id, image.name, image.device_id, image.session_id,
                                 image.cam_from_world, reconstruction_.GetCamera(image.camera_id)});
  }
  // Per image, its model, device and keypoint colours in a table indexed by id (the engine
  // numbers images 1, 2, 3, ...), so that the work per point and per observation below looks
  // nothing up in the model's maps: it is the one part of a frame's steps that grows with
  // the whole model.
  struct ImageEntry {
    model_t model = kNoModel;
    device_t device = 0;
    const std::vector<std::array<uint8_t, 3>>* colors = nullptr;
  };
  const auto& images = reconstruction_.Images();
  std::vector<ImageEntry> table(images.empty() ? 0 : images.rbegin()->first + 1);
  for (const auto& [id, image] : images) {
    const auto colors = colors_.find(id);
    table[id] = {mapper_.ModelOf(id), image.device_id,
                 colors == colors_.end() ? nullptr : &colors->second};
  }
  // The point views (tens of thousands, each with its sorted device and image lists) are
  // built on the shared pool.
  std::vector<std::pair<point3D_t, const Point3D*>> points;
  points.reserve(reconstruction_.Points3D().size());
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    // A point's track lies in one model (tracks never cross models).
    if (table.at(point.track.front().image_id).model == shown) points.emplace_back(id, &point);
  }
  snapshot->points.resize(points.size());
  ThreadPool::Shared().ParallelFor(0, points.size(), [&](size_t i) {
    const Point3D& point = *points[i].second;
    ModelSnapshot::PointView& view = snapshot->points[i];
    view = PointViewOf(points[i].first, point, [&](image_t id) { return table[id].device; });
    view.color = MeanColor(
        point, [&](image_t id) -> const auto& {
          PZ_CHECK(table[id].colors != nullptr) << "no colours for image " << id;
          return *table[id].colors;
        });
  });
  {
    std::lock_guard lock(snapshot_mutex_);
    snapshot_ = std::move(snapshot);
  }
  state_.times.snapshot += timer.ElapsedSeconds();
  published_ = true;
  // The arriving frame's record: shown now if not before, and its state so far.
  if (arriving_.image_id != kInvalidImageId) {
    const bool registered = reconstruction_.GetImage(arriving_.image_id).registered;
    arriving_.registered = registered;
    if (arriving_.seconds_to_snapshot == 0.0 && InShownModel(arriving_.image_id)) {
      arriving_.seconds_to_snapshot = arrival_.ElapsedSeconds();
    }
    arriving_.seconds = arrival_.ElapsedSeconds();
    if (!registered) {
      const auto it = state_.pending.find(arriving_.image_id);
      arriving_.status = FrameStatus::kDeferred;
      arriving_.reason = it != state_.pending.end() ? it->second : std::string("unregistered");
    } else if (arriving_.status != FrameStatus::kStartedModel) {
      // Registered on arrival, or deferred at first and registered by a later step.
      arriving_.status = FrameStatus::kRegistered;
      arriving_.reason.clear();
    }
  }
}

std::vector<FrameStateChange> StreamingReconstructor::FrameStateChanges() {
  const auto snapshot = LatestSnapshot();
  std::set<image_t> shown;
  for (const auto& camera : snapshot->cameras) shown.insert(camera.image_id);
  const std::set<model_t> checked = CheckedModels();
  std::vector<FrameStateChange> changes;
  for (const auto& [id, image] : reconstruction_.Images()) {
    FrameStateChange state{id, image.name, shown.count(id) > 0, ""};
    if (!state.registered) {
      const auto it = state_.pending.find(id);
      if (it != state_.pending.end()) {
        state.reason = it->second;
      } else if (image.registered && !checked.count(mapper_.ModelOf(id))) {
        state.reason = std::string("not shown: ") + kUncheckedModel;
      } else {
        state.reason = "in a separate model";
      }
    }
    const auto last = reported_.find(id);
    if (last != reported_.end() && last->second == state) continue;
    reported_[id] = state;
    changes.push_back(std::move(state));
  }
  return changes;
}

}  // namespace piazza
