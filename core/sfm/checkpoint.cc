// Checkpoints of the streaming reconstructor (see StreamingReconstructor::SaveCheckpoint).
//
// Every record is described once, by a Serialize(Archive&, T&) below, and the same function
// writes and reads it (core/util/archive.h); loading then checks what it read before it
// touches the reconstructor.
//
// features/<image id>.bin: "PZFEAT02", image id, keypoint count, descriptor length, descriptor
//   type (uint8: 0 SIFT, 1 ORB), then per keypoint x, y (double), r, g, b (uint8), then the
//   descriptors: SIFT as 16-bit floats, ORB as their bytes. "PZFEAT01" files (written before
//   ORB) have no type byte and hold SIFT; they are still read.
// state.bin: "PZSTATE2", then the snapshot version, devices, cameras, images (without
//   keypoints), points with tracks, verified pairs with their matches and rotations, the
//   mapper's models, the pipeline state (PipelineState) and a background adjustment that
//   had not been taken in yet. "PZSTATE1" files (before the pipeline loop) end after the
//   pipeline's stage times and are still read.

#include <cmath>
#include <opencv2/core.hpp>

#include <chrono>
#include <cstring>
#include <future>

#include <spdlog/spdlog.h>

#include "core/sfm/scene_archive.h"
#include "core/sfm/streaming_reconstructor.h"
#include "core/util/archive.h"
#include "core/util/binary_io.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

constexpr char kFeaturesMagic[8] = {'P', 'Z', 'F', 'E', 'A', 'T', '0', '2'};
constexpr char kFeaturesMagicV1[8] = {'P', 'Z', 'F', 'E', 'A', 'T', '0', '1'};
constexpr char kStateMagic[8] = {'P', 'Z', 'S', 'T', 'A', 'T', 'E', '2'};
constexpr char kStateMagicV1[8] = {'P', 'Z', 'S', 'T', 'A', 'T', 'E', '1'};

fs::path FeaturesPath(const fs::path& dir, image_t image_id) {
  return dir / "features" / (std::to_string(image_id) + ".bin");
}

// --- records --------------------------------------------------------------------------------

// An image without its keypoints (they are in its features file), with what the pipeline
// keeps beside it.
struct ImageRecord {
  Image image;
  bool camera_known = false;
  std::optional<Eigen::Vector3d> gravity;
};

template <typename Archive>
void Serialize(Archive& ar, ImageRecord& record) {
  Image& image = record.image;
  ar.Value(image.image_id, "image id");
  ar.String(image.name, "image name");
  ar.Value(image.camera_id, "image camera");
  ar.Value(image.device_id, "image device");
  ar.Value(image.session_id, "image session");
  ar.Value(image.capture_time, "capture time");
  uint8_t registered = image.registered ? 1 : 0, known = record.camera_known ? 1 : 0;
  ar.Value(registered, "registered flag");
  ar.Value(known, "camera known flag");
  image.registered = registered != 0;
  record.camera_known = known != 0;
  Serialize(ar, image.cam_from_world);
  SerializeOptional(ar, record.gravity, "gravity flag", [](Archive& a, Eigen::Vector3d& g) {
    SerializeVector3(a, g, "gravity");
    if constexpr (Archive::kLoading) {
      if (std::abs(g.norm() - 1.0) > 1e-6) a.Fail("corrupt gravity (not a unit vector)");
    }
  });
}

template <typename Archive>
void Serialize(Archive& ar, point3D_t& id, Point3D& point) {
  ar.Value(id, "point id");
  SerializeVector3(ar, point.xyz, "point coordinate");
  for (uint8_t& c : point.color) ar.Value(c, "point colour");
  // An observation behind its camera makes the error +inf until the next filtering removes
  // the point. The loader refuses non-finite values, so such an error is saved as unknown
  // (-1) and recomputed after loading; the live model is left as it is.
  double error = std::isfinite(point.error) ? point.error : -1.0;
  ar.Value(error, "point error");
  if constexpr (Archive::kLoading) point.error = error;
  SerializeVector(ar, point.track, "track length", 8, [](Archive& a, TrackElement& e) {
    a.Value(e.image_id, "track image");
    a.Value(e.point2D_idx, "track keypoint");
  });
  if constexpr (Archive::kLoading) {
    if (point.track.size() < 2) {
      ar.Fail("point " + std::to_string(id) + " has fewer than two observations");
    }
  }
}

struct PairRecord {
  image_t first = kInvalidImageId, second = kInvalidImageId;
  std::vector<FeatureMatch> matches;
  std::vector<Eigen::Quaterniond> rotations;
};

template <typename Archive>
void Serialize(Archive& ar, PairRecord& pair) {
  ar.Value(pair.first, "pair image");
  ar.Value(pair.second, "pair image");
  SerializeVector(ar, pair.matches, "match count", 8, [](Archive& a, FeatureMatch& m) {
    a.Value(m.idx1, "match");
    a.Value(m.idx2, "match");
  });
  SerializeVector(ar, pair.rotations, "rotation count", 32, [](Archive& a, Eigen::Quaterniond& q) {
    SerializeQuaternion(a, q, "relative rotation");
  });
}

template <typename Archive>
void Serialize(Archive& ar, IncrementalMapper::State& mapper) {
  ar.Value(mapper.next_model, "next model");
  SerializeMap(ar, mapper.model_of, "model images", 8, [](Archive& a, image_t& id, model_t& m) {
    a.Value(id, "model image");
    a.Value(m, "model");
  });
  SerializeMap(ar, mapper.initial_pairs, "initial pairs", 12,
               [](Archive& a, model_t& m, std::pair<image_t, image_t>& pair) {
                 a.Value(m, "model");
                 a.Value(pair.first, "initial image");
                 a.Value(pair.second, "initial image");
               });
}

// `version` 1: the fields up to the stage times (checkpoints from before the pipeline loop).
template <typename Archive>
void Serialize(Archive& ar, PipelineState& state, int version) {
  SerializeMap(ar, state.pending, "pending frames", 5, [](Archive& a, image_t& id, std::string& r) {
    a.Value(id, "pending frame");
    a.String(r, "pending reason");
  });
  SerializeMap(ar, state.matched, "matched lists", 12,
               [](Archive& a, image_t& id, std::set<image_t>& others) {
                 a.Value(id, "matched image");
                 SerializeSet(a, others, "matched count");
               });
  SerializeMap(ar, state.rematched_at, "rematch marks", 12,
               [](Archive& a, image_t& id, uint64_t& at) {
                 a.Value(id, "rematched image");
                 a.Value(at, "rematched at");
               });
  ar.Value(state.rematch_cursor, "rematch cursor");
  ar.Value(state.images_at_last_global_ba, "images at last global adjustment");
  ar.Value(state.times, "stage times");
  if (version < 2) return;
  ar.Value(state.structure_changes, "structure changes");
  ar.Value(state.final_progress, "final progress");
  uint8_t finishing = state.finishing ? 1 : 0;
  ar.Value(finishing, "finishing flag");
  state.finishing = finishing != 0;
  SerializeMap(ar, state.attempts, "attempts", 8, [](Archive& a, image_t& id, uint32_t& n) {
    a.Value(id, "attempted image");
    a.Value(n, "attempts");
  });
}

// A background adjustment that finished (or was waited for) but was not taken in yet.
struct BackgroundRecord {
  uint64_t apply_at_frames = 0, structure = 0, previous_images = 0;
  BundleAdjustmentSummary summary;
  AdjustedValues values;
};

template <typename Archive>
void Serialize(Archive& ar, BackgroundRecord& job) {
  ar.Value(job.apply_at_frames, "adjustment due");
  ar.Value(job.structure, "adjustment structure");
  ar.Value(job.previous_images, "adjustment previous images");
  uint8_t usable = job.summary.usable ? 1 : 0;
  ar.Value(usable, "adjustment usable");
  job.summary.usable = usable != 0;
  ar.Value(job.summary.seconds, "adjustment seconds");
  ar.Value(job.summary.initial_rms_px, "adjustment initial error");
  ar.Value(job.summary.final_rms_px, "adjustment final error");
  SerializeMap(ar, job.values.poses, "adjusted poses", 60, [](Archive& a, image_t& id, Rigid3d& p) {
    a.Value(id, "adjusted image");
    Serialize(a, p);
  });
  SerializeMap(ar, job.values.intrinsics, "adjusted cameras", 12,
               [](Archive& a, camera_t& id, std::vector<double>& params) {
                 a.Value(id, "adjusted camera");
                 SerializeVector(a, params, "adjusted parameters", sizeof(double),
                                 [](Archive& b, double& p) { b.Value(p, "adjusted parameter"); });
               });
  SerializeMap(ar, job.values.points, "adjusted points", 32,
               [](Archive& a, point3D_t& id, Eigen::Vector3d& xyz) {
                 a.Value(id, "adjusted point");
                 SerializeVector3(a, xyz, "adjusted coordinate");
               });
}

// A frame's features: keypoints, their colours and descriptors.
struct FeatureRecord {
  image_t image_id = kInvalidImageId;
  std::vector<Eigen::Vector2d> keypoints;
  std::vector<std::array<uint8_t, 3>> colors;
  cv::Mat descriptors;  // CV_32F (SIFT) or CV_8U (ORB) rows.
};

// One features file. Loading throws IoError for a file that is not one (signature, sizes, type).
template <typename Archive>
void Serialize(Archive& ar, FeatureRecord& record, BinaryReader* reader) {
  static const char* const kMagics[] = {kFeaturesMagic, kFeaturesMagicV1};
  const bool has_type = SerializeMagic(ar, kMagics, 2) == 0;
  ar.Value(record.image_id, "image id");
  uint64_t count = record.keypoints.size();
  ar.Count(count, "keypoint count", 19);
  uint32_t length = static_cast<uint32_t>(record.descriptors.cols);
  ar.Value(length, "descriptor length");
  // Files without the type byte ("PZFEAT01") hold SIFT.
  uint8_t type = !Archive::kLoading && record.descriptors.type() == CV_8U ? 1 : 0;
  if (has_type) ar.Value(type, "descriptor type");
  if constexpr (Archive::kLoading) {
    if (length > 4096) ar.Fail("implausible descriptor length");
    if (type > 1) ar.Fail("unknown descriptor type");
    record.keypoints.resize(count);
    record.colors.resize(count);
  }
  for (uint64_t k = 0; k < count; ++k) {
    ar.Value(record.keypoints[k].x(), "keypoint x");
    ar.Value(record.keypoints[k].y(), "keypoint y");
    for (uint8_t& c : record.colors[k]) ar.Value(c, "keypoint colour");
  }
  const bool binary = type == 1;
  const int stored_type = binary ? CV_8U : CV_16F;  // Bytes, or half floats.
  if constexpr (Archive::kLoading) {
    if (count > 0 && length > 0) {
      const uint64_t element_size = binary ? 1 : 2;
      if (count * length * element_size != reader->remaining()) {
        ar.Fail("descriptor block has the wrong size");
      }
      cv::Mat stored(static_cast<int>(count), static_cast<int>(length), stored_type);
      reader->ReadBytes(stored.data, stored.total() * stored.elemSize(), "descriptors");
      if (binary) {
        record.descriptors = stored;
      } else {
        stored.convertTo(record.descriptors, CV_32F);
      }
    } else {
      record.descriptors = cv::Mat(0, static_cast<int>(length), binary ? CV_8U : CV_32F);
    }
    reader->ExpectEnd();
  } else {
    (void)reader;
  }
}

void WriteFeatures(const fs::path& path, FeatureRecord record) {
  BinaryWriter writer;
  SaveArchive ar(&writer);
  Serialize(ar, record, nullptr);
  if (!record.descriptors.empty()) {
    cv::Mat stored;
    if (record.descriptors.type() == CV_8U) {
      stored = record.descriptors.isContinuous() ? record.descriptors : record.descriptors.clone();
    } else {
      record.descriptors.convertTo(stored, CV_16F);
    }
    PZ_CHECK(stored.isContinuous());
    writer.WriteBytes(stored.data, stored.total() * stored.elemSize());
  }
  WriteFileAtomic(path, writer.buffer());
}

// For the checkpoint's member functions, whose own Serialize hides these: argument-dependent
// lookup finds the records' descriptions here and the scene types' in scene_archive.h.
template <typename Archive, typename... T>
void SerializeItem(Archive& ar, T&... values) {
  Serialize(ar, values...);
}

}  // namespace

// Everything state.bin holds, as plain records.
struct StreamingReconstructor::CheckpointState {
  uint64_t snapshot_version = 0;
  std::vector<Device> devices;
  std::vector<Camera> cameras;
  std::vector<ImageRecord> images;
  std::map<point3D_t, Point3D> points;
  std::vector<PairRecord> pairs;
  IncrementalMapper::State mapper;
  PipelineState pipeline;
  std::optional<BackgroundRecord> background;

  template <typename Archive>
  void Serialize(Archive& ar) {
    static const char* const kMagics[] = {kStateMagic, kStateMagicV1};
    const int version = SerializeMagic(ar, kMagics, 2) == 0 ? 2 : 1;
    ar.Value(snapshot_version, "version");
    if constexpr (Archive::kLoading) {
      if (snapshot_version == 0) ar.Fail("corrupt snapshot version");
    }
    SerializeVector(ar, devices, "device count", 4,
                    [](Archive& a, Device& d) { SerializeItem(a, d); });
    SerializeVector(ar, cameras, "camera count", 28,
                    [](Archive& a, Camera& c) { SerializeItem(a, c); });
    SerializeVector(ar, images, "image count", 33,
                    [](Archive& a, ImageRecord& r) { SerializeItem(a, r); });
    SerializeMap(ar, points, "point count", 56,
                 [](Archive& a, point3D_t& id, Point3D& p) { SerializeItem(a, id, p); });
    SerializeVector(ar, pairs, "pair count", 24,
                    [](Archive& a, PairRecord& p) { SerializeItem(a, p); });
    SerializeItem(ar, mapper);
    SerializeItem(ar, pipeline, version);
    if (version >= 2) {
      SerializeOptional(ar, background, "background adjustment",
                        [](Archive& a, BackgroundRecord& b) { SerializeItem(a, b); });
    }
  }
};

void StreamingReconstructor::SaveCheckpoint(const fs::path& dir, bool wait_for_adjustment) {
  PZ_CHECK(Idle()) << "a checkpoint is taken between frames";
  if (checkpoint_dir_.empty()) checkpoint_dir_ = dir;
  PZ_CHECK(dir == checkpoint_dir_)
      << "checkpoint to " << dir.string() << ", but this run's is " << checkpoint_dir_.string();
  EnsureDirectory(dir / "features");
  // Features: once per frame (they never change).
  for (const auto& [image_id, image] : reconstruction_.Images()) {
    if (features_saved_.count(image_id)) continue;
    WriteFeatures(FeaturesPath(dir, image_id), {image_id, image.KeypointPositions(),
                                                colors_.at(image_id), Descriptors(image_id)});
    features_saved_.insert(image_id);
    descriptors_.SetFile(image_id, FeaturesPath(dir, image_id));  // May leave memory now.
  }

  CheckpointState state;
  state.snapshot_version = state_.snapshot_version;
  for (const auto& [id, device] : reconstruction_.Devices()) state.devices.push_back(device);
  for (const auto& [id, camera] : reconstruction_.Cameras()) state.cameras.push_back(camera);
  for (const auto& [id, image] : reconstruction_.Images()) {
    ImageRecord record{image, mapper_.IsFocalLengthKnown(image.camera_id), std::nullopt};
    record.image.points2D.clear();
    if (const auto it = mapper_.gravity().find(id); it != mapper_.gravity().end()) {
      record.gravity = it->second;
    }
    state.images.push_back(std::move(record));
  }
  state.points = reconstruction_.Points3D();
  for (const auto& [key, count] : graph_.Pairs()) {
    state.pairs.push_back({key.first, key.second, graph_.Matches(key.first, key.second),
                           graph_.RelativeRotations(key.first, key.second)});
  }
  state.mapper = mapper_.GetState();
  uint64_t images_at_last_global_ba = state_.images_at_last_global_ba;
  if (background_) {
    const bool finished =
        background_->summary ||
        background_->done.wait_for(std::chrono::seconds(0)) == std::future_status::ready;
    if (finished || wait_for_adjustment) {
      // Its result is saved rather than dropped, so the resumed run takes it in at the same
      // frame as an uninterrupted one.
      if (!background_->summary) {
        background_->Wait();
        state_.times.global_ba_background += background_->summary->seconds;
      }
      state.background = BackgroundRecord{background_->apply_at_frames, background_->structure,
                                          background_->previous_images, *background_->summary,
                                          background_->values};
    } else {
      // Still running and not waited for: a resumed run does not have it, so there it is due
      // again.
      images_at_last_global_ba = background_->previous_images;
    }
  }
  state.pipeline = state_;
  state.pipeline.images_at_last_global_ba = images_at_last_global_ba;
  BinaryWriter writer;
  SaveArchive ar(&writer);
  state.Serialize(ar);
  WriteFileAtomic(dir / "state.bin", writer.buffer());
  spdlog::debug("checkpoint: {} frames, {} points in {}", reconstruction_.Images().size(),
                reconstruction_.Points3D().size(), dir.string());
}

cv::Mat StreamingReconstructor::LoadCheckpointDescriptors(image_t image_id, const fs::path& file) {
  BinaryReader in(file);
  LoadArchive ar(&in);
  FeatureRecord features;
  Serialize(ar, features, &in);
  if (features.image_id != image_id) ar.Fail("belongs to another image");
  return features.descriptors;
}

std::unique_ptr<StreamingReconstructor> StreamingReconstructor::LoadCheckpoint(
    const fs::path& dir, const StreamingOptions& options) {
  try {
    return LoadCheckpointUnchecked(dir, options);
  } catch (const CheckError& error) {
    // A record that passed the reader's checks but breaks an invariant of the model.
    throw IoError(dir / "state.bin", std::string("corrupt checkpoint: ") + error.what());
  }
}

std::unique_ptr<StreamingReconstructor> StreamingReconstructor::LoadCheckpointUnchecked(
    const fs::path& dir, const StreamingOptions& options) {
  CheckpointState state;
  BinaryReader in(dir / "state.bin");
  LoadArchive ar(&in);
  state.Serialize(ar);
  in.ExpectEnd();

  auto result = std::make_unique<StreamingReconstructor>(options);
  StreamingReconstructor& r = *result;
  r.checkpoint_dir_ = dir;
  for (const Device& device : state.devices) r.reconstruction_.AddDevice(device);
  for (const Camera& camera : state.cameras) r.reconstruction_.AddCamera(camera);
  std::vector<image_t> arrival;  // Image ids in arrival order.
  int descriptor_length = 0;     // Of every image with descriptors.
  for (ImageRecord& record : state.images) {
    Image& image = record.image;
    arrival.push_back(image.image_id);
    if (!r.reconstruction_.ExistsCamera(image.camera_id) ||
        !r.reconstruction_.ExistsDevice(image.device_id) || r.names_.count(image.name) ||
        r.reconstruction_.ExistsImage(image.image_id)) {
      ar.Fail("corrupt image record " + image.name);
    }
    // Its features.
    BinaryReader features_in(FeaturesPath(dir, image.image_id));
    LoadArchive features_ar(&features_in);
    FeatureRecord features;
    Serialize(features_ar, features, &features_in);
    if (features.image_id != image.image_id) features_ar.Fail("belongs to another image");
    // The checkpoint's feature type wins over the options: new frames must match the old.
    const FeatureType stored =
        features.descriptors.type() == CV_8U ? FeatureType::kOrb : FeatureType::kSift;
    if (r.names_.empty()) {
      if (stored != options.features.type) {
        spdlog::info("checkpoint {} holds {} features: going on with them", dir.string(),
                     FeatureTypeName(stored));
      }
      r.options_.features.type = stored;
    } else if (stored != r.options_.features.type) {
      features_ar.Fail("the checkpoint mixes SIFT and ORB features");
    }
    if (!features.descriptors.empty()) {
      if (descriptor_length == 0) descriptor_length = features.descriptors.cols;
      if (features.descriptors.cols != descriptor_length) {
        features_ar.Fail("descriptor length differs from the other images'");
      }
    }
    image.points2D.resize(features.keypoints.size());
    for (size_t k = 0; k < features.keypoints.size(); ++k) {
      image.points2D[k].xy = features.keypoints[k];
    }
    const image_t id = image.image_id;
    r.names_[image.name] = id;
    r.device_frames_[image.device_id].push_back(id);
    r.groups_.Assign(image.device_id, image.session_id, image.camera_id);
    if (!record.camera_known) r.mapper_.SetFocalLengthUnknown(image.camera_id);
    if (record.gravity) r.mapper_.SetGravity(id, *record.gravity);
    r.descriptors_.Add(id, features.descriptors);  // On file once retrieval has them (below).
    r.colors_[id] = std::move(features.colors);
    r.features_saved_.insert(id);
    r.graph_.AddImage(id, image.points2D.size());
    r.reconstruction_.AddImage(std::move(image));
  }
  for (auto& [id, point] : state.points) {
    for (const TrackElement& e : point.track) {
      if (!r.reconstruction_.ExistsImage(e.image_id) ||
          e.point2D_idx >= r.reconstruction_.GetImage(e.image_id).points2D.size()) {
        ar.Fail("track of point " + std::to_string(id) + " is corrupt");
      }
      r.reconstruction_.GetImage(e.image_id).points2D[e.point2D_idx].point3D_id = id;
    }
    r.reconstruction_.InsertPoint3D(id, std::move(point));
  }
  for (const PairRecord& pair : state.pairs) {
    if (!r.graph_.ExistsImage(pair.first) || !r.graph_.ExistsImage(pair.second) ||
        pair.first == pair.second) {
      ar.Fail("a verified pair refers to unknown images");
    }
    for (const FeatureMatch& m : pair.matches) {
      if (m.idx1 >= r.reconstruction_.GetImage(pair.first).points2D.size() ||
          m.idx2 >= r.reconstruction_.GetImage(pair.second).points2D.size()) {
        ar.Fail("a verified pair has a match out of range");
      }
    }
    r.graph_.AddPair(pair.first, pair.second, pair.matches, pair.rotations);
  }
  // Every registered image in exactly one model, every model with two images or more, the
  // initial pairs within their models.
  const IncrementalMapper::State& mapper = state.mapper;
  std::map<model_t, size_t> model_sizes;
  for (const auto& [image_id, model] : mapper.model_of) {
    if (!r.reconstruction_.ExistsImage(image_id) ||
        !r.reconstruction_.GetImage(image_id).registered || model == kNoModel ||
        model >= mapper.next_model) {
      ar.Fail("model membership is corrupt");
    }
    ++model_sizes[model];
  }
  for (const auto& [image_id, image] : r.reconstruction_.Images()) {
    if (image.registered && !mapper.model_of.count(image_id)) {
      ar.Fail("registered image " + std::to_string(image_id) + " has no model");
    }
  }
  for (const auto& [model, size] : model_sizes) {
    if (size < 2) ar.Fail("a model has fewer than two images");
  }
  for (const auto& [model, pair] : mapper.initial_pairs) {
    for (const image_t id : {pair.first, pair.second}) {
      const auto it = mapper.model_of.find(id);
      if (it != mapper.model_of.end() && it->second != model) {
        ar.Fail("initial pair of model " + std::to_string(model) + " is corrupt");
      }
    }
  }
  r.mapper_.SetState(state.mapper);
  for (const auto& [id, reason] : state.pipeline.pending) {
    if (!r.reconstruction_.ExistsImage(id) || r.reconstruction_.GetImage(id).registered) {
      ar.Fail("pending frame " + std::to_string(id) + " is corrupt");
    }
  }
  r.reconstruction_.CheckConsistency();
  if (state.background) {
    auto job = std::make_unique<BackgroundAdjustment>();
    job->apply_at_frames = state.background->apply_at_frames;
    job->structure = state.background->structure;
    job->previous_images = state.background->previous_images;
    job->summary = state.background->summary;
    job->values = std::move(state.background->values);
    // The checkpoint does not keep the next point id: points deleted before it was saved
    // may have had ids above every live one, and the values still name them.
    if (!job->values.points.empty()) {
      r.reconstruction_.ReservePoint3DIds(job->values.points.rbegin()->first + 1);
    }
    r.background_ = std::move(job);
  }
  r.state_ = std::move(state.pipeline);
  // Retrieval is rebuilt in arrival order, so it trains on the same frames as before, once
  // the whole checkpoint has been checked; only then may the descriptors leave memory (else
  // most would be read back at once).
  for (const image_t id : arrival) r.retrieval_.Add(id, r.Descriptors(id));
  for (const image_t id : arrival) r.descriptors_.SetFile(id, FeaturesPath(dir, id));
  // PublishSnapshot numbers the restored snapshot with the saved version again.
  r.state_.snapshot_version = state.snapshot_version - 1;
  r.PublishSnapshot();
  return result;
}

}  // namespace piazza
