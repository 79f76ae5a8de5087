// The desktop app end to end (QTest, no sleeps: signals and QTRY_* polls of the event loop):
// the main window opens a fresh data folder, starts the embedded hub on loopback, a
// synthetic phone streams its frames through it, and the devices dock and the Sparse pane
// follow until the pane shows the final model.

#include <vtkCamera.h>
#include <vtkRenderer.h>

#include <QSignalSpy>
#include <QTableWidget>
#include <QTemporaryDir>
#include <QtTest>

#include <Eigen/Core>

#include <cmath>
#include <filesystem>

#include "core/scene/colmap_io.h"
#include "core/synthetic/dataset.h"
#include "ui/hub_controller.h"
#include "ui/main_window.h"
#include "ui/sparse_pane.h"

namespace fs = std::filesystem;
using piazza::ui::HubController;
using piazza::ui::MainWindow;
using piazza::ui::SparsePane;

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
    QVERIFY(window.OpenModelFolder(scene_));  // The true model of the scene (sparse/).
    SparsePane& pane = window.sparse();
    QCOMPARE(pane.NumCameras(), size_t{14});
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
    const auto& view = pane.shown()->cameras[7];
    const Eigen::Vector3d apex = view.cam_from_world.Inverse().translation;
    pane.renderer()->SetWorldPoint(apex.x(), apex.y(), apex.z(), 1.0);
    pane.renderer()->WorldToDisplay();
    double display[3];
    pane.renderer()->GetDisplayPoint(display);
    const qreal ratio = pane.devicePixelRatioF();
    const QPoint click(static_cast<int>(display[0] / ratio),
                       static_cast<int>(pane.height() - display[1] / ratio));
    QTest::mouseClick(&pane, Qt::LeftButton, Qt::NoModifier, click);
    QCOMPARE(picked.count(), 1);
    QCOMPARE(picked.first().at(0).toInt(), 7);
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

  void streamIntoWindow() {
    piazza::ui::MainWindowOptions options;
    options.data_dir = fs::path(dir_.path().toStdString()) / "data";
    options.server.listen = "127.0.0.1:0";
    options.listen_given = true;
    options.start_server = true;
    options.remember = false;
    MainWindow window(options);
    QSignalSpy started(&window.controller(), &HubController::serverStarted);
    window.show();
    QVERIFY(started.wait(60000));
    QVERIFY(window.controller().loopback_url().startsWith("http://127.0.0.1:"));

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
    const auto job = window.controller().hub()->store().JobByName("gui-test");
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
  }

 private:
  QTemporaryDir dir_;
  fs::path scene_;
};

QTEST_MAIN(GuiTest)
#include "gui_test.moc"
