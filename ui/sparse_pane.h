#pragma once
// The Sparse pane: the model as it grows. Cameras are drawn as frustums coloured by device;
// points are coloured by device (points seen from several devices in a distinct colour, as
// in the paper's figures), by RGB, by reprojection error or by track length. Snapshots may
// arrive at any rate; they are applied at most every `min_update_interval_ms`, the latest
// one winning, so a fast stream never makes the pane rebuild for every frame. The view is
// refitted to the growing model until the user moves it (ResetCamera, 'r', follows again).

#include <vtkNew.h>

#include <QTimer>

#include <cstdint>
#include <map>
#include <memory>

#include "core/sfm/streaming_reconstructor.h"
#include "ui/palette.h"
#include "ui/vtk_view.h"

class vtkActor;
class vtkCellArray;
class vtkPoints;
class vtkPolyData;
class vtkUnsignedCharArray;

namespace piazza::ui {

// kDevice: points seen from one device in its colour, from several in the shared colour; a
// model of one device keeps the points' own colours (the cameras show the device).
enum class PointColoring { kDevice, kRgb, kError, kTrackLength };

class SparsePane : public VtkView {
  Q_OBJECT

 public:
  explicit SparsePane(QWidget* parent = nullptr);
  ~SparsePane() override;

  // Queues a snapshot (thread: GUI); nullptr clears the pane.
  void SetSnapshot(std::shared_ptr<const ModelSnapshot> snapshot);
  // Applies the queued snapshot now (tests, screenshots).
  void Flush();
  void SetColoring(PointColoring coloring);
  PointColoring coloring() const { return coloring_; }
  void SetMinUpdateInterval(int milliseconds) { min_update_interval_ms_ = milliseconds; }

  // What is shown.
  const std::shared_ptr<const ModelSnapshot>& shown() const { return shown_; }
  size_t NumCameras() const;
  size_t NumPoints() const;
  size_t NumUpdates() const { return updates_; }
  // The colour of a device of the shown snapshot (its rank among the snapshot's devices).
  Rgb ColorOfDevice(device_t device) const;

 signals:
  // After a snapshot was applied.
  void snapshotShown(quint64 version, int cameras, int points);
  // A click on a camera (index into shown()->cameras) or a point (index into shown()->points).
  void cameraPicked(int index);
  void pointPicked(int index);

 protected:
  void Pick(int x, int y) override;
  void SetInteracting(bool interacting) override;

 private:
  void Apply();
  void FollowModel();
  void UpdatePoints();
  void UpdateCameras();

  PointColoring coloring_ = PointColoring::kDevice;
  int min_update_interval_ms_ = 250;
  QTimer update_timer_;
  std::shared_ptr<const ModelSnapshot> pending_, shown_;
  bool has_pending_ = false;
  bool interacting_ = false;
  size_t updates_ = 0;
  std::map<device_t, size_t> device_rank_;
  double frustum_depth_ = 1.0;

  vtkNew<vtkPoints> points_;
  vtkNew<vtkUnsignedCharArray> point_colors_;
  vtkNew<vtkPolyData> point_data_;
  vtkNew<vtkActor> point_actor_;
  vtkNew<vtkPolyData> point_lod_data_;  // Every k-th point, drawn while dragging.
  vtkNew<vtkActor> point_lod_actor_;
  vtkNew<vtkPoints> frustum_points_;
  vtkNew<vtkCellArray> frustum_lines_;
  vtkNew<vtkUnsignedCharArray> frustum_colors_;
  vtkNew<vtkPolyData> frustum_data_;
  vtkNew<vtkActor> frustum_actor_;
};

}  // namespace piazza::ui
