// The `piazza` program: one executable with a subcommand per task. Thin: it parses options
// and calls the core; every subcommand has --help.

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cstdio>
#include <exception>
#include <thread>

#ifdef __GLIBC__
#include <malloc.h>
#endif

#include "app/commands.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "core/util/progress.h"

namespace {

// The engine allocates and frees image-sized buffers for every frame (SIFT's scale space of
// a 1280 x 720 frame is tens of megabytes). glibc serves such blocks with mmap and gives
// them back at once, so every frame pays the page faults of fresh zeroed memory again:
// about half of SIFT's time in the pipeline. Keep them in the heap and keep freed memory
// (up to 1 GiB) for the next frame. docs/benchmarks.md has the measurement.
//
// glibc gives each thread that allocates while the others hold their arenas a new arena, up
// to 8 per core; a hub runs dozens of threads (workers, job runtimes, io, the engine's pool),
// and the memory each arena freed stays in it. One arena per core (at least two) kept the
// hub's resident set a fifth lower in a soak at no measurable cost in time
// (docs/benchmarks.md, "Soak: arenas").
void TuneAllocator() {
#ifdef __GLIBC__
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  mallopt(M_TOP_PAD, 256 << 20);
  mallopt(M_ARENA_MAX, static_cast<int>(std::max(2u, std::thread::hardware_concurrency())));
#endif
}

}  // namespace

int main(int argc, char** argv) {
  TuneAllocator();
  CLI::App app{"Piazza: collaborative 3D reconstruction from phones", "piazza"};
  std::string log_level = "info";
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")
      ->capture_default_str();
  app.require_subcommand(0, 1);
  piazza::app::RegisterVersionCommand(app);
  piazza::app::RegisterInfoCommand(app);
  piazza::app::RegisterConvertCommand(app);
  piazza::app::RegisterEvaluateCommand(app);
  piazza::app::RegisterSynthCommand(app);
  piazza::app::RegisterDemoCommand(app);
  piazza::app::RegisterReconstructCommand(app);
  piazza::app::RegisterDenseCommand(app);
  piazza::app::RegisterMeshCommand(app);
  piazza::app::RegisterHubCommands(app);
  piazza::app::RegisterPhoneCommand(app);
  piazza::app::RegisterCompareCommands(app);
  piazza::app::RegisterGuiCommand(app);
  app.parse_complete_callback([&] { piazza::InitLogging(log_level); });
  try {
    app.parse(argc, argv);
    if (app.get_subcommands().empty()) return piazza::app::RunDefault();
    return 0;
  } catch (const CLI::ParseError& error) {
    return app.exit(error);
  } catch (const piazza::Cancelled& error) {
    std::fprintf(stderr, "piazza: %s\n", error.what());
    return 130;
  } catch (const piazza::IoError& error) {
    std::fprintf(stderr, "piazza: error: %s\n", error.what());
    return 1;
  } catch (const std::exception& error) {
    std::fprintf(stderr, "piazza: error: %s\n", error.what());
    return 1;
  }
}
