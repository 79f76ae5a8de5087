#include "ui/cloud_loader.h"

#include <QMetaObject>

#include "core/compare/cloud_io.h"

namespace piazza::ui {

CloudLoader::~CloudLoader() {
  for (std::thread& thread : threads_) {
    if (thread.joinable()) thread.join();
  }
}

void CloudLoader::Load(const std::filesystem::path& path, Loaded loaded, Failed failed) {
  const uint64_t generation = ++generation_;
  const QString title = QString::fromStdString(path.filename().string());
  threads_.emplace_back(
      [this, path, title, generation, loaded = std::move(loaded), failed = std::move(failed)] {
        try {
          auto cloud = std::make_shared<const PointCloud>(ReadCloud(path));
          QMetaObject::invokeMethod(
              owner_,
              [this, cloud, title, generation, loaded] {
                if (generation == generation_) loaded(cloud, title);
              },
              Qt::QueuedConnection);
        } catch (const std::exception& error) {
          const QString message = QString::fromStdString(error.what());
          QMetaObject::invokeMethod(
              owner_,
              [this, message, generation, failed] {
                if (generation == generation_) failed(message);
              },
              Qt::QueuedConnection);
        }
      });
}

}  // namespace piazza::ui
