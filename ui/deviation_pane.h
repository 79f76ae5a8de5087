#pragma once
// The Deviation pane: an M3C2 result (core points with CloudCompare's M3C2 fields) on a
// diverging colour map centred on 0 (blue below, white at 0, red above) over a symmetric
// range the user sets, with a scalar bar in the cloud's units. Core points without a
// distance (NaN: an empty cylinder or no normal) are dark grey; with "significant only",
// points whose change is below the level of detection are light grey. A click on a point
// emits pointPicked (the Inspector shows every field). Next to it, DeviationHistogram draws
// the distribution of the distances with the same colours.

#include <vtkNew.h>

#include <QString>
#include <QWidget>

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <thread>
#include <vector>

#include "core/scene/point_cloud.h"
#include "ui/cloud_loader.h"
#include "ui/vtk_view.h"

class vtkActor;
class vtkLookupTable;
class vtkPolyData;
class vtkScalarBarActor;

namespace piazza::ui {

class DeviationPane : public VtkView {
  Q_OBJECT

 public:
  explicit DeviationPane(QWidget* parent = nullptr);
  ~DeviationPane() override;

  // Reads an M3C2 result (PLY, LAS or text) on a worker thread; emits loaded() or failed().
  void Load(const std::filesystem::path& path);
  // Shows a result in memory; emits failed() when it has no "M3C2 distance" field.
  void SetResult(std::shared_ptr<const PointCloud> result, const QString& title);
  const PointCloud* result() const { return result_.get(); }
  const QString& title() const { return title_; }

  // Colours span [-range, +range] (clamped beyond). Default: the 98th percentile of |d|.
  void SetRange(double range);
  double range() const { return range_; }
  // The units of the clouds' coordinates for the scalar bar: its labels are the distances
  // times `factor` ("mm", 1000 shows metres as millimetres). Default: metres.
  void SetUnits(const QString& name, double factor);
  void SetSignificantOnly(bool on);
  bool significant_only() const { return significant_only_; }
  // The colour a distance is drawn with (for the histogram and the tests).
  static std::array<uint8_t, 3> ColorOf(double distance, double range);

 signals:
  void loaded(const QString& title, qulonglong points);
  void failed(const QString& message);
  void pointPicked(int index);
  void changed();  // Result, range or significance filter changed.

 protected:
  void Pick(int x, int y) override;

 private:
  void Recolor();

  vtkNew<vtkPolyData> data_;
  vtkNew<vtkActor> actor_;
  vtkNew<vtkLookupTable> lookup_;
  vtkNew<vtkScalarBarActor> scalar_bar_;
  std::shared_ptr<const PointCloud> result_;
  const std::vector<double>* distance_ = nullptr;     // Into result_.
  const std::vector<double>* significant_ = nullptr;  // Into result_; may be null.
  double range_ = 1.0;
  QString units_ = "m";
  double units_factor_ = 1.0;
  bool significant_only_ = false;
  QString title_;
  CloudLoader loader_{this};  // Last: joined first, before the members it reaches.
};

// A histogram of a deviation pane's distances within its range (outliers in the end bins),
// bars coloured like the map.
class DeviationHistogram : public QWidget {
  Q_OBJECT

 public:
  explicit DeviationHistogram(const DeviationPane* pane, QWidget* parent = nullptr);
  QSize sizeHint() const override { return {260, 140}; }
  // Counts per bin of the last paint (for the tests).
  const std::vector<size_t>& counts() const { return counts_; }
  void Update();

 protected:
  void paintEvent(QPaintEvent* event) override;

 private:
  const DeviationPane* pane_;
  std::vector<size_t> counts_;
};

}  // namespace piazza::ui
