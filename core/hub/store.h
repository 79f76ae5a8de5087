#pragma once
// The hub's database: users, tokens, devices, jobs, contributors, invitations, acquisition
// sessions and frames, in one SQLite file (hub.db) with a schema version. Every write is a
// transaction committed to disk before the call returns, so whatever the hub acknowledged
// survives a crash. Thread-safe: calls are serialised on one connection.
//
// Passwords are hashed with Argon2id (libsodium's crypto_pwhash_str); tokens and invitation
// codes are 32 random bytes, of which only a hash is stored.

#include <cstdint>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "core/hub/sqlite.h"

namespace piazza::hub {

using row_t = int64_t;

struct User {
  row_t id = 0;
  std::string name;
  std::string email;
  // Set when the user came in through a join link (see JoinLink): the one job the token
  // opens, and whether it may only look (a view link) rather than capture.
  row_t scope_job = 0;
  bool view_only = false;
  // For a join link's token: the token's hash. Sessions remember it, so one holder of a
  // link cannot end or upload into another holder's session.
  std::string holder = {};
};

// A job-scoped link for phones and viewers that have no account: whoever holds the code
// acts for `user_id` in `job_id` only, until it expires or is revoked.
enum class JoinKind { kCapture, kView };
const char* JoinKindName(JoinKind kind);
JoinKind JoinKindFromName(const std::string& name);  // HubError(kBadRequest) otherwise.

struct JoinLinkRecord {
  row_t id = 0;
  row_t job_id = 0;
  row_t user_id = 0;  // Who made it; holders act for this account in the job.
  JoinKind kind = JoinKind::kCapture;
  double created = 0, expires = 0;
  std::optional<double> revoked;
  std::string code;  // Only when just created: the store keeps a hash.
};

struct DeviceRecord {
  row_t id = 0;
  row_t user_id = 0;
  std::string stable_key;  // Device::StableKey(): account, manufacturer, model, OS.
  std::string manufacturer, model, os;
};

struct Job {
  row_t id = 0;
  std::string name;
  row_t owner_id = 0;
  double created = 0;
};

struct SessionRecord {
  row_t id = 0;
  row_t job_id = 0, device_id = 0, user_id = 0;
  double started = 0;
  std::optional<double> ended;
  std::string holder = {};  // User::holder of whoever started it (empty for accounts).
};

enum class FrameState { kPending, kRegistered, kFailed };
const char* FrameStateName(FrameState state);

// A frame's state and why it is not registered (empty when it is), as the store keeps it.
struct FrameStateUpdate {
  row_t frame_id = 0;
  FrameState state = FrameState::kPending;
  std::string reason;
  bool operator==(const FrameStateUpdate&) const = default;
};

struct FrameRecord {
  row_t id = 0;
  row_t job_id = 0;
  // Chosen by the client; unique per device in a job, so a retry is not stored twice.
  std::string client_id;
  row_t device_id = 0, session_id = 0, user_id = 0;
  double capture_time = 0;
  std::optional<double> focal_px;  // From EXIF or the device.
  std::string metadata;            // The client's JSON metadata, as sent (accelerometer, ...).
  std::string sha256;              // Of the image file, hex.
  std::string file;                // Relative to the job folder.
  double received = 0;
  FrameState state = FrameState::kPending;
  std::string reason;  // Why it is pending or failed.
  // No earlier frame of the job has this client id (from another device): the engine names
  // it CLIENT_ID.jpg, else CLIENT_ID@dDEVICE.jpg (see EngineImageName).
  bool first_with_client_id = true;
};

// Frames of a job (or of one device in it) by state, counted in SQL.
struct FrameCounts {
  size_t total = 0, registered = 0, failed = 0;
  double last_received = 0;  // Seconds since the epoch (0: no frame).
};

// A device that sent frames to a job, as the desktop's Devices dock lists it.
struct DeviceActivity {
  DeviceRecord device;
  std::string account;  // The name of the device's account.
  FrameCounts frames;
};

struct Invitation {
  row_t job_id = 0;
  std::string email;
  std::string code;  // Only returned when created; the store keeps a hash.
  row_t id = 0;      // To list and revoke it.
};

struct InvitationRecord {
  row_t id = 0;
  row_t job_id = 0;
  std::string email;
  row_t invited_by = 0;
  double created = 0, expires = 0;
  row_t accepted_by = 0;  // 0: not accepted.
  std::optional<double> accepted, revoked;
};

enum class RevokeOutcome { kRevoked, kNotFound, kAlreadyAccepted };

// A user name as stored: ASCII whitespace trimmed, ASCII letters lower-cased (other UTF-8
// kept as is). Throws HubError(kBadRequest) for control characters.
std::string NormalizeUserName(const std::string& name);

class HubStore {
 public:
  static constexpr int kSchemaVersion = 3;
  // Opens or creates `dir`/hub.db; throws StoreError for a database of a newer schema.
  explicit HubStore(const std::filesystem::path& dir);

  // Users. AddUser throws HubError(kConflict) for a taken name, kBadRequest for an empty
  // name or a password shorter than 8 characters.
  User AddUser(const std::string& name, const std::string& password, const std::string& email);
  std::optional<User> FindUser(const std::string& name) const;
  std::optional<User> UserById(row_t id) const;
  bool CheckPassword(const std::string& name, const std::string& password) const;
  size_t NumUsers() const;

  // A new random token for the user, valid for `lifetime_s`. Tokens that can no longer be
  // used (expired, or from an expired or revoked join link) are deleted on the way.
  std::string IssueToken(row_t user_id, double lifetime_s);
  // Deletes the tokens that can no longer be used; returns how many (also run at start).
  size_t PurgeDeadTokens();
  std::optional<User> UserForToken(const std::string& token);
  void RevokeToken(const std::string& token);
  // Join links: a new code, the token a holder gets for it (nullopt for an unknown, expired
  // or revoked code), the job's links, and revocation (which ends their tokens too).
  JoinLinkRecord CreateJoinLink(row_t job_id, row_t user_id, JoinKind kind, double lifetime_s);
  std::optional<std::pair<std::string, JoinLinkRecord>> IssueJoinToken(const std::string& code);
  std::vector<JoinLinkRecord> JoinLinks(row_t job_id) const;
  bool RevokeJoinLink(row_t job_id, row_t link_id);  // false: no such link in the job.

  // Returns the existing device with the same stable key, or a new one.
  DeviceRecord RegisterDevice(row_t user_id, const std::string& manufacturer,
                              const std::string& model, const std::string& os);
  std::optional<DeviceRecord> DeviceById(row_t id) const;

  // Jobs. Names are unique on the hub (kConflict).
  Job CreateJob(row_t owner_id, const std::string& name);
  std::optional<Job> JobById(row_t id) const;
  std::optional<Job> JobByName(const std::string& name) const;
  std::vector<Job> AllJobs() const;
  std::vector<Job> JobsVisibleTo(row_t user_id) const;  // Owned or contributed to.
  bool CanAccess(row_t user_id, row_t job_id) const;
  void AddContributor(row_t job_id, row_t user_id);
  std::vector<row_t> Contributors(row_t job_id) const;
  // false: not a contributor. Their accepted invitations to the job are revoked too.
  bool RemoveContributor(row_t job_id, row_t user_id);

  Invitation CreateInvitation(row_t job_id, row_t invited_by, const std::string& email,
                              double lifetime_s);
  // Makes the user a contributor of the invitation's job; returns the job. kNotFound for an
  // unknown, expired or revoked code, kConflict for one already used by someone else.
  Job AcceptInvitation(const std::string& code, row_t user_id);
  std::vector<InvitationRecord> Invitations(row_t job_id) const;
  // An accepted invitation stays (its contributor is removed with RemoveContributor).
  RevokeOutcome RevokeInvitation(row_t job_id, row_t invitation_id);

  SessionRecord StartSession(row_t job_id, row_t device_id, row_t user_id,
                             const std::string& holder = {});
  std::optional<SessionRecord> SessionById(row_t id) const;
  void EndSession(row_t session_id);
  std::vector<SessionRecord> Sessions(row_t job_id) const;

  // Inserts the frame (its file is already on disk). When the job already holds the client
  // id, returns that frame and sets *duplicate (same content) or throws kConflict.
  FrameRecord AddFrame(const FrameRecord& frame, bool* duplicate);
  std::vector<FrameRecord> Frames(row_t job_id) const;
  FrameCounts CountFrames(row_t job_id) const;
  std::map<row_t, FrameCounts> CountFramesByDevice(row_t job_id) const;
  // Every device that sent the job frames, with its account's name and its frame counts:
  // one query, by device id.
  std::vector<DeviceActivity> DeviceActivityOf(row_t job_id) const;
  // The job's frames whose client id is one of `client_ids`.
  std::vector<FrameRecord> FramesWithClientIds(row_t job_id,
                                               const std::vector<std::string>& client_ids) const;
  std::optional<FrameRecord> FrameById(row_t id) const;
  // Some frame of the job is stored in `file` (relative to the job folder).
  bool FrameFileInUse(row_t job_id, const std::string& file) const;
  void SetFrameStates(const std::vector<FrameStateUpdate>& updates);  // One transaction.

 private:
  void Migrate();
  size_t PurgeDeadTokensLocked();  // With mutex_ held.
  // The connection and its lock change under reads too (statements are cached).
  mutable std::mutex mutex_;
  mutable SqliteDatabase db_;
};

// 32 random bytes (libsodium), lower-case hex: tokens, invitation codes, generated passwords.
std::string RandomSecret();

// Current time, seconds since the epoch.
double NowSeconds();
// SHA-256 of `data`, lower-case hex.
std::string Sha256Hex(std::string_view data);

}  // namespace piazza::hub
