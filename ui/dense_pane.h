#pragma once
// The Dense pane: any cloud, PLY, LAS or text (a dense result, a reference survey). Points
// keep their RGB colours; a cloud without colours is coloured by its first scalar field (a
// deviation map), else by elevation, on a ramp over the 2nd to 98th percentile. A dense
// cloud of Piazza's can instead be coloured by how many devices saw each point or by its
// photometric confidence. Eye-dome lighting (VTK's EDL pass: darkens each point by how far
// its neighbours on screen lie in front of it) makes surfaces read in 3D without normals.
// A mesh (PLY) is drawn shaded with smooth vertex normals. Loading runs on a worker
// thread; the cloud appears when it is read (the latest request wins).

#include <vtkNew.h>
#include <vtkSmartPointer.h>

#include <QPolygon>
#include <QRect>
#include <QString>

#include <Eigen/Core>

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
class vtkBillboardTextActor3D;
class vtkBoxRepresentation;
class vtkBoxWidget2;
class vtkEDLShading;
class vtkPolyData;

namespace piazza::ui {

enum class DenseColoring {
  kNatural,     // RGB, else the first scalar field, else elevation.
  kDevices,     // Number of devices that saw the point (field num_devices).
  kConfidence,  // Photometric confidence (field confidence), on a ramp over [0, 1].
};

class DensePane : public VtkView {
  Q_OBJECT

 public:
  explicit DensePane(QWidget* parent = nullptr);
  ~DensePane() override;

  // Reads the file on a worker thread; emits loaded() or failed().
  void Load(const std::filesystem::path& path);
  // The file last given to Load() (empty after SetCloud from memory).
  const std::filesystem::path& source() const { return source_; }
  // Shows a cloud already in memory (GUI thread); its edit history starts afresh.
  void SetCloud(const PointCloud& cloud, const QString& title);
  void SetCloud(std::shared_ptr<const PointCloud> cloud, const QString& title);
  size_t NumPoints() const { return num_points_; }
  // False (and the colours unchanged) when the cloud lacks the field the colouring needs.
  bool SetColoring(DenseColoring coloring);
  DenseColoring coloring() const { return coloring_; }
  void SetEyeDomeLighting(bool on);
  bool eye_dome_lighting() const { return eye_dome_; }
  // Reads a PLY mesh (GUI thread; throws std::runtime_error naming the file) and shows it
  // shaded; an empty path removes the mesh.
  void LoadMesh(const std::filesystem::path& path);
  size_t NumMeshFaces() const { return num_mesh_faces_; }
  void SetPointsVisible(bool on);
  // Numbered markers (alignment pairs picked so far: 1, 2, ...) drawn over the cloud in
  // `rgb`; an empty list removes them.
  void SetMarkers(const std::vector<Eigen::Vector3d>& points, const std::array<uint8_t, 3>& rgb);
  size_t NumMarkers() const { return marker_labels_.size(); }
  // Counts the clouds shown (SetCloud): tells whether the cloud shown is still the one that
  // something (picked points) refers to.
  uint64_t cloud_serial() const { return cloud_serial_; }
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
  // base_colors_ from the cloud and the colouring; false when the field is missing.
  bool ComputeBaseColors(DenseColoring coloring);

  vtkNew<vtkPolyData> data_;
  vtkNew<vtkActor> actor_;
  vtkNew<vtkPolyData> lod_data_;  // Every k-th point, drawn while dragging.
  vtkNew<vtkActor> lod_actor_;
  size_t num_points_ = 0;
  std::filesystem::path source_;
  std::filesystem::path shown_source_;  // The file of the cloud shown.
  DenseColoring coloring_ = DenseColoring::kNatural;
  bool eye_dome_ = false;
  vtkSmartPointer<vtkEDLShading> edl_;
  bool points_visible_ = true;
  vtkNew<vtkActor> mesh_actor_;
  vtkNew<vtkPolyData> marker_data_;
  vtkNew<vtkActor> marker_actor_;
  std::vector<vtkSmartPointer<vtkBillboardTextActor3D>> marker_labels_;
  uint64_t cloud_serial_ = 0;
  size_t num_mesh_faces_ = 0;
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
