#pragma once
// Survey point clouds in and out, chosen by the file's extension: LAS (.las), PLY (.ply) and
// text (.xyz, .txt, .csv, .asc, .pts). LAZ and E57 are refused with a message saying what to
// convert them to.
//
// Coordinates are kept in double exactly as read (georeferenced UTM coordinates of 10^5 -
// 10^6 m keep their millimetres). Computations that need a small local frame (the float k-d
// tree, covariances) subtract a global shift chosen as CloudCompare does (GlobalShiftFor),
// so nothing is written shifted: files come out in the coordinates they came in.

#include <Eigen/Core>

#include <filesystem>
#include <optional>

#include "core/compare/las_io.h"
#include "core/scene/point_cloud.h"

namespace piazza {

enum class CloudFormat { kLas, kPly, kText };

// Throws IoError for LAZ, E57 and unknown extensions (the message lists the known ones).
CloudFormat CloudFormatOf(const std::filesystem::path& path);

struct CloudFile {
  PointCloud cloud;
  std::optional<LasHeader> las;  // For a LAS file: what a writer needs to give it back.
};

// Reads by extension; throws IoError (a clear message naming the file) for bad input,
// including a cloud without points and non-finite coordinates.
CloudFile ReadCloudFile(const std::filesystem::path& path);
PointCloud ReadCloud(const std::filesystem::path& path);

// Reading a PLY drops CloudCompare's "scalar_" prefix from field names.
//
// Writes by extension, atomically: PLY binary with double coordinates and fields named as
// CloudCompare writes and reads them ("M3C2 distance" -> "scalar_M3C2_distance"),
// LAS (like `las` when given: same format, scale, offset and coordinate system records),
// or CSV text with a header line (x,y,z[,red,green,blue][,nx,ny,nz],fields...; NaN as
// "nan").
void WriteCloud(const std::filesystem::path& path, const PointCloud& cloud,
                const LasHeader* las = nullptr);

// The shift to subtract from every coordinate for local computations: zero for clouds
// within 10 km of the origin, else the bounding box centre rounded to 100 m (CloudCompare
// suggests a shift in the same way for coordinates beyond 10^4).
Eigen::Vector3d GlobalShiftFor(const PointCloud& cloud);

}  // namespace piazza
