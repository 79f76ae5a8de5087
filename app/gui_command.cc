// piazza gui, and the built-in default: the desktop app.

#include <cstdlib>

#include "app/commands.h"
#include "core/util/module.h"
#include "ui/gui.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

// The desktop app is the module libpiazza_gui.so (ui/gui_module.cc): only this command loads
// Qt and VTK.
int RunDesktop(const ui::GuiOptions& options) {
  // Qt's own options are not passed on: the program name is enough for QApplication.
  static char name[] = "piazza";
  static char* argv[] = {name, nullptr};
  using RunGuiFunction = int(int, char**, const ui::GuiOptions*);
  return ModuleFunction<RunGuiFunction>("gui", "piazza_run_gui")(1, argv, &options);
}

bool HasDisplay() {
  const char* x11 = std::getenv("DISPLAY");
  const char* wayland = std::getenv("WAYLAND_DISPLAY");
  return (x11 != nullptr && *x11 != '\0') || (wayland != nullptr && *wayland != '\0');
}

}  // namespace

void RegisterGuiCommand(CLI::App& app) {
  auto options = std::make_shared<ui::GuiOptions>();
  options->data_dir = DefaultDataDir();
  CLI::App* command = app.add_subcommand("gui", "The desktop hub: live model, phones, demo");
  command->add_option("--data", options->data_dir, "Data folder of the hub")->capture_default_str();
  command->add_option("--listen", options->listen,
                      "ADDRESS:PORT of the hub (default: the saved one)");
  command->add_flag("--start-hub", options->start_hub, "Start the hub's server at once");
  command
      ->add_option("--dense-max-image-size", options->dense_max_image_size,
                   "Longer side of the images depth maps are computed on, pixels")
      ->capture_default_str()
      ->check(CLI::Range(64, 16384));
  command->add_flag("--demo", options->demo,
                    "Run the demo at once: three virtual phones stream into job 'demo'");
  command
      ->add_option("--job", options->model_dir,
                   "Show a reconstruction folder (a COLMAP model in DIR or DIR/sparse)")
      ->check(CLI::ExistingDirectory);
  command->add_option("--cloud", options->cloud, "Show a cloud (PLY, LAS, text) in the Dense pane")
      ->check(CLI::ExistingFile);
  command
      ->add_option("--reference", options->reference,
                   "Show a reference survey beside the Dense pane (for picking alignment pairs)")
      ->check(CLI::ExistingFile);
  command
      ->add_option("--deviation", options->deviation,
                   "Show an M3C2 result (from `piazza compare`) in the Deviation pane")
      ->check(CLI::ExistingFile);
  command->add_option("--screenshot", options->screenshot,
                      "Save the window to FILE (PNG) and quit");
  command->add_option("--after-seconds", options->after_seconds, "Delay before the screenshot")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 3600.0));
  command->add_flag(
      "--no-settings", [options](int64_t) { options->remember = false; },
      "Ignore and keep the saved window and hub settings");
  command->callback([options] {
    if (!HasDisplay()) {
      throw CLI::ValidationError("gui",
                                 "no display (DISPLAY is not set); run it under X, or "
                                 "xvfb-run for a screenshot");
    }
    if (const int status = RunDesktop(*options)) throw CLI::RuntimeError(status);
  });
}

int RunDefault() {
  if (!HasDisplay()) return RunHeadlessDemo();
  ui::GuiOptions options;
  options.data_dir = DefaultDataDir();
  return RunDesktop(options);
}

}  // namespace piazza::app
