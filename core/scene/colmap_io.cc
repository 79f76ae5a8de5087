#include "core/scene/colmap_io.h"

#include <nlohmann/json.hpp>

#include <bit>
#include <charconv>
#include <cstring>
#include <sstream>
#include <string_view>

#include "core/util/binary_io.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

constexpr const char* kProvenanceFile = "provenance.json";

// ---------------------------------------------------------------------------------------
// Text helpers.

// Splits the non-comment, non-empty-after-trim lines of a COLMAP text file. For images.txt
// empty lines matter (an image without keypoints), so comments are dropped but other lines
// kept as they are.
std::vector<std::pair<size_t, std::string>> DataLines(const std::string& text, bool keep_empty) {
  std::vector<std::pair<size_t, std::string>> lines;
  std::istringstream stream(text);
  std::string line;
  size_t number = 0;
  while (std::getline(stream, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t first = line.find_first_not_of(" \t");
    if (first != std::string::npos && line[first] == '#') continue;
    if (first == std::string::npos && !keep_empty) continue;
    lines.emplace_back(number, first == std::string::npos ? std::string() : line);
  }
  return lines;
}

class Tokens {
 public:
  Tokens(const fs::path& path, size_t line_number, const std::string& line)
      : path_(path), line_number_(line_number), stream_(line) {}

  template <typename T>
  T Next(const char* what) {
    std::string token;
    if (!(stream_ >> token)) Fail(std::string("missing ") + what);
    T value{};
    const char* begin = token.data();
    const char* end = token.data() + token.size();
    std::from_chars_result result{};
    if constexpr (std::is_floating_point_v<T>) {
      result = std::from_chars(begin, end, value, std::chars_format::general);
    } else {
      result = std::from_chars(begin, end, value);
    }
    if (result.ec != std::errc() || result.ptr != end) {
      Fail(std::string("bad ") + what + " '" + token + "'");
    }
    return value;
  }
  std::string NextWord(const char* what) {
    std::string token;
    if (!(stream_ >> token)) Fail(std::string("missing ") + what);
    return token;
  }
  // The rest of the line, trimmed (image names may contain spaces).
  std::string Rest(const char* what) {
    std::string rest;
    std::getline(stream_ >> std::ws, rest);
    while (!rest.empty() && (rest.back() == ' ' || rest.back() == '\t')) rest.pop_back();
    if (rest.empty()) Fail(std::string("missing ") + what);
    return rest;
  }
  bool AtEnd() {
    stream_ >> std::ws;
    return stream_.eof();
  }
  [[noreturn]] void Fail(const std::string& message) const {
    throw IoError(path_, "line " + std::to_string(line_number_) + ": " + message);
  }

 private:
  const fs::path& path_;
  size_t line_number_;
  std::istringstream stream_;
};

// Point ids in text files: -1 stands for "none".
point3D_t ParsePoint3DId(Tokens& tokens) {
  const int64_t id = tokens.Next<int64_t>("POINT3D_ID");
  if (id == -1) return kInvalidPoint3DId;
  if (id < 0) tokens.Fail("bad POINT3D_ID " + std::to_string(id));
  return static_cast<point3D_t>(id);
}

void ReadCamerasText(const fs::path& path, Reconstruction* reconstruction) {
  for (const auto& [number, line] : DataLines(ReadFileToString(path), false)) {
    Tokens tokens(path, number, line);
    Camera camera;
    camera.camera_id = tokens.Next<camera_t>("CAMERA_ID");
    const std::string model = tokens.NextWord("MODEL");
    const std::optional<CameraModelId> model_id = CameraModelFromName(model);
    if (!model_id) tokens.Fail("unsupported camera model '" + model + "'");
    camera.model_id = *model_id;
    camera.width = tokens.Next<size_t>("WIDTH");
    camera.height = tokens.Next<size_t>("HEIGHT");
    while (!tokens.AtEnd()) camera.params.push_back(tokens.Next<double>("PARAMS"));
    if (!camera.IsValid()) {
      tokens.Fail("camera " + std::to_string(camera.camera_id) + " of model " + model + " needs " +
                  std::to_string(CameraModelNumParams(camera.model_id)) +
                  " parameters and a non-zero size");
    }
    if (reconstruction->ExistsCamera(camera.camera_id)) {
      tokens.Fail("duplicate camera id " + std::to_string(camera.camera_id));
    }
    reconstruction->AddCamera(std::move(camera));
  }
}

void ReadImagesText(const fs::path& path, Reconstruction* reconstruction) {
  const auto lines = DataLines(ReadFileToString(path), true);
  size_t i = 0;
  while (i < lines.size()) {
    if (lines[i].second.empty()) {  // Blank line between images, or trailing newline.
      ++i;
      continue;
    }
    Tokens header(path, lines[i].first, lines[i].second);
    Image image;
    image.image_id = header.Next<image_t>("IMAGE_ID");
    const double qw = header.Next<double>("QW");
    const double qx = header.Next<double>("QX");
    const double qy = header.Next<double>("QY");
    const double qz = header.Next<double>("QZ");
    image.cam_from_world.rotation = Eigen::Quaterniond(qw, qx, qy, qz);
    image.cam_from_world.translation.x() = header.Next<double>("TX");
    image.cam_from_world.translation.y() = header.Next<double>("TY");
    image.cam_from_world.translation.z() = header.Next<double>("TZ");
    image.camera_id = header.Next<camera_t>("CAMERA_ID");
    image.name = header.Rest("NAME");
    image.registered = true;
    if (i + 1 >= lines.size()) {
      header.Fail("image " + std::to_string(image.image_id) + " has no POINTS2D line");
    }
    Tokens points(path, lines[i + 1].first, lines[i + 1].second);
    while (!points.AtEnd()) {
      Point2D point;
      point.xy.x() = points.Next<double>("X");
      point.xy.y() = points.Next<double>("Y");
      point.point3D_id = ParsePoint3DId(points);
      image.points2D.push_back(point);
    }
    if (!reconstruction->ExistsCamera(image.camera_id)) {
      header.Fail("image " + std::to_string(image.image_id) + " refers to missing camera " +
                  std::to_string(image.camera_id));
    }
    if (reconstruction->ExistsImage(image.image_id)) {
      header.Fail("duplicate image id " + std::to_string(image.image_id));
    }
    reconstruction->AddImage(std::move(image));
    i += 2;
  }
}

void ReadPoints3DText(const fs::path& path, Reconstruction* reconstruction) {
  for (const auto& [number, line] : DataLines(ReadFileToString(path), false)) {
    Tokens tokens(path, number, line);
    const point3D_t id = tokens.Next<point3D_t>("POINT3D_ID");
    Point3D point;
    point.xyz.x() = tokens.Next<double>("X");
    point.xyz.y() = tokens.Next<double>("Y");
    point.xyz.z() = tokens.Next<double>("Z");
    for (int c = 0; c < 3; ++c) {
      const int value = tokens.Next<int>("colour");
      if (value < 0 || value > 255) tokens.Fail("colour out of range");
      point.color[c] = static_cast<uint8_t>(value);
    }
    point.error = tokens.Next<double>("ERROR");
    while (!tokens.AtEnd()) {
      TrackElement element;
      element.image_id = tokens.Next<image_t>("IMAGE_ID");
      element.point2D_idx = tokens.Next<point2D_t>("POINT2D_IDX");
      point.track.push_back(element);
    }
    if (reconstruction->ExistsPoint3D(id)) tokens.Fail("duplicate point id " + std::to_string(id));
    if (id == kInvalidPoint3DId) tokens.Fail("invalid point id");
    reconstruction->InsertPoint3D(id, std::move(point));
  }
}

void ReadCamerasBinary(const fs::path& path, Reconstruction* reconstruction) {
  BinaryReader reader(path);
  const uint64_t count = reader.ReadCount("number of cameras", 24);
  for (uint64_t i = 0; i < count; ++i) {
    Camera camera;
    camera.camera_id = reader.Read<uint32_t>("camera id");
    const int model = reader.Read<int32_t>("camera model");
    if (!IsValidCameraModelId(model)) {
      throw IoError(path, "camera " + std::to_string(camera.camera_id) +
                              " has unsupported model id " + std::to_string(model));
    }
    camera.model_id = static_cast<CameraModelId>(model);
    camera.width = reader.Read<uint64_t>("camera width");
    camera.height = reader.Read<uint64_t>("camera height");
    camera.params.resize(CameraModelNumParams(camera.model_id));
    for (double& param : camera.params) param = reader.Read<double>("camera parameters");
    if (!camera.IsValid() || reconstruction->ExistsCamera(camera.camera_id)) {
      throw IoError(path, "invalid or duplicate camera " + std::to_string(camera.camera_id));
    }
    reconstruction->AddCamera(std::move(camera));
  }
  reader.ExpectEnd();
}

void ReadImagesBinary(const fs::path& path, Reconstruction* reconstruction) {
  BinaryReader reader(path);
  const uint64_t count = reader.ReadCount("number of images", 64);
  for (uint64_t i = 0; i < count; ++i) {
    Image image;
    image.image_id = reader.Read<uint32_t>("image id");
    const double qw = reader.Read<double>("quaternion");
    const double qx = reader.Read<double>("quaternion");
    const double qy = reader.Read<double>("quaternion");
    const double qz = reader.Read<double>("quaternion");
    image.cam_from_world.rotation = Eigen::Quaterniond(qw, qx, qy, qz);
    for (int k = 0; k < 3; ++k) {
      image.cam_from_world.translation[k] = reader.Read<double>("translation");
    }
    image.camera_id = reader.Read<uint32_t>("image camera id");
    image.name = reader.ReadString("image name");
    image.registered = true;
    const uint64_t num_points2D = reader.ReadCount("number of 2D points", 24);
    image.points2D.resize(num_points2D);
    for (Point2D& point : image.points2D) {
      point.xy.x() = reader.Read<double>("2D point");
      point.xy.y() = reader.Read<double>("2D point");
      point.point3D_id = reader.Read<uint64_t>("2D point's 3D point id");
    }
    if (!reconstruction->ExistsCamera(image.camera_id) ||
        reconstruction->ExistsImage(image.image_id)) {
      throw IoError(path, "image " + std::to_string(image.image_id) +
                              " is a duplicate or refers to missing camera " +
                              std::to_string(image.camera_id));
    }
    reconstruction->AddImage(std::move(image));
  }
  reader.ExpectEnd();
}

void ReadPoints3DBinary(const fs::path& path, Reconstruction* reconstruction) {
  BinaryReader reader(path);
  const uint64_t count = reader.ReadCount("number of points", 43);
  for (uint64_t i = 0; i < count; ++i) {
    const point3D_t id = reader.Read<uint64_t>("point id");
    Point3D point;
    for (int k = 0; k < 3; ++k) point.xyz[k] = reader.Read<double>("point position");
    for (int k = 0; k < 3; ++k) point.color[k] = reader.Read<uint8_t>("point colour");
    point.error = reader.Read<double>("point error");
    const uint64_t track_length = reader.ReadCount("track length", 8);
    point.track.resize(track_length);
    for (TrackElement& element : point.track) {
      element.image_id = reader.Read<uint32_t>("track image id");
      element.point2D_idx = reader.Read<uint32_t>("track 2D point index");
    }
    if (id == kInvalidPoint3DId || reconstruction->ExistsPoint3D(id)) {
      throw IoError(path, "invalid or duplicate point id " + std::to_string(id));
    }
    reconstruction->InsertPoint3D(id, std::move(point));
  }
  reader.ExpectEnd();
}

// ---------------------------------------------------------------------------------------
// Writers.

std::vector<const Image*> RegisteredImages(const Reconstruction& reconstruction) {
  std::vector<const Image*> images;
  for (const auto& [id, image] : reconstruction.Images()) {
    if (image.registered) images.push_back(&image);
  }
  return images;
}

void WriteText(const Reconstruction& reconstruction, const fs::path& dir) {
  const ModelStatistics stats = reconstruction.Statistics();
  {
    std::ostringstream out;
    out.precision(17);
    out << "# Camera list with one line of data per camera:\n"
        << "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        << "# Number of cameras: " << reconstruction.Cameras().size() << "\n";
    for (const auto& [id, camera] : reconstruction.Cameras()) {
      out << id << " " << camera.ModelName() << " " << camera.width << " " << camera.height;
      for (double param : camera.params) out << " " << param;
      out << "\n";
    }
    WriteFileAtomic(dir / "cameras.txt", out.str());
  }
  {
    const std::vector<const Image*> images = RegisteredImages(reconstruction);
    std::ostringstream out;
    out.precision(17);
    out << "# Image list with two lines of data per image:\n"
        << "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        << "#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        << "# Number of images: " << images.size()
        << ", mean observations per image: " << stats.mean_observations_per_image << "\n";
    for (const Image* image : images) {
      const Eigen::Quaterniond& q = image->cam_from_world.rotation;
      const Eigen::Vector3d& t = image->cam_from_world.translation;
      out << image->image_id << " " << q.w() << " " << q.x() << " " << q.y() << " " << q.z() << " "
          << t.x() << " " << t.y() << " " << t.z() << " " << image->camera_id << " " << image->name
          << "\n";
      bool first = true;
      for (const Point2D& point : image->points2D) {
        out << (first ? "" : " ") << point.xy.x() << " " << point.xy.y() << " ";
        if (point.HasPoint3D()) {
          out << point.point3D_id;
        } else {
          out << -1;
        }
        first = false;
      }
      out << "\n";
    }
    WriteFileAtomic(dir / "images.txt", out.str());
  }
  {
    std::ostringstream out;
    out.precision(17);
    out << "# 3D point list with one line of data per point:\n"
        << "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        << "# Number of points: " << stats.num_points3D
        << ", mean track length: " << stats.mean_track_length << "\n";
    for (const auto& [id, point] : reconstruction.Points3D()) {
      out << id << " " << point.xyz.x() << " " << point.xyz.y() << " " << point.xyz.z() << " "
          << int{point.color[0]} << " " << int{point.color[1]} << " " << int{point.color[2]} << " "
          << point.error;
      for (const TrackElement& element : point.track) {
        out << " " << element.image_id << " " << element.point2D_idx;
      }
      out << "\n";
    }
    WriteFileAtomic(dir / "points3D.txt", out.str());
  }
}

void WriteBinary(const Reconstruction& reconstruction, const fs::path& dir) {
  {
    BinaryWriter out;
    out.Write<uint64_t>(reconstruction.Cameras().size());
    for (const auto& [id, camera] : reconstruction.Cameras()) {
      out.Write<uint32_t>(id);
      out.Write<int32_t>(static_cast<int32_t>(camera.model_id));
      out.Write<uint64_t>(camera.width);
      out.Write<uint64_t>(camera.height);
      for (double param : camera.params) out.Write<double>(param);
    }
    WriteFileAtomic(dir / "cameras.bin", out.buffer());
  }
  {
    const std::vector<const Image*> images = RegisteredImages(reconstruction);
    BinaryWriter out;
    out.Write<uint64_t>(images.size());
    for (const Image* image : images) {
      out.Write<uint32_t>(image->image_id);
      const Eigen::Quaterniond& q = image->cam_from_world.rotation;
      for (double value : {q.w(), q.x(), q.y(), q.z()}) out.Write<double>(value);
      for (int k = 0; k < 3; ++k) out.Write<double>(image->cam_from_world.translation[k]);
      out.Write<uint32_t>(image->camera_id);
      out.WriteString(image->name);
      out.Write<uint64_t>(image->points2D.size());
      for (const Point2D& point : image->points2D) {
        out.Write<double>(point.xy.x());
        out.Write<double>(point.xy.y());
        out.Write<uint64_t>(point.point3D_id);
      }
    }
    WriteFileAtomic(dir / "images.bin", out.buffer());
  }
  {
    BinaryWriter out;
    out.Write<uint64_t>(reconstruction.Points3D().size());
    for (const auto& [id, point] : reconstruction.Points3D()) {
      out.Write<uint64_t>(id);
      for (int k = 0; k < 3; ++k) out.Write<double>(point.xyz[k]);
      for (int k = 0; k < 3; ++k) out.Write<uint8_t>(point.color[k]);
      out.Write<double>(point.error);
      out.Write<uint64_t>(point.track.size());
      for (const TrackElement& element : point.track) {
        out.Write<uint32_t>(element.image_id);
        out.Write<uint32_t>(element.point2D_idx);
      }
    }
    WriteFileAtomic(dir / "points3D.bin", out.buffer());
  }
}

// ---------------------------------------------------------------------------------------
// Provenance sidecar.

bool HasProvenance(const Reconstruction& reconstruction) {
  if (!reconstruction.Devices().empty()) return true;
  for (const auto& [id, image] : reconstruction.Images()) {
    if (image.device_id != kInvalidDeviceId || image.session_id != kInvalidSessionId) {
      return true;
    }
  }
  return false;
}

void WriteProvenance(const Reconstruction& reconstruction, const fs::path& dir) {
  nlohmann::json json;
  json["format"] = "piazza-provenance";
  json["version"] = 1;
  json["devices"] = nlohmann::json::array();
  for (const auto& [id, device] : reconstruction.Devices()) {
    json["devices"].push_back({{"id", id},
                               {"account", device.account},
                               {"manufacturer", device.manufacturer},
                               {"model", device.model},
                               {"os", device.os}});
  }
  json["images"] = nlohmann::json::array();
  for (const auto& [id, image] : reconstruction.Images()) {
    if (!image.registered) continue;
    nlohmann::json entry = {{"id", id}, {"capture_time", image.capture_time}};
    if (image.device_id != kInvalidDeviceId) entry["device"] = image.device_id;
    if (image.session_id != kInvalidSessionId) entry["session"] = image.session_id;
    json["images"].push_back(entry);
  }
  WriteFileAtomic(dir / kProvenanceFile, json.dump(2) + "\n");
}

void ReadProvenance(const fs::path& path, Reconstruction* reconstruction) {
  try {
    const nlohmann::json json = nlohmann::json::parse(ReadFileToString(path));
    for (const auto& entry : json.at("devices")) {
      Device device;
      device.device_id = entry.at("id").get<device_t>();
      device.account = entry.value("account", "");
      device.manufacturer = entry.value("manufacturer", "");
      device.model = entry.value("model", "");
      device.os = entry.value("os", "");
      if (reconstruction->ExistsDevice(device.device_id)) {
        throw IoError(path, "duplicate device " + std::to_string(device.device_id));
      }
      reconstruction->AddDevice(std::move(device));
    }
    for (const auto& entry : json.at("images")) {
      const image_t id = entry.at("id").get<image_t>();
      if (!reconstruction->ExistsImage(id)) continue;  // Tolerate a model edited by COLMAP.
      Image& image = reconstruction->GetImage(id);
      image.capture_time = entry.value("capture_time", 0.0);
      image.device_id = entry.value("device", kInvalidDeviceId);
      image.session_id = entry.value("session", kInvalidSessionId);
    }
  } catch (const nlohmann::json::exception& error) {
    throw IoError(path, std::string("malformed provenance: ") + error.what());
  }
}

}  // namespace

std::optional<ModelFormat> DetectModelFormat(const fs::path& dir) {
  auto all_exist = [&](const char* extension) {
    for (const char* name : {"cameras", "images", "points3D"}) {
      if (!fs::is_regular_file(dir / (std::string(name) + extension))) return false;
    }
    return true;
  };
  if (all_exist(".bin")) return ModelFormat::kBinary;
  if (all_exist(".txt")) return ModelFormat::kText;
  return std::nullopt;
}

Reconstruction ReadColmapModel(const fs::path& dir) {
  const std::optional<ModelFormat> format = DetectModelFormat(dir);
  if (!format) {
    throw IoError(dir,
                  "no COLMAP model here (expected cameras, images and points3D as .bin "
                  "or .txt)");
  }
  return ReadColmapModel(dir, *format);
}

Reconstruction ReadColmapModel(const fs::path& dir, ModelFormat format) {
  Reconstruction reconstruction;
  if (format == ModelFormat::kBinary) {
    ReadCamerasBinary(dir / "cameras.bin", &reconstruction);
    ReadImagesBinary(dir / "images.bin", &reconstruction);
    ReadPoints3DBinary(dir / "points3D.bin", &reconstruction);
  } else {
    ReadCamerasText(dir / "cameras.txt", &reconstruction);
    ReadImagesText(dir / "images.txt", &reconstruction);
    ReadPoints3DText(dir / "points3D.txt", &reconstruction);
  }
  try {
    reconstruction.CheckConsistency();
  } catch (const CheckError& error) {
    throw IoError(dir, std::string("inconsistent model: ") + error.what());
  }
  if (fs::is_regular_file(dir / kProvenanceFile)) {
    ReadProvenance(dir / kProvenanceFile, &reconstruction);
  }
  return reconstruction;
}

void WriteColmapModel(const Reconstruction& reconstruction, const fs::path& dir,
                      ModelFormat format) {
  EnsureDirectory(dir);
  if (format == ModelFormat::kBinary) {
    WriteBinary(reconstruction, dir);
  } else {
    WriteText(reconstruction, dir);
  }
  if (HasProvenance(reconstruction)) WriteProvenance(reconstruction, dir);
}

}  // namespace piazza
