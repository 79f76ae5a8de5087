#include "core/sfm/streaming_reconstructor.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>

#include "core/util/check.h"
#include "core/util/thread_pool.h"
#include "core/util/timer.h"

namespace piazza {

bool StreamingOptions::Check() const {
  return features.Check() && matching.Check() && two_view.Check() && retrieval.Check() &&
         mapper.Check() && bundle_adjustment.Check() && default_focal_factor > 0 &&
         num_retrieved_images >= 1 && num_sequential_images >= 0 && global_ba_growth > 1.0 &&
         global_ba_min_images >= 2 && max_rematched_per_frame >= 0 &&
         rematch_after_new_images >= 1 && local_ba_max_iterations >= 1 &&
         global_ba_max_iterations >= 1 && global_ba_function_tolerance >= 0 &&
         background_ba_apply_after > 0 && background_ba_threads >= 1;
}

StreamingReconstructor::StreamingReconstructor(const StreamingOptions& options)
    : options_(options),
      mapper_(&reconstruction_, &graph_),
      retrieval_(options.retrieval),
      groups_(options.calibration) {
  PZ_CHECK(options_.Check()) << "invalid streaming reconstruction options";
  PublishSnapshot();
}

StreamingReconstructor::~StreamingReconstructor() {
  if (background_) {
    background_->stop = true;
    background_->done.wait();
  }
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

FrameResult StreamingReconstructor::AddFrame(const FrameInput& frame, const Progress& progress) {
  PZ_CHECK(!frame.image.empty()) << "frame " << frame.name << " has no pixels";
  PZ_CHECK(!frame.gravity || frame.gravity->allFinite())
      << "frame " << frame.name << " has a non-finite gravity";
  PZ_CHECK(names_.count(frame.name) == 0) << "frame " << frame.name << " was already added";
  arrival_.Restart();
  arriving_seconds_to_snapshot_ = 0.0;
  FrameResult result;
  progress.ThrowIfCancelled();

  // Features.
  Timer timer;
  const FeatureSet features = ExtractFeatures(frame.image, options_.features);
  times_.extraction += timer.ElapsedSeconds();
  result.num_features = features.size();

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
  result.image_id = image_id;
  arriving_ = image_id;
  reconstruction_.AddImage(std::move(image));
  graph_.AddImage(image_id, features.size());
  names_[frame.name] = image_id;
  descriptors_[image_id] = features.descriptors;
  colors_[image_id] = std::move(colors);
  camera_known_[image_id] = frame.camera.has_value() || frame.focal_px.has_value();
  if (frame.gravity && frame.gravity->norm() > 0) {
    mapper_.SetGravity(image_id, frame.gravity->normalized());
  }

  // Candidates: the most similar images of the job, whatever device took them, plus the
  // same device's latest frames. Small jobs match everything.
  timer.Restart();
  std::set<image_t> candidates;
  if (static_cast<int>(retrieval_.size()) <
      std::max(options_.retrieval.min_training_images, options_.num_retrieved_images)) {
    for (const auto& [other, descriptors] : descriptors_) {
      if (other != image_id) candidates.insert(other);
    }
  } else {
    for (const auto& [other, score] :
         retrieval_.Query(features.descriptors, options_.num_retrieved_images)) {
      candidates.insert(other);
    }
  }
  std::vector<image_t>& own = device_frames_[device_id];
  for (size_t i = own.size() > static_cast<size_t>(options_.num_sequential_images)
                      ? own.size() - options_.num_sequential_images
                      : 0;
       i < own.size(); ++i) {
    candidates.insert(own[i]);
  }
  own.push_back(image_id);
  retrieval_.Add(image_id, features.descriptors);
  times_.retrieval += timer.ElapsedSeconds();
  progress.ThrowIfCancelled();

  MatchAgainst(image_id, std::vector<image_t>(candidates.begin(), candidates.end()));
  result.num_verified_pairs = graph_.Neighbours(image_id).size();
  progress.ThrowIfCancelled();

  // Register into a model, or start one (with frames that could not join any), or defer.
  pending_[image_id] = "no model yet";
  if (HasModel() && TryRegister(image_id)) {
    result.registered = true;
    result.status = "registered";
    RetryPending();
  } else if (mapper_.NumVisibleCorrespondences(image_id) <
                 static_cast<size_t>(options_.mapper.abs_pose_min_num_inliers) &&
             TryInitialise(PendingNeighbourhood(image_id))) {
    result.registered = reconstruction_.GetImage(image_id).registered;
    result.status = result.registered ? "started a model" : "deferred: " + pending_[image_id];
  } else {
    result.status = "deferred: " + pending_[image_id];
  }
  if (RematchPending()) RetryPending();
  if (background_ && names_.size() >= background_->apply_at_frames) {
    CollectBackgroundAdjustment(false);
  }
  PublishSnapshot();
  arriving_ = kInvalidImageId;
  result.seconds = arrival_.ElapsedSeconds();
  result.seconds_to_snapshot = arriving_seconds_to_snapshot_;
  if (result.seconds_to_snapshot == 0.0 && InLargestModel(image_id)) {
    result.seconds_to_snapshot = result.seconds;
  }
  return result;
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
  ThreadPool::Shared().ParallelFor(0, candidates.size(), [&](size_t i) {
    const image_t other_id = candidates[i];
    Timer timer;
    results[i].matches =
        MatchFeatures(descriptors_.at(image_id), descriptors_.at(other_id), options_.matching);
    results[i].match_seconds = timer.ElapsedSeconds();
    if (static_cast<int>(results[i].matches.size()) < options_.two_view.min_num_inliers) return;
    timer.Restart();
    const Image& other = reconstruction_.GetImage(other_id);
    const bool calibrated = camera_known_.at(image_id) && camera_known_.at(other_id);
    results[i].geometry = EstimateTwoViewGeometry(
        reconstruction_.GetCamera(image.camera_id), keypoints,
        reconstruction_.GetCamera(other.camera_id), other.KeypointPositions(), results[i].matches,
        calibrated, options_.two_view);
    results[i].verify_seconds = timer.ElapsedSeconds();
  });
  size_t verified = 0;
  for (size_t i = 0; i < candidates.size(); ++i) {
    // Summed over pairs: CPU time of the stage, not wall time.
    times_.matching += results[i].match_seconds;
    times_.verification += results[i].verify_seconds;
    matched_[image_id].insert(candidates[i]);
    matched_[candidates[i]].insert(image_id);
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
  rematched_at_[image_id] = mapper_.NumRegisteredImages();
  const std::set<image_t>& tried = matched_[image_id];
  std::vector<image_t> exclude(tried.begin(), tried.end());
  exclude.push_back(image_id);
  std::vector<image_t> candidates;
  for (const auto& [other, score] :
       retrieval_.Query(descriptors_.at(image_id), options_.num_retrieved_images, exclude)) {
    if (reconstruction_.GetImage(other).registered) candidates.push_back(other);
  }
  return !candidates.empty() && MatchAgainst(image_id, candidates) > 0;
}

std::set<image_t> StreamingReconstructor::Unplaced() const {
  // Pending frames, and frames of models other than the largest (not merged yet).
  std::set<image_t> unplaced;
  for (const auto& [id, reason] : pending_) unplaced.insert(id);
  const std::vector<model_t> models = ModelsBySize();
  for (size_t rank = 1; rank < models.size(); ++rank) {
    for (const auto& [id, image] : reconstruction_.Images()) {
      if (mapper_.ModelOf(id) == models[rank]) unplaced.insert(id);
    }
  }
  return unplaced;
}

bool StreamingReconstructor::RematchPending() {
  if (!HasModel()) return false;
  const size_t registered = mapper_.NumRegisteredImages();
  std::vector<image_t> due;
  for (image_t id : Unplaced()) {
    const auto it = rematched_at_.find(id);
    const size_t last = it == rematched_at_.end() ? 0 : it->second;
    if (registered >= last + static_cast<size_t>(options_.rematch_after_new_images)) {
      due.push_back(id);
    }
  }
  bool gained = false;
  const size_t count = std::min<size_t>(options_.max_rematched_per_frame, due.size());
  for (size_t n = 0; n < count; ++n) {
    const image_t id = due[(rematch_cursor_ + n) % due.size()];
    // New pairs can let a pending frame register, or a secondary model merge.
    if (RematchImage(id)) gained |= pending_.count(id) > 0 || TryMerge(id);
  }
  rematch_cursor_ += count;
  return gained;
}

bool StreamingReconstructor::TryRegister(image_t image_id) {
  Timer timer;
  const RegistrationResult registration =
      mapper_.RegisterImage(image_id, options_.mapper, options_.bundle_adjustment);
  times_.registration += timer.ElapsedSeconds();
  if (!registration.success) {
    spdlog::debug("deferred {}: {}", reconstruction_.GetImage(image_id).name, registration.reason);
    pending_[image_id] = registration.reason;
    return false;
  }
  pending_.erase(image_id);
  AfterRegistration(image_id);
  // The checks after the local adjustment may have unregistered it again.
  if (!reconstruction_.GetImage(image_id).registered) return false;
  TryMerge(image_id);
  return true;
}

void StreamingReconstructor::AfterRegistration(image_t image_id) {
  Timer timer;
  mapper_.TriangulateImage(image_id, options_.mapper);
  times_.triangulation += timer.ElapsedSeconds();
  // The arriving frame is shown at once with its pose from registration; the local
  // adjustment below refines it and the next snapshot shows that.
  if (image_id == arriving_ && arriving_seconds_to_snapshot_ == 0.0 && InLargestModel(image_id)) {
    PublishSnapshot();
    arriving_seconds_to_snapshot_ = arrival_.ElapsedSeconds();
  }
  timer.Restart();
  BundleAdjustmentOptions local_options = options_.bundle_adjustment;
  local_options.max_num_iterations = options_.local_ba_max_iterations;
  const BundleAdjustmentSummary local =
      mapper_.AdjustLocalBundle(image_id, options_.mapper, local_options);
  times_.local_ba += timer.ElapsedSeconds();
  spdlog::debug("local BA of {}: {} residuals, {} iterations, {:.3f} -> {:.3f} px, {:.3f} s",
                reconstruction_.GetImage(image_id).name, local.num_residual_blocks,
                local.num_iterations, local.initial_rms_px, local.final_rms_px, local.seconds);
  timer.Restart();
  std::set<point3D_t> local_points;
  for (const Point2D& p : reconstruction_.GetImage(image_id).points2D) {
    if (p.HasPoint3D()) local_points.insert(p.point3D_id);
  }
  mapper_.FilterPoints(options_.mapper, local_points);
  times_.filtering += timer.ElapsedSeconds();
  // The new image may reveal that a neighbour registered earlier through wrong matches.
  std::set<image_t> neighbourhood{image_id};
  for (const auto& [other, count] : graph_.Neighbours(image_id)) neighbourhood.insert(other);
  DropInconsistentImages(neighbourhood);
  MaybeGlobalAdjust(false);
}

size_t StreamingReconstructor::DropInconsistentImages(const std::set<image_t>& among) {
  size_t dropped = 0;
  for (;;) {
    const auto inconsistent = mapper_.FindInconsistentImages(options_.mapper, among);
    if (inconsistent.empty()) break;
    const auto worst =
        std::max_element(inconsistent.begin(), inconsistent.end(),
                         [](const auto& a, const auto& b) { return a.second < b.second; });
    const std::string reason = "unregistered: pose disagreed with its neighbours by " +
                               std::to_string(worst->second) + " deg";
    spdlog::debug("{} {}", reconstruction_.GetImage(worst->first).name, reason);
    ++structure_changes_;
    for (const image_t id : mapper_.DeregisterImage(worst->first)) {
      pending_[id] = id == worst->first ? reason : "unregistered: its model lost its other images";
      ++dropped;
    }
  }
  return dropped;
}

std::set<image_t> StreamingReconstructor::PendingNeighbourhood(image_t image_id) const {
  std::set<image_t> candidates{image_id};
  for (const auto& [other, count] : graph_.Neighbours(image_id)) {
    if (pending_.count(other)) candidates.insert(other);
  }
  return candidates;
}

bool StreamingReconstructor::TryInitialise(const std::set<image_t>& candidates) {
  if (candidates.size() < 2) return false;
  Timer timer;
  const auto pair = mapper_.FindInitialPair(options_.mapper, options_.two_view, candidates);
  if (!pair ||
      !mapper_.InitializeFromPair(pair->first, pair->second, options_.mapper, options_.two_view)) {
    times_.registration += timer.ElapsedSeconds();
    return false;
  }
  times_.registration += timer.ElapsedSeconds();
  spdlog::debug("model {} started from {} and {}", mapper_.ModelOf(pair->first),
                reconstruction_.GetImage(pair->first).name,
                reconstruction_.GetImage(pair->second).name);
  pending_.erase(pair->first);
  pending_.erase(pair->second);
  // Adjust the new pair alone (the local set is the whole new model).
  timer.Restart();
  mapper_.AdjustLocalBundle(pair->second, options_.mapper, options_.bundle_adjustment);
  times_.local_ba += timer.ElapsedSeconds();
  std::set<point3D_t> points;
  for (const Point2D& p : reconstruction_.GetImage(pair->second).points2D) {
    if (p.HasPoint3D()) points.insert(p.point3D_id);
  }
  mapper_.FilterPoints(options_.mapper, points);
  if (images_at_last_global_ba_ == 0) images_at_last_global_ba_ = 2;
  RetryPending();
  return true;
}

bool StreamingReconstructor::TryMerge(image_t image_id) {
  const model_t own = mapper_.ModelOf(image_id);
  if (own == kNoModel) return false;
  const std::map<model_t, size_t> links = mapper_.LinksToOtherModels(image_id);
  const auto best = std::max_element(
      links.begin(), links.end(), [](const auto& a, const auto& b) { return a.second < b.second; });
  if (best != links.end()) {
    spdlog::trace("{} (model {}) links {} points of model {}",
                  reconstruction_.GetImage(image_id).name, own, best->second, best->first);
  }
  if (best == links.end() ||
      static_cast<int>(best->second) < options_.mapper.merge_min_num_points) {
    return false;
  }
  return MergePair(own, best->first);
}

bool StreamingReconstructor::MergePair(model_t a, model_t b) {
  // The smaller model moves into the larger's frame.
  std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  const model_t into = sizes[a] >= sizes[b] ? a : b;
  const model_t from = into == a ? b : a;
  Timer timer;
  const bool merged = mapper_.MergeModels(into, from, options_.mapper);
  times_.registration += timer.ElapsedSeconds();
  if (!merged) return false;
  ++structure_changes_;
  spdlog::debug("merged model {} ({} images) into model {} ({} images)", from, sizes[from], into,
                sizes[into]);
  MaybeGlobalAdjust(true);
  RetryPending();
  return true;
}

void StreamingReconstructor::RetryPending() {
  // A frame registered here may unregister a neighbour (pose checks) which may then register
  // and unregister it in turn: each frame registers at most a few times per call.
  constexpr int kMaxRegistrationsPerFrame = 3;
  std::map<image_t, int> registrations;
  bool progress = true;
  while (progress && !pending_.empty()) {
    progress = false;
    std::vector<std::pair<size_t, image_t>> ranked;
    for (const auto& [id, reason] : pending_) {
      if (registrations[id] >= kMaxRegistrationsPerFrame) continue;
      const size_t visible = mapper_.NumVisibleCorrespondences(id);
      if (static_cast<int>(visible) >= options_.mapper.abs_pose_min_num_inliers) {
        ranked.emplace_back(visible, id);
      }
    }
    std::sort(ranked.rbegin(), ranked.rend());
    for (const auto& [visible, id] : ranked) {
      ++registrations[id];  // Attempts count too: a failed one is not retried in this pass.
      if (TryRegister(id)) {
        progress = true;
        break;  // The model changed: re-rank the rest.
      }
    }
  }
}

void StreamingReconstructor::MaybeGlobalAdjust(bool force) {
  const size_t registered = mapper_.NumRegisteredImages();
  if (!force && (static_cast<int>(registered) < options_.global_ba_min_images ||
                 static_cast<double>(registered) <
                     options_.global_ba_growth * static_cast<double>(images_at_last_global_ba_))) {
    return;
  }
  if (options_.background_global_ba && !finishing_) {
    // After a merge (forced) the running one started from models that no longer exist.
    if (force) CollectBackgroundAdjustment(/*discard=*/true);
    if (!background_) StartBackgroundAdjustment();
    return;
  }
  CollectBackgroundAdjustment(/*discard=*/true);  // This one supersedes it.
  Timer timer;
  BundleAdjustmentOptions growing = options_.bundle_adjustment;
  growing.max_num_iterations = options_.global_ba_max_iterations;
  growing.function_tolerance = options_.global_ba_function_tolerance;
  mapper_.AdjustGlobalBundle(growing);
  times_.global_ba += timer.ElapsedSeconds();
  images_at_last_global_ba_ = registered;
  AfterGlobalAdjustment();
}

void StreamingReconstructor::AfterGlobalAdjustment() {
  const size_t dropped = DropInconsistentImages();
  Timer timer;
  mapper_.FilterPoints(options_.mapper);
  times_.filtering += timer.ElapsedSeconds();
  // Retriangulate: keypoints that failed earlier checks may pass with refined poses.
  timer.Restart();
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (image.registered) mapper_.TriangulateImage(id, options_.mapper);
  }
  times_.triangulation += timer.ElapsedSeconds();
  if (dropped > 0) RetryPending();
}

void StreamingReconstructor::StartBackgroundAdjustment() {
  const size_t registered = mapper_.NumRegisteredImages();
  auto job = std::make_unique<BackgroundAdjustment>();
  job->model = reconstruction_;
  job->config = mapper_.GlobalBundleConfig();
  job->structure = structure_changes_;
  job->previous_images = images_at_last_global_ba_;
  job->apply_at_frames =
      names_.size() +
      std::max<size_t>(2, static_cast<size_t>(std::ceil(options_.background_ba_apply_after *
                                                        static_cast<double>(registered))));
  images_at_last_global_ba_ = registered;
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

void StreamingReconstructor::CollectBackgroundAdjustment(bool discard) {
  if (!background_) return;
  const std::unique_ptr<BackgroundAdjustment> job = std::move(background_);
  if (discard) job->stop = true;
  Timer timer;
  const BundleAdjustmentSummary summary = job->done.get();
  times_.global_ba += timer.ElapsedSeconds();  // What the frame path waited.
  times_.global_ba_background += summary.seconds;
  if (discard || !summary.usable || job->structure != structure_changes_) {
    spdlog::debug("background global adjustment dropped: {}",
                  discard           ? "superseded"
                  : !summary.usable ? summary.message
                                    : "models merged or lost images meanwhile");
    if (!discard) images_at_last_global_ba_ = job->previous_images;  // Due again.
    return;
  }
  timer.Restart();
  const Reconstruction& adjusted = job->model;
  // Each adjusted image moves its surroundings by new-world-from-old-world.
  std::map<image_t, Rigid3d> correction;
  for (const auto& [id, image] : adjusted.Images()) {
    if (!image.registered) continue;
    Image& live = reconstruction_.GetImage(id);
    if (!live.registered) continue;
    correction[id] = image.cam_from_world.Inverse() * live.cam_from_world;
    live.cam_from_world = image.cam_from_world;
  }
  // Images registered meanwhile keep their pose relative to their best-connected adjusted
  // neighbour of the same model (none: a model started meanwhile, left as it is).
  std::map<image_t, Rigid3d> added;
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (!image.registered || correction.count(id)) continue;
    const model_t model = mapper_.ModelOf(id);
    image_t best = kInvalidImageId;
    size_t best_count = 0;
    for (const auto& [other, count] : graph_.Neighbours(id)) {
      if (count > best_count && correction.count(other) && mapper_.ModelOf(other) == model) {
        best = other;
        best_count = count;
      }
    }
    if (best == kInvalidImageId) continue;
    added[id] = correction.at(best);
    Rigid3d& pose = reconstruction_.GetImage(id).cam_from_world;
    pose = pose * correction.at(best).Inverse();
  }
  correction.merge(added);
  for (const auto& [id, camera] : adjusted.Cameras()) {
    reconstruction_.GetCamera(id).params = camera.params;
  }
  // Points: the adjusted position, or (new ones) moved with their first corrected observer.
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    Point3D& live = reconstruction_.GetPoint3D(id);
    if (adjusted.ExistsPoint3D(id)) {
      live.xyz = adjusted.GetPoint3D(id).xyz;
      continue;
    }
    for (const TrackElement& e : point.track) {
      if (const auto it = correction.find(e.image_id); it != correction.end()) {
        live.xyz = it->second * live.xyz;
        break;
      }
    }
  }
  reconstruction_.UpdatePointErrors();
  times_.global_ba += timer.ElapsedSeconds();
  ++times_.background_adjustments_applied;
  spdlog::debug("background global adjustment taken in: {} images, {:.3f} -> {:.3f} px, {:.2f} s",
                job->config.images().size(), summary.initial_rms_px, summary.final_rms_px,
                summary.seconds);
  AfterGlobalAdjustment();
}

void StreamingReconstructor::Finish(const Progress& progress) {
  progress.BeginStage("final adjustment", 3);
  CollectBackgroundAdjustment(false);
  // From here on every adjustment runs in place (also when cancelled half-way).
  finishing_ = true;
  const struct Reset {
    bool& flag;
    ~Reset() { flag = false; }
  } reset{finishing_};
  // Models that could not be merged with the largest give their frames back: one by one they
  // may join it (registering needs fewer shared points than merging); the rest form models
  // again below.
  const std::vector<model_t> models = ModelsBySize();
  for (size_t rank = 1; rank < models.size(); ++rank) {
    std::vector<image_t> members;
    for (const auto& [id, image] : reconstruction_.Images()) {
      if (mapper_.ModelOf(id) == models[rank]) members.push_back(id);
    }
    for (const image_t member : members) {
      if (mapper_.ModelOf(member) == kNoModel) continue;  // Went with the model's last image.
      ++structure_changes_;
      for (const image_t id : mapper_.DeregisterImage(member)) {
        pending_[id] = "in a model that did not merge";
      }
    }
  }
  RetryPending();
  // Last chance for deferred frames: re-match each against the images it has not seen,
  // while that keeps registering frames; frames that still fit no model start new ones.
  constexpr int kMaxRounds = 10;  // Each round must place a frame; bounded all the same.
  for (int round = 0, gained = 1; gained && round < kMaxRounds; ++round) {
    progress.ThrowIfCancelled();
    gained = 0;
    for (const image_t id : Unplaced()) {
      if (!HasModel() || !RematchImage(id)) continue;
      if (pending_.count(id)) {
        RetryPending();
        gained |= !pending_.count(id);
      } else {
        gained |= TryMerge(id);
      }
    }
    std::set<image_t> unplaced;
    for (const auto& [id, reason] : pending_) unplaced.insert(id);
    gained |= TryInitialise(unplaced);
  }
  // Models that overlap but were not merged on the way (the largest pairs first).
  for (bool merged = true; merged;) {
    progress.ThrowIfCancelled();
    merged = false;
    const std::vector<model_t> ranked = ModelsBySize();
    for (size_t i = 0; i < ranked.size() && !merged; ++i) {
      for (size_t j = i + 1; j < ranked.size() && !merged; ++j) {
        merged = MergePair(ranked[i], ranked[j]);
      }
    }
  }
  progress.Advance();
  if (HasModel()) {
    MaybeGlobalAdjust(true);
    progress.Advance();
    Timer timer;
    mapper_.AdjustGlobalBundle(options_.bundle_adjustment);
    times_.global_ba += timer.ElapsedSeconds();
    mapper_.FilterPoints(options_.mapper);
  }
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    reconstruction_.GetPoint3D(id).color = ColorOf(point);
  }
  progress.EndStage();
  PublishSnapshot();
}

std::array<uint8_t, 3> StreamingReconstructor::ColorOf(const Point3D& point) const {
  // Mean colour of the keypoints observing the point.
  std::array<int, 3> sum = {0, 0, 0};
  for (const TrackElement& e : point.track) {
    const auto& color = colors_.at(e.image_id).at(e.point2D_idx);
    for (int c = 0; c < 3; ++c) sum[c] += color[c];
  }
  const int n = static_cast<int>(point.track.size());
  return {static_cast<uint8_t>(sum[0] / n), static_cast<uint8_t>(sum[1] / n),
          static_cast<uint8_t>(sum[2] / n)};
}

std::vector<model_t> StreamingReconstructor::ModelsBySize() const {
  const std::map<model_t, size_t> sizes = mapper_.ModelSizes();
  std::vector<model_t> models;
  for (const auto& [model, size] : sizes) models.push_back(model);
  // Largest first; the older model (smaller id) on ties.
  std::stable_sort(models.begin(), models.end(),
                   [&](model_t a, model_t b) { return sizes.at(a) > sizes.at(b); });
  return models;
}

Reconstruction StreamingReconstructor::Model(size_t rank) const {
  const std::vector<model_t> models = ModelsBySize();
  PZ_CHECK_LT(rank, models.size()) << "there are " << models.size() << " models";
  return mapper_.ExtractModel(models[rank]);
}

std::shared_ptr<const ModelSnapshot> StreamingReconstructor::LatestSnapshot() const {
  std::lock_guard lock(snapshot_mutex_);
  return snapshot_;
}

ModelSnapshot::PointView MakePointView(const Reconstruction& model, point3D_t id,
                                       const Point3D& point) {
  ModelSnapshot::PointView view;
  view.id = id;
  view.xyz = point.xyz;
  view.color = point.color;
  view.error = static_cast<float>(point.error);
  view.track_length = static_cast<uint32_t>(point.track.size());
  for (const TrackElement& e : point.track) {
    view.devices.push_back(model.GetImage(e.image_id).device_id);
    view.images.push_back(e.image_id);
  }
  for (auto* list : {&view.devices, &view.images}) {
    std::sort(list->begin(), list->end());
    list->erase(std::unique(list->begin(), list->end()), list->end());
  }
  return view;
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

bool StreamingReconstructor::InLargestModel(image_t image_id) const {
  const model_t model = mapper_.ModelOf(image_id);
  if (model == kNoModel) return false;
  const std::vector<model_t> models = ModelsBySize();
  return model == models.front();
}

void StreamingReconstructor::PublishSnapshot() {
  const Timer timer;
  auto snapshot = std::make_shared<ModelSnapshot>();
  snapshot->version = ++version_;
  snapshot->devices = reconstruction_.Devices();
  snapshot->num_frames = reconstruction_.Images().size();
  // The largest model; the others (not merged yet) are only counted.
  const std::vector<model_t> models = ModelsBySize();
  snapshot->num_models = models.size();
  const model_t shown = models.empty() ? kNoModel : models.front();
  for (const auto& [id, image] : reconstruction_.Images()) {
    if (!image.registered || mapper_.ModelOf(id) != shown) continue;
    snapshot->cameras.push_back({id, image.name, image.device_id, image.session_id,
                                 image.cam_from_world, reconstruction_.GetCamera(image.camera_id)});
  }
  // The point views (tens of thousands, each with its sorted device and image lists) are
  // built on the shared pool.
  std::vector<std::pair<point3D_t, const Point3D*>> points;
  points.reserve(reconstruction_.Points3D().size());
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    if (mapper_.ModelOfPoint(id) == shown) points.emplace_back(id, &point);
  }
  snapshot->points.resize(points.size());
  ThreadPool::Shared().ParallelFor(0, points.size(), [&](size_t i) {
    ModelSnapshot::PointView& view = snapshot->points[i];
    view = MakePointView(reconstruction_, points[i].first, *points[i].second);
    view.color = ColorOf(*points[i].second);
  });
  {
    std::lock_guard lock(snapshot_mutex_);
    snapshot_ = std::move(snapshot);
  }
  times_.snapshot += timer.ElapsedSeconds();
  if (on_snapshot_) on_snapshot_();
}

}  // namespace piazza
