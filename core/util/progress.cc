#include "core/util/progress.h"

#include <chrono>
#include <cstdio>

namespace piazza {

void Progress::BeginStage(const std::string& stage, size_t total) const {
  std::lock_guard lock(mutex_);
  current_ = ProgressEvent{stage, 0, total, false};
  Emit(false);
}

void Progress::Advance(size_t steps) const {
  std::lock_guard lock(mutex_);
  current_.done += steps;
  Emit(false);
}

void Progress::EndStage() const {
  std::lock_guard lock(mutex_);
  if (current_.total > 0) current_.done = current_.total;
  Emit(true);
}

void Progress::Emit(bool finished) const {
  if (!callback_) return;
  ProgressEvent event = current_;
  event.finished = finished;
  callback_(event);
}

ProgressCallback MakeConsoleProgress(double min_interval_seconds) {
  using Clock = std::chrono::steady_clock;
  auto last = std::make_shared<Clock::time_point>();
  return [last, min_interval_seconds](const ProgressEvent& event) {
    const auto now = Clock::now();
    const bool due = std::chrono::duration<double>(now - *last).count() >= min_interval_seconds;
    if (!event.finished && !due) return;
    *last = now;
    if (event.total > 0) {
      std::fprintf(stderr, "%s: %zu/%zu (%.0f%%)%s\n", event.stage.c_str(), event.done, event.total,
                   100.0 * static_cast<double>(event.done) / event.total,
                   event.finished ? " done" : "");
    } else {
      std::fprintf(stderr, "%s: %zu%s\n", event.stage.c_str(), event.done,
                   event.finished ? " done" : "");
    }
  };
}

}  // namespace piazza
