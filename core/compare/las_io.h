#pragma once
// LAS 1.2-1.4 point clouds (ASPRS LAS specification R15), uncompressed, point data record
// formats 0-10.
//
// Reading keeps the coordinates exactly (integer * scale + offset, in double) and turns the
// per-point attributes into the cloud's colours (16-bit RGB scaled to 8 bits) and scalar
// fields named after the specification: intensity, classification, return_number,
// number_of_returns, scan_direction, edge_of_flight_line, synthetic, keypoint, withheld,
// overlap, scanner_channel, scan_angle (degrees), user_data, point_source_id, gps_time, nir,
// and one field per "extra bytes" descriptor (LAS 1.4 VLR 4; a name taken by a standard
// attribute gets an "extra_" prefix). A field that is zero for every point is not created.
// 16-bit colours are also kept whole (PointCloud::colors16). Waveform packets are skipped;
// LAS 1.4 extended records small enough for a plain record (a WKT CRS) are kept. The header facts a
// writer needs to give the same file back (version, format, scale, offset, the variable length
// records holding the coordinate system) come in LasHeader.
//
// Compressed LAZ and E57 files are refused with a message saying what to convert them to;
// malformed headers, counts that do not fit the file and truncated records throw IoError
// naming the file and the problem.

#include <Eigen/Core>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/scene/point_cloud.h"

namespace piazza {

// A variable length record kept from a file (coordinate system, GeoTIFF keys, WKT...).
struct LasVlr {
  std::string user_id;  // At most 16 characters.
  uint16_t record_id = 0;
  std::string description;  // At most 32 characters.
  std::string data;
};

struct LasHeader {
  uint8_t version_minor = 2;  // 1.2, 1.3 or 1.4.
  uint8_t point_format = 0;   // 0-10.
  uint16_t file_source_id = 0;
  uint16_t global_encoding = 0;
  std::string system_identifier;
  std::string generating_software;
  Eigen::Vector3d scale = Eigen::Vector3d::Constant(0.001);
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();
  uint64_t point_count = 0;
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Zero();
  bool colors_16bit = true;        // RGB stored scaled to 0..65535 (as the spec says).
  std::vector<LasVlr> vlrs;        // Without the extra bytes descriptor (rebuilt on write).
                                   // Extended records are written back as plain ones.
  size_t skipped_extra_bytes = 0;  // Per record, bytes no descriptor explains.
};

// Throws IoError (see above). `header` may be null.
PointCloud ReadLas(const std::filesystem::path& path, LasHeader* header = nullptr);

struct LasWriteOptions {
  // Point format and version: -1 chooses from the cloud (2 with colours, else 0; 3 or 1 with
  // a gps_time field; 7/6 with LAS 1.4 beyond 2^32 - 1 points or with scanner channels).
  // Waveform formats (4, 5, 9, 10) are written as the same format without the packets.
  int point_format = -1;
  // Coordinates are stored as integers: x = offset + scale * X. A zero scale picks 0.1 mm or
  // coarser so that the cloud's extent fits; offsets default to the rounded minimum.
  Eigen::Vector3d scale = Eigen::Vector3d::Zero();
  std::optional<Eigen::Vector3d> offset;
  std::vector<LasVlr> vlrs;  // Written as they are (e.g. a reference cloud's CRS).
  std::string system_identifier = "Piazza";
  uint16_t file_source_id = 0;
  uint16_t global_encoding = 0;  // GPS time kind and CRS kind bits, as the source had them.
  uint8_t version_minor = 2;     // For formats 0-5 (1.2-1.4); formats 6-10 are always 1.4.
};

// Builds options that give back a file like the one `header` describes (same format,
// version, scale, offset, records); a zero scale in `header` leaves scale and offset to
// the writer.
LasWriteOptions LasWriteOptionsLike(const LasHeader& header);

// Writes atomically. Scalar fields with LAS names go to their record fields (values out of
// the field's range throw CheckError); every other field is stored as an extra bytes field
// (double), which CloudCompare, PDAL and LAStools read. Throws IoError when the file
// cannot be written and CheckError for a coordinate that does not fit the chosen scale.
void WriteLas(const std::filesystem::path& path, const PointCloud& cloud,
              const LasWriteOptions& options = {});

}  // namespace piazza
