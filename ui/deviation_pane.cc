#include "ui/deviation_pane.h"

#include <vtkActor.h>
#include <vtkLookupTable.h>
#include <vtkPointData.h>
#include <vtkPointPicker.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataMapper.h>
#include <vtkProperty.h>
#include <vtkRenderer.h>
#include <vtkScalarBarActor.h>
#include <vtkTextProperty.h>
#include <vtkUnsignedCharArray.h>

#include <QMetaObject>
#include <QPainter>

#include <algorithm>
#include <cmath>

#include "core/compare/cloud_io.h"
#include "core/compare/m3c2.h"
#include "ui/point_cells.h"

namespace piazza::ui {
namespace {

constexpr int kHistogramBins = 41;
constexpr std::array<uint8_t, 3> kNoDistance = {70, 70, 70};
constexpr std::array<uint8_t, 3> kInsignificant = {175, 175, 175};

// Moreland's cool-warm map at t in [-1, 1].
std::array<uint8_t, 3> CoolWarm(double t) {
  t = std::clamp(t, -1.0, 1.0);
  constexpr double kBlue[3] = {59, 76, 192}, kWhite[3] = {242, 242, 242}, kRed[3] = {180, 4, 38};
  const double* end = t < 0 ? kBlue : kRed;
  const double f = std::abs(t);
  std::array<uint8_t, 3> rgb{};
  for (int k = 0; k < 3; ++k) {
    rgb[k] = static_cast<uint8_t>(std::lround(kWhite[k] * (1 - f) + end[k] * f));
  }
  return rgb;
}

const std::vector<double>* FieldValues(const PointCloud& cloud, const char* name) {
  const ScalarField* field = FindM3c2Field(cloud, name);
  return field != nullptr ? &field->values : nullptr;
}

}  // namespace

std::array<uint8_t, 3> DeviationPane::ColorOf(double distance, double range) {
  if (!std::isfinite(distance)) return kNoDistance;
  return CoolWarm(range > 0 ? distance / range : 0.0);
}

DeviationPane::DeviationPane(QWidget* parent) : VtkView(parent) {
  vtkNew<vtkPolyDataMapper> mapper;
  mapper->SetInputData(data_);
  mapper->SetColorModeToDirectScalars();
  actor_->SetMapper(mapper);
  actor_->GetProperty()->SetPointSize(3.0f);
  actor_->GetProperty()->LightingOff();
  renderer()->AddActor(actor_);
  lookup_->SetNumberOfTableValues(256);
  for (int i = 0; i < 256; ++i) {
    const auto rgb = CoolWarm(2.0 * i / 255.0 - 1.0);
    lookup_->SetTableValue(i, rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, 1.0);
  }
  scalar_bar_->SetLookupTable(lookup_);
  scalar_bar_->SetTitle("M3C2 distance");
  scalar_bar_->SetNumberOfLabels(5);
  scalar_bar_->SetLabelFormat("%+.3g");
  scalar_bar_->SetWidth(0.09);
  scalar_bar_->SetHeight(0.5);
  scalar_bar_->SetPosition(0.89, 0.25);
  scalar_bar_->GetTitleTextProperty()->SetFontSize(14);
  scalar_bar_->GetLabelTextProperty()->SetFontSize(12);
  scalar_bar_->VisibilityOff();
  renderer()->AddActor2D(scalar_bar_);
}

DeviationPane::~DeviationPane() = default;

void DeviationPane::Load(const std::filesystem::path& path) {
  loader_.Load(
      path,
      [this](std::shared_ptr<const PointCloud> cloud, const QString& title) {
        SetResult(std::move(cloud), title);
      },
      [this](const QString& message) { emit failed(message); });
}

void DeviationPane::SetResult(std::shared_ptr<const PointCloud> result, const QString& title) {
  const std::vector<double>* distance = FieldValues(*result, "M3C2 distance");
  if (distance == nullptr) {
    emit failed(title + " has no \"M3C2 distance\" field: not an M3C2 result");
    return;
  }
  result_ = std::move(result);
  distance_ = distance;
  significant_ = FieldValues(*result_, "significant change");
  title_ = title;
  // Default range: the 98th percentile of |d|, so a few outliers do not wash out the map.
  std::vector<double> magnitudes;
  for (const double d : *distance_) {
    if (std::isfinite(d)) magnitudes.push_back(std::abs(d));
  }
  range_ = 1.0;
  if (!magnitudes.empty()) {
    const size_t k = std::min(magnitudes.size() - 1, magnitudes.size() * 98 / 100);
    std::nth_element(magnitudes.begin(), magnitudes.begin() + static_cast<long>(k),
                     magnitudes.end());
    if (magnitudes[k] > 0) range_ = magnitudes[k];
  }
  const auto n = static_cast<vtkIdType>(result_->size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();  // Georeferenced coordinates keep their precision.
  points->SetNumberOfPoints(n);
  for (vtkIdType i = 0; i < n; ++i) {
    points->SetPoint(i, result_->points[static_cast<size_t>(i)].data());
  }
  data_->SetPoints(points);
  data_->SetVerts(VertexCells(n));
  scalar_bar_->VisibilityOn();
  Recolor();
  ResetCamera();
  emit loaded(title_, static_cast<qulonglong>(n));
}

void DeviationPane::SetRange(double range) {
  if (!(range > 0) || !std::isfinite(range)) return;
  range_ = range;
  Recolor();
}

void DeviationPane::SetUnits(const QString& name, double factor) {
  if (!(factor > 0)) return;
  units_ = name;
  units_factor_ = factor;
  Recolor();
}

void DeviationPane::SetSignificantOnly(bool on) {
  significant_only_ = on;
  Recolor();
}

void DeviationPane::Recolor() {
  if (!result_) return;
  const auto n = static_cast<vtkIdType>(result_->size());
  vtkNew<vtkUnsignedCharArray> colors;
  colors->SetNumberOfComponents(3);
  colors->SetNumberOfTuples(n);
  for (vtkIdType i = 0; i < n; ++i) {
    const auto k = static_cast<size_t>(i);
    std::array<uint8_t, 3> rgb = ColorOf((*distance_)[k], range_);
    if (significant_only_ && std::isfinite((*distance_)[k]) &&
        (significant_ == nullptr || !((*significant_)[k] > 0.5))) {
      rgb = kInsignificant;
    }
    colors->SetTypedTuple(i, rgb.data());
  }
  data_->GetPointData()->SetScalars(colors);
  data_->Modified();
  lookup_->SetTableRange(-range_ * units_factor_, range_ * units_factor_);
  const std::string title =
      "M3C2 distance [" + units_.toStdString() + "]" + (significant_only_ ? "\n(significant)" : "");
  scalar_bar_->SetTitle(title.c_str());
  RequestRender();
  emit changed();
}

void DeviationPane::Pick(int x, int y) {
  if (!result_) return;
  vtkNew<vtkPointPicker> picker;
  picker->SetTolerance(0.01);
  if (!picker->Pick(x, y, 0, renderer()) || picker->GetActor() != actor_.Get()) return;
  const vtkIdType id = picker->GetPointId();
  if (id >= 0) emit pointPicked(static_cast<int>(id));
}

DeviationHistogram::DeviationHistogram(const DeviationPane* pane, QWidget* parent)
    : QWidget(parent), pane_(pane) {
  setMinimumHeight(100);
  connect(pane, &DeviationPane::changed, this, &DeviationHistogram::Update);
}

void DeviationHistogram::Update() {
  counts_.assign(kHistogramBins, 0);
  const PointCloud* result = pane_->result();
  const std::vector<double>* distance =
      result != nullptr ? FieldValues(*result, "M3C2 distance") : nullptr;
  if (distance != nullptr) {
    const double range = pane_->range();
    for (const double d : *distance) {
      if (!std::isfinite(d)) continue;
      const double t = std::clamp((d + range) / (2 * range), 0.0, 1.0);
      ++counts_[std::min<size_t>(kHistogramBins - 1, static_cast<size_t>(t * kHistogramBins))];
    }
  }
  update();
}

void DeviationHistogram::paintEvent(QPaintEvent* /*event*/) {
  QPainter painter(this);
  // Dark, as the panes are: the white bars around 0 must show.
  painter.fillRect(rect(), QColor(40, 42, 48));
  if (counts_.empty()) return;
  const size_t peak = std::max<size_t>(1, *std::max_element(counts_.begin(), counts_.end()));
  const double range = pane_->range();
  const int text_height = fontMetrics().height();
  const QRectF area(4, 4, width() - 8, height() - 8 - text_height);
  const double bar = area.width() / static_cast<double>(counts_.size());
  for (size_t b = 0; b < counts_.size(); ++b) {
    const double centre = -range + (b + 0.5) * 2 * range / static_cast<double>(counts_.size());
    const auto rgb = DeviationPane::ColorOf(centre, range);
    // At least a pixel for a bin that holds anything: a few outliers must stay visible.
    const double h = counts_[b] == 0
                         ? 0.0
                         : std::max(1.0, area.height() * static_cast<double>(counts_[b]) /
                                             static_cast<double>(peak));
    painter.fillRect(QRectF(area.left() + b * bar, area.bottom() - h, bar - 1, h),
                     QColor(rgb[0], rgb[1], rgb[2]));
  }
  painter.setPen(QColor(230, 230, 230));
  const QRectF labels(area.left(), area.bottom() + 2, area.width(), text_height);
  painter.drawText(labels, Qt::AlignLeft, QString::number(-range, 'g', 3));
  painter.drawText(labels, Qt::AlignHCenter, "0");
  painter.drawText(labels, Qt::AlignRight, QString::number(range, 'g', 3));
}

}  // namespace piazza::ui
