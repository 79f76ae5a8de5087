#include "core/util/check.h"

#include <filesystem>

namespace piazza::internal {

CheckFailure::CheckFailure(const char* file, int line, const char* condition) {
  message_ << std::filesystem::path(file).filename().string() << ":" << line
           << ": check failed: " << condition << " ";
}

CheckFailure::~CheckFailure() noexcept(false) { throw CheckError(message_.str()); }

}  // namespace piazza::internal
