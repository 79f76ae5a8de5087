#include "core/hub/dense_job.h"

#include <spdlog/spdlog.h>

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <chrono>
#include <utility>

#include "core/hub/errors.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza::hub {
namespace fs = std::filesystem;

DenseJob::DenseJob(EventBus& events, row_t job_id, fs::path job_dir, dense::DenseOptions options)
    : events_(events), job_id_(job_id), dir_(job_dir / "dense"), options_(std::move(options)) {
  const fs::path version = dir_ / "version.txt";
  if (fs::exists(version) && fs::exists(CloudPath())) {
    try {
      status_.version = std::stoull(ReadFileToString(version));
      status_.has_cloud = true;
    } catch (const std::exception& error) {
      spdlog::warn("job {}: ignoring {}: {}", job_id_, version.string(), error.what());
    }
  }
}

DenseJob::~DenseJob() {
  StopLive();
  Cancel();
  if (thread_.joinable()) thread_.join();
}

bool DenseJob::Live() const {
  std::lock_guard lock(mutex_);
  return live_thread_.joinable();
}

void DenseJob::StopLive() {
  std::thread live;
  std::shared_ptr<Wake> wake;
  uint64_t subscription = 0;
  {
    std::lock_guard lock(mutex_);
    if (!live_thread_.joinable()) return;
    live.swap(live_thread_);
    wake = wake_;
    subscription = std::exchange(subscription_, 0);
    live_stopping_ = true;
    cancel_.Cancel();
  }
  events_.Unsubscribe(subscription);
  {
    std::lock_guard lock(wake->mutex);
    wake->stopping = true;
  }
  wake->cv.notify_all();
  live.join();
  std::lock_guard lock(mutex_);
  live_stopping_ = false;
}

void DenseJob::StartLive(DenseSource source, double interval_s) {
  std::lock_guard lock(mutex_);
  if (live_thread_.joinable()) return;
  wake_ = std::make_shared<Wake>();
  subscription_ = events_.Subscribe(job_id_, [wake = wake_](const HubEvent& event) {
    if (event.type != event_type::kModelUpdated) return;
    {
      std::lock_guard wake_lock(wake->mutex);
      wake->model_changed = true;
    }
    wake->cv.notify_all();
  });
  live_thread_ = std::thread(&DenseJob::LiveLoop, this, wake_, std::move(source), interval_s);
}

void DenseJob::LiveLoop(std::shared_ptr<Wake> wake, DenseSource source, double interval_s) {
  // Capture and reconstruction come first: this thread and the PatchMatch workers it
  // starts (they inherit the nice value on Linux) take what CPU is left.
  ::setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), 19);
  dense::DenseOptions options = options_;
  options.only_settled = true;
  const auto interval = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(interval_s));
  auto last_round = std::chrono::steady_clock::now() - interval;
  uint64_t last_version = 0;
  bool waiting_views = false;  // The last round left views out: run again.
  while (true) {
    {
      std::unique_lock lock(wake->mutex);
      wake->cv.wait(lock, [&] { return wake->stopping || wake->model_changed || waiting_views; });
      if (wake->cv.wait_until(lock, last_round + interval, [&] { return wake->stopping; })) {
        return;
      }
      wake->model_changed = false;
    }
    bool requested = false;  // Start() asked for a round, whatever the version.
    {
      std::lock_guard lock(wake->mutex);
      requested = std::exchange(wake->requested, false);
    }
    last_round = std::chrono::steady_clock::now();
    DenseInput input;
    try {
      input = source();
    } catch (const std::exception& error) {
      spdlog::info("job {}: live densification waits for a model: {}", job_id_, error.what());
      waiting_views = false;
      continue;
    }
    const bool same_version = input.version == last_version;
    if (same_version && !waiting_views && !requested) continue;
    {
      std::lock_guard lock(mutex_);
      if (live_stopping_) return;  // StopLive's cancel must not be lost to a fresh token.
      if (status_.running) {       // A run started before live mode: wait for it.
        waiting_views = true;
        continue;
      }
      if (thread_.joinable()) thread_.join();  // That run has ended.
      status_.running = true;
      status_.running_version = input.version;
      status_.stage.clear();
      status_.done = status_.total = 0;
      status_.error.clear();
      cancel_ = CancelToken();
    }
    const std::optional<size_t> unsettled =
        Run(input.model, input.version, input.locate, options, /*live=*/true);
    if (!unsettled) {  // Failed or cancelled: the same model gets another round when woken.
      waiting_views = false;
      continue;
    }
    last_version = input.version;
    // Views left out (or too few settled) get one more round on the same model: by then
    // they have stopped moving. A round on an unchanged model leaves nothing to wait for.
    waiting_views = !same_version && *unsettled > 0;
  }
}

void DenseJob::Start(Reconstruction model, uint64_t version, dense::ImageLocator locate) {
  std::unique_lock lock(mutex_);
  if (live_thread_.joinable()) {
    const std::shared_ptr<Wake> wake = wake_;
    lock.unlock();
    {
      std::lock_guard wake_lock(wake->mutex);
      wake->model_changed = true;
      wake->requested = true;
    }
    wake->cv.notify_all();
    return;
  }
  if (status_.running) {
    throw HubError(ErrorKind::kConflict, "densification of model version " +
                                             std::to_string(status_.running_version) +
                                             " is running; wait for it to finish");
  }
  if (thread_.joinable()) thread_.join();  // The previous run has finished.
  status_.running = true;
  status_.running_version = version;
  status_.stage.clear();
  status_.done = status_.total = 0;
  status_.error.clear();
  cancel_ = CancelToken();  // A fresh flag: an earlier Cancel() does not stop this run.
  thread_ = std::thread([this, model = std::move(model), version, locate = std::move(locate)] {
    Run(model, version, locate, options_, /*live=*/false);
  });
}

void DenseJob::Cancel() {
  std::lock_guard lock(mutex_);
  cancel_.Cancel();
}

DenseStatus DenseJob::Status() const {
  std::lock_guard lock(mutex_);
  DenseStatus status = status_;
  status.live = live_thread_.joinable();
  return status;
}

void DenseJob::Publish(const char* type, nlohmann::json data) {
  PublishJobEvent(events_, job_id_, type, std::move(data));
}

std::optional<size_t> DenseJob::Run(const Reconstruction& model, uint64_t version,
                                    const dense::ImageLocator& locate,
                                    const dense::DenseOptions& options, bool live) {
  CancelToken cancel;
  {
    std::lock_guard lock(mutex_);
    cancel = cancel_;
  }
  ProgressThrottle throttle;
  Progress progress(
      [&](const ProgressEvent& event) {
        {
          std::lock_guard lock(mutex_);
          status_.stage = event.stage;
          status_.done = event.done;
          status_.total = event.total;
        }
        if (throttle.ShouldSend(event)) {
          Publish(event_type::kDenseProgress, {{"version", version},
                                               {"stage", event.stage},
                                               {"done", event.done},
                                               {"total", event.total}});
        }
      },
      cancel);
  try {
    EnsureDirectory(dir_);
    const dense::DenseSummary summary = dense::Densify(model, locate, dir_, options, progress);
    WriteFileAtomic(dir_ / "version.txt", std::to_string(version) + "\n");
    {
      std::lock_guard lock(mutex_);
      status_.running = false;
      status_.has_cloud = true;
      status_.version = version;
      status_.points = summary.num_points;
    }
    spdlog::info(
        "job {}: dense cloud of model version {}: {} points from {} depth maps ({} computed) in "
        "{:.1f} s{}",
        job_id_, version, summary.num_points, summary.num_depth_maps,
        summary.num_photometric_computed, summary.seconds,
        summary.num_unsettled > 0 ? fmt::format("; {} views still moving", summary.num_unsettled)
                                  : std::string());
    Publish(event_type::kDenseFinished, {{"version", version},
                                         {"points", summary.num_points},
                                         {"views", summary.num_depth_maps},
                                         {"computed", summary.num_photometric_computed},
                                         {"unsettled", summary.num_unsettled},
                                         {"live", live},
                                         {"seconds", summary.seconds}});
    return summary.num_unsettled;
  } catch (const dense::NotEnoughViews& error) {
    // Too few settled views, or none seen consistently yet: normal early in a live capture.
    {
      std::lock_guard lock(mutex_);
      status_.running = false;
      status_.error = error.what();
    }
    if (live) {
      spdlog::info("job {}: live densification waits: {}", job_id_, error.what());
      return size_t{1};  // Try again after the interval.
    }
    spdlog::warn("job {}: densification failed: {}", job_id_, error.what());
    Publish(event_type::kDenseFailed, {{"version", version}, {"error", error.what()}});
  } catch (const std::exception& error) {
    const bool cancelled = dynamic_cast<const Cancelled*>(&error) != nullptr;
    {
      std::lock_guard lock(mutex_);
      status_.running = false;
      status_.error = cancelled ? "cancelled" : error.what();
    }
    if (!cancelled) spdlog::warn("job {}: densification failed: {}", job_id_, error.what());
    Publish(event_type::kDenseFailed, {{"version", version}, {"error", error.what()}});
  }
  return std::nullopt;
}

}  // namespace piazza::hub
