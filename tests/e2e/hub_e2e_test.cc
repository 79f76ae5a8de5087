// End to end on loopback: a real `piazza serve`, three `piazza phone` processes at once
// (landscape and portrait phones with different intrinsics, one of them an invited
// contributor) replaying synthetic videos through the frame selector (each view held for
// three video frames, so most frames are not novel; blur is left to the selector's unit
// tests). The hub is killed with SIGKILL in the middle of the uploads and restarted on the
// same port; the phones retry. At the end every frame a phone had acknowledged is stored
// exactly once, and all but at most two are registered (the arrival order, and with it the
// engine's result, differs on every run; one CI run left one frame pending), in one model
// holding the cameras of all three devices. Meanwhile a client follows the model with
// `model?since=V` deltas, and its copy ends equal to the full model. SIGTERM then stops the
// hub cleanly and `piazza export` writes the model offline.

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <regex>
#include <set>
#include <thread>

#include "core/scene/colmap_io.h"
#include "core/util/file.h"
#include "net/client.h"
#include "net/model_wire.h"
#include "tests/scene/test_paths.h"

extern char** environ;

namespace piazza {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// A child process whose stdout and stderr go to a file.
struct Child {
  pid_t pid = -1;
  fs::path log;
};

Child Spawn(const std::vector<std::string>& args, const fs::path& log) {
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, 1, 2);
  std::vector<char*> argv;
  for (const std::string& arg : args) argv.push_back(const_cast<char*>(arg.c_str()));
  argv.push_back(nullptr);
  Child child;
  child.log = log;
  const int result = posix_spawn(&child.pid, argv[0], &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  EXPECT_EQ(result, 0) << "cannot start " << args[0];
  return child;
}

// Waits for the child; returns its exit status, or -1 after `timeout_s` (the child is then
// killed).
int Wait(const Child& child, double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    if (waitpid(child.pid, &status, WNOHANG) == child.pid) {
      return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  kill(child.pid, SIGKILL);
  waitpid(child.pid, nullptr, 0);
  return -1;
}

int RunChild(const std::vector<std::string>& args, const fs::path& log, double timeout_s = 300) {
  return Wait(Spawn(args, log), timeout_s);
}

std::string Log(const Child& child) { return ReadFileToString(child.log); }

// Waits until the hub's log says where it listens; returns the port (0 on timeout).
int WaitForPort(const Child& hub, double timeout_s) {
  const std::regex listening("listening on 127\\.0\\.0\\.1:([0-9]+)");
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < deadline) {
    std::smatch match;
    const std::string log = Log(hub);
    if (std::regex_search(log, match, listening)) return std::stoi(match[1]);
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return 0;
}

TEST(HubEndToEndTest, ThreePhonesSurviveAHubCrashAndBuildOneModel) {
  const std::string exe = PIAZZA_EXECUTABLE;
  const fs::path dir = testing::FreshTempDir("hub_e2e");
  const fs::path data = dir / "data";
  // Three phones walking 150 degrees each around the building, 22 frames apiece.
  ASSERT_EQ(RunChild({exe, "synth", "--output", (dir / "scene").string(), "--devices", "3",
                      "--frames", "22", "--arc", "150", "--seed", "2", "--no-depth", "--video"},
                     dir / "synth.log", 900),
            0)
      << ReadFileToString(dir / "synth.log");
  for (const std::string user : {"alice", "bob"}) {
    WriteFileAtomic(dir / (user + ".pw"), user + "-password\n");
    ASSERT_EQ(RunChild({exe, "user", "add", "--data", data.string(), "--name", user,
                        "--password-file", (dir / (user + ".pw")).string()},
                       dir / "user.log"),
              0)
        << ReadFileToString(dir / "user.log");
  }
  Child hub =
      Spawn({exe, "serve", "--data", data.string(), "--listen", "127.0.0.1:0"}, dir / "hub1.log");
  const int port = WaitForPort(hub, 30);
  ASSERT_GT(port, 0) << Log(hub);
  const std::string url = "http://127.0.0.1:" + std::to_string(port);

  // Alice owns the job and invites Bob, whose phone joins as a contributor.
  net::HubClient alice(url);
  const auto login =
      alice.PostJson("/api/v1/login", {{"name", "alice"}, {"password", "alice-password"}});
  ASSERT_EQ(login.status, 200) << login.body;
  alice.SetToken(login.Json()["token"].get<std::string>());
  const auto job = alice.PostJson("/api/v1/jobs", {{"name", "e2e"}});
  ASSERT_EQ(job.status, 201) << job.body;
  const int64_t job_id = job.Json()["id"].get<int64_t>();
  const auto invitation = alice.PostJson("/api/v1/jobs/" + std::to_string(job_id) + "/invitations",
                                         {{"email", "bob@example.org"}});
  ASSERT_EQ(invitation.status, 201) << invitation.body;

  std::vector<Child> phones;
  for (int i = 1; i <= 3; ++i) {
    const std::string user = i == 3 ? "bob" : "alice";
    std::vector<std::string> args = {
        exe,
        "phone",
        "--hub",
        url,
        "--user",
        user,
        "--password-file",
        (dir / (user + ".pw")).string(),
        "--job",
        "e2e",
        "--device",
        "Synthetic Phone" + std::to_string(i) + " SimOS",
        "--video",
        (dir / "scene" / "videos" / ("phone" + std::to_string(i) + ".avi")).string(),
        "--realtime",
        "--retry-seconds",
        "120",
        "--wait-seconds",
        "600"};
    if (i == 3) {
      args.push_back("--invitation");
      args.push_back(invitation.Json()["code"].get<std::string>());
    }
    phones.push_back(Spawn(args, dir / ("phone" + std::to_string(i) + ".log")));
  }

  // Kill the hub while the phones are uploading (once it has stored three frames: waits on
  // what the hub's API says it holds, not on time or log text, so a loaded machine cannot move
  // the crash), then bring it
  // back at once on the same port (the acceptor reuses the address).
  auto count_stored = [](const std::string& log) {
    size_t count = 0;
    for (size_t at = log.find(" stored ("); at != std::string::npos;
         at = log.find(" stored (", at + 1)) {
      ++count;
    }
    return count;
  };
  const auto first_frame_deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  const std::string frames_path = "/api/v1/jobs/" + std::to_string(job_id) + "/frames";
  auto frames_stored = [&] {
    const auto answer = alice.Get(frames_path);
    return answer.status == 200 ? answer.Json()["frames"].size() : size_t{0};
  };
  while (frames_stored() < 3 && std::chrono::steady_clock::now() < first_frame_deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_GE(frames_stored(), 3u) << Log(hub);
  ASSERT_EQ(kill(hub.pid, SIGKILL), 0);
  EXPECT_EQ(Wait(hub, 10), 128 + SIGKILL);
  const size_t stored_before_crash = count_stored(Log(hub));
  hub = Spawn(
      {exe, "serve", "--data", data.string(), "--listen", "127.0.0.1:" + std::to_string(port)},
      dir / "hub2.log");
  ASSERT_EQ(WaitForPort(hub, 30), port) << Log(hub);

  // A viewer follows the growing model by deltas, as a phone's preview does.
  std::atomic<bool> phones_done{false};
  json viewer_copy = json::object();
  size_t deltas = 0, delta_bytes = 0, full_answers = 0, full_bytes = 0;
  const std::string model_path = "/api/v1/jobs/" + std::to_string(job_id) + "/model";
  auto poll = [&](net::HubClient& viewer) {
    const std::string since =
        viewer_copy.contains("version") ? "?since=" + viewer_copy["version"].dump() : "";
    const auto answer = viewer.Get(model_path + since);
    if (answer.status != 200) return;
    const json body = answer.Json();
    if (body.value("delta", false)) {
      ++deltas;
      delta_bytes += answer.body.size();
    } else if (body.value("changed", false)) {
      ++full_answers;
      full_bytes += answer.body.size();
    }
    net::ApplyModelJson(viewer_copy, body);
  };
  std::thread viewer_thread([&] {
    net::HubClient viewer(url);
    viewer.SetToken(alice.token());
    while (!phones_done) {
      try {
        poll(viewer);
      } catch (const std::exception& error) {
        std::printf("e2e: viewer poll failed: %s\n", error.what());
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(700));
    }
  });
  for (size_t i = 0; i < phones.size(); ++i) {
    EXPECT_EQ(Wait(phones[i], 1200), 0) << Log(phones[i]);
  }
  phones_done = true;
  viewer_thread.join();
  std::printf("e2e: %zu frames stored before the SIGKILL\n", stored_before_crash);

  // Every frame each phone had acknowledged ("sent") is stored exactly once; all but at most
  // two are registered (the engine's result depends on the arrival order, which the crash
  // and the three phones make different on every run).
  size_t sent = 0;
  // Each video holds 66 frames (22 views x 3); the selector sends the sharp, novel ones.
  const std::regex summary("offered ([0-9]+), sent ([0-9]+), failed 0, registered ([0-9]+)");
  for (const Child& phone : phones) {
    std::smatch match;
    const std::string log = Log(phone);
    ASSERT_TRUE(std::regex_search(log, match, summary)) << log;
    EXPECT_EQ(match[1], "66");
    EXPECT_GE(std::stoul(match[2]), 12u) << log;
    EXPECT_LE(std::stoul(match[2]), 22u) << log;
    EXPECT_GE(std::stoul(match[3]) + 2, std::stoul(match[2])) << log;
    sent += std::stoul(match[2]);
  }
  std::printf("e2e: the phones' selectors sent %zu of 198 video frames\n", sent);
  // The crash came in the middle of the uploads: the restarted hub stored the rest.
  EXPECT_LT(stored_before_crash, sent);
  ASSERT_TRUE(alice.Get("/api/v1/health").status == 200);
  const auto relogin =
      alice.PostJson("/api/v1/login", {{"name", "alice"}, {"password", "alice-password"}});
  alice.SetToken(relogin.Json()["token"].get<std::string>());
  const std::string job_path = "/api/v1/jobs/" + std::to_string(job_id);
  const json frames = alice.Get(job_path + "/frames").Json()["frames"];
  EXPECT_EQ(frames.size(), sent);
  std::set<std::string> ids, hashes;
  std::set<int64_t> devices;
  size_t registered = 0;
  for (const json& frame : frames) {
    ids.insert(frame["frame_id"].get<std::string>());
    hashes.insert(frame["sha256"].get<std::string>());
    devices.insert(frame["device"].get<int64_t>());
    registered += frame["state"] == "registered";
  }
  EXPECT_EQ(ids.size(), frames.size());
  EXPECT_EQ(hashes.size(), frames.size());
  EXPECT_EQ(devices.size(), 3u);
  EXPECT_GE(registered + 2, frames.size());
  for (const json& frame : frames) {
    if (frame["state"] != "registered") {
      std::printf("e2e: %s not registered: %s\n", frame["frame_id"].get<std::string>().c_str(),
                  frame["reason"].get<std::string>().c_str());
    }
  }
  const json model = alice.Get(job_path + "/model").Json();
  EXPECT_EQ(model["models"], 1);
  EXPECT_EQ(model["cameras"].size(), registered);
  std::set<int64_t> model_devices;
  for (const json& camera : model["cameras"]) model_devices.insert(camera["device"].get<int64_t>());
  EXPECT_EQ(model_devices.size(), 3u);
  EXPECT_GT(model["num_points"].get<size_t>(), 1000u);
  std::printf("e2e: %zu frames sent, %zu registered, %zu points\n", sent, registered,
              model["num_points"].get<size_t>());

  // The viewer's copy, brought up to date by one more delta, equals the full model.
  bool compared = false;
  for (int attempt = 0; attempt < 5 && !compared; ++attempt) {
    const json full = alice.Get(job_path + "/model").Json();
    net::HubClient viewer(url);
    viewer.SetToken(alice.token());
    poll(viewer);
    if (viewer_copy["version"] != full["version"]) continue;  // The model moved on.
    EXPECT_EQ(viewer_copy, full);
    compared = true;
  }
  EXPECT_TRUE(compared);
  EXPECT_GT(deltas, 0u);  // How many depends on the machine's speed; at least one came.
  std::printf("e2e: viewer: %zu full answers (%zu KB), %zu deltas (%zu KB, mean %zu bytes)\n",
              full_answers, full_bytes / 1024, deltas, delta_bytes / 1024,
              deltas ? delta_bytes / deltas : 0);

  // SIGTERM: the hub checkpoints and exits cleanly; the export works offline.
  ASSERT_EQ(kill(hub.pid, SIGTERM), 0);
  EXPECT_EQ(Wait(hub, 120), 0) << Log(hub);
  EXPECT_NE(Log(hub).find("stopped cleanly"), std::string::npos);
  ASSERT_EQ(RunChild({exe, "export", "--data", data.string(), "--job", "e2e", "--format",
                      "colmap-txt", "--output", (dir / "export").string()},
                     dir / "export.log"),
            0)
      << ReadFileToString(dir / "export.log");
  const Reconstruction exported = ReadColmapModel(dir / "export");
  EXPECT_EQ(exported.Statistics().num_registered_images, registered);
  EXPECT_EQ(exported.Devices().size(), 3u);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace piazza
