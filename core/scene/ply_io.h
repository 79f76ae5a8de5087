#pragma once
// PLY (Stanford polygon format) and ASCII XYZ point cloud files.
//
// Reading accepts ASCII, binary little-endian and binary big-endian PLY with any vertex
// properties: x, y, z (float or double) are required; nx, ny, nz become normals;
// red, green, blue (uchar, or float in [0,1]) become colours; every other scalar vertex
// property becomes a ScalarField. Other elements (faces, edges) are skipped. Malformed
// or truncated files throw IoError naming the file and the problem; they never crash.

#include <filesystem>
#include <string>
#include <vector>

#include "core/scene/point_cloud.h"

namespace piazza {

enum class PlyFormat { kAscii, kBinaryLittleEndian };

PointCloud ReadPly(const std::filesystem::path& path);

// Writes x, y, z as double (or float when `float_coordinates`), normals as float, colours as
// uchar, scalar fields as float (as double when a value would not survive float), atomically (see
// WriteFileAtomic). `field_names`, when given, are the names the fields are written under (one
// per field; the cloud is not copied to rename them). Throws CheckError for an inconsistent cloud
// and IoError when the file cannot be written.
void WritePly(const std::filesystem::path& path, const PointCloud& cloud, PlyFormat format,
              bool float_coordinates = false,
              const std::vector<std::string>* field_names = nullptr);

// Text clouds (XYZ, TXT, CSV, ASC): one point per line, "x y z" then optionally "r g b"
// (0-255) and further numeric columns (named "field3", "field4", ... unless a header names
// them). A header is a "//X Y Z ..." line or, before the first data line, a line whose first
// name is x or X ("X,Y,Z,Intensity" or quoted "\"X\",\"Y\",\"Z\"" as PDAL and CloudCompare
// write; names split at commas or semicolons when there are any). Separators are spaces,
// tabs, commas or semicolons; blank lines and lines starting with '#' or '//' are skipped.
// Throws IoError with the line number for a malformed line.
PointCloud ReadXyz(const std::filesystem::path& path);

}  // namespace piazza
