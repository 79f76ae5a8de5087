// The hub's database: accounts and Argon2id hashes, tokens, stable device ids, schema
// versions, idempotent frames; and the parsers the protocol rests on.

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <set>
#include <thread>
#include <tuple>

#include "core/hub/errors.h"
#include "core/hub/hub.h"
#include "core/hub/job_runtime.h"
#include "core/hub/model_versions.h"
#include "core/hub/sqlite.h"
#include "core/hub/store.h"
#include "core/util/file.h"
#include "net/api.h"
#include "net/http_message.h"
#include "net/web_pages.h"
#include "tests/scene/test_paths.h"

namespace piazza {
namespace {

class HubStoreTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = testing::FreshTempDir("hub_store"); }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  // A hub on the test's folder without reconstruction (as `piazza user add` opens one).
  hub::HubOptions OfflineOptions() const {
    hub::HubOptions options;
    options.data_dir = dir_;
    options.start_runtimes = false;
    return options;
  }
  std::filesystem::path dir_;
};

hub::ErrorKind KindOf(const std::function<void()>& call) {
  try {
    call();
  } catch (const hub::HubError& error) {
    return error.kind();
  }
  ADD_FAILURE() << "no HubError";
  return hub::ErrorKind::kBadRequest;
}

TEST_F(HubStoreTest, PasswordsAreHashedWithArgon2id) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "a@example.org");
  EXPECT_TRUE(store.CheckPassword("alice", "correct horse"));
  EXPECT_FALSE(store.CheckPassword("alice", "correct horsE"));
  EXPECT_FALSE(store.CheckPassword("nobody", "correct horse"));
  EXPECT_EQ(KindOf([&] { store.AddUser("alice", "another pass", ""); }), hub::ErrorKind::kConflict);
  EXPECT_EQ(KindOf([&] { store.AddUser("bob", "short", ""); }), hub::ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.AddUser("", "long enough", ""); }), hub::ErrorKind::kBadRequest);
  hub::SqliteDatabase db(dir_ / "hub.db");
  auto query = db.Prepare("SELECT password_hash FROM users WHERE id = ?");
  query.Bind(1, alice.id);
  ASSERT_TRUE(query.Step());
  EXPECT_EQ(query.Text(0).rfind("$argon2id$", 0), 0u) << query.Text(0);
  EXPECT_EQ(query.Text(0).find("correct horse"), std::string::npos);
}

// Issue 18, item 7: "Alice" or " alice" could register beside alice and share her device
// keys (they lower-case and trim the name). Names are normalised once, at registration and
// at login; a device key never changes hands.
TEST_F(HubStoreTest, UserNamesAreNormalisedSoNoLookAlikeTakesADevice) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser(" Alice\t", "correct horse", "");
  EXPECT_EQ(alice.name, "alice");
  for (const char* twin : {"alice", "ALICE", " alice", "alice "}) {
    EXPECT_EQ(KindOf([&] { store.AddUser(twin, "battery staple", ""); }), hub::ErrorKind::kConflict)
        << twin;
  }
  EXPECT_TRUE(store.CheckPassword("ALICE ", "correct horse"));
  ASSERT_TRUE(store.FindUser(" aLiCe"));
  EXPECT_EQ(store.FindUser(" aLiCe")->id, alice.id);
  EXPECT_EQ(KindOf([&] { store.AddUser("eve\nroot", "battery staple", ""); }),
            hub::ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.AddUser("   ", "battery staple", ""); }),
            hub::ErrorKind::kBadRequest);
  const auto device = store.RegisterDevice(alice.id, "Apple", "iPhone 4S", "iOS 9.3");
  const hub::User bob = store.AddUser("bob", "battery staple", "");
  EXPECT_NE(store.RegisterDevice(bob.id, "Apple", "iPhone 4S", "iOS 9.3").id, device.id);
}

// Issue 18, item 6 (timing part): an unknown name costs an Argon2id verification too, so the
// time of a failed login does not tell which names exist (it was 0.5 ms against 74 ms).
TEST_F(HubStoreTest, AnUnknownNameTakesAsLongAsAWrongPassword) {
  hub::HubStore store(dir_);
  store.AddUser("alice", "correct horse", "");
  const auto fastest = [&](const char* name) {
    double best = 1e9;
    for (int i = 0; i < 3; ++i) {
      const auto start = std::chrono::steady_clock::now();
      EXPECT_FALSE(store.CheckPassword(name, "wrong password"));
      best = std::min(
          best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    }
    return best;
  };
  fastest("nobody");  // The dummy hash is made on first use.
  const double known = fastest("alice"), unknown = fastest("nobody");
  std::printf("failed login: known name %.1f ms, unknown name %.1f ms\n", 1e3 * known,
              1e3 * unknown);
  EXPECT_GT(unknown, 0.5 * known);
}

// Issue 18, item 5: two hubs on one data folder both ran and overwrote each other's
// checkpoints. The second is refused with the holder's pid; offline tools still open it.
TEST_F(HubStoreTest, OneRunningHubPerDataFolder) {
  hub::HubOptions options;
  options.data_dir = dir_;
  auto first = std::make_unique<hub::Hub>(options);
  try {
    hub::Hub second(options);
    ADD_FAILURE() << "a second hub ran on the same data folder";
  } catch (const IoError& error) {
    const std::string message = error.what();
    EXPECT_NE(
        message.find("in use by another Piazza process (pid " + std::to_string(::getpid()) + ")"),
        std::string::npos)
        << message;
  }
  hub::HubOptions offline = options;
  offline.start_runtimes = false;  // piazza export / user add beside a running hub.
  EXPECT_NO_THROW(hub::Hub reader(offline));
  first.reset();  // The lock goes with the hub (and with its process, on a crash).
  EXPECT_NO_THROW(hub::Hub again(options));
  // Issue 18, item 8: the folder and the database (hashes, e-mails) are the owner's only.
  namespace fs = std::filesystem;
  EXPECT_EQ(fs::status(dir_).permissions() & fs::perms::all, fs::perms::owner_all);
  EXPECT_EQ(fs::status(dir_ / "hub.db").permissions() & fs::perms::all,
            fs::perms::owner_read | fs::perms::owner_write);
}

TEST_F(HubStoreTest, TokensExpireAndCanBeRevoked) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "");
  const std::string token = store.IssueToken(alice.id, 3600);
  EXPECT_EQ(token.size(), 64u);
  ASSERT_TRUE(store.UserForToken(token));
  EXPECT_EQ(store.UserForToken(token)->name, "alice");
  EXPECT_FALSE(store.UserForToken(token.substr(1) + "0"));
  const std::string expired = store.IssueToken(alice.id, -1);
  EXPECT_FALSE(store.UserForToken(expired));
  store.RevokeToken(token);
  EXPECT_FALSE(store.UserForToken(token));
  // Issue 18, item 8: tokens were never purged (one row per login, forever). Dead ones go
  // when the next token is issued and when the store opens.
  hub::SqliteDatabase db(dir_ / "hub.db");
  const auto count_tokens = [&db] {
    auto count = db.Prepare("SELECT COUNT(*) FROM tokens");
    return count.Step() ? count.Int(0) : -1;
  };
  for (int i = 0; i < 5; ++i) store.IssueToken(alice.id, -1);
  const std::string live = store.IssueToken(alice.id, 3600);
  EXPECT_EQ(count_tokens(), 1);  // Only the live one.
  EXPECT_TRUE(store.UserForToken(live));
  store.IssueToken(alice.id, -1);
  EXPECT_EQ(store.PurgeDeadTokens(), 1u);
  EXPECT_EQ(count_tokens(), 1);
  // Only a hash of the token is stored.
  auto query = db.Prepare("SELECT COUNT(*) FROM tokens WHERE hash = ?");
  query.Bind(1, live);
  ASSERT_TRUE(query.Step());
  EXPECT_EQ(query.Int(0), 0);
}

TEST_F(HubStoreTest, DevicesHaveAStableIdPerAccountAndHardware) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "");
  const hub::User bob = store.AddUser("bob", "battery staple", "");
  const auto a1 = store.RegisterDevice(alice.id, "Apple", "iPhone 4S", "iOS 9.3");
  const auto a2 = store.RegisterDevice(alice.id, " apple", "IPHONE 4S ", "iOS 9.3");
  const auto b1 = store.RegisterDevice(bob.id, "Apple", "iPhone 4S", "iOS 9.3");
  const auto a3 = store.RegisterDevice(alice.id, "Apple", "iPhone 4S", "iOS 10");
  EXPECT_EQ(a1.id, a2.id);
  EXPECT_NE(a1.id, b1.id);
  EXPECT_NE(a1.id, a3.id);
  EXPECT_EQ(KindOf([&] { store.RegisterDevice(alice.id, "", "", "x"); }),
            hub::ErrorKind::kBadRequest);
}

// Names end up in log lines and pages: a newline or NUL could forge a log line, and a 5 MiB
// device model fills the log (issue 18, item 8).
TEST_F(HubStoreTest, NamesWithControlCharactersOrWithoutBoundsAreRefused) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "");
  using hub::ErrorKind;
  EXPECT_EQ(KindOf([&] { store.RegisterDevice(alice.id, "Acme", "X\n[info] forged", "1"); }),
            ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.RegisterDevice(alice.id, "Acme", std::string("X\0Y", 3), "1"); }),
            ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.RegisterDevice(alice.id, "Acme", "X", std::string(5 << 20, 'a')); }),
            ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.RegisterDevice(alice.id, std::string(129, 'a'), "X", "1"); }),
            ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.CreateJob(alice.id, "site\r\nforged"); }), ErrorKind::kBadRequest);
  EXPECT_EQ(KindOf([&] { store.AddUser("eve\nroot", "correct horse", ""); }),
            ErrorKind::kBadRequest);
  // UTF-8 and ordinary punctuation stay allowed.
  EXPECT_NO_THROW(store.RegisterDevice(alice.id, "Xiaomi", "Redmi Note 12 \xc3\xa9", "Android 14"));
  EXPECT_NO_THROW(store.CreateJob(alice.id, "Façade (north), 2026-12-20"));
}

TEST_F(HubStoreTest, EverythingSurvivesAReopenAndNewerSchemasAreRefused) {
  hub::row_t job_id = 0;
  {
    hub::HubStore store(dir_);
    const hub::User alice = store.AddUser("alice", "correct horse", "");
    job_id = store.CreateJob(alice.id, "site").id;
  }
  {
    hub::HubStore store(dir_);
    ASSERT_TRUE(store.JobByName("site"));
    EXPECT_EQ(store.JobByName("site")->id, job_id);
    EXPECT_TRUE(store.CheckPassword("alice", "correct horse"));
  }
  {
    hub::SqliteDatabase db(dir_ / "hub.db");
    db.Execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'");
  }
  try {
    hub::HubStore store(dir_);
    FAIL() << "a newer schema was opened";
  } catch (const hub::StoreError& error) {
    EXPECT_NE(std::string(error.what()).find("newer"), std::string::npos) << error.what();
  }
}

// Issue 17: join links open one job, for capture or view only, and end with their expiry or
// revocation, tokens included.
TEST_F(HubStoreTest, AJoinLinkOpensOneJobUntilItExpiresOrIsRevoked) {
  hub::Hub hub(OfflineOptions());
  const hub::User alice = hub.AddUser("alice", "correct horse", "");
  const hub::User bob = hub.AddUser("bob", "battery staple", "");
  const hub::Job site = hub.CreateJob(alice, "site");
  const hub::Job other = hub.CreateJob(alice, "other");
  const hub::Job bobs = hub.CreateJob(bob, "bobs");
  EXPECT_EQ(KindOf([&] { hub.CreateJoinLink(alice, bobs.id, hub::JoinKind::kCapture, 3600); }),
            hub::ErrorKind::kForbidden);
  hub::HubTestAccess::Store(hub).AddContributor(
      bobs.id, alice.id);  // A contributor, not the owner: no links.
  EXPECT_EQ(KindOf([&] { hub.CreateJoinLink(alice, bobs.id, hub::JoinKind::kCapture, 3600); }),
            hub::ErrorKind::kForbidden);
  const hub::JoinLinkResult bobs_link = hub.CreateJoinLink(bob, bobs.id, hub::JoinKind::kView, 60);
  const std::string bobs_token = hub.Join(bobs_link.link.code).token;

  const hub::JoinLinkResult capture =
      hub.CreateJoinLink(alice, site.id, hub::JoinKind::kCapture, 3600);
  EXPECT_EQ(capture.path, "/capture?job=" + std::to_string(site.id) + "#code=" + capture.link.code);
  const hub::JoinResult joined = hub.Join(capture.link.code);
  EXPECT_EQ(joined.job.id, site.id);
  const hub::User phone = hub.Authenticate(joined.token);
  EXPECT_EQ(phone.id, alice.id);
  EXPECT_EQ(phone.scope_job, site.id);
  EXPECT_FALSE(phone.view_only);
  ASSERT_EQ(hub.ListJobs(phone).size(), 1u);
  EXPECT_EQ(hub.ListJobs(phone)[0].id, site.id);
  EXPECT_EQ(KindOf([&] { hub.OpenJob(phone, other.id); }), hub::ErrorKind::kForbidden);
  EXPECT_EQ(KindOf([&] { hub.CreateJob(phone, "new"); }), hub::ErrorKind::kForbidden);
  EXPECT_EQ(KindOf([&] { hub.Invite(phone, site.id, "x@example.org"); }),
            hub::ErrorKind::kForbidden);
  EXPECT_EQ(KindOf([&] { hub.CreateJoinLink(phone, site.id, hub::JoinKind::kCapture, 60); }),
            hub::ErrorKind::kForbidden);
  const auto device = hub.RegisterDevice(phone, "Acme", "A1", "Android 14");
  const hub::SessionRecord session = hub.StartSession(phone, site.id, device.id);
  // A second phone with the same link is another holder: it cannot end the first's session.
  const hub::User second = hub.Authenticate(hub.Join(capture.link.code).token);
  EXPECT_NE(second.holder, phone.holder);
  EXPECT_EQ(KindOf([&] { hub.EndSession(second, site.id, session.id); }),
            hub::ErrorKind::kNotFound);
  EXPECT_EQ(KindOf([&] { hub.EndSession(alice, site.id, session.id); }), hub::ErrorKind::kNotFound);
  EXPECT_NO_THROW(hub.EndSession(phone, site.id, session.id));

  const hub::JoinLinkResult view = hub.CreateJoinLink(alice, site.id, hub::JoinKind::kView, 3600);
  const hub::User viewer = hub.Authenticate(hub.Join(view.link.code).token);
  EXPECT_TRUE(viewer.view_only);
  EXPECT_NO_THROW(hub.Frames(viewer, site.id));
  EXPECT_EQ(KindOf([&] { hub.StartSession(viewer, site.id, device.id); }),
            hub::ErrorKind::kForbidden);
  EXPECT_EQ(KindOf([&] { hub.RegisterDevice(viewer, "Acme", "A2", "x"); }),
            hub::ErrorKind::kForbidden);

  hub.RevokeJoinLink(alice, site.id, capture.link.id);
  EXPECT_EQ(KindOf([&] { hub.Authenticate(joined.token); }), hub::ErrorKind::kUnauthorized);
  EXPECT_EQ(KindOf([&] { hub.Join(capture.link.code); }), hub::ErrorKind::kUnauthorized);
  EXPECT_NO_THROW(hub.Authenticate(hub.Join(view.link.code).token));  // Only that link ended.
  EXPECT_EQ(KindOf([&] { hub.RevokeJoinLink(alice, other.id, view.link.id); }),
            hub::ErrorKind::kNotFound);  // Not a link of that job.
  // Naming another job's link through one's own job ends none of its tokens.
  EXPECT_EQ(KindOf([&] { hub.RevokeJoinLink(alice, site.id, bobs_link.link.id); }),
            hub::ErrorKind::kNotFound);
  EXPECT_NO_THROW(hub.Authenticate(bobs_token));

  const hub::JoinLinkResult brief =
      hub.CreateJoinLink(alice, site.id, hub::JoinKind::kCapture, 0.3);
  const std::string brief_token = hub.Join(brief.link.code).token;
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(KindOf([&] { hub.Authenticate(brief_token); }), hub::ErrorKind::kUnauthorized);
  EXPECT_EQ(KindOf([&] { hub.Join(brief.link.code); }), hub::ErrorKind::kUnauthorized);
  EXPECT_EQ(KindOf([&] { hub.Join("not a code"); }), hub::ErrorKind::kUnauthorized);
  EXPECT_EQ(KindOf([&] { hub.CreateJoinLink(alice, site.id, hub::JoinKind::kView, 0); }),
            hub::ErrorKind::kBadRequest);

  // Only hashes are stored.
  hub::SqliteDatabase db(dir_ / "hub.db");
  auto query = db.Prepare("SELECT hash FROM join_links");
  while (query.Step()) EXPECT_NE(query.Text(0), capture.link.code);
}

// A data folder of the first schema (before join links, revocable invitations and frame ids
// per device) opens, migrates and keeps its data.
TEST_F(HubStoreTest, AVersionOneDatabaseIsMigrated) {
  std::string token;
  hub::FrameRecord frame;
  hub::Invitation invitation;
  {
    hub::HubStore store(dir_);
    const hub::User alice = store.AddUser("alice", "correct horse", "");
    token = store.IssueToken(alice.id, 3600);
    const hub::Job job = store.CreateJob(alice.id, "old");
    frame.job_id = job.id;
    frame.device_id = store.RegisterDevice(alice.id, "Acme", "One", "1").id;
    frame.session_id = store.StartSession(job.id, frame.device_id, alice.id).id;
    frame.user_id = alice.id;
    frame.client_id = "f1";
    frame.metadata = "{}";
    frame.sha256 = std::string(64, 'a');
    frame.file = "images/f1.jpg";
    bool duplicate = false;
    frame = store.AddFrame(frame, &duplicate);
    invitation = store.CreateInvitation(job.id, alice.id, "bob@example.org", 3600);
  }
  {
    hub::SqliteDatabase db(dir_ / "hub.db");
    db.Execute(
        "DROP TABLE join_links; ALTER TABLE tokens DROP COLUMN join_link; ALTER TABLE sessions "
        "DROP COLUMN holder; ALTER TABLE invitations RENAME TO invitations_now; "
        "CREATE TABLE invitations(hash TEXT PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES "
        "jobs(id), email TEXT NOT NULL, invited_by INTEGER NOT NULL REFERENCES users(id), created "
        "REAL NOT NULL, expires REAL NOT NULL, accepted_by INTEGER REFERENCES users(id), accepted "
        "REAL); INSERT INTO invitations SELECT hash, job_id, email, invited_by, created, expires, "
        "accepted_by, accepted FROM invitations_now; DROP TABLE invitations_now; "
        "ALTER TABLE frames RENAME TO frames_now; "
        "CREATE TABLE frames(id INTEGER PRIMARY KEY, job_id INTEGER NOT NULL REFERENCES jobs(id), "
        "client_id TEXT NOT NULL, device_id INTEGER NOT NULL REFERENCES devices(id), "
        "session_id INTEGER NOT NULL REFERENCES sessions(id), "
        "user_id INTEGER NOT NULL REFERENCES users(id), capture_time REAL NOT NULL, focal_px "
        "REAL, metadata TEXT NOT NULL, sha256 TEXT NOT NULL, file TEXT NOT NULL, received REAL "
        "NOT NULL, state TEXT NOT NULL, reason TEXT NOT NULL, UNIQUE(job_id, client_id)); "
        "INSERT INTO frames SELECT * FROM frames_now; DROP TABLE frames_now; "
        "CREATE INDEX frames_by_job ON frames(job_id, id); "
        "UPDATE meta SET value = '1' WHERE key = 'schema_version'");
  }
  hub::HubStore store(dir_);
  ASSERT_TRUE(store.UserForToken(token));
  EXPECT_EQ(store.UserForToken(token)->scope_job, 0);
  const hub::Job job = store.CreateJob(store.FindUser("alice")->id, "site");
  const auto link = store.CreateJoinLink(job.id, job.owner_id, hub::JoinKind::kView, 60);
  EXPECT_TRUE(store.IssueJoinToken(link.code));
  const auto invitations = store.Invitations(frame.job_id);
  ASSERT_EQ(invitations.size(), 1u);
  EXPECT_EQ(invitations[0].id, invitation.id);
  EXPECT_EQ(invitations[0].email, "bob@example.org");
  const hub::User bob = store.AddUser("bob", "battery staple", "");
  EXPECT_EQ(store.AcceptInvitation(invitation.code, bob.id).id, frame.job_id);
  const auto frames = store.Frames(frame.job_id);
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0].id, frame.id);
  EXPECT_EQ(frames[0].sha256, frame.sha256);
  EXPECT_EQ(hub::EngineImageName(frames[0]), "f1.jpg");  // The name checkpoints know.
  // Another device may now use the same frame id in the job; the engine tells them apart.
  hub::FrameRecord other = frame;
  other.device_id = store.RegisterDevice(frame.user_id, "Acme", "Two", "1").id;
  other.session_id = store.StartSession(frame.job_id, other.device_id, frame.user_id).id;
  other.sha256 = std::string(64, 'b');
  bool duplicate = true;
  other = store.AddFrame(other, &duplicate);
  EXPECT_FALSE(duplicate);
  EXPECT_FALSE(other.first_with_client_id);
  EXPECT_EQ(hub::EngineImageName(other), "f1@d" + std::to_string(other.device_id) + ".jpg");
  EXPECT_FALSE(store.FrameById(other.id)->first_with_client_id);
  EXPECT_TRUE(store.FrameById(frame.id)->first_with_client_id);
  // The same device reusing its id for other bytes is still refused.
  hub::FrameRecord reused = frame;
  reused.sha256 = std::string(64, 'c');
  EXPECT_THROW(store.AddFrame(reused, &duplicate), hub::HubError);
  // Its retry with the same bytes is a duplicate.
  EXPECT_EQ(store.AddFrame(frame, &duplicate).id, frame.id);
  EXPECT_TRUE(duplicate);
}

// Kept model versions: saved when the model has grown by 10 frames and 25 %, and at idle;
// read back exactly; a damaged file is skipped in the list and refused when opened.
TEST_F(HubStoreTest, ModelVersionsAreKeptAsTheModelGrowsAndReadBackExactly) {
  const auto snapshot_of = [](uint64_t version, size_t cameras) {
    ModelSnapshot snapshot;
    snapshot.version = version;
    snapshot.num_models = 1;
    snapshot.num_frames = cameras + 1;
    for (size_t i = 0; i < cameras; ++i) {
      ModelSnapshot::CameraView view;
      view.image_id = static_cast<image_t>(i + 1);
      view.name = "frame" + std::to_string(i);
      view.device_id = static_cast<device_t>(1 + i % 2);
      view.session_id = 3;
      view.cam_from_world.rotation =
          Eigen::Quaterniond(Eigen::AngleAxisd(0.1 * i, Eigen::Vector3d::UnitY()));
      view.cam_from_world.translation = Eigen::Vector3d(0.5 * i, -1, 2);
      view.camera = Camera::Create(7, CameraModelId::kSimpleRadial, 1000.0 + i, 640, 480);
      snapshot.cameras.push_back(view);
    }
    for (size_t i = 0; i < 3 * cameras; ++i) {
      ModelSnapshot::PointView point;
      point.id = static_cast<point3D_t>(100 + i);
      point.xyz = Eigen::Vector3d(0.25 * i, 1.5, -3.0 / (i + 1));
      point.color = {static_cast<uint8_t>(i), 20, 30};
      point.devices = {1, 2};
      point.images = {1, 2, 3};
      point.track_length = 4;
      point.error = 0.5f + 0.01f * i;
      snapshot.points.push_back(point);
    }
    snapshot.devices[1] = Device{1, "alice", "Acme", "A1", "Android 14"};
    return snapshot;
  };
  hub::ModelVersions versions(dir_ / "versions");
  EXPECT_FALSE(versions.MaybeSave(snapshot_of(1, 1), false));  // Too small to keep.
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(2, 10), false));
  EXPECT_FALSE(versions.MaybeSave(snapshot_of(3, 19), false));  // 9 more frames.
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(4, 20), false));
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(5, 40), false));
  EXPECT_FALSE(versions.MaybeSave(snapshot_of(6, 49), false));  // 10 more, but under 25 %.
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(7, 50), false));
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(8, 50), true));   // The model at idle.
  EXPECT_FALSE(versions.MaybeSave(snapshot_of(8, 50), true));  // Already kept.
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(9, 51), true));   // Replaces idle version 8.
  const auto kept = [&] {
    std::vector<uint64_t> ids;
    for (const auto& info : hub::ModelVersions(dir_ / "versions").List())
      ids.push_back(info.version);
    return ids;
  };
  EXPECT_EQ(kept(), (std::vector<uint64_t>{2, 4, 5, 7, 9}));
  EXPECT_FALSE(std::filesystem::exists(dir_ / "versions" / "8.pzver"));
  EXPECT_TRUE(versions.MaybeSave(snapshot_of(10, 63), false));  // Growth: the idle one goes.
  EXPECT_EQ(kept(), (std::vector<uint64_t>{2, 4, 5, 7, 10}));

  const ModelSnapshot expected = snapshot_of(4, 20);
  const auto loaded = versions.Load(4);
  ASSERT_EQ(loaded->cameras.size(), expected.cameras.size());
  ASSERT_EQ(loaded->points.size(), expected.points.size());
  EXPECT_EQ(loaded->version, 4u);
  EXPECT_EQ(loaded->num_frames, expected.num_frames);
  for (size_t i = 0; i < expected.cameras.size(); ++i) {
    const auto& a = expected.cameras[i];
    const auto& b = loaded->cameras[i];
    EXPECT_EQ(a.image_id, b.image_id);
    EXPECT_EQ(a.name, b.name);
    EXPECT_EQ(a.device_id, b.device_id);
    EXPECT_EQ(a.cam_from_world.rotation.coeffs(), b.cam_from_world.rotation.coeffs());
    EXPECT_EQ(a.cam_from_world.translation, b.cam_from_world.translation);
    EXPECT_EQ(a.camera.params, b.camera.params);
  }
  for (size_t i = 0; i < expected.points.size(); ++i) {
    EXPECT_EQ(expected.points[i].xyz, loaded->points[i].xyz);
    EXPECT_EQ(expected.points[i].color, loaded->points[i].color);
    EXPECT_EQ(expected.points[i].devices, loaded->points[i].devices);
    EXPECT_EQ(expected.points[i].error, loaded->points[i].error);
  }
  EXPECT_EQ(loaded->devices.at(1).model, "A1");
  EXPECT_EQ(KindOf([&] { versions.Load(3); }), hub::ErrorKind::kNotFound);

  // A resume from an older checkpoint drops the versions after it.
  versions.DiscardAfter(7);
  EXPECT_EQ(kept(), (std::vector<uint64_t>{2, 4, 5, 7}));

  // A damaged file: left out of the list, refused (IoError) when opened.
  const auto path = dir_ / "versions" / "5.pzver";
  std::string bytes = ReadFileToString(path);
  WriteFileAtomic(path, bytes.substr(0, bytes.size() / 2));
  EXPECT_EQ(kept().size(), 4u);  // The header still reads.
  EXPECT_THROW(versions.Load(5), IoError);
  WriteFileAtomic(path, "garbage");
  EXPECT_EQ(kept().size(), 3u);
}

// A frame row for the store: `client_id` in `session` (its job, device and user), its image
// at images/<client id>.jpg.
hub::FrameRecord NewFrame(const hub::SessionRecord& session, const std::string& client_id) {
  hub::FrameRecord frame;
  frame.job_id = session.job_id;
  frame.client_id = client_id;
  frame.device_id = session.device_id;
  frame.session_id = session.id;
  frame.user_id = session.user_id;
  frame.metadata = "{}";
  frame.sha256 = hub::Sha256Hex(client_id + "@" + std::to_string(session.device_id));
  frame.file = "images/" + client_id + ".jpg";
  return frame;
}

TEST_F(HubStoreTest, AFrameIdIsStoredOnce) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "");
  const hub::Job job = store.CreateJob(alice.id, "site");
  const auto device = store.RegisterDevice(alice.id, "Acme", "A", "1");
  const auto session = store.StartSession(job.id, device.id, alice.id);
  hub::FrameRecord frame = NewFrame(session, "f1");
  bool duplicate = true;
  const auto first = store.AddFrame(frame, &duplicate);
  EXPECT_FALSE(duplicate);
  const auto again = store.AddFrame(frame, &duplicate);
  EXPECT_TRUE(duplicate);
  EXPECT_EQ(again.id, first.id);
  frame.sha256 = hub::Sha256Hex("image two");
  EXPECT_EQ(KindOf([&] { store.AddFrame(frame, &duplicate); }), hub::ErrorKind::kConflict);
  EXPECT_EQ(store.Frames(job.id).size(), 1u);
  store.SetFrameStates({{first.id, hub::FrameState::kFailed, "does not decode"}});
  EXPECT_EQ(store.FrameById(first.id)->state, hub::FrameState::kFailed);
  EXPECT_EQ(store.FrameById(first.id)->reason, "does not decode");
  // Counts per state and device, in SQL: f1 failed; f2 registered and f3 pending from a
  // second device.
  const auto other = store.RegisterDevice(alice.id, "Acme", "B", "1");
  frame.device_id = other.id;
  for (const std::string id : {"f2", "f3"}) {
    frame.client_id = id;
    frame.sha256 = hub::Sha256Hex(id);
    frame.received = id == "f2" ? 100.0 : 200.0;
    const auto stored = store.AddFrame(frame, &duplicate);
    if (id == "f2") store.SetFrameStates({{stored.id, hub::FrameState::kRegistered, ""}});
  }
  const hub::FrameCounts counts = store.CountFrames(job.id);
  EXPECT_EQ(counts.total, 3u);
  EXPECT_EQ(counts.registered, 1u);
  EXPECT_EQ(counts.failed, 1u);
  const auto by_device = store.CountFramesByDevice(job.id);
  ASSERT_EQ(by_device.size(), 2u);
  EXPECT_EQ(by_device.at(device.id).total, 1u);
  EXPECT_EQ(by_device.at(other.id).total, 2u);
  EXPECT_EQ(by_device.at(other.id).registered, 1u);
  EXPECT_DOUBLE_EQ(by_device.at(other.id).last_received, 200.0);
  // SHA-256 of "abc" (FIPS 180-2).
  EXPECT_EQ(hub::Sha256Hex("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

// Issue 19, item 5: every call compiled its statement again (also once per frame inside
// SetFrameStates' loop). A connection now compiles each text once; a statement given back is
// reset with its bindings cleared, and a text in use twice at once gets a second statement.
TEST_F(HubStoreTest, StatementsAreCompiledOncePerConnection) {
  hub::SqliteDatabase db(dir_ / "cache.db");
  db.Execute("CREATE TABLE t(id INTEGER PRIMARY KEY, value TEXT)");
  EXPECT_EQ(db.num_compiled(), 0u);
  for (int i = 0; i < 100; ++i) {
    db.Prepare("INSERT INTO t(value) VALUES(?)").Bind(1, "v" + std::to_string(i)).Run();
  }
  EXPECT_EQ(db.num_compiled(), 1u);
  {
    auto first = db.Prepare("SELECT value FROM t ORDER BY id");
    ASSERT_TRUE(first.Step());  // Left part way: given back, it must start over.
    EXPECT_EQ(first.Text(0), "v0");
    // The same text while the first is in use: a statement of its own, from the start.
    auto second = db.Prepare("SELECT value FROM t ORDER BY id");
    ASSERT_TRUE(second.Step());
    EXPECT_EQ(second.Text(0), "v0");
    ASSERT_TRUE(first.Step());
    EXPECT_EQ(first.Text(0), "v1");
  }
  EXPECT_EQ(db.num_compiled(), 3u);
  auto again = db.Prepare("SELECT value FROM t ORDER BY id");
  ASSERT_TRUE(again.Step());
  EXPECT_EQ(again.Text(0), "v0");
  EXPECT_EQ(db.num_compiled(), 3u);
  // Bindings do not carry over to the next user of a statement.
  db.Prepare("SELECT ?").Bind(1, int64_t{7}).Run();
  auto unbound = db.Prepare("SELECT ?");
  ASSERT_TRUE(unbound.Step());
  EXPECT_TRUE(unbound.IsNull(0));
  // A statement that does not compile is not cached, and the error names SQLite's reason.
  for (int i = 0; i < 2; ++i) {
    try {
      db.Prepare("SELECT x FROM no_such_table");
      ADD_FAILURE() << "compiled";
    } catch (const hub::StoreError& error) {
      EXPECT_NE(std::string(error.what()).find("no such table"), std::string::npos) << error.what();
    }
  }
  // A statement run many times in a loop, reset between runs, with new bindings each time.
  auto update = db.Prepare("UPDATE t SET value = ? WHERE id = ?");
  for (int64_t id = 1; id <= 100; ++id) {
    update.Bind(1, "w").Bind(2, id).Run();
    update.Reset();
    EXPECT_EQ(db.Changes(), 1);
  }
  auto count = db.Prepare("SELECT COUNT(*) FROM t WHERE value = 'w'");
  ASSERT_TRUE(count.Step());
  EXPECT_EQ(count.Int(0), 100);
}

// Issue 19, item 2: the desktop read the store behind the hub's back: a device and an account
// per row every 500 ms (1 + 2N queries), every frame row of the job on each click. It asks
// the hub now: the devices with their accounts and counts in one JOIN, a frame's image by two
// indexed lookups of its engine name.
TEST_F(HubStoreTest, TheDesktopsViewsOfDevicesAndImagesComeFromTheHub) {
  hub::Hub hub(OfflineOptions());
  const hub::User alice = hub.AddUser("alice", "correct horse", "");
  const hub::User bob = hub.AddUser("bob", "battery staple", "");
  const hub::Job job = hub.CreateJob(alice, "site");
  hub::HubTestAccess::Store(hub).AddContributor(job.id, bob.id);
  const auto phone = hub::HubTestAccess::Store(hub).RegisterDevice(alice.id, "Acme", "A", "1");
  const auto tablet = hub::HubTestAccess::Store(hub).RegisterDevice(bob.id, "Acme", "B", "2");
  const auto unused = hub::HubTestAccess::Store(hub).RegisterDevice(bob.id, "Acme", "C", "3");
  std::vector<hub::FrameRecord> stored;
  // Bob's tablet sends "f1" after Alice's phone did (its engine name gets "@d<device>"), and
  // a client id that itself looks like such a name.
  for (const auto& [device, user, client] :
       std::vector<std::tuple<hub::row_t, hub::row_t, std::string>>{
           {phone.id, alice.id, "f1"},
           {phone.id, alice.id, "f2"},
           {tablet.id, bob.id, "f1"},
           {tablet.id, bob.id, "x@d" + std::to_string(phone.id)}}) {
    hub::FrameRecord frame =
        NewFrame(hub::HubTestAccess::Store(hub).StartSession(job.id, device, user), client);
    frame.file = "images/" + std::to_string(stored.size()) + ".jpg";
    frame.received = 10.0 * static_cast<double>(stored.size() + 1);
    bool duplicate = false;
    stored.push_back(hub::HubTestAccess::Store(hub).AddFrame(frame, &duplicate));
  }
  hub::HubTestAccess::Store(hub).SetFrameStates(
      {{stored[0].id, hub::FrameState::kRegistered, ""},
       {stored[1].id, hub::FrameState::kFailed, "does not decode"}});

  const std::vector<hub::DeviceActivity> devices = hub.DevicesOf(job.id);
  ASSERT_EQ(devices.size(), 2u);  // The device that sent nothing is not listed.
  EXPECT_EQ(devices[0].device.id, phone.id);
  EXPECT_EQ(devices[0].device.model, "A");
  EXPECT_EQ(devices[0].account, "alice");
  EXPECT_EQ(devices[0].frames.total, 2u);
  EXPECT_EQ(devices[0].frames.registered, 1u);
  EXPECT_EQ(devices[0].frames.failed, 1u);
  EXPECT_DOUBLE_EQ(devices[0].frames.last_received, 20.0);
  EXPECT_EQ(devices[1].device.id, tablet.id);
  EXPECT_EQ(devices[1].device.stable_key, tablet.stable_key);
  EXPECT_EQ(devices[1].account, "bob");
  EXPECT_EQ(devices[1].frames.total, 2u);
  EXPECT_EQ(devices[1].frames.registered, 0u);
  EXPECT_DOUBLE_EQ(devices[1].frames.last_received, 40.0);
  EXPECT_NE(unused.id, 0);

  // Every frame's engine name leads to its own file, whichever reading of the name is right.
  std::set<std::string> names;
  for (const hub::FrameRecord& frame : hub::HubTestAccess::Store(hub).Frames(job.id)) {
    const std::string name = hub::EngineImageName(frame);
    names.insert(name);
    EXPECT_EQ(hub.FrameImageFile(job.id, name), hub.JobDir(job.id) / frame.file) << name;
  }
  EXPECT_EQ(names.size(), 4u);
  EXPECT_TRUE(hub.FrameImageFile(job.id, "f3.jpg").empty());
  EXPECT_TRUE(hub.FrameImageFile(job.id, "f1@d999.jpg").empty());
  EXPECT_TRUE(hub.FrameImageFile(job.id + 1, "f1.jpg").empty());
  EXPECT_EQ(hub.OwnerOf(job.id).name, "alice");
  EXPECT_EQ(KindOf([&] { hub.OwnerOf(job.id + 1); }), hub::ErrorKind::kNotFound);
  EXPECT_EQ(hub.AllJobs().size(), 1u);
}

// Issue 19, item 5: a frame state the store does not know was read as pending, silently.
TEST_F(HubStoreTest, AnUnknownFrameStateInTheDatabaseIsAnError) {
  hub::HubStore store(dir_);
  const hub::User alice = store.AddUser("alice", "correct horse", "");
  const hub::Job job = store.CreateJob(alice.id, "site");
  const auto device = store.RegisterDevice(alice.id, "Acme", "A", "1");
  const auto session = store.StartSession(job.id, device.id, alice.id);
  bool duplicate = false;
  const auto stored = store.AddFrame(NewFrame(session, "f1"), &duplicate);
  store.SetFrameStates({{stored.id, hub::FrameState::kRegistered, ""}});
  EXPECT_EQ(store.FrameById(stored.id)->state, hub::FrameState::kRegistered);
  {
    hub::SqliteDatabase db(dir_ / "hub.db");
    db.Prepare("UPDATE frames SET state = 'lost' WHERE id = ?").Bind(1, stored.id).Run();
  }
  EXPECT_THROW(store.FrameById(stored.id), hub::StoreError);
  EXPECT_THROW(store.CountFrames(job.id), hub::StoreError);
}

// The web pages: served from the built folder with their security policy; nothing outside
// it, and a clear answer when the pages were not built.
TEST_F(HubStoreTest, WebPagesAreServedFromTheBuiltFolderOnly) {
  const auto root = dir_ / "web";
  std::filesystem::create_directories(root / "assets");
  WriteFileAtomic(root / "capture.html", "<p>capture</p>");
  WriteFileAtomic(root / "viewer.html", "<p>viewer</p>");
  WriteFileAtomic(root / "assets" / "capture.js", "1;");
  WriteFileAtomic(root / "assets" / "selector-worker.js", "2;");
  WriteFileAtomic(dir_ / "secret.txt", "no");
  const net::WebPages pages(root);
  const auto get = [&](const std::string& target) { return pages.Serve(net::ParseTarget(target)); };
  const auto header = [](const net::HttpResponse& response, const std::string& name) {
    for (const auto& [key, value] : response.headers) {
      if (key == name) return value;
    }
    return std::string();
  };
  ASSERT_TRUE(get("/capture?job=3"));
  EXPECT_EQ(get("/capture?job=3")->body, "<p>capture</p>");
  EXPECT_EQ(get("/capture")->content_type, "text/html; charset=utf-8");
  EXPECT_EQ(get("/join?job=x")->body, "<p>capture</p>");
  EXPECT_EQ(get("/")->body, "<p>viewer</p>");
  EXPECT_EQ(get("/jobs/12")->body, "<p>viewer</p>");
  EXPECT_EQ(get("/invite")->body, "<p>viewer</p>");
  const auto script = get("/assets/capture.js");
  ASSERT_TRUE(script);
  EXPECT_EQ(script->content_type, "text/javascript; charset=utf-8");
  const std::string policy = header(*script, "Content-Security-Policy");
  EXPECT_NE(policy.find("script-src 'self';"), std::string::npos) << policy;
  EXPECT_EQ(policy.find("unsafe"), std::string::npos) << policy;
  EXPECT_EQ(header(*script, "X-Content-Type-Options"), "nosniff");
  // The selector worker may evaluate (OpenCV.js) but reach nothing.
  const std::string worker = header(*get("/assets/selector-worker.js"), "Content-Security-Policy");
  EXPECT_NE(worker.find("'unsafe-eval'"), std::string::npos);
  EXPECT_EQ(worker.find("connect-src"), std::string::npos);
  EXPECT_NE(worker.find("default-src 'none'"), std::string::npos);
  for (const char* refused : {"/assets/..%2Fsecret.txt", "/assets/.hidden", "/assets/missing.js",
                              "/assets/a/b.js", "/jobs/x"}) {
    const auto answer = get(refused);
    EXPECT_TRUE(!answer || answer->status == 404) << refused;
  }
  EXPECT_FALSE(get("/jobs/12/model"));
  const net::WebPages unbuilt(dir_ / "none");
  const auto missing = unbuilt.Serve(net::ParseTarget("/capture"));
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
  EXPECT_NE(missing->body.find("piazza_web"), std::string::npos);
}

TEST(HttpMessageTest, TargetsAreDecoded) {
  const net::Target target = net::ParseTarget("/api/v1/jobs/3/model?since=7&name=a%20b+c&flag");
  EXPECT_EQ(target.path, "/api/v1/jobs/3/model");
  EXPECT_EQ(target.Segments().size(), 5u);
  EXPECT_EQ(target.query.at("since"), "7");
  EXPECT_EQ(target.query.at("name"), "a b c");
  EXPECT_EQ(target.query.at("flag"), "");
  EXPECT_THROW(net::ParseTarget("api"), net::ParseError);
  EXPECT_THROW(net::ParseTarget("/a%2"), net::ParseError);
  EXPECT_THROW(net::ParseTarget("/a%zz"), net::ParseError);
}

// Issue 18, item 8: the request log showed 60 of an invitation code's 64 hex digits (the
// path cut at 80 characters) and, on a 500, the whole target with its ?token=.
TEST(HttpMessageTest, LoggedPathsCarryNoSecrets) {
  const std::string code(64, 'a');
  EXPECT_EQ(net::LoggablePath("/api/v1/invitations/" + code + "/accept"),
            "/api/v1/invitations/aaaa.../accept");
  EXPECT_EQ(net::LoggablePath("/api/v1/jobs/3/events?token=0123456789abcdef"),
            "/api/v1/jobs/3/events");
  EXPECT_EQ(net::LoggablePath("/api/v1/jobs/3/invitations"), "/api/v1/jobs/3/invitations");
  EXPECT_EQ(net::LoggablePath(std::string("/a\nb\x01\xff", 6)), "/a?b??");
  EXPECT_EQ(net::LoggablePath("/" + std::string(500, 'x')).size(), 120u);
}

TEST(HttpMessageTest, MultipartRoundTripsAndMalformedBodiesAreRefused) {
  const std::string binary("\x00\xff\r\n--x\r\n", 9);
  const auto [type, body] = net::BuildMultipart({{"metadata", "", "application/json", "{\"a\":1}"},
                                                 {"image", "f.jpg", "image/jpeg", binary}});
  const auto parts = net::ParseMultipart(type, body);
  ASSERT_EQ(parts.size(), 2u);
  EXPECT_EQ(parts[0].name, "metadata");
  EXPECT_EQ(parts[0].data, "{\"a\":1}");
  EXPECT_EQ(parts[1].filename, "f.jpg");
  EXPECT_EQ(parts[1].content_type, "image/jpeg");
  EXPECT_EQ(parts[1].data, binary);
  EXPECT_THROW(net::ParseMultipart("text/plain", body), net::ParseError);
  EXPECT_THROW(net::ParseMultipart("multipart/form-data", body), net::ParseError);
  // Every truncation is refused with a ParseError, never a crash.
  for (size_t size = 0; size + 8 < body.size(); ++size) {
    EXPECT_THROW(net::ParseMultipart(type, body.substr(0, size)), net::ParseError) << size;
  }
}

TEST(HttpMessageTest, FrameMetadataIsValidated) {
  const auto upload = [](const std::string& metadata) {
    return net::ParseFrameUpload({{"metadata", "", "", metadata}, {"image", "f", "", "x"}});
  };
  const hub::FrameUpload ok =
      upload(R"({"frame_id":"p1-0001","session":3,"capture_time":1.5,"focal_px":1200,)"
             R"("accelerometer":[[0.1,9.8,0.2]]})");
  EXPECT_EQ(ok.client_id, "p1-0001");
  EXPECT_EQ(ok.session_id, 3);
  EXPECT_DOUBLE_EQ(*ok.focal_px, 1200);
  EXPECT_THROW(upload("{"), net::ParseError);
  EXPECT_THROW(upload("[]"), net::ParseError);
  EXPECT_THROW(upload(R"({"session":3})"), net::ParseError);
  EXPECT_THROW(upload(R"({"frame_id":"a","session":"3"})"), net::ParseError);
  EXPECT_THROW(upload(R"({"frame_id":"a","session":3,"accelerometer":[[1,2]]})"), net::ParseError);
  EXPECT_THROW(upload(R"({"frame_id":"a","session":3,"capture_time":"now"})"), net::ParseError);
  EXPECT_THROW(net::ParseFrameUpload({{"metadata", "", "", "{}"}}), net::ParseError);
}

TEST(HttpMessageTest, TarHeadersHaveValidChecksums) {
  const std::string tar = net::MakeTar({{"sparse/cameras.txt", "hello"}});
  ASSERT_EQ(tar.size(), 512u + 512u + 1024u);
  EXPECT_EQ(tar.substr(0, 18), "sparse/cameras.txt");
  EXPECT_EQ(tar.substr(257, 5), "ustar");
  unsigned sum = 0;
  for (int i = 0; i < 512; ++i)
    sum += (i >= 148 && i < 156) ? ' ' : static_cast<unsigned char>(tar[i]);
  EXPECT_EQ(std::stoul(tar.substr(148, 6), nullptr, 8), sum);
  EXPECT_EQ(tar.substr(512, 5), "hello");
}

}  // namespace
}  // namespace piazza
