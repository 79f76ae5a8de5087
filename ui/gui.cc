#include "ui/gui.h"

#include <QApplication>
#include <QDir>
#include <QImage>
#include <QPixmap>
#include <QTimer>

#include <atomic>
#include <csignal>
#include <cstdio>

#include "core/util/logging.h"
#include "ui/main_window.h"
#include "ui/sparse_pane.h"

namespace piazza::ui {
namespace {

std::atomic<int> g_signal{0};

void OnSignal(int signal) { g_signal = signal; }

}  // namespace

int RunGui(int argc, char** argv, const GuiOptions& options) {
  QApplication::setOrganizationName("Piazza");
  QApplication::setApplicationName("Piazza");
  QApplication::setHighDpiScaleFactorRoundingPolicy(
      Qt::HighDpiScaleFactorRoundingPolicy::PassThrough);
  QApplication application(argc, argv);

  MainWindowOptions window_options;
  window_options.data_dir = options.data_dir;
  window_options.start_server = options.start_hub;
  window_options.demo = options.demo;
  window_options.model_dir = options.model_dir;
  window_options.cloud = options.cloud;
  window_options.reference = options.reference;
  window_options.deviation = options.deviation;
  window_options.remember = options.remember;
  window_options.dense_max_image_size = options.dense_max_image_size;
  if (!options.listen.empty()) {
    window_options.server.listen = QString::fromStdString(options.listen);
    window_options.listen_given = true;
  }
  MainWindow window(window_options);
  window.show();
  QTimer::singleShot(0, &window, [&window] {
    std::printf("piazza: main window shown (%dx%d)\n", window.width(), window.height());
    std::fflush(stdout);
  });

  // SIGINT/SIGTERM close the window cleanly (tasks cancelled, hub checkpointed).
  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
  QTimer signal_poll;
  QObject::connect(&signal_poll, &QTimer::timeout, &window, [&window] {
    if (g_signal != 0) {
      spdlog::info("signal {}: closing", g_signal.load());
      window.close();
    }
  });
  signal_poll.start(100);

  int status = 0;
  if (!options.screenshot.empty()) {
    QTimer::singleShot(static_cast<int>(options.after_seconds * 1000), &window, [&] {
      window.sparse().Flush();
      const QPixmap shot = window.grab();
      if (shot.save(QString::fromStdString(options.screenshot.string()))) {
        std::printf("piazza: screenshot %s (%dx%d)\n", options.screenshot.string().c_str(),
                    shot.width(), shot.height());
      } else {
        std::fprintf(stderr, "piazza: error: cannot write %s\n",
                     options.screenshot.string().c_str());
        status = 1;
      }
      std::fflush(stdout);
      window.close();
    });
  }
  const int result = application.exec();
  return status != 0 ? status : result;
}

}  // namespace piazza::ui
