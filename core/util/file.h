#pragma once
// File helpers shared by the readers and writers.

#include <filesystem>
#include <stdexcept>
#include <string>
#include <string_view>

namespace piazza {

// A file that cannot be read or written, or whose content is malformed. what() names the
// file and what is wrong, e.g. "model/cameras.bin: truncated after 3 of 5 cameras".
class IoError : public std::runtime_error {
 public:
  // `error_number`: the errno of the failed call (ENOSPC: the disk is full), 0 when none.
  IoError(const std::filesystem::path& path, std::string_view message, int error_number = 0)
      : std::runtime_error(path.string() + ": " + std::string(message)),
        path_(path),
        error_number_(error_number) {}
  const std::filesystem::path& path() const { return path_; }
  int error_number() const { return error_number_; }

 private:
  std::filesystem::path path_;
  int error_number_ = 0;
};

// Reads a whole file; throws IoError when it cannot be opened or read.
std::string ReadFileToString(const std::filesystem::path& path);

// Writes `contents` to a temporary file beside `path`, flushes it to disk (fsync) and
// renames it over `path`, so readers see either the old or the new file, never a partial
// one; then the folder is flushed too, so the new name survives a power cut. `mode` is the
// new file's permission bits (e.g. 0600 for a private key). Throws IoError on failure (the
// temporary is removed).
void WriteFileAtomic(const std::filesystem::path& path, std::string_view contents,
                     unsigned mode = 0644);

// Creates `dir` and its parents if needed; throws IoError if that fails or `dir` is a file.
void EnsureDirectory(const std::filesystem::path& dir);

// An exclusive advisory lock (flock) on the file `path`, held while the object lives; the
// file then holds the holder's process id. Throws IoError naming the file, and the holder's
// pid when it is known, when another process (or another lock in this one) holds it. The
// kernel drops the lock when the process dies, so a crash never leaves a folder locked.
class FileLock {
 public:
  explicit FileLock(const std::filesystem::path& path);
  ~FileLock();
  FileLock(const FileLock&) = delete;
  FileLock& operator=(const FileLock&) = delete;

 private:
  int fd_ = -1;
};

}  // namespace piazza
