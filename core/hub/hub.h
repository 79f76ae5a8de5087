#pragma once
// The hub's services, independent of the transport: accounts and tokens, devices, jobs and
// sharing, acquisition sessions, frame upload (persisted before it returns), the model and
// exports. net/ maps HTTP requests onto these calls; `piazza user add` and `piazza export`
// call them offline. Expected failures throw HubError (see errors.h). Thread-safe.

#include <atomic>
#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "core/hub/dense_job.h"
#include "core/hub/errors.h"
#include "core/hub/events.h"
#include "core/hub/frame_upload.h"
#include "core/hub/inspection_job.h"
#include "core/hub/job_runtime.h"
#include "core/hub/mailer.h"
#include "core/hub/store.h"
#include "core/util/file.h"

namespace piazza::hub {

struct HubOptions {
  std::filesystem::path data_dir;
  bool open_registration = false;  // Anyone may create an account through the API.
  size_t max_upload_bytes = 32u << 20;
  size_t max_image_pixels = 50'000'000;  // An upload's header may claim at most this many.
  double token_lifetime_s = 30 * 24 * 3600.0;
  double invitation_lifetime_s = 14 * 24 * 3600.0;
  std::string public_url;  // Base of invitation links, e.g. "http://192.168.1.10:8080".
  SmtpOptions smtp;        // Invitations are mailed when set; the link is returned either way.
  RuntimeOptions runtime;
  dense::DenseOptions dense;            // For POST /jobs/{id}/dense.
  bool live_dense = false;              // Densify every job's model in the background as it grows.
  double live_dense_interval_s = 10.0;  // At least this long between two live rounds.
  bool start_runtimes = true;  // false: offline use (user add, export) without reconstruction.
};

struct UploadResult {
  FrameRecord frame;
  bool duplicate = false;  // The same frame id and content was stored before.
};

// A join link as the hub hands it out: the code once, and the page it opens.
struct JoinLinkResult {
  JoinLinkRecord link;  // link.code set.
  // Path and fragment to append to the hub's address: /capture?job=ID#code=CODE (or
  // /jobs/ID#code=CODE for a view link). The code rides in the fragment, which browsers never
  // send, so it stays out of request lines and logs.
  std::string path;
};

struct JoinResult {
  std::string token;  // Scoped to the link's job, ends with the link.
  Job job;
  JoinKind kind = JoinKind::kCapture;
  double expires = 0;
};

struct InvitationResult {
  row_t id = 0;      // To list and revoke it.
  std::string link;  // To show when no mail server is configured.
  std::string code;
  bool mailed = false;     // Sent through the configured SMTP server.
  std::string mail_error;  // Why it could not be sent, when a server is configured.
};

// The account of whoever runs the hub on this machine (the desktop app, the demo): user
// "local", with a generated password kept in DATA/local-account (mode 0600).
struct LocalAccount {
  User user;
  std::string password;
};

// A job as its detail view shows it.
struct JobSummary {
  Job job;
  FrameCounts frames;
  RuntimeStatus status;
};

class Hub {
 public:
  // Opens (creating) the data folder and, with options.start_runtimes, resumes every job.
  explicit Hub(HubOptions options);
  ~Hub();
  Hub(const Hub&) = delete;
  Hub& operator=(const Hub&) = delete;
  // Stops every job runtime (each finishes its frame in progress and checkpoints).
  void Stop();

  const HubOptions& options() const { return options_; }
  EventBus& events() { return events_; }

  // --- accounts
  // Through the API: only with open registration (kForbidden otherwise).
  User RegisterUser(const std::string& name, const std::string& password, const std::string& email);
  User AddUser(const std::string& name, const std::string& password, const std::string& email);
  std::string Login(const std::string& name, const std::string& password);  // A token.
  User Authenticate(const std::string& token);  // kUnauthorized for a bad or expired token.
  void Logout(const std::string& token);
  // Counts the revocations of tokens (log-outs, revoked join links): a caller that checked a
  // token before a long wait (an upload's body) and sees this count changed checks it again.
  uint64_t token_revocations() const { return token_revocations_.load(); }

  // The local account, created on first use.
  LocalAccount EnsureLocalAccount();

  DeviceRecord RegisterDevice(const User& user, const std::string& manufacturer,
                              const std::string& model, const std::string& os);

  // --- jobs
  std::vector<Job> ListJobs(const User& user);
  Job CreateJob(const User& user, const std::string& name);
  // kNotFound for no such job, kForbidden when the user is neither owner nor contributor.
  Job OpenJob(const User& user, row_t job_id);
  Job OpenJobByName(const User& user, const std::string& name);
  InvitationResult Invite(const User& owner, row_t job_id, const std::string& email);
  // The job's invitations (owner only) and their revocation: a revoked invitation can no
  // longer be accepted (kNotFound: none such; kConflict: accepted already, remove the
  // contributor instead).
  std::vector<InvitationRecord> Invitations(const User& owner, row_t job_id);
  void RevokeInvitation(const User& owner, row_t job_id, row_t invitation_id);
  // The job's contributors (anyone with access); the owner removes one, a contributor may
  // leave. Frames they added stay in the job; their requests are refused at once (an open event
  // stream closes within 2 s).
  std::vector<User> Contributors(const User& user, row_t job_id);
  void RemoveContributor(const User& user, row_t job_id, row_t contributor_id);
  // Join links (owner or contributor with an account; kForbidden for a scoped token).
  JoinLinkResult CreateJoinLink(const User& user, row_t job_id, JoinKind kind, double lifetime_s);
  std::vector<JoinLinkRecord> JoinLinks(const User& user, row_t job_id);
  void RevokeJoinLink(const User& user, row_t job_id, row_t link_id);  // kNotFound: no such link.
  // A code for a token; kUnauthorized for an unknown, expired or revoked code.
  JoinResult Join(const std::string& code);
  Job AcceptInvitation(const User& user, const std::string& code);

  SessionRecord StartSession(const User& user, row_t job_id, row_t device_id);
  void EndSession(const User& user, row_t job_id, row_t session_id);

  // Validates, stores the file (atomically, fsynced) and the frame row, queues the frame for
  // reconstruction and returns. kTooLarge, kBadRequest (frame id, session),
  // kUnprocessable (not an image), kConflict (frame id reused for other content).
  UploadResult UploadFrame(const User& user, row_t job_id, const FrameUpload& upload);
  std::vector<FrameRecord> Frames(const User& user, row_t job_id);
  FrameCounts CountFrames(const User& user, row_t job_id);
  // The job, its frame counts and its runtime's status, with one access check (GET
  // /jobs/{id} and the desktop's job view).
  JobSummary Summary(const User& user, row_t job_id);

  // The latest snapshot of the job's model (nullptr before the first frame).
  std::shared_ptr<const ModelSnapshot> Snapshot(const User& user, row_t job_id);
  RuntimeStatus Status(const User& user, row_t job_id);
  // The intermediate models kept for the job (oldest first), and one of them (kNotFound).
  std::vector<ModelVersionInfo> ModelVersionsOf(const User& user, row_t job_id);
  std::shared_ptr<ModelSnapshot> ModelVersion(const User& user, row_t job_id, uint64_t version);

  // --- the data folder's holder (the desktop app, the CLI's tools): every job, no user.
  // Remote clients go through the calls above, which check their user's access.
  std::vector<Job> AllJobs();
  size_t NumUsers();
  std::optional<User> FindUser(const std::string& name);
  std::optional<Job> JobByName(const std::string& name);
  // Blocks until the job's reconstruction is idle or the timeout passes; true when idle
  // (also when runtimes are off: nothing runs).
  bool WaitIdle(row_t job_id, double timeout_s);
  User OwnerOf(row_t job_id);  // kNotFound: no such job (or its owner is gone).
  // Every device that sent the job frames, with its account and counts (one query).
  std::vector<DeviceActivity> DevicesOf(row_t job_id);
  // The stored image of the job's frame the engine names `engine_name` (EngineImageName);
  // empty when there is none. Two indexed lookups, not a scan of the job's frames.
  std::filesystem::path FrameImageFile(row_t job_id, const std::string& engine_name);
  std::shared_ptr<const ModelSnapshot> LatestSnapshot(row_t job_id);  // nullptr: none yet.
  RuntimeStatus StatusOf(row_t job_id);
  void Export(const User& user, row_t job_id, ExportFormat format,
              const std::filesystem::path& path);
  // Offline export from the job's checkpoint (no runtime needed).
  void ExportOffline(const std::string& job_name, ExportFormat format,
                     const std::filesystem::path& path);

  // --- dense clouds
  // Starts densifying the job's current model in the background (owner or contributor).
  // kNotFound without a model, kUnprocessable with fewer than two registered views,
  // kConflict while a run is going on.
  DenseStatus StartDense(const User& user, row_t job_id);
  DenseStatus DenseStatusOf(const User& user, row_t job_id);
  void CancelDense(const User& user, row_t job_id);
  // Live densification of every running job (see HubOptions::live_dense), on or off.
  void SetLiveDense(bool on);
  bool LiveDense() const;
  // The latest finished cloud (PLY) and its model version; kNotFound when there is none.
  std::pair<std::filesystem::path, uint64_t> DenseCloud(const User& user, row_t job_id);

  // --- inspection against a reference survey (owner or contributor; see inspection_job.h)
  // Stores the job's survey (LAS, PLY or text, named by `file_name`'s extension).
  SurveyInfo UploadSurvey(const User& user, row_t job_id, const std::string& file_name,
                          std::string_view bytes);
  // Aligns the job's dense (or sparse) cloud to the survey and computes M3C2 distances in
  // the background. kNotFound without a survey or without that cloud; kConflict while a
  // run is going on.
  InspectionStatus StartInspection(const User& user, row_t job_id,
                                   const InspectionRequest& request);
  InspectionStatus InspectionStatusOf(const User& user, row_t job_id);
  void CancelInspection(const User& user, row_t job_id);
  // The finished deviation map: its PLY (survey coordinates), or its points mapped into the
  // model's frame with their values; kNotFound when there is none.
  std::filesystem::path DeviationFile(const User& user, row_t job_id);
  DeviationMap DeviationMapOf(const User& user, row_t job_id);

  std::filesystem::path JobDir(row_t job_id) const;

 private:
  friend struct HubTestAccess;
  JobRuntime* Runtime(row_t job_id);  // nullptr when runtimes are off.
  InspectionJob& InspectionFor(row_t job_id);
  DenseJob& DenseFor(row_t job_id);
  // The job's current model for densification; HubError as for StartDense.
  DenseInput DenseInputOf(row_t job_id);
  void StartLiveDense(row_t job_id);
  JobRuntime& RuntimeFor(const Job& job);
  // kForbidden for a token from a view link (capture, sessions, dense runs).
  static void RequireCapture(const User& user);
  // kForbidden for any token from a join link (creating jobs, sharing).
  static void RequireAccount(const User& user);

  HubOptions options_;
  std::unique_ptr<FileLock> lock_;  // DATA/hub.lock while runtimes run; before the database.
  HubStore store_;
  struct LoginFailures {
    int count = 0;                                // Wrong passwords in a row.
    std::chrono::steady_clock::time_point until;  // No login before this.
  };
  std::mutex login_mutex_;
  std::map<std::string, LoginFailures> login_failures_;  // By normalised user name.
  EventBus events_;
  std::mutex runtimes_mutex_;
  std::map<row_t, std::unique_ptr<JobRuntime>> runtimes_;
  std::mutex dense_mutex_;
  std::map<row_t, std::unique_ptr<DenseJob>> dense_;
  std::atomic<bool> live_dense_{false};
  std::atomic<uint64_t> token_revocations_{0};
  std::mutex inspections_mutex_;
  std::map<row_t, std::unique_ptr<InspectionJob>> inspections_;
};

// True for a client frame id the hub accepts: [A-Za-z0-9._-], 1 to 128 characters.
bool IsValidClientId(const std::string& id);

// The hub's store, for tests only: rows the API cannot make (a contributor without an
// invitation). Product code goes through Hub's calls.
struct HubTestAccess {
  static HubStore& Store(Hub& hub) { return hub.store_; }
};

}  // namespace piazza::hub
