// Checkpoints of the streaming reconstructor (see StreamingReconstructor::SaveCheckpoint).
//
// features/<image id>.bin: "PZFEAT02", image id, keypoint count, descriptor length, descriptor
//   type (uint8: 0 SIFT, 1 ORB), then per keypoint x, y (double), r, g, b (uint8), then the
//   descriptors: SIFT as 16-bit floats, ORB as their bytes. "PZFEAT01" files (written before
//   ORB) have no type byte and hold SIFT; they are still read.
// state.bin: "PZSTATE1", then devices, cameras, images (without keypoints), points with
//   tracks, verified pairs with their matches and rotations, the mapper's models, and the
//   pipeline's bookkeeping (pending frames and why, pairs tried, counters, stage times).

#include <opencv2/core.hpp>

#include <cstring>
#include <initializer_list>

#include <spdlog/spdlog.h>

#include "core/sfm/streaming_reconstructor.h"
#include "core/util/binary_io.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

constexpr char kFeaturesMagic[8] = {'P', 'Z', 'F', 'E', 'A', 'T', '0', '2'};
constexpr char kFeaturesMagicV1[8] = {'P', 'Z', 'F', 'E', 'A', 'T', '0', '1'};
constexpr char kStateMagic[8] = {'P', 'Z', 'S', 'T', 'A', 'T', 'E', '1'};

void WriteMagic(BinaryWriter* writer, const char (&magic)[8]) { writer->WriteBytes(magic, 8); }

// Index of the signature found among `magics`; throws if none.
size_t ExpectMagic(BinaryReader* reader, std::initializer_list<const char*> magics) {
  char found[8];
  reader->ReadBytes(found, 8, "file signature");
  size_t index = 0;
  for (const char* magic : magics) {
    if (std::memcmp(found, magic, 8) == 0) return index;
    ++index;
  }
  throw IoError(reader->path(), "not a Piazza checkpoint file (or a different version)");
}

uint8_t DescriptorTypeCode(FeatureType type) { return type == FeatureType::kOrb ? 1 : 0; }

fs::path FeaturesPath(const fs::path& dir, image_t image_id) {
  return dir / "features" / (std::to_string(image_id) + ".bin");
}

void WritePose(BinaryWriter* writer, const Rigid3d& pose) {
  for (int i = 0; i < 4; ++i) writer->Write(pose.rotation.coeffs()[i]);
  for (int i = 0; i < 3; ++i) writer->Write(pose.translation[i]);
}

Rigid3d ReadPose(BinaryReader* reader) {
  Rigid3d pose;
  for (int i = 0; i < 4; ++i) pose.rotation.coeffs()[i] = reader->Read<double>("rotation");
  for (int i = 0; i < 3; ++i) pose.translation[i] = reader->Read<double>("translation");
  if (!pose.rotation.coeffs().allFinite() || std::abs(pose.rotation.norm() - 1.0) > 1e-6) {
    throw IoError(reader->path(), "corrupt pose (not a unit quaternion)");
  }
  return pose;
}

void WriteQuaternion(BinaryWriter* writer, const Eigen::Quaterniond& q) {
  for (int i = 0; i < 4; ++i) writer->Write(q.coeffs()[i]);
}

Eigen::Quaterniond ReadQuaternion(BinaryReader* reader) {
  Eigen::Quaterniond q;
  for (int i = 0; i < 4; ++i) q.coeffs()[i] = reader->Read<double>("relative rotation");
  if (!q.coeffs().allFinite() || std::abs(q.norm() - 1.0) > 1e-6) {
    throw IoError(reader->path(), "corrupt relative rotation (not a unit quaternion)");
  }
  return q;
}

template <typename Id>
Id ReadId(BinaryReader* reader, const char* what) {
  return reader->Read<Id>(what);
}

}  // namespace

void StreamingReconstructor::SaveCheckpoint(const fs::path& dir) {
  EnsureDirectory(dir / "features");
  // Features: once per frame (they never change).
  for (const auto& [image_id, image] : reconstruction_.Images()) {
    if (features_saved_.count(image_id)) continue;
    const cv::Mat& descriptors = descriptors_.at(image_id);
    const auto& colors = colors_.at(image_id);
    BinaryWriter writer;
    WriteMagic(&writer, kFeaturesMagic);
    writer.Write<uint32_t>(image_id);
    writer.Write<uint64_t>(image.points2D.size());
    writer.Write<uint32_t>(static_cast<uint32_t>(descriptors.cols));
    writer.Write<uint8_t>(DescriptorTypeCode(options_.features.type));
    for (size_t i = 0; i < image.points2D.size(); ++i) {
      writer.Write(image.points2D[i].xy.x());
      writer.Write(image.points2D[i].xy.y());
      writer.WriteBytes(colors[i].data(), 3);
    }
    if (!descriptors.empty()) {
      cv::Mat stored;
      if (descriptors.type() == CV_8U) {
        stored = descriptors.isContinuous() ? descriptors : descriptors.clone();
      } else {
        descriptors.convertTo(stored, CV_16F);
      }
      PZ_CHECK(stored.isContinuous());
      writer.WriteBytes(stored.data, stored.total() * stored.elemSize());
    }
    WriteFileAtomic(FeaturesPath(dir, image_id), writer.buffer());
    features_saved_.insert(image_id);
  }

  BinaryWriter w;
  WriteMagic(&w, kStateMagic);
  w.Write<uint64_t>(version_);
  w.Write<uint64_t>(reconstruction_.Devices().size());
  for (const auto& [id, device] : reconstruction_.Devices()) {
    w.Write<uint32_t>(id);
    w.WriteString(device.account);
    w.WriteString(device.manufacturer);
    w.WriteString(device.model);
    w.WriteString(device.os);
  }
  w.Write<uint64_t>(reconstruction_.Cameras().size());
  for (const auto& [id, camera] : reconstruction_.Cameras()) {
    w.Write<uint32_t>(id);
    w.Write<int32_t>(static_cast<int32_t>(camera.model_id));
    w.Write<uint64_t>(camera.width);
    w.Write<uint64_t>(camera.height);
    w.Write<uint64_t>(camera.params.size());
    for (double p : camera.params) w.Write(p);
  }
  w.Write<uint64_t>(reconstruction_.Images().size());
  for (const auto& [id, image] : reconstruction_.Images()) {
    w.Write<uint32_t>(id);
    w.WriteString(image.name);
    w.Write<uint32_t>(image.camera_id);
    w.Write<uint32_t>(image.device_id);
    w.Write<uint32_t>(image.session_id);
    w.Write(image.capture_time);
    w.Write<uint8_t>(image.registered ? 1 : 0);
    w.Write<uint8_t>(camera_known_.at(id) ? 1 : 0);
    WritePose(&w, image.cam_from_world);
    const auto gravity = mapper_.gravity().find(id);
    w.Write<uint8_t>(gravity != mapper_.gravity().end() ? 1 : 0);
    if (gravity != mapper_.gravity().end()) {
      for (int i = 0; i < 3; ++i) w.Write(gravity->second[i]);
    }
  }
  w.Write<uint64_t>(reconstruction_.Points3D().size());
  for (const auto& [id, point] : reconstruction_.Points3D()) {
    w.Write<uint64_t>(id);
    for (int i = 0; i < 3; ++i) w.Write(point.xyz[i]);
    w.WriteBytes(point.color.data(), 3);
    w.Write(point.error);
    w.Write<uint64_t>(point.track.size());
    for (const TrackElement& e : point.track) {
      w.Write<uint32_t>(e.image_id);
      w.Write<uint32_t>(e.point2D_idx);
    }
  }
  const auto pairs = graph_.Pairs();
  w.Write<uint64_t>(pairs.size());
  for (const auto& [key, count] : pairs) {
    w.Write<uint32_t>(key.first);
    w.Write<uint32_t>(key.second);
    const std::vector<FeatureMatch> matches = graph_.Matches(key.first, key.second);
    w.Write<uint64_t>(matches.size());
    for (const FeatureMatch& m : matches) {
      w.Write<uint32_t>(m.idx1);
      w.Write<uint32_t>(m.idx2);
    }
    const auto rotations = graph_.RelativeRotations(key.first, key.second);
    w.Write<uint64_t>(rotations.size());
    for (const Eigen::Quaterniond& q : rotations) WriteQuaternion(&w, q);
  }
  const IncrementalMapper::State mapper = mapper_.GetState();
  w.Write<uint32_t>(mapper.next_model);
  w.Write<uint64_t>(mapper.model_of.size());
  for (const auto& [image_id, model] : mapper.model_of) {
    w.Write<uint32_t>(image_id);
    w.Write<uint32_t>(model);
  }
  w.Write<uint64_t>(mapper.initial_pairs.size());
  for (const auto& [model, pair] : mapper.initial_pairs) {
    w.Write<uint32_t>(model);
    w.Write<uint32_t>(pair.first);
    w.Write<uint32_t>(pair.second);
  }
  w.Write<uint64_t>(pending_.size());
  for (const auto& [id, reason] : pending_) {
    w.Write<uint32_t>(id);
    w.WriteString(reason);
  }
  w.Write<uint64_t>(matched_.size());
  for (const auto& [id, others] : matched_) {
    w.Write<uint32_t>(id);
    w.Write<uint64_t>(others.size());
    for (image_t other : others) w.Write<uint32_t>(other);
  }
  w.Write<uint64_t>(rematched_at_.size());
  for (const auto& [id, at] : rematched_at_) {
    w.Write<uint32_t>(id);
    w.Write<uint64_t>(at);
  }
  w.Write<uint64_t>(rematch_cursor_);
  w.Write<uint64_t>(images_at_last_global_ba_);
  w.Write(times_);
  WriteFileAtomic(dir / "state.bin", w.buffer());
  spdlog::debug("checkpoint: {} frames, {} points in {}", reconstruction_.Images().size(),
                reconstruction_.Points3D().size(), dir.string());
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
  auto result = std::make_unique<StreamingReconstructor>(options);
  StreamingReconstructor& r = *result;
  BinaryReader in(dir / "state.bin");
  ExpectMagic(&in, {kStateMagic});
  const uint64_t version = in.Read<uint64_t>("version");
  if (version == 0) throw IoError(in.path(), "corrupt snapshot version");
  const uint64_t num_devices = in.ReadCount("device count", 4);
  for (uint64_t i = 0; i < num_devices; ++i) {
    Device device;
    device.device_id = ReadId<device_t>(&in, "device id");
    device.account = in.ReadString("device account");
    device.manufacturer = in.ReadString("device manufacturer");
    device.model = in.ReadString("device model");
    device.os = in.ReadString("device os");
    r.reconstruction_.AddDevice(device);
  }
  const uint64_t num_cameras = in.ReadCount("camera count", 28);
  for (uint64_t i = 0; i < num_cameras; ++i) {
    Camera camera;
    camera.camera_id = ReadId<camera_t>(&in, "camera id");
    const int32_t model = in.Read<int32_t>("camera model");
    if (!IsValidCameraModelId(model)) throw IoError(in.path(), "unknown camera model id");
    camera.model_id = static_cast<CameraModelId>(model);
    camera.width = in.Read<uint64_t>("camera width");
    camera.height = in.Read<uint64_t>("camera height");
    camera.params.resize(in.ReadCount("camera parameters", 8));
    for (double& p : camera.params) p = in.Read<double>("camera parameter");
    if (!camera.IsValid()) throw IoError(in.path(), "invalid camera " + std::to_string(i));
    r.reconstruction_.AddCamera(camera);
  }
  const uint64_t num_images = in.ReadCount("image count", 33);
  std::vector<image_t> image_ids;
  for (uint64_t i = 0; i < num_images; ++i) {
    Image image;
    image.image_id = ReadId<image_t>(&in, "image id");
    image.name = in.ReadString("image name");
    image.camera_id = ReadId<camera_t>(&in, "image camera");
    image.device_id = ReadId<device_t>(&in, "image device");
    image.session_id = ReadId<session_t>(&in, "image session");
    image.capture_time = in.Read<double>("capture time");
    image.registered = in.Read<uint8_t>("registered flag") != 0;
    const bool known = in.Read<uint8_t>("camera known flag") != 0;
    image.cam_from_world = ReadPose(&in);
    std::optional<Eigen::Vector3d> gravity;
    if (in.Read<uint8_t>("gravity flag") != 0) {
      gravity.emplace();
      for (int k = 0; k < 3; ++k) (*gravity)[k] = in.Read<double>("gravity");
      if (!gravity->allFinite() || std::abs(gravity->norm() - 1.0) > 1e-6) {
        throw IoError(in.path(), "corrupt gravity of image " + std::to_string(i));
      }
    }
    if (!r.reconstruction_.ExistsCamera(image.camera_id) ||
        !r.reconstruction_.ExistsDevice(image.device_id) || r.names_.count(image.name) ||
        r.reconstruction_.ExistsImage(image.image_id)) {
      throw IoError(in.path(), "corrupt image record " + std::to_string(i));
    }
    // Its features.
    BinaryReader features(FeaturesPath(dir, image.image_id));
    const bool has_type = ExpectMagic(&features, {kFeaturesMagic, kFeaturesMagicV1}) == 0;
    if (features.Read<uint32_t>("image id") != image.image_id) {
      throw IoError(features.path(), "belongs to another image");
    }
    const uint64_t num_keypoints = features.ReadCount("keypoint count", 19);
    const uint32_t length = features.Read<uint32_t>("descriptor length");
    if (length > 4096) throw IoError(features.path(), "implausible descriptor length");
    const uint8_t type = has_type ? features.Read<uint8_t>("descriptor type") : 0;
    if (type > 1) throw IoError(features.path(), "unknown descriptor type");
    const bool binary = type == DescriptorTypeCode(FeatureType::kOrb);
    // The checkpoint's feature type wins over the options: new frames must match the old.
    const FeatureType stored_features = binary ? FeatureType::kOrb : FeatureType::kSift;
    if (image_ids.empty()) {
      if (stored_features != options.features.type) {
        spdlog::info("checkpoint {} holds {} features: going on with them", dir.string(),
                     FeatureTypeName(stored_features));
      }
      r.options_.features.type = stored_features;
    } else if (stored_features != r.options_.features.type) {
      throw IoError(features.path(), "the checkpoint mixes SIFT and ORB features");
    }
    const int stored_type = binary ? CV_8U : CV_16F;  // Bytes, or half floats.
    const uint64_t element_size = binary ? 1 : 2;
    std::vector<std::array<uint8_t, 3>> colors(num_keypoints);
    image.points2D.resize(num_keypoints);
    for (uint64_t k = 0; k < num_keypoints; ++k) {
      image.points2D[k].xy.x() = features.Read<double>("keypoint x");
      image.points2D[k].xy.y() = features.Read<double>("keypoint y");
      features.ReadBytes(colors[k].data(), 3, "keypoint colour");
    }
    cv::Mat descriptors;
    if (num_keypoints > 0 && length > 0) {
      if (num_keypoints * length * element_size != features.remaining()) {
        throw IoError(features.path(), "descriptor block has the wrong size");
      }
      cv::Mat stored(static_cast<int>(num_keypoints), static_cast<int>(length), stored_type);
      features.ReadBytes(stored.data, stored.total() * stored.elemSize(), "descriptors");
      if (binary) {
        descriptors = stored;
      } else {
        stored.convertTo(descriptors, CV_32F);
      }
    } else {
      descriptors = cv::Mat(0, static_cast<int>(length), binary ? CV_8U : CV_32F);
    }
    features.ExpectEnd();
    const image_t id = image.image_id;
    r.names_[image.name] = id;
    r.device_frames_[image.device_id].push_back(id);
    r.groups_.Assign(image.device_id, image.session_id, image.camera_id);
    r.camera_known_[id] = known;
    if (!known) r.mapper_.SetFocalLengthUnknown(image.camera_id);
    if (gravity) r.mapper_.SetGravity(id, *gravity);
    r.descriptors_[id] = descriptors;
    r.colors_[id] = std::move(colors);
    r.features_saved_.insert(id);
    r.graph_.AddImage(id, num_keypoints);
    r.reconstruction_.AddImage(std::move(image));
    image_ids.push_back(id);
  }
  const uint64_t num_points = in.ReadCount("point count", 56);
  for (uint64_t i = 0; i < num_points; ++i) {
    const point3D_t id = in.Read<uint64_t>("point id");
    Point3D point;
    for (int k = 0; k < 3; ++k) point.xyz[k] = in.Read<double>("point coordinate");
    in.ReadBytes(point.color.data(), 3, "point colour");
    point.error = in.Read<double>("point error");
    point.track.resize(in.ReadCount("track length", 8));
    if (point.track.size() < 2) {
      throw IoError(in.path(), "point " + std::to_string(id) + " has fewer than two observations");
    }
    for (TrackElement& e : point.track) {
      e.image_id = in.Read<uint32_t>("track image");
      e.point2D_idx = in.Read<uint32_t>("track keypoint");
      if (!r.reconstruction_.ExistsImage(e.image_id) ||
          e.point2D_idx >= r.reconstruction_.GetImage(e.image_id).points2D.size()) {
        throw IoError(in.path(), "track of point " + std::to_string(id) + " is corrupt");
      }
      r.reconstruction_.GetImage(e.image_id).points2D[e.point2D_idx].point3D_id = id;
    }
    if (r.reconstruction_.ExistsPoint3D(id)) throw IoError(in.path(), "duplicate point id");
    r.reconstruction_.InsertPoint3D(id, std::move(point));
  }
  const uint64_t num_pairs = in.ReadCount("pair count", 24);
  for (uint64_t i = 0; i < num_pairs; ++i) {
    const image_t a = in.Read<uint32_t>("pair image");
    const image_t b = in.Read<uint32_t>("pair image");
    std::vector<FeatureMatch> matches(in.ReadCount("match count", 8));
    for (FeatureMatch& m : matches) {
      m.idx1 = in.Read<uint32_t>("match");
      m.idx2 = in.Read<uint32_t>("match");
    }
    std::vector<Eigen::Quaterniond> rotations(in.ReadCount("rotation count", 32));
    for (Eigen::Quaterniond& q : rotations) q = ReadQuaternion(&in);
    if (!r.graph_.ExistsImage(a) || !r.graph_.ExistsImage(b) || a == b) {
      throw IoError(in.path(), "pair " + std::to_string(i) + " refers to unknown images");
    }
    for (const FeatureMatch& m : matches) {
      if (m.idx1 >= r.reconstruction_.GetImage(a).points2D.size() ||
          m.idx2 >= r.reconstruction_.GetImage(b).points2D.size()) {
        throw IoError(in.path(), "pair " + std::to_string(i) + " has a match out of range");
      }
    }
    r.graph_.AddPair(a, b, matches, rotations);
  }
  IncrementalMapper::State mapper;
  mapper.next_model = in.Read<uint32_t>("next model");
  const uint64_t num_model_images = in.ReadCount("model images", 8);
  for (uint64_t i = 0; i < num_model_images; ++i) {
    const image_t image_id = in.Read<uint32_t>("model image");
    mapper.model_of[image_id] = in.Read<uint32_t>("model");
  }
  const uint64_t num_initial = in.ReadCount("initial pairs", 12);
  for (uint64_t i = 0; i < num_initial; ++i) {
    const model_t model = in.Read<uint32_t>("model");
    const image_t first = in.Read<uint32_t>("initial image");
    mapper.initial_pairs[model] = {first, in.Read<uint32_t>("initial image")};
  }
  // Every registered image in exactly one model, every model with two images or more, the
  // initial pairs within their models.
  std::map<model_t, size_t> model_sizes;
  for (const auto& [image_id, model] : mapper.model_of) {
    if (!r.reconstruction_.ExistsImage(image_id) ||
        !r.reconstruction_.GetImage(image_id).registered || model == kNoModel ||
        model >= mapper.next_model) {
      throw IoError(in.path(), "model membership is corrupt");
    }
    ++model_sizes[model];
  }
  for (const auto& [image_id, image] : r.reconstruction_.Images()) {
    if (image.registered && !mapper.model_of.count(image_id)) {
      throw IoError(in.path(), "registered image " + std::to_string(image_id) + " has no model");
    }
  }
  for (const auto& [model, size] : model_sizes) {
    if (size < 2) throw IoError(in.path(), "a model has fewer than two images");
  }
  for (const auto& [model, pair] : mapper.initial_pairs) {
    for (const image_t id : {pair.first, pair.second}) {
      const auto it = mapper.model_of.find(id);
      if (it != mapper.model_of.end() && it->second != model) {
        throw IoError(in.path(), "initial pair of model " + std::to_string(model) + " is corrupt");
      }
    }
  }
  r.mapper_.SetState(std::move(mapper));
  const uint64_t num_pending = in.ReadCount("pending frames", 5);
  for (uint64_t i = 0; i < num_pending; ++i) {
    const image_t id = in.Read<uint32_t>("pending frame");
    if (!r.reconstruction_.ExistsImage(id) || r.reconstruction_.GetImage(id).registered) {
      throw IoError(in.path(), "pending frame " + std::to_string(id) + " is corrupt");
    }
    r.pending_[id] = in.ReadString("pending reason");
  }
  const uint64_t num_matched = in.ReadCount("matched lists", 12);
  for (uint64_t i = 0; i < num_matched; ++i) {
    const image_t id = in.Read<uint32_t>("matched image");
    const uint64_t count = in.ReadCount("matched count", 4);
    for (uint64_t k = 0; k < count; ++k) r.matched_[id].insert(in.Read<uint32_t>("matched"));
  }
  const uint64_t num_rematched = in.ReadCount("rematch marks", 12);
  for (uint64_t i = 0; i < num_rematched; ++i) {
    const image_t id = in.Read<uint32_t>("rematched image");
    r.rematched_at_[id] = in.Read<uint64_t>("rematched at");
  }
  r.rematch_cursor_ = in.Read<uint64_t>("rematch cursor");
  r.images_at_last_global_ba_ = in.Read<uint64_t>("images at last global adjustment");
  r.times_ = in.Read<StageTimes>("stage times");
  in.ExpectEnd();
  r.reconstruction_.CheckConsistency();
  // Retrieval is rebuilt in arrival order, so it trains on the same frames as before.
  for (image_t id : image_ids) r.retrieval_.Add(id, r.descriptors_.at(id));
  r.version_ = version - 1;  // PublishSnapshot numbers the restored snapshot `version` again.
  r.PublishSnapshot();
  return result;
}

}  // namespace piazza
