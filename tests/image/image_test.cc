// The JPEG/PNG codec against OpenCV's imgcodecs (the peer it replaces in the program), the
// video module, and module loading.

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <filesystem>
#include <random>
#include <string>

#include "core/capture/video.h"
#include "core/image/codec.h"
#include "core/image/image_header.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/module.h"

namespace piazza {
namespace {
namespace fs = std::filesystem;

// A textured colour image: smooth gradients, edges and noise, odd size (not a multiple of
// the JPEG block or of the reduction factors).
cv::Mat TestImage(int width = 333, int height = 211, unsigned seed = 3) {
  cv::Mat image(height, width, CV_8UC3);
  std::mt19937 random(seed);
  std::uniform_int_distribution<int> noise(-20, 20);
  for (int r = 0; r < height; ++r) {
    for (int c = 0; c < width; ++c) {
      const int checker = ((r / 17 + c / 23) % 2) * 90;
      image.at<cv::Vec3b>(r, c) =
          cv::Vec3b(cv::saturate_cast<uint8_t>(c * 255 / width + noise(random)),
                    cv::saturate_cast<uint8_t>(r * 255 / height + checker),
                    cv::saturate_cast<uint8_t>(128 + checker - noise(random)));
    }
  }
  return image;
}

cv::Mat OpenCvDecode(const std::vector<uint8_t>& bytes, int flags) {
  return cv::imdecode(
      cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<uint8_t*>(bytes.data())),
      flags);
}

double MaxDifference(const cv::Mat& a, const cv::Mat& b) {
  EXPECT_EQ(a.size(), b.size());
  EXPECT_EQ(a.type(), b.type());
  if (a.size() != b.size() || a.type() != b.type()) return 1e9;
  double max = 0;
  cv::Mat diff;
  cv::absdiff(a, b, diff);
  cv::minMaxLoc(diff.reshape(1), nullptr, &max);
  return max;
}

std::span<const uint8_t> Span(const std::vector<uint8_t>& bytes) {
  return {bytes.data(), bytes.size()};
}

TEST(ImageCodecTest, JpegDecodesAsOpenCvDecodesIt) {
  const cv::Mat image = TestImage();
  const std::vector<uint8_t> jpeg = EncodeJpeg(image, 92);
  ASSERT_EQ(SniffImageFormat(Span(jpeg)), ImageFormat::kJpeg);
  // Same library underneath (libjpeg-turbo, accurate DCT, fancy upsampling): same pixels.
  EXPECT_EQ(MaxDifference(DecodeImage(Span(jpeg)), OpenCvDecode(jpeg, cv::IMREAD_COLOR)), 0.0);
  EXPECT_EQ(MaxDifference(DecodeImage(Span(jpeg), {.grey = true}),
                          OpenCvDecode(jpeg, cv::IMREAD_GRAYSCALE)),
            0.0);
  // A 1/8 decode has OpenCV's reduced size and pixels.
  const cv::Mat small = DecodeImage(Span(jpeg), {.grey = true, .reduce = 8});
  EXPECT_EQ(small.cols, (image.cols + 7) / 8);
  EXPECT_EQ(small.rows, (image.rows + 7) / 8);
  EXPECT_EQ(MaxDifference(small, OpenCvDecode(jpeg, cv::IMREAD_REDUCED_GRAYSCALE_8)), 0.0);
  // What we encode is a faithful JPEG: OpenCV's encoder at the same quality is as close.
  std::vector<uint8_t> peer;
  cv::imencode(".jpg", image, peer, {cv::IMWRITE_JPEG_QUALITY, 92});
  const double ours =
      cv::norm(DecodeImage(Span(jpeg)), image, cv::NORM_L2) / std::sqrt(image.total());
  const double theirs =
      cv::norm(OpenCvDecode(peer, cv::IMREAD_COLOR), image, cv::NORM_L2) / std::sqrt(image.total());
  EXPECT_LT(ours, theirs * 1.02 + 0.01);
  EXPECT_LT(ours, 25.0);  // RMS error on an image with +-20 noise per pixel.
}

TEST(ImageCodecTest, PngRoundTripsExactlyAndReadsOpenCvFiles) {
  const cv::Mat image = TestImage(101, 67);
  const std::vector<uint8_t> png = EncodePng(image);
  ASSERT_EQ(SniffImageFormat(Span(png)), ImageFormat::kPng);
  EXPECT_EQ(MaxDifference(DecodeImage(Span(png)), image), 0.0);
  EXPECT_EQ(MaxDifference(OpenCvDecode(png, cv::IMREAD_COLOR), image), 0.0);
  // Grey, and colour with alpha written by OpenCV: alpha dropped as OpenCV drops it.
  cv::Mat grey;
  cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  EXPECT_EQ(MaxDifference(DecodeImage(Span(EncodePng(grey)), {.grey = true}), grey), 0.0);
  EXPECT_EQ(MaxDifference(DecodeImage(Span(EncodePng(grey))),
                          OpenCvDecode(EncodePng(grey), cv::IMREAD_COLOR)),
            0.0);
  cv::Mat bgra;
  cv::cvtColor(image, bgra, cv::COLOR_BGR2BGRA);
  for (int r = 0; r < bgra.rows; ++r) bgra.at<cv::Vec4b>(r, 5)[3] = 0;
  std::vector<uint8_t> with_alpha;
  ASSERT_TRUE(cv::imencode(".png", bgra, with_alpha));
  EXPECT_EQ(MaxDifference(DecodeImage(Span(with_alpha)), image), 0.0);
  // Grey from colour: the luma the engine computes from colour (cv::cvtColor), to rounding.
  cv::Mat luma;
  cv::cvtColor(image, luma, cv::COLOR_BGR2GRAY);
  EXPECT_LE(MaxDifference(DecodeImage(Span(png), {.grey = true}), luma), 1.0);
  // A reduced PNG decode has the reduced JPEG's size.
  const cv::Mat small = DecodeImage(Span(png), {.reduce = 4});
  EXPECT_EQ(small.cols, (image.cols + 3) / 4);
  EXPECT_EQ(small.rows, (image.rows + 3) / 4);
}

TEST(ImageCodecTest, BadInputIsRefusedWithTheFileName) {
  const std::vector<uint8_t> jpeg = EncodeJpeg(TestImage(), 90);
  const std::vector<uint8_t> png = EncodePng(TestImage(64, 48));
  const std::vector<uint8_t> bmp = {'B', 'M', 0, 0, 0, 0};
  try {
    DecodeImage(Span(bmp), {}, "frame.bmp");
    ADD_FAILURE() << "a BMP was decoded";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("frame.bmp"), std::string::npos) << e.what();
  }
  EXPECT_THROW(DecodeImage(std::span<const uint8_t>()), IoError);
  // Headers cut short.
  EXPECT_THROW(DecodeImage(Span(std::vector<uint8_t>(jpeg.begin(), jpeg.begin() + 40))), IoError);
  EXPECT_THROW(DecodeImage(Span(std::vector<uint8_t>(png.begin(), png.begin() + 40))), IoError);
  // Garbage after a valid start.
  std::vector<uint8_t> garbage(jpeg.begin(), jpeg.begin() + 3);
  garbage.resize(5000, 0x55);
  EXPECT_THROW(DecodeImage(Span(garbage)), IoError);
  // A JPEG cut after its header decodes (filled in grey), as libjpeg's tools do; its header
  // says it is incomplete, which is how the hub refuses it.
  const std::vector<uint8_t> cut(jpeg.begin(), jpeg.begin() + jpeg.size() / 3);
  const cv::Mat partial = DecodeImage(Span(cut));
  EXPECT_EQ(partial.cols, 333);
  const auto header =
      ReadImageHeader(std::string_view(reinterpret_cast<const char*>(cut.data()), cut.size()));
  ASSERT_TRUE(header);
  EXPECT_FALSE(header->complete);
  // Only 8-bit BGR or grey is encoded; reduce must be a JPEG factor.
  EXPECT_THROW(EncodeJpeg(cv::Mat(4, 4, CV_32FC1)), CheckError);
  EXPECT_THROW(EncodePng(cv::Mat()), CheckError);
  EXPECT_THROW(DecodeImage(Span(jpeg), {.reduce = 3}), CheckError);
}

TEST(ImageCodecTest, FilesAreWrittenByTheirExtension) {
  const fs::path dir =
      fs::temp_directory_path() / ("piazza_image_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const cv::Mat image = TestImage(80, 60);
  WriteImage(dir / "a.PNG", image);
  WriteImage(dir / "b.jpeg", image, 95);
  EXPECT_EQ(MaxDifference(ReadImage(dir / "a.PNG"), image), 0.0);
  EXPECT_LT(cv::norm(ReadImage(dir / "b.jpeg"), image, cv::NORM_INF), 80);
  EXPECT_EQ(cv::imread((dir / "b.jpeg").string()).cols, 80);
  EXPECT_THROW(WriteImage(dir / "c.tif", image), IoError);
  EXPECT_THROW(ReadImage(dir / "missing.jpg"), IoError);
  fs::remove_all(dir);
}

TEST(ModuleTest, AMissingModuleIsAnErrorNamingWhereItLooked) {
  try {
    ModuleSymbol("no_such_module", "anything");
    ADD_FAILURE() << "a missing module loaded";
  } catch (const IoError& e) {
    const std::string message = e.what();
    EXPECT_NE(message.find("libpiazza_no_such_module.so"), std::string::npos) << message;
    EXPECT_NE(message.find("not there"), std::string::npos) << message;
  }
  EXPECT_THROW(ModuleSymbol("video", "no_such_symbol"), IoError);
}

TEST(VideoModuleTest, AMotionJpegVideoIsWrittenAndReadBack) {
  const fs::path dir =
      fs::temp_directory_path() / ("piazza_video_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const fs::path path = dir / "phone.avi";
  {
    const auto writer = CreateMotionJpegVideo(path, 10.0, cv::Size(160, 120));
    for (int i = 0; i < 12; ++i) writer->Write(TestImage(160, 120, i));
  }
  const auto reader = OpenVideo(path);
  EXPECT_NEAR(reader->fps(), 10.0, 1e-6);
  cv::Mat frame;
  int count = 0;
  while (reader->Read(&frame)) {
    EXPECT_EQ(frame.size(), cv::Size(160, 120));
    // Each frame is the one written there (the frames differ in their noise), as a JPEG.
    const double own = cv::norm(frame, TestImage(160, 120, count), cv::NORM_L2);
    EXPECT_LT(own / std::sqrt(frame.total()), 25.0);
    EXPECT_LT(own, cv::norm(frame, TestImage(160, 120, count + 1), cv::NORM_L2));
    ++count;
  }
  EXPECT_EQ(count, 12);
  EXPECT_THROW(OpenVideo(dir / "missing.avi"), IoError);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace piazza
