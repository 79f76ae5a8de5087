#include "core/hub/hub.h"

#include <cctype>
#include <chrono>
#include <tuple>

#include "core/hub/export.h"
#include "core/image/codec.h"
#include "core/image/image_header.h"
#include "core/scene/ply_io.h"
#include "core/util/file.h"
#include "core/util/logging.h"

namespace piazza::hub {

bool IsValidClientId(const std::string& id) {
  if (id.empty() || id.size() > 128 || id[0] == '.') return false;
  for (const char c : id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-';
    if (!ok) return false;
  }
  return true;
}

Hub::Hub(HubOptions options)
    : options_(std::move(options)),
      // One hub per data folder: two would overwrite each other's checkpoints. Offline
      // tools (export, user add) do not take it and may run beside a hub.
      lock_((EnsureDirectory(options_.data_dir), options_.start_runtimes)
                ? std::make_unique<FileLock>(options_.data_dir / "hub.lock")
                : nullptr),
      store_(options_.data_dir) {
  live_dense_ = options_.live_dense;
  // The database holds password hashes and e-mail addresses: the folder is the owner's only.
  namespace fs = std::filesystem;
  std::error_code ignored;
  fs::permissions(options_.data_dir, fs::perms::owner_all, fs::perm_options::replace, ignored);
  for (const char* file : {"hub.db", "hub.db-wal", "hub.db-shm"}) {
    if (fs::exists(options_.data_dir / file)) {
      fs::permissions(options_.data_dir / file, fs::perms::owner_read | fs::perms::owner_write,
                      fs::perm_options::replace, ignored);
    }
  }
  if (!options_.start_runtimes) return;
  for (const Job& job : store_.AllJobs()) {
    try {
      RuntimeFor(job);
    } catch (const std::exception& error) {  // The other jobs are served all the same.
      spdlog::error("job '{}' cannot be resumed: {}", job.name, error.what());
    }
  }
}

Hub::~Hub() { Stop(); }

LocalAccount Hub::EnsureLocalAccount() {
  const std::filesystem::path file = options_.data_dir / "local-account";
  LocalAccount account;
  if (std::filesystem::exists(file)) {
    account.password = ReadFileToString(file);
    while (!account.password.empty() &&
           std::isspace(static_cast<unsigned char>(account.password.back()))) {
      account.password.pop_back();
    }
  } else {
    account.password = RandomSecret();
  }
  if (std::optional<User> user = store_.FindUser("local")) {
    if (!store_.CheckPassword("local", account.password)) {
      throw HubError(ErrorKind::kConflict,
                     "the account 'local' exists with another password than " + file.string());
    }
    account.user = *user;
    return account;
  }
  WriteFileAtomic(file, account.password + "\n", 0600);  // Before the account exists.
  account.user = store_.AddUser("local", account.password, "");
  return account;
}

void Hub::Stop() {
  std::map<row_t, std::unique_ptr<DenseJob>> dense;
  {
    std::lock_guard lock(dense_mutex_);
    dense.swap(dense_);
  }
  dense.clear();  // Cancels runs going on (outside the lock: a live round may need a model).
  std::map<row_t, std::unique_ptr<InspectionJob>> inspections;
  {
    std::lock_guard lock(inspections_mutex_);
    inspections.swap(inspections_);
  }
  inspections.clear();
  std::lock_guard lock(runtimes_mutex_);
  for (auto& [id, runtime] : runtimes_) runtime->Stop();
}

std::filesystem::path Hub::JobDir(row_t job_id) const {
  return options_.data_dir / "jobs" / std::to_string(job_id);
}

JobRuntime& Hub::RuntimeFor(const Job& job) {
  std::lock_guard lock(runtimes_mutex_);
  auto found = runtimes_.find(job.id);
  if (found == runtimes_.end()) {
    auto runtime =
        std::make_unique<JobRuntime>(store_, events_, job, JobDir(job.id), options_.runtime);
    runtime->Start();  // Only a started runtime goes into the map.
    found = runtimes_.emplace(job.id, std::move(runtime)).first;
    if (live_dense_) StartLiveDense(job.id);
  }
  return *found->second;
}

std::vector<Job> Hub::AllJobs() { return store_.AllJobs(); }

size_t Hub::NumUsers() { return store_.NumUsers(); }

std::optional<User> Hub::FindUser(const std::string& name) { return store_.FindUser(name); }

std::optional<Job> Hub::JobByName(const std::string& name) { return store_.JobByName(name); }

bool Hub::WaitIdle(row_t job_id, double timeout_s) {
  JobRuntime* runtime = Runtime(job_id);
  return runtime == nullptr || runtime->WaitIdle(timeout_s);
}

User Hub::OwnerOf(row_t job_id) {
  const auto job = store_.JobById(job_id);
  if (!job) throw HubError(ErrorKind::kNotFound, "no job " + std::to_string(job_id));
  const auto owner = store_.UserById(job->owner_id);
  if (!owner) throw HubError(ErrorKind::kNotFound, "the owner of job " + job->name + " is gone");
  return *owner;
}

std::vector<DeviceActivity> Hub::DevicesOf(row_t job_id) { return store_.DeviceActivityOf(job_id); }

std::filesystem::path Hub::FrameImageFile(row_t job_id, const std::string& engine_name) {
  // "<client id>.jpg" or "<client id>@d<device>.jpg": both readings are looked up (a client
  // id may itself hold "@d"), and the frame whose engine name it is wins.
  const std::string stem = engine_name.size() > 4 && engine_name.ends_with(".jpg")
                               ? engine_name.substr(0, engine_name.size() - 4)
                               : engine_name;
  std::vector<std::string> client_ids = {stem};
  if (const size_t at = stem.rfind("@d"); at != std::string::npos) {
    client_ids.push_back(stem.substr(0, at));
  }
  for (const FrameRecord& frame : store_.FramesWithClientIds(job_id, client_ids)) {
    if (EngineImageName(frame) == engine_name) return JobDir(job_id) / frame.file;
  }
  return {};
}

std::shared_ptr<const ModelSnapshot> Hub::LatestSnapshot(row_t job_id) {
  JobRuntime* runtime = Runtime(job_id);
  return runtime ? runtime->Snapshot() : nullptr;
}

RuntimeStatus Hub::StatusOf(row_t job_id) {
  JobRuntime* runtime = Runtime(job_id);
  return runtime ? runtime->Status() : RuntimeStatus{};
}

JobRuntime* Hub::Runtime(row_t job_id) {
  if (!options_.start_runtimes) return nullptr;
  const auto job = store_.JobById(job_id);
  return job ? &RuntimeFor(*job) : nullptr;
}

User Hub::RegisterUser(const std::string& name, const std::string& password,
                       const std::string& email) {
  if (!options_.open_registration) {
    throw HubError(ErrorKind::kForbidden,
                   "this hub does not allow registration; ask its operator for an account "
                   "(piazza user add)");
  }
  return AddUser(name, password, email);
}

User Hub::AddUser(const std::string& name, const std::string& password, const std::string& email) {
  User user = store_.AddUser(name, password, email);
  spdlog::info("user '{}' added", user.name);
  return user;
}

std::string Hub::Login(const std::string& name, const std::string& password) {
  // Back-off per account: after 5 wrong passwords in a row, each further try waits 1, 2,
  // 4 ... up to 300 s, whatever it holds, so a password cannot be guessed at Argon2's pace.
  const std::string key = NormalizeUserName(name);
  using Clock = std::chrono::steady_clock;
  {
    std::lock_guard lock(login_mutex_);
    const auto found = login_failures_.find(key);
    if (found != login_failures_.end() && Clock::now() < found->second.until) {
      const auto wait =
          std::chrono::duration_cast<std::chrono::seconds>(found->second.until - Clock::now());
      throw HubError(ErrorKind::kTooManyRequests,
                     "too many wrong passwords for this account; try again in " +
                         std::to_string(wait.count() + 1) + " s");
    }
  }
  if (!store_.CheckPassword(key, password)) {
    std::lock_guard lock(login_mutex_);
    if (login_failures_.size() > 10000) {  // Names sprayed at random: forget the stale ones.
      for (auto it = login_failures_.begin(); it != login_failures_.end();) {
        it = Clock::now() >= it->second.until ? login_failures_.erase(it) : std::next(it);
      }
    }
    LoginFailures& failures = login_failures_[key];
    if (++failures.count >= 5) {
      const int exponent = std::min(failures.count - 5, 9);  // 2^9 > 300.
      failures.until = Clock::now() + std::chrono::seconds(std::min(300, 1 << exponent));
    }
    throw HubError(ErrorKind::kUnauthorized, "wrong user name or password");
  }
  {
    std::lock_guard lock(login_mutex_);
    login_failures_.erase(key);
  }
  return store_.IssueToken(store_.FindUser(key)->id, options_.token_lifetime_s);
}

User Hub::Authenticate(const std::string& token) {
  auto user = store_.UserForToken(token);
  if (!user) throw HubError(ErrorKind::kUnauthorized, "a valid token is needed: log in first");
  return *user;
}

void Hub::Logout(const std::string& token) {
  store_.RevokeToken(token);
  ++token_revocations_;
}

void Hub::RequireCapture(const User& user) {
  if (user.view_only)
    throw HubError(ErrorKind::kForbidden, "a view link cannot add or change anything");
}

void Hub::RequireAccount(const User& user) {
  if (user.scope_job != 0) {
    throw HubError(ErrorKind::kForbidden, "a join link opens one job only: log in for this");
  }
}

DeviceRecord Hub::RegisterDevice(const User& user, const std::string& manufacturer,
                                 const std::string& model, const std::string& os) {
  RequireCapture(user);
  return store_.RegisterDevice(user.id, manufacturer, model, os);
}

std::vector<Job> Hub::ListJobs(const User& user) {
  std::vector<Job> jobs = store_.JobsVisibleTo(user.id);
  if (user.scope_job != 0) {
    std::erase_if(jobs, [&](const Job& job) { return job.id != user.scope_job; });
  }
  return jobs;
}

Job Hub::CreateJob(const User& user, const std::string& name) {
  RequireAccount(user);
  Job job = store_.CreateJob(user.id, name);
  EnsureDirectory(JobDir(job.id) / "images");
  spdlog::info("job '{}' created by '{}'", name, user.name);
  if (options_.start_runtimes) RuntimeFor(job);
  return job;
}

Job Hub::OpenJob(const User& user, row_t job_id) {
  const auto job = store_.JobById(job_id);
  if (!job) throw HubError(ErrorKind::kNotFound, "no job " + std::to_string(job_id));
  if (user.scope_job != 0 && user.scope_job != job_id) {
    throw HubError(ErrorKind::kForbidden, "this join link opens another job");
  }
  if (!store_.CanAccess(user.id, job_id)) {
    throw HubError(ErrorKind::kForbidden,
                   "job '" + job->name + "' is not shared with '" + user.name + "'");
  }
  return *job;
}

Job Hub::OpenJobByName(const User& user, const std::string& name) {
  const auto job = store_.JobByName(name);
  if (!job) throw HubError(ErrorKind::kNotFound, "no job named '" + name + "'");
  return OpenJob(user, job->id);
}

InvitationResult Hub::Invite(const User& owner, row_t job_id, const std::string& email) {
  RequireAccount(owner);
  const Job job = OpenJob(owner, job_id);
  if (job.owner_id != owner.id) {
    throw HubError(ErrorKind::kForbidden, "only the owner of '" + job.name + "' may invite");
  }
  const Invitation invitation =
      store_.CreateInvitation(job_id, owner.id, email, options_.invitation_lifetime_s);
  InvitationResult result;
  result.id = invitation.id;
  result.code = invitation.code;
  // A page that logs in (or registers, where open) and accepts; the code rides in the
  // fragment, which the browser never sends in a request line.
  result.link = options_.public_url + "/invite#code=" + invitation.code;
  if (options_.smtp.enabled() && options_.public_url.empty()) {
    // A link without a host means nothing in a mail client.
    result.mail_error =
        "not mailed: the hub has no public address (serve --public-url https://HOST:PORT), "
        "so the mail's link would have no host; pass on the link yourself";
    spdlog::warn("invitation to {} not mailed: no --public-url", email);
  } else if (options_.smtp.enabled()) {
    result.mail_error = SendMail(
        options_.smtp, email, "Piazza: " + owner.name + " invites you to the job " + job.name,
        owner.name + " invites you to add your frames to the Piazza job '" + job.name +
            "'.\n\nLog in to the hub and accept the invitation:\n  " + result.link +
            "\n\nor, with `piazza phone`, pass --invitation " + result.code +
            "\n\nThe invitation is good for 14 days.\n");
    result.mailed = result.mail_error.empty();
    if (!result.mailed) spdlog::warn("invitation mail to {} failed: {}", email, result.mail_error);
  }
  spdlog::info("'{}' invited {} to job '{}'{}", owner.name, email, job.name,
               result.mailed ? " (mailed)" : "");
  return result;
}

std::vector<InvitationRecord> Hub::Invitations(const User& owner, row_t job_id) {
  RequireAccount(owner);
  const Job job = OpenJob(owner, job_id);
  if (job.owner_id != owner.id) {
    throw HubError(ErrorKind::kForbidden,
                   "only the owner of '" + job.name + "' sees its invitations");
  }
  return store_.Invitations(job_id);
}

void Hub::RevokeInvitation(const User& owner, row_t job_id, row_t invitation_id) {
  RequireAccount(owner);
  const Job job = OpenJob(owner, job_id);
  if (job.owner_id != owner.id) {
    throw HubError(ErrorKind::kForbidden,
                   "only the owner of '" + job.name + "' may revoke invitations");
  }
  switch (store_.RevokeInvitation(job_id, invitation_id)) {
    case RevokeOutcome::kNotFound:
      throw HubError(ErrorKind::kNotFound,
                     "job '" + job.name + "' has no invitation " + std::to_string(invitation_id));
    case RevokeOutcome::kAlreadyAccepted:
      throw HubError(ErrorKind::kConflict,
                     "invitation " + std::to_string(invitation_id) +
                         " was accepted already: remove the contributor instead");
    case RevokeOutcome::kRevoked:
      break;
  }
  spdlog::info("'{}' revoked invitation {} of job '{}'", owner.name, invitation_id, job.name);
}

std::vector<User> Hub::Contributors(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  std::vector<User> users;
  for (const row_t id : store_.Contributors(job_id)) {
    if (std::optional<User> contributor = store_.UserById(id)) users.push_back(*contributor);
  }
  return users;
}

void Hub::RemoveContributor(const User& user, row_t job_id, row_t contributor_id) {
  RequireAccount(user);
  const Job job = OpenJob(user, job_id);
  if (job.owner_id != user.id && contributor_id != user.id) {
    throw HubError(ErrorKind::kForbidden, "only the owner of '" + job.name +
                                              "' removes contributors (a contributor may leave)");
  }
  if (!store_.RemoveContributor(job_id, contributor_id)) {
    throw HubError(ErrorKind::kNotFound, "user " + std::to_string(contributor_id) +
                                             " is not a contributor of '" + job.name + "'");
  }
  spdlog::info("'{}' removed contributor {} from job '{}'", user.name, contributor_id, job.name);
}

JoinLinkResult Hub::CreateJoinLink(const User& user, row_t job_id, JoinKind kind,
                                   double lifetime_s) {
  RequireAccount(user);
  const Job job = OpenJob(user, job_id);
  if (job.owner_id != user.id) {
    throw HubError(ErrorKind::kForbidden, "only the owner of '" + job.name + "' may make links");
  }
  JoinLinkResult result;
  result.link = store_.CreateJoinLink(job_id, user.id, kind, lifetime_s);
  result.path = (kind == JoinKind::kCapture ? "/capture?job=" : "/jobs/") + std::to_string(job_id) +
                "#code=" + result.link.code;
  spdlog::info("'{}' made {} link {} for job '{}' ({:.0f} h)", user.name, JoinKindName(kind),
               result.link.id, job.name, lifetime_s / 3600);
  return result;
}

std::vector<JoinLinkRecord> Hub::JoinLinks(const User& user, row_t job_id) {
  RequireAccount(user);
  OpenJob(user, job_id);
  return store_.JoinLinks(job_id);
}

void Hub::RevokeJoinLink(const User& user, row_t job_id, row_t link_id) {
  RequireAccount(user);
  const Job job = OpenJob(user, job_id);
  if (job.owner_id != user.id) {
    throw HubError(ErrorKind::kForbidden, "only the owner of '" + job.name + "' may revoke links");
  }
  if (!store_.RevokeJoinLink(job_id, link_id)) {
    throw HubError(ErrorKind::kNotFound,
                   "job '" + job.name + "' has no join link " + std::to_string(link_id));
  }
  ++token_revocations_;
  spdlog::info("'{}' revoked join link {} of job '{}'", user.name, link_id, job.name);
}

JoinResult Hub::Join(const std::string& code) {
  const auto issued = store_.IssueJoinToken(code);
  if (!issued) {
    throw HubError(ErrorKind::kUnauthorized, "this link is unknown, has expired or was revoked");
  }
  const auto& [token, link] = *issued;
  const auto job = store_.JobById(link.job_id);
  if (!job) throw HubError(ErrorKind::kUnauthorized, "the link's job is gone");
  return JoinResult{token, *job, link.kind, link.expires};
}

Job Hub::AcceptInvitation(const User& user, const std::string& code) {
  RequireAccount(user);
  Job job = store_.AcceptInvitation(code, user.id);
  spdlog::info("'{}' joined job '{}' as a contributor", user.name, job.name);
  return job;
}

SessionRecord Hub::StartSession(const User& user, row_t job_id, row_t device_id) {
  RequireCapture(user);
  const Job job = OpenJob(user, job_id);
  const auto device = store_.DeviceById(device_id);
  if (!device || device->user_id != user.id) {
    throw HubError(ErrorKind::kBadRequest, "device " + std::to_string(device_id) +
                                               " is not registered by '" + user.name + "'");
  }
  SessionRecord session = store_.StartSession(job_id, device_id, user.id, user.holder);
  spdlog::info("job '{}': session {} started by '{}' on {} {}", job.name, session.id, user.name,
               device->manufacturer, device->model);
  events_.Publish({job_id,
                   event_type::kDeviceJoined,
                   {{"session", session.id},
                    {"device", device->id},
                    {"user", user.name},
                    {"manufacturer", device->manufacturer},
                    {"model", device->model}}});
  return session;
}

void Hub::EndSession(const User& user, row_t job_id, row_t session_id) {
  RequireCapture(user);
  OpenJob(user, job_id);
  const auto session = store_.SessionById(session_id);
  if (!session || session->job_id != job_id || session->user_id != user.id ||
      session->holder != user.holder) {
    throw HubError(ErrorKind::kNotFound,
                   "no session " + std::to_string(session_id) + " of this user in this job");
  }
  store_.EndSession(session_id);
}

UploadResult Hub::UploadFrame(const User& user, row_t job_id, const FrameUpload& upload) {
  RequireCapture(user);
  const Job job = OpenJob(user, job_id);
  if (upload.bytes.size() > options_.max_upload_bytes) {
    throw HubError(ErrorKind::kTooLarge, "the frame has " + std::to_string(upload.bytes.size()) +
                                             " bytes, more than the limit of " +
                                             std::to_string(options_.max_upload_bytes));
  }
  if (!IsValidClientId(upload.client_id)) {
    throw HubError(ErrorKind::kBadRequest,
                   "frame id '" + upload.client_id +
                       "' is not valid: 1 to 128 of A-Z a-z 0-9 . _ -, not starting with '.'");
  }
  const auto session = store_.SessionById(upload.session_id);
  if (!session || session->job_id != job_id || session->user_id != user.id ||
      session->holder != user.holder) {
    throw HubError(ErrorKind::kBadRequest, "session " + std::to_string(upload.session_id) +
                                               " is not a session of this user in this job");
  }
  if (session->ended) {
    throw HubError(ErrorKind::kBadRequest,
                   "session " + std::to_string(upload.session_id) + " has ended");
  }
  if (upload.bytes.empty()) throw HubError(ErrorKind::kBadRequest, "the frame has no image");
  // The header first: a few hundred bytes can claim 20000 x 20000 pixels, gigabytes once
  // decoded by the job thread.
  const std::optional<ImageHeader> header = ReadImageHeader(upload.bytes);
  if (!header) {
    throw HubError(ErrorKind::kUnprocessable,
                   "the file is not a JPEG or PNG image (or its header is cut short)");
  }
  if (!header->complete) {
    throw HubError(ErrorKind::kUnprocessable,
                   std::string("the ") + (header->format == ImageFormat::kJpeg ? "JPEG" : "PNG") +
                       " image is cut short (its end-of-image marker is missing): was the "
                       "upload interrupted?");
  }
  const double pixels = static_cast<double>(header->width) * header->height;
  if (pixels > static_cast<double>(options_.max_image_pixels)) {
    throw HubError(ErrorKind::kTooLarge,
                   "the image claims " + std::to_string(header->width) + " x " +
                       std::to_string(header->height) + " pixels, more than the limit of " +
                       std::to_string(options_.max_image_pixels / 1000000) + " MP");
  }
  // A reduced decode checks the file is an image at a fraction of a full decode's cost.
  try {
    DecodeImage(upload.bytes, DecodeOptions{.grey = true, .reduce = 8});
  } catch (const IoError&) {
    throw HubError(ErrorKind::kUnprocessable, "the file does not decode as a JPEG or PNG image");
  }
  FrameRecord frame;
  frame.job_id = job_id;
  frame.client_id = upload.client_id;
  frame.device_id = session->device_id;
  frame.session_id = session->id;
  frame.user_id = user.id;
  frame.capture_time = upload.capture_time;
  frame.focal_px = upload.focal_px;
  frame.metadata = upload.metadata;
  frame.sha256 = Sha256Hex(upload.bytes);
  frame.file = "images/" + upload.client_id + "-" + frame.sha256.substr(0, 12) +
               (header->format == ImageFormat::kJpeg ? ".jpg" : ".png");
  frame.received = NowSeconds();
  const std::filesystem::path path = JobDir(job_id) / frame.file;
  const bool existed = std::filesystem::exists(path);
  // Persist first: the file (fsynced, renamed into place), then the row; only then queue it.
  EnsureDirectory(path.parent_path());
  if (!existed) WriteFileAtomic(path, upload.bytes);
  UploadResult result;
  try {
    result.frame = store_.AddFrame(frame, &result.duplicate);
  } catch (...) {  // A refusal or an SQLite failure: no image is left without its row...
    if (!existed) {
      bool in_use = true;  // ... unless a concurrent upload of the same bytes stored one.
      try {
        in_use = store_.FrameFileInUse(job_id, frame.file);
      } catch (const std::exception&) {  // The database fails: keep the file, lose nothing.
      }
      std::error_code ignored;
      if (!in_use) std::filesystem::remove(path, ignored);
    }
    throw;
  }
  if (!result.duplicate) {
    spdlog::info("job '{}': frame {} from '{}' stored ({} bytes)", job.name, frame.client_id,
                 user.name, upload.bytes.size());
    if (options_.start_runtimes) RuntimeFor(job).Enqueue(result.frame.id);
    events_.Publish({job_id,
                     event_type::kFrameReceived,
                     {{"frame", result.frame.id},
                      {"client_id", frame.client_id},
                      {"device", frame.device_id}}});
  }
  return result;
}

std::vector<FrameRecord> Hub::Frames(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  return store_.Frames(job_id);
}

FrameCounts Hub::CountFrames(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  return store_.CountFrames(job_id);
}

std::shared_ptr<const ModelSnapshot> Hub::Snapshot(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  JobRuntime* runtime = Runtime(job_id);
  return runtime ? runtime->Snapshot() : nullptr;
}

std::vector<ModelVersionInfo> Hub::ModelVersionsOf(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  if (JobRuntime* runtime = Runtime(job_id)) return runtime->versions().List();  // Cached.
  return ModelVersions(JobDir(job_id) / "versions").List();
}

std::shared_ptr<ModelSnapshot> Hub::ModelVersion(const User& user, row_t job_id, uint64_t version) {
  OpenJob(user, job_id);
  return ModelVersions::LoadFile(JobDir(job_id) / "versions", version);
}

JobSummary Hub::Summary(const User& user, row_t job_id) {
  JobSummary summary;
  summary.job = OpenJob(user, job_id);
  summary.frames = store_.CountFrames(job_id);
  if (JobRuntime* runtime = Runtime(job_id)) summary.status = runtime->Status();
  return summary;
}

RuntimeStatus Hub::Status(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  JobRuntime* runtime = Runtime(job_id);
  return runtime ? runtime->Status() : RuntimeStatus{};
}

void Hub::Export(const User& user, row_t job_id, ExportFormat format,
                 const std::filesystem::path& path) {
  OpenJob(user, job_id);
  if (format == ExportFormat::kDensePly) {
    std::filesystem::copy_file(DenseCloud(user, job_id).first, path,
                               std::filesystem::copy_options::overwrite_existing);
    return;
  }
  JobRuntime* runtime = Runtime(job_id);
  if (!runtime) throw HubError(ErrorKind::kNotFound, "reconstruction is not running");
  const auto snapshot = runtime->Snapshot();
  if (!snapshot || snapshot->cameras.empty()) {
    throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) + " has no model yet");
  }
  runtime->Export(format, path);
}

void Hub::ExportOffline(const std::string& job_name, ExportFormat format,
                        const std::filesystem::path& path) {
  const auto job = store_.JobByName(job_name);
  if (!job) throw HubError(ErrorKind::kNotFound, "no job named '" + job_name + "'");
  if (format == ExportFormat::kDensePly) {
    const std::filesystem::path cloud = JobDir(job->id) / "dense" / "dense.ply";
    if (!std::filesystem::exists(cloud)) {
      throw HubError(ErrorKind::kNotFound, "job '" + job_name + "' has no dense cloud yet");
    }
    std::filesystem::copy_file(cloud, path, std::filesystem::copy_options::overwrite_existing);
    return;
  }
  const std::filesystem::path checkpoint = JobDir(job->id) / "checkpoint";
  if (!std::filesystem::exists(checkpoint / "state.bin")) {
    throw HubError(ErrorKind::kNotFound,
                   "job '" + job_name + "' has no reconstruction yet (no checkpoint)");
  }
  const auto reconstructor =
      StreamingReconstructor::LoadCheckpoint(checkpoint, options_.runtime.streaming);
  ExportModel(reconstructor->Model(0), format, path);
}

DenseJob& Hub::DenseFor(row_t job_id) {
  std::lock_guard lock(dense_mutex_);
  std::unique_ptr<DenseJob>& dense = dense_[job_id];
  if (!dense) dense = std::make_unique<DenseJob>(events_, job_id, JobDir(job_id), options_.dense);
  return *dense;
}

DenseInput Hub::DenseInputOf(row_t job_id) {
  JobRuntime* runtime = Runtime(job_id);
  if (!runtime) throw HubError(ErrorKind::kNotFound, "reconstruction is not running");
  const auto snapshot = runtime->Snapshot();
  if (!snapshot || snapshot->cameras.empty()) {
    throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) + " has no model yet");
  }
  DenseInput input;
  std::tie(input.model, input.version) = runtime->CopyModel();
  size_t registered = 0;
  for (const auto& [id, image] : input.model.Images()) registered += image.registered ? 1 : 0;
  if (registered < 2) {
    throw HubError(ErrorKind::kUnprocessable,
                   "densification needs a model with at least 2 registered frames; job " +
                       std::to_string(job_id) + " has " + std::to_string(registered));
  }
  std::map<std::string, std::filesystem::path> files;
  const std::filesystem::path job_dir = JobDir(job_id);
  for (const FrameRecord& frame : store_.Frames(job_id)) {
    files[EngineImageName(frame)] = job_dir / frame.file;
  }
  input.locate = [files = std::move(files)](const Image& image) {
    const auto found = files.find(image.name);
    return found == files.end() ? std::filesystem::path(image.name) : found->second;
  };
  return input;
}

void Hub::StartLiveDense(row_t job_id) {
  DenseFor(job_id).StartLive([this, job_id] { return DenseInputOf(job_id); },
                             options_.live_dense_interval_s);
}

void Hub::SetLiveDense(bool on) {
  live_dense_ = on;
  std::vector<row_t> running;
  {
    std::lock_guard lock(runtimes_mutex_);
    for (const auto& [id, runtime] : runtimes_) running.push_back(id);
  }
  for (const row_t job_id : running) {
    if (on) {
      StartLiveDense(job_id);
    } else {
      DenseFor(job_id).StopLive();
    }
  }
  spdlog::info("live densification {}", on ? "on" : "off");
}

bool Hub::LiveDense() const { return live_dense_; }

DenseStatus Hub::StartDense(const User& user, row_t job_id) {
  RequireCapture(user);
  OpenJob(user, job_id);
  DenseInput input = DenseInputOf(job_id);
  DenseFor(job_id).Start(std::move(input.model), input.version, std::move(input.locate));
  return DenseFor(job_id).Status();
}

DenseStatus Hub::DenseStatusOf(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  return DenseFor(job_id).Status();
}

void Hub::CancelDense(const User& user, row_t job_id) {
  RequireCapture(user);
  OpenJob(user, job_id);
  DenseFor(job_id).Cancel();
}

std::pair<std::filesystem::path, uint64_t> Hub::DenseCloud(const User& user, row_t job_id) {
  const DenseStatus status = DenseStatusOf(user, job_id);
  if (!status.has_cloud) {
    throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) +
                                             " has no dense cloud yet" +
                                             (status.running ? " (densification is running)" : ""));
  }
  return {DenseFor(job_id).CloudPath(), status.version};
}

InspectionJob& Hub::InspectionFor(row_t job_id) {
  std::lock_guard lock(inspections_mutex_);
  std::unique_ptr<InspectionJob>& job = inspections_[job_id];
  if (!job) job = std::make_unique<InspectionJob>(events_, job_id, JobDir(job_id));
  return *job;
}

SurveyInfo Hub::UploadSurvey(const User& user, row_t job_id, const std::string& file_name,
                             std::string_view bytes) {
  RequireCapture(user);
  OpenJob(user, job_id);
  return InspectionFor(job_id).SetSurvey(file_name, bytes);
}

InspectionStatus Hub::StartInspection(const User& user, row_t job_id,
                                      const InspectionRequest& request) {
  RequireCapture(user);
  OpenJob(user, job_id);
  InspectionJob& inspection = InspectionFor(job_id);
  {  // Refused before a cloud is read.
    const InspectionStatus status = inspection.Status();
    if (status.running) {
      throw HubError(ErrorKind::kConflict, "an inspection is running; wait for it or cancel it");
    }
    if (!status.survey.present) {
      throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) +
                                               " has no survey yet: POST the reference cloud to "
                                               "/survey first");
    }
  }
  InspectionInput input;
  std::shared_ptr<const ModelSnapshot> snapshot;
  if (JobRuntime* runtime = Runtime(job_id)) snapshot = runtime->Snapshot();
  if (request.source == "sparse") {
    if (!snapshot || snapshot->points.empty()) {
      throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) + " has no model yet");
    }
    input.cloud = SparseCloud(*snapshot);
    input.version = snapshot->version;
  } else {
    const auto [path, version] = DenseCloud(user, job_id);
    try {
      input.cloud = ReadPly(path);
    } catch (const IoError& error) {
      throw HubError(ErrorKind::kUnprocessable,
                     "the job's dense cloud cannot be read; compute it again (POST /dense)");
    }
    input.version = version;
  }
  // Normals are oriented towards the nearest camera of the model the cloud comes from
  // (the current model's cameras: a dense cloud of an older version moved with it).
  if (snapshot) {
    for (const auto& view : snapshot->cameras) {
      input.sensors.push_back(view.cam_from_world.Inverse().translation);
    }
  }
  inspection.Start(std::move(input), request);
  return inspection.Status();
}

InspectionStatus Hub::InspectionStatusOf(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  return InspectionFor(job_id).Status();
}

void Hub::CancelInspection(const User& user, row_t job_id) {
  RequireCapture(user);
  OpenJob(user, job_id);
  InspectionFor(job_id).Cancel();
}

std::filesystem::path Hub::DeviationFile(const User& user, row_t job_id) {
  const InspectionStatus status = InspectionStatusOf(user, job_id);
  if (!status.has_result) {
    throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id) +
                                             " has no deviation map yet" +
                                             (status.running ? " (an inspection is running)" : ""));
  }
  return InspectionFor(job_id).DeviationPath();
}

DeviationMap Hub::DeviationMapOf(const User& user, row_t job_id) {
  OpenJob(user, job_id);
  return InspectionFor(job_id).MapInModelFrame();
}

}  // namespace piazza::hub
