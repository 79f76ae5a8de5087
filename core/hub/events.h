#pragma once
// The hub's event bus: job runtimes and the hub publish events (frame received, frame
// registered, model updated, device joined); WebSocket sessions subscribe per job.
// Handlers run on the publishing thread and must only queue work.

#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <string>

#include "core/hub/store.h"
#include "core/util/progress.h"

namespace piazza::hub {

// The event types on the wire (docs/protocol.md), named once for publishers and readers.
namespace event_type {
inline constexpr const char* kDeviceJoined = "device_joined";          // A session started.
inline constexpr const char* kFrameReceived = "frame_received";        // A frame was stored.
inline constexpr const char* kFramesRegistered = "frames_registered";  // Frames got poses.
inline constexpr const char* kModelUpdated = "model_updated";          // A new snapshot.
inline constexpr const char* kDenseProgress = "dense_progress";  // Densification: stage, done.
inline constexpr const char* kDenseFinished = "dense_finished";  // A new dense cloud.
inline constexpr const char* kDenseFailed = "dense_failed";      // Densification stopped.
inline constexpr const char* kInspectionProgress = "inspection_progress";  // Stage, done.
inline constexpr const char* kInspectionFinished = "inspection_finished";  // A deviation map.
inline constexpr const char* kInspectionFailed = "inspection_failed";      // Refused or stopped.
}  // namespace event_type

struct HubEvent {
  row_t job_id = 0;
  std::string type;  // One of event_type.
  nlohmann::json data;
  // {"type": ..., "job": ..., ...data} as sent to clients.
  std::string ToJson() const;
};

class EventBus {
 public:
  using Handler = std::function<void(const HubEvent&)>;
  // Subscribes to one job's events (job_id 0: every job). Returns an id for Unsubscribe.
  uint64_t Subscribe(row_t job_id, Handler handler);
  void Unsubscribe(uint64_t id);
  void Publish(const HubEvent& event);

 private:
  std::mutex mutex_;
  uint64_t next_id_ = 1;
  std::map<uint64_t, std::pair<row_t, Handler>> handlers_;
};

// Publishes one of a job's events from a background run: a failure (e.g. a message that is
// not UTF-8) is logged, never thrown into the run.
void PublishJobEvent(EventBus& events, row_t job_id, const char* type, nlohmann::json data);

// Which progress events of a background run go out: every stage change and stage end, else
// at most two a second. Not thread-safe: one per run, used from its progress callback.
class ProgressThrottle {
 public:
  bool ShouldSend(const ProgressEvent& event);

 private:
  std::chrono::steady_clock::time_point last_{};
  std::string stage_;
  bool sent_ = false;
};

}  // namespace piazza::hub
