// libpiazza_gui.so: the desktop app as a module (core/util/module.h), so that the commands
// without a window start without loading Qt and VTK. `piazza gui` calls this.

#include "ui/gui.h"

extern "C" __attribute__((visibility("default"))) int piazza_run_gui(
    int argc, char** argv, const piazza::ui::GuiOptions* options) {
  return piazza::ui::RunGui(argc, argv, *options);
}
