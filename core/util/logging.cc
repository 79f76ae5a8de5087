#include "core/util/logging.h"

#include <spdlog/sinks/stdout_color_sinks.h>

#include <string>

#include "core/util/check.h"

namespace piazza {

void InitLogging(std::string_view level) {
  const spdlog::level::level_enum parsed = spdlog::level::from_str(std::string(level));
  PZ_CHECK(parsed != spdlog::level::off || level == "off") << "unknown log level '" << level << "'";
  auto logger = spdlog::stderr_color_mt("piazza");
  logger->set_pattern("%H:%M:%S.%e %^%l%$ %v");
  logger->set_level(parsed);
  spdlog::set_default_logger(logger);
}

}  // namespace piazza
