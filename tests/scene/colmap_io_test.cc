#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <sstream>

#include "core/scene/colmap_io.h"
#include "core/util/file.h"
#include "tests/scene/test_paths.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;
using piazza::testing::DatasetsDir;
using piazza::testing::FreshTempDir;

void ExpectSameModel(const Reconstruction& a, const Reconstruction& b) {
  ASSERT_EQ(a.Cameras().size(), b.Cameras().size());
  for (const auto& [id, camera] : a.Cameras()) EXPECT_EQ(camera, b.GetCamera(id));
  ASSERT_EQ(a.Images().size(), b.Images().size());
  for (const auto& [id, image] : a.Images()) {
    const Image& other = b.GetImage(id);
    EXPECT_EQ(image.name, other.name);
    EXPECT_EQ(image.camera_id, other.camera_id);
    EXPECT_EQ(image.cam_from_world.rotation.coeffs(), other.cam_from_world.rotation.coeffs());
    EXPECT_EQ(image.cam_from_world.translation, other.cam_from_world.translation);
    ASSERT_EQ(image.points2D, other.points2D) << "image " << id;
  }
  ASSERT_EQ(a.Points3D().size(), b.Points3D().size());
  for (const auto& [id, point] : a.Points3D()) {
    const Point3D& other = b.GetPoint3D(id);
    EXPECT_EQ(point.xyz, other.xyz);
    EXPECT_EQ(point.color, other.color);
    EXPECT_EQ(point.error, other.error);
    ASSERT_EQ(point.track, other.track) << "point " << id;
  }
}

struct ExpectedFigures {
  size_t cameras, images, points, observations, keypoints;
  double mean_track_length, mean_error;
};

void ExpectFigures(const Reconstruction& model, const ExpectedFigures& e) {
  const ModelStatistics s = model.Statistics();
  EXPECT_EQ(s.num_cameras, e.cameras);
  EXPECT_EQ(s.num_registered_images, e.images);
  EXPECT_EQ(s.num_points3D, e.points);
  EXPECT_EQ(s.num_observations, e.observations);
  EXPECT_EQ(s.num_points2D, e.keypoints);
  EXPECT_NEAR(s.mean_track_length, e.mean_track_length, 5e-4);
  EXPECT_NEAR(s.mean_reprojection_error, e.mean_error, 5e-4);
}

// Text -> binary -> text must give the same model and byte-identical text files.
void RoundTrip(const Reconstruction& original, const std::string& name) {
  const fs::path dir = FreshTempDir("colmap_roundtrip_" + name);
  WriteColmapModel(original, dir / "text1", ModelFormat::kText);
  WriteColmapModel(original, dir / "bin", ModelFormat::kBinary);
  const Reconstruction from_binary = ReadColmapModel(dir / "bin");
  ExpectSameModel(original, from_binary);
  WriteColmapModel(from_binary, dir / "text2", ModelFormat::kText);
  for (const char* file : {"cameras.txt", "images.txt", "points3D.txt"}) {
    EXPECT_EQ(ReadFileToString(dir / "text1" / file), ReadFileToString(dir / "text2" / file))
        << file;
  }
  ExpectSameModel(original, ReadColmapModel(dir / "text2"));
  fs::remove_all(dir);
}

TEST(ColmapIoTest, TextModelRoundTrip) {
  const fs::path path =
      DatasetsDir() / "colmap_models" / "kapture_maupertuis_text" / "reconstruction";
  PIAZZA_SKIP_WITHOUT(path);
  ASSERT_EQ(DetectModelFormat(path), ModelFormat::kText);
  const Reconstruction model = ReadColmapModel(path);
  ExpectFigures(model, {1, 4, 1039, 3355, 24010, 3.229066, 0.3426});
  RoundTrip(model, "text");
}

TEST(ColmapIoTest, BinaryModelRoundTrip) {
  const fs::path path = DatasetsDir() / "colmap_models" / "test_colmap_binary" / "sparse" / "0";
  PIAZZA_SKIP_WITHOUT(path);
  ASSERT_EQ(DetectModelFormat(path), ModelFormat::kBinary);
  const Reconstruction model = ReadColmapModel(path);
  ExpectFigures(model, {23, 23, 1443, 5931, 16646, 4.110, 0.848});
  for (const auto& [id, camera] : model.Cameras()) {
    EXPECT_EQ(camera.model_id, CameraModelId::kSimpleRadial);
  }
  RoundTrip(model, "binary");
  // Our binary files hold exactly COLMAP's records (COLMAP orders images by registration
  // and points by hash, we by id, so compare sizes and the re-read content).
  const fs::path dir = FreshTempDir("colmap_bytes");
  WriteColmapModel(model, dir, ModelFormat::kBinary);
  for (const char* file : {"cameras.bin", "images.bin", "points3D.bin"}) {
    EXPECT_EQ(fs::file_size(dir / file), fs::file_size(path / file)) << file;
  }
  fs::remove_all(dir);
}

TEST(ColmapIoTest, ProvenanceSidecarRoundTrips) {
  Reconstruction model;
  model.AddCamera(Camera::Create(1, CameraModelId::kRadial, 900, 1280, 720));
  model.AddDevice({3, "bob", "Google", "Pixel 7", "Android 14"});
  Image image;
  image.image_id = 5;
  image.name = "phone 1/frame 0001.jpg";  // Names may contain spaces.
  image.camera_id = 1;
  image.registered = true;
  image.device_id = 3;
  image.session_id = 2;
  image.capture_time = 12.5;
  model.AddImage(image);
  const fs::path dir = FreshTempDir("provenance");
  for (ModelFormat format : {ModelFormat::kText, ModelFormat::kBinary}) {
    WriteColmapModel(model, dir, format);
    const Reconstruction read = ReadColmapModel(dir, format);
    ASSERT_EQ(read.Devices().size(), 1u);
    EXPECT_EQ(read.GetDevice(3), model.GetDevice(3));
    const Image& back = read.GetImage(5);
    EXPECT_EQ(back.name, image.name);
    EXPECT_EQ(back.device_id, 3u);
    EXPECT_EQ(back.session_id, 2u);
    EXPECT_DOUBLE_EQ(back.capture_time, 12.5);
  }
  fs::remove_all(dir);
}

TEST(ColmapIoTest, UnregisteredImagesAreNotWritten) {
  Reconstruction model;
  model.AddCamera(Camera::Create(1, CameraModelId::kSimplePinhole, 900, 100, 100));
  for (image_t id : {1u, 2u}) {
    Image image;
    image.image_id = id;
    image.name = std::to_string(id);
    image.camera_id = 1;
    image.registered = id == 1;
    model.AddImage(image);
  }
  const fs::path dir = FreshTempDir("unregistered");
  WriteColmapModel(model, dir, ModelFormat::kBinary);
  EXPECT_EQ(ReadColmapModel(dir).Images().size(), 1u);
  fs::remove_all(dir);
}

class ColmapIoErrorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = FreshTempDir("colmap_errors");
    Reconstruction model;
    model.AddCamera(Camera::Create(1, CameraModelId::kSimpleRadial, 500, 640, 480));
    for (image_t id : {1u, 2u}) {
      Image image;
      image.image_id = id;
      image.name = "i" + std::to_string(id);
      image.camera_id = 1;
      image.registered = true;
      image.points2D.resize(2);
      model.AddImage(image);
    }
    model.AddPoint3D({1, 2, 3}, {{1, 0}, {2, 1}});
    WriteColmapModel(model, dir_ / "bin", ModelFormat::kBinary);
    WriteColmapModel(model, dir_ / "txt", ModelFormat::kText);
  }
  void TearDown() override { fs::remove_all(dir_); }

  void Write(const fs::path& path, const std::string& content) {
    std::ofstream(path, std::ios::binary | std::ios::trunc) << content;
  }

  // Expects ReadColmapModel(dir) to throw an IoError whose message contains `word`.
  void ExpectError(const fs::path& dir, const std::string& word) {
    try {
      ReadColmapModel(dir);
      FAIL() << "no error for " << dir;
    } catch (const IoError& error) {
      EXPECT_NE(std::string(error.what()).find(word), std::string::npos) << error.what();
    }
  }

  fs::path dir_;
};

TEST_F(ColmapIoErrorTest, MissingModel) { ExpectError(dir_ / "nothing", "no COLMAP model"); }

TEST_F(ColmapIoErrorTest, EveryTruncationOfEveryBinaryFileIsAnError) {
  for (const char* file : {"cameras.bin", "images.bin", "points3D.bin"}) {
    const std::string full = ReadFileToString(dir_ / "bin" / file);
    for (size_t length = 0; length < full.size(); ++length) {
      Write(dir_ / "bin" / file, full.substr(0, length));
      EXPECT_THROW(ReadColmapModel(dir_ / "bin"), IoError) << file << " cut at " << length;
    }
    Write(dir_ / "bin" / file, full);
  }
  EXPECT_NO_THROW(ReadColmapModel(dir_ / "bin"));
}

// Every byte of every file changed: the reader refuses with an IoError, or what it returns
// passes the model's own consistency check (tracks and observations agree, ids in range).
TEST_F(ColmapIoErrorTest, CorruptedBinaryBytesAreRefusedOrLoadConsistently) {
  size_t loaded = 0, refused = 0;
  for (const char* file : {"cameras.bin", "images.bin", "points3D.bin"}) {
    const std::string full = ReadFileToString(dir_ / "bin" / file);
    for (size_t i = 0; i < full.size(); ++i) {
      for (unsigned char value : {0x00, 0x7f, 0xff}) {
        std::string corrupted = full;
        corrupted[i] = static_cast<char>(value);
        Write(dir_ / "bin" / file, corrupted);
        try {
          const Reconstruction model = ReadColmapModel(dir_ / "bin");
          ++loaded;  // A valid-looking change (a coordinate, a colour) may read fine...
          SCOPED_TRACE(std::string(file) + " byte " + std::to_string(i));
          EXPECT_NO_THROW(model.CheckConsistency());  // ...but must be a whole model.
        } catch (const IoError&) {
          ++refused;
        }
      }
    }
    Write(dir_ / "bin" / file, full);
  }
  // Both happen: the loop tested the checks, not only the absence of a crash.
  EXPECT_GT(loaded, 0u);
  EXPECT_GT(refused, 0u);
}

TEST_F(ColmapIoErrorTest, HugeCountIsRejectedWithoutAllocating) {
  std::string cameras = ReadFileToString(dir_ / "bin" / "cameras.bin");
  const uint64_t huge = uint64_t{1} << 60;
  std::memcpy(cameras.data(), &huge, sizeof(huge));
  Write(dir_ / "bin" / "cameras.bin", cameras);
  ExpectError(dir_ / "bin", "does not fit");
}

TEST_F(ColmapIoErrorTest, TextErrorsNameFileAndLine) {
  Write(dir_ / "txt" / "cameras.txt", "# comment\n1 SIMPLE_RADIAL 640 480 500 320\n");
  ExpectError(dir_ / "txt", "cameras.txt: line 2");
  Write(dir_ / "txt" / "cameras.txt", "1 FISHEYE_9000 640 480 500 320 240\n");
  ExpectError(dir_ / "txt", "unsupported camera model 'FISHEYE_9000'");
  Write(dir_ / "txt" / "cameras.txt", "1 SIMPLE_RADIAL 640 480 500 320 240 abc\n");
  ExpectError(dir_ / "txt", "bad PARAMS 'abc'");
  Write(dir_ / "txt" / "cameras.txt", "1 SIMPLE_RADIAL 640 480 500 320 240 0\n");
  Write(dir_ / "txt" / "images.txt", "1 1 0 0 0 0 0 0 1 i1\n");
  ExpectError(dir_ / "txt", "has no POINTS2D line");
  Write(dir_ / "txt" / "images.txt", "1 1 0 0 0 0 0 0 7 i1\n\n");
  ExpectError(dir_ / "txt", "missing camera 7");
  Write(dir_ / "txt" / "images.txt", "1 1 0 0 0 0 0 0 1 i1\n1.0 2.0 5\n");
  Write(dir_ / "txt" / "points3D.txt", "");
  ExpectError(dir_ / "txt", "inconsistent model");
}

}  // namespace
}  // namespace piazza
