// The hub's protocol over a real server on loopback: every error answer, cross-user access,
// an invited contributor in a second session, idempotent uploads, the event WebSocket and
// the timeout for a client that stalls.

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <csignal>
#include <iostream>
#include <mutex>
#include <random>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include "core/hub/sqlite.h"
#include "core/image/image_header.h"
#include "core/scene/ply_io.h"
#include "core/synthetic/dataset.h"
#include "core/util/file.h"
#include "net/api.h"
#include "net/client.h"
#include "net/http_message.h"
#include "net/request_parsing.h"
#include "net/server.h"
#include "net/tls.h"
#include "tests/scene/test_paths.h"

namespace piazza {
namespace {

using nlohmann::json;

std::string TexturedJpeg(int seed, int width = 320, int height = 240) {
  cv::Mat image(height, width, CV_8UC3);
  cv::RNG rng(seed);
  rng.fill(image, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(image, image, cv::Size(5, 5), 1.5);
  std::vector<uchar> bytes;
  cv::imencode(".jpg", image, bytes);
  return std::string(bytes.begin(), bytes.end());
}

// A server on an ephemeral loopback port.
net::ServerOptions Loopback() {
  net::ServerOptions options;
  options.address = "127.0.0.1";
  options.port = 0;
  return options;
}

class HubApiTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::FreshTempDir("hub_api");
    hub::HubOptions options;
    options.data_dir = dir_;
    options.max_upload_bytes = 1u << 20;
    options.public_url = "http://hub.example:8080";
    Configure(options);
    hub_ = std::make_unique<hub::Hub>(options);
    for (const char* name : {"alice", "bob", "carol"}) {
      hub_->AddUser(name, std::string(name) + "-password", std::string(name) + "@example.org");
    }
    net::ServerOptions server_options = Loopback();
    server_options.threads = 2;
    server_options.read_timeout_s = 1.0;
    server_options.header_timeout_s = 1.0;
    server_options.max_request_bytes = options.max_upload_bytes + (64u << 10);
    server_ = std::make_unique<net::HubServer>(*hub_, server_options);
    server_->Start();
  }

  void TearDown() override {
    server_->Stop();
    hub_->Stop();
    std::filesystem::remove_all(dir_);
  }

  virtual void Configure(hub::HubOptions&) {}

  net::HubClient Client() { return net::HubClient(server_->url(), 10.0); }

  net::HubClient LoggedIn(const std::string& name) {
    net::HubClient client = Client();
    const auto login =
        client.PostJson("/api/v1/login", {{"name", name}, {"password", name + "-password"}});
    EXPECT_EQ(login.status, 200) << login.body;
    client.SetToken(login.Json()["token"].get<std::string>());
    return client;
  }

  int64_t CreateJob(net::HubClient& client, const std::string& name) {
    const auto created = client.PostJson("/api/v1/jobs", {{"name", name}});
    EXPECT_EQ(created.status, 201) << created.body;
    return created.Json()["id"].get<int64_t>();
  }

  // Registers a device and starts a session; returns the session id.
  int64_t StartSession(net::HubClient& client, int64_t job, const std::string& model) {
    const auto device = client.PostJson("/api/v1/devices",
                                        {{"manufacturer", "Acme"}, {"model", model}, {"os", "1"}});
    EXPECT_EQ(device.status, 201) << device.body;
    const auto session = client.PostJson("/api/v1/jobs/" + std::to_string(job) + "/sessions",
                                         {{"device", device.Json()["id"]}});
    EXPECT_EQ(session.status, 201) << session.body;
    return session.Json()["id"].get<int64_t>();
  }

  net::ClientResponse Upload(net::HubClient& client, int64_t job, const json& metadata,
                             const std::string& image) {
    const auto [type, body] =
        net::BuildMultipart({{"metadata", "", "application/json", metadata.dump()},
                             {"image", "frame.jpg", "image/jpeg", image}});
    return client.Post("/api/v1/jobs/" + std::to_string(job) + "/frames", type, body);
  }

  // One synthetic phone's frames `first` to `last` - 1, rendered at half resolution and
  // uploaded as "<prefix><index>" into `session`.
  void UploadRenderedFrames(net::HubClient& client, int64_t job, int64_t session,
                            const synthetic::SyntheticDataset& dataset, int first, int last,
                            const std::string& prefix) {
    const synthetic::Renderer renderer(dataset.scene);
    Camera camera = dataset.phones[0].camera;
    camera.width /= 2;
    camera.height /= 2;
    for (const int i : {0, 1, 2}) camera.params[i] /= 2;
    for (int i = first; i < last; ++i) {
      const cv::Mat image = renderer.Render(camera, dataset.phones[0].cams_from_world[i]).image;
      std::vector<uchar> jpeg;
      cv::imencode(".jpg", image, jpeg, {cv::IMWRITE_JPEG_QUALITY, 95});
      const json meta = {{"frame_id", prefix + std::to_string(i)},
                         {"session", session},
                         {"capture_time", 0.5 * i},
                         {"focal_px", camera.params[0]}};
      ASSERT_EQ(Upload(client, job, meta, std::string(jpeg.begin(), jpeg.end())).status, 201);
    }
  }

  std::filesystem::path dir_;
  std::unique_ptr<hub::Hub> hub_;
  std::unique_ptr<net::HubServer> server_;
};

TEST_F(HubApiTest, HealthAndUnknownRoutes) {
  net::HubClient client = Client();
  EXPECT_EQ(client.Get("/api/v1/health").status, 200);
  EXPECT_EQ(client.Get("/nothing/here").status, 404);
  EXPECT_EQ(client.Get("/api/v1/nothing").status, 401);  // Everything else needs a token.
  // Issue 18, item 8: TRACE and OPTIONS were answered 401; they are not served at all.
  for (const char* method : {"TRACE", "OPTIONS", "PUT", "PATCH"}) {
    const auto answer = Client().Request(method, "/api/v1/jobs", "", "");
    EXPECT_EQ(answer.status, 405) << method << ": " << answer.body;
  }
}

// Issue 19, item 3: routing was a chain of ifs, matched a second time by hand for the
// choice of pool and again for the token check. One table now serves all three; it lists
// exactly the routes docs/openapi.yaml describes (the WebSocket is the server's).
TEST_F(HubApiTest, TheRouteTableIsTheApiTheDocsDescribe) {
  std::set<std::pair<std::string, std::string>> documented;
  std::string path;
  const std::regex path_line("^  (/api/v1/[^:]*):\\s*$"), method_line("^    (get|post|delete):");
  std::istringstream yaml(ReadFileToString(PIAZZA_OPENAPI_YAML));
  for (std::string line; std::getline(yaml, line);) {
    std::smatch match;
    if (std::regex_match(line, match, path_line)) {
      path = match[1];
    } else if (line.size() > 2 && line.rfind("    ", 0) != 0 && line[0] != '#') {
      path.clear();  // Any other key at the paths' level or above ends a path.
    } else if (!path.empty() && std::regex_search(line, match, method_line)) {
      std::string method = match[1];
      std::transform(method.begin(), method.end(), method.begin(), ::toupper);
      if (path != "/api/v1/jobs/{job}/events") documented.insert({method, path});
    }
  }
  std::set<std::pair<std::string, std::string>> routed;
  for (const net::ApiRouter::RouteInfo& route : net::ApiRouter::Routes()) {
    EXPECT_TRUE(routed.insert({route.method, route.path}).second)
        << "twice: " << route.method << " " << route.path;
    // The table decides both: open routes are exactly these, slow ones include log-in.
    const bool open = route.path == "/api/v1/health" || route.path == "/api/v1/users" ||
                      route.path == "/api/v1/login" || route.path == "/api/v1/join" ||
                      route.path == "/api/v1/capture/settings";
    EXPECT_EQ(route.needs_token, !open) << route.method << " " << route.path;
    const auto traits = net::ApiRouter::Traits(route.method, net::ParseTarget(route.path + "?x=1"));
    EXPECT_EQ(traits.needs_token, route.needs_token) << route.path;
    EXPECT_EQ(traits.slow, route.slow) << route.path;
  }
  EXPECT_GT(routed.size(), 35u);
  EXPECT_EQ(routed, documented);
  EXPECT_TRUE(net::ApiRouter::Traits("POST", net::ParseTarget("/api/v1/login")).slow);  // Argon2id.
  // No route under /api/v1: the token first (then 404 or 405); a refused method: 405 first.
  EXPECT_TRUE(net::ApiRouter::Traits("GET", net::ParseTarget("/api/v1/nothing")).needs_token);
  EXPECT_FALSE(net::ApiRouter::Traits("TRACE", net::ParseTarget("/api/v1/jobs")).needs_token);

  // A path with routes under other methods: 405 with those in Allow (once the token is
  // checked); no route at all: 404; a job route for a job that is not there: 404.
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "routes");
  const std::string dense = "/api/v1/jobs/" + std::to_string(job) + "/dense/status";
  const auto wrong_method = alice.PostJson(dense, json::object());
  EXPECT_EQ(wrong_method.status, 405) << wrong_method.body;
  EXPECT_NE(wrong_method.body.find("use GET on"), std::string::npos) << wrong_method.body;
  const auto frames =
      alice.Request("DELETE", "/api/v1/jobs/" + std::to_string(job) + "/frames", "", "");
  EXPECT_EQ(frames.status, 405);
  EXPECT_NE(frames.body.find("GET, POST"), std::string::npos) << frames.body;
  EXPECT_EQ(Client().PostJson(dense, json::object()).status, 401);  // Token first.
  EXPECT_EQ(alice.Get("/api/v1/jobs/" + std::to_string(job) + "/nothing").status, 404);
  EXPECT_EQ(alice.Get("/api/v1/jobs/" + std::to_string(job) + "/model/extra").status, 404);
  EXPECT_EQ(alice.Get("/api/v1/jobs/999999").status, 404);
  EXPECT_EQ(alice.Get("/api/v1/jobs/1abc").status, 400);
  const auto detail = alice.Get("/api/v1/jobs/" + std::to_string(job));
  ASSERT_EQ(detail.status, 200) << detail.body;
  EXPECT_EQ(detail.Json()["name"], "routes");
  EXPECT_EQ(detail.Json()["frames"]["total"], 0);
}

TEST_F(HubApiTest, TokensAreRequiredAndChecked) {
  net::HubClient client = Client();
  EXPECT_EQ(client.Get("/api/v1/jobs").status, 401);
  client.SetToken("0123456789abcdef");
  const auto bad = client.Get("/api/v1/jobs");
  EXPECT_EQ(bad.status, 401);
  EXPECT_NE(bad.ErrorMessage().find("log in"), std::string::npos) << bad.body;
  const auto wrong =
      Client().PostJson("/api/v1/login", {{"name", "alice"}, {"password", "not-her-password"}});
  EXPECT_EQ(wrong.status, 401);
  net::HubClient alice = LoggedIn("alice");
  EXPECT_EQ(alice.Get("/api/v1/jobs").status, 200);
  // Issue 18, item 8: a token in the URL (kept in logs and histories) only opens WebSockets.
  const auto login =
      Client().PostJson("/api/v1/login", {{"name", "alice"}, {"password", "alice-password"}});
  const std::string token = login.Json()["token"].get<std::string>();
  EXPECT_EQ(Client().Get("/api/v1/jobs?token=" + token).status, 401);
  EXPECT_EQ(alice.PostJson("/api/v1/logout", json::object()).status, 200);
  EXPECT_EQ(alice.Get("/api/v1/jobs").status, 401);  // The token is revoked.
}

// Issue 18, item 6: logins had no rate limit. After 5 wrong passwords in a row an account
// waits 1 s, then 2, 4 ... (429, even with the right password); other accounts are not
// affected; the right password after the wait logs in and resets the count.
TEST_F(HubApiTest, RepeatedWrongPasswordsSlowTheAccountDown) {
  const auto login = [&](const std::string& name, const std::string& password) {
    return Client().PostJson("/api/v1/login", {{"name", name}, {"password", password}});
  };
  for (int i = 0; i < 5; ++i) EXPECT_EQ(login("alice", "guess " + std::to_string(i)).status, 401);
  const auto waiting = login("alice", "alice-password");
  EXPECT_EQ(waiting.status, 429) << waiting.body;
  EXPECT_NE(waiting.ErrorMessage().find("try again in"), std::string::npos) << waiting.body;
  EXPECT_EQ(login("ALICE", "alice-password").status, 429);  // The same account.
  EXPECT_EQ(login("bob", "bob-password").status, 200);
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));
  EXPECT_EQ(login("alice", "alice-password").status, 200);
  EXPECT_EQ(login("alice", "one more guess").status, 401);  // Counting starts again.
  EXPECT_EQ(login("alice", "alice-password").status, 200);
}

TEST_F(HubApiTest, RegistrationIsClosedUnlessOpened) {
  const auto response = Client().PostJson(
      "/api/v1/users", {{"name", "mallory"}, {"password", "long-enough-password"}});
  EXPECT_EQ(response.status, 403);
  EXPECT_NE(response.ErrorMessage().find("piazza user add"), std::string::npos);
}

TEST_F(HubApiTest, MalformedJsonIsABadRequestThatSaysWhatIsWrong) {
  net::HubClient alice = LoggedIn("alice");
  const auto broken = alice.Post("/api/v1/jobs", "application/json", "{\"name\": ");
  EXPECT_EQ(broken.status, 400);
  EXPECT_NE(broken.ErrorMessage().find("JSON"), std::string::npos) << broken.body;
  const auto missing = alice.PostJson("/api/v1/jobs", {{"title", "x"}});
  EXPECT_EQ(missing.status, 400);
  EXPECT_NE(missing.ErrorMessage().find("'name'"), std::string::npos) << missing.body;
  const auto wrong_type = alice.PostJson("/api/v1/jobs", {{"name", 42}});
  EXPECT_EQ(wrong_type.status, 400);
  EXPECT_EQ(alice.Get("/api/v1/jobs/abc").status, 400);
  EXPECT_EQ(alice.Get("/api/v1/jobs/999").status, 404);
}

// A document nested 200 000 deep overflowed the stack when the metadata was printed again
// (issue 18, item 1): bodies and metadata are refused past 32 levels or 1 MiB, before any
// parser or printer recurses, and the hub keeps answering.
TEST_F(HubApiTest, DeeplyNestedOrHugeJsonIsRefusedAndTheHubStaysUp) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "nested");
  const std::string deep = std::string(200000, '[') + std::string(200000, ']');
  const auto [type, body] =
      net::BuildMultipart({{"metadata", "", "application/json", deep},
                           {"image", "frame.jpg", "image/jpeg", TexturedJpeg(2)}});
  const auto nested = alice.Post("/api/v1/jobs/" + std::to_string(job) + "/frames", type, body);
  EXPECT_EQ(nested.status, 400) << nested.body;
  EXPECT_NE(nested.ErrorMessage().find("nested deeper than 32"), std::string::npos) << nested.body;
  const std::string wrapped = "{\"name\": " + std::string(40, '[') + std::string(40, ']') + "}";
  const auto deep_body = alice.Post("/api/v1/jobs", "application/json", wrapped);
  EXPECT_EQ(deep_body.status, 400);
  EXPECT_NE(deep_body.ErrorMessage().find("nested"), std::string::npos) << deep_body.body;
  // 32 levels are fine (the field is then of the wrong type, which is another 400).
  const std::string ok_depth = "{\"name\": " + std::string(31, '[') + std::string(31, ']') + "}";
  const auto shallow = alice.Post("/api/v1/jobs", "application/json", ok_depth);
  EXPECT_EQ(shallow.status, 400);
  EXPECT_EQ(shallow.ErrorMessage().find("nested"), std::string::npos) << shallow.body;
  // Brackets inside strings do not count.
  const auto in_string = alice.PostJson("/api/v1/jobs", {{"name", std::string(100, '[') + "\"{"}});
  EXPECT_NE(in_string.status, 500);
  EXPECT_EQ(in_string.ErrorMessage().find("nested"), std::string::npos) << in_string.body;
  const std::string huge = "{\"name\": \"" + std::string(net::kMaxJsonBytes, 'x') + "\"}";
  const auto too_big = alice.Post("/api/v1/jobs", "application/json", huge);
  EXPECT_EQ(too_big.status, 400) << too_big.body;
  EXPECT_NE(too_big.ErrorMessage().find("at most"), std::string::npos) << too_big.body;
  EXPECT_EQ(Client().Get("/api/v1/health").status, 200);
}

TEST_F(HubApiTest, OnlyOwnerAndContributorsSeeAJob) {
  net::HubClient alice = LoggedIn("alice");
  net::HubClient bob = LoggedIn("bob");
  const int64_t job = CreateJob(alice, "facade");
  EXPECT_EQ(alice.PostJson("/api/v1/jobs", {{"name", "facade"}}).status, 409);
  EXPECT_EQ(bob.Get("/api/v1/jobs/" + std::to_string(job)).status, 403);
  EXPECT_EQ(bob.Get("/api/v1/jobs/" + std::to_string(job) + "/model").status, 403);
  EXPECT_EQ(bob.Get("/api/v1/jobs").Json()["jobs"].size(), 0u);
  const auto device =
      bob.PostJson("/api/v1/devices", {{"manufacturer", "Acme"}, {"model", "B"}, {"os", "1"}});
  EXPECT_EQ(bob.PostJson("/api/v1/jobs/" + std::to_string(job) + "/sessions",
                         {{"device", device.Json()["id"]}})
                .status,
            403);
  // Bob cannot upload into Alice's session either.
  const int64_t session = StartSession(alice, job, "A");
  EXPECT_EQ(Upload(bob, job, {{"frame_id", "b1"}, {"session", session}}, TexturedJpeg(1)).status,
            403);
  EXPECT_EQ(hub::HubTestAccess::Store(*hub_).Frames(job).size(), 0u);
}

// Issue 18, item 2: a JPEG of a few hundred bytes whose header claims 20000 x 20000 was
// decoded at full size by the job thread (1.4-2.2 GB). The header is read at upload and
// such a frame refused (413) before anything decodes it; formats other than JPEG and PNG
// are refused too (422).
TEST_F(HubApiTest, AnImageThatClaimsTooManyPixelsIsRefusedUndecoded) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "bomb");
  const int64_t session = StartSession(alice, job, "A");
  cv::Mat small(16, 16, CV_8UC3, cv::Scalar(40, 80, 120));
  std::vector<uchar> jpeg;
  cv::imencode(".jpg", small, jpeg);
  std::string bomb(jpeg.begin(), jpeg.end());
  const size_t sof = bomb.find("\xFF\xC0");
  ASSERT_NE(sof, std::string::npos);
  for (const size_t at : {sof + 5, sof + 7}) {  // Height, then width: 20000 = 0x4E20.
    bomb[at] = '\x4E';
    bomb[at + 1] = '\x20';
  }
  ASSERT_LT(bomb.size(), 1000u);
  const auto refused = Upload(alice, job, {{"frame_id", "bomb"}, {"session", session}}, bomb);
  EXPECT_EQ(refused.status, 413) << refused.body;
  EXPECT_NE(refused.ErrorMessage().find("20000 x 20000"), std::string::npos) << refused.body;
  std::vector<uchar> bmp;
  cv::imencode(".bmp", small, bmp);
  const auto other_format = Upload(alice, job, {{"frame_id", "bmp"}, {"session", session}},
                                   std::string(bmp.begin(), bmp.end()));
  EXPECT_EQ(other_format.status, 422) << other_format.body;
  EXPECT_EQ(hub_->CountFrames(hub_->FindUser("alice").value(), job).total, 0u);
  // A genuine frame is still taken.
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "ok"}, {"session", session}}, TexturedJpeg(3)).status,
            201);
}

// Issue 18, item 8: a JPEG cut to a third was accepted (decoders fill the missing part with
// grey). The end-of-image marker after the first scan (JPEG) or the IEND chunk (PNG) must be
// there; an EXIF thumbnail's own end inside APP1 does not count; bytes after the end do not
// matter.
TEST_F(HubApiTest, AnImageCutShortIsRefused) {
  const std::string jpeg = TexturedJpeg(5);
  const auto header = ReadImageHeader(jpeg);
  ASSERT_TRUE(header.has_value());
  EXPECT_TRUE(header->complete);
  EXPECT_FALSE(ReadImageHeader(jpeg.substr(0, jpeg.size() / 3))->complete);
  EXPECT_FALSE(ReadImageHeader(jpeg.substr(0, jpeg.size() - 2))->complete);
  EXPECT_TRUE(ReadImageHeader(jpeg + std::string(100, '\0'))->complete);
  // A thumbnail (a whole small JPEG) in an APP1 segment, then the main image cut short.
  cv::Mat tiny(8, 8, CV_8UC3, cv::Scalar(10, 200, 30));
  std::vector<uchar> thumbnail;
  cv::imencode(".jpg", tiny, thumbnail);
  std::string app1 = "Exif";
  app1 += std::string(2, '\0');
  app1.append(thumbnail.begin(), thumbnail.end());
  const size_t length = app1.size() + 2;
  const std::string with_thumbnail = jpeg.substr(0, 2) + "\xFF\xE1" +
                                     static_cast<char>(length >> 8) +
                                     static_cast<char>(length & 0xFF) + app1 + jpeg.substr(2);
  EXPECT_TRUE(ReadImageHeader(with_thumbnail)->complete);
  EXPECT_FALSE(ReadImageHeader(with_thumbnail.substr(0, with_thumbnail.size() * 2 / 3))->complete);
  std::vector<uchar> png;
  cv::imencode(".png", cv::imdecode(std::vector<uchar>(jpeg.begin(), jpeg.end()), cv::IMREAD_COLOR),
               png);
  const std::string png_bytes(png.begin(), png.end());
  EXPECT_TRUE(ReadImageHeader(png_bytes)->complete);
  EXPECT_FALSE(ReadImageHeader(png_bytes.substr(0, png_bytes.size() / 3))->complete);

  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "cut");
  const int64_t session = StartSession(alice, job, "A");
  for (const std::string& cut :
       {jpeg.substr(0, jpeg.size() / 3), png_bytes.substr(0, png_bytes.size() / 3)}) {
    const auto refused = Upload(alice, job, {{"frame_id", "cut"}, {"session", session}}, cut);
    EXPECT_EQ(refused.status, 422) << refused.body;
    EXPECT_NE(refused.ErrorMessage().find("cut short"), std::string::npos) << refused.body;
  }
  EXPECT_EQ(hub_->CountFrames(hub_->FindUser("alice").value(), job).total, 0u);
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "whole"}, {"session", session}}, jpeg).status, 201);
}

// Issue 18, item 8: when SQLite failed after the image was written, the image stayed in the
// job's folder without a row (only the hub's own refusals removed it). An SQLite trigger
// that aborts every frame insert stands for a failing database.
TEST_F(HubApiTest, AFailedFrameInsertLeavesNoImageBehind) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "sqlite");
  const int64_t session = StartSession(alice, job, "A");
  {
    hub::SqliteDatabase db(dir_ / "hub.db");
    db.Execute(
        "CREATE TRIGGER fail_frames BEFORE INSERT ON frames "
        "BEGIN SELECT RAISE(ABORT, 'simulated failure'); END;");
  }
  const auto failed =
      Upload(alice, job, {{"frame_id", "f1"}, {"session", session}}, TexturedJpeg(2));
  EXPECT_EQ(failed.status, 500) << failed.body;
  size_t images = 0;
  for (const auto& entry : std::filesystem::recursive_directory_iterator(dir_)) {
    const std::string ext = entry.path().extension().string();
    images += ext == ".jpg" || ext == ".png" ? 1 : 0;
  }
  EXPECT_EQ(images, 0u);
  EXPECT_EQ(failed.body.find(dir_.string()), std::string::npos) << failed.body;  // No hub path.
  {
    hub::SqliteDatabase db(dir_ / "hub.db");
    db.Execute("DROP TRIGGER fail_frames;");
  }
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "f1"}, {"session", session}}, TexturedJpeg(2)).status,
            201);
}

// Issue 18, item 8: a full disk answered 500 with the hub's path in the message. The file size
// limit (RLIMIT_FSIZE, writes then fail with EFBIG like ENOSPC on a full disk) stands for a
// full disk: the upload gets 507 without a path, nothing is stored, and once there is room
// the same frame is taken.
TEST_F(HubApiTest, AFullDiskAnswers507WithoutAPath) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "full");
  const int64_t session = StartSession(alice, job, "A");
  const std::string image = TexturedJpeg(4, 1600, 1200);
  ASSERT_GT(image.size(), 200000u);
  rlimit old{};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &old), 0);
  const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
  rlimit tight = old;
  tight.rlim_cur = 100000;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &tight), 0);
  const auto full = Upload(alice, job, {{"frame_id", "big"}, {"session", session}}, image);
  setrlimit(RLIMIT_FSIZE, &old);
  std::signal(SIGXFSZ, old_handler);
  EXPECT_EQ(full.status, 507) << full.body;
  EXPECT_NE(full.ErrorMessage().find("no room"), std::string::npos) << full.body;
  EXPECT_EQ(full.body.find(dir_.string()), std::string::npos) << full.body;
  EXPECT_EQ(full.body.find("images"), std::string::npos) << full.body;
  EXPECT_EQ(hub_->CountFrames(hub_->FindUser("alice").value(), job).total, 0u);
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "big"}, {"session", session}}, image).status, 201);
}

TEST_F(HubApiTest, UploadErrorsAreAnsweredAndNothingStoredIsLost) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "errors");
  const int64_t session = StartSession(alice, job, "A");
  const std::string frames = "/api/v1/jobs/" + std::to_string(job) + "/frames";
  const json meta = {{"frame_id", "f1"}, {"session", session}, {"capture_time", 0.5}};
  const std::string image = TexturedJpeg(7);

  const auto not_multipart = alice.Post(frames, "application/json", "{}");
  EXPECT_EQ(not_multipart.status, 400);
  EXPECT_NE(not_multipart.ErrorMessage().find("multipart"), std::string::npos);
  const auto [type, body] = net::BuildMultipart({{"image", "a.jpg", "image/jpeg", image}});
  const auto no_metadata = alice.Post(frames, type, body);
  EXPECT_EQ(no_metadata.status, 400);
  EXPECT_NE(no_metadata.ErrorMessage().find("metadata"), std::string::npos);
  const auto truncated = alice.Post(frames, type, body.substr(0, body.size() / 2));
  EXPECT_EQ(truncated.status, 400);
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "f1"}}, image).status, 400);  // No session.
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "../escape"}, {"session", session}}, image).status,
            400);
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "f1"}, {"session", session}, {"focal_px", -3}}, image)
                .status,
            400);
  EXPECT_EQ(
      Upload(alice, job, {{"frame_id", "f1"}, {"session", session}, {"gravity", {1, 2}}}, image)
          .status,
      400);
  const auto garbage = Upload(alice, job, meta, std::string(5000, 'x'));
  EXPECT_EQ(garbage.status, 422);
  EXPECT_NE(garbage.ErrorMessage().find("image"), std::string::npos);
  const auto huge = Upload(alice, job, meta, std::string(2u << 20, '\xff'));
  EXPECT_EQ(huge.status, 413);
  EXPECT_EQ(hub::HubTestAccess::Store(*hub_).Frames(job).size(), 0u);

  // Stored once: a retry with the same id and image is acknowledged as a duplicate; the same
  // id with another image is a conflict and leaves the stored frame alone.
  const auto first = Upload(alice, job, meta, image);
  ASSERT_EQ(first.status, 201) << first.body;
  const auto retry = Upload(alice, job, meta, image);
  EXPECT_EQ(retry.status, 200);
  EXPECT_TRUE(retry.Json()["duplicate"].get<bool>());
  EXPECT_EQ(retry.Json()["id"], first.Json()["id"]);
  EXPECT_EQ(Upload(alice, job, meta, TexturedJpeg(8)).status, 409);
  const auto stored = hub::HubTestAccess::Store(*hub_).Frames(job);
  ASSERT_EQ(stored.size(), 1u);
  EXPECT_EQ(stored[0].sha256, hub::Sha256Hex(image));
  EXPECT_EQ(ReadFileToString(hub_->JobDir(job) / stored[0].file), image);
  EXPECT_DOUBLE_EQ(stored[0].capture_time, 0.5);

  // An ended session takes no more frames.
  EXPECT_EQ(alice
                .PostJson("/api/v1/jobs/" + std::to_string(job) + "/sessions/" +
                              std::to_string(session) + "/end",
                          json::object())
                .status,
            200);
  EXPECT_EQ(Upload(alice, job, {{"frame_id", "f2"}, {"session", session}}, image).status, 400);
}

TEST_F(HubApiTest, AnInvitedContributorAddsFramesInASecondSession) {
  net::HubClient alice = LoggedIn("alice");
  net::HubClient bob = LoggedIn("bob");
  net::HubClient carol = LoggedIn("carol");
  const int64_t job = CreateJob(alice, "shared");
  const std::string job_path = "/api/v1/jobs/" + std::to_string(job);
  const int64_t first = StartSession(alice, job, "A");
  ASSERT_EQ(Upload(alice, job, {{"frame_id", "a1"}, {"session", first}}, TexturedJpeg(1)).status,
            201);

  EXPECT_EQ(bob.PostJson(job_path + "/invitations", {{"email", "carol@example.org"}}).status, 403);
  EXPECT_EQ(alice.PostJson(job_path + "/invitations", {{"email", "not an address"}}).status, 400);
  const auto invitation = alice.PostJson(job_path + "/invitations", {{"email", "bob@example.org"}});
  ASSERT_EQ(invitation.status, 201) << invitation.body;
  const std::string code = invitation.Json()["code"].get<std::string>();
  EXPECT_EQ(invitation.Json()["link"].get<std::string>().rfind("http://hub.example:8080/", 0), 0u);

  EXPECT_EQ(bob.PostJson("/api/v1/invitations/" + std::string(64, '0') + "/accept", json::object())
                .status,
            404);
  const auto accepted = bob.PostJson("/api/v1/invitations/" + code + "/accept", json::object());
  ASSERT_EQ(accepted.status, 200) << accepted.body;
  EXPECT_EQ(accepted.Json()["role"], "contributor");
  EXPECT_EQ(carol.PostJson("/api/v1/invitations/" + code + "/accept", json::object()).status, 409);
  EXPECT_EQ(carol.Get(job_path).status, 403);

  const auto jobs = bob.Get("/api/v1/jobs").Json()["jobs"];
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(jobs[0]["name"], "shared");
  const int64_t second = StartSession(bob, job, "B");
  EXPECT_NE(second, first);
  // Bob may not use Alice's session, only his own.
  EXPECT_EQ(Upload(bob, job, {{"frame_id", "b0"}, {"session", first}}, TexturedJpeg(2)).status,
            400);
  ASSERT_EQ(Upload(bob, job, {{"frame_id", "b1"}, {"session", second}}, TexturedJpeg(3)).status,
            201);
  const auto stored = hub::HubTestAccess::Store(*hub_).Frames(job);
  ASSERT_EQ(stored.size(), 2u);
  EXPECT_NE(stored[0].device_id, stored[1].device_id);
  EXPECT_NE(stored[0].session_id, stored[1].session_id);
  EXPECT_EQ(bob.Get(job_path + "/frames").Json()["frames"].size(), 2u);

  // Issue 18, item 8: frame ids were unique per job, so a contributor could send the ids the
  // owner's phone was about to use and have the owner's frames refused (409). They are
  // unique per device now: both frames are stored.
  ASSERT_EQ(Upload(bob, job, {{"frame_id", "a2"}, {"session", second}}, TexturedJpeg(8)).status,
            201);
  const auto owners = Upload(alice, job, {{"frame_id", "a2"}, {"session", first}}, TexturedJpeg(9));
  EXPECT_EQ(owners.status, 201) << owners.body;
  EXPECT_EQ(hub::HubTestAccess::Store(*hub_).Frames(job).size(), 4u);

  // Issue 18, item 8: invitations could not be revoked nor contributors removed. The owner
  // lists and revokes an open invitation (it can no longer be accepted); an accepted one is
  // not revoked (409) but its contributor is removed, whose access then ends at once while
  // the frames stay; a contributor cannot remove others, only leave.
  const auto to_carol = alice.PostJson(job_path + "/invitations", {{"email", "carol@example.org"}});
  ASSERT_EQ(to_carol.status, 201) << to_carol.body;
  const int64_t carol_invitation = to_carol.Json()["id"].get<int64_t>();
  EXPECT_EQ(bob.Get(job_path + "/invitations").status, 403);
  const auto listed = alice.Get(job_path + "/invitations").Json()["invitations"];
  ASSERT_EQ(listed.size(), 2u);
  EXPECT_EQ(listed[0]["email"], "bob@example.org");
  EXPECT_TRUE(listed[0].contains("accepted_by"));
  EXPECT_EQ(listed[1]["id"], carol_invitation);
  EXPECT_FALSE(listed[1]["revoked"].get<bool>());
  const std::string invitations = job_path + "/invitations/";
  EXPECT_EQ(bob.Request("DELETE", invitations + std::to_string(carol_invitation), "", "").status,
            403);
  EXPECT_EQ(alice.Request("DELETE", invitations + listed[0]["id"].dump(), "", "").status, 409);
  EXPECT_EQ(alice.Request("DELETE", invitations + "999", "", "").status, 404);
  EXPECT_EQ(alice.Request("DELETE", invitations + std::to_string(carol_invitation), "", "").status,
            200);
  EXPECT_TRUE(alice.Get(job_path + "/invitations").Json()["invitations"][1]["revoked"].get<bool>());
  const std::string carol_code = to_carol.Json()["code"].get<std::string>();
  const auto late = carol.PostJson("/api/v1/invitations/" + carol_code + "/accept", json::object());
  EXPECT_EQ(late.status, 404) << late.body;
  EXPECT_EQ(carol.Get(job_path).status, 403);

  const auto contributors = alice.Get(job_path + "/contributors").Json()["contributors"];
  ASSERT_EQ(contributors.size(), 1u);
  EXPECT_EQ(contributors[0]["name"], "bob");
  const int64_t bob_id = contributors[0]["id"].get<int64_t>();
  const std::string alice_id = std::to_string(hub_->FindUser("alice")->id);
  EXPECT_EQ(bob.Request("DELETE", job_path + "/contributors/" + alice_id, "", "").status, 403);
  std::atomic<int> bob_events{0};
  net::EventStream bob_stream(bob, job_path + "/events",
                              [&](const std::string&) { bob_events.fetch_add(1); });
  ASSERT_TRUE(bob_stream.open());
  EXPECT_EQ(
      alice.Request("DELETE", job_path + "/contributors/" + std::to_string(bob_id), "", "").status,
      200);
  EXPECT_EQ(bob.Get(job_path).status, 403);
  // His old invitation code does not let him back in.
  EXPECT_EQ(bob.PostJson("/api/v1/invitations/" + code + "/accept", json::object()).status, 404);
  // His open event stream is closed at the next event after its access check (2 s).
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  ASSERT_EQ(Upload(alice, job, {{"frame_id", "a3"}, {"session", first}}, TexturedJpeg(6)).status,
            201);
  for (int i = 0; i < 50 && bob_stream.open(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_FALSE(bob_stream.open());
  const int events_before_close = bob_events.load();  // Events of the first 2 s may pass.
  ASSERT_EQ(Upload(alice, job, {{"frame_id", "a4"}, {"session", first}}, TexturedJpeg(7)).status,
            201);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(bob_events.load(), events_before_close);
  EXPECT_EQ(Upload(bob, job, {{"frame_id", "b2"}, {"session", second}}, TexturedJpeg(5)).status,
            403);
  EXPECT_EQ(bob.Get("/api/v1/jobs").Json()["jobs"].size(), 0u);
  EXPECT_EQ(hub::HubTestAccess::Store(*hub_).Frames(job).size(),
            6u);  // Bob's frames stay in the job.
  EXPECT_EQ(
      alice.Request("DELETE", job_path + "/contributors/" + std::to_string(bob_id), "", "").status,
      404);
  // A contributor may leave.
  const auto again = alice.PostJson(job_path + "/invitations", {{"email", "bob@example.org"}});
  ASSERT_EQ(
      bob.PostJson("/api/v1/invitations/" + again.Json()["code"].get<std::string>() + "/accept",
                   json::object())
          .status,
      200);
  EXPECT_EQ(
      bob.Request("DELETE", job_path + "/contributors/" + std::to_string(bob_id), "", "").status,
      200);
  EXPECT_EQ(bob.Get(job_path).status, 403);
}

TEST_F(HubApiTest, EventsArriveOverTheWebSocket) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "live");
  std::mutex mutex;
  std::condition_variable arrived;
  std::vector<json> events;
  net::EventStream stream(alice, "/api/v1/jobs/" + std::to_string(job) + "/events",
                          [&](const std::string& message) {
                            std::lock_guard lock(mutex);
                            events.push_back(json::parse(message));
                            arrived.notify_all();
                          });
  const int64_t session = StartSession(alice, job, "A");
  ASSERT_EQ(Upload(alice, job, {{"frame_id", "e1"}, {"session", session}}, TexturedJpeg(4)).status,
            201);
  std::unique_lock lock(mutex);
  const auto has = [&](const std::string& type) {
    for (const json& event : events) {
      if (event["type"] == type) return true;
    }
    return false;
  };
  EXPECT_TRUE(arrived.wait_for(lock, std::chrono::seconds(10),
                               [&] { return has("device_joined") && has("frame_received"); }));
  lock.unlock();
  stream.Close();

  // Without a token the upgrade is refused.
  net::HubClient anonymous = Client();
  EXPECT_THROW(net::EventStream(anonymous, "/api/v1/jobs/" + std::to_string(job) + "/events",
                                [](const std::string&) {}),
               net::ConnectionError);
  // A browser passes its token in the query, which a WebSocket accepts.
  EXPECT_NO_THROW(
      net::EventStream(anonymous,
                       "/api/v1/jobs/" + std::to_string(job) + "/events?token=" + alice.token(),
                       [](const std::string&) {})
          .Close());
  // "1abc" is not job 1 (it was read with stoll).
  EXPECT_THROW(net::EventStream(alice, "/api/v1/jobs/" + std::to_string(job) + "abc/events",
                                [](const std::string&) {}),
               net::ConnectionError);
}

// Issue 19 item 4: the hub subscribed a WebSocket to the job's events only once its 101 had
// been sent, so an event published as the client's handshake completed was lost. Now the
// subscription comes first: an event published the moment the stream is open always arrives.
TEST_F(HubApiTest, AnEventPublishedAsTheStreamOpensIsNotLost) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "race");
  for (int round = 0; round < 30; ++round) {
    std::mutex mutex;
    std::condition_variable arrived;
    bool seen = false;
    net::EventStream stream(alice, "/api/v1/jobs/" + std::to_string(job) + "/events",
                            [&](const std::string& message) {
                              const json event = json::parse(message);
                              if (event.value("round", -1) != round) return;
                              std::lock_guard lock(mutex);
                              seen = true;
                              arrived.notify_all();
                            });
    hub::PublishJobEvent(hub_->events(), job, "model_updated", {{"round", round}});
    std::unique_lock lock(mutex);
    ASSERT_TRUE(arrived.wait_for(lock, std::chrono::seconds(10), [&] { return seen; }))
        << "round " << round;
    lock.unlock();
    stream.Close();
  }
}

// POST /dense densifies the job's current model in the background; progress comes as events,
// GET /dense/status follows it, GET /dense returns the cloud; only the job's members see it.
TEST_F(HubApiTest, DensifiesTheJobsModelAndServesTheCloud) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "dense");
  const std::string base = "/api/v1/jobs/" + std::to_string(job);
  EXPECT_EQ(alice.Get(base + "/dense").status, 404);
  EXPECT_EQ(alice.PostJson(base + "/dense", json::object()).status, 404);  // No model yet.

  synthetic::SyntheticOptions options;
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 8;
  options.phones.arc_degrees = 50;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const int64_t session = StartSession(alice, job, "D");
  ASSERT_NO_FATAL_FAILURE(UploadRenderedFrames(alice, job, session, dataset, 0, 8, "d"));
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  int registered = 0;
  while (std::chrono::steady_clock::now() < deadline) {
    const json status = alice.Get(base).Json();
    registered = status["frames"]["registered"].get<int>();
    if (registered >= 6 && status["idle"].get<bool>()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  ASSERT_GE(registered, 6);

  // DELETE cancels a run at its next safe point; nothing is published as a cloud.
  ASSERT_EQ(alice.PostJson(base + "/dense", json::object()).status, 202);
  const auto cancelled = alice.Request("DELETE", base + "/dense", "", "");
  EXPECT_EQ(cancelled.status, 202) << cancelled.body;
  json after_cancel;
  for (int i = 0; i < 600; ++i) {
    after_cancel = alice.Get(base + "/dense/status").Json();
    if (!after_cancel["running"].get<bool>()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_FALSE(after_cancel["running"].get<bool>());
  EXPECT_EQ(after_cancel.value("error", ""), "cancelled") << after_cancel.dump();
  EXPECT_FALSE(after_cancel["has_cloud"].get<bool>());
  EXPECT_FALSE(after_cancel["live"].get<bool>());

  std::mutex mutex;
  std::vector<json> events;
  net::EventStream stream(alice, base + "/events", [&](const std::string& message) {
    std::lock_guard lock(mutex);
    events.push_back(json::parse(message));
  });
  const auto started = alice.PostJson(base + "/dense", json::object());
  ASSERT_EQ(started.status, 202) << started.body;
  EXPECT_TRUE(started.Json()["running"].get<bool>());
  const auto again = alice.PostJson(base + "/dense", json::object());
  EXPECT_EQ(again.status, 409) << again.body;
  json status;
  while (std::chrono::steady_clock::now() < deadline + std::chrono::seconds(120)) {
    status = alice.Get(base + "/dense/status").Json();
    if (!status["running"].get<bool>()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  ASSERT_FALSE(status["running"].get<bool>());
  ASSERT_TRUE(status["has_cloud"].get<bool>()) << status.dump();
  EXPECT_FALSE(status.contains("error")) << status.dump();
  EXPECT_GT(status["version"].get<int64_t>(), 0);
  const size_t points = status["points"].get<size_t>();
  EXPECT_GT(points, 1000u);

  const auto cloud = alice.Get(base + "/dense");
  ASSERT_EQ(cloud.status, 200);
  ASSERT_EQ(cloud.body.rfind("ply\n", 0), 0u);
  WriteFileAtomic(dir_ / "dense.ply", cloud.body);
  EXPECT_EQ(ReadPly(dir_ / "dense.ply").size(), points);
  // `piazza export --format dense-ply` and the export endpoint give the same file.
  hub_->ExportOffline("dense", hub::ExportFormat::kDensePly, dir_ / "exported.ply");
  EXPECT_EQ(ReadFileToString(dir_ / "exported.ply"), cloud.body);
  EXPECT_EQ(alice.Get(base + "/export?format=dense-ply").body, cloud.body);
  EXPECT_THROW(hub_->ExportOffline("live", hub::ExportFormat::kDensePly, dir_ / "x.ply"),
               hub::HubError);
  stream.Close();
  {
    std::lock_guard lock(mutex);
    size_t progress = 0, finished = 0;
    for (const json& event : events) {
      if (event["type"] == "dense_progress") ++progress;
      if (event["type"] == "dense_finished") ++finished;
    }
    EXPECT_GT(progress, 0u);
    EXPECT_EQ(finished, 1u);
  }
  net::HubClient bob = LoggedIn("bob");
  EXPECT_EQ(bob.Get(base + "/dense").status, 403);
  EXPECT_EQ(bob.PostJson(base + "/dense", json::object()).status, 403);

  // The dense cloud against a survey: the scene's true surface, in metres and the truth's
  // frame (the model's frame has another scale and orientation).
  const std::string inspection = base + "/inspection";
  EXPECT_EQ(alice.PostJson(inspection, json::object()).status, 404);  // No survey yet.
  EXPECT_EQ(alice.Get(inspection + "/map").status, 404);
  EXPECT_EQ(alice.Get(inspection).status, 404);
  const PointCloud surface =
      dataset.scene.SampleSurface(dataset.scene.size / 100.0, 2.0 * dataset.scene.subject_radius);
  WritePly(dir_ / "survey.ply", surface, PlyFormat::kBinaryLittleEndian, true);
  const std::string survey = ReadFileToString(dir_ / "survey.ply");
  const std::string octets = "application/octet-stream";
  EXPECT_EQ(alice.Post(base + "/survey?name=site.laz", octets, "LASF").status, 422);
  EXPECT_EQ(alice.Post(base + "/survey?name=site.ply", octets, "ply\nnonsense").status, 422);
  EXPECT_EQ(alice.Post(base + "/survey", octets, survey).status, 400);  // No name, no format.
  EXPECT_EQ(bob.Post(base + "/survey?name=site.ply", octets, survey).status, 403);
  EXPECT_FALSE(alice.Get(base + "/survey").Json()["present"].get<bool>());
  const auto uploaded = alice.Post(base + "/survey?name=site.ply", octets, survey);
  ASSERT_EQ(uploaded.status, 201) << uploaded.body;
  EXPECT_EQ(uploaded.Json()["points"].get<size_t>(), surface.size());
  EXPECT_EQ(alice.Get(base + "/survey").Json()["name"], "site.ply");
  EXPECT_EQ(alice.PostJson(inspection, {{"overlap", 2}}).status, 400);
  EXPECT_EQ(bob.PostJson(inspection, json::object()).status, 403);
  auto inspect = [&](const json& body) {
    const auto inspecting = alice.PostJson(inspection, body);
    EXPECT_EQ(inspecting.status, 202) << inspecting.body;
    json answer;
    for (int i = 0; i < 1200; ++i) {
      answer = alice.Get(inspection + "/status").Json();
      if (!answer["running"].get<bool>()) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return answer;
  };
  // Without pairs the coarse fit comes from the clouds' moments, which a survey much
  // larger than the job's cloud defeats: refused, not a wrong map.
  const json unpaired = inspect(json::object());
  EXPECT_FALSE(unpaired["has_result"].get<bool>()) << unpaired.dump();
  EXPECT_NE(unpaired.value("error", "").find("not verified"), std::string::npos) << unpaired.dump();
  EXPECT_EQ(alice.Get(inspection + "/map").status, 404);
  // Pairs as a surveyor gives them (points known in both frames): here the cameras' centres
  // in the model and their true positions.
  json pairs = json::array();
  const json model = alice.Get(base + "/model").Json();
  for (const json& camera : model["cameras"]) {
    const std::string name = camera["name"].get<std::string>();  // "d<index>.jpg"
    const int index = std::stoi(name.substr(1));
    const json& q = camera["qvec"];
    const json& t = camera["tvec"];
    const Rigid3d cam_from_model(
        Eigen::Quaterniond(q[0].get<double>(), q[1].get<double>(), q[2].get<double>(),
                           q[3].get<double>()),
        Eigen::Vector3d(t[0].get<double>(), t[1].get<double>(), t[2].get<double>()));
    const Eigen::Vector3d model_centre = cam_from_model.Inverse().translation;
    const Eigen::Vector3d true_centre =
        dataset.phones[0].cams_from_world[index].Inverse().translation;
    pairs.push_back({model_centre.x(), model_centre.y(), model_centre.z(), true_centre.x(),
                     true_centre.y(), true_centre.z()});
  }
  ASSERT_GE(pairs.size(), 3u);
  const json inspected = inspect({{"pairs", pairs}});
  ASSERT_TRUE(inspected["has_result"].get<bool>()) << inspected.dump();
  const json& result = inspected["result"];
  std::cout << "inspection: " << result["alignment"]["summary"] << "; summary "
            << result["summary"].dump() << "\n";
  EXPECT_EQ(result["version"].get<int64_t>(), status["version"].get<int64_t>());
  const size_t core_points = result["summary"]["core_points"].get<size_t>();
  // The survey spans the whole square; 8 frames over 50 degrees see a part of it.
  const size_t valid = result["summary"]["valid"].get<size_t>();
  EXPECT_GT(valid, core_points / 10);
  EXPECT_NEAR(result["alignment"]["survey_from_model"]["scale"].get<double>(),
              result["alignment"]["coarse_scale"].get<double>(), 0.01 * 1.7);
  // The dense cloud of 8 half-size frames lies on the true surface: its median distance
  // under 0.2 % of the scene's size and most of it within 1 %, after a fit with scale (the
  // model's frame is not metres).
  EXPECT_LT(std::abs(result["summary"]["median"].get<double>()), 0.002 * dataset.scene.size);
  const auto map = alice.Get(inspection + "/map");
  ASSERT_EQ(map.status, 200);
  const json map_json = map.Json();
  EXPECT_EQ(map_json["distance"].size(), core_points);
  EXPECT_EQ(map_json["points"].size(), 3 * core_points);
  size_t close = 0, finite = 0;
  for (const json& d : map_json["distance"]) {
    if (d.is_null()) continue;
    ++finite;
    close += std::abs(d.get<double>()) < 0.01 * dataset.scene.size;
  }
  EXPECT_EQ(finite, valid);
  EXPECT_GT(close, valid * 6 / 10) << close << " of " << valid << " within 1 % of the scene";
  const auto ply = alice.Get(inspection);
  ASSERT_EQ(ply.status, 200);
  EXPECT_EQ(ply.body.rfind("ply\n", 0), 0u);
  EXPECT_EQ(bob.Get(inspection + "/map").status, 403);
}

// `piazza serve --live-dense`: while frames arrive the cloud is republished as it grows,
// and a round after more frames recomputes only part of the maps.
class HubLiveDenseTest : public HubApiTest {
 protected:
  void Configure(hub::HubOptions& options) override {
    options.live_dense = true;
    options.live_dense_interval_s = 1.0;
    options.dense.max_image_size = 320;
  }
};

TEST_F(HubLiveDenseTest, TheCloudIsRepublishedAsFramesArrive) {
  net::HubClient alice = LoggedIn("alice");
  const int64_t job = CreateJob(alice, "live");
  std::mutex mutex;
  std::condition_variable changed;
  std::vector<json> finished;
  const uint64_t subscription = hub_->events().Subscribe(job, [&](const hub::HubEvent& event) {
    if (event.type != hub::event_type::kDenseFinished) return;
    std::lock_guard lock(mutex);
    finished.push_back(event.data);
    changed.notify_all();
  });
  synthetic::SyntheticOptions options;
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 14;
  options.phones.arc_degrees = 80;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const int64_t session = StartSession(alice, job, "D");
  const auto upload = [&](int first, int last) {
    UploadRenderedFrames(alice, job, session, dataset, first, last, "f");
  };
  // Waits for a published cloud of at least `views` depth maps; returns it.
  const auto wait_for = [&](size_t views) {
    std::unique_lock lock(mutex);
    json found;
    changed.wait_for(lock, std::chrono::seconds(240), [&] {
      for (const json& event : finished) {
        if (event["views"].get<size_t>() >= views) found = event;
      }
      return !found.is_null();
    });
    return found;
  };
  upload(0, 7);
  const json first = wait_for(5);
  ASSERT_FALSE(first.is_null()) << "no live cloud from the first 7 frames";
  EXPECT_TRUE(first["live"].get<bool>());
  EXPECT_GT(first["points"].get<size_t>(), 500u);
  upload(7, 14);
  const json later = wait_for(12);
  ASSERT_FALSE(later.is_null()) << "the live cloud did not grow to the next frames";
  hub_->events().Unsubscribe(subscription);
  std::printf(
      "live dense: %zu views -> %zu points, then %zu views (%zu maps computed) -> %zu "
      "points; %zu clouds published\n",
      first["views"].get<size_t>(), first["points"].get<size_t>(), later["views"].get<size_t>(),
      later["computed"].get<size_t>(), later["points"].get<size_t>(), finished.size());
  EXPECT_GT(later["version"].get<uint64_t>(), first["version"].get<uint64_t>());
  EXPECT_GT(later["points"].get<size_t>(), first["points"].get<size_t>());
  // The cloud on GET /dense is the latest one published.
  const auto cloud = alice.Get("/api/v1/jobs/" + std::to_string(job) + "/dense");
  ASSERT_EQ(cloud.status, 200);
  WriteFileAtomic(dir_ / "live.ply", cloud.body);
  EXPECT_GE(ReadPly(dir_ / "live.ply").size(), later["points"].get<size_t>());
}

// A raw TCP connection to the hub, from `source` (every 127.x.y.z address is loopback, so
// tests can play clients at several addresses). Closed when it goes out of scope.
class RawConnection {
 public:
  explicit RawConnection(uint16_t port, const char* source = "127.0.0.1")
      : fd_(::socket(AF_INET, SOCK_STREAM, 0)) {
    EXPECT_GE(fd_, 0);
    sockaddr_in local{};
    local.sin_family = AF_INET;
    ::inet_pton(AF_INET, source, &local.sin_addr);
    EXPECT_EQ(::bind(fd_, reinterpret_cast<sockaddr*>(&local), sizeof local), 0) << source;
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(port);
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    EXPECT_EQ(::connect(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
  }
  ~RawConnection() { ::close(fd_); }
  RawConnection(const RawConnection&) = delete;
  RawConnection& operator=(const RawConnection&) = delete;

  bool Send(const std::string& data) {
    return ::send(fd_, data.data(), data.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(data.size());
  }
  // Whether the hub has closed the connection (without waiting).
  bool ClosedByHub() {
    char byte;
    const ssize_t n = ::recv(fd_, &byte, 1, MSG_PEEK | MSG_DONTWAIT);
    return n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK);
  }
  // Everything the hub sends until it closes the connection; `closed` is false when
  // `timeout_s` passed first.
  std::string ReadUntilClosed(double timeout_s, bool* closed = nullptr) {
    timeval limit{static_cast<time_t>(timeout_s),
                  static_cast<suseconds_t>(1e6 * (timeout_s - std::floor(timeout_s)))};
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &limit, sizeof limit);
    std::string answer;
    char buffer[4096];
    ssize_t n = 0;
    while ((n = ::recv(fd_, buffer, sizeof buffer, 0)) > 0) answer.append(buffer, n);
    if (closed != nullptr) *closed = n == 0;
    return answer;
  }

 private:
  int fd_;
};

TEST_F(HubApiTest, AClientThatStallsIsDisconnected) {
  RawConnection raw(server_->port());
  ASSERT_TRUE(raw.Send("POST /api/v1/login HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n"));
  bool closed = false;
  raw.ReadUntilClosed(30.0, &closed);  // The header timeout is 1 s in this fixture.
  EXPECT_TRUE(closed) << "the connection should be closed by the hub, not time out here";
  // The hub still answers others.
  EXPECT_EQ(Client().Get("/api/v1/health").status, 200);
}

TEST_F(HubApiTest, ABodyThatStopsHalfWayIsDisconnectedAndNothingIsStored) {
  net::HubClient alice = LoggedIn("alice");
  RawConnection raw(server_->port());
  ASSERT_TRUE(raw.Send("POST /api/v1/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " +
                       alice.token() + "\r\nContent-Length: 100\r\n\r\n{\"name\": \"half"));
  bool closed = false;
  const std::string answer = raw.ReadUntilClosed(30.0, &closed);
  EXPECT_TRUE(closed) << "the hub should close the connection";
  EXPECT_TRUE(answer.empty()) << answer;
  EXPECT_EQ(alice.Get("/api/v1/jobs").Json()["jobs"].size(), 0u);
}

// Issue 18, item 8: a malformed chunk size closed the connection without an answer.
TEST_F(HubApiTest, AMalformedChunkedBodyIsA400) {
  net::HubClient alice = LoggedIn("alice");
  RawConnection raw(server_->port());
  ASSERT_TRUE(raw.Send("POST /api/v1/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " +
                       alice.token() +
                       "\r\nContent-Type: application/json\r\nTransfer-Encoding: "
                       "chunked\r\n\r\nzz\r\n{\"name\": \"chunked\"}\r\n0\r\n\r\n"));
  const std::string answer = raw.ReadUntilClosed(30.0);
  EXPECT_EQ(answer.rfind("HTTP/1.1 400", 0), 0u) << answer;
  EXPECT_NE(answer.find("malformed HTTP request body"), std::string::npos) << answer;
  EXPECT_EQ(alice.Get("/api/v1/jobs").Json()["jobs"].size(), 0u);
  EXPECT_EQ(alice.Get("/api/v1/health").status, 200);  // The hub still answers.
}

// Issue 18, item 3: a body was received and buffered (up to the 32 MiB limit) before its
// token was checked. Now the token is checked on the headers: the answer comes while the
// body has not been sent, and requests that need no token may only carry small bodies.
TEST_F(HubApiTest, ATokenIsCheckedBeforeTheBodyIsRead) {
  const std::string upload_header =
      "POST /api/v1/jobs/1/frames HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; "
      "boundary=b\r\nContent-Length: 900000\r\n";
  for (const std::string authorization : {"", "Authorization: Bearer not-a-token\r\n"}) {
    RawConnection raw(server_->port());
    ASSERT_TRUE(raw.Send(upload_header + authorization + "\r\n"));
    bool closed = false;
    const std::string answer = raw.ReadUntilClosed(30.0, &closed);
    EXPECT_EQ(answer.rfind("HTTP/1.1 401", 0), 0u) << authorization << ": " << answer;
    EXPECT_TRUE(closed);
  }
  RawConnection login(server_->port());
  ASSERT_TRUE(
      login.Send("POST /api/v1/login HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                 "Content-Length: 200000\r\n\r\n"));
  const std::string answer = login.ReadUntilClosed(30.0);
  EXPECT_EQ(answer.rfind("HTTP/1.1 413", 0), 0u) << answer;
  EXPECT_NE(answer.find("without a token"), std::string::npos) << answer;
  // A request with a valid token is read and answered as before.
  net::HubClient alice = LoggedIn("alice");
  EXPECT_EQ(alice.PostJson("/api/v1/jobs", {{"name", "after"}}).status, 201);
}

// Issue 19 review: the token is checked once, on the headers, and that check was trusted
// when the body had come in, even if the token was revoked meanwhile (a log-out while a slow
// phone still sends a frame). A revocation during the body makes the hub check it again.
TEST_F(HubApiTest, ATokenRevokedWhileTheBodyArrivesIsRefused) {
  net::HubClient alice = LoggedIn("alice");
  const std::string body = R"({"name": "sent-after-logout"})";
  RawConnection raw(server_->port());
  ASSERT_TRUE(raw.Send("POST /api/v1/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " +
                       alice.token() + "\r\nContent-Type: application/json\r\nContent-Length: " +
                       std::to_string(body.size()) + "\r\n\r\n" + body.substr(0, 10)));
  // Time for the header check to run first (the answer must be 401 in either order).
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  ASSERT_FALSE(raw.ClosedByHub());  // The header check let the body come.
  net::HubClient same_token = Client();
  same_token.SetToken(alice.token());
  ASSERT_EQ(same_token.PostJson("/api/v1/logout", json::object()).status, 200);
  ASSERT_TRUE(raw.Send(body.substr(10)));
  const std::string answer = raw.ReadUntilClosed(10.0);
  EXPECT_EQ(answer.rfind("HTTP/1.1 401", 0), 0u) << answer;
  net::HubClient again = LoggedIn("alice");
  EXPECT_EQ(again.Get("/api/v1/jobs").Json()["jobs"].size(), 0u);
}

// A body that trickles in, a byte at a time but never pausing as long as the read timeout,
// held its connection for as long as the client liked. Now every body has a deadline: for a
// request without a token, the header timeout (1 s in this fixture).
TEST_F(HubApiTest, ABodyThatTricklesInIsCutOffAtItsDeadline) {
  RawConnection raw(server_->port());
  ASSERT_TRUE(
      raw.Send("POST /api/v1/login HTTP/1.1\r\nHost: x\r\nContent-Type: "
               "application/json\r\nContent-Length: 1000\r\n\r\n"));
  bool closed = false;
  for (int byte = 0; byte < 60 && !closed; ++byte) {  // 60 bytes over about 18 s.
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    closed = raw.ClosedByHub() || !raw.Send(" ");
  }
  EXPECT_TRUE(closed) << "the hub kept reading a body that never ends";
  EXPECT_EQ(Client().Get("/api/v1/health").status, 200);
}

// Issue 18, item 4: slow connections (slowloris) took every descriptor and the hub stopped
// answering. Now each address has a cap, the total has one, connections over a cap are
// answered 503 at once, a header must arrive within the header timeout, and other clients
// are still served.
TEST_F(HubApiTest, SlowConnectionsOverTheCapsAre503AndOthersAreStillServed) {
  net::ServerOptions options = Loopback();
  options.header_timeout_s = 5.0;
  options.max_connections = 12;
  options.max_connections_per_address = 8;
  net::HubServer server(*hub_, options);
  server.Start();
  ASSERT_EQ(server.connection_limit(), 12u);
  const std::string partial = "GET /api/v1/health HTTP/1.1\r\nHost: x\r\n";
  std::vector<std::unique_ptr<RawConnection>> slow;
  for (int i = 0; i < 20; ++i) {
    slow.push_back(std::make_unique<RawConnection>(server.port(), "127.0.0.1"));
    ASSERT_TRUE(slow.back()->Send(partial));
  }
  for (int i = 0; i < 3; ++i) {
    slow.push_back(std::make_unique<RawConnection>(server.port(), "127.0.0.3"));
    ASSERT_TRUE(slow.back()->Send(partial));
  }
  // Another address is still served while the slow ones hold their slots (8 + 3 of 12).
  {
    RawConnection other(server.port(), "127.0.0.2");
    ASSERT_TRUE(other.Send(partial + "Connection: close\r\n\r\n"));
    const std::string answer = other.ReadUntilClosed(30.0);
    EXPECT_EQ(answer.rfind("HTTP/1.1 200", 0), 0u) << answer;
  }
  // The twelfth slot taken, the whole hub is full: a new address is answered 503 too. (The
  // slot of 127.0.0.2 is free once the hub has seen that connection close: until then a new
  // one is refused, so try again.)
  for (int attempt = 0; attempt < 100; ++attempt) {
    auto held = std::make_unique<RawConnection>(server.port(), "127.0.0.4");
    ASSERT_TRUE(held->Send(partial));
    bool closed = false;
    held->ReadUntilClosed(0.2, &closed);
    if (!closed) {
      slow.push_back(std::move(held));
      break;
    }
  }
  ASSERT_EQ(slow.size(), 24u);
  RawConnection full(server.port(), "127.0.0.5");
  const std::string busy = full.ReadUntilClosed(30.0);
  EXPECT_EQ(busy.rfind("HTTP/1.1 503", 0), 0u) << busy;
  EXPECT_NE(busy.find("Retry-After"), std::string::npos) << busy;
  EXPECT_NE(busy.find("connections open, its limit"), std::string::npos) << busy;
  // The connections over 127.0.0.1's cap were answered 503 at once; the others are closed
  // by the hub once the header timeout has passed, with no answer.
  int refused = 0, dropped = 0;
  for (const auto& connection : slow) {
    bool closed = false;
    const std::string answer = connection->ReadUntilClosed(30.0, &closed);
    EXPECT_TRUE(closed);
    if (answer.rfind("HTTP/1.1 503", 0) == 0) ++refused;
    if (answer.empty()) ++dropped;
  }
  EXPECT_EQ(refused, 12);
  EXPECT_EQ(dropped, 12);
  // Every slot is free again.
  RawConnection after(server.port(), "127.0.0.1");
  ASSERT_TRUE(after.Send(partial + "Connection: close\r\n\r\n"));
  const std::string answer = after.ReadUntilClosed(30.0);
  EXPECT_EQ(answer.rfind("HTTP/1.1 200", 0), 0u) << answer;
  server.Stop();
}

TEST_F(HubApiTest, StartRaisesTheDescriptorLimitToItsMaximum) {
  rlimit limit{};
  ASSERT_EQ(::getrlimit(RLIMIT_NOFILE, &limit), 0);
  if (limit.rlim_max != RLIM_INFINITY && limit.rlim_max < 512) {
    GTEST_SKIP() << "the hard descriptor limit is " << limit.rlim_max;
  }
  rlimit lowered = limit;
  lowered.rlim_cur = 256;
  ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &lowered), 0);
  net::ServerOptions options = Loopback();
  net::HubServer server(*hub_, options);
  server.Start();
  rlimit now{};
  ASSERT_EQ(::getrlimit(RLIMIT_NOFILE, &now), 0);
  EXPECT_GT(now.rlim_cur, 256u);
  if (limit.rlim_max != RLIM_INFINITY) {
    EXPECT_EQ(now.rlim_cur, limit.rlim_max);
  }
  EXPECT_LT(server.connection_limit(), static_cast<size_t>(now.rlim_cur));
  EXPECT_EQ(server.connection_limit(),
            std::min<size_t>(options.max_connections, now.rlim_cur - 128));
  server.Stop();
}

// Issue 18, item 3: bodies in memory are capped per address (and in all): of two uploads
// that together pass the cap, one is answered 503 before its body is read.
TEST_F(HubApiTest, BodyMemoryIsCappedPerAddress) {
  net::HubClient alice = LoggedIn("alice");
  net::ServerOptions options = Loopback();
  options.max_body_memory_per_address = 1500000;
  net::HubServer server(*hub_, options);
  server.Start();
  const std::string body = "{\"name\": \"padded\"}" + std::string(1000000 - 18, ' ');
  const std::string header = "POST /api/v1/jobs HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " +
                             alice.token() +
                             "\r\nContent-Type: application/json\r\nConnection: close\r\n"
                             "Content-Length: " +
                             std::to_string(body.size()) + "\r\n\r\n";
  RawConnection first(server.port()), second(server.port());
  ASSERT_TRUE(first.Send(header));
  ASSERT_TRUE(second.Send(header));
  // One of the two is refused at once; the other waits for its body.
  bool first_closed = false, second_closed = false;
  std::string first_answer = first.ReadUntilClosed(1.0, &first_closed);
  std::string second_answer = second.ReadUntilClosed(1.0, &second_closed);
  ASSERT_NE(first_closed, second_closed) << first_answer << "\n" << second_answer;
  RawConnection& waiting = first_closed ? second : first;
  const std::string& refused = first_closed ? first_answer : second_answer;
  EXPECT_EQ(refused.rfind("HTTP/1.1 503", 0), 0u) << refused;
  EXPECT_NE(refused.find("MiB of requests at once"), std::string::npos) << refused;
  ASSERT_TRUE(waiting.Send(body));
  const std::string created = waiting.ReadUntilClosed(30.0);
  EXPECT_EQ(created.rfind("HTTP/1.1 201", 0), 0u) << created;
  // The reservation is released: the next upload is taken.
  RawConnection third(server.port());
  std::string other = body;
  other.replace(other.find("padded"), 6, "second");
  ASSERT_TRUE(third.Send(header + other));
  const std::string again = third.ReadUntilClosed(30.0);
  EXPECT_EQ(again.rfind("HTTP/1.1 201", 0), 0u) << again;
  server.Stop();
}

TEST(HubTlsTest, HttpsWithASelfSignedCertificateAndAPinnedFingerprint) {
  const auto dir = testing::FreshTempDir("hub_tls");
  const net::TlsFiles files =
      net::EnsureSelfSignedCertificate(dir / "tls", {"127.0.0.1", "localhost"});
  EXPECT_EQ(files.fingerprint.size(), 32u * 3 - 1);
  // Made once, then reused: the fingerprint users checked stays valid across restarts.
  EXPECT_EQ(net::EnsureSelfSignedCertificate(dir / "tls", {}).fingerprint, files.fingerprint);
  EXPECT_EQ(std::filesystem::status(files.key).permissions() & std::filesystem::perms::group_read,
            std::filesystem::perms::none);
  {
    hub::HubOptions options;
    options.data_dir = dir;
    hub::Hub hub(options);
    hub.AddUser("alice", "alice-password", "");
    net::ServerOptions server_options;
    server_options.address = "127.0.0.1";
    server_options.port = 0;
    server_options.tls_certificate_file = files.certificate;
    server_options.tls_key_file = files.key;
    net::HubServer server(hub, server_options);
    server.Start();
    ASSERT_EQ(server.url().rfind("https://", 0), 0u);
    net::HubClient client(server.url());
    client.PinFingerprint(net::NormaliseFingerprint(files.fingerprint));
    const auto login =
        client.PostJson("/api/v1/login", {{"name", "alice"}, {"password", "alice-password"}});
    ASSERT_EQ(login.status, 200) << login.body;
    client.SetToken(login.Json()["token"].get<std::string>());
    // The event WebSocket works over TLS too.
    const auto job = client.PostJson("/api/v1/jobs", {{"name", "secure"}});
    ASSERT_EQ(job.status, 201) << job.body;
    const std::string job_path = "/api/v1/jobs/" + std::to_string(job.Json()["id"].get<int64_t>());
    std::mutex mutex;
    std::condition_variable arrived;
    std::vector<std::string> events;
    net::EventStream stream(client, job_path + "/events", [&](const std::string& message) {
      std::lock_guard lock(mutex);
      events.push_back(message);
      arrived.notify_all();
    });
    const auto device =
        client.PostJson("/api/v1/devices", {{"manufacturer", "Acme"}, {"model", "T"}});
    ASSERT_EQ(client.PostJson(job_path + "/sessions", {{"device", device.Json()["id"]}}).status,
              201);
    {
      std::unique_lock lock(mutex);
      EXPECT_TRUE(arrived.wait_for(lock, std::chrono::seconds(10), [&] {
        return !events.empty() && events[0].find("device_joined") != std::string::npos;
      }));
    }
    stream.Close();
    // A wrong pin is refused before anything is sent.
    net::HubClient wrong(server.url());
    wrong.PinFingerprint(std::string(64, 'a'));
    EXPECT_THROW(wrong.Get("/api/v1/health"), std::runtime_error);
    // Plain HTTP to the TLS port gets no answer.
    net::HubClient plain("http://127.0.0.1:" + std::to_string(server.port()), 3.0);
    EXPECT_THROW(plain.Get("/api/v1/health"), net::ConnectionError);
    server.Stop();
    hub.Stop();
  }
  std::filesystem::remove_all(dir);
}

// A minimal SMTP server on loopback (the commands libcurl sends), keeping the message.
class SmtpPeer {
 public:
  SmtpPeer() {
    listener_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(listener_, reinterpret_cast<sockaddr*>(&address), sizeof address);
    socklen_t length = sizeof address;
    ::getsockname(listener_, reinterpret_cast<sockaddr*>(&address), &length);
    port_ = ntohs(address.sin_port);
    ::listen(listener_, 1);
    thread_ = std::thread([this] { Serve(); });
  }
  ~SmtpPeer() {
    ::shutdown(listener_, SHUT_RDWR);
    ::close(listener_);
    thread_.join();
  }
  int port() const { return port_; }
  std::string transcript() {
    std::lock_guard lock(mutex_);
    return transcript_;
  }

 private:
  void Serve() {
    const int fd = ::accept(listener_, nullptr, nullptr);
    if (fd < 0) return;
    const auto say = [&](const std::string& line) { ::send(fd, line.data(), line.size(), 0); };
    say("220 test ESMTP\r\n");
    std::string buffer;
    bool in_data = false;
    char chunk[4096];
    for (ssize_t n; (n = ::recv(fd, chunk, sizeof chunk, 0)) > 0;) {
      buffer.append(chunk, n);
      {
        std::lock_guard lock(mutex_);
        transcript_.append(chunk, n);
      }
      while (true) {
        if (in_data) {
          const size_t end = buffer.find("\r\n.\r\n");
          if (end == std::string::npos) break;
          buffer.erase(0, end + 5);
          in_data = false;
          say("250 queued\r\n");
          continue;
        }
        const size_t eol = buffer.find("\r\n");
        if (eol == std::string::npos) break;
        const std::string command = buffer.substr(0, 4);
        buffer.erase(0, eol + 2);
        if (command == "EHLO" || command == "HELO") {
          say("250 test\r\n");
        } else if (command == "DATA") {
          in_data = true;
          say("354 go on\r\n");
        } else if (command == "QUIT") {
          say("221 bye\r\n");
          ::close(fd);
          return;
        } else {
          say("250 ok\r\n");
        }
      }
    }
    ::close(fd);
  }

  int listener_ = -1;
  int port_ = 0;
  std::thread thread_;
  std::mutex mutex_;
  std::string transcript_;
};

TEST(HubMailTest, InvitationsAreMailedThroughTheConfiguredServer) {
  const auto dir = testing::FreshTempDir("hub_mail");
  SmtpPeer smtp;
  hub::HubOptions options;
  options.data_dir = dir;
  options.start_runtimes = false;
  options.public_url = "http://hub.example:8080";
  options.smtp.url = "smtp://127.0.0.1:" + std::to_string(smtp.port());
  options.smtp.from = "hub@example.org";
  {
    hub::Hub hub(options);
    const hub::User alice = hub.AddUser("alice", "alice-password", "");
    const hub::Job job = hub.CreateJob(alice, "mailed");
    const hub::InvitationResult invitation = hub.Invite(alice, job.id, "bob@example.org");
    EXPECT_TRUE(invitation.mailed) << invitation.mail_error;
    const std::string mail = smtp.transcript();
    EXPECT_NE(mail.find("MAIL FROM:<hub@example.org>"), std::string::npos) << mail;
    EXPECT_NE(mail.find("RCPT TO:<bob@example.org>"), std::string::npos) << mail;
    EXPECT_NE(mail.find(invitation.link), std::string::npos) << mail;
    EXPECT_NE(mail.find("Subject: Piazza: alice invites you"), std::string::npos) << mail;
  }
  {
    // A server that is not there: the invitation still stands and the link is returned.
    options.smtp.url = "smtp://127.0.0.1:1";
    hub::Hub hub(options);
    const hub::User alice = *hub.FindUser("alice");
    const hub::InvitationResult invitation =
        hub.Invite(alice, hub.JobByName("mailed")->id, "carol@example.org");
    EXPECT_FALSE(invitation.mailed);
    EXPECT_FALSE(invitation.mail_error.empty());
    EXPECT_EQ(invitation.link.rfind("http://hub.example:8080/invite#code=", 0), 0u);
  }
  {
    // No --public-url: a mail would carry a link without a host (issue 18, item 8). Nothing
    // is sent; the owner gets the relative link to pass on and a reason.
    SmtpPeer idle;
    options.smtp.url = "smtp://127.0.0.1:" + std::to_string(idle.port());
    options.public_url.clear();
    hub::Hub hub(options);
    const hub::User alice = *hub.FindUser("alice");
    const hub::InvitationResult invitation =
        hub.Invite(alice, hub.JobByName("mailed")->id, "dave@example.org");
    EXPECT_FALSE(invitation.mailed);
    EXPECT_NE(invitation.mail_error.find("--public-url"), std::string::npos)
        << invitation.mail_error;
    EXPECT_EQ(invitation.link.rfind("/invite#code=", 0), 0u);
    EXPECT_EQ(idle.transcript().find("RCPT TO"), std::string::npos) << idle.transcript();
  }
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace piazza
