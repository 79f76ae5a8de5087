#pragma once
// The desktop app's link to the hub: it opens the data folder's Hub (the same services as
// `piazza serve`), starts and stops its server, runs local phones and the demo on worker
// threads, and turns the hub's events into queued Qt signals, so the GUI thread never waits
// for the mapper or the network. Long work is a task with progress and a cancel.

#include <QImage>
#include <QObject>
#include <QSize>
#include <QString>

#include <atomic>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>

#include "core/compare/m3c2.h"
#include "core/compare/workflows.h"
#include "core/hub/hub.h"
#include "core/util/progress.h"

namespace piazza::net {
class HubServer;
}

namespace piazza::ui {

struct ServerSettings {
  QString listen = "0.0.0.0:8080";  // ADDRESS:PORT; port 0 picks one.
  bool tls = false;
};

// One row of the devices dock.
struct DeviceRow {
  hub::DeviceRecord device;
  QString account;
  size_t received = 0, registered = 0, failed = 0;
  double last_seen = 0;  // Seconds since the epoch of its latest frame.
};

class HubController : public QObject {
  Q_OBJECT

 public:
  explicit HubController(std::filesystem::path data_dir, QObject* parent = nullptr);
  ~HubController() override;

  // Opens the data folder on a worker thread (resuming every job); emits opened() or failed.
  void Open();
  bool is_open() const { return hub_ != nullptr; }
  hub::Hub* hub() const { return hub_.get(); }
  const hub::LocalAccount& account() const { return account_; }
  const std::filesystem::path& data_dir() const { return data_dir_; }

  // The network server (the hub keeps reconstructing while it is stopped).
  void StartServer(const ServerSettings& settings);  // Emits serverStarted or taskFailed.
  void StopServer();
  bool serving() const { return server_ != nullptr; }
  QString url() const { return url_; }                    // An address phones can reach.
  QString loopback_url() const { return loopback_url_; }  // For local phones.
  QString fingerprint() const { return fingerprint_; }    // Empty without TLS.

  std::vector<hub::Job> Jobs() const;
  // A new capture link (24 h) into the job, acting for its owner: the path and fragment to
  // append to url(). Throws hub::HubError.
  std::string NewCaptureLink(hub::row_t job_id);
  std::vector<DeviceRow> Devices(hub::row_t job_id) const;
  // Devices() on the controller's reader thread (SQLite waits behind uploads' synced commits:
  // not on the GUI thread); `done` runs on the GUI thread with the rows.
  void FetchDevices(hub::row_t job_id, std::function<void(std::vector<DeviceRow>)> done);
  std::shared_ptr<const ModelSnapshot> Snapshot(hub::row_t job_id) const;
  hub::RuntimeStatus Status(hub::row_t job_id) const;
  // The stored image of a camera of the job's snapshot (by engine image name), or empty.
  std::filesystem::path ImageFile(hub::row_t job_id, const std::string& engine_name) const;
  // A camera's picture for the Inspector, found, decoded and scaled to fit `fit` on the reader
  // thread (a phone JPEG takes tens of milliseconds to decode): the job's stored image when
  // job_id is not 0, else the first of `candidates` that is a file. `done` runs on the GUI
  // thread with the picture, or a null QImage when there is none or it cannot be read.
  void FetchPicture(hub::row_t job_id, const std::string& engine_name,
                    std::vector<std::filesystem::path> candidates, QSize fit,
                    std::function<void(QImage)> done);
  // Creates the job for the local account (kConflict when the name is taken).
  hub::Job CreateJob(const QString& name);
  void AddUser(const QString& name, const QString& password, const QString& email);

  // Tasks: each runs on its own thread; Cancel stops it at its next safe point.
  int AddLocalPhone(const std::filesystem::path& source, const QString& job, const QString& device);
  int RunDemo();
  int Export(hub::row_t job_id, hub::ExportFormat format, const std::filesystem::path& path);
  // `piazza reconstruct` in a task (no hub needed): emits folderReconstructed when written.
  int ReconstructFolder(const std::filesystem::path& images, const std::filesystem::path& output);
  // Reads a COLMAP model folder on a task (a large model takes seconds); `done` runs on the
  // GUI thread with the model, or with nullptr and the reason it could not be read.
  using ModelRead = std::function<void(std::shared_ptr<const Reconstruction>, const QString&)>;
  int ReadModel(const std::filesystem::path& model, ModelRead done);
  // `piazza compare` in a task: M3C2 of `compared` against `reference`, core points at
  // `core_spacing` (0: every reference point); writes `output` and emits cloudsCompared.
  int CompareClouds(const std::filesystem::path& reference, const std::filesystem::path& compared,
                    const M3c2Options& options, double core_spacing,
                    const std::filesystem::path& output);
  // `piazza align` in a task: writes request.output only for a verified fit (else the task
  // fails with the reason) and emits cloudsAligned with the summary and the matrix.
  int AlignClouds(const AlignFilesRequest& request);
  // `piazza dense` in a task on the COLMAP model in `model`, its images under the first of
  // `image_roots` that holds them, into `workspace`: emits densified with the cloud.
  int DensifyFolder(const std::filesystem::path& model,
                    const std::vector<std::filesystem::path>& image_roots,
                    const std::filesystem::path& workspace);
  // The job's current model densified by the embedded hub (as POST /jobs/{id}/dense), its
  // progress followed in a task; Cancel stops the hub's run. Emits densified when done.
  int DensifyJob(hub::row_t job_id);
  // Longer side of the images depth maps are computed on, for the hub opened later and for
  // DensifyFolder (piazza serve and piazza dense take it as --dense-max-image-size).
  void SetDenseMaxImageSize(int pixels) { dense_max_image_size_ = pixels; }
  // Live densification of the jobs (piazza serve --live-dense); kept for a hub opened later.
  void SetLiveDense(bool on);
  bool live_dense() const { return live_dense_; }
  // The job's latest dense cloud, or empty when it has none.
  std::filesystem::path DenseCloud(hub::row_t job_id) const;
  // Any other long work of the window (cleanup filters, exports) as a task with a progress
  // row and a Cancel button; `work` runs on the task's thread.
  int RunTask(const QString& title, std::function<void(const Progress&)> work);
  void Cancel(int task);
  size_t NumRunningTasks() const;

 signals:
  void opened();
  void openFailed(const QString& message);
  void serverStarted(const QString& url, const QString& fingerprint);
  void serverStopped();
  void serverFailed(const QString& message);
  // A hub event: its type is one of hub::event_type.
  void hubEvent(qint64 job, const QString& type, const QString& json);
  void jobsChanged();
  void taskStarted(int task, const QString& title);
  void taskProgress(int task, int done, int total, const QString& text);
  void taskFinished(int task, const QString& error);  // Empty error: success.
  void folderReconstructed(const QString& output);
  void cloudsCompared(const QString& output, const QString& summary);
  void cloudsAligned(const QString& output, const QString& summary);
  void densified(const QString& cloud, const QString& summary);

 private:
  struct Task {
    std::thread thread;
    CancelToken cancel;
    std::function<void()> on_cancel;  // e.g. stop a phone client
    std::mutex mutex;
  };
  // A task's work; it may set task.on_cancel (under task.mutex) to stop what it runs.
  using Work = std::function<void(int id, Task& task)>;
  int StartTask(const QString& title, Work work, std::function<void()> on_cancel = {});
  void ReportProgress(int task, int done, int total, const QString& text);
  // A Progress that reports to the task's row and stops at the task's cancel token.
  Progress TaskProgress(int id, Task& task);
  void JoinTask(int task);

  std::filesystem::path data_dir_;
  std::unique_ptr<hub::Hub> hub_;
  hub::LocalAccount account_;
  uint64_t subscription_ = 0;
  std::unique_ptr<net::HubServer> server_;
  QString url_, loopback_url_, fingerprint_;
  // The reader thread: short reads for the GUI (FetchDevices, FetchPicture), one at a time,
  // in order.
  void Read(std::function<void()> work);
  std::thread reader_;
  std::mutex reader_mutex_;
  std::condition_variable reader_wake_;
  std::deque<std::function<void()>> reader_queue_;
  bool reader_stop_ = false;
  std::thread opener_;
  std::mutex opened_mutex_;
  std::unique_ptr<hub::Hub> opened_;  // Handed from the opener thread to the GUI thread.
  hub::LocalAccount opened_account_;  // With it.
  std::thread stopper_;               // Stops the server off the GUI thread.
  void AdoptOpenedHub();
  mutable std::mutex tasks_mutex_;
  std::map<int, std::unique_ptr<Task>> tasks_;
  int next_task_ = 1;
  std::atomic<bool> live_dense_{false};  // Read by the opener thread.
  int dense_max_image_size_ = 1600;      // Set before Open().
};

}  // namespace piazza::ui
