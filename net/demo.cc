#include "net/demo.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <exception>
#include <memory>
#include <mutex>
#include <thread>

#include "core/util/file.h"

namespace piazza::net {
namespace fs = std::filesystem;

std::vector<PhoneProgress> StreamDemoPhones(
    const DemoOptions& options,
    const std::function<void(size_t, const PhoneProgress&)>& on_progress,
    const CancelToken& cancel) {
  std::vector<fs::path> folders;
  if (fs::is_directory(options.scene_dir / "images")) {
    for (const auto& entry : fs::directory_iterator(options.scene_dir / "images")) {
      if (entry.is_directory()) folders.push_back(entry.path());
    }
  }
  std::sort(folders.begin(), folders.end());
  if (folders.empty()) throw IoError(options.scene_dir / "images", "holds no phone folders");

  std::vector<std::unique_ptr<PhoneClient>> phones;
  for (size_t i = 0; i < folders.size(); ++i) {
    PhoneOptions phone;
    phone.hub = options.hub_url;
    phone.user = options.user;
    phone.password = options.password;
    phone.fingerprint = options.fingerprint;
    phone.job = options.job;
    // One device per virtual phone; the stable key keeps it the same on every run.
    phone.device = "Piazza Virtual" + folders[i].filename().string() + " Synthetic";
    phone.images = folders[i];
    phone.realtime = options.realtime;
    phone.fps = options.fps;
    phone.wait_seconds = options.wait_seconds;
    phones.push_back(
        std::make_unique<PhoneClient>(phone, [&on_progress, i](const PhoneProgress& progress) {
          if (on_progress) on_progress(i, progress);
        }));
  }
  std::vector<PhoneProgress> results(phones.size());
  std::vector<std::exception_ptr> errors(phones.size());
  std::atomic<size_t> running{phones.size()};
  std::vector<std::thread> threads;
  // Joins whatever started, also when starting a thread throws.
  struct Joiner {
    std::vector<std::thread>& threads;
    std::vector<std::unique_ptr<PhoneClient>>& phones;
    ~Joiner() {
      for (std::thread& thread : threads) {
        if (!thread.joinable()) continue;
        for (auto& phone : phones) phone->Cancel();
        thread.join();
      }
    }
  } joiner{threads, phones};
  for (size_t i = 0; i < phones.size(); ++i) {
    threads.emplace_back([&, i] {
      try {
        results[i] = phones[i]->Run();
      } catch (...) {
        errors[i] = std::current_exception();
        for (auto& other : phones) other->Cancel();  // One phone's error ends the demo.
      }
      --running;
    });
  }
  while (running > 0) {
    if (cancel.IsCancelled()) {
      for (auto& phone : phones) phone->Cancel();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  for (std::thread& thread : threads) thread.join();
  if (cancel.IsCancelled()) throw Cancelled();
  // The error that started it, not the Cancelled it caused in the other phones.
  for (const std::exception_ptr& error : errors) {
    if (!error) continue;
    try {
      std::rethrow_exception(error);
    } catch (const Cancelled&) {
    }
  }
  for (const std::exception_ptr& error : errors) {
    if (error) std::rethrow_exception(error);
  }
  return results;
}

}  // namespace piazza::net
