#pragma once
// The Dense pane: any cloud, PLY, LAS or text (a dense result, a reference survey). Points
// keep their RGB colours; a cloud without colours is coloured by its first scalar field (a
// deviation map), else by elevation, on a ramp over the 2nd to 98th percentile. Loading
// runs on a worker thread; the cloud appears when it is read (the latest request wins).

#include <vtkNew.h>

#include <QPolygon>
#include <QRect>
#include <QString>

#include <array>
#include <filesystem>
#include <memory>
#include <thread>
#include <vector>

#include "core/compare/cleanup.h"
#include "core/scene/point_cloud.h"
#include "ui/cloud_loader.h"
#include "ui/vtk_view.h"

class QRubberBand;
class vtkActor;
class vtkBoxRepresentation;
class vtkBoxWidget2;
class vtkPolyData;

namespace piazza::ui {

class DensePane : public VtkView {
  Q_OBJECT

 public:
  explicit DensePane(QWidget* parent = nullptr);
  ~DensePane() override;

  // Reads the file on a worker thread; emits loaded() or failed().
  void Load(const std::filesystem::path& path);
  // Shows a cloud already in memory (GUI thread); its edit history starts afresh.
  void SetCloud(const PointCloud& cloud, const QString& title);
  void SetCloud(std::shared_ptr<const PointCloud> cloud, const QString& title);
  size_t NumPoints() const { return num_points_; }
  const QString& title() const { return title_; }
  // The cloud as loaded (null before), and the points the edits keep of it.
  const PointCloud* cloud() const { return cloud_.get(); }
  const Indices& Kept() const;
  PointCloud KeptCloud() const;

  // Cleanup. A selection is a set of kept points (drawn yellow); deleting it, cropping or
  // filtering replaces the kept set; every step can be undone and redone.
  // Rubber-band selection mode: a left drag selects instead of rotating.
  void SetSelectMode(bool on);
  bool select_mode() const { return select_mode_; }
  // Polygon selection mode: clicks add vertices, a double click closes the polygon and
  // selects what it holds, Escape drops it.
  void SetPolygonMode(bool on);
  bool polygon_mode() const { return polygon_mode_; }
  // Selects the kept points drawn inside `rect` (widget coordinates); returns their count.
  size_t SelectInRect(const QRect& rect);
  // Selects the kept points inside `polygon` (widget coordinates).
  size_t SelectInPolygon(const QPolygon& polygon);
  void SelectIndices(const Indices& indices);
  void ClearSelection();
  const Indices& selection() const { return selection_; }
  void DeleteSelection();
  void KeepSelection();
  // Replaces the kept set with `kept` (a filter's answer over Kept()).
  void ApplyKept(Indices kept);
  // A crop box (VTK's box widget: drag its faces, handles and centre; it may be rotated)
  // placed around the kept points; ApplyCropBox keeps the points inside it and hides it.
  void ShowCropBox(bool on);
  bool crop_box_shown() const;
  size_t ApplyCropBox();
  vtkBoxRepresentation* crop_box() const { return box_representation_.Get(); }
  bool CanUndo() const;
  bool CanRedo() const;
  void Undo();
  void Redo();

 signals:
  void loaded(const QString& title, qulonglong points);
  void failed(const QString& message);
  void editChanged(qulonglong kept, qulonglong selected);
  // A click (outside the selection modes) on a kept point: its index and coordinates.
  void pointPicked(qulonglong index, double x, double y, double z);

 protected:
  void SetInteracting(bool interacting) override;
  void Pick(int x, int y) override;
  void mousePressEvent(QMouseEvent* event) override;
  void mouseMoveEvent(QMouseEvent* event) override;
  void mouseReleaseEvent(QMouseEvent* event) override;
  void mouseDoubleClickEvent(QMouseEvent* event) override;
  void keyPressEvent(QKeyEvent* event) override;
  void paintEvent(QPaintEvent* event) override;

 private:
  void ShowKept();  // Rebuilds the drawn vertices and colours from the edit state.

  vtkNew<vtkPolyData> data_;
  vtkNew<vtkActor> actor_;
  vtkNew<vtkPolyData> lod_data_;  // Every k-th point, drawn while dragging.
  vtkNew<vtkActor> lod_actor_;
  size_t num_points_ = 0;
  QString title_;
  std::shared_ptr<const PointCloud> cloud_;
  std::unique_ptr<CloudEdit> edit_;
  std::vector<std::array<uint8_t, 3>> base_colors_;  // Per point of cloud_.
  Indices selection_;                                // Sorted, a subset of Kept().
  bool select_mode_ = false;
  bool polygon_mode_ = false;
  QPolygon polygon_;  // Vertices placed so far (widget coordinates).
  vtkNew<vtkBoxRepresentation> box_representation_;
  vtkNew<vtkBoxWidget2> box_widget_;
  QRubberBand* band_ = nullptr;
  QPoint band_origin_;
  CloudLoader loader_{this};  // Last: joined first, before the members it reaches.
};

}  // namespace piazza::ui
