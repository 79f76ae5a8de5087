// piazza phone: acts as a phone. Takes frames from a video (through the frame selector) or
// an image folder, and uploads them to a hub with their metadata, retrying with back-off
// when the hub is away; prints progress from the hub's events. The work is
// net::PhoneClient's; this file parses the options.

#include <cstdio>

#include "app/commands.h"
#include "net/phone_client.h"

namespace piazza::app {
namespace fs = std::filesystem;

void RegisterPhoneCommand(CLI::App& app) {
  auto args = std::make_shared<net::PhoneOptions>();
  auto secret_file = std::make_shared<fs::path>();
  CLI::App* command =
      app.add_subcommand("phone", "Act as a phone: select frames and stream them to a hub");
  command->add_option("--hub", args->hub, "Hub URL, e.g. http://192.168.1.10:8080")->required();
  command->add_option("--user", args->user, "User name")->required();
  auto* password = command->add_option("--password", args->password, "Password");
  auto* password_file =
      command->add_option("--password-file", *secret_file, "File whose first line is the password")
          ->check(CLI::ExistingFile);
  password->excludes(password_file);
  command->add_option("--job", args->job, "Job to join (created when it does not exist)")
      ->required();
  command->add_option("--device", args->device, "\"MAKE MODEL OS\" of the phone")->required();
  auto* video =
      command->add_option("--video", args->video, "Video file to replay")->check(CLI::ExistingFile);
  auto* images = command->add_option("--images", args->images, "Folder of frames to send")
                     ->check(CLI::ExistingDirectory);
  video->excludes(images);
  command->add_option("--imu", args->imu, "Accelerometer samples: CSV time,ax,ay,az (phone axes)")
      ->check(CLI::ExistingFile);
  command->add_option("--invitation", args->invitation, "Invitation code to accept first");
  command->add_option("--fingerprint", args->fingerprint,
                      "SHA-256 fingerprint of the hub's certificate (https), as it prints it");
  command->add_flag("--realtime", args->realtime, "Send frames at their capture times");
  command->add_option("--fps", args->fps, "Frame rate assumed for --images")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  command->add_option("--focal-px", args->focal_px, "Focal length to report, pixels");
  command
      ->add_option("--retry-seconds", args->retry_seconds,
                   "How long to keep retrying when the hub is away")
      ->capture_default_str();
  command
      ->add_option("--wait-seconds", args->wait_seconds,
                   "How long to wait at the end for frames to register")
      ->capture_default_str();
  command->callback([args, secret_file] {
    if (args->video.empty() && args->images.empty()) {
      throw CLI::ValidationError("--video/--images", "give a video or an image folder");
    }
    if (!secret_file->empty()) {
      args->password = ReadSecretFile(*secret_file);
    }
    if (args->password.empty()) throw CLI::ValidationError("--password", "a password is needed");
    try {
      net::PhoneClient::SplitDevice(args->device);
    } catch (const std::invalid_argument& error) {
      throw CLI::ValidationError("--device", error.what());
    }
    net::PhoneClient phone(*args, [](const net::PhoneProgress& progress) {
      std::printf("phone %s: %s\n", progress.device.c_str(), progress.message.c_str());
      std::fflush(stdout);
    });
    const net::PhoneProgress result = phone.Run();
    if (result.failed > 0) throw CLI::RuntimeError(3);
  });
}

}  // namespace piazza::app
