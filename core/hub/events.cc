#include "core/hub/events.h"

#include <vector>

namespace piazza::hub {

std::string HubEvent::ToJson() const {
  nlohmann::json message = data.is_object() ? data : nlohmann::json::object();
  message["type"] = type;
  message["job"] = job_id;
  return message.dump();
}

uint64_t EventBus::Subscribe(row_t job_id, Handler handler) {
  std::lock_guard lock(mutex_);
  const uint64_t id = next_id_++;
  handlers_.emplace(id, std::make_pair(job_id, std::move(handler)));
  return id;
}

void EventBus::Unsubscribe(uint64_t id) {
  std::lock_guard lock(mutex_);
  handlers_.erase(id);
}

void EventBus::Publish(const HubEvent& event) {
  std::vector<Handler> targets;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, entry] : handlers_) {
      if (entry.first == 0 || entry.first == event.job_id) targets.push_back(entry.second);
    }
  }
  for (const Handler& handler : targets) handler(event);
}

}  // namespace piazza::hub
