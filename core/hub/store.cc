#include "core/hub/store.h"

#include <sodium.h>

#include <cctype>
#include <chrono>

#include "core/hub/errors.h"
#include "core/scene/device.h"

namespace piazza::hub {
namespace {

constexpr const char* kSchema = R"sql(
CREATE TABLE users(id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, email TEXT NOT NULL,
  password_hash TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE tokens(hash TEXT PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id),
  expires REAL NOT NULL);
CREATE TABLE devices(id INTEGER PRIMARY KEY, user_id INTEGER NOT NULL REFERENCES users(id),
  stable_key TEXT NOT NULL UNIQUE, manufacturer TEXT NOT NULL, model TEXT NOT NULL,
  os TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE jobs(id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE,
  owner_id INTEGER NOT NULL REFERENCES users(id), created REAL NOT NULL);
CREATE TABLE contributors(job_id INTEGER NOT NULL REFERENCES jobs(id),
  user_id INTEGER NOT NULL REFERENCES users(id), added REAL NOT NULL,
  PRIMARY KEY(job_id, user_id));
CREATE TABLE invitations(hash TEXT PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES jobs(id),
  email TEXT NOT NULL, invited_by INTEGER NOT NULL REFERENCES users(id), created REAL NOT NULL,
  expires REAL NOT NULL, accepted_by INTEGER REFERENCES users(id), accepted REAL);
CREATE TABLE sessions(id INTEGER PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES jobs(id),
  device_id INTEGER NOT NULL REFERENCES devices(id),
  user_id INTEGER NOT NULL REFERENCES users(id), started REAL NOT NULL, ended REAL);
CREATE TABLE frames(id INTEGER PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES jobs(id),
  client_id TEXT NOT NULL, device_id INTEGER NOT NULL REFERENCES devices(id),
  session_id INTEGER NOT NULL REFERENCES sessions(id),
  user_id INTEGER NOT NULL REFERENCES users(id), capture_time REAL NOT NULL, focal_px REAL,
  metadata TEXT NOT NULL, sha256 TEXT NOT NULL, file TEXT NOT NULL, received REAL NOT NULL,
  state TEXT NOT NULL, reason TEXT NOT NULL, UNIQUE(job_id, client_id));
CREATE INDEX frames_by_job ON frames(job_id, id);
)sql";

// Version 1 -> 2: job-scoped join links; a token may come from one (and ends with it).
constexpr const char* kSchema2 = R"sql(
CREATE TABLE join_links(id INTEGER PRIMARY KEY, hash TEXT NOT NULL UNIQUE,
  job_id INTEGER NOT NULL REFERENCES jobs(id), user_id INTEGER NOT NULL REFERENCES users(id),
  kind TEXT NOT NULL, created REAL NOT NULL, expires REAL NOT NULL, revoked REAL);
ALTER TABLE tokens ADD COLUMN join_link INTEGER REFERENCES join_links(id);
ALTER TABLE sessions ADD COLUMN holder TEXT NOT NULL DEFAULT '';
)sql";

// Version 2 -> 3: invitations get a stable id and can be revoked; frame ids are unique per
// device in a job, not per job (a contributor could take the ids the owner's phone was about
// to send). SQLite cannot change a table's keys: both tables are rebuilt.
constexpr const char* kSchema3 = R"sql(
CREATE TABLE invitations_v3(id INTEGER PRIMARY KEY, hash TEXT NOT NULL UNIQUE,
  job_id INTEGER NOT NULL REFERENCES jobs(id), email TEXT NOT NULL,
  invited_by INTEGER NOT NULL REFERENCES users(id), created REAL NOT NULL,
  expires REAL NOT NULL, accepted_by INTEGER REFERENCES users(id), accepted REAL,
  revoked REAL);
INSERT INTO invitations_v3(id, hash, job_id, email, invited_by, created, expires, accepted_by,
  accepted) SELECT rowid, hash, job_id, email, invited_by, created, expires, accepted_by,
  accepted FROM invitations;
DROP TABLE invitations;
ALTER TABLE invitations_v3 RENAME TO invitations;
CREATE TABLE frames_v3(id INTEGER PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES jobs(id),
  client_id TEXT NOT NULL, device_id INTEGER NOT NULL REFERENCES devices(id),
  session_id INTEGER NOT NULL REFERENCES sessions(id),
  user_id INTEGER NOT NULL REFERENCES users(id), capture_time REAL NOT NULL, focal_px REAL,
  metadata TEXT NOT NULL, sha256 TEXT NOT NULL, file TEXT NOT NULL, received REAL NOT NULL,
  state TEXT NOT NULL, reason TEXT NOT NULL, UNIQUE(job_id, device_id, client_id));
INSERT INTO frames_v3 SELECT * FROM frames;
DROP TABLE frames;
ALTER TABLE frames_v3 RENAME TO frames;
CREATE INDEX frames_by_job ON frames(job_id, id);
CREATE INDEX frames_by_client_id ON frames(job_id, client_id, id);
)sql";

std::string HashCode(std::string_view code) {
  unsigned char digest[32];
  crypto_generichash(digest, sizeof digest, reinterpret_cast<const unsigned char*>(code.data()),
                     code.size(), nullptr, 0);
  char hex[2 * sizeof digest + 1];
  sodium_bin2hex(hex, sizeof hex, digest, sizeof digest);
  return hex;
}

// The store writes only these three names: anything else is a damaged database.
FrameState FrameStateFromName(const std::string& name) {
  for (const FrameState state :
       {FrameState::kPending, FrameState::kRegistered, FrameState::kFailed}) {
    if (name == FrameStateName(state)) return state;
  }
  throw StoreError("unknown frame state '" + name + "' in the database");
}

// The last column: no earlier frame of the job has the same client id (another device's).
constexpr const char* kFrameColumns =
    "id, job_id, client_id, device_id, session_id, user_id, capture_time, focal_px, metadata, "
    "sha256, file, received, state, reason, NOT EXISTS(SELECT 1 FROM frames AS earlier WHERE "
    "earlier.job_id = frames.job_id AND earlier.client_id = frames.client_id AND earlier.id < "
    "frames.id)";

FrameRecord ReadFrame(const SqliteStatement& row) {
  FrameRecord frame;
  frame.id = row.Int(0);
  frame.job_id = row.Int(1);
  frame.client_id = row.Text(2);
  frame.device_id = row.Int(3);
  frame.session_id = row.Int(4);
  frame.user_id = row.Int(5);
  frame.capture_time = row.Real(6);
  frame.focal_px = row.OptionalReal(7);
  frame.metadata = row.Text(8);
  frame.sha256 = row.Text(9);
  frame.file = row.Text(10);
  frame.received = row.Real(11);
  frame.state = FrameStateFromName(row.Text(12));
  frame.reason = row.Text(13);
  frame.first_with_client_id = row.Int(14) != 0;
  return frame;
}

Job ReadJob(const SqliteStatement& row) {
  return Job{row.Int(0), row.Text(1), row.Int(2), row.Real(3)};
}

constexpr const char* kJoinLinkColumns = "id, job_id, user_id, kind, created, expires, revoked";

JoinLinkRecord ReadJoinLink(const SqliteStatement& row) {
  JoinLinkRecord link;
  link.id = row.Int(0);
  link.job_id = row.Int(1);
  link.user_id = row.Int(2);
  link.kind = JoinKindFromName(row.Text(3));
  link.created = row.Real(4);
  link.expires = row.Real(5);
  link.revoked = row.OptionalReal(6);
  return link;
}

SessionRecord ReadSession(const SqliteStatement& row) {
  return SessionRecord{row.Int(0),  row.Int(1),          row.Int(2), row.Int(3),
                       row.Real(4), row.OptionalReal(5), row.Text(6)};
}

}  // namespace

const char* FrameStateName(FrameState state) {
  switch (state) {
    case FrameState::kPending:
      return "pending";
    case FrameState::kRegistered:
      return "registered";
    case FrameState::kFailed:
      return "failed";
  }
  return "pending";
}

const char* JoinKindName(JoinKind kind) { return kind == JoinKind::kView ? "view" : "capture"; }

JoinKind JoinKindFromName(const std::string& name) {
  if (name == "capture") return JoinKind::kCapture;
  if (name == "view") return JoinKind::kView;
  throw HubError(ErrorKind::kBadRequest,
                 "a join link is for 'capture' or 'view', not '" + name + "'");
}

std::string RandomSecret() {
  unsigned char bytes[32];
  randombytes_buf(bytes, sizeof bytes);
  char hex[2 * sizeof bytes + 1];
  sodium_bin2hex(hex, sizeof hex, bytes, sizeof bytes);
  return hex;
}

double NowSeconds() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

std::string Sha256Hex(std::string_view data) {
  if (sodium_init() < 0) throw StoreError("libsodium cannot be initialised");
  unsigned char digest[crypto_hash_sha256_BYTES];
  crypto_hash_sha256(digest, reinterpret_cast<const unsigned char*>(data.data()), data.size());
  char hex[2 * sizeof digest + 1];
  sodium_bin2hex(hex, sizeof hex, digest, sizeof digest);
  return hex;
}

HubStore::HubStore(const std::filesystem::path& dir) : db_(dir / "hub.db") {
  if (sodium_init() < 0) throw StoreError("libsodium cannot be initialised");
  Migrate();
  PurgeDeadTokens();
}

void HubStore::Migrate() {
  std::lock_guard lock(mutex_);
  db_.Execute("CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL)");
  // The statement is finished before migrating: SQLite drops no table while one is active.
  const int version = [&] {
    auto query = db_.Prepare("SELECT value FROM meta WHERE key = 'schema_version'");
    return query.Step() ? std::stoi(query.Text(0)) : 0;
  }();
  if (version > kSchemaVersion) {
    throw StoreError("hub.db has schema version " + std::to_string(version) +
                     ", newer than this program's " + std::to_string(kSchemaVersion) +
                     ": use a newer piazza");
  }
  if (version == kSchemaVersion) return;
  // One transaction for every step from the stored version up.
  SqliteTransaction transaction(db_);
  if (version < 1) db_.Execute(kSchema);
  if (version < 2) db_.Execute(kSchema2);
  if (version < 3) db_.Execute(kSchema3);
  db_.Prepare("INSERT OR REPLACE INTO meta(key, value) VALUES('schema_version', ?)")
      .Bind(1, std::to_string(kSchemaVersion))
      .Run();
  transaction.Commit();
}

void CheckPlainText(const char* what, const std::string& value, size_t max_bytes) {
  if (value.size() > max_bytes) {
    throw HubError(ErrorKind::kBadRequest,
                   std::string(what) + " has at most " + std::to_string(max_bytes) + " bytes");
  }
  for (const char c : value) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {  // Newlines and NULs would forge log lines.
      throw HubError(ErrorKind::kBadRequest, std::string(what) + " cannot hold control characters");
    }
  }
}

std::string NormalizeUserName(const std::string& name) {
  // ASCII only, whatever the locale (the GUI's Qt sets one).
  const auto space = [](char c) { return c == ' ' || (c >= '\t' && c <= '\r'); };
  size_t first = 0, last = name.size();
  while (first < last && space(name[first])) ++first;
  while (last > first && space(name[last - 1])) --last;
  std::string normal = name.substr(first, last - first);
  for (char& c : normal) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {
      throw HubError(ErrorKind::kBadRequest, "a user name cannot hold control characters");
    }
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  }
  return normal;
}

User HubStore::AddUser(const std::string& given_name, const std::string& password,
                       const std::string& email) {
  // One spelling per account: "Alice", " alice" and "alice" are the same user, so no one
  // can register a look-alike that shares alice's device keys.
  const std::string name = NormalizeUserName(given_name);
  if (name.empty() || name.size() > 64) {
    throw HubError(ErrorKind::kBadRequest, "a user name has 1 to 64 characters");
  }
  if (password.size() < 8) {
    throw HubError(ErrorKind::kBadRequest, "a password has at least 8 characters");
  }
  char hash[crypto_pwhash_STRBYTES];
  if (crypto_pwhash_str(hash, password.data(), password.size(), crypto_pwhash_OPSLIMIT_INTERACTIVE,
                        crypto_pwhash_MEMLIMIT_INTERACTIVE) != 0) {
    throw StoreError("out of memory while hashing a password");
  }
  std::lock_guard lock(mutex_);
  // lower(trim()) also catches accounts stored before names were normalised.
  if (db_.Prepare("SELECT 1 FROM users WHERE name = ? OR lower(trim(name)) = ?")
          .Bind(1, name)
          .Bind(2, name)
          .Step()) {
    throw HubError(ErrorKind::kConflict, "the user name '" + name + "' is taken");
  }
  db_.Prepare("INSERT INTO users(name, email, password_hash, created) VALUES(?, ?, ?, ?)")
      .Bind(1, name)
      .Bind(2, email)
      .Bind(3, std::string_view(hash))
      .Bind(4, NowSeconds())
      .Run();
  return User{db_.LastInsertRowId(), name, email};
}

std::optional<User> HubStore::FindUser(const std::string& given_name) const {
  const std::string name = NormalizeUserName(given_name);
  std::lock_guard lock(mutex_);
  // The exact row first; else one stored before names were normalised ("Alice").
  auto query = db_.Prepare(
      "SELECT id, name, email FROM users WHERE name = ? OR lower(trim(name)) = ? "
      "ORDER BY name = ? DESC, id LIMIT 1");
  query.Bind(1, name).Bind(2, name).Bind(3, name);
  if (!query.Step()) return std::nullopt;
  return User{query.Int(0), query.Text(1), query.Text(2)};
}

std::optional<User> HubStore::UserById(row_t id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT id, name, email FROM users WHERE id = ?");
  query.Bind(1, id);
  if (!query.Step()) return std::nullopt;
  return User{query.Int(0), query.Text(1), query.Text(2)};
}

bool HubStore::CheckPassword(const std::string& given_name, const std::string& password) const {
  std::string hash;
  bool known = false;
  {
    const std::string name = NormalizeUserName(given_name);
    std::lock_guard lock(mutex_);
    auto query = db_.Prepare(
        "SELECT password_hash FROM users WHERE name = ? OR lower(trim(name)) = ? "
        "ORDER BY name = ? DESC, id LIMIT 1");
    query.Bind(1, name).Bind(2, name).Bind(3, name);
    if (query.Step()) {
      hash = query.Text(0);
      known = true;
    }
  }
  if (!known) {
    // An unknown name costs the same Argon2id verification as a known one, so the answer's
    // time does not tell which user names exist.
    static const std::string dummy = [] {
      char buffer[crypto_pwhash_STRBYTES];
      const char secret[] = "piazza-unknown-user";
      if (crypto_pwhash_str(buffer, secret, sizeof(secret) - 1, crypto_pwhash_OPSLIMIT_INTERACTIVE,
                            crypto_pwhash_MEMLIMIT_INTERACTIVE) != 0) {
        return std::string();
      }
      return std::string(buffer);
    }();
    if (!dummy.empty()) {
      [[maybe_unused]] const int ignored =
          crypto_pwhash_str_verify(dummy.c_str(), password.data(), password.size());
    }
    return false;
  }
  // Verified outside the lock: Argon2id takes a tenth of a second by design.
  return crypto_pwhash_str_verify(hash.c_str(), password.data(), password.size()) == 0;
}

size_t HubStore::NumUsers() const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT COUNT(*) FROM users");
  query.Step();
  return static_cast<size_t>(query.Int(0));
}

size_t HubStore::PurgeDeadTokens() {
  std::lock_guard lock(mutex_);
  return PurgeDeadTokensLocked();
}

size_t HubStore::PurgeDeadTokensLocked() {
  auto purge = db_.Prepare(
      "DELETE FROM tokens WHERE expires <= ?1 OR join_link IN (SELECT id FROM join_links WHERE "
      "revoked IS NOT NULL OR expires <= ?1)");
  purge.Bind(1, NowSeconds()).Run();
  return static_cast<size_t>(db_.Changes());
}

std::string HubStore::IssueToken(row_t user_id, double lifetime_s) {
  const std::string token = RandomSecret();
  std::lock_guard lock(mutex_);
  PurgeDeadTokensLocked();  // One indexed-by-nothing scan of a small table per login.
  db_.Prepare("INSERT INTO tokens(hash, user_id, expires) VALUES(?, ?, ?)")
      .Bind(1, HashCode(token))
      .Bind(2, user_id)
      .Bind(3, NowSeconds() + lifetime_s)
      .Run();
  return token;
}

std::optional<User> HubStore::UserForToken(const std::string& token) {
  if (token.empty()) return std::nullopt;
  std::lock_guard lock(mutex_);
  // A token from a join link lives only as long as its link: expired or revoked, it is gone.
  auto query = db_.Prepare(
      "SELECT users.id, users.name, users.email, join_links.job_id, join_links.kind FROM tokens "
      "JOIN users ON users.id = tokens.user_id LEFT JOIN join_links ON join_links.id = "
      "tokens.join_link WHERE tokens.hash = ?1 AND tokens.expires > ?2 AND (tokens.join_link IS "
      "NULL OR (join_links.revoked IS NULL AND join_links.expires > ?2))");
  query.Bind(1, HashCode(token)).Bind(2, NowSeconds());
  if (!query.Step()) return std::nullopt;
  User user{query.Int(0), query.Text(1), query.Text(2)};
  if (!query.IsNull(3)) {
    user.scope_job = query.Int(3);
    user.view_only = JoinKindFromName(query.Text(4)) == JoinKind::kView;
    user.holder = HashCode(token);
  }
  return user;
}

JoinLinkRecord HubStore::CreateJoinLink(row_t job_id, row_t user_id, JoinKind kind,
                                        double lifetime_s) {
  if (!(lifetime_s > 0) || lifetime_s > 366 * 24 * 3600.0) {
    throw HubError(ErrorKind::kBadRequest, "a join link lasts more than 0 and at most 366 days");
  }
  JoinLinkRecord link;
  link.job_id = job_id;
  link.user_id = user_id;
  link.kind = kind;
  link.created = NowSeconds();
  link.expires = link.created + lifetime_s;
  link.code = RandomSecret();
  std::lock_guard lock(mutex_);
  db_.Prepare(
         "INSERT INTO join_links(hash, job_id, user_id, kind, created, expires) VALUES(?, ?, ?, "
         "?, ?, ?)")
      .Bind(1, HashCode(link.code))
      .Bind(2, job_id)
      .Bind(3, user_id)
      .Bind(4, JoinKindName(kind))
      .Bind(5, link.created)
      .Bind(6, link.expires)
      .Run();
  link.id = db_.LastInsertRowId();
  return link;
}

std::optional<std::pair<std::string, JoinLinkRecord>> HubStore::IssueJoinToken(
    const std::string& code) {
  if (code.empty()) return std::nullopt;
  const double now = NowSeconds();
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(std::string("SELECT ") + kJoinLinkColumns +
                           " FROM join_links WHERE hash = ? AND revoked IS NULL AND expires > ?");
  query.Bind(1, HashCode(code)).Bind(2, now);
  if (!query.Step()) return std::nullopt;
  const JoinLinkRecord link = ReadJoinLink(query);
  const std::string token = RandomSecret();
  db_.Prepare("INSERT INTO tokens(hash, user_id, expires, join_link) VALUES(?, ?, ?, ?)")
      .Bind(1, HashCode(token))
      .Bind(2, link.user_id)
      .Bind(3, link.expires)
      .Bind(4, link.id)
      .Run();
  return std::make_pair(token, link);
}

std::vector<JoinLinkRecord> HubStore::JoinLinks(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(std::string("SELECT ") + kJoinLinkColumns +
                           " FROM join_links WHERE job_id = ? ORDER BY id");
  query.Bind(1, job_id);
  std::vector<JoinLinkRecord> links;
  while (query.Step()) links.push_back(ReadJoinLink(query));
  return links;
}

bool HubStore::RevokeJoinLink(row_t job_id, row_t link_id) {
  std::lock_guard lock(mutex_);
  SqliteTransaction transaction(db_);
  db_.Prepare("UPDATE join_links SET revoked = ? WHERE id = ? AND job_id = ? AND revoked IS NULL")
      .Bind(1, NowSeconds())
      .Bind(2, link_id)
      .Bind(3, job_id)
      .Run();
  const bool changed = db_.Changes() > 0;
  // Only tokens of a link of this job: the id alone could name another job's link.
  db_.Prepare(
         "DELETE FROM tokens WHERE join_link IN (SELECT id FROM join_links WHERE id = ? AND "
         "job_id = ?)")
      .Bind(1, link_id)
      .Bind(2, job_id)
      .Run();
  transaction.Commit();
  if (changed) return true;
  return db_.Prepare("SELECT 1 FROM join_links WHERE id = ? AND job_id = ?")
      .Bind(1, link_id)
      .Bind(2, job_id)
      .Step();
}

void HubStore::RevokeToken(const std::string& token) {
  std::lock_guard lock(mutex_);
  db_.Prepare("DELETE FROM tokens WHERE hash = ?").Bind(1, HashCode(token)).Run();
}

DeviceRecord HubStore::RegisterDevice(row_t user_id, const std::string& manufacturer,
                                      const std::string& model, const std::string& os) {
  if (manufacturer.empty() && model.empty()) {
    throw HubError(ErrorKind::kBadRequest, "a device needs a manufacturer or a model");
  }
  CheckPlainText("a device's manufacturer", manufacturer, 128);
  CheckPlainText("a device's model", model, 128);
  CheckPlainText("a device's OS", os, 128);
  const auto user = UserById(user_id);
  if (!user) throw HubError(ErrorKind::kUnauthorized, "unknown user");
  Device device;
  device.account = user->name;
  device.manufacturer = manufacturer;
  device.model = model;
  device.os = os;
  const std::string key = device.StableKey();
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, user_id, stable_key, manufacturer, model, os FROM devices WHERE stable_key = ?");
  query.Bind(1, key);
  if (query.Step()) {
    if (query.Int(1) != user_id) {
      // Another account's device (a data folder from before names were normalised): never
      // hand it over.
      throw HubError(ErrorKind::kConflict,
                     "this device is registered to another account; log in as its owner");
    }
    return DeviceRecord{query.Int(0),  query.Int(1),  query.Text(2),
                        query.Text(3), query.Text(4), query.Text(5)};
  }
  db_.Prepare(
         "INSERT INTO devices(user_id, stable_key, manufacturer, model, os, created) "
         "VALUES(?, ?, ?, ?, ?, ?)")
      .Bind(1, user_id)
      .Bind(2, key)
      .Bind(3, manufacturer)
      .Bind(4, model)
      .Bind(5, os)
      .Bind(6, NowSeconds())
      .Run();
  return DeviceRecord{db_.LastInsertRowId(), user_id, key, manufacturer, model, os};
}

std::optional<DeviceRecord> HubStore::DeviceById(row_t id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, user_id, stable_key, manufacturer, model, os FROM devices WHERE id = ?");
  query.Bind(1, id);
  if (!query.Step()) return std::nullopt;
  return DeviceRecord{query.Int(0),  query.Int(1),  query.Text(2),
                      query.Text(3), query.Text(4), query.Text(5)};
}

Job HubStore::CreateJob(row_t owner_id, const std::string& name) {
  if (name.empty() || name.size() > 128) {
    throw HubError(ErrorKind::kBadRequest, "a job name has 1 to 128 characters");
  }
  CheckPlainText("a job name", name, 128);
  std::lock_guard lock(mutex_);
  if (db_.Prepare("SELECT 1 FROM jobs WHERE name = ?").Bind(1, name).Step()) {
    throw HubError(ErrorKind::kConflict, "a job named '" + name + "' exists");
  }
  const double now = NowSeconds();
  db_.Prepare("INSERT INTO jobs(name, owner_id, created) VALUES(?, ?, ?)")
      .Bind(1, name)
      .Bind(2, owner_id)
      .Bind(3, now)
      .Run();
  return Job{db_.LastInsertRowId(), name, owner_id, now};
}

std::optional<Job> HubStore::JobById(row_t id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT id, name, owner_id, created FROM jobs WHERE id = ?");
  query.Bind(1, id);
  if (!query.Step()) return std::nullopt;
  return ReadJob(query);
}

std::optional<Job> HubStore::JobByName(const std::string& name) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT id, name, owner_id, created FROM jobs WHERE name = ?");
  query.Bind(1, name);
  if (!query.Step()) return std::nullopt;
  return ReadJob(query);
}

std::vector<Job> HubStore::AllJobs() const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT id, name, owner_id, created FROM jobs ORDER BY id");
  std::vector<Job> jobs;
  while (query.Step()) jobs.push_back(ReadJob(query));
  return jobs;
}

std::vector<Job> HubStore::JobsVisibleTo(row_t user_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, name, owner_id, created FROM jobs WHERE owner_id = ?1 OR id IN "
      "(SELECT job_id FROM contributors WHERE user_id = ?1) ORDER BY id");
  query.Bind(1, user_id);
  std::vector<Job> jobs;
  while (query.Step()) jobs.push_back(ReadJob(query));
  return jobs;
}

bool HubStore::CanAccess(row_t user_id, row_t job_id) const {
  std::lock_guard lock(mutex_);
  return db_
      .Prepare(
          "SELECT 1 FROM jobs WHERE id = ?1 AND (owner_id = ?2 OR EXISTS (SELECT 1 FROM "
          "contributors WHERE job_id = ?1 AND user_id = ?2))")
      .Bind(1, job_id)
      .Bind(2, user_id)
      .Step();
}

void HubStore::AddContributor(row_t job_id, row_t user_id) {
  std::lock_guard lock(mutex_);
  db_.Prepare("INSERT OR IGNORE INTO contributors(job_id, user_id, added) VALUES(?, ?, ?)")
      .Bind(1, job_id)
      .Bind(2, user_id)
      .Bind(3, NowSeconds())
      .Run();
}

bool HubStore::RemoveContributor(row_t job_id, row_t user_id) {
  std::lock_guard lock(mutex_);
  SqliteTransaction transaction(db_);
  db_.Prepare("DELETE FROM contributors WHERE job_id = ? AND user_id = ?")
      .Bind(1, job_id)
      .Bind(2, user_id)
      .Run();
  const bool removed = db_.Changes() > 0;
  // The invitation they accepted goes with them: its code would let them back in.
  db_.Prepare(
         "UPDATE invitations SET revoked = ? WHERE job_id = ? AND accepted_by = ? AND revoked IS "
         "NULL")
      .Bind(1, NowSeconds())
      .Bind(2, job_id)
      .Bind(3, user_id)
      .Run();
  transaction.Commit();
  return removed;
}

bool HubStore::FrameFileInUse(row_t job_id, const std::string& file) const {
  std::lock_guard lock(mutex_);
  return db_.Prepare("SELECT 1 FROM frames WHERE job_id = ? AND file = ?")
      .Bind(1, job_id)
      .Bind(2, file)
      .Step();
}

std::vector<row_t> HubStore::Contributors(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT user_id FROM contributors WHERE job_id = ? ORDER BY user_id");
  query.Bind(1, job_id);
  std::vector<row_t> users;
  while (query.Step()) users.push_back(query.Int(0));
  return users;
}

Invitation HubStore::CreateInvitation(row_t job_id, row_t invited_by, const std::string& email,
                                      double lifetime_s) {
  if (email.find('@') == std::string::npos) {
    throw HubError(ErrorKind::kBadRequest, "'" + email + "' is not an e-mail address");
  }
  const std::string code = RandomSecret();
  const double now = NowSeconds();
  std::lock_guard lock(mutex_);
  db_.Prepare(
         "INSERT INTO invitations(hash, job_id, email, invited_by, created, expires) "
         "VALUES(?, ?, ?, ?, ?, ?)")
      .Bind(1, HashCode(code))
      .Bind(2, job_id)
      .Bind(3, email)
      .Bind(4, invited_by)
      .Bind(5, now)
      .Bind(6, now + lifetime_s)
      .Run();
  return Invitation{job_id, email, code, db_.LastInsertRowId()};
}

std::vector<InvitationRecord> HubStore::Invitations(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, job_id, email, invited_by, created, expires, accepted_by, accepted, revoked "
      "FROM invitations WHERE job_id = ? ORDER BY id");
  query.Bind(1, job_id);
  std::vector<InvitationRecord> invitations;
  while (query.Step()) {
    InvitationRecord& record = invitations.emplace_back();
    record.id = query.Int(0);
    record.job_id = query.Int(1);
    record.email = query.Text(2);
    record.invited_by = query.Int(3);
    record.created = query.Real(4);
    record.expires = query.Real(5);
    if (!query.IsNull(6)) record.accepted_by = query.Int(6);
    if (!query.IsNull(7)) record.accepted = query.Real(7);
    if (!query.IsNull(8)) record.revoked = query.Real(8);
  }
  return invitations;
}

RevokeOutcome HubStore::RevokeInvitation(row_t job_id, row_t invitation_id) {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare("SELECT accepted_by FROM invitations WHERE id = ? AND job_id = ?");
  query.Bind(1, invitation_id).Bind(2, job_id);
  if (!query.Step()) return RevokeOutcome::kNotFound;
  if (!query.IsNull(0)) return RevokeOutcome::kAlreadyAccepted;
  db_.Prepare("UPDATE invitations SET revoked = ? WHERE id = ? AND revoked IS NULL")
      .Bind(1, NowSeconds())
      .Bind(2, invitation_id)
      .Run();
  return RevokeOutcome::kRevoked;
}

Job HubStore::AcceptInvitation(const std::string& code, row_t user_id) {
  std::lock_guard lock(mutex_);
  SqliteTransaction transaction(db_);
  auto query = db_.Prepare(
      "SELECT job_id, expires, accepted_by FROM invitations WHERE hash = ? AND revoked IS NULL");
  query.Bind(1, HashCode(code));
  if (!query.Step() || query.Real(1) < NowSeconds()) {
    throw HubError(ErrorKind::kNotFound, "no such invitation, or it has expired or was revoked");
  }
  const row_t job_id = query.Int(0);
  if (!query.IsNull(2) && query.Int(2) != user_id) {
    throw HubError(ErrorKind::kConflict, "this invitation was accepted by another user");
  }
  const double now = NowSeconds();
  db_.Prepare("UPDATE invitations SET accepted_by = ?, accepted = ? WHERE hash = ?")
      .Bind(1, user_id)
      .Bind(2, now)
      .Bind(3, HashCode(code))
      .Run();
  db_.Prepare("INSERT OR IGNORE INTO contributors(job_id, user_id, added) VALUES(?, ?, ?)")
      .Bind(1, job_id)
      .Bind(2, user_id)
      .Bind(3, now)
      .Run();
  auto job = db_.Prepare("SELECT id, name, owner_id, created FROM jobs WHERE id = ?");
  job.Bind(1, job_id);
  job.Step();
  Job result = ReadJob(job);
  transaction.Commit();
  return result;
}

SessionRecord HubStore::StartSession(row_t job_id, row_t device_id, row_t user_id,
                                     const std::string& holder) {
  std::lock_guard lock(mutex_);
  const double now = NowSeconds();
  db_.Prepare(
         "INSERT INTO sessions(job_id, device_id, user_id, started, holder) VALUES(?, ?, ?, ?, "
         "?)")
      .Bind(1, job_id)
      .Bind(2, device_id)
      .Bind(3, user_id)
      .Bind(4, now)
      .Bind(5, holder)
      .Run();
  return SessionRecord{db_.LastInsertRowId(), job_id, device_id, user_id, now,
                       std::nullopt,          holder};
}

std::optional<SessionRecord> HubStore::SessionById(row_t id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, job_id, device_id, user_id, started, ended, holder FROM sessions WHERE id = ?");
  query.Bind(1, id);
  if (!query.Step()) return std::nullopt;
  return ReadSession(query);
}

void HubStore::EndSession(row_t session_id) {
  std::lock_guard lock(mutex_);
  db_.Prepare("UPDATE sessions SET ended = ? WHERE id = ? AND ended IS NULL")
      .Bind(1, NowSeconds())
      .Bind(2, session_id)
      .Run();
}

std::vector<SessionRecord> HubStore::Sessions(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT id, job_id, device_id, user_id, started, ended, holder FROM sessions WHERE job_id "
      "= ? "
      "ORDER BY id");
  query.Bind(1, job_id);
  std::vector<SessionRecord> sessions;
  while (query.Step()) sessions.push_back(ReadSession(query));
  return sessions;
}

FrameRecord HubStore::AddFrame(const FrameRecord& frame, bool* duplicate) {
  std::lock_guard lock(mutex_);
  SqliteTransaction transaction(db_);
  auto existing = db_.Prepare(std::string("SELECT ") + kFrameColumns +
                              " FROM frames WHERE job_id = ? AND device_id = ? AND client_id = ?");
  existing.Bind(1, frame.job_id).Bind(2, frame.device_id).Bind(3, frame.client_id);
  if (existing.Step()) {
    FrameRecord stored = ReadFrame(existing);
    if (stored.sha256 != frame.sha256) {
      throw HubError(ErrorKind::kConflict,
                     "frame id '" + frame.client_id + "' was already used for a different image");
    }
    *duplicate = true;
    return stored;
  }
  db_.Prepare(
         "INSERT INTO frames(job_id, client_id, device_id, session_id, user_id, capture_time, "
         "focal_px, metadata, sha256, file, received, state, reason) "
         "VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)")
      .Bind(1, frame.job_id)
      .Bind(2, frame.client_id)
      .Bind(3, frame.device_id)
      .Bind(4, frame.session_id)
      .Bind(5, frame.user_id)
      .Bind(6, frame.capture_time)
      .Bind(7, frame.focal_px)
      .Bind(8, frame.metadata)
      .Bind(9, frame.sha256)
      .Bind(10, frame.file)
      .Bind(11, frame.received)
      .Bind(12, FrameStateName(frame.state))
      .Bind(13, frame.reason)
      .Run();
  FrameRecord stored = frame;
  stored.id = db_.LastInsertRowId();
  stored.first_with_client_id =
      !db_.Prepare("SELECT 1 FROM frames WHERE job_id = ? AND client_id = ? AND id < ?")
           .Bind(1, frame.job_id)
           .Bind(2, frame.client_id)
           .Bind(3, stored.id)
           .Step();
  transaction.Commit();
  *duplicate = false;
  return stored;
}

std::vector<FrameRecord> HubStore::Frames(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(std::string("SELECT ") + kFrameColumns +
                           " FROM frames WHERE job_id = ? ORDER BY id");
  query.Bind(1, job_id);
  std::vector<FrameRecord> frames;
  while (query.Step()) frames.push_back(ReadFrame(query));
  return frames;
}

std::map<row_t, FrameCounts> HubStore::CountFramesByDevice(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT device_id, state, COUNT(*), MAX(received) FROM frames WHERE job_id = ? "
      "GROUP BY device_id, state");
  query.Bind(1, job_id);
  std::map<row_t, FrameCounts> counts;
  while (query.Step()) {
    FrameCounts& device = counts[query.Int(0)];
    const FrameState state = FrameStateFromName(query.Text(1));
    const auto n = static_cast<size_t>(query.Int(2));
    device.total += n;
    if (state == FrameState::kRegistered) device.registered += n;
    if (state == FrameState::kFailed) device.failed += n;
    device.last_received = std::max(device.last_received, query.Real(3));
  }
  return counts;
}

std::vector<DeviceActivity> HubStore::DeviceActivityOf(row_t job_id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(
      "SELECT d.id, d.user_id, d.stable_key, d.manufacturer, d.model, d.os, u.name, COUNT(*), "
      "SUM(f.state = 'registered'), SUM(f.state = 'failed'), MAX(f.received) FROM frames AS f "
      "JOIN devices AS d ON d.id = f.device_id JOIN users AS u ON u.id = d.user_id "
      "WHERE f.job_id = ? GROUP BY d.id ORDER BY d.id");
  query.Bind(1, job_id);
  std::vector<DeviceActivity> devices;
  while (query.Step()) {
    DeviceActivity& row = devices.emplace_back();
    row.device = {query.Int(0),  query.Int(1),  query.Text(2),
                  query.Text(3), query.Text(4), query.Text(5)};
    row.account = query.Text(6);
    row.frames.total = static_cast<size_t>(query.Int(7));
    row.frames.registered = static_cast<size_t>(query.Int(8));
    row.frames.failed = static_cast<size_t>(query.Int(9));
    row.frames.last_received = query.Real(10);
  }
  return devices;
}

std::vector<FrameRecord> HubStore::FramesWithClientIds(
    row_t job_id, const std::vector<std::string>& client_ids) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(std::string("SELECT ") + kFrameColumns +
                           " FROM frames WHERE job_id = ? AND client_id = ? ORDER BY id");
  std::vector<FrameRecord> frames;
  for (const std::string& client_id : client_ids) {
    query.Bind(1, job_id).Bind(2, client_id);
    while (query.Step()) frames.push_back(ReadFrame(query));
    query.Reset();
  }
  return frames;
}

FrameCounts HubStore::CountFrames(row_t job_id) const {
  FrameCounts total;
  for (const auto& [device, counts] : CountFramesByDevice(job_id)) {
    total.total += counts.total;
    total.registered += counts.registered;
    total.failed += counts.failed;
    total.last_received = std::max(total.last_received, counts.last_received);
  }
  return total;
}

std::optional<FrameRecord> HubStore::FrameById(row_t id) const {
  std::lock_guard lock(mutex_);
  auto query = db_.Prepare(std::string("SELECT ") + kFrameColumns + " FROM frames WHERE id = ?");
  query.Bind(1, id);
  if (!query.Step()) return std::nullopt;
  return ReadFrame(query);
}

void HubStore::SetFrameStates(const std::vector<FrameStateUpdate>& updates) {
  if (updates.empty()) return;
  std::lock_guard lock(mutex_);
  SqliteTransaction transaction(db_);
  auto update = db_.Prepare("UPDATE frames SET state = ?, reason = ? WHERE id = ?");
  for (const FrameStateUpdate& change : updates) {
    update.Bind(1, FrameStateName(change.state))
        .Bind(2, change.reason)
        .Bind(3, change.frame_id)
        .Run();
    update.Reset();
  }
  transaction.Commit();
}

}  // namespace piazza::hub
