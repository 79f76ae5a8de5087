#pragma once
// Subcommands of the `piazza` program. Each Register* adds a CLI11 subcommand whose callback
// does the work; errors are thrown (IoError, CheckError, CLI::Error) and turned into a
// message and a non-zero exit status by main().

#include <CLI/CLI.hpp>

#include <filesystem>
#include <string>

namespace piazza::app {

void RegisterVersionCommand(CLI::App& app);
void RegisterInfoCommand(CLI::App& app);
void RegisterConvertCommand(CLI::App& app);
void RegisterEvaluateCommand(CLI::App& app);
void RegisterSynthCommand(CLI::App& app);
void RegisterDemoCommand(CLI::App& app);
void RegisterReconstructCommand(CLI::App& app);
// dense (dense_command.cc); reconstruct --dense runs it after the sparse model.
struct DenseArgs {
  int max_image_size = 1600;
  int views = 5;
  int threads = 0;
};
// Adds PREFIXmax-image-size, PREFIXviews and PREFIXthreads.
void AddDenseOptions(CLI::App* command, DenseArgs* args, const std::string& prefix);
void RunDense(const std::filesystem::path& sparse, const std::filesystem::path& images,
              const std::filesystem::path& output, const DenseArgs& args);
void RegisterDenseCommand(CLI::App& app);
void RegisterMeshCommand(CLI::App& app);
// serve, user add, export (hub_commands.cc) and phone (phone_command.cc).
void RegisterHubCommands(CLI::App& app);
void RegisterPhoneCommand(CLI::App& app);
// align, compare, clean (compare_commands.cc).
void RegisterCompareCommands(CLI::App& app);

// The first line of a file holding a secret (a password), without the line end.
std::string ReadSecretFile(const std::filesystem::path& file);

void RegisterGuiCommand(CLI::App& app);

// The built-in default when `piazza` is started without a subcommand: the desktop app on
// the local data folder when there is a display, else the demo streamed through a loopback
// hub (RunHeadlessDemo).
int RunDefault();
int RunHeadlessDemo();

// The local data folder: $PIAZZA_DATA, else $XDG_DATA_HOME/piazza, else
// ~/.local/share/piazza.
std::filesystem::path DefaultDataDir();

}  // namespace piazza::app
