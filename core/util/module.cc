#include "core/util/module.h"

#include <dlfcn.h>

#include <cstdlib>
#include <map>
#include <mutex>

#include "core/util/file.h"

namespace piazza {
namespace fs = std::filesystem;

std::vector<fs::path> ModuleSearchPath(const std::string& name) {
  const std::string file = "libpiazza_" + name + ".so";
  std::vector<fs::path> places;
  if (const char* dir = std::getenv("PIAZZA_MODULE_DIR"); dir != nullptr && *dir != '\0') {
    places.push_back(fs::path(dir) / file);
  }
  std::error_code error;
  const fs::path program = fs::read_symlink("/proc/self/exe", error);
  if (!error) {
    places.push_back(program.parent_path() / file);
    places.push_back(program.parent_path().parent_path() / "lib" / "piazza" / file);
  }
  return places;
}

void* ModuleSymbol(const std::string& name, const char* symbol) {
  static std::mutex mutex;
  static std::map<std::string, void*> handles;
  const std::lock_guard lock(mutex);
  void*& handle = handles[name];
  std::string tried;
  if (handle == nullptr) {
    for (const fs::path& place : ModuleSearchPath(name)) {
      std::error_code error;
      if (!fs::exists(place, error)) {
        tried += "\n  " + place.string() + ": not there";
        continue;
      }
      handle = dlopen(place.c_str(), RTLD_NOW | RTLD_LOCAL);
      if (handle != nullptr) break;
      const char* message = dlerror();
      tried += "\n  " + place.string() + ": " + (message != nullptr ? message : "cannot load");
    }
  }
  if (handle == nullptr) {
    throw IoError("libpiazza_" + name + ".so",
                  "this command needs Piazza's " + name + " module, which did not load:" + tried);
  }
  dlerror();
  void* address = dlsym(handle, symbol);
  if (address == nullptr) {
    const char* message = dlerror();
    throw IoError(
        "libpiazza_" + name + ".so",
        std::string("has no ") + symbol + (message != nullptr ? ": " + std::string(message) : ""));
  }
  return address;
}

}  // namespace piazza
