#include "net/model_wire.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>

namespace piazza::net {
namespace {

using nlohmann::json;

uint64_t MixId(uint64_t x) {  // splitmix64's finaliser: a well-spread hash of an id.
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

json CameraViewToJson(const ModelSnapshot::CameraView& view) {
  const Eigen::Quaterniond& q = view.cam_from_world.rotation;
  const Eigen::Vector3d& t = view.cam_from_world.translation;
  return {{"image", view.image_id},
          {"name", view.name},
          {"device", view.device_id},
          {"session", view.session_id},
          {"qvec", {q.w(), q.x(), q.y(), q.z()}},
          {"tvec", {t.x(), t.y(), t.z()}},
          {"camera", CameraToJson(view.camera)}};
}

json PointsToJson(const std::vector<const WirePoint*>& points) {
  std::vector<uint64_t> ids;
  std::vector<double> xyz;
  std::vector<int> rgb;
  std::vector<uint32_t> devices;
  ids.reserve(points.size());
  xyz.reserve(3 * points.size());
  rgb.reserve(3 * points.size());
  devices.reserve(points.size());
  for (const WirePoint* point : points) {
    ids.push_back(point->id);
    for (int k = 0; k < 3; ++k) xyz.push_back(static_cast<double>(point->xyz_milli[k]) / 1000.0);
    for (int k = 0; k < 3; ++k) rgb.push_back(point->rgb[k]);
    devices.push_back(point->devices);
  }
  return {{"id", ids}, {"xyz", xyz}, {"rgb", rgb}, {"devices", devices}};
}

json Header(const WireModel& model) {
  return {{"version", model.version},   {"changed", true},
          {"models", model.num_models}, {"frames", model.num_frames},
          {"devices", model.devices},   {"num_points", model.num_points}};
}

}  // namespace

json CameraToJson(const Camera& camera) {
  return {{"id", camera.camera_id},
          {"model", camera.ModelName()},
          {"width", camera.width},
          {"height", camera.height},
          {"params", camera.params}};
}

WireModel EncodeModel(const ModelSnapshot& snapshot, size_t max_points) {
  WireModel model;
  model.version = snapshot.version;
  model.max_points = max_points;
  model.num_models = snapshot.num_models;
  model.num_frames = snapshot.num_frames;
  model.num_points = snapshot.points.size();
  for (const auto& [id, device] : snapshot.devices) {
    model.devices[std::to_string(id)] = {{"manufacturer", device.manufacturer},
                                         {"model", device.model},
                                         {"os", device.os},
                                         {"account", device.account}};
  }
  model.cameras.reserve(snapshot.cameras.size());
  for (const auto& view : snapshot.cameras) {
    model.cameras.emplace_back(view.image_id, CameraViewToJson(view));
  }
  std::sort(model.cameras.begin(), model.cameras.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });

  std::vector<const ModelSnapshot::PointView*> kept;
  kept.reserve(snapshot.points.size());
  for (const auto& point : snapshot.points) kept.push_back(&point);
  if (max_points > 0 && kept.size() > max_points) {  // Bottom-k by the hash of the id.
    std::nth_element(kept.begin(), kept.begin() + static_cast<std::ptrdiff_t>(max_points),
                     kept.end(),
                     [](const auto* a, const auto* b) { return MixId(a->id) < MixId(b->id); });
    kept.resize(max_points);
  }
  std::sort(kept.begin(), kept.end(), [](const auto* a, const auto* b) { return a->id < b->id; });
  model.points.reserve(kept.size());
  for (const auto* view : kept) {
    WirePoint point;
    point.id = view->id;
    for (int k = 0; k < 3; ++k) point.xyz_milli[k] = std::llround(view->xyz[k] * 1000.0);
    point.rgb = view->color;
    point.devices = static_cast<uint32_t>(view->devices.size());
    model.points.push_back(point);
  }
  return model;
}

json FullModelJson(const WireModel& model) {
  json answer = Header(model);
  answer["delta"] = false;
  json cameras = json::array();
  for (const auto& [id, camera] : model.cameras) cameras.push_back(camera);
  answer["cameras"] = std::move(cameras);
  std::vector<const WirePoint*> points;
  points.reserve(model.points.size());
  for (const WirePoint& point : model.points) points.push_back(&point);
  answer["points"] = PointsToJson(points);
  return answer;
}

json ModelDeltaJson(const WireModel& base, const WireModel& model) {
  json answer = Header(model);
  answer["delta"] = true;
  answer["since"] = base.version;
  // Both lists are sorted by id: one merge pass finds what was added, changed or removed.
  json cameras = json::array();
  std::vector<image_t> removed_cameras;
  auto old_camera = base.cameras.begin();
  for (const auto& [id, camera] : model.cameras) {
    while (old_camera != base.cameras.end() && old_camera->first < id) {
      removed_cameras.push_back((old_camera++)->first);
    }
    const bool same =
        old_camera != base.cameras.end() && old_camera->first == id && old_camera->second == camera;
    if (old_camera != base.cameras.end() && old_camera->first == id) ++old_camera;
    if (!same) cameras.push_back(camera);
  }
  for (; old_camera != base.cameras.end(); ++old_camera)
    removed_cameras.push_back(old_camera->first);

  std::vector<const WirePoint*> points;
  std::vector<point3D_t> removed_points;
  auto old_point = base.points.begin();
  for (const WirePoint& point : model.points) {
    while (old_point != base.points.end() && old_point->id < point.id) {
      removed_points.push_back((old_point++)->id);
    }
    const bool same =
        old_point != base.points.end() && old_point->id == point.id && *old_point == point;
    if (old_point != base.points.end() && old_point->id == point.id) ++old_point;
    if (!same) points.push_back(&point);
  }
  for (; old_point != base.points.end(); ++old_point) removed_points.push_back(old_point->id);

  answer["cameras"] = std::move(cameras);
  answer["removed_cameras"] = removed_cameras;
  answer["points"] = PointsToJson(points);
  answer["removed_points"] = removed_points;
  return answer;
}

void ApplyModelJson(json& copy, const json& answer) {
  if (!answer.value("changed", false)) return;
  if (!answer.value("delta", false)) {
    copy = answer;
    return;
  }
  if (!copy.contains("version") || answer.at("since") != copy.at("version")) {
    throw std::invalid_argument("the delta starts at version " + answer.at("since").dump() +
                                ", the copy is at " + copy.value("version", json(0)).dump());
  }
  std::map<image_t, json> cameras;
  for (const json& camera : copy.at("cameras")) cameras[camera.at("image")] = camera;
  for (const json& id : answer.at("removed_cameras")) cameras.erase(id.get<image_t>());
  for (const json& camera : answer.at("cameras")) cameras[camera.at("image")] = camera;

  std::map<point3D_t, WirePoint> points;
  auto read = [&points](const json& block) {
    const json& ids = block.at("id");
    const json& xyz = block.at("xyz");
    const json& rgb = block.at("rgb");
    const json& devices = block.at("devices");
    for (size_t i = 0; i < ids.size(); ++i) {
      WirePoint& point = points[ids[i].get<point3D_t>()];
      point.id = ids[i].get<point3D_t>();
      for (size_t k = 0; k < 3; ++k) {
        point.xyz_milli[k] = std::llround(xyz[3 * i + k].get<double>() * 1000.0);
        point.rgb[k] = rgb[3 * i + k].get<uint8_t>();
      }
      point.devices = devices[i].get<uint32_t>();
    }
  };
  read(copy.at("points"));
  for (const json& id : answer.at("removed_points")) points.erase(id.get<point3D_t>());
  read(answer.at("points"));

  json result = answer;
  result.erase("since");
  result.erase("removed_cameras");
  result.erase("removed_points");
  result["delta"] = false;
  json camera_list = json::array();
  for (auto& [id, camera] : cameras) camera_list.push_back(std::move(camera));
  result["cameras"] = std::move(camera_list);
  std::vector<const WirePoint*> sorted;
  sorted.reserve(points.size());
  for (const auto& [id, point] : points) sorted.push_back(&point);
  result["points"] = PointsToJson(sorted);
  copy = std::move(result);
}

std::shared_ptr<const WireModel> WireModelCache::FindLocked(int64_t job_id, uint64_t version,
                                                            size_t max_points) {
  for (auto entry = entries_.begin(); entry != entries_.end(); ++entry) {
    if (entry->job_id == job_id && entry->model->version == version &&
        entry->model->max_points == max_points) {
      entries_.splice(entries_.begin(), entries_, entry);  // Now the most recently used.
      return entries_.front().model;
    }
  }
  return nullptr;
}

std::shared_ptr<const WireModel> WireModelCache::Find(int64_t job_id, uint64_t version,
                                                      size_t max_points) {
  std::lock_guard lock(mutex_);
  return FindLocked(job_id, version, max_points);
}

std::shared_ptr<const WireModel> WireModelCache::Encode(int64_t job_id,
                                                        const ModelSnapshot& snapshot,
                                                        size_t max_points) {
  if (auto cached = Find(job_id, snapshot.version, max_points)) return cached;
  // Encoded outside the lock; two polls of a new version may both encode it, and the first
  // to finish is kept.
  auto model = std::make_shared<const WireModel>(EncodeModel(snapshot, max_points));
  std::lock_guard lock(mutex_);
  if (auto cached = FindLocked(job_id, snapshot.version, max_points)) return cached;
  entries_.push_front({job_id, model});
  while (entries_.size() > capacity_) entries_.pop_back();
  return model;
}

}  // namespace piazza::net
