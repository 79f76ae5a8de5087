#include "core/util/file.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>

namespace piazza {

std::string ReadFileToString(const std::filesystem::path& path) {
  std::ifstream file(path, std::ios::binary);
  if (!file) throw IoError(path, std::string("cannot open: ") + std::strerror(errno));
  std::ostringstream buffer;
  buffer << file.rdbuf();
  if (file.bad()) throw IoError(path, "read failed");
  return std::move(buffer).str();
}

void WriteFileAtomic(const std::filesystem::path& path, std::string_view contents, unsigned mode) {
  std::random_device random;
  const std::filesystem::path temp =
      path.string() + ".tmp" + std::to_string(random() % 1000000u) + std::to_string(::getpid());
  const int fd =
      ::open(temp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, static_cast<mode_t>(mode));
  if (fd >= 0) ::fchmod(fd, static_cast<mode_t>(mode));  // Whatever the umask.
  if (fd < 0) {
    const int error = errno;
    throw IoError(path, std::string("cannot create: ") + std::strerror(error), error);
  }
  size_t written = 0;
  while (written < contents.size()) {
    const ssize_t n = ::write(fd, contents.data() + written, contents.size() - written);
    if (n < 0) {
      if (errno == EINTR) continue;
      const int error = errno;
      ::close(fd);
      std::error_code ignored;
      std::filesystem::remove(temp, ignored);
      throw IoError(path, std::string("write failed: ") + std::strerror(error), error);
    }
    written += static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    const int error = errno;
    std::error_code ignored;
    std::filesystem::remove(temp, ignored);
    throw IoError(path, std::string("flush failed: ") + std::strerror(error), error);
  }
  std::error_code error;
  std::filesystem::rename(temp, path, error);
  if (error) {
    std::filesystem::remove(temp);
    throw IoError(path, "rename failed: " + error.message());
  }
  const std::filesystem::path parent = path.has_parent_path() ? path.parent_path() : ".";
  const int dir = ::open(parent.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dir >= 0) {
    ::fsync(dir);
    ::close(dir);
  }
}

void EnsureDirectory(const std::filesystem::path& dir) {
  std::error_code error;
  std::filesystem::create_directories(dir, error);
  if (error || !std::filesystem::is_directory(dir)) {
    throw IoError(dir, "cannot create directory" + (error ? ": " + error.message() : ""),
                  error.value());
  }
}

FileLock::FileLock(const std::filesystem::path& path) {
  fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0600);
  if (fd_ < 0)
    throw IoError(path, std::string("cannot open the lock file: ") + std::strerror(errno));
  if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    char holder[32] = {0};
    const ssize_t n = ::pread(fd_, holder, sizeof(holder) - 1, 0);
    ::close(fd_);
    fd_ = -1;
    if (error == EWOULDBLOCK) {
      std::string pid = n > 0 ? std::string(holder, static_cast<size_t>(n)) : std::string();
      while (!pid.empty() && (pid.back() == '\n' || pid.back() == ' ')) pid.pop_back();
      throw IoError(path, "in use by another Piazza process" +
                              (pid.empty() ? std::string() : " (pid " + pid + ")") +
                              "; stop it first or use another data folder");
    }
    throw IoError(path, std::string("cannot lock: ") + std::strerror(error));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd_, 0) != 0 || ::pwrite(fd_, pid.data(), pid.size(), 0) < 0) {
    // The lock holds all the same; only the message for a second process is poorer.
  }
}

FileLock::~FileLock() {
  if (fd_ >= 0) ::close(fd_);  // Releases the lock.
}

}  // namespace piazza
