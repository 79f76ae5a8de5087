// Off-screen rendering check of the VTK panes: renders one case at a fixed size and compares
// it with a baseline PNG from the repository. The metric tolerates small differences (a
// pixel counts as different when a channel differs by more than 48; the case fails when more
// than 0.5 % of the pixels differ, or the mean absolute difference exceeds 2 levels). On a
// mismatch the candidate and a difference image are written to the output folder.
//
//   piazza_render_check CASE BASELINE OUTPUT_DIR [--update]
// CASE: sparse-devices, sparse-rgb or dense. --update writes the baseline instead.
//   QT_SCALE_FACTOR=2 piazza_render_check widget-hidpi
// checks that the shown widget renders and paints at device pixels.

#include <vtkCamera.h>
#include <vtkRenderer.h>

#include <vtkRenderWindow.h>

#include <QApplication>
#include <QDir>
#include <QImage>
#include <QPixmap>
#include <QWindow>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "core/synthetic/dataset.h"
#include "ui/dense_pane.h"
#include "ui/palette.h"
#include "ui/sparse_pane.h"

namespace {

using piazza::ui::Rgb;

constexpr int kWidth = 640, kHeight = 480;

// A fixed camera: the same picture on every run whatever the pane did before.
void SetView(piazza::ui::VtkView& view, double azimuth, double elevation) {
  view.ResetCamera();
  vtkCamera* camera = view.renderer()->GetActiveCamera();
  camera->Azimuth(azimuth);
  camera->Elevation(elevation);
  camera->OrthogonalizeViewUp();
  view.renderer()->ResetCamera();
}

// Pixels within 20 levels of `color`.
int CountColor(const QImage& image, const Rgb& color) {
  int count = 0;
  for (int y = 0; y < image.height(); ++y) {
    for (int x = 0; x < image.width(); ++x) {
      const QRgb p = image.pixel(x, y);
      count += std::abs(qRed(p) - color[0]) <= 20 && std::abs(qGreen(p) - color[1]) <= 20 &&
               std::abs(qBlue(p) - color[2]) <= 20;
    }
  }
  return count;
}

QImage RenderSparse(bool rgb, std::string* problems) {
  piazza::synthetic::SyntheticOptions options;  // The demo scene: three phones, a building.
  const piazza::synthetic::SyntheticDataset dataset =
      piazza::synthetic::MakeSyntheticDataset(options);
  piazza::ui::SparsePane pane;
  pane.SetSnapshot(piazza::SnapshotOfModel(dataset.truth));
  pane.Flush();
  pane.SetColoring(rgb ? piazza::ui::PointColoring::kRgb : piazza::ui::PointColoring::kDevice);
  SetView(pane, 30, 35);
  const QImage image = pane.RenderImage(QSize(kWidth, kHeight));
  std::printf("sparse pane: %zu cameras, %zu points\n", pane.NumCameras(), pane.NumPoints());
  if (pane.NumCameras() != dataset.truth.Statistics().num_registered_images)
    *problems += "camera count; ";
  if (!rgb) {
    // Each device's colour and the shared-point colour must be on screen.
    for (size_t device = 0; device < 3; ++device) {
      const int n = CountColor(image, piazza::ui::DeviceColor(device));
      std::printf("device %zu colour: %d pixels\n", device, n);
      if (n < 200) *problems += "device " + std::to_string(device) + " colour missing; ";
    }
    const int shared = CountColor(image, piazza::ui::SharedPointColor());
    std::printf("shared-point colour: %d pixels\n", shared);
    if (shared < 200) *problems += "shared points missing; ";
  }
  return image;
}

QImage RenderDense(std::string* problems) {
  // An analytic surface: a 600 x 400 grid of a gentle wave, no colours (so coloured by
  // elevation).
  piazza::PointCloud cloud;
  for (int i = 0; i < 600; ++i) {
    for (int j = 0; j < 400; ++j) {
      const double x = i * 0.01, y = j * 0.01;
      cloud.points.emplace_back(x, y, 0.3 * std::sin(2 * x) * std::cos(3 * y));
    }
  }
  piazza::ui::DensePane pane;
  pane.SetCloud(cloud, "wave");
  SetView(pane, 20, -50);
  const QImage image = pane.RenderImage(QSize(kWidth, kHeight));
  std::printf("dense pane: %zu points\n", pane.NumPoints());
  if (pane.NumPoints() != cloud.size()) *problems += "point count; ";
  // Both ends of the elevation ramp must show.
  const int low = CountColor(image, piazza::ui::RampColor(0.0));
  const int high = CountColor(image, piazza::ui::RampColor(1.0));
  std::printf("ramp ends: %d and %d pixels\n", low, high);
  if (low < 500 || high < 500) *problems += "elevation ramp; ";
  return image;
}

// The widget on a high-DPI screen (run with QT_SCALE_FACTOR=2): VTK must render at the
// device-pixel size, not the logical one, and the widget must paint all of it.
int CheckHighDpi() {
  piazza::synthetic::SyntheticOptions options;
  const piazza::synthetic::SyntheticDataset dataset =
      piazza::synthetic::MakeSyntheticDataset(options);
  piazza::ui::SparsePane pane;
  pane.SetSnapshot(piazza::SnapshotOfModel(dataset.truth));
  pane.Flush();
  pane.resize(320, 240);
  pane.show();
  for (int i = 0; i < 200 && !(pane.windowHandle() && pane.windowHandle()->isExposed()); ++i) {
    QApplication::processEvents(QEventLoop::AllEvents, 50);
  }
  const QPixmap shot = pane.grab();
  const int* size = pane.renderWindow()->GetSize();
  std::printf("device pixel ratio %.2f, widget %dx%d, grab %dx%d, VTK window %dx%d\n",
              pane.devicePixelRatioF(), pane.width(), pane.height(), shot.width(), shot.height(),
              size[0], size[1]);
  const int expected_w = static_cast<int>(std::lround(pane.width() * pane.devicePixelRatioF()));
  const int expected_h = static_cast<int>(std::lround(pane.height() * pane.devicePixelRatioF()));
  int shown = 0;
  const QImage image = shot.toImage();
  for (size_t device = 0; device < 3; ++device) {
    shown += CountColor(image, piazza::ui::DeviceColor(device));
  }
  std::printf("device-coloured pixels: %d\n", shown);
  const bool ok = pane.devicePixelRatioF() > 1.5 && shot.width() == expected_w &&
                  shot.height() == expected_h && size[0] == expected_w && size[1] == expected_h &&
                  shown > 100;
  if (!ok) std::printf("FAIL: the pane does not render at device pixels\n");
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 2 && std::string(argv[1]) == "widget-hidpi") {
    QApplication application(argc, argv);
    return CheckHighDpi();
  }
  if (argc < 4) {
    std::fprintf(stderr, "usage: %s CASE BASELINE OUTPUT_DIR [--update]\n", argv[0]);
    return 2;
  }
  QApplication application(argc, argv);
  const std::string name = argv[1];
  const QString baseline_path = argv[2];
  const QString output_dir = argv[3];
  const bool update = argc > 4 && std::string(argv[4]) == "--update";
  std::string problems;
  QImage candidate;
  if (name == "sparse-devices" || name == "sparse-rgb") {
    candidate = RenderSparse(name == "sparse-rgb", &problems);
  } else if (name == "dense") {
    candidate = RenderDense(&problems);
  } else {
    std::fprintf(stderr, "unknown case %s\n", name.c_str());
    return 2;
  }
  QDir().mkpath(output_dir);
  if (update) {
    candidate.save(baseline_path);
    std::printf("baseline written: %s\n", baseline_path.toStdString().c_str());
    return problems.empty() ? 0 : 1;
  }
  const QImage baseline = QImage(baseline_path).convertToFormat(QImage::Format_RGB32);
  const QString stem = output_dir + "/" + QString::fromStdString(name);
  if (baseline.isNull() || baseline.size() != candidate.size()) {
    candidate.save(stem + "-candidate.png");
    std::printf("FAIL: baseline %s missing or of another size; candidate written\n",
                baseline_path.toStdString().c_str());
    return 1;
  }
  QImage difference(candidate.size(), QImage::Format_RGB32);
  long long sum = 0;
  int differing = 0;
  for (int y = 0; y < candidate.height(); ++y) {
    for (int x = 0; x < candidate.width(); ++x) {
      const QRgb a = candidate.pixel(x, y), b = baseline.pixel(x, y);
      const int dr = std::abs(qRed(a) - qRed(b)), dg = std::abs(qGreen(a) - qGreen(b)),
                db = std::abs(qBlue(a) - qBlue(b));
      sum += dr + dg + db;
      differing += std::max({dr, dg, db}) > 48;
      difference.setPixel(
          x, y, qRgb(std::min(255, dr * 4), std::min(255, dg * 4), std::min(255, db * 4)));
    }
  }
  const double pixels = static_cast<double>(candidate.width()) * candidate.height();
  const double fraction = differing / pixels, mean = sum / (3 * pixels);
  std::printf("%s: %.3f %% of pixels differ, mean difference %.3f levels\n", name.c_str(),
              100 * fraction, mean);
  const bool match = fraction <= 0.005 && mean <= 2.0;
  if (!match) {
    candidate.save(stem + "-candidate.png");
    difference.save(stem + "-difference.png");
    std::printf("FAIL: the render differs from %s; wrote %s-candidate.png and -difference.png\n",
                baseline_path.toStdString().c_str(), stem.toStdString().c_str());
  }
  if (!problems.empty()) std::printf("FAIL: %s\n", problems.c_str());
  return match && problems.empty() ? 0 : 1;
}
