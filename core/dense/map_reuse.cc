#include "core/dense/map_reuse.h"

#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>

#include "core/util/file.h"

namespace piazza::dense {
namespace fs = std::filesystem;
namespace {

constexpr const char* kRecordsMagic = "piazza-dense-views";
constexpr int kRecordsVersion = 2;

nlohmann::json ToJson(const ViewGeometry& g) {
  const Eigen::Quaterniond& q = g.cam_from_world.rotation;
  const Eigen::Vector3d& t = g.cam_from_world.translation;
  return {{"rotation", {q.w(), q.x(), q.y(), q.z()}},
          {"translation", {t.x(), t.y(), t.z()}},
          {"model", g.camera.ModelName()},
          {"width", g.camera.width},
          {"height", g.camera.height},
          {"params", g.camera.params},
          {"depth", g.depth},
          {"dense_scale", g.dense_scale}};
}

ViewGeometry GeometryFromJson(const nlohmann::json& j) {
  ViewGeometry g;
  const auto q = j.at("rotation").get<std::vector<double>>();
  const auto t = j.at("translation").get<std::vector<double>>();
  if (q.size() != 4 || t.size() != 3) throw std::runtime_error("bad pose");
  g.cam_from_world.rotation = Eigen::Quaterniond(q[0], q[1], q[2], q[3]);
  g.cam_from_world.translation = Eigen::Vector3d(t[0], t[1], t[2]);
  const auto model = CameraModelFromName(j.at("model").get<std::string>());
  if (!model) throw std::runtime_error("unknown camera model");
  g.camera.model_id = *model;
  g.camera.width = j.at("width").get<size_t>();
  g.camera.height = j.at("height").get<size_t>();
  g.camera.params = j.at("params").get<std::vector<double>>();
  g.depth = j.at("depth").get<double>();
  g.dense_scale = j.at("dense_scale").get<double>();
  if (!g.camera.IsValid()) throw std::runtime_error("invalid camera");
  return g;
}

}  // namespace

ViewGeometry GeometryOf(const Reconstruction& model, const Image& image, double dense_scale) {
  ViewGeometry geometry;
  geometry.cam_from_world = image.cam_from_world;
  geometry.camera = model.GetCamera(image.camera_id);
  geometry.dense_scale = dense_scale;
  std::vector<double> depths;
  for (const Point2D& point : image.points2D) {
    if (!point.HasPoint3D() || !model.ExistsPoint3D(point.point3D_id)) continue;
    const double depth = (image.cam_from_world * model.GetPoint3D(point.point3D_id).xyz).z();
    if (depth > 0 && std::isfinite(depth)) depths.push_back(depth);
  }
  if (!depths.empty()) {
    const size_t k = depths.size() / 10;
    std::nth_element(depths.begin(), depths.begin() + static_cast<long>(k), depths.end());
    geometry.depth = depths[k];
  }
  return geometry;
}

double PixelShift(const ViewGeometry& from, const ViewGeometry& to) {
  constexpr double kInfinity = std::numeric_limits<double>::infinity();
  const Camera& a = from.camera;
  const Camera& b = to.camera;
  if (a.model_id != b.model_id || a.width != b.width || a.height != b.height) return kInfinity;
  if (!(from.depth > 0) || !std::isfinite(from.depth)) return kInfinity;
  const Rigid3d world_from_a = from.cam_from_world.Inverse();
  double shift = 0.0;
  for (const double fy : {0.1, 0.5, 0.9}) {
    for (const double fx : {0.1, 0.5, 0.9}) {
      const Eigen::Vector2d pixel(fx * static_cast<double>(a.width),
                                  fy * static_cast<double>(a.height));
      const Eigen::Vector2d uv = a.CamFromImg(pixel);
      const Eigen::Vector3d world =
          world_from_a * (Eigen::Vector3d(uv.x(), uv.y(), 1.0) * from.depth);
      const Eigen::Vector3d in_b = to.cam_from_world * world;
      if (!(in_b.z() > 1e-12)) return kInfinity;
      const Eigen::Vector2d moved = b.ImgFromCam(in_b.hnormalized());
      const double d = (moved - pixel).norm();
      if (!std::isfinite(d)) return kInfinity;
      shift = std::max(shift, d);
    }
  }
  return shift * std::max(from.dense_scale, to.dense_scale);
}

namespace {

nlohmann::json MapToJson(const MapRecord& map) {
  nlohmann::json used = nlohmann::json::array();
  for (const auto& [name, geometry] : map.used) {
    used.push_back({{"view", name}, {"geometry", ToJson(geometry)}});
  }
  return {{"token", map.token}, {"used", std::move(used)}, {"inputs", map.inputs}};
}

MapRecord MapFromJson(const nlohmann::json& j) {
  MapRecord map;
  map.token = j.at("token").get<std::string>();
  for (const nlohmann::json& entry : j.at("used")) {
    map.used.emplace_back(entry.at("view").get<std::string>(),
                          GeometryFromJson(entry.at("geometry")));
  }
  map.inputs = j.at("inputs").get<std::vector<std::string>>();
  return map;
}

}  // namespace

ViewRecords ReadViewRecords(const fs::path& path) {
  ViewRecords records;
  if (!fs::exists(path)) return records;
  try {
    const nlohmann::json j = nlohmann::json::parse(ReadFileToString(path));
    if (j.at("format").get<std::string>() != kRecordsMagic ||
        j.at("version").get<int>() != kRecordsVersion) {
      throw std::runtime_error("not a version " + std::to_string(kRecordsVersion) + " file");
    }
    records.options = j.at("options").get<std::string>();
    for (const auto& [name, view] : j.at("views").items()) {
      ViewRecord record;
      if (view.contains("seen")) record.seen = GeometryFromJson(view.at("seen"));
      record.photometric = MapFromJson(view.at("photometric"));
      record.raw = MapFromJson(view.at("raw"));
      record.filtered = MapFromJson(view.at("filtered"));
      records.views[name] = std::move(record);
    }
  } catch (const std::exception& error) {
    spdlog::warn("ignoring {} (every depth map will be recomputed): {}", path.string(),
                 error.what());
    return {};
  }
  return records;
}

void WriteViewRecords(const fs::path& path, const ViewRecords& records) {
  nlohmann::json views = nlohmann::json::object();
  for (const auto& [name, record] : records.views) {
    nlohmann::json view = {{"photometric", MapToJson(record.photometric)},
                           {"raw", MapToJson(record.raw)},
                           {"filtered", MapToJson(record.filtered)}};
    if (record.seen) view["seen"] = ToJson(*record.seen);
    views[name] = std::move(view);
  }
  const nlohmann::json j = {{"format", kRecordsMagic},
                            {"version", kRecordsVersion},
                            {"options", records.options},
                            {"views", std::move(views)}};
  WriteFileAtomic(path, j.dump(1) + "\n");
}

std::string Stamp(const std::string& text) {
  uint64_t hash = 1469598103934665603ULL;
  for (const unsigned char c : text) {
    hash ^= c;
    hash *= 1099511628211ULL;
  }
  char buffer[17];
  std::snprintf(buffer, sizeof(buffer), "%016llx", static_cast<unsigned long long>(hash));
  return buffer;
}

std::string NewToken() {
  static std::atomic<uint64_t> counter{0};
  const auto now = std::chrono::system_clock::now().time_since_epoch().count();
  return Stamp(std::to_string(now) + " " + std::to_string(::getpid()) + " " +
               std::to_string(counter++));
}

}  // namespace piazza::dense
