#include "core/compare/las_io.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <string_view>

#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

constexpr size_t kHeaderSize12 = 227;
constexpr size_t kHeaderSize13 = 235;
constexpr size_t kHeaderSize14 = 375;
constexpr size_t kVlrHeaderSize = 54;
constexpr size_t kExtraBytesDescriptorSize = 192;
constexpr uint16_t kExtraBytesRecordId = 4;
constexpr std::string_view kSpecUserId = "LASF_Spec";
constexpr double kScanAngleUnit = 0.006;  // Degrees per step in formats 6-10.

// The standard per-point attributes, in the order of the Attributes array.
enum Attribute {
  kIntensity,
  kReturnNumber,
  kNumberOfReturns,
  kScanDirection,
  kEdgeOfFlightLine,
  kClassification,
  kSynthetic,
  kKeypoint,
  kWithheld,
  kOverlap,
  kScannerChannel,
  kScanAngle,
  kUserData,
  kPointSourceId,
  kGpsTime,
  kNir,
  kNumAttributes
};
constexpr const char* kAttributeNames[kNumAttributes] = {"intensity",
                                                         "return_number",
                                                         "number_of_returns",
                                                         "scan_direction",
                                                         "edge_of_flight_line",
                                                         "classification",
                                                         "synthetic",
                                                         "keypoint",
                                                         "withheld",
                                                         "overlap",
                                                         "scanner_channel",
                                                         "scan_angle",
                                                         "user_data",
                                                         "point_source_id",
                                                         "gps_time",
                                                         "nir"};
using Attributes = std::array<double, kNumAttributes>;

// Where the optional parts of a point record are, by format (-1: absent).
struct Layout {
  bool legacy = true;  // Formats 0-5: 20-byte core with packed return and class bytes.
  int gps = -1;
  int rgb = -1;
  int nir = -1;
  size_t size = 20;  // Without extra bytes.
};

Layout LayoutOf(int format) {
  switch (format) {
    case 0:
      return {true, -1, -1, -1, 20};
    case 1:
      return {true, 20, -1, -1, 28};
    case 2:
      return {true, -1, 20, -1, 26};
    case 3:
      return {true, 20, 28, -1, 34};
    case 4:
      return {true, 20, -1, -1, 57};
    case 5:
      return {true, 20, 28, -1, 63};
    case 6:
      return {false, 22, -1, -1, 30};
    case 7:
      return {false, 22, 30, -1, 36};
    case 8:
      return {false, 22, 30, 36, 38};
    case 9:
      return {false, 22, -1, -1, 59};
    case 10:
      return {false, 22, 30, 36, 67};
    default:
      PZ_CHECK(false) << "LAS point format " << format;
      return {};
  }
}

template <typename T>
T Load(const char* data) {
  T value;
  std::memcpy(&value, data, sizeof(T));
  return value;
}

template <typename T>
void Store(char* data, T value) {
  std::memcpy(data, &value, sizeof(T));
}

// A fixed-size, NUL-padded text field without its padding.
std::string LoadText(const char* data, size_t size) {
  return std::string(data, strnlen(data, size));
}

void StoreText(char* data, size_t size, std::string_view text) {
  std::memset(data, 0, size);
  std::memcpy(data, text.data(), std::min(size, text.size()));
}

void Decode(const char* record, const Layout& layout, Attributes* out) {
  Attributes& a = *out;
  a[kIntensity] = Load<uint16_t>(record + 12);
  const auto returns = static_cast<uint8_t>(record[14]);
  if (layout.legacy) {
    const auto classification = static_cast<uint8_t>(record[15]);
    a[kReturnNumber] = returns & 7;
    a[kNumberOfReturns] = (returns >> 3) & 7;
    a[kScanDirection] = (returns >> 6) & 1;
    a[kEdgeOfFlightLine] = (returns >> 7) & 1;
    a[kClassification] = classification & 31;
    a[kSynthetic] = (classification >> 5) & 1;
    a[kKeypoint] = (classification >> 6) & 1;
    a[kWithheld] = (classification >> 7) & 1;
    a[kOverlap] = 0;
    a[kScannerChannel] = 0;
    a[kScanAngle] = Load<int8_t>(record + 16);
    a[kUserData] = static_cast<uint8_t>(record[17]);
    a[kPointSourceId] = Load<uint16_t>(record + 18);
  } else {
    const auto flags = static_cast<uint8_t>(record[15]);
    a[kReturnNumber] = returns & 15;
    a[kNumberOfReturns] = returns >> 4;
    a[kSynthetic] = flags & 1;
    a[kKeypoint] = (flags >> 1) & 1;
    a[kWithheld] = (flags >> 2) & 1;
    a[kOverlap] = (flags >> 3) & 1;
    a[kScannerChannel] = (flags >> 4) & 3;
    a[kScanDirection] = (flags >> 6) & 1;
    a[kEdgeOfFlightLine] = (flags >> 7) & 1;
    a[kClassification] = static_cast<uint8_t>(record[16]);
    a[kUserData] = static_cast<uint8_t>(record[17]);
    a[kScanAngle] = Load<int16_t>(record + 18) * kScanAngleUnit;
    a[kPointSourceId] = Load<uint16_t>(record + 20);
  }
  a[kGpsTime] = layout.gps >= 0 ? Load<double>(record + layout.gps) : 0.0;
  a[kNir] = layout.nir >= 0 ? Load<uint16_t>(record + layout.nir) : 0.0;
}

// `value` as an integer in [0, max]; throws CheckError naming the attribute otherwise.
unsigned Bits(const Attributes& a, Attribute attribute, unsigned max) {
  const double value = a[attribute];
  PZ_CHECK(value >= 0.0 && value <= max && value == std::floor(value))
      << "LAS " << kAttributeNames[attribute] << " must be an integer in 0.." << max << ", got "
      << value;
  return static_cast<unsigned>(value);
}

void Encode(const Attributes& a, const Layout& layout, char* record) {
  Store<uint16_t>(record + 12, static_cast<uint16_t>(Bits(a, kIntensity, 65535)));
  if (layout.legacy) {
    record[14] =
        static_cast<char>(Bits(a, kReturnNumber, 7) | Bits(a, kNumberOfReturns, 7) << 3 |
                          Bits(a, kScanDirection, 1) << 6 | Bits(a, kEdgeOfFlightLine, 1) << 7);
    record[15] = static_cast<char>(Bits(a, kClassification, 31) | Bits(a, kSynthetic, 1) << 5 |
                                   Bits(a, kKeypoint, 1) << 6 | Bits(a, kWithheld, 1) << 7);
    const double angle = std::round(a[kScanAngle]);
    PZ_CHECK(angle >= -90.0 && angle <= 90.0) << "LAS scan_angle out of -90..90: " << angle;
    Store<int8_t>(record + 16, static_cast<int8_t>(angle));
    record[17] = static_cast<char>(Bits(a, kUserData, 255));
    Store<uint16_t>(record + 18, static_cast<uint16_t>(Bits(a, kPointSourceId, 65535)));
  } else {
    record[14] = static_cast<char>(Bits(a, kReturnNumber, 15) | Bits(a, kNumberOfReturns, 15) << 4);
    record[15] = static_cast<char>(
        Bits(a, kSynthetic, 1) | Bits(a, kKeypoint, 1) << 1 | Bits(a, kWithheld, 1) << 2 |
        Bits(a, kOverlap, 1) << 3 | Bits(a, kScannerChannel, 3) << 4 |
        Bits(a, kScanDirection, 1) << 6 | Bits(a, kEdgeOfFlightLine, 1) << 7);
    record[16] = static_cast<char>(Bits(a, kClassification, 255));
    record[17] = static_cast<char>(Bits(a, kUserData, 255));
    const double steps = std::round(a[kScanAngle] / kScanAngleUnit);
    PZ_CHECK(steps >= -30000 && steps <= 30000) << "LAS scan_angle out of -180..180";
    Store<int16_t>(record + 18, static_cast<int16_t>(steps));
    Store<uint16_t>(record + 20, static_cast<uint16_t>(Bits(a, kPointSourceId, 65535)));
  }
  if (layout.gps >= 0) Store<double>(record + layout.gps, a[kGpsTime]);
  if (layout.nir >= 0) {
    Store<uint16_t>(record + layout.nir, static_cast<uint16_t>(Bits(a, kNir, 65535)));
  }
}

// One field of the extra bytes of a record, as an extra bytes descriptor describes it.
struct ExtraField {
  std::string name;
  int type =
      0;  // 1-10: uchar, char, ushort, short, ulong, long, ulonglong, longlong, float, double.
  size_t offset = 0;  // In the record.
  double scale = 1.0;
  double add = 0.0;
};

size_t ExtraTypeSize(int type) {
  constexpr size_t kSizes[] = {0, 1, 1, 2, 2, 4, 4, 8, 8, 4, 8};
  return type >= 1 && type <= 10 ? kSizes[type] : 0;
}

double LoadExtra(const char* data, int type) {
  switch (type) {
    case 1:
      return Load<uint8_t>(data);
    case 2:
      return Load<int8_t>(data);
    case 3:
      return Load<uint16_t>(data);
    case 4:
      return Load<int16_t>(data);
    case 5:
      return Load<uint32_t>(data);
    case 6:
      return Load<int32_t>(data);
    case 7:
      return static_cast<double>(Load<uint64_t>(data));
    case 8:
      return static_cast<double>(Load<int64_t>(data));
    case 9:
      return Load<float>(data);
    default:
      return Load<double>(data);
  }
}

// Parses the extra bytes descriptors of VLR 4; fields it cannot read are skipped (their
// bytes count toward `*skipped`).
std::vector<ExtraField> ParseExtraBytes(const fs::path& path, std::string_view data,
                                        size_t extra_bytes, size_t core_size, size_t* skipped) {
  if (data.size() % kExtraBytesDescriptorSize != 0) {
    throw IoError(path, "extra bytes record of " + std::to_string(data.size()) +
                            " bytes is not a whole number of 192-byte descriptors");
  }
  std::vector<ExtraField> fields;
  size_t offset = 0;
  for (size_t d = 0; d < data.size() / kExtraBytesDescriptorSize; ++d) {
    const char* descriptor = data.data() + d * kExtraBytesDescriptorSize;
    const int type = static_cast<uint8_t>(descriptor[2]);
    const uint8_t options = static_cast<uint8_t>(descriptor[3]);
    size_t size = ExtraTypeSize(type);
    if (type == 0) {
      size = options;  // Undocumented bytes: options holds their count.
    } else if (type > 30) {
      throw IoError(path, "extra bytes descriptor " + std::to_string(d + 1) +
                              " has unknown data type " + std::to_string(type));
    } else if (type > 10) {
      const int base = (type - 1) % 10 + 1;  // 11-20: pairs, 21-30: triples (deprecated).
      size = ExtraTypeSize(base) * (type <= 20 ? 2 : 3);
    }
    if (offset + size > extra_bytes) {
      throw IoError(path, "extra bytes descriptors describe more than the " +
                              std::to_string(extra_bytes) + " extra bytes of a record");
    }
    if (type >= 1 && type <= 10) {
      ExtraField field;
      field.name = LoadText(descriptor + 4, 32);
      field.type = type;
      field.offset = core_size + offset;
      if (options & 8) field.scale = Load<double>(descriptor + 112);
      if (options & 16) field.add = Load<double>(descriptor + 136);
      fields.push_back(std::move(field));
    } else {
      *skipped += size;
    }
    offset += size;
  }
  *skipped += extra_bytes - offset;
  return fields;
}

bool HasExtension(const fs::path& path, std::string_view extension) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == extension;
}

}  // namespace

PointCloud ReadLas(const fs::path& path, LasHeader* header_out) {
  if (HasExtension(path, ".laz")) {
    throw IoError(path,
                  "LAZ (compressed LAS) is not supported: decompress it to LAS first, e.g. "
                  "`laszip -i in.laz -o out.las` or `pdal translate in.laz out.las`");
  }
  const std::string file = ReadFileToString(path);
  const auto fail = [&](const std::string& what) { return IoError(path, what); };
  if (file.size() < kHeaderSize12 || file.compare(0, 4, "LASF") != 0) {
    throw fail("not a LAS file (no 'LASF' signature in a header of 227 bytes or more)");
  }
  const char* h = file.data();
  LasHeader header;
  if (h[24] != 1 || h[25] < 0 || h[25] > 4) {
    throw fail("unsupported LAS version " + std::to_string(h[24]) + "." + std::to_string(h[25]) +
               " (1.0-1.4 are read)");
  }
  header.version_minor = static_cast<uint8_t>(h[25]);
  header.file_source_id = Load<uint16_t>(h + 4);
  header.global_encoding = Load<uint16_t>(h + 6);
  header.system_identifier = LoadText(h + 26, 32);
  header.generating_software = LoadText(h + 58, 32);
  const size_t header_size = Load<uint16_t>(h + 94);
  const size_t point_offset = Load<uint32_t>(h + 96);
  const uint32_t num_vlrs = Load<uint32_t>(h + 100);
  const auto format_byte = static_cast<uint8_t>(h[104]);
  const size_t record_length = Load<uint16_t>(h + 105);
  if (format_byte & 0xC0) {
    throw fail(
        "compressed point data (LAZ written as .las): decompress it first, e.g. `laszip -i "
        "in.las -o out.las` or `pdal translate in.las out.las`");
  }
  if (format_byte > 10) throw fail("unknown point data format " + std::to_string(format_byte));
  header.point_format = format_byte;
  const size_t min_header = header.version_minor >= 4
                                ? kHeaderSize14
                                : (header.version_minor == 3 ? kHeaderSize13 : kHeaderSize12);
  if (header_size < min_header || header_size > file.size()) {
    throw fail("header size " + std::to_string(header_size) + " is wrong for LAS 1." +
               std::to_string(header.version_minor) + " (at least " + std::to_string(min_header) +
               " bytes, within the file)");
  }
  if (point_offset < header_size || point_offset > file.size()) {
    throw fail("offset to point data " + std::to_string(point_offset) +
               " is outside the file or inside the header");
  }
  const Layout layout = LayoutOf(header.point_format);
  if (record_length < layout.size) {
    throw fail("point record length " + std::to_string(record_length) + " is shorter than format " +
               std::to_string(header.point_format) + "'s " + std::to_string(layout.size) +
               " bytes");
  }
  uint64_t count = Load<uint32_t>(h + 107);
  if (header.version_minor >= 4) {
    const uint64_t count64 = Load<uint64_t>(h + 247);
    if (count == 0 || count64 != 0) count = count64;
  }
  for (int k = 0; k < 3; ++k) {
    header.scale[k] = Load<double>(h + 131 + 8 * k);
    header.offset[k] = Load<double>(h + 155 + 8 * k);
    header.max[k] = Load<double>(h + 179 + 16 * k);
    header.min[k] = Load<double>(h + 187 + 16 * k);
    if (!(header.scale[k] > 0.0) || !std::isfinite(header.scale[k]) ||
        !std::isfinite(header.offset[k])) {
      throw fail("scale and offset must be finite with a positive scale");
    }
  }
  const uint64_t room = (file.size() - point_offset) / record_length;
  if (count > room) {
    throw fail("header says " + std::to_string(count) + " points but the file holds " +
               std::to_string(room) + " (truncated, or the header lies about the count)");
  }
  header.point_count = count;

  // Variable length records between the header and the points.
  const size_t extra_bytes = record_length - layout.size;
  std::vector<ExtraField> extra_fields;
  bool has_descriptor = false;
  size_t pos = header_size;
  for (uint32_t v = 0; v < num_vlrs; ++v) {
    if (pos + kVlrHeaderSize > point_offset) {
      throw fail("variable length record " + std::to_string(v + 1) + " of " +
                 std::to_string(num_vlrs) + " runs into the point data");
    }
    LasVlr vlr;
    vlr.user_id = LoadText(h + pos + 2, 16);
    vlr.record_id = Load<uint16_t>(h + pos + 18);
    const size_t length = Load<uint16_t>(h + pos + 20);
    vlr.description = LoadText(h + pos + 22, 32);
    pos += kVlrHeaderSize;
    if (pos + length > point_offset) {
      throw fail("variable length record " + std::to_string(v + 1) + " runs into the point data");
    }
    vlr.data.assign(h + pos, length);
    pos += length;
    if (vlr.user_id == kSpecUserId && vlr.record_id == kExtraBytesRecordId) {
      if (has_descriptor) throw fail("more than one extra bytes record");
      extra_fields =
          ParseExtraBytes(path, vlr.data, extra_bytes, layout.size, &header.skipped_extra_bytes);
      has_descriptor = true;
    } else {
      header.vlrs.push_back(std::move(vlr));
    }
  }
  if (!has_descriptor) header.skipped_extra_bytes = extra_bytes;
  // LAS 1.4 extended records after the points: a coordinate system may live there. Kept
  // when it fits a plain record (waveform data, 65535 "LASF_Spec", is not kept).
  if (header.version_minor >= 4) {
    uint64_t evlr = Load<uint64_t>(h + 235);
    const uint32_t num_evlrs = Load<uint32_t>(h + 243);
    constexpr size_t kEvlrHeaderSize = 60;
    for (uint32_t v = 0; v < num_evlrs && evlr != 0; ++v) {
      if (evlr > file.size() || file.size() - evlr < kEvlrHeaderSize) {
        throw fail("extended variable length record " + std::to_string(v + 1) +
                   " lies outside the file");
      }
      LasVlr record;
      record.user_id = LoadText(h + evlr + 2, 16);
      record.record_id = Load<uint16_t>(h + evlr + 18);
      const uint64_t length = Load<uint64_t>(h + evlr + 20);
      record.description = LoadText(h + evlr + 28, 32);
      if (length > file.size() - evlr - kEvlrHeaderSize) {
        throw fail("extended variable length record " + std::to_string(v + 1) +
                   " runs past the end of the file");
      }
      const bool waveform = record.user_id == kSpecUserId && record.record_id == 65535;
      if (!waveform && length <= 65535) {
        record.data.assign(h + evlr + kEvlrHeaderSize, length);
        header.vlrs.push_back(std::move(record));
      }
      evlr += kEvlrHeaderSize + length;
    }
  }

  PointCloud cloud;
  cloud.points.resize(count);
  std::array<std::vector<double>, kNumAttributes> attributes;
  for (auto& values : attributes) values.resize(count);
  std::vector<std::vector<double>> extra_values(extra_fields.size(), std::vector<double>(count));
  std::vector<std::array<uint16_t, 3>> rgb16(layout.rgb >= 0 ? count : 0);
  Attributes decoded{};
  for (uint64_t i = 0; i < count; ++i) {
    const char* record = h + point_offset + i * record_length;
    for (int k = 0; k < 3; ++k) {
      cloud.points[i][k] = header.offset[k] + header.scale[k] * Load<int32_t>(record + 4 * k);
    }
    Decode(record, layout, &decoded);
    for (int a = 0; a < kNumAttributes; ++a) attributes[a][i] = decoded[a];
    if (layout.rgb >= 0) {
      for (int c = 0; c < 3; ++c) rgb16[i][c] = Load<uint16_t>(record + layout.rgb + 2 * c);
    }
    for (size_t f = 0; f < extra_fields.size(); ++f) {
      const ExtraField& field = extra_fields[f];
      extra_values[f][i] = field.add + field.scale * LoadExtra(record + field.offset, field.type);
    }
  }
  if (layout.rgb >= 0) {
    // The specification scales colours to 16 bits; some writers store 8-bit values.
    uint16_t max_value = 0;
    for (const auto& rgb : rgb16) max_value = std::max({max_value, rgb[0], rgb[1], rgb[2]});
    header.colors_16bit = max_value > 255;
    cloud.colors.resize(count);
    for (uint64_t i = 0; i < count; ++i) {
      for (int c = 0; c < 3; ++c) {
        cloud.colors[i][c] =
            static_cast<uint8_t>(header.colors_16bit ? rgb16[i][c] >> 8 : rgb16[i][c]);
      }
    }
    cloud.colors16 = std::move(rgb16);  // Written back as they were.
  }
  for (int a = 0; a < kNumAttributes; ++a) {
    const bool used = std::any_of(attributes[a].begin(), attributes[a].end(),
                                  [](double value) { return value != 0.0; });
    if (used) cloud.fields.push_back({kAttributeNames[a], std::move(attributes[a])});
  }
  for (size_t f = 0; f < extra_fields.size(); ++f) {
    std::string name = extra_fields[f].name;
    // A name taken by a standard attribute (even one not created because it is all zero)
    // would be written into that attribute: keep the extra field apart.
    const bool standard = std::find(std::begin(kAttributeNames), std::end(kAttributeNames), name) !=
                          std::end(kAttributeNames);
    if (standard) name = "extra_" + name;
    if (name.empty() || cloud.FindField(name) != nullptr) name = "extra_" + std::to_string(f);
    cloud.fields.push_back({name, std::move(extra_values[f])});
  }
  if (header_out != nullptr) *header_out = std::move(header);
  return cloud;
}

LasWriteOptions LasWriteOptionsLike(const LasHeader& header) {
  LasWriteOptions options;
  options.point_format = header.point_format;
  if (header.scale.minCoeff() > 0.0) {  // A zero scale: choose scale and offset to fit.
    options.scale = header.scale;
    options.offset = header.offset;
  }
  options.vlrs = header.vlrs;
  options.file_source_id = header.file_source_id;
  options.global_encoding = header.global_encoding;
  options.version_minor = header.version_minor;
  if (!header.system_identifier.empty()) options.system_identifier = header.system_identifier;
  return options;
}

void WriteLas(const fs::path& path, const PointCloud& cloud, const LasWriteOptions& options) {
  cloud.CheckConsistent();
  const uint64_t count = cloud.size();
  const ScalarField* fields[kNumAttributes] = {};
  for (int a = 0; a < kNumAttributes; ++a) fields[a] = cloud.FindField(kAttributeNames[a]);
  int format = options.point_format;
  if (format < 0) {
    const bool wide = count > std::numeric_limits<uint32_t>::max() ||
                      fields[kScannerChannel] != nullptr || fields[kOverlap] != nullptr ||
                      fields[kNir] != nullptr;
    if (wide) {
      format = fields[kNir] != nullptr ? 8 : (cloud.HasColors() ? 7 : 6);
    } else {
      format = (fields[kGpsTime] != nullptr ? 1 : 0) + (cloud.HasColors() ? 2 : 0);
    }
  }
  PZ_CHECK(format >= 0 && format <= 10) << "LAS point format " << format;
  constexpr int kWithoutWaves[] = {0, 1, 2, 3, 1, 3, 6, 7, 8, 6, 8};
  format = kWithoutWaves[format];
  const Layout layout = LayoutOf(format);
  // Formats 0-5 keep the version asked for (1.2 by default); 6-10 and a WKT coordinate
  // system (global encoding bit 4) need 1.4. Bits 1-2 (waveform packets) are cleared: the
  // packets are not written.
  const auto global_encoding =
      static_cast<uint16_t>((options.global_encoding & ~0x6u) | (layout.legacy ? 0u : 16u));
  uint8_t version_minor = std::clamp<uint8_t>(options.version_minor, 2, 4);
  if (!layout.legacy || (global_encoding & 16)) version_minor = 4;
  PZ_CHECK(layout.legacy == false || count <= std::numeric_limits<uint32_t>::max())
      << "more than 2^32 - 1 points need LAS 1.4 (point format 6-10)";

  // Every field without a LAS name goes to the extra bytes, as double.
  std::vector<const ScalarField*> extra;
  for (const ScalarField& field : cloud.fields) {
    if (std::find(std::begin(kAttributeNames), std::end(kAttributeNames), field.name) !=
        std::end(kAttributeNames)) {
      continue;
    }
    PZ_CHECK(!field.name.empty() && field.name.size() <= 32)
        << "a LAS extra bytes field name has 1-32 characters: '" << field.name << "'";
    extra.push_back(&field);
  }
  const size_t record_length = layout.size + 8 * extra.size();
  PZ_CHECK_LE(record_length, 65535u) << "too many scalar fields for a LAS record";

  // Bounds, scale and offset: integer coordinates must fit in int32.
  Eigen::Vector3d min = Eigen::Vector3d::Zero(), max = Eigen::Vector3d::Zero();
  if (count > 0) {
    min = max = cloud.points[0];
    for (const Eigen::Vector3d& p : cloud.points) {
      PZ_CHECK(p.allFinite()) << "a LAS file cannot hold a non-finite coordinate";
      min = min.cwiseMin(p);
      max = max.cwiseMax(p);
    }
  }
  Eigen::Vector3d offset =
      options.offset.value_or(((min / 1000.0).array().floor() * 1000.0).matrix());
  Eigen::Vector3d scale = options.scale;
  constexpr double kIntRange = 2147483000.0;
  for (int k = 0; k < 3; ++k) {
    const double reach = std::max(std::abs(max[k] - offset[k]), std::abs(min[k] - offset[k]));
    if (!(scale[k] > 0.0)) {
      scale[k] = 1e-4;  // 0.1 mm, coarser by factors of 10 until the extent fits.
      while (reach / scale[k] > kIntRange) scale[k] *= 10.0;
    }
    PZ_CHECK(reach / scale[k] <= kIntRange)
        << "coordinates span " << reach << " from the offset: too far for LAS scale " << scale[k];
  }

  std::string out;
  const size_t vlr_bytes = [&] {
    size_t bytes = extra.empty() ? 0 : kVlrHeaderSize + kExtraBytesDescriptorSize * extra.size();
    for (const LasVlr& vlr : options.vlrs) bytes += kVlrHeaderSize + vlr.data.size();
    return bytes;
  }();
  const size_t header_size = version_minor >= 4   ? kHeaderSize14
                             : version_minor == 3 ? kHeaderSize13
                                                  : kHeaderSize12;
  const size_t point_offset = header_size + vlr_bytes;
  out.assign(point_offset + count * record_length, '\0');
  char* h = out.data();
  std::memcpy(h, "LASF", 4);
  Store<uint16_t>(h + 4, options.file_source_id);
  Store<uint16_t>(h + 6, global_encoding);
  h[24] = 1;
  h[25] = static_cast<char>(version_minor);
  StoreText(h + 26, 32, options.system_identifier);
  StoreText(h + 58, 32, "Piazza");
  Store<uint16_t>(h + 94, static_cast<uint16_t>(header_size));
  Store<uint32_t>(h + 96, static_cast<uint32_t>(point_offset));
  Store<uint32_t>(h + 100, static_cast<uint32_t>(options.vlrs.size() + (extra.empty() ? 0 : 1)));
  h[104] = static_cast<char>(format);
  Store<uint16_t>(h + 105, static_cast<uint16_t>(record_length));
  Store<uint32_t>(h + 107, layout.legacy ? static_cast<uint32_t>(count) : 0u);
  for (int k = 0; k < 3; ++k) {
    Store<double>(h + 131 + 8 * k, scale[k]);
    Store<double>(h + 155 + 8 * k, offset[k]);
    Store<double>(h + 179 + 16 * k, max[k]);
    Store<double>(h + 187 + 16 * k, min[k]);
  }
  if (version_minor >= 4) Store<uint64_t>(h + 247, count);

  size_t pos = header_size;
  const auto write_vlr = [&](std::string_view user_id, uint16_t record_id,
                             std::string_view description, std::string_view data) {
    PZ_CHECK_LE(data.size(), 65535u) << "variable length record too long";
    StoreText(h + pos + 2, 16, user_id);
    Store<uint16_t>(h + pos + 18, record_id);
    Store<uint16_t>(h + pos + 20, static_cast<uint16_t>(data.size()));
    StoreText(h + pos + 22, 32, description);
    pos += kVlrHeaderSize;
    std::memcpy(h + pos, data.data(), data.size());
    pos += data.size();
  };
  for (const LasVlr& vlr : options.vlrs) {
    write_vlr(vlr.user_id, vlr.record_id, vlr.description, vlr.data);
  }
  if (!extra.empty()) {
    std::string descriptors(kExtraBytesDescriptorSize * extra.size(), '\0');
    for (size_t f = 0; f < extra.size(); ++f) {
      char* d = descriptors.data() + f * kExtraBytesDescriptorSize;
      d[2] = 10;  // double
      StoreText(d + 4, 32, extra[f]->name);
      StoreText(d + 160, 32, "written by Piazza");
    }
    write_vlr(kSpecUserId, kExtraBytesRecordId, "Extra Bytes", descriptors);
  }

  // The 16-bit colours read from a LAS file, unless the 8-bit ones were changed since.
  bool wide_colors = cloud.colors16.size() == cloud.size() && cloud.HasColors();
  for (size_t i = 0; wide_colors && i < cloud.size(); ++i) {
    for (int c = 0; c < 3; ++c) {
      const auto top = static_cast<uint8_t>(cloud.colors16[i][c] >> 8);
      const auto low = static_cast<uint8_t>(cloud.colors16[i][c]);
      wide_colors = wide_colors && (cloud.colors[i][c] == top || cloud.colors[i][c] == low);
    }
  }
  std::array<uint64_t, 15> by_return{};
  Attributes values{};
  for (uint64_t i = 0; i < count; ++i) {
    char* record = h + point_offset + i * record_length;
    for (int k = 0; k < 3; ++k) {
      Store<int32_t>(
          record + 4 * k,
          static_cast<int32_t>(std::llround((cloud.points[i][k] - offset[k]) / scale[k])));
    }
    for (int a = 0; a < kNumAttributes; ++a) {
      values[a] = fields[a] != nullptr ? fields[a]->values[i] : 0.0;
    }
    Encode(values, layout, record);
    const auto return_number = static_cast<size_t>(values[kReturnNumber]);
    if (return_number >= 1 && return_number <= 15) ++by_return[return_number - 1];
    if (layout.rgb >= 0 && wide_colors) {
      for (int c = 0; c < 3; ++c) {
        Store<uint16_t>(record + layout.rgb + 2 * c, cloud.colors16[i][c]);
      }
    } else if (layout.rgb >= 0 && cloud.HasColors()) {
      for (int c = 0; c < 3; ++c) {
        Store<uint16_t>(record + layout.rgb + 2 * c,
                        static_cast<uint16_t>(cloud.colors[i][c] * 257));  // 255 -> 65535.
      }
    }
    for (size_t f = 0; f < extra.size(); ++f) {
      Store<double>(record + layout.size + 8 * f, extra[f]->values[i]);
    }
  }
  for (size_t r = 0; r < 15; ++r) {
    if (r < 5 && layout.legacy) {
      Store<uint32_t>(h + 111 + 4 * r, static_cast<uint32_t>(by_return[r]));
    }
    if (version_minor >= 4) Store<uint64_t>(h + 255 + 8 * r, by_return[r]);
  }
  WriteFileAtomic(path, out);
}

}  // namespace piazza
