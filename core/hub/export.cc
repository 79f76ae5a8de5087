#include "core/hub/export.h"

#include "core/util/check.h"

#include <set>

#include "core/hub/errors.h"
#include "core/scene/colmap_io.h"
#include "core/scene/ply_io.h"

namespace piazza::hub {

ExportFormat ExportFormatFromName(const std::string& name) {
  if (name == "colmap-txt") return ExportFormat::kColmapText;
  if (name == "colmap-bin") return ExportFormat::kColmapBinary;
  if (name == "ply") return ExportFormat::kPly;
  if (name == "dense-ply") return ExportFormat::kDensePly;
  throw HubError(ErrorKind::kBadRequest,
                 "unknown export format '" + name + "' (colmap-txt, colmap-bin, ply or dense-ply)");
}

PointCloud SparseCloud(const Reconstruction& model) {
  PointCloud cloud;
  std::vector<double> track_length, error, devices;
  for (const auto& [id, point] : model.Points3D()) {
    cloud.points.push_back(point.xyz);
    cloud.colors.push_back(point.color);
    track_length.push_back(static_cast<float>(point.track.size()));
    error.push_back(static_cast<float>(point.error));
    std::set<device_t> seen_by;
    for (const TrackElement& element : point.track) {
      seen_by.insert(model.GetImage(element.image_id).device_id);
    }
    devices.push_back(static_cast<float>(seen_by.size()));
  }
  cloud.fields.push_back({"track_length", std::move(track_length)});
  cloud.fields.push_back({"reprojection_error", std::move(error)});
  cloud.fields.push_back({"num_devices", std::move(devices)});
  return cloud;
}

PointCloud SparseCloud(const ModelSnapshot& snapshot) {
  PointCloud cloud;
  std::vector<double> track_length, error, devices;
  for (const ModelSnapshot::PointView& point : snapshot.points) {
    cloud.points.push_back(point.xyz);
    cloud.colors.push_back(point.color);
    track_length.push_back(static_cast<float>(point.track_length));
    error.push_back(point.error);
    devices.push_back(static_cast<float>(point.devices.size()));
  }
  cloud.fields.push_back({"track_length", std::move(track_length)});
  cloud.fields.push_back({"reprojection_error", std::move(error)});
  cloud.fields.push_back({"num_devices", std::move(devices)});
  return cloud;
}

void ExportModel(const Reconstruction& model, ExportFormat format,
                 const std::filesystem::path& path) {
  switch (format) {
    case ExportFormat::kColmapText:
      WriteColmapModel(model, path, ModelFormat::kText);
      break;
    case ExportFormat::kColmapBinary:
      WriteColmapModel(model, path, ModelFormat::kBinary);
      break;
    case ExportFormat::kPly:
      WritePly(path, SparseCloud(model), PlyFormat::kBinaryLittleEndian, true);
      break;
    case ExportFormat::kDensePly:
      throw CheckError("the dense cloud is not part of the sparse model");
  }
}

}  // namespace piazza::hub
