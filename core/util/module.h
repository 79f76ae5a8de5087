#pragma once
// Parts of the program that only some commands need, and that bring many shared libraries
// (the desktop app's Qt and VTK, OpenCV's video I/O with FFmpeg and GStreamer), are built
// as modules, libpiazza_<name>.so, and loaded when first used: every other command starts
// without loading those libraries (docs/benchmarks.md, "Start-up").
//
// A module is looked for in $PIAZZA_MODULE_DIR when set, else beside the running program
// (the build tree), else in ../lib/piazza from it (an installed program: /usr/bin/piazza and
// /usr/lib/piazza/).

#include <filesystem>
#include <string>
#include <vector>

namespace piazza {

// The places libpiazza_<name>.so is looked for, in order.
std::vector<std::filesystem::path> ModuleSearchPath(const std::string& name);

// The address of `symbol` in module `name`, loading it once (it stays loaded). Throws
// IoError naming the places it looked and the loader's message when the module or the
// symbol is missing.
void* ModuleSymbol(const std::string& name, const char* symbol);

// Calls a module's function: ModuleFunction<int(int)>("gui", "piazza_run_gui")(...).
template <typename Signature>
Signature* ModuleFunction(const std::string& name, const char* symbol) {
  return reinterpret_cast<Signature*>(ModuleSymbol(name, symbol));
}

}  // namespace piazza
