#pragma once
// Little-endian binary files read and written as flat buffers: the COLMAP binary model and
// Piazza's checkpoints. A reader names the file and the field in every error, and rejects
// counts that cannot fit in the rest of the file, so corrupt input never triggers a huge
// allocation.

#include <bit>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>

#include "core/util/file.h"

namespace piazza {

static_assert(std::endian::native == std::endian::little, "big-endian hosts not supported");

class BinaryReader {
 public:
  explicit BinaryReader(const std::filesystem::path& path)
      : path_(path), data_(ReadFileToString(path)) {}

  template <typename T>
  T Read(const char* what) {
    T value;
    ReadBytes(&value, sizeof(T), what);
    return value;
  }

  void ReadBytes(void* out, size_t size, const char* what) {
    if (data_.size() - offset_ < size) {
      throw IoError(path_, std::string("truncated while reading ") + what + " at byte " +
                               std::to_string(offset_));
    }
    std::memcpy(out, data_.data() + offset_, size);
    offset_ += size;
  }

  std::string ReadString(const char* what) {
    const size_t end = data_.find('\0', offset_);
    if (end == std::string::npos) {
      throw IoError(path_, std::string("truncated while reading ") + what);
    }
    std::string value = data_.substr(offset_, end - offset_);
    offset_ = end + 1;
    return value;
  }

  // A count of items of at least `min_item_bytes` each that must fit in the rest of the file.
  uint64_t ReadCount(const char* what, size_t min_item_bytes) {
    const uint64_t count = Read<uint64_t>(what);
    if (min_item_bytes > 0 && count > (data_.size() - offset_) / min_item_bytes) {
      throw IoError(path_, std::string("corrupt or truncated: ") + what + " " +
                               std::to_string(count) + " does not fit in the file");
    }
    return count;
  }

  void ExpectEnd() const {
    if (offset_ != data_.size()) {
      throw IoError(path_, std::to_string(data_.size() - offset_) + " unexpected trailing bytes");
    }
  }

  const std::filesystem::path& path() const { return path_; }
  size_t remaining() const { return data_.size() - offset_; }

 private:
  std::filesystem::path path_;
  std::string data_;
  size_t offset_ = 0;
};

class BinaryWriter {
 public:
  template <typename T>
  void Write(T value) {
    buffer_.append(reinterpret_cast<const char*>(&value), sizeof(T));
  }
  void WriteBytes(const void* data, size_t size) {
    buffer_.append(static_cast<const char*>(data), size);
  }
  void WriteString(const std::string& value) {
    buffer_.append(value);
    buffer_.push_back('\0');
  }
  const std::string& buffer() const { return buffer_; }

 private:
  std::string buffer_;
};

}  // namespace piazza
