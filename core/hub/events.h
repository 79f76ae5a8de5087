#pragma once
// The hub's event bus: job runtimes and the hub publish events (frame received, frame
// registered, model updated, device joined); WebSocket sessions subscribe per job.
// Handlers run on the publishing thread and must only queue work.

#include <nlohmann/json.hpp>

#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <string>

#include "core/hub/store.h"

namespace piazza::hub {

struct HubEvent {
  row_t job_id = 0;
  std::string type;  // "frame_received", "frame_registered", "model_updated", "device_joined"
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

}  // namespace piazza::hub
