#include "core/hub/job_runtime.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <chrono>
#include <future>
#include <set>

#include "core/image/codec.h"
#include "core/scene/exif.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "core/util/memory.h"

namespace piazza::hub {
namespace {

// Gravity in the camera frame (x right, y down, z forward), pointing down, from the frame's
// metadata: "gravity" given in that frame, or "accelerometer" samples [[ax, ay, az], ...] in
// the phone's axes (Android and iOS convention, x right, y up, z out of the screen; at rest
// the reading points up), averaged.
std::optional<Eigen::Vector3d> GravityFromMetadata(const std::string& metadata) {
  const nlohmann::json json = nlohmann::json::parse(metadata, nullptr, false);
  if (!json.is_object()) return std::nullopt;
  Eigen::Vector3d down = Eigen::Vector3d::Zero();
  if (json.contains("gravity")) {
    const auto& g = json["gravity"];
    down = Eigen::Vector3d(g[0].get<double>(), g[1].get<double>(), g[2].get<double>());
  } else if (json.contains("accelerometer") && !json["accelerometer"].empty()) {
    for (const auto& sample : json["accelerometer"]) {
      down += Eigen::Vector3d(-sample[0].get<double>(), sample[1].get<double>(),
                              sample[2].get<double>());
    }
  }
  if (down.norm() < 1e-6) return std::nullopt;
  return down.normalized();
}

}  // namespace

std::string EngineImageName(const FrameRecord& frame) {
  // Names before frame ids were scoped per device stay as they were (checkpoints hold them).
  if (frame.first_with_client_id) return frame.client_id + ".jpg";
  return frame.client_id + "@d" + std::to_string(frame.device_id) + ".jpg";
}

JobRuntime::JobRuntime(HubStore& store, EventBus& events, Job job, std::filesystem::path job_dir,
                       RuntimeOptions options)
    : store_(store),
      events_(events),
      job_(std::move(job)),
      dir_(std::move(job_dir)),
      options_(std::move(options)),
      versions_(dir_ / "versions") {}

JobRuntime::~JobRuntime() { Stop(); }

void JobRuntime::Start() {
  PZ_CHECK(!thread_.joinable()) << "job runtime started twice";
  EnsureDirectory(dir_ / "images");
  const std::filesystem::path checkpoint = dir_ / "checkpoint";
  if (std::filesystem::exists(checkpoint / "state.bin")) {
    try {
      reconstructor_ = StreamingReconstructor::LoadCheckpoint(checkpoint, options_.streaming);
    } catch (const IoError& error) {
      const auto aside =
          dir_ / ("checkpoint.damaged." + std::to_string(static_cast<long>(NowSeconds())));
      spdlog::error("job '{}': {}; set aside as {}, the job is re-run from its frames", job_.name,
                    error.what(), aside.filename().string());
      std::filesystem::rename(checkpoint, aside);
    }
  }
  if (!reconstructor_)
    reconstructor_ = std::make_unique<StreamingReconstructor>(options_.streaming);
  std::set<std::string> known;
  for (const auto& [id, image] : reconstructor_->reconstruction().Images())
    known.insert(image.name);
  size_t resumed = 0;
  for (const FrameRecord& frame : store_.Frames(job_.id)) {
    const std::string name = EngineImageName(frame);
    frame_of_name_[name] = frame.id;
    states_[frame.id] = {frame.id, frame.state, frame.reason};
    if (known.count(name)) {
      ++resumed;
    } else if (frame.state != FrameState::kFailed) {
      queue_.push_back(frame.id);
    }
  }
  if (resumed || !queue_.empty()) {
    spdlog::info("job '{}': resumed with {} frames in the checkpoint, {} queued", job_.name,
                 resumed, queue_.size());
  }
  // The store learns the checkpoint's frame states (a crash may have lost the last writes).
  FrameOutcome restored;
  restored.snapshot = reconstructor_->LatestSnapshot();
  versions_.DiscardAfter(restored.snapshot ? restored.snapshot->version : 0);
  restored.changes = reconstructor_->FrameStateChanges();
  Apply(restored);
  finished_ = queue_.empty();
  thread_ = std::thread([this] { Run(); });
}

void JobRuntime::Enqueue(row_t frame_id) {
  {
    std::lock_guard lock(mutex_);
    queue_.push_back(frame_id);
    finished_ = false;
  }
  wake_.notify_all();
}

void JobRuntime::Stop() {
  {
    std::lock_guard lock(mutex_);
    if (!thread_.joinable()) return;
    stopping_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

std::shared_ptr<const ModelSnapshot> JobRuntime::Snapshot() const {
  return reconstructor_ ? reconstructor_->LatestSnapshot() : nullptr;
}

RuntimeStatus JobRuntime::Status() const {
  std::lock_guard lock(mutex_);
  RuntimeStatus status;
  status.queued = queue_.size();
  status.processed = processed_;
  status.idle = queue_.empty() && tasks_.empty() && !busy_ && finished_;
  if (const auto snapshot = Snapshot()) {
    status.version = snapshot->version;
    status.registered = snapshot->cameras.size();
  }
  return status;
}

bool JobRuntime::WaitIdle(double timeout_s) const {
  std::unique_lock lock(mutex_);
  return idle_changed_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] {
    return queue_.empty() && tasks_.empty() && !busy_ && finished_;
  });
}

void JobRuntime::Export(ExportFormat format, const std::filesystem::path& path) {
  auto done = std::make_shared<std::promise<void>>();
  std::future<void> result = done->get_future();
  {
    std::lock_guard lock(mutex_);
    PZ_CHECK(thread_.joinable() && !stopping_) << "job runtime not running";
    tasks_.push_back([this, format, path, done] {
      try {
        ExportModel(reconstructor_->Model(0), format, path);
        done->set_value();
      } catch (...) {
        done->set_exception(std::current_exception());
      }
    });
  }
  wake_.notify_all();
  result.get();
}

std::pair<Reconstruction, uint64_t> JobRuntime::CopyModel() {
  auto done = std::make_shared<std::promise<std::pair<Reconstruction, uint64_t>>>();
  auto result = done->get_future();
  {
    std::lock_guard lock(mutex_);
    PZ_CHECK(thread_.joinable() && !stopping_) << "job runtime not running";
    tasks_.push_back([this, done] {
      try {
        const auto snapshot = reconstructor_->LatestSnapshot();
        done->set_value({reconstructor_->Model(0), snapshot ? snapshot->version : 0});
      } catch (...) {
        done->set_exception(std::current_exception());
      }
    });
  }
  wake_.notify_all();
  return result.get();
}

void JobRuntime::Guarded(const std::string& what, const std::function<void()>& work) {
  // Nothing may escape the thread (std::terminate): a full disk or a database error is
  // logged, the frame stays stored and pending, and the job goes on.
  try {
    work();
  } catch (const std::exception& error) {
    spdlog::error("job '{}': {}: {}", job_.name, what, error.what());
  }
}

void JobRuntime::Run() {
  // Reconstruction yields to ingest: on Linux a thread has its own nice value, and the
  // worker threads it starts (the engine's pool, OpenCV's) inherit it.
  if (options_.nice > 0) {
    ::setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), options_.nice);
  }
  std::unique_lock lock(mutex_);
  while (true) {
    const auto ready = [&] { return stopping_ || !queue_.empty() || !tasks_.empty(); };
    if (!finished_) {
      if (!wake_.wait_for(lock, std::chrono::duration<double>(options_.finish_after_idle_s),
                          ready)) {
        busy_ = true;
        lock.unlock();
        Guarded("final adjustment", [&] { FinishModel(); });
        lock.lock();
        busy_ = false;
        finished_ = queue_.empty();
        idle_changed_.notify_all();
        continue;
      }
    } else {
      wake_.wait(lock, ready);
    }
    if (!tasks_.empty()) {
      auto task = std::move(tasks_.front());
      tasks_.pop_front();
      busy_ = true;
      lock.unlock();
      task();
      lock.lock();
      busy_ = false;
      idle_changed_.notify_all();
      continue;
    }
    if (stopping_) break;
    busy_ = true;
    lock.unlock();
    Guarded("frames", [&] { ProcessQueued(); });
    lock.lock();
    busy_ = false;
    idle_changed_.notify_all();
  }
  lock.unlock();
  try {
    Checkpoint();
  } catch (const std::exception& error) {
    spdlog::error("job '{}': checkpoint on stop failed: {}", job_.name, error.what());
  }
}

FrameInput JobRuntime::LoadFrame(const FrameRecord& record) {
  FrameInput input;
  input.name = EngineImageName(record);
  const std::string bytes = ReadFileToString(dir_ / record.file);
  input.image = DecodeImage(bytes, {}, dir_ / record.file);
  auto device = devices_.find(record.device_id);
  if (device == devices_.end()) {
    const auto stored = store_.DeviceById(record.device_id);
    PZ_CHECK(stored) << "frame " << record.id << " names a missing device";
    device = devices_.emplace(record.device_id, *stored).first;
    const auto owner = store_.UserById(stored->user_id);
    device_accounts_[record.device_id] = owner ? owner->name : "";
  }
  input.device.account = device_accounts_[record.device_id];
  input.device.manufacturer = device->second.manufacturer;
  input.device.model = device->second.model;
  input.device.os = device->second.os;
  input.session = static_cast<session_t>(record.session_id);
  input.capture_time = record.capture_time;
  input.focal_px = record.focal_px;
  if (!input.focal_px) {  // The phone sent none: the photo's EXIF block, when it has one.
    if (const auto exif = ReadExifFocal(std::span<const uint8_t>(
            reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size()))) {
      input.focal_px = ExifFocalPx(*exif, static_cast<size_t>(input.image.cols),
                                   static_cast<size_t>(input.image.rows));
    }
  }
  input.gravity = GravityFromMetadata(record.metadata);
  return input;
}

std::optional<row_t> JobRuntime::TakeQueued() {
  std::lock_guard lock(mutex_);
  // A stop or an export waiting ends the run at the next frame boundary.
  if (queue_.empty() || stopping_ || !tasks_.empty()) return std::nullopt;
  const row_t frame_id = queue_.front();
  queue_.pop_front();
  ++processed_;
  return frame_id;
}

bool JobRuntime::SubmitFrame(row_t frame_id) {
  const auto record = store_.FrameById(frame_id);
  if (!record) return false;
  frame_of_name_[EngineImageName(*record)] = frame_id;
  try {
    reconstructor_->Submit(LoadFrame(*record));
    return true;
  } catch (const std::exception& error) {  // IoError (no file, no image), CheckError
    MarkFailed(frame_id, error.what());
    return false;
  }
}

void JobRuntime::MarkFailed(row_t frame_id, const std::string& why) {
  spdlog::warn("job '{}': frame {} failed: {}", job_.name, frame_id, why);
  const FrameStateUpdate failed{frame_id, FrameState::kFailed, why};
  store_.SetFrameStates({failed});
  states_[frame_id] = failed;
}

void JobRuntime::ProcessQueued() {
  // The next frame is submitted as soon as the engine took up the previous one, so its
  // features are extracted (on their own thread) while the previous frame is matched,
  // registered and adjusted. Up to a checkpoint's worth of frames per run; then the steps
  // are drained and the checkpoint written.
  const size_t limit = static_cast<size_t>(std::max(1, options_.checkpoint_every_frames));
  size_t taken = 0;
  auto feed = [&] {
    while (reconstructor_->NumWaitingFrames() == 0 && taken < limit) {
      const std::optional<row_t> frame_id = TakeQueued();
      if (!frame_id) return;
      ++taken;
      SubmitFrame(*frame_id);
    }
  };
  try {
    feed();
    FrameOutcome outcome;
    while (reconstructor_->Step(&outcome)) {
      if (outcome.snapshot) Apply(outcome);
      feed();
    }
    KeepVersion(/*idle=*/false);
    const FrameResult& result = reconstructor_->last_frame();
    spdlog::debug("job '{}': frame {} {} ({:.2f} s)", job_.name, reconstructor_->current_frame(),
                  result.Describe(), result.seconds);
  } catch (const std::exception& error) {  // IoError, CheckError, cv::Exception
    // The frame whose step threw failed; frames submitted after it were not taken up yet and
    // go back to the front of the queue.
    const std::vector<std::string> waiting = reconstructor_->WaitingFrames();
    reconstructor_->DropQueued();
    {
      std::lock_guard lock(mutex_);
      for (auto name = waiting.rbegin(); name != waiting.rend(); ++name) {
        const auto frame = frame_of_name_.find(*name);
        if (frame == frame_of_name_.end()) continue;
        queue_.push_front(frame->second);
        --processed_;
      }
    }
    const auto failed = frame_of_name_.find(reconstructor_->current_frame());
    if (failed != frame_of_name_.end()) MarkFailed(failed->second, error.what());
    return;
  }
  since_checkpoint_ += taken;
  if (since_checkpoint_ >= limit) {
    // The frames do not wait for a background adjustment in flight: after a crash the
    // resumed job runs that adjustment again.
    Checkpoint(/*wait_for_adjustment=*/false);
  }
}

void JobRuntime::FinishModel() {
  try {
    spdlog::info("job '{}': idle, final adjustment", job_.name);
    reconstructor_->SubmitFinish();
    RunSteps();
    KeepVersion(/*idle=*/true);
  } catch (const std::exception& error) {
    reconstructor_->DropQueued();
    spdlog::error("job '{}': final adjustment failed: {}", job_.name, error.what());
  }
  Checkpoint();
}

void JobRuntime::RunSteps() {
  // Each step's outcome is written to the store and announced before the next step runs: a
  // frame shows as soon as it is registered and triangulated, before its local adjustment.
  // The engine itself never calls back into the hub.
  FrameOutcome outcome;
  while (reconstructor_->Step(&outcome)) {
    if (outcome.snapshot) Apply(outcome);
  }
}

void JobRuntime::Apply(const FrameOutcome& outcome) {
  std::vector<FrameStateUpdate> changes;
  nlohmann::json registered = nlohmann::json::array();
  for (const FrameStateChange& change : outcome.changes) {
    const auto frame = frame_of_name_.find(change.name);
    if (frame == frame_of_name_.end()) continue;
    const FrameStateUpdate state =
        change.registered ? FrameStateUpdate{frame->second, FrameState::kRegistered, {}}
                          : FrameStateUpdate{frame->second, FrameState::kPending, change.reason};
    auto& last = states_[frame->second];
    if (last == state) continue;
    if (state.state == FrameState::kRegistered) registered.push_back(frame->second);
    last = state;
    changes.push_back(state);
  }
  store_.SetFrameStates(changes);
  if (!registered.empty()) {
    events_.Publish({job_.id, event_type::kFramesRegistered, {{"frames", registered}}});
  }
  const auto& snapshot = outcome.snapshot;
  if (snapshot && snapshot->version != announced_version_) {
    announced_version_ = snapshot->version;
    events_.Publish({job_.id,
                     event_type::kModelUpdated,
                     {{"version", snapshot->version},
                      {"cameras", snapshot->cameras.size()},
                      {"points", snapshot->points.size()},
                      {"models", snapshot->num_models},
                      {"frames", snapshot->num_frames}}});
  }
}

void JobRuntime::KeepVersion(bool idle) {
  const auto snapshot = reconstructor_->LatestSnapshot();
  if (!snapshot) return;
  try {
    if (versions_.MaybeSave(*snapshot, idle)) {
      spdlog::info("job '{}': kept model version {} ({} cameras)", job_.name, snapshot->version,
                   snapshot->cameras.size());
    }
  } catch (const std::exception& error) {  // A full disk loses a version, not the job.
    spdlog::warn("job '{}': model version {} not kept: {}", job_.name, snapshot->version,
                 error.what());
  }
}

void JobRuntime::Checkpoint(bool wait_for_adjustment) {
  if (!reconstructor_) return;
  reconstructor_->SaveCheckpoint(dir_ / "checkpoint", wait_for_adjustment);
  since_checkpoint_ = 0;
  // Every tenth frame, at idle and at a stop: the pages the frames' transient work freed go
  // back to the system, so the hub's RSS follows what its jobs hold (docs/benchmarks.md).
  ReleaseFreeMemory();
  const MemoryUse memory = CurrentMemoryUse();
  size_t processed = 0;
  {
    std::lock_guard lock(mutex_);  // Status() reads it from other threads.
    processed = processed_;
  }
  const DescriptorCache& descriptors = reconstructor_->descriptor_cache();
  spdlog::info(
      "job '{}': checkpoint at {} frames; the hub holds {:.0f} MiB of heap, {:.0f} MiB "
      "resident; this job's descriptors in memory {:.1f} MiB ({} read back from the checkpoint)",
      job_.name, processed, memory.heap_in_use / 1048576.0, memory.resident / 1048576.0,
      descriptors.resident_bytes() / 1048576.0, descriptors.num_reads());
}

}  // namespace piazza::hub
