#pragma once
// Locations of the shared datasets for tests. PIAZZA_DATASETS is set by CTest (see
// cmake/PiazzaTargets.cmake); a test that needs a dataset skips when it is absent.

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>

namespace piazza::testing {

inline std::filesystem::path DatasetsDir() {
  const char* dir = std::getenv("PIAZZA_DATASETS");
  return dir ? std::filesystem::path(dir) : std::filesystem::path("../shared/datasets");
}

// A fresh, empty folder under the system temp directory.
inline std::filesystem::path FreshTempDir(const std::string& name) {
  // The process id keeps tests that CTest runs in parallel apart.
  const auto dir = std::filesystem::temp_directory_path() /
                   ("piazza_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

}  // namespace piazza::testing

#define PIAZZA_SKIP_WITHOUT(path)                                                          \
  if (!std::filesystem::exists(path)) {                                                    \
    GTEST_SKIP() << "dataset not found: " << (path) << " (tests read ../shared/datasets)"; \
  }
