#include "core/hub/dense_job.h"

#include <spdlog/spdlog.h>

#include <chrono>

#include "core/hub/errors.h"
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
  Cancel();
  if (thread_.joinable()) thread_.join();
}

void DenseJob::Start(Reconstruction model, uint64_t version, dense::ImageLocator locate) {
  std::lock_guard lock(mutex_);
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
  thread_ = std::thread(&DenseJob::Run, this, std::move(model), version, std::move(locate));
}

void DenseJob::Cancel() {
  std::lock_guard lock(mutex_);
  cancel_.Cancel();
}

DenseStatus DenseJob::Status() const {
  std::lock_guard lock(mutex_);
  return status_;
}

void DenseJob::Publish(const char* type, nlohmann::json data) {
  HubEvent event;
  event.job_id = job_id_;
  event.type = type;
  event.data = std::move(data);
  events_.Publish(event);
}

void DenseJob::Run(Reconstruction model, uint64_t version, dense::ImageLocator locate) {
  CancelToken cancel;
  {
    std::lock_guard lock(mutex_);
    cancel = cancel_;
  }
  // Progress events at most twice a second, plus every stage change.
  auto last = std::chrono::steady_clock::now() - std::chrono::seconds(1);
  std::string last_stage;
  Progress progress(
      [&](const ProgressEvent& event) {
        {
          std::lock_guard lock(mutex_);
          status_.stage = event.stage;
          status_.done = event.done;
          status_.total = event.total;
        }
        const auto now = std::chrono::steady_clock::now();
        if (event.stage != last_stage || event.finished ||
            now - last > std::chrono::milliseconds(500)) {
          last = now;
          last_stage = event.stage;
          Publish(event_type::kDenseProgress, {{"version", version},
                                               {"stage", event.stage},
                                               {"done", event.done},
                                               {"total", event.total}});
        }
      },
      cancel);
  try {
    EnsureDirectory(dir_);
    const dense::DenseSummary summary = dense::Densify(model, locate, dir_, options_, progress);
    WriteFileAtomic(dir_ / "version.txt", std::to_string(version) + "\n");
    {
      std::lock_guard lock(mutex_);
      status_.running = false;
      status_.has_cloud = true;
      status_.version = version;
      status_.points = summary.num_points;
    }
    spdlog::info(
        "job {}: dense cloud of model version {}: {} points from {} depth maps in {:.1f} s",
        job_id_, version, summary.num_points, summary.num_depth_maps, summary.seconds);
    Publish(event_type::kDenseFinished,
            {{"version", version}, {"points", summary.num_points}, {"seconds", summary.seconds}});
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
}

}  // namespace piazza::hub
