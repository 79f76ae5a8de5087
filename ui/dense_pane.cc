#include "ui/dense_pane.h"

#include <vtkActor.h>
#include <vtkCellArray.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataMapper.h>
#include <vtkProperty.h>
#include <vtkRenderer.h>
#include <vtkUnsignedCharArray.h>

#include <vtkEDLShading.h>
#include <vtkOpenGLRenderer.h>
#include <vtkPLYReader.h>
#include <vtkPolyDataNormals.h>
#include <vtkRenderStepsPass.h>
#include <vtkRenderWindow.h>

#include <vtkBillboardTextActor3D.h>
#include <vtkBoxRepresentation.h>
#include <vtkBoxWidget2.h>
#include <vtkCamera.h>
#include <vtkMatrix4x4.h>
#include <vtkPointPicker.h>
#include <vtkTextProperty.h>

#include <QKeyEvent>
#include <QMetaObject>
#include <QMouseEvent>
#include <QPainter>
#include <QPen>
#include <QRubberBand>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>

#include <algorithm>
#include <stdexcept>
#include <thread>
#include <vector>

#include "core/compare/cloud_io.h"
#include "ui/palette.h"
#include "ui/point_cells.h"

namespace piazza::ui {
namespace {

// The 2nd and 98th percentiles of `values`.
std::pair<double, double> RobustRange(std::vector<float> values) {
  if (values.empty()) return {0.0, 1.0};
  const auto at = [&](double q) {
    const size_t k = std::min(values.size() - 1, static_cast<size_t>(q * values.size()));
    std::nth_element(values.begin(), values.begin() + k, values.end());
    return static_cast<double>(values[k]);
  };
  const double low = at(0.02), high = at(0.98);
  return {low, high > low ? high : low + 1.0};
}

}  // namespace

DensePane::DensePane(QWidget* parent) : VtkView(parent) {
  vtkNew<vtkPolyDataMapper> mapper;
  mapper->SetInputData(data_);
  mapper->SetColorModeToDirectScalars();
  actor_->SetMapper(mapper);
  actor_->GetProperty()->SetPointSize(1.5f);
  actor_->GetProperty()->LightingOff();
  renderer()->AddActor(actor_);
  vtkNew<vtkPolyDataMapper> lod_mapper;
  lod_mapper->SetInputData(lod_data_);
  lod_mapper->SetColorModeToDirectScalars();
  lod_actor_->SetMapper(lod_mapper);
  lod_actor_->GetProperty()->SetPointSize(1.5f);
  lod_actor_->GetProperty()->LightingOff();
  lod_actor_->VisibilityOff();
  renderer()->AddActor(lod_actor_);
  mesh_actor_->VisibilityOff();
  renderer()->AddActor(mesh_actor_);
  vtkNew<vtkPolyDataMapper> marker_mapper;
  marker_mapper->SetInputData(marker_data_);
  marker_actor_->SetMapper(marker_mapper);
  marker_actor_->GetProperty()->SetPointSize(11.0f);
  marker_actor_->GetProperty()->SetRenderPointsAsSpheres(true);
  marker_actor_->GetProperty()->LightingOff();
  marker_actor_->PickableOff();   // A click on a marker picks the cloud point under it.
  marker_actor_->UseBoundsOff();  // Markers never change how ResetCamera frames the cloud.
  marker_actor_->VisibilityOff();
  renderer()->AddActor(marker_actor_);
}

void DensePane::SetMarkers(const std::vector<Eigen::Vector3d>& points,
                           const std::array<uint8_t, 3>& rgb) {
  for (const auto& label : marker_labels_) renderer()->RemoveActor(label);
  marker_labels_.clear();
  vtkNew<vtkPoints> positions;
  positions->SetDataTypeToDouble();  // Georeferenced coordinates, as the cloud's.
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d& p = points[i];
    positions->InsertNextPoint(p.x(), p.y(), p.z());
    auto label = vtkSmartPointer<vtkBillboardTextActor3D>::New();
    label->SetInput(std::to_string(i + 1).c_str());
    label->SetPosition(p.x(), p.y(), p.z());
    label->SetDisplayOffset(8, 8);
    label->GetTextProperty()->SetFontSize(18);
    label->GetTextProperty()->SetBold(true);
    label->GetTextProperty()->SetColor(rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0);
    label->GetTextProperty()->SetShadow(true);
    label->PickableOff();
    label->UseBoundsOff();
    renderer()->AddActor(label);
    marker_labels_.push_back(label);
  }
  marker_data_->SetPoints(positions);
  marker_data_->SetVerts(VertexCells(static_cast<vtkIdType>(points.size())));
  marker_actor_->GetProperty()->SetColor(rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0);
  marker_actor_->SetVisibility(!points.empty());
  marker_data_->Modified();
  RequestRender();
}

void DensePane::SetInteracting(bool interacting) {
  const bool lighter = interacting && static_cast<vtkIdType>(num_points_) > kInteractivePoints;
  actor_->SetVisibility(points_visible_ && !lighter);
  lod_actor_->SetVisibility(points_visible_ && lighter);
}

DensePane::~DensePane() {
  if (edl_) edl_->ReleaseGraphicsResources(renderWindow());
}

void DensePane::Load(const std::filesystem::path& path) {
  source_ = path;
  loader_.Load(
      path,
      [this](std::shared_ptr<const PointCloud> cloud, const QString& title) {
        SetCloud(std::move(cloud), title);
      },
      [this](const QString& message) { emit failed(message); });
}

void DensePane::SetCloud(const PointCloud& cloud, const QString& title) {
  source_.clear();
  SetCloud(std::make_shared<const PointCloud>(cloud), title);
}

void DensePane::SetCloud(std::shared_ptr<const PointCloud> shown, const QString& title) {
  // The same file again (a live round republished it): keep the user's view.
  const bool same_source = !source_.empty() && source_ == shown_source_;
  shown_source_ = source_;
  cloud_ = std::move(shown);
  ++cloud_serial_;
  const PointCloud& cloud = *cloud_;
  edit_ = std::make_unique<CloudEdit>(cloud.size());
  selection_.clear();
  const auto n = static_cast<vtkIdType>(cloud.size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();  // Georeferenced coordinates would be centimetres off in float.
  points->SetNumberOfPoints(n);
  for (vtkIdType i = 0; i < n; ++i)
    points->SetPoint(i, cloud.points[static_cast<size_t>(i)].data());
  if (!ComputeBaseColors(coloring_)) {
    coloring_ = DenseColoring::kNatural;
    ComputeBaseColors(coloring_);
  }
  data_->SetPoints(points);
  lod_data_->SetPoints(points);
  num_points_ = cloud.size();
  title_ = title;
  ShowKept();
  if (!(same_source && user_moved_view())) ResetCamera();
  emit loaded(title_, static_cast<qulonglong>(num_points_));
}

bool DensePane::ComputeBaseColors(DenseColoring coloring) {
  const PointCloud& cloud = *cloud_;
  std::vector<Rgb> colors(cloud.size());
  if (coloring == DenseColoring::kDevices) {
    const ScalarField* devices = cloud.FindField("num_devices");
    if (devices == nullptr) return false;
    // One device: neutral grey; several: the sparse pane's shared-point colour, brighter
    // with each further device.
    const Rgb shared = SharedPointColor();
    for (size_t i = 0; i < cloud.size(); ++i) {
      const double n = devices->values[i];
      if (n < 1.5) {
        colors[i] = {150, 150, 150};
      } else {
        const double t = std::min(1.0, 0.6 + 0.2 * (n - 2.0));
        for (int c = 0; c < 3; ++c) colors[i][c] = static_cast<uint8_t>(shared[c] * t);
      }
    }
  } else if (coloring == DenseColoring::kConfidence) {
    const ScalarField* confidence = cloud.FindField("confidence");
    if (confidence == nullptr) return false;
    for (size_t i = 0; i < cloud.size(); ++i) colors[i] = RampColor(confidence->values[i]);
  } else if (cloud.HasColors()) {
    colors = cloud.colors;
  } else {
    std::vector<float> values;
    if (!cloud.fields.empty()) {
      const std::vector<double>& field = cloud.fields.front().values;
      values.assign(field.begin(), field.end());
    } else {
      for (const auto& p : cloud.points) values.push_back(static_cast<float>(p.z()));
    }
    const auto [low, high] = RobustRange(values);
    for (size_t i = 0; i < cloud.size(); ++i) {
      colors[i] = RampColor((values[i] - low) / (high - low));
    }
  }
  base_colors_ = std::move(colors);
  return true;
}

bool DensePane::SetColoring(DenseColoring coloring) {
  if (cloud_ && !ComputeBaseColors(coloring)) return false;
  coloring_ = coloring;
  if (cloud_) ShowKept();
  return true;
}

void DensePane::SetEyeDomeLighting(bool on) {
  eye_dome_ = on;
  auto* renderer_gl = vtkOpenGLRenderer::SafeDownCast(renderer());
  if (renderer_gl == nullptr) return;
  if (on && !edl_) {
    vtkNew<vtkRenderStepsPass> steps;
    edl_ = vtkSmartPointer<vtkEDLShading>::New();
    edl_->SetDelegatePass(steps);
    renderer_gl->SetPass(edl_);
  } else if (!on && edl_) {
    // The pass owns textures and framebuffers in the window's context: freed there.
    edl_->ReleaseGraphicsResources(renderWindow());
    renderer_gl->SetPass(nullptr);
    edl_ = nullptr;
  }
  RequestRender();
}

void DensePane::SetPointsVisible(bool on) {
  points_visible_ = on;
  actor_->SetVisibility(on);
  lod_actor_->SetVisibility(false);
  RequestRender();
}

void DensePane::LoadMesh(const std::filesystem::path& path) {
  if (path.empty()) {
    mesh_actor_->VisibilityOff();
    num_mesh_faces_ = 0;
    RequestRender();
    return;
  }
  if (!std::filesystem::exists(path)) throw std::runtime_error(path.string() + ": no such file");
  vtkNew<vtkPLYReader> reader;
  reader->SetFileName(path.string().c_str());
  reader->Update();
  vtkPolyData* mesh = reader->GetOutput();
  if (mesh == nullptr || mesh->GetNumberOfPolys() == 0) {
    throw std::runtime_error(path.string() + ": not a PLY mesh (no faces)");
  }
  vtkNew<vtkPolyDataNormals> normals;  // Smooth shading across faces.
  normals->SetInputData(mesh);
  normals->SplittingOff();
  normals->ConsistencyOn();
  normals->Update();
  vtkNew<vtkPolyDataMapper> mapper;
  mapper->SetInputConnection(normals->GetOutputPort());
  // Vertex colours when the mesh has them (Piazza's do), else a light grey.
  const bool colored = mesh->GetPointData()->GetScalars() != nullptr;
  mapper->SetScalarVisibility(colored);
  if (colored) mapper->SetColorModeToDirectScalars();
  mesh_actor_->SetMapper(mapper);
  mesh_actor_->GetProperty()->SetColor(0.82, 0.82, 0.80);
  mesh_actor_->GetProperty()->SetInterpolationToPhong();
  mesh_actor_->GetProperty()->SetSpecular(0.15);
  mesh_actor_->GetProperty()->SetSpecularPower(20.0);
  mesh_actor_->GetProperty()->LightingOn();
  mesh_actor_->VisibilityOn();
  num_mesh_faces_ = static_cast<size_t>(mesh->GetNumberOfPolys());
  if (num_points_ == 0) ResetCamera();
  RequestRender();
}

const Indices& DensePane::Kept() const {
  static const Indices kNone;
  return edit_ ? edit_->Kept() : kNone;
}

PointCloud DensePane::KeptCloud() const {
  return cloud_ ? SelectPoints(*cloud_, Kept()) : PointCloud();
}

void DensePane::ShowKept() {
  const Indices& kept = Kept();
  const auto n = static_cast<vtkIdType>(kept.size());
  vtkNew<vtkCellArray> verts;
  vtkNew<vtkCellArray> lod_verts;
  const vtkIdType step = InteractiveStep(n);
  for (vtkIdType k = 0; k < n; ++k) {
    const auto id = static_cast<vtkIdType>(kept[static_cast<size_t>(k)]);
    verts->InsertNextCell(1, &id);
    if (k % step == 0) lod_verts->InsertNextCell(1, &id);
  }
  vtkNew<vtkUnsignedCharArray> colors;
  colors->SetNumberOfComponents(3);
  colors->SetNumberOfTuples(static_cast<vtkIdType>(base_colors_.size()));
  for (size_t i = 0; i < base_colors_.size(); ++i) {
    colors->SetTypedTuple(static_cast<vtkIdType>(i), base_colors_[i].data());
  }
  const Rgb highlight = SharedPointColor();
  for (const size_t i : selection_)
    colors->SetTypedTuple(static_cast<vtkIdType>(i), highlight.data());
  data_->SetVerts(verts);
  data_->GetPointData()->SetScalars(colors);
  data_->Modified();
  lod_data_->SetVerts(lod_verts);
  lod_data_->GetPointData()->SetScalars(colors);
  lod_data_->Modified();
  RequestRender();
  emit editChanged(static_cast<qulonglong>(kept.size()),
                   static_cast<qulonglong>(selection_.size()));
}

void DensePane::SetSelectMode(bool on) {
  select_mode_ = on;
  if (on) polygon_mode_ = false;
  polygon_.clear();
  setCursor(on ? Qt::CrossCursor : Qt::ArrowCursor);
  update();
}

void DensePane::SetPolygonMode(bool on) {
  polygon_mode_ = on;
  if (on) select_mode_ = false;
  polygon_.clear();
  setCursor(on ? Qt::CrossCursor : Qt::ArrowCursor);
  update();
}

size_t DensePane::SelectInPolygon(const QPolygon& polygon) {
  if (!cloud_) return 0;
  // The kept points projected with the camera's composite matrix (world -> normalised
  // view), then to widget coordinates: one matrix product per point, no VTK call per point.
  const double aspect = static_cast<double>(width()) / std::max(1, height());
  vtkMatrix4x4* matrix =
      renderer()->GetActiveCamera()->GetCompositeProjectionTransformMatrix(aspect, -1, 1);
  Eigen::Matrix4d m;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) m(r, c) = matrix->GetElement(r, c);
  }
  const QRect bounds = polygon.boundingRect();
  Indices selected;
  for (const size_t i : Kept()) {
    const Eigen::Vector4d p = m * cloud_->points[i].homogeneous();
    if (!(p.w() > 0)) continue;  // Behind the camera.
    const double x = (p.x() / p.w() + 1.0) * 0.5 * width();
    const double y = (1.0 - p.y() / p.w()) * 0.5 * height();
    const QPoint point(static_cast<int>(std::lround(x)), static_cast<int>(std::lround(y)));
    if (bounds.contains(point) && polygon.containsPoint(point, Qt::OddEvenFill)) {
      selected.push_back(i);
    }
  }
  SelectIndices(selected);
  return selection_.size();
}

size_t DensePane::SelectInRect(const QRect& rect) {
  return SelectInPolygon(QPolygon(rect.normalized(), /*closed=*/true));
}

void DensePane::SelectIndices(const Indices& indices) {
  selection_.clear();
  const Indices& kept = Kept();
  Indices sorted = indices;
  std::sort(sorted.begin(), sorted.end());
  std::set_intersection(sorted.begin(), sorted.end(), kept.begin(), kept.end(),
                        std::back_inserter(selection_));
  ShowKept();
}

void DensePane::ClearSelection() { SelectIndices({}); }

void DensePane::DeleteSelection() {
  if (!edit_ || selection_.empty()) return;
  edit_->Remove(selection_);
  selection_.clear();
  ShowKept();
}

void DensePane::KeepSelection() {
  if (!edit_ || selection_.empty()) return;
  edit_->Apply(selection_);
  selection_.clear();
  ShowKept();
}

void DensePane::ApplyKept(Indices kept) {
  if (!edit_) return;
  edit_->Apply(std::move(kept));
  selection_.clear();
  ShowKept();
}

void DensePane::ShowCropBox(bool on) {
  if (!on || !cloud_ || Kept().empty()) {
    box_widget_->Off();
    RequestRender();
    return;
  }
  Eigen::Vector3d min = cloud_->points[Kept().front()], max = min;
  for (const size_t i : Kept()) {
    min = min.cwiseMin(cloud_->points[i]);
    max = max.cwiseMax(cloud_->points[i]);
  }
  const double pad = 1e-3 * std::max(1e-9, (max - min).norm());
  double placed[6];
  for (int k = 0; k < 3; ++k) {
    placed[2 * k] = min[k] - pad;
    placed[2 * k + 1] = max[k] + pad;
  }
  box_representation_->SetPlaceFactor(1.0);
  box_representation_->PlaceWidget(placed);
  box_widget_->SetInteractor(interactor());
  box_widget_->SetRepresentation(box_representation_);
  box_widget_->On();
  RequestRender();
}

bool DensePane::crop_box_shown() const { return box_widget_->GetEnabled() != 0; }

size_t DensePane::ApplyCropBox() {
  if (!crop_box_shown() || !cloud_) return Kept().size();
  // The box as it is now (moved, scaled, maybe rotated): its corners 0 (min corner), 1, 3
  // and 4 span its three edges; a point is inside when its coordinates along them are in
  // [0, 1].
  vtkNew<vtkPolyData> box;
  box_representation_->GetPolyData(box);
  Eigen::Vector3d corner[8];
  for (int c = 0; c < 8; ++c) box->GetPoint(c, corner[c].data());
  const Eigen::Vector3d edges[3] = {corner[1] - corner[0], corner[3] - corner[0],
                                    corner[4] - corner[0]};
  Indices inside;
  for (const size_t i : Kept()) {
    const Eigen::Vector3d d = cloud_->points[i] - corner[0];
    bool in = true;
    for (const Eigen::Vector3d& edge : edges) {
      const double t = d.dot(edge) / std::max(edge.squaredNorm(), 1e-300);
      in = in && t >= 0.0 && t <= 1.0;
    }
    if (in) inside.push_back(i);
  }
  ShowCropBox(false);
  ApplyKept(std::move(inside));
  return Kept().size();
}

bool DensePane::CanUndo() const { return edit_ && edit_->CanUndo(); }
bool DensePane::CanRedo() const { return edit_ && edit_->CanRedo(); }

void DensePane::Undo() {
  if (!CanUndo()) return;
  edit_->Undo();
  selection_.clear();
  ShowKept();
}

void DensePane::Redo() {
  if (!CanRedo()) return;
  edit_->Redo();
  selection_.clear();
  ShowKept();
}

void DensePane::Pick(int x, int y) {
  if (!cloud_) return;
  vtkNew<vtkPointPicker> picker;
  picker->SetTolerance(0.01);
  if (!picker->Pick(x, y, 0, renderer()) || picker->GetActor() != actor_.Get()) return;
  const vtkIdType id = picker->GetPointId();
  if (id < 0 || static_cast<size_t>(id) >= cloud_->size()) return;
  const Eigen::Vector3d& p = cloud_->points[static_cast<size_t>(id)];  // Double precision.
  emit pointPicked(static_cast<qulonglong>(id), p.x(), p.y(), p.z());
}

void DensePane::mouseDoubleClickEvent(QMouseEvent* event) {
  if (!polygon_mode_) return VtkView::mouseDoubleClickEvent(event);
  // The double click places the last vertex (its press may or may not have come first).
  if (polygon_.isEmpty() || polygon_.last() != event->position().toPoint()) {
    polygon_ << event->position().toPoint();
  }
  if (polygon_.size() >= 3) SelectInPolygon(polygon_);
  polygon_.clear();
  update();
}

void DensePane::keyPressEvent(QKeyEvent* event) {
  if (polygon_mode_ && event->key() == Qt::Key_Escape) {
    polygon_.clear();
    update();
    return;
  }
  VtkView::keyPressEvent(event);
}

void DensePane::paintEvent(QPaintEvent* event) {
  VtkView::paintEvent(event);
  if (!polygon_mode_ || polygon_.isEmpty()) return;
  QPainter painter(this);
  painter.setPen(QPen(QColor(255, 221, 0), 1.5));
  painter.drawPolyline(polygon_);
  for (const QPoint& vertex : polygon_) painter.drawEllipse(vertex, 3, 3);
}

void DensePane::mousePressEvent(QMouseEvent* event) {
  if (polygon_mode_ && event->button() == Qt::LeftButton) {
    // A double click sends press, release, double-click, release: one vertex per click.
    if (polygon_.isEmpty() || polygon_.last() != event->position().toPoint()) {
      polygon_ << event->position().toPoint();
    }
    update();
    return;
  }
  if (!select_mode_ || event->button() != Qt::LeftButton) return VtkView::mousePressEvent(event);
  band_origin_ = event->position().toPoint();
  if (band_ == nullptr) band_ = new QRubberBand(QRubberBand::Rectangle, this);
  band_->setGeometry(QRect(band_origin_, QSize()));
  band_->show();
}

void DensePane::mouseMoveEvent(QMouseEvent* event) {
  if (!select_mode_ || band_ == nullptr || !band_->isVisible()) {
    return VtkView::mouseMoveEvent(event);
  }
  band_->setGeometry(QRect(band_origin_, event->position().toPoint()).normalized());
}

void DensePane::mouseReleaseEvent(QMouseEvent* event) {
  if (polygon_mode_ && event->button() == Qt::LeftButton) return;
  if (!select_mode_ || band_ == nullptr || !band_->isVisible()) {
    return VtkView::mouseReleaseEvent(event);
  }
  band_->hide();
  SelectInRect(QRect(band_origin_, event->position().toPoint()));
}

}  // namespace piazza::ui
