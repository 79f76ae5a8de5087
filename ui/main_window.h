#pragma once
// The desktop hub's main window: the Sparse and Dense panes in the centre; docks for the hub
// (URL, certificate fingerprint, QR code to join), jobs and devices, the inspector, the log
// and the progress of running work (each with a cancel button). Every action has a CLI twin
// (see docs/architecture.md) and calls the same services through HubController.

#include <QMainWindow>
#include <QPointer>

#include <Eigen/Core>

#include <filesystem>
#include <map>
#include <memory>
#include <vector>

#include "ui/hub_controller.h"

class QComboBox;
class QSplitter;
class QLabel;
class QListWidget;
class QPlainTextEdit;
class QTableWidget;
class QTabWidget;
class QTimer;
class QVBoxLayout;
class QProgressBar;
class QAction;
class QMenu;

namespace piazza::ui {

class DensePane;
class DeviationHistogram;
class DeviationPane;
class SparsePane;

struct MainWindowOptions {
  std::filesystem::path data_dir;
  ServerSettings server;
  bool listen_given = false;        // server.listen was given: it wins over the saved address.
  bool start_server = false;        // Start the hub's server once the data folder is open.
  bool demo = false;                // Run the demo once the server is up (starts it if needed).
  std::filesystem::path model_dir;  // A reconstruction folder (COLMAP model) to show.
  std::filesystem::path cloud;      // A cloud (PLY, LAS, text) for the Dense pane.
  std::filesystem::path reference;  // A reference survey beside it (alignment pairs).
  std::filesystem::path deviation;  // An M3C2 result for the Deviation pane.
  bool remember = true;             // Read and write QSettings (tests turn it off).
  // Longer side of the images depth maps are computed on (the hub's runs and Dense >
  // Densify), pixels.
  int dense_max_image_size = 1600;
};

class MainWindow : public QMainWindow {
  Q_OBJECT

 public:
  explicit MainWindow(MainWindowOptions options, QWidget* parent = nullptr);
  ~MainWindow() override;

  HubController& controller() { return *controller_; }
  SparsePane& sparse() { return *sparse_; }
  DensePane& dense() { return *dense_; }
  // The reference survey, beside the Dense pane in the Dense tab (hidden until one is
  // opened): clicks there pick the reference half of each alignment pair.
  DensePane& reference() { return *reference_; }
  DeviationPane& deviation() { return *deviation_; }
  DeviationHistogram& histogram() { return *histogram_; }
  QTableWidget& devices() { return *devices_; }
  QLabel& inspector_image() { return *inspector_image_; }
  QListWidget& jobs() { return *jobs_; }
  // The job shown in the Sparse pane (0: none, or a folder's model).
  hub::row_t current_job() const { return current_job_; }
  void ShowJob(hub::row_t job_id);
  // Shows a reconstruction folder (COLMAP model in DIR or DIR/sparse).
  // Starts reading the COLMAP model in DIR, DIR/sparse or DIR/sparse/0 on the controller's
  // worker (false, with an error shown, when there is none); modelOpened follows once it is
  // shown.
  bool OpenModelFolder(const std::filesystem::path& dir);
  void OpenCloud(const std::filesystem::path& file);
  void OpenReference(const std::filesystem::path& file);
  // Dense > Densify: the current job through the hub, else the opened reconstruction
  // folder (its images under FOLDER/images or FOLDER; the workspace in FOLDER/dense). The
  // Dense pane shows the cloud when it is done. Returns the task id, or 0 with nothing open.
  int Densify();
  // Dense > Open mesh: a PLY mesh shown shaded in the Dense pane; false (with a message) when
  // it cannot be read.
  bool OpenMesh(const std::filesystem::path& path);
  // Shows an M3C2 result (as `piazza compare` writes it) in the Deviation pane.
  void OpenDeviationMap(const std::filesystem::path& file);
  // Alignment pairs picked so far (cloud point, reference point), complete pairs only.
  size_t NumPickedPairs() const;
  // Writes the picked pairs as `piazza align --pairs` reads them; throws with < 3 pairs.
  void WritePickedPairs(const std::filesystem::path& file) const;
  // Runs M3C2 in a task (Compare > M3C2 distances...); the result opens when written.
  // Statistical outlier removal of the Dense pane's kept points in a task (the pane's kept
  // set changes when it is done); with `preview`, on an evenly spread subsample of at most
  // 250 000 kept points whose outliers are only selected, for a quick look.
  int RunSor(int k, double n_sigma, bool preview);
  int CompareClouds(const std::filesystem::path& reference, const std::filesystem::path& compared,
                    const M3c2Options& options, double core_spacing,
                    const std::filesystem::path& output);
  void AppendLog(const QString& line);

 signals:
  void devicesRefreshed(int rows);
  void modelOpened(const QString& dir);
  // The Inspector's picture of the camera last clicked is in (false: it has none).
  void inspectorPictureShown(bool found);

 protected:
  void closeEvent(QCloseEvent* event) override;

 private:
  void BuildActions();
  void BuildDocks();
  void OnOpened();
  void OnServerStarted(const QString& url, const QString& fingerprint);
  void ShowJoinLink();  // The Hub dock's text and QR code: a capture link into the current job.
  void OnServerStopped();
  void OnHubEvent(qint64 job, const QString& type, const QString& json);
  void RefreshJobs();
  // The Devices dock for a model opened from a folder: its calibration groups.
  void ShowOpenedModel(const std::filesystem::path& dir, const std::filesystem::path& model,
                       const Reconstruction& reconstruction);
  void ShowCalibrationGroups(const ModelSnapshot& model);
  void RefreshDevices();
  void ShowDeviceRows(const std::vector<DeviceRow>& rows);
  void ShowCamera(int index);
  void ShowPoint(int index);
  void AddTaskRow(int task, const QString& title);
  void UpdateTaskRow(int task, int done, int total, const QString& text);
  void FinishTaskRow(int task, const QString& error);
  void StartDemo();
  void AddLocalPhone(bool folder);
  void ExportModel();
  void AddUserDialog();
  void OpenModelDialog();
  void ReconstructFolderDialog();
  void OpenCloudDialog();
  void CompareDialog();
  void AlignDialog();
  void BuildPairsDock();
  void OnDensePointPicked(qulonglong index, double x, double y, double z);
  void OnReferencePointPicked(qulonglong index, double x, double y, double z);
  void RefreshPairs();  // The pairs table and the numbered markers in both panes.
  // The Inspector shows a clicked point of a cloud (what: "Point", "Reference point").
  void ShowCloudPoint(const char* what, const DensePane& pane, qulonglong index,
                      const Eigen::Vector3d& p);
  void BuildCleanupActions(QMenu* menu);
  void SorDialog();
  void CropDialog();
  void ExportCleanedCloud();
  void ShowDeviationPoint(int index);
  void ShowError(const QString& what, const QString& message);

  MainWindowOptions options_;
  std::unique_ptr<HubController> controller_;
  SparsePane* sparse_ = nullptr;
  DensePane* dense_ = nullptr;
  DensePane* reference_ = nullptr;
  QSplitter* dense_split_ = nullptr;  // The Dense tab: the cloud, then the reference.
  DeviationPane* deviation_ = nullptr;
  DeviationHistogram* histogram_ = nullptr;
  QLabel* deviation_summary_ = nullptr;
  // Alignment pairs picked in the Dense pane: cloud points and reference points, in order.
  QTableWidget* pairs_table_ = nullptr;
  QComboBox* pick_target_ = nullptr;  // What a click in the Dense (left) pane adds.
  std::vector<Eigen::Vector3d> picked_cloud_, picked_reference_;
  std::vector<bool> pick_order_;  // Per pick, in order: true for a reference point.
  uint64_t cloud_picked_on_ = 0;  // The Dense pane's cloud_serial() of the cloud points.
  // The pane and cloud the reference points were picked on (the left pane, one at a time).
  std::pair<const DensePane*, uint64_t> reference_picked_on_{nullptr, 0};
  QTabWidget* tabs_ = nullptr;
  QListWidget* jobs_ = nullptr;
  QTableWidget* devices_ = nullptr;
  QLabel* hub_status_ = nullptr;
  QLabel* qr_ = nullptr;
  QLabel* inspector_image_ = nullptr;
  QLabel* inspector_text_ = nullptr;
  uint64_t picture_request_ = 0;  // The ShowCamera whose picture the Inspector waits for.
  QPlainTextEdit* log_ = nullptr;
  QVBoxLayout* tasks_layout_ = nullptr;
  QComboBox* coloring_ = nullptr;
  QLabel* model_status_ = nullptr;
  QAction* live_dense_action_ = nullptr;
  QAction* start_action_ = nullptr;
  QAction* stop_action_ = nullptr;
  QTimer* devices_timer_ = nullptr;
  bool devices_reading_ = false, devices_again_ = false;  // RefreshDevices in flight.
  struct TaskRow {
    QWidget* row;
    QLabel* text;
    QProgressBar* bar;
  };
  std::map<int, TaskRow> task_rows_;
  hub::row_t current_job_ = 0;
  std::filesystem::path model_dir_;  // The folder shown when current_job_ is 0.
  bool demo_pending_ = false;
  std::shared_ptr<void> log_sink_;
};

}  // namespace piazza::ui
