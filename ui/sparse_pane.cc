#include "ui/sparse_pane.h"

#include <vtkActor.h>
#include <vtkCamera.h>
#include <vtkCellArray.h>
#include <vtkCellData.h>
#include <vtkPointData.h>
#include <vtkPointPicker.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataMapper.h>
#include <vtkProperty.h>
#include <vtkRenderer.h>
#include <vtkUnsignedCharArray.h>

#include <algorithm>
#include <chrono>
#include <vector>

#include "ui/point_cells.h"

namespace piazza::ui {
namespace {

Eigen::Vector3d CenterOf(const Rigid3d& cam_from_world) {
  return cam_from_world.Inverse().translation;
}

double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

vtkSmartPointer<vtkPolyDataMapper> MakeMapper(vtkPolyData* data) {
  auto mapper = vtkSmartPointer<vtkPolyDataMapper>::New();
  mapper->SetInputData(data);
  mapper->SetScalarModeToDefault();
  mapper->SetColorModeToDirectScalars();
  mapper->ScalarVisibilityOn();
  return mapper;
}

}  // namespace

SparsePane::SparsePane(QWidget* parent) : VtkView(parent) {
  point_colors_->SetNumberOfComponents(3);
  point_colors_->SetName("colors");
  point_data_->SetPoints(points_);
  point_data_->SetVerts(VertexCells(0));
  point_lod_data_->SetVerts(VertexCells(0));
  point_data_->GetPointData()->SetScalars(point_colors_);
  point_actor_->SetMapper(MakeMapper(point_data_));
  point_actor_->GetProperty()->SetPointSize(2.0f);
  point_actor_->GetProperty()->LightingOff();
  point_lod_data_->SetPoints(points_);
  point_lod_data_->GetPointData()->SetScalars(point_colors_);
  point_lod_actor_->SetMapper(MakeMapper(point_lod_data_));
  point_lod_actor_->GetProperty()->SetPointSize(2.0f);
  point_lod_actor_->GetProperty()->LightingOff();
  point_lod_actor_->VisibilityOff();

  frustum_colors_->SetNumberOfComponents(3);
  frustum_colors_->SetName("colors");
  frustum_data_->SetPoints(frustum_points_);
  frustum_data_->SetLines(frustum_lines_);
  frustum_data_->GetCellData()->SetScalars(frustum_colors_);
  frustum_actor_->SetMapper(MakeMapper(frustum_data_));
  frustum_actor_->GetProperty()->SetLineWidth(1.5f);
  frustum_actor_->GetProperty()->LightingOff();

  renderer()->AddActor(point_actor_);
  renderer()->AddActor(point_lod_actor_);
  renderer()->AddActor(frustum_actor_);

  update_timer_.setSingleShot(true);
  connect(&update_timer_, &QTimer::timeout, this, &SparsePane::Apply);
}

SparsePane::~SparsePane() = default;

void SparsePane::SetSnapshot(std::shared_ptr<const ModelSnapshot> snapshot) {
  pending_ = std::move(snapshot);
  has_pending_ = true;
  if (!update_timer_.isActive()) update_timer_.start(updates_ == 0 ? 0 : min_update_interval_ms_);
}

void SparsePane::Flush() {
  update_timer_.stop();
  if (has_pending_) Apply();
}

void SparsePane::SetColoring(PointColoring coloring) {
  if (coloring == coloring_) return;
  coloring_ = coloring;
  UpdatePoints();
  RequestRender();
}

size_t SparsePane::NumCameras() const { return shown_ ? shown_->cameras.size() : 0; }
size_t SparsePane::NumPoints() const { return shown_ ? shown_->points.size() : 0; }

Rgb SparsePane::ColorOfDevice(device_t device) const {
  const auto it = device_rank_.find(device);
  return DeviceColor(it == device_rank_.end() ? 0 : it->second);
}

void SparsePane::Apply() {
  has_pending_ = false;
  shown_ = std::move(pending_);
  pending_.reset();
  device_rank_.clear();
  if (shown_) {
    for (const auto& [id, device] : shown_->devices) device_rank_.emplace(id, device_rank_.size());
  }
  UpdateCameras();
  UpdatePoints();
  SetInteracting(interacting_);  // A new snapshot during a drag keeps the lighter detail.
  ++updates_;
  // The view follows the growing model until the user moves it.
  if (!user_moved_view() && NumCameras() > 0) FollowModel();
  RequestRender();
  emit snapshotShown(shown_ ? shown_->version : 0, static_cast<int>(NumCameras()),
                     static_cast<int>(NumPoints()));
}

void SparsePane::FollowModel() {
  // From behind the first camera and above it (COLMAP's y axis points down in the image),
  // looking at the median point, then fitted.
  const auto& first = shown_->cameras.front();
  const Eigen::Vector3d centre = CenterOf(first.cam_from_world);
  const Eigen::Vector3d up =
      -(first.cam_from_world.rotation.conjugate() * Eigen::Vector3d::UnitY());
  Eigen::Vector3d target =
      centre + first.cam_from_world.rotation.conjugate() * Eigen::Vector3d::UnitZ();
  if (!shown_->points.empty()) {
    std::vector<double> coordinates[3];
    for (const auto& point : shown_->points) {
      for (int k = 0; k < 3; ++k) coordinates[k].push_back(point.xyz[k]);
    }
    for (int k = 0; k < 3; ++k) target[k] = Median(coordinates[k]);
  }
  Eigen::Vector3d away = centre - target;
  const double distance = std::max(1e-6, away.norm());
  away /= distance;
  const Eigen::Vector3d eye = target + (away + 0.8 * up).normalized() * distance;
  vtkCamera* camera = renderer()->GetActiveCamera();
  camera->SetFocalPoint(target.data());
  camera->SetPosition(eye.data());
  camera->SetViewUp(up.data());
  // Fitted to the cameras and the 2nd to 98th percentile of the points, so a few stray
  // points far out do not shrink the model to a speck.
  double bounds[6] = {1e300, -1e300, 1e300, -1e300, 1e300, -1e300};
  const auto include = [&bounds](int k, double low, double high) {
    bounds[2 * k] = std::min(bounds[2 * k], low);
    bounds[2 * k + 1] = std::max(bounds[2 * k + 1], high);
  };
  for (const auto& view : shown_->cameras) {
    const Eigen::Vector3d c = CenterOf(view.cam_from_world);
    for (int k = 0; k < 3; ++k) include(k, c[k], c[k]);
  }
  if (!shown_->points.empty()) {
    std::vector<double> coordinates;
    for (int k = 0; k < 3; ++k) {
      coordinates.clear();
      for (const auto& point : shown_->points) coordinates.push_back(point.xyz[k]);
      std::sort(coordinates.begin(), coordinates.end());
      include(k, coordinates[coordinates.size() / 50], coordinates[coordinates.size() * 49 / 50]);
    }
  }
  renderer()->ResetCamera(bounds);
  renderer()->ResetCameraClippingRange();
  RequestRender();
}

void SparsePane::UpdatePoints() {
  const size_t n = NumPoints();
  if (static_cast<size_t>(points_->GetNumberOfPoints()) != n) {
    points_->SetNumberOfPoints(static_cast<vtkIdType>(n));
    // One vertex per point: the cells only change with the count.
    point_data_->SetVerts(VertexCells(static_cast<vtkIdType>(n)));
    point_lod_data_->SetVerts(
        VertexCells(static_cast<vtkIdType>(n), InteractiveStep(static_cast<vtkIdType>(n))));
  }
  point_colors_->SetNumberOfTuples(static_cast<vtkIdType>(n));
  // Scales of the scalar colourings: 2 px of error, tracks of 2 to 12 observations.
  for (size_t i = 0; i < n; ++i) {
    const ModelSnapshot::PointView& point = shown_->points[i];
    points_->SetPoint(static_cast<vtkIdType>(i), point.xyz.data());
    Rgb color{};
    switch (coloring_) {
      case PointColoring::kDevice:
        // With one device, its colour on every point would hide the cameras (drawn in it)
        // and say nothing: the points keep their own colours.
        if (device_rank_.size() <= 1) {
          color = point.color;
        } else {
          color = point.devices.size() > 1
                      ? SharedPointColor()
                      : ColorOfDevice(point.devices.empty() ? 0 : point.devices[0]);
        }
        break;
      case PointColoring::kRgb:
        color = point.color;
        break;
      case PointColoring::kError:
        color = RampColor(point.error / 2.0);
        break;
      case PointColoring::kTrackLength:
        color = RampColor((static_cast<double>(point.track_length) - 2.0) / 10.0);
        break;
    }
    point_colors_->SetTypedTuple(static_cast<vtkIdType>(i), color.data());
  }
  points_->Modified();
  point_colors_->Modified();
  point_data_->Modified();
  point_lod_data_->Modified();
}

void SparsePane::SetInteracting(bool interacting) {
  interacting_ = interacting;
  const bool lighter = interacting && points_->GetNumberOfPoints() > kInteractivePoints;
  point_actor_->SetVisibility(!lighter);
  point_lod_actor_->SetVisibility(lighter);
}

void SparsePane::UpdateCameras() {
  frustum_points_->Reset();
  frustum_lines_->Reset();
  frustum_colors_->Reset();
  if (!shown_ || shown_->cameras.empty()) {
    frustum_data_->Modified();
    return;
  }
  // Frustum size: a fraction of the typical distance from the cameras to the scene (the
  // median point), or of the cameras' spread when there are no points yet.
  std::vector<double> coordinates[3];
  for (const auto& point : shown_->points) {
    for (int k = 0; k < 3; ++k) coordinates[k].push_back(point.xyz[k]);
  }
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  if (!shown_->points.empty()) {
    for (int k = 0; k < 3; ++k) centre[k] = Median(coordinates[k]);
  } else {
    for (const auto& camera : shown_->cameras) centre += CenterOf(camera.cam_from_world);
    centre /= static_cast<double>(shown_->cameras.size());
  }
  std::vector<double> distances;
  for (const auto& camera : shown_->cameras) {
    distances.push_back((CenterOf(camera.cam_from_world) - centre).norm());
  }
  const double scale = Median(distances);
  frustum_depth_ = scale > 1e-9 ? 0.1 * scale : 0.1;

  for (const auto& view : shown_->cameras) {
    const Rigid3d world_from_cam = view.cam_from_world.Inverse();
    const double f = std::max(1.0, view.camera.MeanFocalLength());
    const double w = static_cast<double>(std::max<size_t>(1, view.camera.width));
    const double h = static_cast<double>(std::max<size_t>(1, view.camera.height));
    const double cx = view.camera.PrincipalPointX(), cy = view.camera.PrincipalPointY();
    const double d = frustum_depth_;
    const vtkIdType base = frustum_points_->GetNumberOfPoints();
    const Eigen::Vector3d apex = world_from_cam.translation;
    frustum_points_->InsertNextPoint(apex.data());
    for (const auto& [u, v] : {std::pair{0.0, 0.0}, {w, 0.0}, {w, h}, {0.0, h}}) {
      const Eigen::Vector3d corner =
          world_from_cam * Eigen::Vector3d((u - cx) / f * d, (v - cy) / f * d, d);
      frustum_points_->InsertNextPoint(corner.data());
    }
    const Rgb color = ColorOfDevice(view.device_id);
    const vtkIdType edges[8][2] = {{0, 1}, {0, 2}, {0, 3}, {0, 4}, {1, 2}, {2, 3}, {3, 4}, {4, 1}};
    for (const auto& edge : edges) {
      const vtkIdType ids[2] = {base + edge[0], base + edge[1]};
      frustum_lines_->InsertNextCell(2, ids);
      frustum_colors_->InsertNextTypedTuple(color.data());
    }
  }
  frustum_points_->Modified();
  frustum_data_->Modified();
}

void SparsePane::Pick(int x, int y) {
  if (!shown_) return;
  vtkNew<vtkPointPicker> picker;
  picker->SetTolerance(0.01);
  if (!picker->Pick(x, y, 0, renderer())) return;
  const vtkIdType id = picker->GetPointId();
  if (id < 0) return;
  if (picker->GetActor() == point_actor_.Get()) {
    emit pointPicked(static_cast<int>(id));
  } else if (picker->GetActor() == frustum_actor_.Get()) {
    emit cameraPicked(static_cast<int>(id / 5));
  }
}

}  // namespace piazza::ui
