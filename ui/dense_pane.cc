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

#include <QMetaObject>

#include <algorithm>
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
}

void DensePane::SetInteracting(bool interacting) {
  const bool lighter = interacting && static_cast<vtkIdType>(num_points_) > kInteractivePoints;
  actor_->SetVisibility(!lighter);
  lod_actor_->SetVisibility(lighter);
}

DensePane::~DensePane() {
  for (std::thread& loader : loaders_) {
    if (loader.joinable()) loader.join();
  }
}

void DensePane::Load(const std::filesystem::path& path) {
  // The latest request wins: a slow earlier read that ends later is dropped. The threads are
  // joined when the pane goes, so they never post to a destroyed pane.
  const uint64_t generation = ++generation_;
  const QString title = QString::fromStdString(path.filename().string());
  loaders_.emplace_back([this, path, title, generation] {
    try {
      auto cloud = std::make_shared<PointCloud>(ReadCloud(path));
      QMetaObject::invokeMethod(
          this,
          [this, cloud, title, generation] {
            if (generation == generation_) SetCloud(*cloud, title);
          },
          Qt::QueuedConnection);
    } catch (const std::exception& error) {
      const QString message = QString::fromStdString(error.what());
      QMetaObject::invokeMethod(
          this,
          [this, message, generation] {
            if (generation == generation_) emit failed(message);
          },
          Qt::QueuedConnection);
    }
  });
}

void DensePane::SetCloud(const PointCloud& cloud, const QString& title) {
  const auto n = static_cast<vtkIdType>(cloud.size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToFloat();
  points->SetNumberOfPoints(n);
  for (vtkIdType i = 0; i < n; ++i)
    points->SetPoint(i, cloud.points[static_cast<size_t>(i)].data());
  vtkNew<vtkUnsignedCharArray> colors;
  colors->SetNumberOfComponents(3);
  colors->SetNumberOfTuples(n);
  if (cloud.HasColors()) {
    for (vtkIdType i = 0; i < n; ++i) {
      colors->SetTypedTuple(i, cloud.colors[static_cast<size_t>(i)].data());
    }
  } else {
    std::vector<float> values;
    if (!cloud.fields.empty()) {
      const std::vector<double>& field = cloud.fields.front().values;
      values.assign(field.begin(), field.end());
    } else {
      for (const auto& p : cloud.points) values.push_back(static_cast<float>(p.z()));
    }
    const auto [low, high] = RobustRange(values);
    for (vtkIdType i = 0; i < n; ++i) {
      const Rgb color = RampColor((values[static_cast<size_t>(i)] - low) / (high - low));
      colors->SetTypedTuple(i, color.data());
    }
  }
  data_->SetPoints(points);
  data_->SetVerts(VertexCells(n));
  data_->GetPointData()->SetScalars(colors);
  data_->Modified();
  lod_data_->SetPoints(points);
  lod_data_->SetVerts(VertexCells(n, InteractiveStep(n)));
  lod_data_->GetPointData()->SetScalars(colors);
  lod_data_->Modified();
  num_points_ = cloud.size();
  title_ = title;
  ResetCamera();
  emit loaded(title_, static_cast<qulonglong>(num_points_));
}

}  // namespace piazza::ui
