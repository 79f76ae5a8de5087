// The desktop app end to end (QTest, no sleeps: signals and QTRY_* polls of the event loop):
// the main window opens a fresh data folder, starts the embedded hub on loopback, a
// synthetic phone streams its frames through it, and the devices dock and the Sparse pane
// follow until the pane shows the final model.

#include <vtkBoxRepresentation.h>
#include <vtkCamera.h>
#include <vtkRenderer.h>

#include <QComboBox>
#include <QElapsedTimer>
#include <QLabel>
#include <QSignalSpy>
#include <QTableWidget>
#include <QTemporaryDir>
#include <QTimer>
#include <QtTest>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <numeric>

#include "core/compare/cloud_io.h"
#include "core/compare/m3c2.h"
#include "core/compare/workflows.h"
#include "core/dense/mesh.h"
#include "core/scene/colmap_io.h"
#include "core/synthetic/dataset.h"
#include "ui/dense_pane.h"
#include "ui/deviation_pane.h"
#include "ui/hub_controller.h"
#include "ui/main_window.h"
#include "ui/sparse_pane.h"

namespace fs = std::filesystem;
using piazza::ui::HubController;
using piazza::ui::MainWindow;
using piazza::ui::SparsePane;

// A left click where the world point `p` is drawn in `view`.
void ClickAt(piazza::ui::VtkView& view, const Eigen::Vector3d& p) {
  view.renderer()->SetWorldPoint(p.x(), p.y(), p.z(), 1.0);
  view.renderer()->WorldToDisplay();
  double display[3];
  view.renderer()->GetDisplayPoint(display);
  const qreal ratio = view.devicePixelRatioF();
  QTest::mouseClick(&view, Qt::LeftButton, Qt::NoModifier,
                    QPoint(static_cast<int>(display[0] / ratio),
                           static_cast<int>(view.height() - display[1] / ratio)));
}

// Opens a model folder and waits until the window shows it (it is read off the GUI thread)
// and its reading task has ended (so a test's own spies on tasks start clean).
bool OpenAndWait(MainWindow& window, const fs::path& dir) {
  QSignalSpy opened(&window, &MainWindow::modelOpened);
  QSignalSpy finished(&window.controller(), &piazza::ui::HubController::taskFinished);
  if (!window.OpenModelFolder(dir)) return false;
  return (opened.count() > 0 || opened.wait(60000)) &&
         (finished.count() > 0 || finished.wait(60000));
}

class GuiTest : public QObject {
  Q_OBJECT

 private slots:
  void initTestCase() {
    QVERIFY(dir_.isValid());
    // One phone filming a 120 degree arc around the object: 14 frames.
    piazza::synthetic::SyntheticOptions options;
    options.preset = "object";
    options.phones.num_phones = 1;
    options.phones.frames_per_phone = 14;
    options.phones.arc_degrees = 120;
    options.write_depth = false;
    scene_ = fs::path(dir_.path().toStdString()) / "scene";
    piazza::synthetic::WriteSyntheticDataset(piazza::synthetic::MakeSyntheticDataset(options),
                                             scene_);
  }

  // Mouse and wheel on the Sparse pane move VTK's camera as VTK's trackball style does, and
  // a click on a camera picks it (the inspector shows it).
  void interaction() {
    piazza::ui::MainWindowOptions options;
    options.data_dir = fs::path(dir_.path().toStdString()) / "data-interaction";
    options.remember = false;
    MainWindow window(options);
    window.resize(1200, 800);
    window.show();
    QVERIFY(QTest::qWaitForWindowExposed(&window));
    QVERIFY(OpenAndWait(window, scene_));  // The true model of the scene (sparse/).
    SparsePane& pane = window.sparse();
    QCOMPARE(pane.NumCameras(), size_t{14});
    // Issue 19, item 10: the Devices dock was empty for an opened folder; it lists the
    // model's calibration groups (one phone: one camera for its 14 images).
    QCOMPARE(window.devices().rowCount(), 1);
    QVERIFY2(window.devices().item(0, 0)->text().startsWith("camera "),
             qPrintable(window.devices().item(0, 0)->text()));
    QCOMPARE(window.devices().item(0, 2)->text(), QString("14"));
    vtkCamera* camera = pane.renderer()->GetActiveCamera();
    const auto position = [camera] {
      double p[3];
      camera->GetPosition(p);
      return Eigen::Vector3d(p[0], p[1], p[2]);
    };
    const auto focal_point = [camera] {
      double p[3];
      camera->GetFocalPoint(p);
      return Eigen::Vector3d(p[0], p[1], p[2]);
    };
    const QPoint centre(pane.width() / 2, pane.height() / 2);

    // Left drag rotates about the focal point: the distance stays, the position moves.
    const Eigen::Vector3d before = position();
    const double distance = (before - focal_point()).norm();
    QTest::mousePress(&pane, Qt::LeftButton, Qt::NoModifier, centre);
    for (int step = 1; step <= 10; ++step) {
      QTest::mouseMove(&pane, centre + QPoint(8 * step, 3 * step));
    }
    QTest::mouseRelease(&pane, Qt::LeftButton, Qt::NoModifier, centre + QPoint(80, 30));
    QVERIFY((position() - before).norm() > 0.05 * distance);
    QVERIFY(std::abs((position() - focal_point()).norm() - distance) < 0.01 * distance);

    // The wheel zooms: forward brings the camera closer.
    const double far = (position() - focal_point()).norm();
    QWheelEvent wheel(QPointF(centre), QPointF(pane.mapToGlobal(centre)), QPoint(), QPoint(0, 120),
                      Qt::NoButton, Qt::NoModifier, Qt::NoScrollPhase, false);
    QApplication::sendEvent(&pane, &wheel);
    QVERIFY((position() - focal_point()).norm() < 0.95 * far);

    // A click on a camera's centre picks that camera.
    QSignalSpy picked(&pane, &SparsePane::cameraPicked);
    QSignalSpy pictured(&window, &MainWindow::inspectorPictureShown);
    const auto& view = pane.shown()->cameras[7];
    const Eigen::Vector3d apex = view.cam_from_world.Inverse().translation;
    ClickAt(pane, apex);
    QCOMPARE(picked.count(), 1);
    QCOMPARE(picked.first().at(0).toInt(), 7);
    // Issue 19, item 1: the camera's image is found and decoded off the GUI thread, then
    // shown in the Inspector, scaled to its 320x240 box.
    QTRY_COMPARE_WITH_TIMEOUT(pictured.count(), 1, 10000);
    QVERIFY(pictured.first().at(0).toBool());
    const QPixmap shown = window.inspector_image().pixmap();
    QVERIFY(!shown.isNull());
    QVERIFY(shown.width() <= 320 && shown.height() <= 240);
    QVERIFY(shown.width() == 320 || shown.height() == 240);
  }

  // Compare > M3C2 distances: the twin of `piazza compare` runs as a task; the Deviation
  // pane shows the result on the diverging map (a raised patch red, a lowered one blue,
  // points without a distance grey), "significant only" greys out the unchanged plane, the
  // histogram counts every core point with a distance and a click picks a core point.
  void deviation() {
    const fs::path root = fs::path(dir_.path().toStdString()) / "deviation";
    fs::create_directories(root);
    piazza::PointCloud before, after;
    for (int i = -40; i <= 40; ++i) {
      for (int j = -40; j <= 40; ++j) {
        const double x = 0.05 * i, y = 0.05 * j;
        // Deterministic sub-millimetre roughness instead of noise.
        const double rough = 0.0005 * std::sin(13.0 * x + 7.0 * y);
        before.points.emplace_back(x, y, rough);
        const double change = x > 0.8 ? 0.2 : (x < -0.8 ? -0.2 : 0.0);
        if (y < 1.5) after.points.emplace_back(x + 0.01, y, change + rough);  // y >= 1.5: gone.
      }
    }
    piazza::WriteCloud(root / "before.ply", before);
    piazza::WriteCloud(root / "after.las", after);

    piazza::ui::MainWindowOptions options;
    options.data_dir = root / "data";
    options.remember = false;
    MainWindow window(options);
    window.resize(1200, 800);
    window.show();
    QVERIFY(QTest::qWaitForWindowExposed(&window));
    QSignalSpy compared(&window.controller(), &HubController::cloudsCompared);
    QSignalSpy finished(&window.controller(), &HubController::taskFinished);
    piazza::M3c2Options m3c2;
    m3c2.normal_radii = {0.2};
    m3c2.cylinder_radius = 0.1;
    m3c2.cylinder_half_length = 0.5;
    window.CompareClouds(root / "before.ply", root / "after.las", m3c2, 0.1, root / "m3c2.ply");
    QVERIFY(finished.wait(120000));
    QCOMPARE(finished.first().at(1).toString(), QString());
    QCOMPARE(compared.count(), 1);
    piazza::ui::DeviationPane& pane = window.deviation();
    QTRY_VERIFY_WITH_TIMEOUT(pane.result() != nullptr, 30000);
    const piazza::PointCloud& result = *pane.result();
    QVERIFY(result.size() > 200);
    QVERIFY(std::abs(pane.range() - 0.2) < 0.005);  // The 98th percentile of |d|: 0.2.

    const auto count = [&](const QImage& image, auto predicate) {
      size_t n = 0;
      for (int y = 0; y < image.height(); ++y) {
        for (int x = 0; x < image.width(); ++x) n += predicate(QColor(image.pixel(x, y)));
      }
      return n;
    };
    const auto red = [](const QColor& c) { return c.red() > 150 && c.blue() < 80; };
    const auto blue = [](const QColor& c) { return c.blue() > 150 && c.red() < 100; };
    const auto light = [](const QColor& c) {
      return c.red() > 160 && c.red() < 190 && c.green() > 160 && c.green() < 190 &&
             c.blue() > 160 && c.blue() < 190;
    };
    const QImage map = pane.RenderImage(QSize(600, 400));
    QVERIFY(count(map, red) > 300);
    QVERIFY(count(map, blue) > 300);
    const size_t light_before = count(map, light);
    pane.SetSignificantOnly(true);
    const QImage significant = pane.RenderImage(QSize(600, 400));
    QVERIFY(count(significant, light) > light_before + 300);  // The unchanged middle.
    QVERIFY(count(significant, red) > 300);                   // Changes stay coloured.

    const auto& counts = window.histogram().counts();
    const std::vector<double>& distance = result.FindField("M3C2_distance")->values;
    const size_t valid = static_cast<size_t>(
        std::count_if(distance.begin(), distance.end(), [](double d) { return std::isfinite(d); }));
    QVERIFY(valid < result.size());  // The strip cloud 2 lacks has no distance.
    QCOMPARE(std::accumulate(counts.begin(), counts.end(), size_t{0}), valid);

    // A click on a core point picks it.
    QSignalSpy picked(&pane, &piazza::ui::DeviationPane::pointPicked);
    const Eigen::Vector3d& target = result.points[result.size() / 2];
    ClickAt(pane, target);
    QCOMPARE(picked.count(), 1);
    const Eigen::Vector3d& hit = result.points[static_cast<size_t>(picked.first().at(0).toInt())];
    QVERIFY((hit - target).norm() < 0.15);
  }

  // Edit > cleanup in the Dense pane: rubber-band selection, delete, undo and redo, SOR as
  // a task; Compare > Align as a task opens the aligned cloud.
  void cleanupAndAlign() {
    const fs::path root = fs::path(dir_.path().toStdString()) / "cleanup";
    fs::create_directories(root);
    piazza::PointCloud cloud;
    for (int i = -30; i <= 30; ++i) {
      for (int j = -30; j <= 30; ++j) {
        const double x = 0.1 * i, y = 0.1 * j;
        cloud.points.emplace_back(x, y, 0.3 * std::sin(x) * std::cos(1.3 * y) + 0.05 * x * y);
      }
    }
    const size_t surface = cloud.size();
    for (int k = 0; k < 30; ++k) cloud.points.emplace_back(-2.5 + 0.17 * k, 0.4, 1.5 + 0.05 * k);

    piazza::ui::MainWindowOptions options;
    options.data_dir = root / "data";
    options.remember = false;
    MainWindow window(options);
    window.resize(1200, 800);
    window.show();
    QVERIFY(QTest::qWaitForWindowExposed(&window));
    piazza::ui::DensePane& pane = window.dense();
    pane.SetCloud(cloud, "surface");
    QCOMPARE(pane.Kept().size(), cloud.size());

    // The whole view selects every point; its left half about half of them.
    QCOMPARE(pane.SelectInRect(pane.rect()), cloud.size());
    const size_t left = pane.SelectInRect(QRect(0, 0, pane.width() / 2, pane.height()));
    QVERIFY(left > cloud.size() / 4 && left < cloud.size() * 3 / 4);
    // A polygon drawn by clicks over the right half, closed by a double click, selects the
    // points inside it.
    pane.SetPolygonMode(true);
    const int w = pane.width(), h = pane.height();
    for (const QPoint& vertex : {QPoint(w / 2 + 2, 1), QPoint(w - 1, 1), QPoint(w - 1, h - 1)}) {
      QTest::mouseClick(&pane, Qt::LeftButton, Qt::NoModifier, vertex);
    }
    QTest::mouseDClick(&pane, Qt::LeftButton, Qt::NoModifier, QPoint(w / 2 + 2, h - 1));
    const size_t right = pane.selection().size();
    QVERIFY(right > cloud.size() / 4 && right < cloud.size() * 3 / 4);
    pane.SetPolygonMode(false);
    QCOMPARE(pane.SelectInRect(QRect(0, 0, pane.width() / 2, pane.height())), left);
    pane.DeleteSelection();
    QCOMPARE(pane.Kept().size(), cloud.size() - left);
    QVERIFY(pane.selection().empty());
    pane.Undo();
    QCOMPARE(pane.Kept().size(), cloud.size());
    pane.Redo();
    QCOMPARE(pane.Kept().size(), cloud.size() - left);
    pane.Undo();

    // The crop box widget: placed around the kept points, shrunk to the half x < 0 and
    // applied, it keeps that half.
    pane.ShowCropBox(true);
    QVERIFY(pane.crop_box_shown());
    double bounds[6];
    std::copy(pane.crop_box()->GetBounds(), pane.crop_box()->GetBounds() + 6, bounds);
    bounds[1] = 0.5 * (bounds[0] + bounds[1]);  // x max to the middle.
    pane.crop_box()->PlaceWidget(bounds);
    const size_t half = static_cast<size_t>(
        std::count_if(cloud.points.begin(), cloud.points.end(), [&](const Eigen::Vector3d& p) {
          return p.x() >= bounds[0] && p.x() <= bounds[1] && p.y() >= bounds[2] &&
                 p.y() <= bounds[3] && p.z() >= bounds[4] && p.z() <= bounds[5];
        }));
    QCOMPARE(pane.ApplyCropBox(), half);
    QVERIFY(!pane.crop_box_shown());
    pane.Undo();
    QCOMPARE(pane.Kept().size(), cloud.size());

    // Statistical outlier removal in a task: the 30 points off the surface go.
    QSignalSpy finished(&window.controller(), &HubController::taskFinished);
    window.RunSor(8, 2.0, /*preview=*/false);
    QVERIFY(finished.wait(60000));
    QCOMPARE(finished.first().at(1).toString(), QString());
    QTRY_VERIFY(pane.Kept().size() < cloud.size());
    QVERIFY(pane.Kept().back() < surface);             // Every outlier removed...
    QVERIFY(pane.Kept().size() > surface * 95 / 100);  // ... and little of the surface.
    QCOMPARE(pane.KeptCloud().size(), pane.Kept().size());

    // Align: the surface moved by a similarity, aligned back by the task.
    piazza::PointCloud moved;
    const piazza::Sim3d truth(1.3,
                              Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ())),
                              Eigen::Vector3d(4, -2, 1));
    for (size_t i = 0; i < surface; ++i) moved.points.push_back(truth.Inverse() * cloud.points[i]);
    piazza::PointCloud reference(cloud);
    reference.points.resize(surface);
    piazza::WriteCloud(root / "reference.ply", reference);
    piazza::WriteCloud(root / "moved.xyz", moved);
    // Pairs picked by clicks (Alignment pairs dock): the moved cloud in the Dense pane, the
    // reference beside it, three points on each, alternating sides; each side numbers its
    // picks with markers.
    auto* target = window.findChild<QComboBox*>("pickTarget");
    QVERIFY(target != nullptr);
    const size_t picks[3] = {100, surface / 2 + 7, surface - 200};
    piazza::ui::DensePane& beside = window.reference();
    QVERIFY(!beside.isVisible());
    pane.SetCloud(moved, "moved");
    beside.SetCloud(reference, "reference");
    QTRY_VERIFY(beside.isVisible());
    QTest::qWait(50);  // The splitter lays the two panes out.
    QVERIFY(beside.width() > 100 && pane.width() > 100);
    QVERIFY(beside.mapToGlobal(QPoint(0, 0)).x() > pane.mapToGlobal(QPoint(0, 0)).x());
    const QSize shot = beside.size() * beside.devicePixelRatioF();
    const auto cyan_pixels = [&] {
      const QImage image = beside.RenderImage(shot);
      size_t n = 0;
      for (int y = 0; y < image.height(); ++y) {
        for (int x = 0; x < image.width(); ++x) {
          const QColor c = image.pixelColor(x, y);
          n += c.red() < 60 && std::abs(c.green() - 200) < 40 && c.blue() > 215 ? 1 : 0;
        }
      }
      return n;
    };
    const size_t cyan_before = cyan_pixels();
    target->setCurrentIndex(1);
    for (const size_t i : picks) {
      ClickAt(pane, moved.points[i]);
      ClickAt(beside, reference.points[i]);
    }
    QCOMPARE(window.NumPickedPairs(), size_t{3});
    QCOMPARE(pane.NumMarkers(), size_t{3});
    QCOMPARE(beside.NumMarkers(), size_t{3});
    QVERIFY(cyan_pixels() > cyan_before + 30);  // The reference's numbered markers are drawn.
    window.WritePickedPairs(root / "pairs.txt");
    std::vector<Eigen::Vector3d> from, to;
    piazza::ReadPointPairs(root / "pairs.txt", &from, &to);
    QCOMPARE(from.size(), size_t{3});
    for (int k = 0; k < 3; ++k) {  // The picker finds a point within a few spacings.
      QVERIFY((from[k] - moved.points[picks[k]]).norm() < 0.5);
      QVERIFY((to[k] - reference.points[picks[k]]).norm() < 0.5);
    }

    piazza::AlignFilesRequest request;
    request.reference = root / "reference.ply";
    request.cloud = root / "moved.xyz";
    request.output = root / "aligned.ply";
    request.pairs = root / "pairs.txt";
    QSignalSpy aligned(&window.controller(), &HubController::cloudsAligned);
    finished.clear();
    window.controller().AlignClouds(request);
    QVERIFY(finished.wait(120000));
    QCOMPARE(finished.first().at(1).toString(), QString());
    QCOMPARE(aligned.count(), 1);
    QVERIFY(aligned.first().at(1).toString().contains("scale 1.3"));
    QTRY_COMPARE_WITH_TIMEOUT(pane.title(), QString("aligned.ply"), 30000);
    QCOMPARE(pane.NumMarkers(), size_t{0});  // The picks belong to the cloud before.
    QCOMPARE(beside.NumMarkers(), size_t{3});
    const piazza::PointCloud back = piazza::ReadCloud(root / "aligned.ply");
    double worst = 0;
    for (size_t i = 0; i < surface; ++i)
      worst = std::max(worst, (back.points[i] - cloud.points[i]).norm());
    QVERIFY(worst < 1e-3);
  }

  // File > Reconstruct a folder: the batch twin of `piazza reconstruct` runs as a task and
  // the window shows the model it wrote.
  void reconstructFolder() {
    piazza::ui::MainWindowOptions options;
    options.data_dir = fs::path(dir_.path().toStdString()) / "data-folder";
    options.remember = false;
    MainWindow window(options);
    window.show();
    QSignalSpy written(&window.controller(), &HubController::folderReconstructed);
    QSignalSpy finished(&window.controller(), &HubController::taskFinished);
    const fs::path output = fs::path(dir_.path().toStdString()) / "reconstruction";
    window.controller().ReconstructFolder(scene_ / "images", output);
    QVERIFY(finished.wait(300000));
    QCOMPARE(finished.at(0).at(1).toString(), QString());
    QCOMPARE(written.count(), 1);
    QVERIFY(fs::is_regular_file(output / "report.json"));
    QTRY_VERIFY_WITH_TIMEOUT(window.sparse().NumCameras() >= 12, 10000);
    QCOMPARE(window.current_job(), piazza::hub::row_t{0});
  }

  // Issue 19, item 10: a model of one device drew its points and its cameras in the same
  // device blue. Coloured by device, such a model keeps the points' own colours (exactly the
  // RGB rendering) with the cameras in the device colour; a model of three devices does not.
  void oneDeviceModelKeepsItsPointColours() {
    const auto render = [](int phones, piazza::ui::PointColoring coloring) {
      piazza::synthetic::SyntheticOptions options;
      options.phones.num_phones = phones;
      options.phones.frames_per_phone = 8;
      const auto dataset = piazza::synthetic::MakeSyntheticDataset(options);
      piazza::ui::SparsePane pane;
      pane.resize(640, 480);
      pane.SetSnapshot(piazza::SnapshotOfModel(dataset.truth));
      pane.Flush();
      pane.SetColoring(coloring);
      return pane.RenderImage(QSize(640, 480));
    };
    const auto count = [](const QImage& image, piazza::ui::Rgb rgb) {
      int n = 0;
      for (int y = 0; y < image.height(); ++y) {
        for (int x = 0; x < image.width(); ++x) {
          const QColor c = image.pixelColor(x, y);
          n += std::abs(c.red() - rgb[0]) <= 8 && std::abs(c.green() - rgb[1]) <= 8 &&
               std::abs(c.blue() - rgb[2]) <= 8;
        }
      }
      return n;
    };
    const QImage one_by_device = render(1, piazza::ui::PointColoring::kDevice);
    const QImage one_rgb = render(1, piazza::ui::PointColoring::kRgb);
    QCOMPARE(one_by_device, one_rgb);
    const int frusta = count(one_by_device, piazza::ui::DeviceColor(0));
    std::printf("one device: %d pixels in the device colour (the cameras)\n", frusta);
    QVERIFY(frusta > 50);
    const QImage three_by_device = render(3, piazza::ui::PointColoring::kDevice);
    const QImage three_rgb = render(3, piazza::ui::PointColoring::kRgb);
    QVERIFY(three_by_device != three_rgb);
    QVERIFY(count(three_by_device, piazza::ui::SharedPointColor()) > 200);
  }

  // The Dense pane's colourings (devices, confidence), eye-dome lighting and a shaded mesh.
  void denseColoringLightingAndMesh() {
    // A wave, its left half seen by one device and its right half by three, confidence
    // rising from left to right.
    piazza::PointCloud cloud;
    piazza::ScalarField devices{"num_devices", {}}, confidence{"confidence", {}};
    for (int i = 0; i < 400; ++i) {
      for (int j = 0; j < 300; ++j) {
        const double x = i * 0.01, y = j * 0.01;
        cloud.points.emplace_back(x, y, 0.3 * std::sin(2 * x) * std::cos(3 * y));
        cloud.colors.push_back({200, 180, 160});
        devices.values.push_back(i < 200 ? 1.0 : 3.0);
        confidence.values.push_back(i / 399.0);
      }
    }
    cloud.fields = {devices, confidence};
    piazza::ui::DensePane pane;
    pane.resize(640, 480);
    pane.SetCloud(cloud, "wave");
    pane.renderer()->GetActiveCamera()->SetPosition(2, 1.5, 8);
    pane.renderer()->GetActiveCamera()->SetFocalPoint(2, 1.5, 0);
    pane.renderer()->GetActiveCamera()->SetViewUp(0, 1, 0);
    pane.renderer()->ResetCamera();
    const QSize size(640, 480);
    const auto count = [](const QImage& image, piazza::ui::Rgb rgb, int tolerance) {
      int n = 0;
      for (int y = 0; y < image.height(); ++y) {
        for (int x = 0; x < image.width(); ++x) {
          const QColor c = image.pixelColor(x, y);
          n += std::abs(c.red() - rgb[0]) <= tolerance &&
               std::abs(c.green() - rgb[1]) <= tolerance &&
               std::abs(c.blue() - rgb[2]) <= tolerance;
        }
      }
      return n;
    };
    const QImage natural = pane.RenderImage(size);
    QVERIFY(count(natural, {200, 180, 160}, 2) > 20000);
    QVERIFY(pane.SetColoring(piazza::ui::DenseColoring::kDevices));
    const QImage by_devices = pane.RenderImage(size);
    const piazza::ui::Rgb shared = piazza::ui::SharedPointColor();
    const piazza::ui::Rgb three = {static_cast<uint8_t>(shared[0] * 0.8),
                                   static_cast<uint8_t>(shared[1] * 0.8),
                                   static_cast<uint8_t>(shared[2] * 0.8)};
    const int single = count(by_devices, {150, 150, 150}, 2);
    const int several = count(by_devices, three, 2);
    std::printf("by devices: %d single-device, %d three-device pixels\n", single, several);
    QVERIFY(single > 10000 && several > 10000);
    QVERIFY(std::abs(single - several) < (single + several) / 3);  // Half and half.
    QVERIFY(pane.SetColoring(piazza::ui::DenseColoring::kConfidence));
    const QImage by_confidence = pane.RenderImage(size);
    QVERIFY(count(by_confidence, piazza::ui::RampColor(0.0), 8) > 500);
    QVERIFY(count(by_confidence, piazza::ui::RampColor(1.0), 8) > 500);
    // A cloud without the fields keeps its colours and says so.
    piazza::PointCloud plain;
    plain.points = cloud.points;
    pane.SetCloud(plain, "plain");
    QVERIFY(!pane.SetColoring(piazza::ui::DenseColoring::kDevices));

    // Eye-dome lighting shades the same points by depth discontinuity: most drawn pixels
    // change, none vanish.
    pane.SetCloud(cloud, "wave");
    pane.SetColoring(piazza::ui::DenseColoring::kNatural);
    pane.renderer()->GetActiveCamera()->SetPosition(6, -3, 3);
    pane.renderer()->GetActiveCamera()->SetViewUp(0, 0, 1);
    pane.renderer()->ResetCamera();
    pane.SetPointsVisible(false);
    const QImage empty = pane.RenderImage(size);  // The background gradient alone.
    pane.SetPointsVisible(true);
    const QImage flat = pane.RenderImage(size);
    pane.SetEyeDomeLighting(true);
    const QImage edl = pane.RenderImage(size);
    pane.SetEyeDomeLighting(false);
    int drawn_flat = 0, drawn_edl = 0, darker = 0;
    for (int y = 0; y < flat.height(); ++y) {
      for (int x = 0; x < flat.width(); ++x) {
        const QColor a = flat.pixelColor(x, y), b = edl.pixelColor(x, y);
        const QColor background = empty.pixelColor(x, y);
        drawn_flat += a != background;
        drawn_edl += b != background;
        darker += a != background && qGray(b.rgb()) + 20 < qGray(a.rgb());
      }
    }
    std::printf("eye-dome lighting: %d -> %d drawn pixels, %d darkened\n", drawn_flat, drawn_edl,
                darker);
    QVERIFY(drawn_flat > 20000 && drawn_flat < 250000);
    QVERIFY(drawn_edl > drawn_flat * 0.9);
    QVERIFY(darker > drawn_flat / 2);  // Shaded by depth against the screen neighbours.

    // A mesh of a sphere, written by Piazza's mesher's writer, drawn shaded: its pixels range
    // from lit to dark.
    piazza::dense::Mesh mesh;
    const int rings = 40, segments = 80;
    for (int r = 0; r <= rings; ++r) {
      for (int k = 0; k < segments; ++k) {
        const double theta = M_PI * r / rings, phi = 2 * M_PI * k / segments;
        mesh.vertices.emplace_back(2 + std::sin(theta) * std::cos(phi),
                                   1.5 + std::sin(theta) * std::sin(phi), std::cos(theta));
      }
    }
    for (int r = 0; r < rings; ++r) {
      for (int k = 0; k < segments; ++k) {
        const int a = r * segments + k, b = r * segments + (k + 1) % segments;
        mesh.faces.push_back({a, a + segments, b});
        mesh.faces.push_back({b, a + segments, b + segments});
      }
    }
    const fs::path mesh_path = fs::path(dir_.path().toStdString()) / "sphere.ply";
    piazza::dense::WriteMeshPly(mesh_path, mesh);
    pane.LoadMesh(mesh_path);
    QCOMPARE(pane.NumMeshFaces(), mesh.faces.size());
    pane.SetPointsVisible(false);
    pane.renderer()->GetActiveCamera()->SetPosition(2, 1.5, 8);
    pane.renderer()->GetActiveCamera()->SetFocalPoint(2, 1.5, 0);
    pane.renderer()->GetActiveCamera()->SetViewUp(0, 1, 0);
    pane.renderer()->ResetCamera();
    const QImage shaded = pane.RenderImage(size);
    if (qEnvironmentVariableIsSet("PIAZZA_GUI_TEST_IMAGES")) {
      const QString out = qEnvironmentVariable("PIAZZA_GUI_TEST_IMAGES");
      by_devices.save(out + "/devices.png");
      flat.save(out + "/flat.png");
      edl.save(out + "/edl.png");
      shaded.save(out + "/mesh.png");
    }
    int darkest = 255, brightest = 0, covered = 0;
    for (int y = 0; y < shaded.height(); ++y) {
      for (int x = 0; x < shaded.width(); ++x) {
        const QColor c = shaded.pixelColor(x, y);
        if (c == empty.pixelColor(x, y)) continue;
        ++covered;
        darkest = std::min(darkest, qGray(c.rgb()));
        brightest = std::max(brightest, qGray(c.rgb()));
      }
    }
    std::printf("mesh: %d pixels, grey %d..%d\n", covered, darkest, brightest);
    QVERIFY(covered > 30000 && covered < 120000);  // The disc: pi * 133^2 = 55600 pixels.
    QVERIFY(brightest - darkest > 80);
    QVERIFY_THROWS_EXCEPTION(std::runtime_error,
                             pane.LoadMesh(mesh_path.parent_path() / "none.ply"));
  }

  // Dense > Densify on an opened reconstruction folder: `piazza dense` runs as a task and
  // the Dense pane shows the fused cloud.
  void densifyFolder() {
    piazza::synthetic::SyntheticOptions scene_options;
    scene_options.preset = "object";
    scene_options.phones.num_phones = 1;
    scene_options.phones.frames_per_phone = 4;
    scene_options.phones.arc_degrees = 30;
    scene_options.write_depth = false;
    const fs::path scene = fs::path(dir_.path().toStdString()) / "dense-scene";
    piazza::synthetic::WriteSyntheticDataset(piazza::synthetic::MakeSyntheticDataset(scene_options),
                                             scene);
    piazza::ui::MainWindowOptions options;
    options.data_dir = fs::path(dir_.path().toStdString()) / "data-dense";
    options.remember = false;
    MainWindow window(options);
    window.show();
    QVERIFY(QTest::qWaitForWindowExposed(&window));
    QCOMPARE(window.Densify(), 0);  // Nothing open: a message, no task.
    QVERIFY(OpenAndWait(window, scene));
    QSignalSpy densified(&window.controller(), &HubController::densified);
    QSignalSpy finished(&window.controller(), &HubController::taskFinished);
    QVERIFY(window.Densify() > 0);
    QVERIFY(finished.wait(300000));
    QCOMPARE(finished.at(0).at(1).toString(), QString());
    QCOMPARE(densified.count(), 1);
    QVERIFY(fs::is_regular_file(scene / "dense" / "dense.ply"));
    QTRY_VERIFY_WITH_TIMEOUT(window.dense().NumPoints() > 10000, 20000);
  }

  void streamIntoWindow() {
    piazza::ui::MainWindowOptions options;
    options.data_dir = fs::path(dir_.path().toStdString()) / "data";
    options.server.listen = "127.0.0.1:0";
    options.listen_given = true;
    options.start_server = true;
    options.remember = false;
    // Live dense maps at 640 pixels (1280 by default here): on a loaded machine (the suite
    // at -j2 beside a reconstruction) the full-size round passed the 900 s function limit.
    options.dense_max_image_size = 640;
    MainWindow window(options);
    QSignalSpy started(&window.controller(), &HubController::serverStarted);
    window.show();
    QVERIFY(started.wait(60000));
    QVERIFY(window.controller().loopback_url().startsWith("http://127.0.0.1:"));

    // The longest the GUI thread kept a 10 ms timer waiting while a phone streamed and the
    // job reconstructed (issue 19, item 1; a figure for docs/benchmarks.md, not a limit).
    QElapsedTimer since_tick;
    qint64 longest_stall_ms = 0, ticks = 0;
    QTimer ticker;
    ticker.setTimerType(Qt::PreciseTimer);
    QObject::connect(&ticker, &QTimer::timeout, [&] {
      if (ticks++ > 0) longest_stall_ms = std::max(longest_stall_ms, since_tick.elapsed());
      since_tick.restart();
    });
    since_tick.start();
    ticker.start(10);

    QSignalSpy shown(&window.sparse(), &SparsePane::snapshotShown);
    QSignalSpy finished(&window.controller(), &HubController::taskFinished);
    window.controller().AddLocalPhone(scene_ / "images" / "phone1", "gui-test",
                                      "Test Phone1 Linux");
    QVERIFY(finished.wait(400000));
    QCOMPARE(finished.at(0).at(1).toString(), QString());  // No error.

    // The phone's device is listed with its frames.
    QTRY_COMPARE_WITH_TIMEOUT(window.devices().rowCount(), 1, 20000);
    QVERIFY(window.devices().item(0, 0)->text().contains("Test Phone1"));
    QTRY_COMPARE_WITH_TIMEOUT(window.devices().item(0, 2)->text(), QString("14"), 20000);

    // The job is shown; once its reconstruction is idle the pane shows the final model.
    const auto job = window.controller().hub()->JobByName("gui-test");
    QVERIFY(job.has_value());
    QCOMPARE(window.current_job(), job->id);
    QTRY_VERIFY_WITH_TIMEOUT(window.controller().Status(job->id).idle, 120000);
    const auto final_model = window.controller().Snapshot(job->id);
    QVERIFY(final_model != nullptr);
    QVERIFY2(final_model->cameras.size() >= 12,
             qPrintable(QString("%1 of the 14 frames registered, %2 frames in the engine")
                            .arg(final_model->cameras.size())
                            .arg(final_model->num_frames)));
    QVERIFY(final_model->points.size() >= 300);
    QTRY_COMPARE_WITH_TIMEOUT(window.sparse().NumCameras(), final_model->cameras.size(), 20000);
    QTRY_COMPARE_WITH_TIMEOUT(window.sparse().NumPoints(), final_model->points.size(), 20000);

    // It grew on screen: several updates, the first with fewer cameras than the last.
    QVERIFY2(shown.count() >= 3, qPrintable(QString("%1 updates").arg(shown.count())));
    const int first = shown.first().at(1).toInt(), last = shown.last().at(1).toInt();
    QVERIFY2(first < last, qPrintable(QString("cameras %1 -> %2").arg(first).arg(last)));
    // The dock's registered count matches the model.
    QTRY_COMPARE_WITH_TIMEOUT(window.devices().item(0, 3)->text(),
                              QString::number(final_model->cameras.size()), 20000);
    std::printf("gui: %d updates, %zu cameras, %zu points\n", static_cast<int>(shown.count()),
                final_model->cameras.size(), final_model->points.size());
    ticker.stop();
    std::printf("gui: longest GUI-thread stall while streaming: %lld ms (%lld ticks of 10 ms)\n",
                static_cast<long long>(longest_stall_ms), static_cast<long long>(ticks));
    QVERIFY(ticks > 100);  // The timer ran: the figure measured something.

    // Dense > Live densification: the hub densifies the job in the background (its views
    // settle over two rounds) and the Dense pane shows the cloud when it is published.
    auto* live = window.findChild<QAction*>("liveDense");
    QVERIFY(live != nullptr);
    QCOMPARE(window.dense().NumPoints(), size_t{0});
    live->setChecked(true);
    QVERIFY(window.controller().hub()->LiveDense());
    // Two rounds for the views to settle, then a round of depth maps (at full size: 413 s on
    // 12-21, a slow two-core machine; over 800 s on 12-24 beside a loaded suite); the
    // function timeout (QTEST_FUNCTION_TIMEOUT) is 900 s.
    QTRY_VERIFY_WITH_TIMEOUT(window.dense().NumPoints() > 1000, 800000);
    QCOMPARE(window.dense().source(), window.controller().DenseCloud(job->id));
    std::printf("gui: live dense cloud of %zu points\n", window.dense().NumPoints());
    live->setChecked(false);
    QVERIFY(!window.controller().hub()->LiveDense());
  }

 private:
  QTemporaryDir dir_;
  fs::path scene_;
};

QTEST_MAIN(GuiTest)
#include "gui_test.moc"
