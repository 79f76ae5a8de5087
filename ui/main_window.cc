#include "ui/main_window.h"

#include <spdlog/sinks/base_sink.h>

#include <QAction>
#include <QActionGroup>
#include <QApplication>
#include <QCheckBox>
#include <QCloseEvent>
#include <QComboBox>
#include <QDateTime>
#include <QDialog>
#include <QDialogButtonBox>
#include <QDockWidget>
#include <QDoubleSpinBox>
#include <QFileDialog>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QHeaderView>
#include <QInputDialog>
#include <QJsonDocument>
#include <QJsonObject>
#include <QKeySequence>
#include <QLabel>
#include <QLineEdit>
#include <QListWidget>
#include <QMenu>
#include <QMenuBar>
#include <QMessageBox>
#include <QPlainTextEdit>
#include <QProgressBar>
#include <QPushButton>
#include <QScrollArea>
#include <QSettings>
#include <QSpinBox>
#include <QSplitter>
#include <QStatusBar>
#include <QTabWidget>
#include <QTableWidget>
#include <QTimer>
#include <QToolBar>
#include <QVBoxLayout>

#include <array>
#include <mutex>
#include <numeric>

#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/scene/colmap_io.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "ui/dense_pane.h"
#include "ui/deviation_pane.h"
#include "ui/palette.h"
#include "ui/qr_code.h"
#include "ui/sparse_pane.h"

namespace piazza::ui {
namespace fs = std::filesystem;

namespace {

// Forwards spdlog's lines to the log dock (queued: lines come from any thread).
class QtSink : public spdlog::sinks::base_sink<std::mutex> {
 public:
  explicit QtSink(QPointer<MainWindow> window) : window_(std::move(window)) {}

 protected:
  void sink_it_(const spdlog::details::log_msg& message) override {
    spdlog::memory_buf_t formatted;
    formatter_->format(message, formatted);
    QString line =
        QString::fromUtf8(formatted.data(), static_cast<int>(formatted.size())).trimmed();
    QPointer<MainWindow> window = window_;
    QMetaObject::invokeMethod(
        qApp,
        [window, line] {
          if (window) window->AppendLog(line);
        },
        Qt::QueuedConnection);
  }
  void flush_() override {}

 private:
  QPointer<MainWindow> window_;
};

QString DeviceName(const hub::DeviceRecord& device) {
  // As the engine's Device::DisplayName (manufacturer and model) plus the OS.
  return QString::fromStdString(device.manufacturer + " " + device.model +
                                (device.os.empty() ? "" : " " + device.os));
}

QIcon Swatch(const Rgb& color) {
  QPixmap pixmap(14, 14);
  pixmap.fill(QColor(color[0], color[1], color[2]));
  return QIcon(pixmap);
}

// A form row with a path field and a "..." button that browses for a cloud file to open or
// (with `save`) to write; returns the field.
QLineEdit* AddFileRow(QWidget* parent, QFormLayout* form, const QString& label, bool save) {
  auto* row = new QHBoxLayout();
  auto* line = new QLineEdit(form->parentWidget());
  auto* browse = new QPushButton("...", form->parentWidget());
  QObject::connect(
      browse, &QPushButton::clicked, form->parentWidget(), [parent, line, save, label] {
        const QString filter = "Clouds (*.ply *.las *.csv *.txt *.xyz *.asc *.pts);;All files (*)";
        const QString path = save ? QFileDialog::getSaveFileName(parent, label, "", filter)
                                  : QFileDialog::getOpenFileName(parent, label, "", filter);
        if (!path.isEmpty()) line->setText(path);
      });
  row->addWidget(line, 1);
  row->addWidget(browse);
  form->addRow(label, row);
  return line;
}

}  // namespace

MainWindow::MainWindow(MainWindowOptions options, QWidget* parent)
    : QMainWindow(parent), options_(std::move(options)) {
  setWindowTitle("Piazza");
  setObjectName("PiazzaMainWindow");
  resize(1280, 800);
  controller_ = std::make_unique<HubController>(options_.data_dir);
  controller_->SetDenseMaxImageSize(options_.dense_max_image_size);

  tabs_ = new QTabWidget(this);
  sparse_ = new SparsePane(tabs_);
  dense_split_ = new QSplitter(Qt::Horizontal, tabs_);
  dense_ = new DensePane(dense_split_);
  reference_ = new DensePane(dense_split_);
  reference_->setObjectName("referencePane");
  reference_->hide();  // File > Open reference survey shows it.
  dense_split_->addWidget(dense_);
  dense_split_->addWidget(reference_);
  tabs_->addTab(sparse_, "Sparse");
  deviation_ = new DeviationPane(tabs_);
  tabs_->addTab(dense_split_, "Dense");
  tabs_->addTab(deviation_, "Deviation");
  setCentralWidget(tabs_);

  BuildDocks();
  BuildActions();
  model_status_ = new QLabel("no model", this);
  statusBar()->addPermanentWidget(model_status_);

  auto sink = std::make_shared<QtSink>(QPointer<MainWindow>(this));
  sink->set_pattern("%H:%M:%S %l %v");
  spdlog::default_logger()->sinks().push_back(sink);
  log_sink_ = sink;

  devices_timer_ = new QTimer(this);
  devices_timer_->setSingleShot(true);
  devices_timer_->setInterval(500);  // Devices and jobs refresh at most twice a second.
  connect(devices_timer_, &QTimer::timeout, this, [this] { RefreshDevices(); });

  connect(controller_.get(), &HubController::opened, this, &MainWindow::OnOpened);
  connect(controller_.get(), &HubController::openFailed, this, [this](const QString& message) {
    demo_pending_ = false;
    ShowError("Cannot open the data folder", message);
  });
  connect(controller_.get(), &HubController::serverStarted, this, &MainWindow::OnServerStarted);
  connect(controller_.get(), &HubController::serverStopped, this, &MainWindow::OnServerStopped);
  connect(controller_.get(), &HubController::serverFailed, this, [this](const QString& message) {
    demo_pending_ = false;
    ShowError("Cannot start the hub", message);
  });
  connect(controller_.get(), &HubController::hubEvent, this, &MainWindow::OnHubEvent);
  connect(controller_.get(), &HubController::jobsChanged, this, &MainWindow::RefreshJobs);
  connect(controller_.get(), &HubController::taskStarted, this, &MainWindow::AddTaskRow);
  connect(controller_.get(), &HubController::taskProgress, this, &MainWindow::UpdateTaskRow);
  connect(controller_.get(), &HubController::taskFinished, this, &MainWindow::FinishTaskRow);
  connect(controller_.get(), &HubController::folderReconstructed, this,
          [this](const QString& output) { OpenModelFolder(output.toStdString()); });
  connect(sparse_, &SparsePane::cameraPicked, this, &MainWindow::ShowCamera);
  connect(sparse_, &SparsePane::pointPicked, this, &MainWindow::ShowPoint);
  connect(sparse_, &SparsePane::snapshotShown, this,
          [this](quint64 version, int cameras, int points) {
            model_status_->setText(
                QString("model v%1: %2 cameras, %3 points").arg(version).arg(cameras).arg(points));
          });
  connect(dense_, &DensePane::loaded, this, [this](const QString& title, qulonglong points) {
    spdlog::info("cloud {} loaded: {} points", title.toStdString(), points);
    tabs_->setCurrentWidget(dense_split_);
  });
  connect(dense_, &DensePane::failed, this,
          [this](const QString& message) { ShowError("Cannot read the cloud", message); });
  connect(reference_, &DensePane::loaded, this, [this](const QString& title, qulonglong points) {
    spdlog::info("reference {} loaded: {} points", title.toStdString(), points);
    reference_->show();
    tabs_->setCurrentWidget(dense_split_);
  });
  connect(reference_, &DensePane::failed, this,
          [this](const QString& message) { ShowError("Cannot read the reference", message); });
  connect(deviation_, &DeviationPane::loaded, this,
          [this](const QString& title, qulonglong points) {
            spdlog::info("deviation map {} loaded: {} core points", title.toStdString(), points);
            const std::string summary = FormatM3c2Summary(SummarizeM3c2(*deviation_->result()));
            deviation_summary_->setText(title.toHtmlEscaped() + ": " +
                                        QString::fromStdString(summary).section('\n', 0, 1));
            tabs_->setCurrentWidget(deviation_);
          });
  connect(deviation_, &DeviationPane::failed, this,
          [this](const QString& message) { ShowError("Cannot show the deviation map", message); });
  connect(deviation_, &DeviationPane::pointPicked, this, &MainWindow::ShowDeviationPoint);
  connect(controller_.get(), &HubController::cloudsAligned, this,
          [this](const QString& output, const QString& summary) {
            for (const QString& line : summary.split('\n', Qt::SkipEmptyParts)) AppendLog(line);
            OpenCloud(output.toStdString());
          });
  connect(controller_.get(), &HubController::densified, this,
          [this](const QString& cloud, const QString& summary) {
            dense_->Load(cloud.toStdString());
            tabs_->setCurrentWidget(dense_split_);
            statusBar()->showMessage("Dense cloud: " + summary, 10000);
          });
  connect(controller_.get(), &HubController::cloudsCompared, this,
          [this](const QString& output, const QString& /*summary*/) {
            OpenDeviationMap(output.toStdString());  // The summary shows once it is loaded.
          });

  if (options_.remember) {
    QSettings settings;
    restoreGeometry(settings.value("window/geometry").toByteArray());
    restoreState(settings.value("window/state").toByteArray());
    if (!options_.listen_given) {
      options_.server.listen = settings.value("hub/listen", options_.server.listen).toString();
    }
    options_.server.tls = settings.value("hub/tls", options_.server.tls).toBool();
    coloring_->setCurrentIndex(settings.value("view/coloring", 0).toInt());
  }
  if (!options_.model_dir.empty()) OpenModelFolder(options_.model_dir);
  if (!options_.cloud.empty()) OpenCloud(options_.cloud);
  if (!options_.reference.empty()) OpenReference(options_.reference);
  if (!options_.deviation.empty()) OpenDeviationMap(options_.deviation);
  demo_pending_ = options_.demo;
  hub_status_->setText("opening " + QString::fromStdString(options_.data_dir.string()) + " ...");
  controller_->Open();
}

MainWindow::~MainWindow() {
  controller_->disconnect(this);  // Its destructor signals; this window is half gone.
  controller_.reset();            // Stops tasks, the server and the hub before the panes go.
  // Only now: no thread of the hub logs any more while the sink list changes.
  auto& sinks = spdlog::default_logger()->sinks();
  sinks.erase(std::remove(sinks.begin(), sinks.end(),
                          std::static_pointer_cast<spdlog::sinks::sink>(log_sink_)),
              sinks.end());
}

void MainWindow::BuildActions() {
  QMenu* file = menuBar()->addMenu("&File");
  QAction* open_model =
      file->addAction("Open &reconstruction folder...", this, &MainWindow::OpenModelDialog);
  open_model->setShortcut(QKeySequence::Open);
  file->addAction("Open &cloud (PLY, LAS, text)...", this, &MainWindow::OpenCloudDialog);
  file->addAction("Open reference &survey beside it...", this, [this] {
    const QString path = QFileDialog::getOpenFileName(
        this, "Open a reference survey", "", "Clouds (*.ply *.las *.csv *.txt *.xyz *.asc *.pts)");
    if (!path.isEmpty()) OpenReference(path.toStdString());
  });
  file->addAction("Open &deviation map...", this, [this] {
    const QString path = QFileDialog::getOpenFileName(this, "Open an M3C2 result", "",
                                                      "Clouds (*.ply *.las *.csv *.txt *.xyz)");
    if (!path.isEmpty()) OpenDeviationMap(path.toStdString());
  });
  file->addAction("Re&construct a folder...", this, &MainWindow::ReconstructFolderDialog);
  file->addAction("&Export model...", this, &MainWindow::ExportModel);
  file->addSeparator();
  QMenu* recent = file->addMenu("Recent folders");
  connect(recent, &QMenu::aboutToShow, this, [this, recent] {
    recent->clear();
    for (const QString& dir : QSettings().value("recent/folders").toStringList()) {
      recent->addAction(dir, this, [this, dir] { OpenModelFolder(dir.toStdString()); });
    }
  });
  file->addSeparator();
  QAction* quit = file->addAction("&Quit", this, &QWidget::close);
  quit->setShortcut(QKeySequence::Quit);

  QMenu* hub_menu = menuBar()->addMenu("&Hub");
  start_action_ = hub_menu->addAction("&Start hub", this,
                                      [this] { controller_->StartServer(options_.server); });
  stop_action_ = hub_menu->addAction("S&top hub", this, [this] { controller_->StopServer(); });
  hub_menu->addAction("Listen address...", this, [this] {
    bool ok = false;
    const QString listen = QInputDialog::getText(this, "Listen address", "ADDRESS:PORT",
                                                 QLineEdit::Normal, options_.server.listen, &ok);
    if (ok && !listen.isEmpty()) options_.server.listen = listen;
  });
  QAction* tls = hub_menu->addAction("Use TLS (self-signed certificate)");
  tls->setCheckable(true);
  tls->setChecked(options_.server.tls);
  connect(tls, &QAction::toggled, this, [this](bool on) { options_.server.tls = on; });
  hub_menu->addSeparator();
  hub_menu->addAction("&New job...", this, [this] {
    bool ok = false;
    const QString name = QInputDialog::getText(this, "New job", "Name", QLineEdit::Normal, "", &ok);
    if (!ok || name.isEmpty()) return;
    try {
      ShowJob(controller_->CreateJob(name).id);
    } catch (const std::exception& error) {
      ShowError("Cannot create the job", error.what());
    }
  });
  hub_menu->addAction("Add &user...", this, &MainWindow::AddUserDialog);
  hub_menu->addSeparator();
  hub_menu->addAction("Add &video as a phone...", this, [this] { AddLocalPhone(false); });
  hub_menu->addAction("Add &image folder as a phone...", this, [this] { AddLocalPhone(true); });
  start_action_->setEnabled(false);
  stop_action_->setEnabled(false);

  QMenu* edit = menuBar()->addMenu("&Edit");
  BuildCleanupActions(edit);

  QMenu* dense_menu = menuBar()->addMenu("&Dense");
  dense_menu->addAction("&Densify", QKeySequence("Ctrl+D"), this, [this] { Densify(); });
  live_dense_action_ = dense_menu->addAction("&Live densification while phones capture");
  live_dense_action_->setObjectName("liveDense");
  live_dense_action_->setCheckable(true);
  live_dense_action_->setToolTip(
      "Depth maps of frames whose poses have settled are computed in the background at low "
      "priority; the job's dense cloud is republished as it grows");
  connect(live_dense_action_, &QAction::toggled, this, [this](bool on) {
    controller_->SetLiveDense(on);
    AppendLog(on ? "Live densification on" : "Live densification off");
  });
  dense_menu->addAction("Open &mesh...", this, [this] {
    const QString mesh =
        QFileDialog::getOpenFileName(this, "Open a mesh", "", "PLY meshes (*.ply)");
    if (!mesh.isEmpty()) OpenMesh(mesh.toStdString());
  });
  dense_menu->addSeparator();
  auto* coloring = new QActionGroup(this);
  const std::pair<const char*, DenseColoring> colorings[] = {
      {"Colour by &RGB", DenseColoring::kNatural},
      {"Colour by number of de&vices", DenseColoring::kDevices},
      {"Colour by &confidence", DenseColoring::kConfidence}};
  for (const auto& [label, mode] : colorings) {
    QAction* action = dense_menu->addAction(label);
    action->setCheckable(true);
    action->setChecked(mode == DenseColoring::kNatural);
    coloring->addAction(action);
    connect(action, &QAction::triggered, this, [this, mode = mode] {
      if (!dense_->SetColoring(mode)) {
        ShowError("Colouring", "This cloud has no such field (Piazza's dense clouds have).");
      }
    });
  }
  QAction* edl = dense_menu->addAction("&Eye-dome lighting");
  edl->setObjectName("eyeDomeLighting");
  edl->setCheckable(true);
  connect(edl, &QAction::toggled, this, [this](bool on) { dense_->SetEyeDomeLighting(on); });
  edl->setChecked(true);  // Surfaces read in 3D from the start.
  QAction* points = dense_menu->addAction("Show &points");
  points->setCheckable(true);
  points->setChecked(true);
  connect(points, &QAction::toggled, this, [this](bool on) { dense_->SetPointsVisible(on); });

  QMenu* inspect = menuBar()->addMenu("&Compare");
  inspect->addAction("&Align a cloud to a reference...", this, &MainWindow::AlignDialog);
  inspect->addAction("&M3C2 distances...", this, &MainWindow::CompareDialog);

  QMenu* view = menuBar()->addMenu("&View");
  view->addAction("&Reset view", this, [this] {
    if (tabs_->currentWidget() == deviation_) {
      deviation_->ResetCamera();
    } else if (tabs_->currentWidget() == dense_split_) {
      dense_->ResetCamera();
      if (!reference_->isHidden()) reference_->ResetCamera();
    } else {
      sparse_->ResetCamera();
    }
  });
  for (QDockWidget* dock : findChildren<QDockWidget*>()) view->addAction(dock->toggleViewAction());

  QMenu* help = menuBar()->addMenu("&Help");
  help->addAction("Run &demo", this, &MainWindow::StartDemo);
  help->addAction("&About Piazza", this, [this] {
    QMessageBox::about(this, "Piazza",
                       "Piazza: collaborative 3D reconstruction from phones.\n"
                       "Data folder: " +
                           QString::fromStdString(options_.data_dir.string()));
  });

  QToolBar* toolbar = addToolBar("Main");
  toolbar->setObjectName("MainToolBar");
  toolbar->addAction(start_action_);
  toolbar->addAction(stop_action_);
  toolbar->addSeparator();
  toolbar->addAction("Run demo", this, &MainWindow::StartDemo);
  toolbar->addAction("Add video...", this, [this] { AddLocalPhone(false); });
  toolbar->addAction("Add folder...", this, [this] { AddLocalPhone(true); });
  toolbar->addAction("Export...", this, &MainWindow::ExportModel);
  toolbar->addSeparator();
  toolbar->addWidget(new QLabel(" Points by ", toolbar));
  coloring_ = new QComboBox(toolbar);
  coloring_->addItems({"device", "RGB", "reprojection error", "track length"});
  connect(coloring_, &QComboBox::currentIndexChanged, this,
          [this](int index) { sparse_->SetColoring(static_cast<PointColoring>(index)); });
  toolbar->addWidget(coloring_);
}

void MainWindow::BuildDocks() {
  // Hub: URL, fingerprint, QR code.
  auto* hub_widget = new QWidget(this);
  auto* hub_layout = new QVBoxLayout(hub_widget);
  hub_status_ = new QLabel(hub_widget);
  hub_status_->setWordWrap(true);
  hub_status_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  qr_ = new QLabel(hub_widget);
  qr_->setAlignment(Qt::AlignCenter);
  hub_layout->addWidget(hub_status_);
  hub_layout->addWidget(qr_);
  hub_layout->addStretch();
  auto* hub_dock = new QDockWidget("Hub", this);
  hub_dock->setObjectName("HubDock");
  hub_dock->setWidget(hub_widget);
  addDockWidget(Qt::LeftDockWidgetArea, hub_dock);

  // Jobs and devices.
  auto* jobs_widget = new QWidget(this);
  auto* jobs_layout = new QVBoxLayout(jobs_widget);
  jobs_ = new QListWidget(jobs_widget);
  jobs_->setObjectName("jobs");
  devices_ = new QTableWidget(0, 6, jobs_widget);
  devices_->setObjectName("devices");
  devices_->setHorizontalHeaderLabels(
      {"Device", "Account", "Received", "Registered", "Last seen", "State"});
  devices_->horizontalHeader()->setSectionResizeMode(QHeaderView::ResizeToContents);
  devices_->verticalHeader()->hide();
  devices_->setEditTriggers(QAbstractItemView::NoEditTriggers);
  jobs_layout->addWidget(new QLabel("Jobs", jobs_widget));
  jobs_layout->addWidget(jobs_, 1);
  jobs_layout->addWidget(new QLabel("Devices of the job", jobs_widget));
  jobs_layout->addWidget(devices_, 2);
  connect(jobs_, &QListWidget::currentRowChanged, this, [this](int row) {
    if (row < 0) return;
    const hub::row_t id = jobs_->item(row)->data(Qt::UserRole).toLongLong();
    if (id != current_job_) ShowJob(id);
  });
  auto* jobs_dock = new QDockWidget("Jobs and devices", this);
  jobs_dock->setObjectName("JobsDock");
  jobs_dock->setWidget(jobs_widget);
  addDockWidget(Qt::LeftDockWidgetArea, jobs_dock);

  // Inspector.
  auto* inspector = new QWidget(this);
  auto* inspector_layout = new QVBoxLayout(inspector);
  inspector_image_ = new QLabel(inspector);
  inspector_image_->setAlignment(Qt::AlignCenter);
  inspector_image_->setMinimumHeight(120);
  inspector_text_ = new QLabel("Click a camera or a point in the Sparse pane.", inspector);
  inspector_text_->setWordWrap(true);
  inspector_text_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  inspector_text_->setAlignment(Qt::AlignTop | Qt::AlignLeft);
  inspector_layout->addWidget(inspector_image_);
  inspector_layout->addWidget(inspector_text_, 1);
  auto* inspector_dock = new QDockWidget("Inspector", this);
  inspector_dock->setObjectName("InspectorDock");
  inspector_dock->setWidget(inspector);
  addDockWidget(Qt::RightDockWidgetArea, inspector_dock);

  // Deviation: colour range, significance filter, histogram, summary of the shown map.
  auto* deviation_widget = new QWidget(this);
  auto* deviation_layout = new QVBoxLayout(deviation_widget);
  auto* range_row = new QHBoxLayout();
  auto* range = new QDoubleSpinBox(deviation_widget);
  range->setObjectName("deviationRange");
  range->setDecimals(4);
  range->setRange(1e-6, 1e6);
  range->setPrefix("+- ");
  range->setToolTip("Colour range: distances beyond it get the end colours");
  auto* significant = new QCheckBox("Significant only", deviation_widget);
  significant->setObjectName("significantOnly");
  significant->setToolTip("Grey out changes below the level of detection (LoD95)");
  auto* units = new QComboBox(deviation_widget);
  units->setObjectName("deviationUnits");
  units->setToolTip("Units of the clouds' coordinates, for the scalar bar");
  units->addItems({"m", "cm", "mm", "ft", "units"});
  range_row->addWidget(new QLabel("Range", deviation_widget));
  range_row->addWidget(range, 1);
  range_row->addWidget(units);
  range_row->addWidget(significant);
  connect(units, &QComboBox::currentTextChanged, deviation_, [this](const QString& name) {
    // Shown in the chosen unit, the coordinates being in metres ("units": as they are).
    const double factor = name == "cm"   ? 100.0
                          : name == "mm" ? 1000.0
                          : name == "ft" ? 1.0 / 0.3048
                                         : 1.0;
    deviation_->SetUnits(name == "units" ? "cloud units" : name, factor);
  });
  histogram_ = new DeviationHistogram(deviation_, deviation_widget);
  deviation_summary_ =
      new QLabel("Compare > M3C2 distances, or File > Open deviation map.", deviation_widget);
  deviation_summary_->setWordWrap(true);
  deviation_summary_->setTextInteractionFlags(Qt::TextSelectableByMouse);
  deviation_layout->addLayout(range_row);
  deviation_layout->addWidget(histogram_, 1);
  deviation_layout->addWidget(deviation_summary_);
  connect(range, &QDoubleSpinBox::valueChanged, deviation_, &DeviationPane::SetRange);
  connect(significant, &QCheckBox::toggled, deviation_, &DeviationPane::SetSignificantOnly);
  connect(deviation_, &DeviationPane::changed, range, [this, range] {
    const QSignalBlocker block(range);
    range->setValue(deviation_->range());
  });
  auto* deviation_dock = new QDockWidget("Deviation", this);
  deviation_dock->setObjectName("DeviationDock");
  deviation_dock->setWidget(deviation_widget);
  addDockWidget(Qt::RightDockWidgetArea, deviation_dock);

  BuildPairsDock();

  // Progress of running work.
  auto* tasks = new QWidget(this);
  tasks_layout_ = new QVBoxLayout(tasks);
  tasks_layout_->addStretch();
  auto* tasks_dock = new QDockWidget("Progress", this);
  tasks_dock->setObjectName("ProgressDock");
  tasks_dock->setWidget(tasks);
  addDockWidget(Qt::RightDockWidgetArea, tasks_dock);

  // Log.
  log_ = new QPlainTextEdit(this);
  log_->setReadOnly(true);
  log_->setMaximumBlockCount(5000);
  auto* log_dock = new QDockWidget("Log", this);
  log_dock->setObjectName("LogDock");
  log_dock->setWidget(log_);
  addDockWidget(Qt::BottomDockWidgetArea, log_dock);
  resizeDocks({log_dock}, {140}, Qt::Vertical);
  resizeDocks({hub_dock, inspector_dock}, {420, 300}, Qt::Horizontal);
}

void MainWindow::AppendLog(const QString& line) { log_->appendPlainText(line); }

void MainWindow::ShowError(const QString& what, const QString& message) {
  spdlog::error("{}: {}", what.toStdString(), message.toStdString());
  statusBar()->showMessage(what + ": " + message, 10000);
}

void MainWindow::OnOpened() {
  hub_status_->setText("Hub stopped. Data folder: " +
                       QString::fromStdString(options_.data_dir.string()));
  start_action_->setEnabled(true);
  RefreshJobs();
  if (options_.start_server || demo_pending_) controller_->StartServer(options_.server);
}

void MainWindow::OnServerStarted(const QString& /*url*/, const QString& /*fingerprint*/) {
  start_action_->setEnabled(false);
  stop_action_->setEnabled(true);
  ShowJoinLink();
  if (demo_pending_) {
    demo_pending_ = false;
    StartDemo();
  }
}

void MainWindow::ShowJoinLink() {
  const QString url = controller_->url();
  if (url.isEmpty()) return;
  const QString fingerprint = controller_->fingerprint();
  QString path, job;
  if (current_job_ != 0) {
    for (const hub::Job& j : controller_->Jobs()) {
      if (j.id == current_job_) job = QString::fromStdString(j.name);
    }
    try {
      path = QString::fromStdString(controller_->NewCaptureLink(current_job_));
    } catch (const std::exception& error) {
      spdlog::warn("no capture link for job {}: {}", current_job_, error.what());
    }
  }
  const QString link = JoinLink(url, path, fingerprint);
  QString text = "<b>Hub running</b> at <tt>" + url.toHtmlEscaped() + "</tt>";
  if (!fingerprint.isEmpty()) {
    text += "<br>Certificate SHA-256:<br><tt>" + fingerprint.toHtmlEscaped() + "</tt>";
  }
  if (job.isEmpty()) {
    text += "<br>Phones open <tt>" + link.toHtmlEscaped() + "</tt> and log in.";
  } else {
    text += "<br>Phones scan the code to capture into <b>" + job.toHtmlEscaped() +
            "</b> (valid 24 h, no account needed).";
  }
  hub_status_->setText(text);
  qr_->setToolTip(link);
  try {
    qr_->setPixmap(QPixmap::fromImage(MakeQrCode(link, 3)));
  } catch (const std::exception& error) {
    qr_->setText(error.what());
  }
}

void MainWindow::OnServerStopped() {
  start_action_->setEnabled(controller_->is_open());
  stop_action_->setEnabled(false);
  hub_status_->setText("Hub stopped.");
  qr_->clear();
}

void MainWindow::OnHubEvent(qint64 job, const QString& type, const QString& /*json*/) {
  if (type == hub::event_type::kFrameReceived || type == hub::event_type::kDeviceJoined) {
    bool known = false;
    for (int i = 0; i < jobs_->count(); ++i) {
      known |= jobs_->item(i)->data(Qt::UserRole).toLongLong() == job;
    }
    if (!known) RefreshJobs();
  }
  if (job != current_job_) return;
  if (type == hub::event_type::kModelUpdated) sparse_->SetSnapshot(controller_->Snapshot(job));
  if (type == hub::event_type::kDenseFinished) {
    // The job's cloud grew (live densification): shown when the pane is empty or shows the
    // previous one unedited; never over other work.
    const std::filesystem::path cloud = controller_->DenseCloud(job);
    if (!cloud.empty() &&
        (dense_->NumPoints() == 0 || (dense_->source() == cloud && !dense_->CanUndo()))) {
      dense_->Load(cloud);
    }
  }
  if (!devices_timer_->isActive()) devices_timer_->start();
}

void MainWindow::RefreshJobs() {
  const QSignalBlocker blocker(jobs_);
  jobs_->clear();
  for (const hub::Job& job : controller_->Jobs()) {
    auto* item = new QListWidgetItem(QString::fromStdString(job.name), jobs_);
    item->setData(Qt::UserRole, static_cast<qlonglong>(job.id));
    if (job.id == current_job_) jobs_->setCurrentItem(item);
  }
  // A new hub's first job is shown as soon as it exists.
  if (current_job_ == 0 && model_dir_.empty() && jobs_->count() > 0) {
    jobs_->setCurrentRow(jobs_->count() - 1);
    ShowJob(jobs_->item(jobs_->count() - 1)->data(Qt::UserRole).toLongLong());
  }
}

void MainWindow::ShowJob(hub::row_t job_id) {
  current_job_ = job_id;
  model_dir_.clear();
  for (int i = 0; i < jobs_->count(); ++i) {
    if (jobs_->item(i)->data(Qt::UserRole).toLongLong() == job_id) {
      const QSignalBlocker blocker(jobs_);
      jobs_->setCurrentRow(i);
    }
  }
  sparse_->SetSnapshot(controller_->Snapshot(job_id));
  tabs_->setCurrentWidget(sparse_);
  RefreshDevices();
  // The job's dense cloud, unless the pane holds other work (another file, or edits).
  const fs::path cloud = controller_->DenseCloud(job_id);
  const fs::path shown = dense_->source();
  const bool shows_a_job_cloud =
      !shown.empty() && shown.parent_path().filename() == "dense" &&
      shown.parent_path().parent_path().parent_path() == controller_->data_dir() / "jobs";
  if (!cloud.empty() && shown != cloud &&
      (dense_->NumPoints() == 0 || (shows_a_job_cloud && !dense_->CanUndo()))) {
    dense_->Load(cloud);
  }
}

void MainWindow::RefreshDevices() {
  if (current_job_ == 0 && sparse_->shown()) {
    ShowCalibrationGroups(*sparse_->shown());
    return;
  }
  if (current_job_ == 0) {
    ShowDeviceRows({});
    return;
  }
  // Read on the controller's reader thread; one read at a time, a refresh asked for
  // meanwhile runs when it is back.
  if (devices_reading_) {
    devices_again_ = true;
    return;
  }
  devices_reading_ = true;
  const hub::row_t job = current_job_;
  controller_->FetchDevices(job, [this, job](std::vector<DeviceRow> rows) {
    devices_reading_ = false;
    if (job == current_job_) ShowDeviceRows(rows);
    if (devices_again_) {
      devices_again_ = false;
      RefreshDevices();
    }
  });
}

void MainWindow::ShowDeviceRows(const std::vector<DeviceRow>& rows) {
  devices_->setRowCount(static_cast<int>(rows.size()));
  const double now = QDateTime::currentMSecsSinceEpoch() / 1000.0;
  for (int r = 0; r < static_cast<int>(rows.size()); ++r) {
    const DeviceRow& row = rows[static_cast<size_t>(r)];
    // The colour the Sparse pane draws the device in: the model's device of the same
    // stable key (a device not in the model yet has none).
    QTableWidgetItem* name = new QTableWidgetItem(DeviceName(row.device));
    if (const auto& shown = sparse_->shown()) {
      for (const auto& [id, device] : shown->devices) {
        if (device.StableKey() == row.device.stable_key) {
          name->setIcon(Swatch(sparse_->ColorOfDevice(id)));
        }
      }
    }
    devices_->setItem(r, 0, name);
    devices_->setItem(r, 1, new QTableWidgetItem(row.account));
    devices_->setItem(r, 2, new QTableWidgetItem(QString::number(row.received)));
    devices_->setItem(r, 3, new QTableWidgetItem(QString::number(row.registered)));
    devices_->setItem(r, 4,
                      new QTableWidgetItem(
                          QDateTime::fromMSecsSinceEpoch(static_cast<qint64>(row.last_seen * 1000))
                              .toString("HH:mm:ss")));
    const double idle = now - row.last_seen;
    devices_->setItem(r, 5, new QTableWidgetItem(idle < 10 ? "streaming" : "quiet"));
  }
  emit devicesRefreshed(static_cast<int>(rows.size()));
}

void MainWindow::ShowCalibrationGroups(const ModelSnapshot& model) {
  // A model opened from a folder has no devices on the hub: its calibration groups (one a
  // camera) stand in their place, with their model, size, focal length and images.
  std::map<camera_t, std::pair<const Camera*, size_t>> groups;
  std::map<camera_t, device_t> device_of;
  for (const auto& view : model.cameras) {
    auto& group = groups[view.camera.camera_id];
    group.first = &view.camera;
    ++group.second;
    device_of[view.camera.camera_id] = view.device_id;
  }
  devices_->setRowCount(static_cast<int>(groups.size()));
  int r = 0;
  for (const auto& [id, group] : groups) {
    const Camera& camera = *group.first;
    auto* name = new QTableWidgetItem(QString("camera %1: %2 %3x%4, f %5 px")
                                          .arg(id)
                                          .arg(QString::fromStdString(camera.ModelName()))
                                          .arg(camera.width)
                                          .arg(camera.height)
                                          .arg(camera.MeanFocalLength(), 0, 'f', 1));
    name->setIcon(Swatch(sparse_->ColorOfDevice(device_of[id])));
    devices_->setItem(r, 0, name);
    devices_->setItem(r, 1, new QTableWidgetItem(QString()));
    devices_->setItem(r, 2, new QTableWidgetItem(QString::number(group.second)));
    devices_->setItem(r, 3, new QTableWidgetItem(QString::number(group.second)));
    devices_->setItem(r, 4, new QTableWidgetItem(QString()));
    devices_->setItem(r, 5, new QTableWidgetItem("opened from a folder"));
    ++r;
  }
  emit devicesRefreshed(r);
}

bool MainWindow::OpenModelFolder(const fs::path& dir) {
  // The folder itself, DIR/sparse (piazza reconstruct) or DIR/sparse/0 (colmap mapper): only
  // file names are looked at here; the model is read on the controller's worker.
  fs::path model = dir;
  for (const fs::path& candidate : {dir / "sparse", dir / "sparse" / "0"}) {
    if (!DetectModelFormat(model) && DetectModelFormat(candidate)) model = candidate;
  }
  if (!DetectModelFormat(model)) {
    ShowError("Cannot open " + QString::fromStdString(dir.string()),
              "no COLMAP model in it (cameras, images and points3D as .bin or .txt), nor in its "
              "sparse/ or sparse/0/");
    return false;
  }
  controller_->ReadModel(
      model, [this, dir, model](std::shared_ptr<const Reconstruction> read, const QString& error) {
        if (!read) {
          ShowError("Cannot open " + QString::fromStdString(dir.string()), error);
          return;
        }
        ShowOpenedModel(dir, model, *read);
      });
  return true;
}

void MainWindow::ShowOpenedModel(const fs::path& dir, const fs::path& model,
                                 const Reconstruction& reconstruction) {
  current_job_ = 0;
  model_dir_ = dir;
  {
    const QSignalBlocker blocker(jobs_);
    jobs_->clearSelection();
    jobs_->setCurrentRow(-1);
  }
  sparse_->SetSnapshot(SnapshotOfModel(reconstruction));
  sparse_->Flush();
  sparse_->ResetCamera();
  tabs_->setCurrentWidget(sparse_);
  RefreshDevices();
  if (options_.remember) {
    QSettings settings;
    QStringList recent = settings.value("recent/folders").toStringList();
    const QString entry = QString::fromStdString(fs::absolute(dir).string());
    recent.removeAll(entry);
    recent.prepend(entry);
    while (recent.size() > 10) recent.removeLast();
    settings.setValue("recent/folders", recent);
  }
  spdlog::info("opened {}: {} cameras, {} points", model.string(), sparse_->NumCameras(),
               sparse_->NumPoints());
  emit modelOpened(QString::fromStdString(dir.string()));
}

void MainWindow::OpenCloud(const fs::path& file) { dense_->Load(file); }

void MainWindow::OpenReference(const fs::path& file) { reference_->Load(file); }

bool MainWindow::OpenMesh(const std::filesystem::path& path) {
  try {
    dense_->LoadMesh(path);
  } catch (const std::exception& error) {
    ShowError("Cannot open the mesh", error.what());
    return false;
  }
  tabs_->setCurrentWidget(dense_split_);
  statusBar()->showMessage(QString("Mesh %1: %2 faces")
                               .arg(QString::fromStdString(path.filename().string()))
                               .arg(dense_->NumMeshFaces()),
                           10000);
  return true;
}

int MainWindow::Densify() {
  try {
    if (current_job_ != 0) return controller_->DensifyJob(current_job_);
    if (model_dir_.empty()) {
      ShowError("Densify", "Open a job or a reconstruction folder first.");
      return 0;
    }
    fs::path model = model_dir_;
    for (const fs::path& candidate : {model_dir_ / "sparse", model_dir_ / "sparse" / "0"}) {
      if (!DetectModelFormat(model) && DetectModelFormat(candidate)) model = candidate;
    }
    return controller_->DensifyFolder(model, {model_dir_ / "images", model_dir_},
                                      model_dir_ / "dense");
  } catch (const std::exception& error) {
    ShowError("Densify", error.what());
    return 0;
  }
}

void MainWindow::OpenDeviationMap(const fs::path& file) { deviation_->Load(file); }

int MainWindow::CompareClouds(const fs::path& reference, const fs::path& compared,
                              const M3c2Options& options, double core_spacing,
                              const fs::path& output) {
  return controller_->CompareClouds(reference, compared, options, core_spacing, output);
}

void MainWindow::CompareDialog() {
  // The same parameters as `piazza compare`, with the kind of each size in its label.
  QDialog dialog(this);
  dialog.setWindowTitle("M3C2 distances");
  auto* form = new QFormLayout(&dialog);
  const auto size_box = [&](const QString& label, double value) {
    auto* box = new QDoubleSpinBox(&dialog);
    box->setDecimals(4);
    box->setRange(0.0, 1e6);
    box->setValue(value);
    form->addRow(label, box);
    return box;
  };
  QLineEdit* reference = AddFileRow(this, form, "Reference (cloud 1)", false);
  QLineEdit* compared = AddFileRow(this, form, "Compared (cloud 2)", false);
  QDoubleSpinBox* normal = size_box("Normal RADIUS", 0.5);
  QDoubleSpinBox* cylinder = size_box("Cylinder RADIUS", 0.25);
  QDoubleSpinBox* depth = size_box("Cylinder HALF-length (max depth)", 1.0);
  QDoubleSpinBox* spacing = size_box("Core point spacing (0: every point)", 0.0);
  QDoubleSpinBox* registration = size_box("Registration error", 0.0);
  auto* orientation = new QComboBox(&dialog);
  orientation->addItems({"+z", "-z", "+x", "-x", "+y", "-y"});
  form->addRow("Normals towards", orientation);
  auto* median = new QCheckBox("Median and interquartile range", &dialog);
  form->addRow("", median);
  QLineEdit* output = AddFileRow(this, form, "Result", true);
  auto* buttons = new QDialogButtonBox(QDialogButtonBox::Ok | QDialogButtonBox::Cancel, &dialog);
  connect(buttons, &QDialogButtonBox::accepted, &dialog, &QDialog::accept);
  connect(buttons, &QDialogButtonBox::rejected, &dialog, &QDialog::reject);
  form->addRow(buttons);
  if (dialog.exec() != QDialog::Accepted) return;
  M3c2Options options;
  options.normal_radii = {normal->value()};
  options.cylinder_radius = cylinder->value();
  options.cylinder_half_length = depth->value();
  options.registration_error = registration->value();
  options.median = median->isChecked();
  options.orientation = ParseNormalOrientation(orientation->currentText().toStdString());
  try {
    if (reference->text().isEmpty() || compared->text().isEmpty() || output->text().isEmpty()) {
      throw std::runtime_error("give both clouds and the result file");
    }
    CompareClouds(reference->text().toStdString(), compared->text().toStdString(), options,
                  spacing->value(), output->text().toStdString());
  } catch (const std::exception& error) {
    ShowError("Cannot compare the clouds", error.what());
  }
}

void MainWindow::BuildCleanupActions(QMenu* menu) {
  // The Dense pane's cleanup: the twins of `piazza clean` plus interactive selection.
  QAction* select = menu->addAction("&Select (rubber band)");
  select->setCheckable(true);
  select->setShortcut(QKeySequence("S"));
  connect(select, &QAction::toggled, this, [this](bool on) {
    dense_->SetSelectMode(on);
    if (on) tabs_->setCurrentWidget(dense_split_);
  });
  QAction* polygon = menu->addAction("Select (&polygon: click vertices, double-click closes)");
  polygon->setCheckable(true);
  polygon->setShortcut(QKeySequence("P"));
  connect(polygon, &QAction::toggled, this, [this, select](bool on) {
    if (on) {
      const QSignalBlocker block(select);
      select->setChecked(false);
      tabs_->setCurrentWidget(dense_split_);
    }
    dense_->SetPolygonMode(on);
  });
  connect(select, &QAction::toggled, this, [polygon](bool on) {
    if (on) {
      const QSignalBlocker block(polygon);
      polygon->setChecked(false);
    }
  });
  QAction* remove =
      menu->addAction("&Delete selection", this, [this] { dense_->DeleteSelection(); });
  remove->setShortcut(QKeySequence::Delete);
  menu->addAction("&Keep selection only", this, [this] { dense_->KeepSelection(); });
  QAction* clear = menu->addAction("C&lear selection", this, [this] { dense_->ClearSelection(); });
  clear->setShortcut(QKeySequence(Qt::Key_Escape));
  menu->addSeparator();
  QAction* undo = menu->addAction("&Undo", this, [this] { dense_->Undo(); });
  undo->setShortcut(QKeySequence::Undo);
  QAction* redo = menu->addAction("&Redo", this, [this] { dense_->Redo(); });
  redo->setShortcut(QKeySequence("Ctrl+Shift+Z"));
  menu->addSeparator();
  menu->addAction("Statistical &outlier removal...", this, &MainWindow::SorDialog);
  QAction* box = menu->addAction("Crop &box (drag it, then Apply crop box)");
  box->setCheckable(true);
  connect(box, &QAction::toggled, this, [this](bool on) {
    if (on) tabs_->setCurrentWidget(dense_split_);
    dense_->ShowCropBox(on);
  });
  menu->addAction("&Apply crop box", this, [this, box] {
    dense_->ApplyCropBox();
    const QSignalBlocker block(box);
    box->setChecked(false);
  });
  menu->addAction("Crop box by &numbers...", this, &MainWindow::CropDialog);
  menu->addAction("&Export cleaned cloud...", this, &MainWindow::ExportCleanedCloud);
  connect(dense_, &DensePane::editChanged, this,
          [this, undo, redo](qulonglong kept, qulonglong selected) {
            undo->setEnabled(dense_->CanUndo());
            redo->setEnabled(dense_->CanRedo());
            statusBar()->showMessage(QString("%1: %2 of %3 points kept, %4 selected")
                                         .arg(dense_->title())
                                         .arg(kept)
                                         .arg(dense_->NumPoints())
                                         .arg(selected));
          });
}

int MainWindow::RunSor(int k, double n_sigma, bool preview) {
  if (dense_->cloud() == nullptr) throw std::runtime_error("open a cloud in the Dense pane first");
  auto kept = std::make_shared<Indices>(dense_->Kept());
  if (preview && kept->size() > 250000) {
    Indices sample;
    for (size_t j = 0; j < 250000; ++j) sample.push_back((*kept)[j * kept->size() / 250000]);
    *kept = std::move(sample);
  }
  auto points = std::make_shared<std::vector<Eigen::Vector3d>>();
  points->reserve(kept->size());
  for (const size_t i : *kept) points->push_back(dense_->cloud()->points[i]);
  const QPointer<DensePane> pane(dense_);
  const PointCloud* shown = dense_->cloud();
  return controller_->RunTask(
      preview ? "Outlier preview" : "Statistical outlier removal",
      [pane, shown, kept, points, k, n_sigma, preview](const Progress& progress) {
        const SpatialIndex index(*points, Eigen::Vector3d::Zero());
        const Indices inliers = StatisticalOutlierFilter(index, k, n_sigma, nullptr, progress);
        auto answer = std::make_shared<Indices>();  // In cloud indices.
        if (preview) {                              // The outliers, to be selected.
          std::vector<char> inlier(kept->size(), 0);
          for (const size_t j : inliers) inlier[j] = 1;
          for (size_t j = 0; j < kept->size(); ++j) {
            if (!inlier[j]) answer->push_back((*kept)[j]);
          }
        } else {
          for (const size_t j : inliers) answer->push_back((*kept)[j]);
        }
        if (pane.isNull()) return;
        QMetaObject::invokeMethod(
            pane,
            [pane, shown, answer, preview] {
              if (pane.isNull() || pane->cloud() != shown) return;  // Another cloud meanwhile.
              if (preview) {
                pane->SelectIndices(*answer);
              } else {
                pane->ApplyKept(*answer);
              }
            },
            Qt::QueuedConnection);
      });
}

void MainWindow::SorDialog() {
  QDialog dialog(this);
  dialog.setWindowTitle("Statistical outlier removal");
  auto* form = new QFormLayout(&dialog);
  auto* k = new QSpinBox(&dialog);
  k->setRange(1, 10000);
  k->setValue(6);
  auto* sigma = new QDoubleSpinBox(&dialog);
  sigma->setRange(0.0, 100.0);
  sigma->setValue(1.0);
  form->addRow("Neighbours (k)", k);
  form->addRow("Standard deviations", sigma);
  auto* buttons = new QDialogButtonBox(&dialog);
  QPushButton* preview =
      buttons->addButton("Preview (select outliers)", QDialogButtonBox::ActionRole);
  buttons->addButton("Apply", QDialogButtonBox::AcceptRole);
  buttons->addButton(QDialogButtonBox::Close);
  connect(preview, &QPushButton::clicked, &dialog, [this, k, sigma] {
    try {
      RunSor(k->value(), sigma->value(), true);
    } catch (const std::exception& error) {
      ShowError("Cannot filter", error.what());
    }
  });
  connect(buttons, &QDialogButtonBox::accepted, &dialog, &QDialog::accept);
  connect(buttons, &QDialogButtonBox::rejected, &dialog, &QDialog::reject);
  form->addRow(buttons);
  if (dialog.exec() != QDialog::Accepted) return;
  try {
    RunSor(k->value(), sigma->value(), false);
  } catch (const std::exception& error) {
    ShowError("Cannot filter", error.what());
  }
}

void MainWindow::CropDialog() {
  const PointCloud* cloud = dense_->cloud();
  if (cloud == nullptr || dense_->Kept().empty()) {
    ShowError("Cannot crop", "open a cloud in the Dense pane first");
    return;
  }
  Eigen::Vector3d min = cloud->points[dense_->Kept().front()], max = min;
  for (const size_t i : dense_->Kept()) {
    min = min.cwiseMin(cloud->points[i]);
    max = max.cwiseMax(cloud->points[i]);
  }
  QDialog dialog(this);
  dialog.setWindowTitle("Crop box");
  auto* form = new QFormLayout(&dialog);
  std::array<QDoubleSpinBox*, 6> boxes{};
  const char* names[6] = {"X min", "Y min", "Z min", "X max", "Y max", "Z max"};
  for (int b = 0; b < 6; ++b) {
    boxes[b] = new QDoubleSpinBox(&dialog);
    boxes[b]->setDecimals(4);
    boxes[b]->setRange(-1e9, 1e9);
    boxes[b]->setValue(b < 3 ? min[b] : max[b - 3]);
    form->addRow(names[b], boxes[b]);
  }
  auto* buttons = new QDialogButtonBox(QDialogButtonBox::Ok | QDialogButtonBox::Cancel, &dialog);
  connect(buttons, &QDialogButtonBox::accepted, &dialog, &QDialog::accept);
  connect(buttons, &QDialogButtonBox::rejected, &dialog, &QDialog::reject);
  form->addRow(buttons);
  if (dialog.exec() != QDialog::Accepted) return;
  const Eigen::Vector3d low(boxes[0]->value(), boxes[1]->value(), boxes[2]->value());
  const Eigen::Vector3d high(boxes[3]->value(), boxes[4]->value(), boxes[5]->value());
  try {
    dense_->ApplyKept(CropBoxFilter(cloud->points, low, high, &dense_->Kept()));
  } catch (const std::exception& error) {
    ShowError("Cannot crop", error.what());
  }
}

void MainWindow::ExportCleanedCloud() {
  if (dense_->cloud() == nullptr) {
    ShowError("Cannot export", "open a cloud in the Dense pane first");
    return;
  }
  const QString path = QFileDialog::getSaveFileName(this, "Export the kept points", "",
                                                    "Clouds (*.ply *.las *.csv *.txt *.xyz)");
  if (path.isEmpty()) return;
  auto kept = std::make_shared<const PointCloud>(dense_->KeptCloud());
  const fs::path file = path.toStdString();
  controller_->RunTask("Export " + QString::fromStdString(file.filename().string()),
                       [kept, file](const Progress&) {
                         WriteCloud(file, *kept);
                         spdlog::info("wrote {} points to {}", kept->size(), file.string());
                       });
}

void MainWindow::BuildPairsDock() {
  // Pairs for the coarse alignment: click points on the cloud to align (the Dense pane, on
  // the left) and the same places, in the same order, on the reference survey opened beside
  // it (or, with one pane, on the reference opened there in turn). Both panes number the
  // points picked so far, so the n-th click on one side goes with the n-th on the other.
  auto* widget = new QWidget(this);
  auto* layout = new QVBoxLayout(widget);
  pick_target_ = new QComboBox(widget);
  pick_target_->setObjectName("pickTarget");
  pick_target_->addItems({"Clicks pick nothing",
                          "Clicks pick pairs: cloud points left, reference points right",
                          "Clicks in the left pane pick reference points"});
  pairs_table_ = new QTableWidget(0, 2, widget);
  pairs_table_->setObjectName("pairs");
  pairs_table_->setHorizontalHeaderLabels({"Cloud point", "Reference point"});
  pairs_table_->horizontalHeader()->setSectionResizeMode(QHeaderView::Stretch);
  pairs_table_->setEditTriggers(QAbstractItemView::NoEditTriggers);
  auto* buttons = new QHBoxLayout();
  auto* undo = new QPushButton("Remove last", widget);
  auto* clear = new QPushButton("Clear", widget);
  auto* save = new QPushButton("Save...", widget);
  buttons->addWidget(undo);
  buttons->addWidget(clear);
  buttons->addWidget(save);
  connect(pick_target_, &QComboBox::currentIndexChanged, this, [this] { RefreshPairs(); });
  layout->addWidget(pick_target_);
  layout->addWidget(pairs_table_, 1);
  layout->addLayout(buttons);
  connect(undo, &QPushButton::clicked, this, [this] {
    if (pick_order_.empty()) return;  // The point picked last goes, whichever side it is on.
    (pick_order_.back() ? picked_reference_ : picked_cloud_).pop_back();
    pick_order_.pop_back();
    RefreshPairs();
  });
  connect(clear, &QPushButton::clicked, this, [this] {
    picked_cloud_.clear();
    picked_reference_.clear();
    pick_order_.clear();
    RefreshPairs();
  });
  connect(save, &QPushButton::clicked, this, [this] {
    const QString path =
        QFileDialog::getSaveFileName(this, "Save the alignment pairs", "", "Pairs (*.txt *.csv)");
    if (path.isEmpty()) return;
    try {
      WritePickedPairs(path.toStdString());
    } catch (const std::exception& error) {
      ShowError("Cannot save the pairs", error.what());
    }
  });
  connect(dense_, &DensePane::pointPicked, this, &MainWindow::OnDensePointPicked);
  connect(reference_, &DensePane::pointPicked, this, &MainWindow::OnReferencePointPicked);
  // A pane showing another cloud drops the markers of the one before (the pairs stay; the
  // markers come back with the cloud they were picked on, see RefreshPairs).
  connect(dense_, &DensePane::loaded, this, [this] { RefreshPairs(); });
  connect(reference_, &DensePane::loaded, this, [this] { RefreshPairs(); });
  auto* dock = new QDockWidget("Alignment pairs", this);
  dock->setObjectName("PairsDock");
  dock->setWidget(widget);
  addDockWidget(Qt::RightDockWidgetArea, dock);
  dock->hide();  // View > Alignment pairs, or Compare > Align.
}

void MainWindow::OnDensePointPicked(qulonglong index, double x, double y, double z) {
  const Eigen::Vector3d point(x, y, z);
  switch (pick_target_->currentIndex()) {
    case 1:
      picked_cloud_.push_back(point);
      pick_order_.push_back(false);
      cloud_picked_on_ = dense_->cloud_serial();
      break;
    case 2:
      picked_reference_.push_back(point);
      pick_order_.push_back(true);
      reference_picked_on_ = {dense_, dense_->cloud_serial()};
      break;
    default:
      ShowCloudPoint("Point", *dense_, index, point);
      return;
  }
  spdlog::info("picked {} point {}: {:.4f} {:.4f} {:.4f}",
               pick_target_->currentIndex() == 1 ? "cloud" : "reference", index, x, y, z);
  RefreshPairs();
}

void MainWindow::ShowCloudPoint(const char* what, const DensePane& pane, qulonglong index,
                                const Eigen::Vector3d& p) {
  ++picture_request_;  // A picture still being read is not for this.
  inspector_image_->clear();
  inspector_text_->setText(QString("<b>%1 %2</b> of %3<br>%4 %5 %6")
                               .arg(what)
                               .arg(index)
                               .arg(pane.title().toHtmlEscaped())
                               .arg(p.x(), 0, 'f', 4)
                               .arg(p.y(), 0, 'f', 4)
                               .arg(p.z(), 0, 'f', 4));
}

void MainWindow::OnReferencePointPicked(qulonglong index, double x, double y, double z) {
  if (pick_target_->currentIndex() == 0) {
    ShowCloudPoint("Reference point", *reference_, index, Eigen::Vector3d(x, y, z));
    return;
  }
  picked_reference_.emplace_back(x, y, z);
  pick_order_.push_back(true);
  reference_picked_on_ = {reference_, reference_->cloud_serial()};
  spdlog::info("picked reference point {}: {:.4f} {:.4f} {:.4f}", index, x, y, z);
  RefreshPairs();
}

void MainWindow::RefreshPairs() {
  const size_t rows = std::max(picked_cloud_.size(), picked_reference_.size());
  pairs_table_->setRowCount(static_cast<int>(rows));
  const auto text = [](const Eigen::Vector3d& p) {
    return QString("%1 %2 %3").arg(p.x(), 0, 'f', 3).arg(p.y(), 0, 'f', 3).arg(p.z(), 0, 'f', 3);
  };
  for (size_t r = 0; r < rows; ++r) {
    pairs_table_->setItem(
        static_cast<int>(r), 0,
        new QTableWidgetItem(r < picked_cloud_.size() ? text(picked_cloud_[r]) : ""));
    pairs_table_->setItem(
        static_cast<int>(r), 1,
        new QTableWidgetItem(r < picked_reference_.size() ? text(picked_reference_[r]) : ""));
  }
  // Cloud points in orange, reference points in cyan, each drawn only over the cloud they
  // were picked on (not over another cloud opened since, nor over the aligned result).
  constexpr std::array<uint8_t, 3> kCloudMarker = {255, 140, 0}, kReferenceMarker = {0, 200, 255};
  const auto on = [](const DensePane* pane, const std::pair<const DensePane*, uint64_t>& picked) {
    return picked.first == pane && picked.second == pane->cloud_serial();
  };
  const bool cloud_here = !picked_cloud_.empty() && cloud_picked_on_ == dense_->cloud_serial();
  const bool reference_left = !picked_reference_.empty() && on(dense_, reference_picked_on_);
  if (reference_left && (!cloud_here || pick_target_->currentIndex() == 2)) {
    dense_->SetMarkers(picked_reference_, kReferenceMarker);
  } else {
    dense_->SetMarkers(cloud_here ? picked_cloud_ : std::vector<Eigen::Vector3d>{}, kCloudMarker);
  }
  reference_->SetMarkers(
      on(reference_, reference_picked_on_) ? picked_reference_ : std::vector<Eigen::Vector3d>{},
      kReferenceMarker);
}

size_t MainWindow::NumPickedPairs() const {
  return std::min(picked_cloud_.size(), picked_reference_.size());
}

void MainWindow::WritePickedPairs(const fs::path& file) const {
  if (NumPickedPairs() < 3) {
    throw std::runtime_error(
        "pick at least 3 pairs (cloud point, then the same place on the "
        "reference), " +
        std::to_string(NumPickedPairs()) + " so far");
  }
  std::string text = "# cloud x y z, reference X Y Z (picked in Piazza)\n";
  char line[256];
  for (size_t i = 0; i < NumPickedPairs(); ++i) {
    const Eigen::Vector3d& a = picked_cloud_[i];
    const Eigen::Vector3d& b = picked_reference_[i];
    std::snprintf(line, sizeof(line), "%.6f %.6f %.6f %.6f %.6f %.6f\n", a.x(), a.y(), a.z(), b.x(),
                  b.y(), b.z());
    text += line;
  }
  WriteFileAtomic(file, text);
}

void MainWindow::AlignDialog() {
  QDialog dialog(this);
  dialog.setWindowTitle("Align a cloud to a reference");
  auto* form = new QFormLayout(&dialog);
  QLineEdit* reference = AddFileRow(this, form, "Reference survey", false);
  QLineEdit* cloud = AddFileRow(this, form, "Cloud to move", false);
  // The clouds shown side by side are the default pair of files.
  if (!reference_->source().empty() && !reference_->isHidden()) {
    reference->setText(QString::fromStdString(reference_->source().string()));
  }
  if (!dense_->source().empty()) cloud->setText(QString::fromStdString(dense_->source().string()));
  QLineEdit* pairs = AddFileRow(this, form, "Point pairs (optional: x y z X Y Z)", false);
  if (NumPickedPairs() >= 3) {  // Pairs picked in the Dense pane are used by default.
    const fs::path picked = options_.data_dir / "picked_pairs.txt";
    try {
      WritePickedPairs(picked);
      pairs->setText(QString::fromStdString(picked.string()));
    } catch (const std::exception& error) {
      spdlog::warn("cannot write the picked pairs: {}", error.what());
    }
  }
  auto* scale = new QCheckBox("Estimate the scale", &dialog);
  scale->setChecked(true);
  form->addRow("", scale);
  auto* overlap = new QDoubleSpinBox(&dialog);
  overlap->setRange(0.01, 1.0);
  overlap->setSingleStep(0.05);
  overlap->setValue(1.0);
  form->addRow("Overlap share", overlap);
  QLineEdit* output = AddFileRow(this, form, "Aligned cloud", true);
  auto* buttons = new QDialogButtonBox(QDialogButtonBox::Ok | QDialogButtonBox::Cancel, &dialog);
  connect(buttons, &QDialogButtonBox::accepted, &dialog, &QDialog::accept);
  connect(buttons, &QDialogButtonBox::rejected, &dialog, &QDialog::reject);
  form->addRow(buttons);
  if (dialog.exec() != QDialog::Accepted) return;
  AlignFilesRequest request;
  request.reference = reference->text().toStdString();
  request.cloud = cloud->text().toStdString();
  request.pairs = pairs->text().toStdString();
  request.output = output->text().toStdString();
  request.icp.estimate_scale = scale->isChecked();
  request.icp.overlap = overlap->value();
  try {
    if (request.reference.empty() || request.cloud.empty() || request.output.empty()) {
      throw std::runtime_error("give the reference, the cloud and the output file");
    }
    controller_->AlignClouds(request);
  } catch (const std::exception& error) {
    ShowError("Cannot align", error.what());
  }
}

void MainWindow::ShowDeviationPoint(int index) {
  const PointCloud* result = deviation_->result();
  if (result == nullptr || index < 0 || static_cast<size_t>(index) >= result->size()) return;
  const auto i = static_cast<size_t>(index);
  const Eigen::Vector3d& p = result->points[i];
  QString text = QString("<b>Core point %1</b><br>x %2, y %3, z %4")
                     .arg(index)
                     .arg(p.x(), 0, 'f', 4)
                     .arg(p.y(), 0, 'f', 4)
                     .arg(p.z(), 0, 'f', 4);
  for (const ScalarField& field : result->fields) {
    text += QString("<br>%1: %2")
                .arg(QString::fromStdString(field.name).toHtmlEscaped())
                .arg(field.values[i], 0, 'g', 6);
  }
  if (result->HasNormals()) {
    const Eigen::Vector3f& n = result->normals[i];
    text += QString("<br>normal: %1 %2 %3")
                .arg(n.x(), 0, 'f', 4)
                .arg(n.y(), 0, 'f', 4)
                .arg(n.z(), 0, 'f', 4);
  }
  ++picture_request_;  // A picture still being read is not for this.
  inspector_image_->clear();
  inspector_text_->setText(text);
}

void MainWindow::ReconstructFolderDialog() {
  const QString images = QFileDialog::getExistingDirectory(
      this, "Images to reconstruct (a folder, or a folder of one subfolder per device)");
  if (images.isEmpty()) return;
  const QString output = QFileDialog::getExistingDirectory(
      this, "Output folder (the model goes to sparse/, the report to report.json)");
  if (output.isEmpty()) return;
  try {
    controller_->ReconstructFolder(images.toStdString(), output.toStdString());
  } catch (const std::exception& error) {
    ShowError("Cannot reconstruct", error.what());
  }
}

void MainWindow::OpenModelDialog() {
  const QString dir = QFileDialog::getExistingDirectory(this, "Open a reconstruction folder");
  if (!dir.isEmpty()) OpenModelFolder(dir.toStdString());
}

void MainWindow::OpenCloudDialog() {
  const QString file = QFileDialog::getOpenFileName(
      this, "Open a cloud", "", "Clouds (*.ply *.las *.csv *.txt *.xyz *.asc *.pts)");
  if (!file.isEmpty()) OpenCloud(file.toStdString());
}

void MainWindow::ShowCamera(int index) {
  const auto& snapshot = sparse_->shown();
  if (!snapshot || index < 0 || static_cast<size_t>(index) >= snapshot->cameras.size()) return;
  const ModelSnapshot::CameraView& view = snapshot->cameras[static_cast<size_t>(index)];
  // Mean reprojection error of the points the camera sees.
  double sum = 0;
  size_t count = 0;
  for (const auto& point : snapshot->points) {
    if (std::binary_search(point.images.begin(), point.images.end(), view.image_id)) {
      sum += point.error;
      ++count;
    }
  }
  QString device = QString::number(view.device_id);
  if (const auto it = snapshot->devices.find(view.device_id); it != snapshot->devices.end()) {
    device = QString::fromStdString(it->second.DisplayName());
  }
  QString params;
  for (const double p : view.camera.params) params += QString::number(p, 'g', 6) + " ";
  const Eigen::Vector3d centre = view.cam_from_world.Inverse().translation;
  inspector_text_->setText(
      QString("<b>Camera %1</b><br>%2<br>Device: %3, session %4<br>%5x%6, %7<br>params: %8"
              "<br>centre: %9 %10 %11<br>%12 points, mean reprojection error %13 px")
          .arg(view.image_id)
          .arg(QString::fromStdString(view.name).toHtmlEscaped())
          .arg(device.toHtmlEscaped())
          .arg(view.session_id)
          .arg(view.camera.width)
          .arg(view.camera.height)
          .arg(QString::fromStdString(CameraModelName(view.camera.model_id)))
          .arg(params)
          .arg(centre.x(), 0, 'f', 3)
          .arg(centre.y(), 0, 'f', 3)
          .arg(centre.z(), 0, 'f', 3)
          .arg(count)
          .arg(count ? sum / count : 0.0, 0, 'f', 3));
  // The picture is found and decoded on the controller's reader thread; a later click
  // supersedes it.
  const uint64_t request = ++picture_request_;
  inspector_image_->setText("(loading the image)");
  std::vector<fs::path> candidates;
  if (current_job_ == 0 && !model_dir_.empty()) {
    candidates = {model_dir_ / "images" / view.name, model_dir_ / view.name};
  }
  controller_->FetchPicture(current_job_, view.name, std::move(candidates), QSize(320, 240),
                            [this, request](const QImage& picture) {
                              if (request != picture_request_) return;
                              if (picture.isNull()) {
                                inspector_image_->setText("(image not available)");
                              } else {
                                inspector_image_->setPixmap(QPixmap::fromImage(picture));
                              }
                              emit inspectorPictureShown(!picture.isNull());
                            });
}

void MainWindow::ShowPoint(int index) {
  const auto& snapshot = sparse_->shown();
  if (!snapshot || index < 0 || static_cast<size_t>(index) >= snapshot->points.size()) return;
  const ModelSnapshot::PointView& point = snapshot->points[static_cast<size_t>(index)];
  QStringList images;
  for (const image_t id : point.images) {
    QString name = QString::number(id);
    for (const auto& camera : snapshot->cameras) {
      if (camera.image_id == id) name = QString::fromStdString(camera.name);
    }
    images << name.toHtmlEscaped();
  }
  QStringList devices;
  for (const device_t id : point.devices) {
    const auto it = snapshot->devices.find(id);
    devices << (it != snapshot->devices.end() ? QString::fromStdString(it->second.DisplayName())
                                              : QString::number(id))
                   .toHtmlEscaped();
  }
  ++picture_request_;  // A picture still being read is not for this.
  inspector_image_->clear();
  inspector_text_->setText(
      QString("<b>Point %1</b><br>xyz: %2 %3 %4<br>RGB: %5 %6 %7<br>track: %8 observations, "
              "mean reprojection error %9 px<br>devices: %10<br>images: %11")
          .arg(point.id)
          .arg(point.xyz.x(), 0, 'f', 3)
          .arg(point.xyz.y(), 0, 'f', 3)
          .arg(point.xyz.z(), 0, 'f', 3)
          .arg(point.color[0])
          .arg(point.color[1])
          .arg(point.color[2])
          .arg(point.track_length)
          .arg(point.error, 0, 'f', 3)
          .arg(devices.join(", "))
          .arg(images.join(", ")));
}

void MainWindow::AddTaskRow(int task, const QString& title) {
  auto* row = new QWidget(this);
  auto* layout = new QVBoxLayout(row);
  layout->setContentsMargins(0, 0, 0, 4);
  auto* top = new QHBoxLayout();
  auto* label = new QLabel(title, row);
  auto* cancel = new QPushButton("Cancel", row);
  top->addWidget(label, 1);
  top->addWidget(cancel);
  auto* bar = new QProgressBar(row);
  bar->setRange(0, 0);  // Busy until the first figures.
  auto* text = new QLabel(row);
  layout->addLayout(top);
  layout->addWidget(bar);
  layout->addWidget(text);
  tasks_layout_->insertWidget(tasks_layout_->count() - 1, row);
  connect(cancel, &QPushButton::clicked, this, [this, task, cancel] {
    cancel->setEnabled(false);
    controller_->Cancel(task);
  });
  task_rows_[task] = {row, text, bar};
}

void MainWindow::UpdateTaskRow(int task, int done, int total, const QString& text) {
  const auto it = task_rows_.find(task);
  if (it == task_rows_.end()) return;
  if (total > 0) {
    it->second.bar->setRange(0, total);
    it->second.bar->setValue(std::min(done, total));
  }
  if (!text.isEmpty()) it->second.text->setText(text);
}

void MainWindow::FinishTaskRow(int task, const QString& error) {
  const auto it = task_rows_.find(task);
  if (it == task_rows_.end()) return;
  const TaskRow row = it->second;
  task_rows_.erase(it);
  if (!error.isEmpty()) ShowError("Task failed", error);
  row.bar->setRange(0, 1);
  row.bar->setValue(1);
  row.text->setText(error.isEmpty() ? "done" : error);
  QTimer::singleShot(5000, row.row, &QObject::deleteLater);
  if (current_job_ != 0) sparse_->SetSnapshot(controller_->Snapshot(current_job_));
}

void MainWindow::StartDemo() {
  if (!controller_->is_open()) {
    demo_pending_ = true;
    return;
  }
  if (!controller_->serving()) {
    demo_pending_ = true;
    controller_->StartServer(options_.server);
    return;
  }
  try {
    controller_->RunDemo();
    spdlog::info("demo: three virtual phones stream into job 'demo' through {}",
                 controller_->loopback_url().toStdString());
  } catch (const std::exception& error) {
    ShowError("Cannot run the demo", error.what());
  }
}

void MainWindow::AddLocalPhone(bool folder) {
  const QString source =
      folder ? QFileDialog::getExistingDirectory(this, "Image folder of a phone")
             : QFileDialog::getOpenFileName(this, "Video of a phone", "",
                                            "Videos (*.mp4 *.mov *.avi *.mkv);;All files (*)");
  if (source.isEmpty()) return;
  bool ok = false;
  QString job;
  for (const hub::Job& j : controller_->Jobs()) {
    if (j.id == current_job_) job = QString::fromStdString(j.name);
  }
  job = QInputDialog::getText(this, "Local phone", "Job", QLineEdit::Normal,
                              job.isEmpty() ? "survey" : job, &ok);
  if (!ok || job.isEmpty()) return;
  const QString device = QInputDialog::getText(this, "Local phone", "Device (MAKE MODEL OS)",
                                               QLineEdit::Normal, "Local Phone Desktop", &ok);
  if (!ok) return;
  try {
    controller_->AddLocalPhone(source.toStdString(), job, device);
  } catch (const std::exception& error) {
    ShowError("Cannot add the phone", error.what());
  }
}

void MainWindow::ExportModel() {
  if (current_job_ == 0) {
    ShowError("Export", "open a job of the hub first (the jobs dock)");
    return;
  }
  QString filter;
  const QString path = QFileDialog::getSaveFileName(
      this, "Export the model", "",
      "COLMAP binary model (folder) (*);;COLMAP text model (folder) (*);;PLY cloud (*.ply)",
      &filter);
  if (path.isEmpty()) return;
  const hub::ExportFormat format = filter.startsWith("PLY") ? hub::ExportFormat::kPly
                                   : filter.startsWith("COLMAP text")
                                       ? hub::ExportFormat::kColmapText
                                       : hub::ExportFormat::kColmapBinary;
  try {
    controller_->Export(current_job_, format, path.toStdString());
  } catch (const std::exception& error) {
    ShowError("Export", error.what());
  }
}

void MainWindow::AddUserDialog() {
  bool ok = false;
  const QString name = QInputDialog::getText(this, "Add user", "Name", QLineEdit::Normal, "", &ok);
  if (!ok || name.isEmpty()) return;
  const QString password = QInputDialog::getText(
      this, "Add user", "Password (8 or more characters)", QLineEdit::Password, "", &ok);
  if (!ok) return;
  try {
    controller_->AddUser(name, password, "");
  } catch (const std::exception& error) {
    ShowError("Cannot add the user", error.what());
  }
}

void MainWindow::closeEvent(QCloseEvent* event) {
  if (options_.remember) {
    QSettings settings;
    settings.setValue("window/geometry", saveGeometry());
    settings.setValue("window/state", saveState());
    settings.setValue("hub/listen", options_.server.listen);
    settings.setValue("hub/tls", options_.server.tls);
    settings.setValue("view/coloring", coloring_->currentIndex());
  }
  event->accept();
}

}  // namespace piazza::ui
