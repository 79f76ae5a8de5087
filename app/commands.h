#pragma once
// Subcommands of the `piazza` program. Each Register* adds a CLI11 subcommand whose callback
// does the work; errors are thrown (IoError, CheckError, CLI::Error) and turned into a
// message and a non-zero exit status by main().

#include <CLI/CLI.hpp>

#include <filesystem>

namespace piazza::app {

void RegisterVersionCommand(CLI::App& app);
void RegisterInfoCommand(CLI::App& app);
void RegisterConvertCommand(CLI::App& app);
void RegisterSynthCommand(CLI::App& app);
void RegisterDemoCommand(CLI::App& app);
void RegisterReconstructCommand(CLI::App& app);

// Runs the built-in default (the demo) when `piazza` is started without a subcommand.
int RunDefault();

// The local data folder: $PIAZZA_DATA, else $XDG_DATA_HOME/piazza, else
// ~/.local/share/piazza.
std::filesystem::path DefaultDataDir();

}  // namespace piazza::app
