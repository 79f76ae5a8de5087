#pragma once
// `piazza gui` (and `piazza` with no arguments on a display): runs the desktop app.

#include <filesystem>
#include <string>

namespace piazza::ui {

struct GuiOptions {
  std::filesystem::path data_dir;    // The hub's data folder.
  std::string listen;                // ADDRESS:PORT for the hub (empty: the saved setting).
  bool start_hub = false;            // Start the hub's server at once.
  bool demo = false;                 // Run the demo at once (starts the hub).
  std::filesystem::path model_dir;   // A reconstruction folder to show (--job).
  std::filesystem::path cloud;       // A cloud (PLY, LAS, text) for the Dense pane.
  std::filesystem::path reference;   // A reference survey shown beside the Dense pane.
  std::filesystem::path deviation;   // An M3C2 result for the Deviation pane.
  std::filesystem::path screenshot;  // Save the window here and quit ...
  double after_seconds = 2.0;        // ... after this long.
  bool remember = true;              // Use the saved settings (QSettings).
  int dense_max_image_size = 1600;   // Longer side of the images depth maps are computed on.
};

// Runs the application until its window closes or SIGINT/SIGTERM arrives; returns the exit
// status. `argc`/`argv` go to QApplication (Qt's own options).
int RunGui(int argc, char** argv, const GuiOptions& options);

}  // namespace piazza::ui
