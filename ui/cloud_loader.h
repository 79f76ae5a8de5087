#pragma once
// Reads clouds (PLY, LAS, text) on worker threads for a pane. The latest request wins: a
// slow earlier read that ends later is dropped. Results are delivered on the owner's (GUI)
// thread; the threads are joined when the loader goes, so nothing posts to a destroyed pane.

#include <QObject>
#include <QString>

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <thread>
#include <vector>

#include "core/scene/point_cloud.h"

namespace piazza::ui {

class CloudLoader {
 public:
  using Loaded = std::function<void(std::shared_ptr<const PointCloud> cloud, const QString& title)>;
  using Failed = std::function<void(const QString& message)>;

  explicit CloudLoader(QObject* owner) : owner_(owner) {}
  ~CloudLoader();
  CloudLoader(const CloudLoader&) = delete;
  CloudLoader& operator=(const CloudLoader&) = delete;

  // Starts reading `path`; `loaded` or `failed` runs later on the owner's thread (only for
  // the latest request). Call from the owner's thread.
  void Load(const std::filesystem::path& path, Loaded loaded, Failed failed);

 private:
  QObject* owner_;
  uint64_t generation_ = 0;  // Of the latest Load (owner's thread only).
  std::vector<std::thread> threads_;
};

}  // namespace piazza::ui
