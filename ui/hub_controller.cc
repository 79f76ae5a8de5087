#include "ui/hub_controller.h"

#include "core/dense/densify.h"
#include "core/scene/colmap_io.h"

#include <arpa/inet.h>
#include <ifaddrs.h>
#include <netinet/in.h>
#include <unistd.h>

#include <QMetaObject>

#include <algorithm>

#include "core/compare/cloud_io.h"
#include "core/compare/workflows.h"
#include "core/dense/densify.h"
#include "core/scene/colmap_io.h"
#include "core/sfm/folder_reconstruction.h"
#include "core/synthetic/dataset.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "net/demo.h"
#include "net/phone_client.h"
#include "net/server.h"
#include "net/tls.h"

namespace piazza::ui {
namespace fs = std::filesystem;

namespace {

// The first IPv4 address of a running, non-loopback interface: what a phone on the LAN uses.
std::string LanAddress() {
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) != 0) return "";
  std::string found;
  for (ifaddrs* entry = list; entry != nullptr && found.empty(); entry = entry->ifa_next) {
    if (entry->ifa_addr == nullptr || entry->ifa_addr->sa_family != AF_INET) continue;
    char text[INET_ADDRSTRLEN] = {};
    const auto* address = reinterpret_cast<const sockaddr_in*>(entry->ifa_addr);
    inet_ntop(AF_INET, &address->sin_addr, text, sizeof text);
    if (std::string(text).rfind("127.", 0) != 0) found = text;
  }
  freeifaddrs(list);
  return found;
}

std::pair<std::string, uint16_t> SplitListen(const QString& listen) {
  const int colon = listen.lastIndexOf(':');
  bool ok = false;
  const int port = colon >= 0 ? listen.mid(colon + 1).toInt(&ok) : 0;
  if (colon <= 0 || !ok || port < 0 || port > 65535) {
    throw std::invalid_argument("'" + listen.toStdString() +
                                "' is not ADDRESS:PORT, e.g. 0.0.0.0:8080");
  }
  return {listen.left(colon).toStdString(), static_cast<uint16_t>(port)};
}

}  // namespace

HubController::HubController(fs::path data_dir, QObject* parent)
    : QObject(parent), data_dir_(std::move(data_dir)) {}

HubController::~HubController() {
  if (opener_.joinable()) opener_.join();
  if (reader_.joinable()) {  // Reads still queued are dropped; the one running ends first.
    {
      std::lock_guard lock(reader_mutex_);
      reader_stop_ = true;
      reader_queue_.clear();
    }
    reader_wake_.notify_all();
    reader_.join();
  }
  AdoptOpenedHub();
  std::vector<int> ids;
  {
    std::lock_guard lock(tasks_mutex_);
    for (const auto& [id, task] : tasks_) ids.push_back(id);
  }
  for (const int id : ids) Cancel(id);
  for (const int id : ids) JoinTask(id);
  StopServer();
  if (stopper_.joinable()) stopper_.join();  // The server refers to the hub.
  if (hub_) {
    hub_->events().Unsubscribe(subscription_);
    hub_->Stop();
  }
}

void HubController::Open() {
  if (hub_ || opener_.joinable()) return;
  // Opening resumes every job from its checkpoint: not on the GUI thread.
  opener_ = std::thread([this] {
    try {
      EnsureDirectory(data_dir_);
      hub::HubOptions options;
      options.data_dir = data_dir_;
      options.live_dense = live_dense_;
      options.dense.max_image_size = dense_max_image_size_;
      auto hub = std::make_unique<hub::Hub>(options);
      hub::LocalAccount account;
      try {
        account = hub->EnsureLocalAccount();  // Argon2id when new: not on the GUI thread.
      } catch (...) {
        hub->Stop();
        throw;
      }
      {
        std::lock_guard lock(opened_mutex_);
        opened_ = std::move(hub);
        opened_account_ = std::move(account);
      }
      QMetaObject::invokeMethod(
          this,
          [this] {
            if (opener_.joinable()) opener_.join();
            AdoptOpenedHub();
          },
          Qt::QueuedConnection);
    } catch (const std::exception& error) {
      const QString message = QString::fromStdString(error.what());
      QMetaObject::invokeMethod(
          this,
          [this, message] {
            if (opener_.joinable()) opener_.join();
            emit openFailed(message);
          },
          Qt::QueuedConnection);
    }
  });
}

void HubController::AdoptOpenedHub() {
  {
    std::lock_guard lock(opened_mutex_);
    if (!opened_) return;
    hub_ = std::move(opened_);
    account_ = std::move(opened_account_);
  }
  // Handlers run on the publishing thread: only queue.
  subscription_ = hub_->events().Subscribe(0, [this](const hub::HubEvent& event) {
    const qint64 job = event.job_id;
    const QString type = QString::fromStdString(event.type);
    const QString json = QString::fromStdString(event.ToJson());
    QMetaObject::invokeMethod(
        this, [this, job, type, json] { emit hubEvent(job, type, json); }, Qt::QueuedConnection);
  });
  if (hub_->LiveDense() != live_dense_) hub_->SetLiveDense(live_dense_);  // Toggled meanwhile.
  spdlog::info("data folder {} open: {} jobs", data_dir_.string(), hub_->AllJobs().size());
  emit opened();
}

void HubController::StartServer(const ServerSettings& settings) {
  if (!hub_ || server_) return;
  if (stopper_.joinable()) {  // The last one is still stopping (its port may be bound).
    emit serverFailed("the hub is still stopping; start it again in a moment");
    return;
  }
  try {
    const auto [address, port] = SplitListen(settings.listen);
    net::ServerOptions options;
    options.address = address;
    options.port = port;
    options.max_request_bytes = hub_->options().max_upload_bytes + (256u << 10);
    std::string fingerprint;
    if (settings.tls) {
      char hostname[256] = {};
      ::gethostname(hostname, sizeof hostname - 1);
      std::vector<std::string> hosts = {address, "127.0.0.1", "localhost", hostname};
      if (const std::string lan = LanAddress(); !lan.empty()) hosts.push_back(lan);
      const net::TlsFiles files = net::EnsureSelfSignedCertificate(data_dir_ / "tls", hosts);
      options.tls_certificate_file = files.certificate;
      options.tls_key_file = files.key;
      fingerprint = files.fingerprint;
    }
    auto server = std::make_unique<net::HubServer>(*hub_, options);
    server->Start();
    const QString scheme = settings.tls ? "https" : "http";
    const QString port_text = QString::number(server->port());
    std::string host = address;
    if (host == "0.0.0.0" || host.empty()) {
      host = LanAddress();
      if (host.empty()) host = "127.0.0.1";
    }
    url_ = scheme + "://" + QString::fromStdString(host) + ":" + port_text;
    loopback_url_ = (address == "0.0.0.0" || address == "127.0.0.1")
                        ? scheme + "://127.0.0.1:" + port_text
                        : url_;
    fingerprint_ = QString::fromStdString(fingerprint);
    server_ = std::move(server);
    emit serverStarted(url_, fingerprint_);
  } catch (const std::exception& error) {
    spdlog::error("cannot start the hub: {}", error.what());
    emit serverFailed(QString::fromStdString(error.what()));
  }
}

void HubController::StopServer() {
  if (!server_ || stopper_.joinable()) return;
  url_.clear();
  loopback_url_.clear();
  fingerprint_.clear();
  // Stopping waits for the requests in flight (at most the drain time): not on the GUI
  // thread. serverStopped comes once it is done.
  stopper_ = std::thread([this, server = std::move(server_)]() mutable {
    server->Stop();
    server.reset();
    QMetaObject::invokeMethod(
        this,
        [this] {
          if (stopper_.joinable()) stopper_.join();
          emit serverStopped();
        },
        Qt::QueuedConnection);
  });
}

std::string HubController::NewCaptureLink(hub::row_t job_id) {
  if (!hub_) throw hub::HubError(hub::ErrorKind::kNotFound, "no data folder is open");
  return hub_->CreateJoinLink(hub_->OwnerOf(job_id), job_id, hub::JoinKind::kCapture, 24 * 3600.0)
      .path;
}

std::vector<hub::Job> HubController::Jobs() const {
  return hub_ ? hub_->AllJobs() : std::vector<hub::Job>{};
}

std::vector<DeviceRow> HubController::Devices(hub::row_t job_id) const {
  std::vector<DeviceRow> rows;
  if (!hub_) return rows;
  // One query (devices, their accounts and counts joined in SQL): the GUI thread never reads
  // every frame row of a large job, nor a device and an account per row.
  for (const hub::DeviceActivity& activity : hub_->DevicesOf(job_id)) {
    DeviceRow row;
    row.device = activity.device;
    row.account = QString::fromStdString(activity.account);
    row.received = activity.frames.total;
    row.registered = activity.frames.registered;
    row.failed = activity.frames.failed;
    row.last_seen = activity.frames.last_received;
    rows.push_back(row);
  }
  return rows;
}

void HubController::FetchDevices(hub::row_t job_id,
                                 std::function<void(std::vector<DeviceRow>)> done) {
  Read([this, job_id, done = std::move(done)] {
    std::vector<DeviceRow> rows;
    try {
      rows = Devices(job_id);
    } catch (const std::exception& error) {  // The dock stays as it was; the log says why.
      spdlog::warn("devices of job {}: {}", job_id, error.what());
      return;
    }
    QMetaObject::invokeMethod(
        this, [done, rows = std::move(rows)]() mutable { done(std::move(rows)); },
        Qt::QueuedConnection);
  });
}

void HubController::Read(std::function<void()> work) {
  std::lock_guard lock(reader_mutex_);
  if (reader_stop_) return;
  reader_queue_.push_back(std::move(work));
  if (!reader_.joinable()) {
    reader_ = std::thread([this] {
      std::unique_lock waiting(reader_mutex_);
      while (true) {
        reader_wake_.wait(waiting, [this] { return reader_stop_ || !reader_queue_.empty(); });
        if (reader_stop_) return;
        std::function<void()> next = std::move(reader_queue_.front());
        reader_queue_.pop_front();
        waiting.unlock();
        next();
        waiting.lock();
      }
    });
  }
  reader_wake_.notify_one();
}

std::shared_ptr<const ModelSnapshot> HubController::Snapshot(hub::row_t job_id) const {
  return hub_ ? hub_->LatestSnapshot(job_id) : nullptr;
}

hub::RuntimeStatus HubController::Status(hub::row_t job_id) const {
  return hub_ ? hub_->StatusOf(job_id) : hub::RuntimeStatus{};
}

fs::path HubController::ImageFile(hub::row_t job_id, const std::string& engine_name) const {
  return hub_ ? hub_->FrameImageFile(job_id, engine_name) : fs::path();
}

void HubController::FetchPicture(hub::row_t job_id, const std::string& engine_name,
                                 std::vector<fs::path> candidates, QSize fit,
                                 std::function<void(QImage)> done) {
  Read(
      [this, job_id, engine_name, candidates = std::move(candidates), fit, done = std::move(done)] {
        fs::path file;
        try {
          if (job_id != 0) {
            file = ImageFile(job_id, engine_name);
          } else {
            for (const fs::path& candidate : candidates) {
              std::error_code ignored;
              if (fs::is_regular_file(candidate, ignored)) {
                file = candidate;
                break;
              }
            }
          }
        } catch (const std::exception& error) {  // The Inspector says the image is not available.
          spdlog::warn("image {} of job {}: {}", engine_name, job_id, error.what());
        }
        QImage picture;
        if (!file.empty()) {
          // QImage (unlike QPixmap) may be made off the GUI thread.
          picture = QImage(QString::fromStdString(file.string()));
          if (!picture.isNull()) {
            picture = picture.scaled(fit, Qt::KeepAspectRatio, Qt::SmoothTransformation);
          }
        }
        QMetaObject::invokeMethod(
            this, [done, picture = std::move(picture)]() mutable { done(std::move(picture)); },
            Qt::QueuedConnection);
      });
}

hub::Job HubController::CreateJob(const QString& name) {
  if (!hub_) throw std::runtime_error("the data folder is not open");
  hub::Job job = hub_->CreateJob(account_.user, name.toStdString());
  emit jobsChanged();
  return job;
}

void HubController::AddUser(const QString& name, const QString& password, const QString& email) {
  if (!hub_) throw std::runtime_error("the data folder is not open");
  hub_->AddUser(name.toStdString(), password.toStdString(), email.toStdString());
  spdlog::info("account '{}' added", name.toStdString());
}

int HubController::StartTask(const QString& title, Work work, std::function<void()> on_cancel) {
  std::unique_lock lock(tasks_mutex_);
  const int id = next_task_++;
  auto task = std::make_unique<Task>();
  task->on_cancel = std::move(on_cancel);
  Task* raw = task.get();
  tasks_.emplace(id, std::move(task));
  lock.unlock();
  // Before the thread starts, so the row exists when the first progress arrives; slots may
  // call back into the controller (the lock is released).
  emit taskStarted(id, title);
  std::lock_guard relock(tasks_mutex_);
  raw->thread = std::thread([this, id, raw, work = std::move(work), title] {
    QString error;
    try {
      work(id, *raw);
    } catch (const Cancelled&) {
      error = "cancelled";
    } catch (const std::exception& failure) {
      error = QString::fromStdString(failure.what());
    }
    if (!error.isEmpty()) {
      spdlog::warn("{}: {}", title.toStdString(), error.toStdString());
    }
    QMetaObject::invokeMethod(
        this,
        [this, id, error] {
          JoinTask(id);
          emit taskFinished(id, error);
        },
        Qt::QueuedConnection);
  });
  return id;
}

void HubController::ReportProgress(int task, int done, int total, const QString& text) {
  QMetaObject::invokeMethod(
      this, [this, task, done, total, text] { emit taskProgress(task, done, total, text); },
      Qt::QueuedConnection);
}

void HubController::Cancel(int id) {
  std::lock_guard lock(tasks_mutex_);
  const auto it = tasks_.find(id);
  if (it == tasks_.end()) return;
  it->second->cancel.Cancel();
  std::lock_guard task_lock(it->second->mutex);
  if (it->second->on_cancel) it->second->on_cancel();
}

void HubController::JoinTask(int id) {
  std::unique_ptr<Task> task;
  {
    std::lock_guard lock(tasks_mutex_);
    const auto it = tasks_.find(id);
    if (it == tasks_.end()) return;
    task = std::move(it->second);
    tasks_.erase(it);
  }
  if (task->thread.joinable()) task->thread.join();
}

size_t HubController::NumRunningTasks() const {
  std::lock_guard lock(tasks_mutex_);
  return tasks_.size();
}

int HubController::AddLocalPhone(const fs::path& source, const QString& job,
                                 const QString& device) {
  if (!hub_ || !server_)
    throw std::runtime_error("start the hub first: local phones go through it");
  net::PhoneOptions options;
  options.hub = loopback_url_.toStdString();
  options.user = account_.user.name;
  options.password = account_.password;
  options.fingerprint = fingerprint_.toStdString();
  options.job = job.toStdString();
  options.device = device.toStdString();
  if (!fs::exists(source)) throw IoError(source, "does not exist");
  (fs::is_directory(source) ? options.images : options.video) = source;
  net::PhoneClient::SplitDevice(options.device);  // Throws for a malformed device.
  const QString title =
      "Phone " + device + ": " + QString::fromStdString(source.filename().string());
  return StartTask(title, [this, options](int id, Task& task) {
    net::PhoneClient phone(options, [this, id](const net::PhoneProgress& progress) {
      ReportProgress(id, static_cast<int>(progress.registered), static_cast<int>(progress.sent),
                     QString::fromStdString(progress.message));
    });
    {
      std::lock_guard lock(task.mutex);
      task.on_cancel = [&phone] { phone.Cancel(); };
    }
    if (task.cancel.IsCancelled()) phone.Cancel();
    try {
      phone.Run();
    } catch (...) {
      std::lock_guard lock(task.mutex);
      task.on_cancel = nullptr;
      throw;
    }
    std::lock_guard lock(task.mutex);
    task.on_cancel = nullptr;
  });
}

int HubController::RunDemo() {
  if (!hub_ || !server_)
    throw std::runtime_error("start the hub first: the demo phones go through it");
  net::DemoOptions options;
  options.hub_url = loopback_url_.toStdString();
  options.user = account_.user.name;
  options.password = account_.password;
  options.fingerprint = fingerprint_.toStdString();
  options.scene_dir = data_dir_ / "demo";
  options.realtime = true;  // Frames trickle in as they would from phones filming.
  options.fps = 2.0;
  return StartTask("Demo: three virtual phones", [this, options](int id, Task& task) {
    ReportProgress(id, 0, 0, "rendering the demo scene");
    const Progress render(
        [this, id](const ProgressEvent& event) {
          ReportProgress(id, static_cast<int>(event.done), static_cast<int>(event.total),
                         QString::fromStdString("rendering: " + event.stage));
        },
        task.cancel);
    synthetic::EnsureDemoScene(options.scene_dir, render);
    std::mutex mutex;
    std::vector<net::PhoneProgress> phones(3);
    net::StreamDemoPhones(
        options,
        [&](size_t phone, const net::PhoneProgress& progress) {
          std::lock_guard lock(mutex);
          if (phone >= phones.size()) phones.resize(phone + 1);
          phones[phone] = progress;
          size_t sent = 0, registered = 0;
          for (const auto& p : phones) {
            sent += p.sent;
            registered += p.registered;
          }
          ReportProgress(id, static_cast<int>(registered), static_cast<int>(sent),
                         QString("%1 frames sent, %2 registered").arg(sent).arg(registered));
        },
        task.cancel);
  });
}

int HubController::Export(hub::row_t job_id, hub::ExportFormat format, const fs::path& path) {
  if (!hub_) throw std::runtime_error("no data folder open");
  return StartTask("Export to " + QString::fromStdString(path.filename().string()),
                   [this, job_id, format, path](int id, Task&) {
                     ReportProgress(id, 0, 0, "writing");
                     // As the API exports it (a dense cloud too), in the owner's name.
                     hub_->Export(hub_->OwnerOf(job_id), job_id, format, path);
                     ReportProgress(id, 1, 1, "written");
                   });
}

int HubController::DensifyFolder(const fs::path& model, const std::vector<fs::path>& image_roots,
                                 const fs::path& workspace) {
  return StartTask(
      "Densify " + QString::fromStdString(workspace.parent_path().filename().string()),
      [this, model, image_roots, workspace, max_image_size = dense_max_image_size_](int id,
                                                                                    Task& task) {
        const Reconstruction reconstruction = ReadColmapModel(model);
        // The first root that holds the model's first registered image.
        fs::path images_root;
        std::string tried;
        for (const auto& [image_id, image] : reconstruction.Images()) {
          if (!image.registered) continue;
          for (const fs::path& root : image_roots) {
            if (fs::exists(root / image.name)) {
              images_root = root;
              break;
            }
            tried += (tried.empty() ? "" : ", ") + root.string();
          }
          if (images_root.empty()) {
            throw std::runtime_error("the model's images (e.g. " + image.name + ") are not under " +
                                     tried + "; run `piazza dense --images FOLDER` instead");
          }
          break;
        }
        dense::DenseOptions dense_options;
        dense_options.max_image_size = max_image_size;
        const dense::DenseSummary summary = dense::Densify(reconstruction, images_root, workspace,
                                                           dense_options, TaskProgress(id, task));
        const QString cloud = QString::fromStdString(summary.cloud.string());
        const QString text = QString("%1 points from %2 of %3 views")
                                 .arg(summary.num_points)
                                 .arg(summary.num_depth_maps)
                                 .arg(summary.num_views);
        QMetaObject::invokeMethod(
            this, [this, cloud, text] { emit densified(cloud, text); }, Qt::QueuedConnection);
      });
}

void HubController::SetLiveDense(bool on) {
  live_dense_ = on;
  if (hub_) hub_->SetLiveDense(on);
}

fs::path HubController::DenseCloud(hub::row_t job_id) const {
  if (!hub_) return {};
  try {
    return hub_->DenseCloud(account_.user, job_id).first;
  } catch (const hub::HubError&) {
    return {};  // No cloud yet.
  }
}

int HubController::DensifyJob(hub::row_t job_id) {
  if (!hub_) throw std::runtime_error("no data folder open");
  hub::Hub* hub = hub_.get();
  const hub::User user = account_.user;
  return StartTask("Densify job " + QString::number(job_id), [this, hub, user, job_id](int id,
                                                                                       Task& task) {
    hub->StartDense(user, job_id);
    if (hub->LiveDense()) {
      // Live mode: the request wakes the background loop; its cloud comes as an event.
      ReportProgress(id, 1, 1, "live round requested");
      return;
    }
    for (;;) {
      if (task.cancel.IsCancelled()) {
        hub->CancelDense(user, job_id);
        throw Cancelled();
      }
      const hub::DenseStatus status = hub->DenseStatusOf(user, job_id);
      if (!status.running) {
        if (!status.error.empty()) throw std::runtime_error(status.error);
        const auto [cloud, version] = hub->DenseCloud(user, job_id);
        const QString path = QString::fromStdString(cloud.string());
        const QString text = QString("%1 points, model version %2").arg(status.points).arg(version);
        QMetaObject::invokeMethod(
            this, [this, path, text] { emit densified(path, text); }, Qt::QueuedConnection);
        return;
      }
      ReportProgress(id, static_cast<int>(status.done), static_cast<int>(status.total),
                     QString::fromStdString(status.stage));
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  });
}

int HubController::ReadModel(const fs::path& model, ModelRead done) {
  return StartTask("Open " + QString::fromStdString(model.string()),
                   [this, model, done = std::move(done)](int id, Task&) {
                     ReportProgress(id, 0, 0, "reading");
                     try {
                       auto read = std::make_shared<const Reconstruction>(ReadColmapModel(model));
                       QMetaObject::invokeMethod(
                           this, [done, read] { done(read, QString()); }, Qt::QueuedConnection);
                     } catch (const std::exception& error) {
                       const QString message = QString::fromStdString(error.what());
                       QMetaObject::invokeMethod(
                           this, [done, message] { done(nullptr, message); }, Qt::QueuedConnection);
                       throw;
                     }
                     ReportProgress(id, 1, 1, "read");
                   });
}

int HubController::ReconstructFolder(const fs::path& images, const fs::path& output) {
  return StartTask(
      "Reconstruct " + QString::fromStdString(images.filename().string()),
      [this, images, output](int id, Task& task) {
        FolderReconstructionOptions options;
        options.images = {images};
        options.output = output;
        const Progress progress = TaskProgress(id, task);
        const FolderReconstructionSummary summary = ReconstructFolders(
            options,
            [this, id](const FolderFrame& frame) {
              ReportProgress(id, static_cast<int>(frame.index), static_cast<int>(frame.total),
                             QString::fromStdString(frame.name + ": " + frame.status));
            },
            progress);
        spdlog::info("reconstructed {}: {} of {} images, {} points, {:.3f} px", images.string(),
                     summary.images_registered, summary.images_total, summary.points,
                     summary.mean_reprojection_error_px);
        const QString dir = QString::fromStdString(output.string());
        QMetaObject::invokeMethod(
            this, [this, dir] { emit folderReconstructed(dir); }, Qt::QueuedConnection);
      });
}

int HubController::CompareClouds(const fs::path& reference, const fs::path& compared,
                                 const M3c2Options& options, double core_spacing,
                                 const fs::path& output) {
  // Bad parameters and outputs fail here, on the GUI thread, before a task starts.
  options.Check();
  CloudFormatOf(output);  // Throws for an unknown extension.
  M3c2FilesRequest request;
  request.reference = reference;
  request.compared = compared;
  request.output = output;
  request.core_spacing = core_spacing;
  request.options = options;
  return StartTask(
      "Compare " + QString::fromStdString(compared.filename().string()) + " with " +
          QString::fromStdString(reference.filename().string()),
      [this, request](int id, Task& task) {
        const PointCloud result =
            CompareCloudFiles(request, TaskProgress(id, task),
                              [](const std::string& line) { spdlog::info("{}", line); });
        const std::string summary = FormatM3c2Summary(SummarizeM3c2(result));
        spdlog::info("compared {} with {}: {}", request.compared.string(),
                     request.reference.string(), summary.substr(0, summary.find('\n')));
        const QString file = QString::fromStdString(request.output.string());
        const QString text = QString::fromStdString(summary);
        QMetaObject::invokeMethod(
            this, [this, file, text] { emit cloudsCompared(file, text); }, Qt::QueuedConnection);
      });
}

int HubController::AlignClouds(const AlignFilesRequest& request) {
  request.icp.Check();
  CloudFormatOf(request.output);
  return StartTask(
      "Align " + QString::fromStdString(request.cloud.filename().string()) + " to " +
          QString::fromStdString(request.reference.filename().string()),
      [this, request](int id, Task& task) {
        const AlignFilesOutcome outcome =
            AlignCloudFiles(request, TaskProgress(id, task),
                            [](const std::string& line) { spdlog::info("{}", line); });
        spdlog::info("alignment of {}: {}", request.cloud.string(), outcome.result.Summary());
        if (!outcome.written) throw std::runtime_error(outcome.refusal);
        const QString file = QString::fromStdString(request.output.string());
        const QString text =
            QString::fromStdString(outcome.result.Summary() + "\n" +
                                   FormatMatrix(outcome.result.reference_from_cloud.ToMatrix()));
        QMetaObject::invokeMethod(
            this, [this, file, text] { emit cloudsAligned(file, text); }, Qt::QueuedConnection);
      });
}

int HubController::RunTask(const QString& title, std::function<void(const Progress&)> work) {
  return StartTask(
      title, [this, work = std::move(work)](int id, Task& task) { work(TaskProgress(id, task)); });
}

Progress HubController::TaskProgress(int id, Task& task) {
  return Progress(
      [this, id](const ProgressEvent& event) {
        ReportProgress(id, static_cast<int>(event.done), static_cast<int>(event.total),
                       QString::fromStdString(event.stage));
      },
      task.cancel);
}

}  // namespace piazza::ui
