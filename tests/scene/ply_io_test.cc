#include "core/scene/ply_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

// A fresh path in the test temp directory, unique per test, process and call.
fs::path TempPath(const std::string& extension = ".ply") {
  static int counter = 0;
  const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
  return fs::path(::testing::TempDir()) /
         ("piazza_" + std::string(info->name()) + "_" + std::to_string(::getpid()) + "_" +
          std::to_string(counter++) + extension);
}

fs::path WriteTemp(const std::string& contents, const std::string& extension = ".ply") {
  const fs::path path = TempPath(extension);
  std::ofstream(path, std::ios::binary) << contents;
  return path;
}

// Expects `read(path)` to throw IoError whose message names the file and contains `word`.
template <typename Reader>
void ExpectIoError(Reader read, const fs::path& path, const std::string& word) {
  try {
    read(path);
    ADD_FAILURE() << "no IoError for " << path << ", expected one mentioning '" << word << "'";
  } catch (const IoError& error) {
    const std::string what = error.what();
    EXPECT_NE(what.find(path.filename().string()), std::string::npos) << what;
    EXPECT_NE(what.find(word), std::string::npos) << "expected '" << word << "' in: " << what;
  }
}

void ExpectPlyError(const std::string& contents, const std::string& word) {
  SCOPED_TRACE(contents.substr(0, 200));
  const fs::path path = WriteTemp(contents);
  ExpectIoError(ReadPly, path, word);
  fs::remove(path);
}

void ExpectXyzError(const std::string& contents, const std::string& word) {
  SCOPED_TRACE(contents);
  const fs::path path = WriteTemp(contents, ".xyz");
  ExpectIoError(ReadXyz, path, word);
  fs::remove(path);
}

// Appends `value` in big-endian byte order.
template <typename T>
void AppendBigEndian(std::string* out, T value) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if constexpr (std::endian::native == std::endian::little) std::reverse(bytes, bytes + sizeof(T));
  out->append(bytes, sizeof(T));
}

template <typename T>
void AppendLittleEndian(std::string* out, T value) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if constexpr (std::endian::native == std::endian::big) std::reverse(bytes, bytes + sizeof(T));
  out->append(bytes, sizeof(T));
}

// Points with awkward decimal expansions, normals, colours and two fields.
PointCloud MakeCloud() {
  PointCloud cloud;
  cloud.points = {{0.1, -0.2, 0.3},
                  {1.0 / 3.0, 2.0 / 3.0, -1e-300},
                  {123456789.123456789, -9.87654321e20, 5e-324},
                  {0.0, -0.0, std::numeric_limits<double>::max()}};
  cloud.normals = {{0, 0, 1}, {0.6f, 0.8f, 0}, {1.0f / 3.0f, -2.0f / 3.0f, 2.0f / 3.0f}, {1, 0, 0}};
  cloud.colors = {{0, 0, 0}, {255, 128, 7}, {1, 2, 3}, {255, 255, 255}};
  cloud.AddField("m3c2_distance").values = {0.1f, -1e-30f, 3.4e38f, 1.0f / 7.0f};
  cloud.AddField("reprojection_error").values = {1, 2, 3, std::nanf("")};
  return cloud;
}

void ExpectSameCloud(const PointCloud& expected, const PointCloud& actual) {
  ASSERT_EQ(actual.size(), expected.size());
  ASSERT_EQ(actual.normals.size(), expected.normals.size());
  ASSERT_EQ(actual.colors.size(), expected.colors.size());
  ASSERT_EQ(actual.fields.size(), expected.fields.size());
  for (size_t i = 0; i < expected.size(); ++i) {
    EXPECT_EQ(actual.points[i], expected.points[i]) << "point " << i;
    if (expected.HasNormals()) {
      EXPECT_EQ(actual.normals[i], expected.normals[i]) << "normal " << i;
    }
    if (expected.HasColors()) {
      EXPECT_EQ(actual.colors[i], expected.colors[i]) << "colour " << i;
    }
  }
  for (size_t f = 0; f < expected.fields.size(); ++f) {
    EXPECT_EQ(actual.fields[f].name, expected.fields[f].name);
    ASSERT_EQ(actual.fields[f].values.size(), expected.size());
    for (size_t i = 0; i < expected.size(); ++i) {
      const double a = actual.fields[f].values[i], e = expected.fields[f].values[i];
      EXPECT_TRUE(a == e || (std::isnan(a) && std::isnan(e))) << "field " << f << " point " << i;
    }
  }
}

// A valid little-endian file with a face element (lists) after the vertices.
std::string SmallBinaryWithFaces() {
  std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
      "property uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
  for (int i = 0; i < 3; ++i) {
    for (float v : {1.0f * i, 2.0f, 3.0f}) AppendLittleEndian(&ply, v);
    for (uint8_t c : {10, 20, 30}) AppendLittleEndian(&ply, c);
  }
  AppendLittleEndian<uint8_t>(&ply, 3);
  for (int32_t index : {0, 1, 2}) AppendLittleEndian(&ply, index);
  return ply;
}

TEST(PlyIoTest, AsciiRoundTripIsExact) {
  const PointCloud cloud = MakeCloud();
  const fs::path path = TempPath();
  WritePly(path, cloud, PlyFormat::kAscii);
  ExpectSameCloud(cloud, ReadPly(path));
  fs::remove(path);
}

TEST(PlyIoTest, BinaryRoundTripIsExact) {
  const PointCloud cloud = MakeCloud();
  const fs::path path = TempPath();
  WritePly(path, cloud, PlyFormat::kBinaryLittleEndian);
  ExpectSameCloud(cloud, ReadPly(path));
  fs::remove(path);
}

TEST(PlyIoTest, WritesTheDocumentedHeader) {
  const fs::path path = TempPath();
  WritePly(path, MakeCloud(), PlyFormat::kAscii);
  const std::string text = ReadFileToString(path);
  EXPECT_EQ(text.substr(0, text.find("end_header")),
            "ply\nformat ascii 1.0\ncomment written by Piazza\nelement vertex 4\n"
            "property double x\nproperty double y\nproperty double z\n"
            "property float nx\nproperty float ny\nproperty float nz\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            "property float m3c2_distance\nproperty float reprojection_error\n");
  fs::remove(path);
}

TEST(PlyIoTest, FloatCoordinatesRoundTrip) {
  PointCloud cloud = MakeCloud();
  cloud.points.pop_back();  // DBL_MAX does not fit a float.
  cloud.normals.pop_back();
  cloud.colors.pop_back();
  for (ScalarField& field : cloud.fields) field.values.pop_back();
  for (const PlyFormat format : {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian}) {
    const fs::path path = TempPath();
    WritePly(path, cloud, format, /*float_coordinates=*/true);
    EXPECT_NE(ReadFileToString(path).find("property float x\n"), std::string::npos);
    PointCloud expected = cloud;
    // Rounded through a volatile float: GCC 12 at -O2 folds the double -> float -> double
    // round trip of these values away (seen with both Eigen's cast and static_cast).
    for (Eigen::Vector3d& p : expected.points) {
      for (int k = 0; k < 3; ++k) {
        const volatile float rounded = static_cast<float>(p[k]);
        p[k] = rounded;
      }
    }
    ExpectSameCloud(expected, ReadPly(path));
    fs::remove(path);
  }
}

TEST(PlyIoTest, EmptyCloudRoundTrip) {
  for (const PlyFormat format : {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian}) {
    const fs::path path = TempPath();
    WritePly(path, PointCloud(), format);
    EXPECT_TRUE(ReadPly(path).empty());
    fs::remove(path);
  }
}

TEST(PlyIoTest, WriteRejectsBadClouds) {
  const fs::path path = TempPath();
  PointCloud cloud = MakeCloud();
  cloud.AddField("bad name");
  EXPECT_THROW(WritePly(path, cloud, PlyFormat::kAscii), CheckError);
  cloud = MakeCloud();
  cloud.AddField("tab\tname");
  EXPECT_THROW(WritePly(path, cloud, PlyFormat::kBinaryLittleEndian), CheckError);
  cloud = MakeCloud();
  cloud.AddField("");
  EXPECT_THROW(WritePly(path, cloud, PlyFormat::kAscii), CheckError);
  cloud = MakeCloud();
  cloud.AddField("nx");
  EXPECT_THROW(WritePly(path, cloud, PlyFormat::kAscii), CheckError);
  cloud = MakeCloud();
  cloud.normals.pop_back();
  EXPECT_THROW(WritePly(path, cloud, PlyFormat::kAscii), CheckError);
  EXPECT_FALSE(fs::exists(path));
}

TEST(PlyIoTest, WriteToMissingDirectoryThrowsIoError) {
  const fs::path path = TempPath().replace_extension("") / "no" / "cloud.ply";
  EXPECT_THROW(WritePly(path, MakeCloud(), PlyFormat::kAscii), IoError);
}

TEST(PlyIoTest, ReadsAsciiWithFaceElementAndListProperties) {
  const fs::path path = WriteTemp(
      "ply\nformat ascii 1.0\ncomment made by hand\nobj_info scanner 42\n"
      "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
      "property list uchar int tags\nproperty float nx\nproperty float ny\nproperty float nz\n"
      "property ushort intensity\n"
      "element face 2\nproperty list uchar int vertex_indices\nproperty uchar flags\n"
      "end_header\n"
      "0 0 0 2 7 8 0 0 1 100\n"
      "1.5 -2 +3e2 0 0 1 0 65535\n"
      "\n"
      "  4 5 6 1 9 1 0 0 0\n"
      "3 0 1 2 5\n"
      "4 0 1 2 0 6\n");
  const PointCloud cloud = ReadPly(path);
  ASSERT_EQ(cloud.size(), 3u);
  EXPECT_EQ(cloud.points[1], Eigen::Vector3d(1.5, -2, 300));
  EXPECT_EQ(cloud.points[2], Eigen::Vector3d(4, 5, 6));
  ASSERT_TRUE(cloud.HasNormals());
  EXPECT_EQ(cloud.normals[1], Eigen::Vector3f(0, 1, 0));
  EXPECT_FALSE(cloud.HasColors());
  ASSERT_EQ(cloud.fields.size(), 1u);
  EXPECT_EQ(cloud.fields[0].name, "intensity");
  EXPECT_EQ(cloud.fields[0].values, (std::vector<double>{100, 65535, 0}));
  fs::remove(path);
}

TEST(PlyIoTest, ReadsElementsInAnyOrderWithCrlf) {
  const fs::path path = WriteTemp(
      "ply\r\nformat ascii 1.0\r\nelement face 1\r\nproperty list uint8 int32 vertex_indices\r\n"
      "element vertex 2\r\nproperty float64 x\r\nproperty float64 y\r\nproperty float64 z\r\n"
      "property uint8 diffuse_red\r\nproperty uint8 diffuse_green\r\nproperty uint8 "
      "diffuse_blue\r\n"
      "element edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\n"
      "end_header\r\n"
      "3 0 1 1\r\n"
      "1 2 3 10 20 30\r\n"
      "4 5 6 40 50 60\r\n"
      "0 1\r\n");
  const PointCloud cloud = ReadPly(path);
  ASSERT_EQ(cloud.size(), 2u);
  EXPECT_EQ(cloud.points[1], Eigen::Vector3d(4, 5, 6));
  ASSERT_TRUE(cloud.HasColors());
  EXPECT_EQ(cloud.colors[1], (std::array<uint8_t, 3>{40, 50, 60}));
  EXPECT_TRUE(cloud.fields.empty());
  fs::remove(path);
}

TEST(PlyIoTest, ReadsBinaryBigEndian) {
  std::string ply =
      "ply\nformat binary_big_endian 1.0\ncomment big\nelement face 2\n"
      "property list uchar int vertex_indices\nelement vertex 2\nproperty double x\n"
      "property double y\nproperty double z\nproperty list ushort float extra\n"
      "property int16 intensity\nproperty uint quality\nproperty float confidence\n"
      "property char offset\nend_header\n";
  for (int face = 0; face < 2; ++face) {
    AppendBigEndian<uint8_t>(&ply, 3);
    for (int32_t index : {0, 1, face}) AppendBigEndian(&ply, index);
  }
  for (int i = 0; i < 2; ++i) {
    for (double v : {0.1 + i, -2.5, 1e10}) AppendBigEndian(&ply, v);
    AppendBigEndian<uint16_t>(&ply, static_cast<uint16_t>(i + 1));  // List of i + 1 floats.
    for (int k = 0; k <= i; ++k) AppendBigEndian(&ply, 9.0f);
    AppendBigEndian<int16_t>(&ply, -300);
    AppendBigEndian<uint32_t>(&ply, 4000000000u);
    AppendBigEndian(&ply, 0.25f);
    AppendBigEndian<int8_t>(&ply, -5);
  }
  const fs::path path = WriteTemp(ply);
  const PointCloud cloud = ReadPly(path);
  ASSERT_EQ(cloud.size(), 2u);
  EXPECT_EQ(cloud.points[0], Eigen::Vector3d(0.1, -2.5, 1e10));
  EXPECT_EQ(cloud.points[1], Eigen::Vector3d(1.1, -2.5, 1e10));
  ASSERT_EQ(cloud.fields.size(), 4u);
  EXPECT_EQ(cloud.fields[0].name, "intensity");
  EXPECT_EQ(cloud.fields[0].values, (std::vector<double>{-300, -300}));
  EXPECT_EQ(cloud.fields[1].values, (std::vector<double>{4e9, 4e9}));
  EXPECT_EQ(cloud.fields[2].values, (std::vector<double>{0.25f, 0.25f}));
  EXPECT_EQ(cloud.fields[3].name, "offset");
  EXPECT_EQ(cloud.fields[3].values, (std::vector<double>{-5, -5}));
  fs::remove(path);
}

TEST(PlyIoTest, ReadsBinaryWithFaces) {
  const fs::path path = WriteTemp(SmallBinaryWithFaces());
  const PointCloud cloud = ReadPly(path);
  ASSERT_EQ(cloud.size(), 3u);
  EXPECT_EQ(cloud.points[2], Eigen::Vector3d(2, 2, 3));
  EXPECT_EQ(cloud.colors[2], (std::array<uint8_t, 3>{10, 20, 30}));
  fs::remove(path);
}

TEST(PlyIoTest, ScalesFloatColors) {
  const fs::path path = WriteTemp(
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
      "property float z\nproperty float red\nproperty double green\nproperty float blue\n"
      "property uchar alpha\nend_header\n"
      "0 0 0 0 0.5 1\t255\n"
      "0 0 0 1.5 -1 nan 0\n"
      "0 0 0 0.2 0.999 0.001 9\n");
  const PointCloud cloud = ReadPly(path);
  ASSERT_TRUE(cloud.HasColors());
  EXPECT_EQ(cloud.colors[0], (std::array<uint8_t, 3>{0, 128, 255}));
  EXPECT_EQ(cloud.colors[1], (std::array<uint8_t, 3>{255, 0, 0}));
  EXPECT_EQ(cloud.colors[2], (std::array<uint8_t, 3>{51, 255, 0}));
  ASSERT_NE(cloud.FindField("alpha"), nullptr);
  EXPECT_EQ(cloud.FindField("alpha")->values, (std::vector<double>{255, 0, 9}));
  fs::remove(path);
}

constexpr char kAsciiHeader[] =
    "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
    "property float z\nend_header\n";

TEST(PlyIoTest, HeaderErrors) {
  const std::string xyz = "property float x\nproperty float y\nproperty float z\n";
  ExpectPlyError("", "magic");
  ExpectPlyError("plx\nformat ascii 1.0\nend_header\n", "magic");
  ExpectPlyError("ply\nformat ascii_ish 1.0\nelement vertex 0\n" + xyz + "end_header\n",
                 "unknown format");
  ExpectPlyError("ply\nformat ascii\nend_header\n", "format");
  ExpectPlyError("ply\nelement vertex 0\n" + xyz + "end_header\n", "no format");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\nproperty int64 x\nend_header\n",
                 "unknown type 'int64'");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\nproperty list float int a\nend_header\n",
                 "list count type");
  ExpectPlyError(
      "ply\nformat ascii 1.0\nelement vertex 0\nproperty float y\nproperty float z\n"
      "end_header\n",
      "missing property 'x'");
  ExpectPlyError(
      "ply\nformat ascii 1.0\nelement vertex 0\nproperty int x\nproperty float y\n"
      "property float z\nend_header\n",
      "float or double");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\n" + xyz, "missing end_header");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 1\n" + xyz + "1 2 3\n",
                 "missing end_header");
  ExpectPlyError("ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int i\nend_header\n",
                 "no vertex element");
  ExpectPlyError("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex -1\n" + xyz + "end_header\n", "count");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex many\n" + xyz + "end_header\n", "count");
  ExpectPlyError(
      "ply\nformat ascii 1.0\nelement vertex 99999999999999999999999\n" + xyz + "end_header\n",
      "count");
  ExpectPlyError(
      "ply\nformat ascii 1.0\nelement vertex 0\n" + xyz + "property float x\n" + "end_header\n",
      "duplicate property 'x'");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\n" + xyz + "element vertex 0\n" + xyz +
                     "end_header\n",
                 "more than one vertex");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\n" + xyz + "bogus line\nend_header\n",
                 "unknown keyword 'bogus'");
  ExpectPlyError("ply\nformat ascii 1.0\nelement vertex 0\nproperty float\nend_header\n",
                 "expected 'property");
}

TEST(PlyIoTest, AsciiBodyErrors) {
  const std::string header = kAsciiHeader;
  ExpectPlyError(header + "1 2 3\n4 5\n", "line 9: too few values for vertex 1 of 2");
  ExpectPlyError(header + "1 2 3\n4 5 6 7\n", "line 9: too many values");
  ExpectPlyError(header + "1 2 3\n4 five 6\n", "line 9: invalid number 'five'");
  ExpectPlyError(header + "1 2 3\n4 5 6e\n", "invalid number '6e'");
  ExpectPlyError(header + "1 2 3\n", "truncated: vertex 1 of 2");
  ExpectPlyError(header, "truncated: vertex 0 of 2");
  ExpectPlyError(
      "ply\nformat ascii 1.0\nelement vertex 1000000000000000000\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n1 2 3\n",
      "truncated: vertex 1 of 1000000000000000000");
  const std::string with_list =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
      "property float z\nproperty list uchar int i\nend_header\n";
  ExpectPlyError(with_list + "1 2 3 4 0 1 2\n", "too few values");
  ExpectPlyError(with_list + "1 2 3 -1\n", "invalid list count");
  ExpectPlyError(with_list + "1 2 3 1.5 7\n", "invalid list count");
  ExpectPlyError(with_list + "1 2 3 1e300 7\n", "invalid list count");
}

TEST(PlyIoTest, BinaryBodyErrors) {
  const std::string header =
      "ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n";
  ExpectPlyError(header + std::string(12 * 12 + 5, '\0'), "truncated: vertex 12 of 100");
  ExpectPlyError(header, "truncated: vertex 0 of 100");
  ExpectPlyError(
      "ply\nformat binary_big_endian 1.0\nelement vertex 18446744073709551615\n"
      "property double x\nproperty double y\nproperty double z\nend_header\n" +
          std::string(48, '\0'),
      "truncated: vertex 2 of 18446744073709551615");
  std::string faces = SmallBinaryWithFaces();
  faces.replace(faces.find("face 1"), 6, "face 4000000000");
  ExpectPlyError(faces, "file too short for 4000000000 face");
  std::string list = SmallBinaryWithFaces();
  list.replace(list.find("list uchar"), 10, "list short");
  list.resize(list.size() - 13);  // Drop the face, then give it a count of -1.
  AppendLittleEndian<int16_t>(&list, -1);
  ExpectPlyError(list, "invalid list count in face 0 of 1");
  std::string long_list = SmallBinaryWithFaces();
  long_list[long_list.size() - 13] = 4;  // Four indices, but only three follow.
  ExpectPlyError(long_list, "truncated: face 0 of 1");
}

TEST(PlyIoTest, MissingFileThrowsIoError) {
  const fs::path path = TempPath();
  ExpectIoError(ReadPly, path, "cannot open");
  ExpectIoError(ReadXyz, path, "cannot open");
}

TEST(PlyIoTest, TruncatedBinaryFilesThrowAtEveryOffset) {
  PointCloud cloud = MakeCloud();
  cloud.points.resize(2);
  cloud.normals.resize(2);
  cloud.colors.resize(2);
  for (ScalarField& field : cloud.fields) field.values.resize(2);
  const fs::path written = TempPath();
  WritePly(written, cloud, PlyFormat::kBinaryLittleEndian);
  for (const std::string& file : {ReadFileToString(written), SmallBinaryWithFaces()}) {
    for (size_t size = 0; size < file.size(); ++size) {
      SCOPED_TRACE("cut at " + std::to_string(size) + " of " + std::to_string(file.size()));
      const fs::path path = WriteTemp(file.substr(0, size));
      EXPECT_THROW(ReadPly(path), IoError);
      fs::remove(path);
    }
  }
  fs::remove(written);
}

// Only IoError may escape, whatever the bytes; the sanitizers catch out-of-bounds reads.
// The reader refuses with an IoError, or the cloud it returns is whole (every attribute one
// value per point). Returns whether it loaded.
bool ExpectReadsConsistentlyOrThrowsIoError(const std::string& contents) {
  const fs::path path = WriteTemp(contents);
  bool loaded = false;
  try {
    const PointCloud cloud = ReadPly(path);
    loaded = true;
    EXPECT_NO_THROW(cloud.CheckConsistent());
  } catch (const IoError&) {
  }
  fs::remove(path);
  return loaded;
}

TEST(PlyIoTest, CorruptedFilesAreRefusedOrLoadConsistently) {
  const std::string binary = SmallBinaryWithFaces();
  const size_t header_size = binary.find("end_header") + 11;
  size_t loaded = 0, tried = 0;
  for (size_t i = 0; i < binary.size(); ++i) {
    for (const char c : {'\0', '\n', ' ', '9', 'x', '\xff'}) {
      std::string corrupted = binary;
      corrupted[i] = c;
      SCOPED_TRACE("byte " + std::to_string(i));
      loaded += ExpectReadsConsistentlyOrThrowsIoError(corrupted);
      ++tried;
    }
  }
  // Dropping a header line or a header character at each position.
  for (size_t i = 0; i < header_size; ++i) {
    std::string corrupted = binary;
    corrupted.erase(i, 1);
    loaded += ExpectReadsConsistentlyOrThrowsIoError(corrupted);
    ++tried;
  }
  const fs::path ascii = TempPath();
  WritePly(ascii, MakeCloud(), PlyFormat::kAscii);
  const std::string text = ReadFileToString(ascii);
  for (size_t size = 0; size < text.size(); ++size) {
    loaded += ExpectReadsConsistentlyOrThrowsIoError(text.substr(0, size));
    ++tried;
  }
  fs::remove(ascii);
  // Both outcomes happen (a changed coordinate byte still reads; a cut header does not).
  EXPECT_GT(loaded, 0u);
  EXPECT_LT(loaded, tried);
}

TEST(XyzIoTest, ReadsCloudCompareHeader) {
  const fs::path path = WriteTemp(
      "//X Y Z R G B Intensity Intensity\n"
      "1 2 3 255 0 10 0.5 7\n"
      "4.5 -5 6e1 300 -2 12.6 -1 8\n",
      ".xyz");
  const PointCloud cloud = ReadXyz(path);
  ASSERT_EQ(cloud.size(), 2u);
  EXPECT_EQ(cloud.points[1], Eigen::Vector3d(4.5, -5, 60));
  ASSERT_TRUE(cloud.HasColors());
  EXPECT_EQ(cloud.colors[0], (std::array<uint8_t, 3>{255, 0, 10}));
  EXPECT_EQ(cloud.colors[1], (std::array<uint8_t, 3>{255, 0, 13}));
  ASSERT_EQ(cloud.fields.size(), 2u);
  EXPECT_EQ(cloud.fields[0].name, "Intensity");
  EXPECT_EQ(cloud.fields[0].values, (std::vector<double>{0.5f, -1}));
  EXPECT_EQ(cloud.fields[1].name, "field7");  // The duplicate name is replaced.
  fs::remove(path);
}

TEST(XyzIoTest, HeaderWithoutColorNamesMakesFields) {
  const fs::path path = WriteTemp("//X,Y,Z,Nx,Ny,Nz\n1,2,3,0,0,1\n", ".xyz");
  const PointCloud cloud = ReadXyz(path);
  EXPECT_FALSE(cloud.HasColors());
  ASSERT_EQ(cloud.fields.size(), 3u);
  EXPECT_EQ(cloud.fields[2].name, "Nz");
  EXPECT_EQ(cloud.fields[2].values, std::vector<double>{1});
  fs::remove(path);
}

TEST(XyzIoTest, ReadsWithoutHeader) {
  const fs::path colored = WriteTemp("1 2 3 10 20 30 0.25\n4 5 6 40 50 60 0.5\n", ".xyz");
  PointCloud cloud = ReadXyz(colored);
  ASSERT_EQ(cloud.size(), 2u);
  ASSERT_TRUE(cloud.HasColors());
  EXPECT_EQ(cloud.colors[1], (std::array<uint8_t, 3>{40, 50, 60}));
  ASSERT_EQ(cloud.fields.size(), 1u);
  EXPECT_EQ(cloud.fields[0].name, "field6");
  EXPECT_EQ(cloud.fields[0].values, (std::vector<double>{0.25f, 0.5f}));

  const fs::path uncolored = WriteTemp("1 2 3 0.1 20 30\n", ".xyz");  // 0.1 is not a colour.
  cloud = ReadXyz(uncolored);
  EXPECT_FALSE(cloud.HasColors());
  ASSERT_EQ(cloud.fields.size(), 3u);
  EXPECT_EQ(cloud.fields[0].name, "field3");
  EXPECT_EQ(cloud.fields[2].name, "field5");

  const fs::path plain = WriteTemp("1 2 3\n", ".xyz");
  cloud = ReadXyz(plain);
  EXPECT_EQ(cloud.points, (std::vector<Eigen::Vector3d>{{1, 2, 3}}));
  EXPECT_TRUE(cloud.fields.empty());
  for (const fs::path& path : {colored, uncolored, plain}) fs::remove(path);
}

TEST(XyzIoTest, CommasTabsCommentsAndBlankLines) {
  const fs::path path = WriteTemp(
      "# exported\r\n\r\n// a comment\r\n1,2,3\r\n  \t\r\n4,\t5 , 6\r\n# the end\r\n7 8 9", ".xyz");
  const PointCloud cloud = ReadXyz(path);
  EXPECT_EQ(cloud.points, (std::vector<Eigen::Vector3d>{{1, 2, 3}, {4, 5, 6}, {7, 8, 9}}));
  EXPECT_TRUE(cloud.fields.empty());  // "// a comment" names no columns beyond x y z.
  fs::remove(path);
}

TEST(XyzIoTest, EmptyFileGivesEmptyCloud) {
  const fs::path path = WriteTemp("# nothing\n", ".xyz");
  EXPECT_TRUE(ReadXyz(path).empty());
  fs::remove(path);
}

TEST(XyzIoTest, MalformedLinesNameTheLine) {
  ExpectXyzError("1 2 3\n4 5 6\n# comment\n7 8\n", "line 4: expected 3 columns");
  ExpectXyzError("//X Y Z\n1 2 3 4\n5 6 7 8 9\n", "line 3: expected 4 columns");
  ExpectXyzError("1 2 3\n4 five 6\n", "line 2: invalid number 'five'");
  ExpectXyzError("\n1 2\n", "line 2: expected at least 3 columns");
}

}  // namespace
}  // namespace piazza
