#pragma once
// The Dense pane: any cloud, PLY, LAS or text (a dense result, a reference survey). Points
// keep their RGB colours; a cloud without colours is coloured by its first scalar field (a
// deviation map), else by elevation, on a ramp over the 2nd to 98th percentile. Loading
// runs on a worker thread; the cloud appears when it is read (the latest request wins).

#include <vtkNew.h>

#include <QString>

#include <filesystem>
#include <memory>
#include <thread>
#include <vector>

#include "core/scene/point_cloud.h"
#include "ui/vtk_view.h"

class vtkActor;
class vtkPolyData;

namespace piazza::ui {

class DensePane : public VtkView {
  Q_OBJECT

 public:
  explicit DensePane(QWidget* parent = nullptr);
  ~DensePane() override;

  // Reads the file on a worker thread; emits loaded() or failed().
  void Load(const std::filesystem::path& path);
  // Shows a cloud already in memory (GUI thread).
  void SetCloud(const PointCloud& cloud, const QString& title);
  size_t NumPoints() const { return num_points_; }
  const QString& title() const { return title_; }

 signals:
  void loaded(const QString& title, qulonglong points);
  void failed(const QString& message);

 protected:
  void SetInteracting(bool interacting) override;

 private:
  vtkNew<vtkPolyData> data_;
  vtkNew<vtkActor> actor_;
  vtkNew<vtkPolyData> lod_data_;  // Every k-th point, drawn while dragging.
  vtkNew<vtkActor> lod_actor_;
  size_t num_points_ = 0;
  uint64_t generation_ = 0;  // Of the latest Load (GUI thread only).
  std::vector<std::thread> loaders_;
  QString title_;
};

}  // namespace piazza::ui
