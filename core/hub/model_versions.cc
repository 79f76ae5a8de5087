#include "core/hub/model_versions.h"

#include <spdlog/spdlog.h>

#include <algorithm>

#include "core/hub/errors.h"
#include "core/hub/store.h"
#include "core/sfm/scene_archive.h"
#include "core/util/binary_io.h"
#include "core/util/file.h"

namespace piazza::hub {
namespace {

namespace fs = std::filesystem;

constexpr char kMagic[8] = {'P', 'Z', 'V', 'E', 'R', 'S', '0', '1'};
constexpr uint64_t kMinNewFrames = 10;
constexpr double kMinGrowth = 1.25;

template <typename Archive>
void SerializeHeader(Archive& ar, ModelVersionInfo& info) {
  const char* const magics[] = {kMagic};
  SerializeMagic(ar, magics, 1, "model version");
  ar.Value(info.version, "version");
  ar.Value(info.saved, "time saved");
  ar.Value(info.cameras, "camera count");
  ar.Value(info.points, "point count");
  ar.Value(info.models, "model count");
  ar.Value(info.frames, "frame count");
  uint8_t milestone = info.milestone ? 1 : 0;
  ar.Value(milestone, "milestone flag");
  info.milestone = milestone != 0;
}

fs::path PathOf(const fs::path& dir, uint64_t version) {
  return dir / (std::to_string(version) + ".pzver");
}

template <typename Archive>
void SerializeSnapshot(Archive& ar, ModelSnapshot& snapshot) {
  SerializeVector(ar, snapshot.cameras, "cameras", 40,
                  [](Archive& a, ModelSnapshot::CameraView& c) {
                    a.Value(c.image_id, "image id");
                    a.String(c.name, "image name");
                    a.Value(c.device_id, "device id");
                    a.Value(c.session_id, "session id");
                    Serialize(a, c.cam_from_world);
                    Serialize(a, c.camera);
                  });
  SerializeVector(ar, snapshot.points, "points", 40, [](Archive& a, ModelSnapshot::PointView& p) {
    a.Value(p.id, "point id");
    SerializeVector3(a, p.xyz, "point position");
    a.Value(p.color, "point colour");
    SerializeVector(a, p.devices, "point devices", sizeof(device_t),
                    [](Archive& b, device_t& d) { b.Value(d, "point device"); });
    SerializeVector(a, p.images, "point images", sizeof(image_t),
                    [](Archive& b, image_t& i) { b.Value(i, "point image"); });
    a.Value(p.track_length, "track length");
    a.Value(p.error, "reprojection error");
  });
  SerializeMap(ar, snapshot.devices, "devices", 8, [](Archive& a, device_t& id, Device& device) {
    a.Value(id, "device key");
    Serialize(a, device);
  });
}

ModelVersionInfo InfoOf(const ModelSnapshot& snapshot) {
  ModelVersionInfo info;
  info.version = snapshot.version;
  info.saved = NowSeconds();
  info.cameras = snapshot.cameras.size();
  info.points = snapshot.points.size();
  info.models = snapshot.num_models;
  info.frames = snapshot.num_frames;
  return info;
}

}  // namespace

ModelVersions::ModelVersions(fs::path dir) : dir_(std::move(dir)), list_(ReadFolder(dir_)) {
  for (const auto& info : list_) {
    if (info.milestone) last_milestone_cameras_ = info.cameras;
  }
}

bool ModelVersions::MaybeSave(const ModelSnapshot& snapshot, bool idle) {
  std::lock_guard lock(mutex_);
  const uint64_t cameras = snapshot.cameras.size();
  const uint64_t last_version = list_.empty() ? 0 : list_.back().version;
  if (cameras < 2 || snapshot.version <= last_version) return false;
  const bool grown =
      cameras >= last_milestone_cameras_ + kMinNewFrames &&
      static_cast<double>(cameras) >= kMinGrowth * static_cast<double>(last_milestone_cameras_);
  if (!grown && !idle) return false;
  EnsureDirectory(dir_);
  ModelVersionInfo info = InfoOf(snapshot);
  info.milestone = grown;
  ModelSnapshot copy = snapshot;
  BinaryWriter writer;
  SaveArchive ar(&writer);
  SerializeHeader(ar, info);
  SerializeSnapshot(ar, copy);
  WriteFileAtomic(PathOf(dir_, snapshot.version), writer.buffer());
  if (!list_.empty() && !list_.back().milestone) {  // The previous idle model is superseded.
    std::error_code error;
    fs::remove(PathOf(dir_, list_.back().version), error);
    list_.pop_back();
  }
  list_.push_back(info);
  if (grown) last_milestone_cameras_ = cameras;
  return true;
}

std::vector<ModelVersionInfo> ModelVersions::List() const {
  std::lock_guard lock(mutex_);
  return list_;
}

void ModelVersions::DiscardAfter(uint64_t version) {
  std::lock_guard lock(mutex_);
  while (!list_.empty() && list_.back().version > version) {
    std::error_code error;
    fs::remove(PathOf(dir_, list_.back().version), error);
    spdlog::info("model version {} dropped: the job resumed from version {}", list_.back().version,
                 version);
    list_.pop_back();
  }
  last_milestone_cameras_ = 0;
  for (const auto& info : list_) {
    if (info.milestone) last_milestone_cameras_ = info.cameras;
  }
}

std::vector<ModelVersionInfo> ModelVersions::ReadFolder(const fs::path& dir) {
  std::vector<ModelVersionInfo> versions;
  std::error_code error;
  if (!fs::is_directory(dir, error)) return versions;
  for (const auto& entry : fs::directory_iterator(dir, error)) {
    if (entry.path().extension() != ".pzver") continue;
    try {
      BinaryReader reader(entry.path());
      LoadArchive ar(&reader);
      ModelVersionInfo info;
      SerializeHeader(ar, info);
      versions.push_back(info);
    } catch (const std::exception& failure) {
      spdlog::warn("skipping model version {}: {}", entry.path().string(), failure.what());
    }
  }
  std::sort(versions.begin(), versions.end(),
            [](const auto& a, const auto& b) { return a.version < b.version; });
  return versions;
}

std::shared_ptr<ModelSnapshot> ModelVersions::Load(uint64_t version) const {
  return LoadFile(dir_, version);
}

std::shared_ptr<ModelSnapshot> ModelVersions::LoadFile(const fs::path& dir, uint64_t version) {
  const fs::path path = PathOf(dir, version);
  std::error_code error;
  if (!fs::is_regular_file(path, error)) {
    throw HubError(ErrorKind::kNotFound, "version " + std::to_string(version) + " was not kept");
  }
  BinaryReader reader(path);
  LoadArchive ar(&reader);
  ModelVersionInfo info;
  SerializeHeader(ar, info);
  auto snapshot = std::make_shared<ModelSnapshot>();
  SerializeSnapshot(ar, *snapshot);
  reader.ExpectEnd();
  snapshot->version = info.version;
  snapshot->num_models = info.models;
  snapshot->num_frames = info.frames;
  return snapshot;
}

}  // namespace piazza::hub
