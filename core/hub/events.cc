#include "core/hub/events.h"

#include <spdlog/spdlog.h>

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

void PublishJobEvent(EventBus& events, row_t job_id, const char* type, nlohmann::json data) {
  HubEvent event;
  event.job_id = job_id;
  event.type = type;
  event.data = std::move(data);
  try {
    events.Publish(event);
  } catch (const std::exception& error) {  // E.g. an error text that is not UTF-8.
    spdlog::warn("job {}: event {} not sent: {}", job_id, type, error.what());
  }
}

bool ProgressThrottle::ShouldSend(const ProgressEvent& event) {
  const auto now = std::chrono::steady_clock::now();
  if (sent_ && event.stage == stage_ && !event.finished &&
      now - last_ <= std::chrono::milliseconds(500)) {
    return false;
  }
  sent_ = true;
  last_ = now;
  stage_ = event.stage;
  return true;
}

}  // namespace piazza::hub
