#include "core/image/codec.h"

#include <png.h>
#include <turbojpeg.h>

#include <algorithm>
#include <cstring>
#include <memory>

#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

// TurboJPEG handles, freed on every path.
struct TjHandle {
  tjhandle handle;
  explicit TjHandle(tjhandle h) : handle(h) {}
  ~TjHandle() {
    if (handle != nullptr) tjDestroy(handle);
  }
  TjHandle(const TjHandle&) = delete;
  TjHandle& operator=(const TjHandle&) = delete;
};

std::string TjError(tjhandle handle) {
  const char* text = tjGetErrorStr2(handle);
  return text != nullptr ? text : "unknown error";
}

// The largest scaling factor TurboJPEG offers that is at most 1/reduce.
tjscalingfactor ScalingFor(int reduce) {
  int count = 0;
  const tjscalingfactor* factors = tjGetScalingFactors(&count);
  tjscalingfactor best{1, 1};
  double best_value = 0.0;
  for (int i = 0; factors != nullptr && i < count; ++i) {
    const double value = static_cast<double>(factors[i].num) / factors[i].denom;
    if (value <= 1.0 / reduce + 1e-9 && value > best_value) {
      best = factors[i];
      best_value = value;
    }
  }
  return best;
}

cv::Mat DecodeJpeg(std::span<const uint8_t> bytes, const DecodeOptions& options,
                   const std::filesystem::path& name) {
  TjHandle tj(tjInitDecompress());
  if (tj.handle == nullptr) throw IoError(name, "cannot start the JPEG decoder");
  int width = 0, height = 0, subsampling = 0, colorspace = 0;
  if (tjDecompressHeader3(tj.handle, bytes.data(), static_cast<unsigned long>(bytes.size()), &width,
                          &height, &subsampling, &colorspace) != 0) {
    throw IoError(name, "not a readable JPEG: " + TjError(tj.handle));
  }
  if (colorspace == TJCS_CMYK || colorspace == TJCS_YCCK) {
    throw IoError(name, "a CMYK JPEG; Piazza reads RGB and grey JPEGs");
  }
  const tjscalingfactor scale = ScalingFor(options.reduce);
  const int out_width = TJSCALED(width, scale);
  const int out_height = TJSCALED(height, scale);
  cv::Mat image(out_height, out_width, options.grey ? CV_8UC1 : CV_8UC3);
  const int format = options.grey ? TJPF_GRAY : TJPF_BGR;
  if (tjDecompress2(tj.handle, bytes.data(), static_cast<unsigned long>(bytes.size()), image.data,
                    out_width, static_cast<int>(image.step[0]), out_height, format,
                    TJFLAG_ACCURATEDCT) != 0 &&
      tjGetErrorCode(tj.handle) == TJERR_FATAL) {
    // Warnings (a file cut short, corrupt data the decoder skipped) leave a filled image, as
    // libjpeg's own tools do; a fatal error leaves none.
    throw IoError(name, "the JPEG does not decode: " + TjError(tj.handle));
  }
  return image;
}

cv::Mat DecodePng(std::span<const uint8_t> bytes, const DecodeOptions& options,
                  const std::filesystem::path& name) {
  png_image png;
  std::memset(&png, 0, sizeof(png));
  png.version = PNG_IMAGE_VERSION;
  if (png_image_begin_read_from_memory(&png, bytes.data(), bytes.size()) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    throw IoError(name, "not a readable PNG: " + message);
  }
  // Read as 8-bit samples of the file's own kind (colour or grey). Alpha is read and then
  // dropped, as OpenCV reads PNGs (8-bit samples come from libpng un-premultiplied). libpng
  // converts 16-bit samples to 8-bit sRGB, taking a file without gamma information as linear.
  const bool has_alpha = (png.format & PNG_FORMAT_FLAG_ALPHA) != 0;
  const bool has_colour = (png.format & PNG_FORMAT_FLAG_COLOR) != 0;
  png.format = has_colour ? (has_alpha ? PNG_FORMAT_BGRA : PNG_FORMAT_BGR)
                          : (has_alpha ? PNG_FORMAT_GA : PNG_FORMAT_GRAY);
  const int channels = static_cast<int>(PNG_IMAGE_SAMPLE_CHANNELS(png.format));
  if (png.width == 0 || png.height == 0 || png.width > (1u << 30) / png.height) {
    png_image_free(&png);
    throw IoError(name, "the PNG claims an impossible size");
  }
  cv::Mat pixels(static_cast<int>(png.height), static_cast<int>(png.width), CV_8UC(channels));
  if (png_image_finish_read(&png, nullptr, pixels.data, static_cast<png_int_32>(pixels.step[0]),
                            nullptr) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    throw IoError(name, "the PNG does not decode: " + message);
  }
  png_image_free(&png);
  cv::Mat image;
  if (options.grey) {
    if (channels == 1) {
      image = pixels;
    } else {
      cv::Mat grey(pixels.rows, pixels.cols, CV_8UC1);
      // ITU-R BT.601 luma, as OpenCV's colour conversion and libjpeg compute it.
      for (int r = 0; r < pixels.rows; ++r) {
        const uint8_t* in = pixels.ptr<uint8_t>(r);
        uint8_t* out = grey.ptr<uint8_t>(r);
        for (int c = 0; c < pixels.cols; ++c, in += channels) {
          const int value =
              channels >= 3 ? (in[0] * 1868 + in[1] * 9617 + in[2] * 4899 + 8192) >> 14 : in[0];
          out[c] = static_cast<uint8_t>(value);
        }
      }
      image = grey;
    }
  } else if (channels == 3) {
    image = pixels;
  } else {
    image.create(pixels.rows, pixels.cols, CV_8UC3);
    for (int r = 0; r < pixels.rows; ++r) {
      const uint8_t* in = pixels.ptr<uint8_t>(r);
      uint8_t* out = image.ptr<uint8_t>(r);
      for (int c = 0; c < pixels.cols; ++c, in += channels, out += 3) {
        if (channels >= 3) {
          std::memcpy(out, in, 3);
        } else {
          out[0] = out[1] = out[2] = in[0];
        }
      }
    }
  }
  if (options.reduce > 1) {
    // Box average over reduce x reduce blocks (the size a reduced JPEG decode gives).
    const int f = options.reduce;
    const int rows = (image.rows + f - 1) / f, cols = (image.cols + f - 1) / f;
    const int ch = image.channels();
    cv::Mat small(rows, cols, image.type());
    for (int r = 0; r < rows; ++r) {
      for (int c = 0; c < cols; ++c) {
        for (int k = 0; k < ch; ++k) {
          int sum = 0, count = 0;
          for (int y = r * f; y < std::min(image.rows, (r + 1) * f); ++y) {
            const uint8_t* row = image.ptr<uint8_t>(y);
            for (int x = c * f; x < std::min(image.cols, (c + 1) * f); ++x) {
              sum += row[x * ch + k];
              ++count;
            }
          }
          small.ptr<uint8_t>(r)[c * ch + k] = static_cast<uint8_t>((sum + count / 2) / count);
        }
      }
    }
    image = small;
  }
  return image;
}

void CheckEncodable(const cv::Mat& image) {
  PZ_CHECK(!image.empty()) << "cannot encode an empty image";
  PZ_CHECK(image.type() == CV_8UC3 || image.type() == CV_8UC1)
      << "images are encoded from 8-bit BGR or grey, not OpenCV type " << image.type();
}

}  // namespace

std::optional<ImageFormat> SniffImageFormat(std::span<const uint8_t> bytes) {
  static constexpr uint8_t kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() >= 3 && bytes[0] == 0xff && bytes[1] == 0xd8 && bytes[2] == 0xff) {
    return ImageFormat::kJpeg;
  }
  if (bytes.size() >= 8 && std::memcmp(bytes.data(), kPng, 8) == 0) return ImageFormat::kPng;
  return std::nullopt;
}

cv::Mat DecodeImage(std::span<const uint8_t> bytes, const DecodeOptions& options,
                    const std::filesystem::path& name) {
  PZ_CHECK(options.reduce == 1 || options.reduce == 2 || options.reduce == 4 || options.reduce == 8)
      << "reduce must be 1, 2, 4 or 8, not " << options.reduce;
  const std::optional<ImageFormat> format = SniffImageFormat(bytes);
  if (!format) throw IoError(name, "neither a JPEG nor a PNG image");
  return *format == ImageFormat::kJpeg ? DecodeJpeg(bytes, options, name)
                                       : DecodePng(bytes, options, name);
}

cv::Mat DecodeImage(const std::string& bytes, const DecodeOptions& options,
                    const std::filesystem::path& name) {
  return DecodeImage(
      std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size()),
      options, name);
}

cv::Mat ReadImage(const std::filesystem::path& path, const DecodeOptions& options) {
  return DecodeImage(ReadFileToString(path), options, path);
}

std::vector<uint8_t> EncodeJpeg(const cv::Mat& image, int quality) {
  CheckEncodable(image);
  PZ_CHECK(quality >= 1 && quality <= 100) << "JPEG quality must be 1-100, not " << quality;
  TjHandle tj(tjInitCompress());
  PZ_CHECK(tj.handle != nullptr) << "cannot start the JPEG encoder";
  unsigned char* buffer = nullptr;
  unsigned long size = 0;
  const bool grey = image.channels() == 1;
  const int status = tjCompress2(tj.handle, image.data, image.cols, static_cast<int>(image.step[0]),
                                 image.rows, grey ? TJPF_GRAY : TJPF_BGR, &buffer, &size,
                                 grey ? TJSAMP_GRAY : TJSAMP_420, quality, TJFLAG_ACCURATEDCT);
  std::unique_ptr<unsigned char, decltype(&tjFree)> owned(buffer, &tjFree);
  PZ_CHECK(status == 0) << "JPEG encoding failed: " << TjError(tj.handle);
  return std::vector<uint8_t>(buffer, buffer + size);
}

std::vector<uint8_t> EncodePng(const cv::Mat& image) {
  CheckEncodable(image);
  png_image png;
  std::memset(&png, 0, sizeof(png));
  png.version = PNG_IMAGE_VERSION;
  png.width = static_cast<png_uint_32>(image.cols);
  png.height = static_cast<png_uint_32>(image.rows);
  png.format = image.channels() == 1 ? PNG_FORMAT_GRAY : PNG_FORMAT_BGR;
  png_alloc_size_t size = 0;
  const auto stride = static_cast<png_int_32>(image.step[0]);
  PZ_CHECK(png_image_write_to_memory(&png, nullptr, &size, 0, image.data, stride, nullptr) != 0)
      << "PNG encoding failed: " << png.message;
  std::vector<uint8_t> bytes(size);
  PZ_CHECK(png_image_write_to_memory(&png, bytes.data(), &size, 0, image.data, stride, nullptr) !=
           0)
      << "PNG encoding failed: " << png.message;
  bytes.resize(size);
  return bytes;
}

std::optional<ImageFormat> FormatOfExtension(const std::filesystem::path& path) {
  std::string extension = path.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (extension == ".jpg" || extension == ".jpeg") return ImageFormat::kJpeg;
  if (extension == ".png") return ImageFormat::kPng;
  return std::nullopt;
}

void WriteImage(const std::filesystem::path& path, const cv::Mat& image, int jpeg_quality) {
  const std::optional<ImageFormat> format = FormatOfExtension(path);
  if (!format) throw IoError(path, "Piazza writes images as .jpg or .png only");
  const std::vector<uint8_t> bytes =
      *format == ImageFormat::kJpeg ? EncodeJpeg(image, jpeg_quality) : EncodePng(image);
  WriteFileAtomic(path,
                  std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
}

}  // namespace piazza
