#include "core/compare/cloud_io.h"

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <string>
#include <string_view>

#include "core/scene/ply_io.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

// CloudCompare loads a PLY property as a scalar field only with this prefix.
constexpr std::string_view kPlyFieldPrefix = "scalar_";

std::string LowerExtension(const fs::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext;
}

void AppendNumber(std::string* out, double value) {
  if (std::isnan(value)) {
    *out += "nan";
    return;
  }
  std::array<char, 32> buffer;
  const std::to_chars_result result =
      std::to_chars(buffer.data(), buffer.data() + buffer.size(), value);
  out->append(buffer.data(), result.ptr);
}

void WriteCsv(const fs::path& path, const PointCloud& cloud) {
  std::string out = "x,y,z";
  if (cloud.HasColors()) out += ",red,green,blue";
  if (cloud.HasNormals()) out += ",nx,ny,nz";
  for (const ScalarField& field : cloud.fields) {
    PZ_CHECK(field.name.find_first_of(",\"\n") == std::string::npos)
        << "a CSV column name cannot hold a comma, quote or line end: '" << field.name << "'";
    out += "," + field.name;
  }
  out += "\n";
  for (size_t i = 0; i < cloud.size(); ++i) {
    for (int k = 0; k < 3; ++k) {
      if (k > 0) out += ',';
      AppendNumber(&out, cloud.points[i][k]);
    }
    if (cloud.HasColors()) {
      for (int k = 0; k < 3; ++k) out += "," + std::to_string(cloud.colors[i][k]);
    }
    if (cloud.HasNormals()) {
      for (int k = 0; k < 3; ++k) {
        out += ',';
        AppendNumber(&out, cloud.normals[i][k]);
      }
    }
    for (const ScalarField& field : cloud.fields) {
      out += ',';
      AppendNumber(&out, field.values[i]);
    }
    out += '\n';
  }
  WriteFileAtomic(path, out);
}

void CheckUsable(const fs::path& path, const PointCloud& cloud) {
  if (cloud.empty()) throw IoError(path, "the cloud has no points");
  for (size_t i = 0; i < cloud.size(); ++i) {
    if (!cloud.points[i].allFinite()) {
      throw IoError(path, "point " + std::to_string(i) + " has a non-finite coordinate (NaN or " +
                              "infinity); remove such points first");
    }
  }
}

}  // namespace

CloudFormat CloudFormatOf(const fs::path& path) {
  const std::string ext = LowerExtension(path);
  if (ext == ".las") return CloudFormat::kLas;
  if (ext == ".ply") return CloudFormat::kPly;
  if (ext == ".xyz" || ext == ".txt" || ext == ".csv" || ext == ".asc" || ext == ".pts") {
    return CloudFormat::kText;
  }
  if (ext == ".laz") {
    throw IoError(path,
                  "LAZ (compressed LAS) is not supported: decompress it to LAS first, e.g. "
                  "`laszip -i in.laz -o out.las` or `pdal translate in.laz out.las`");
  }
  if (ext == ".e57") {
    throw IoError(path,
                  "E57 is not supported: export the scan to LAS, PLY or text first (CloudCompare: "
                  "File > Save as; PDAL: `pdal translate in.e57 out.las`)");
  }
  throw IoError(path, "unknown point cloud extension '" + ext +
                          "': use .las, .ply, .xyz, .txt, .csv, .asc or .pts");
}

CloudFile ReadCloudFile(const fs::path& path) {
  CloudFile file;
  switch (CloudFormatOf(path)) {
    case CloudFormat::kLas:
      file.las.emplace();
      file.cloud = ReadLas(path, &*file.las);
      break;
    case CloudFormat::kPly:
      file.cloud = ReadPly(path);
      for (ScalarField& field : file.cloud.fields) {
        if (field.name.starts_with(kPlyFieldPrefix) && field.name.size() > kPlyFieldPrefix.size()) {
          field.name.erase(0, kPlyFieldPrefix.size());
        }
      }
      break;
    case CloudFormat::kText:
      file.cloud = ReadXyz(path);
      break;
  }
  CheckUsable(path, file.cloud);
  return file;
}

PointCloud ReadCloud(const fs::path& path) { return ReadCloudFile(path).cloud; }

void WriteCloud(const fs::path& path, const PointCloud& cloud, const LasHeader* las) {
  switch (CloudFormatOf(path)) {
    case CloudFormat::kLas:
      WriteLas(path, cloud, las != nullptr ? LasWriteOptionsLike(*las) : LasWriteOptions{});
      return;
    case CloudFormat::kPly: {
      // CloudCompare's PLY convention: scalar fields as "scalar_NAME", spaces as '_'.
      std::vector<std::string> names;
      for (const ScalarField& field : cloud.fields) {
        std::string& name = names.emplace_back(kPlyFieldPrefix);
        name += field.name;
        std::replace(name.begin(), name.end(), ' ', '_');
      }
      WritePly(path, cloud, PlyFormat::kBinaryLittleEndian, /*float_coordinates=*/false, &names);
      return;
    }
    case CloudFormat::kText:
      WriteCsv(path, cloud);
      return;
  }
}

Eigen::Vector3d GlobalShiftFor(const PointCloud& cloud) {
  if (cloud.empty()) return Eigen::Vector3d::Zero();
  Eigen::Vector3d min = cloud.points[0], max = cloud.points[0];
  for (const Eigen::Vector3d& p : cloud.points) {
    min = min.cwiseMin(p);
    max = max.cwiseMax(p);
  }
  constexpr double kLimit = 1e4;
  if (min.cwiseAbs().maxCoeff() < kLimit && max.cwiseAbs().maxCoeff() < kLimit) {
    return Eigen::Vector3d::Zero();
  }
  return (((min + max) / 200.0).array().round() * 100.0).matrix();
}

}  // namespace piazza
