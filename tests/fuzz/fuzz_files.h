#pragma once
// What the file-reader fuzz targets share: a scratch folder of this process's own (the
// readers take paths, so each input is written to a file first) and the rule that a reader
// may refuse an input only with an IoError. Anything else escaping (a CheckError from a
// reader's own consistency check, std::out_of_range, std::bad_alloc...) is a bug and reaches
// libFuzzer as a crash.

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>

namespace piazza::fuzz {

// Under $TMPDIR: libFuzzer ends without running exit handlers, so whoever runs a target
// points TMPDIR at a folder it removes afterwards (packaging/test.sh does).
inline const std::filesystem::path& ScratchDir() {
  static const std::filesystem::path dir = [] {
    std::string pattern = (std::filesystem::temp_directory_path() / "piazza_fuzz_XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) std::abort();
    return std::filesystem::path(pattern);
  }();
  return dir;
}

inline void WriteInput(const std::filesystem::path& path, std::string_view bytes) {
  std::FILE* file = std::fopen(path.c_str(), "wb");
  if (file == nullptr) std::abort();
  if (!bytes.empty() && std::fwrite(bytes.data(), 1, bytes.size(), file) != bytes.size()) {
    std::abort();
  }
  std::fclose(file);
}

inline std::string_view AsText(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

}  // namespace piazza::fuzz
