#pragma once
// Progress reporting and cooperative cancellation for long operations. Every long
// operation takes a `const Progress&`; it reports stages and steps and calls
// ThrowIfCancelled() at safe points. Thread-safe: steps may be reported from workers.

#include <atomic>
#include <functional>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>

namespace piazza {

// Thrown by Progress::ThrowIfCancelled() when the operation was cancelled.
class Cancelled : public std::runtime_error {
 public:
  Cancelled() : std::runtime_error("operation cancelled") {}
};

// A shared flag; copies refer to the same flag. Cancel() may be called from any thread.
class CancelToken {
 public:
  CancelToken() : flag_(std::make_shared<std::atomic<bool>>(false)) {}
  void Cancel() const { flag_->store(true); }
  bool IsCancelled() const { return flag_->load(); }

 private:
  std::shared_ptr<std::atomic<bool>> flag_;
};

struct ProgressEvent {
  std::string stage;      // Human-readable name of the current stage, e.g. "rendering".
  size_t done = 0;        // Steps finished in this stage.
  size_t total = 0;       // Steps in this stage; 0 when unknown.
  bool finished = false;  // True once for the last event of a stage.
};

using ProgressCallback = std::function<void(const ProgressEvent&)>;

class Progress {
 public:
  // A progress that reports nothing and is never cancelled.
  Progress() = default;
  Progress(ProgressCallback callback, CancelToken token)
      : callback_(std::move(callback)), token_(std::move(token)) {}

  // Starts a new stage with `total` steps (0 if unknown).
  void BeginStage(const std::string& stage, size_t total) const;
  // Adds `steps` finished steps to the current stage.
  void Advance(size_t steps = 1) const;
  // Marks the current stage finished.
  void EndStage() const;

  bool IsCancelled() const { return token_.IsCancelled(); }
  void ThrowIfCancelled() const {
    if (token_.IsCancelled()) throw Cancelled();
  }
  const CancelToken& token() const { return token_; }

 private:
  void Emit(bool finished) const;

  ProgressCallback callback_;
  CancelToken token_;
  mutable std::mutex mutex_;
  mutable ProgressEvent current_;
};

// A callback that prints "stage: done/total (pct%)" lines to stderr, at most one line per
// `min_interval_seconds` per stage plus the final line of each stage.
ProgressCallback MakeConsoleProgress(double min_interval_seconds = 0.5);

}  // namespace piazza
