#pragma once
// Logging goes through spdlog. Modules call spdlog::info/warn/error directly; this header
// configures the process-wide default logger once.

#include <spdlog/spdlog.h>

#include <string_view>

namespace piazza {

// Configures the default logger: messages go to stderr with a time stamp and level.
// `level` is one of trace, debug, info, warn, error, off; unknown names throw CheckError.
void InitLogging(std::string_view level = "info");

}  // namespace piazza
