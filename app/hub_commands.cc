// piazza serve, piazza user add and piazza export: the headless hub and its offline tools.

#include <pthread.h>
#include <unistd.h>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>

#include "app/commands.h"
#include "core/features/extraction.h"
#include "core/hub/hub.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "net/server.h"
#include "net/tls.h"

namespace piazza::app {
namespace fs = std::filesystem;

namespace {

struct ServeArgs {
  fs::path data;
  std::string listen = "0.0.0.0:8080";
  bool open_registration = false;
  std::string public_url;
  double max_upload_mb = 32;
  double max_image_mp = 50;
  double descriptor_memory_mb = 64;
  int threads = 2;
  int workers = 4;
  double read_timeout_s = 30;
  double header_timeout_s = 10;
  size_t max_connections = 1000;
  size_t max_connections_per_address = 64;
  bool tls = false;
  bool live_dense = false;
  double live_dense_interval_s = 10;
  int dense_max_image_size = 1600;
  std::string features = "sift";
  fs::path web_root;
  std::string smtp_url, smtp_from = "piazza@localhost", smtp_user;
  fs::path smtp_password_file;
};

std::pair<std::string, uint16_t> ParseListen(const std::string& listen) {
  const size_t colon = listen.rfind(':');
  if (colon == std::string::npos || colon + 1 == listen.size()) {
    throw CLI::ValidationError("--listen", "expected ADDRESS:PORT, e.g. 0.0.0.0:8080");
  }
  const std::string port = listen.substr(colon + 1);
  if (port.find_first_not_of("0123456789") != std::string::npos || port.size() > 5 ||
      std::stoi(port) > 65535) {
    throw CLI::ValidationError("--listen", "'" + port + "' is not a port number");
  }
  return {listen.substr(0, colon), static_cast<uint16_t>(std::stoi(port))};
}

int Serve(const ServeArgs& args) {
  // SIGINT and SIGTERM are taken by sigwait() below, in this thread only: block them before
  // any thread starts so every thread inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  const auto [address, port] = ParseListen(args.listen);
  hub::HubOptions options;
  options.data_dir = args.data;
  options.open_registration = args.open_registration;
  options.max_upload_bytes = static_cast<size_t>(args.max_upload_mb * 1024 * 1024);
  options.max_image_pixels = static_cast<size_t>(args.max_image_mp * 1e6);
  // OpenCV refuses to decode more than this anywhere in the process (engine, dense), not only
  // at upload; read once, before the first decode.
  ::setenv("OPENCV_IO_MAX_IMAGE_PIXELS", std::to_string(options.max_image_pixels).c_str(), 0);
  options.public_url = args.public_url;
  options.runtime.streaming.features.type = *FeatureTypeFromName(args.features);  // Checked.
  options.runtime.streaming.descriptor_memory_bytes =
      static_cast<size_t>(args.descriptor_memory_mb * 1048576.0);
  options.live_dense = args.live_dense;
  options.live_dense_interval_s = args.live_dense_interval_s;
  options.dense.max_image_size = args.dense_max_image_size;
  options.smtp.url = args.smtp_url;
  options.smtp.from = args.smtp_from;
  options.smtp.user = args.smtp_user;
  if (!args.smtp_password_file.empty()) {
    options.smtp.password = ReadSecretFile(args.smtp_password_file);
  }
  hub::Hub hub(options);
  net::ServerOptions server_options;
  server_options.address = address;
  server_options.port = port;
  server_options.threads = args.threads;
  server_options.request_threads = args.workers;
  server_options.read_timeout_s = args.read_timeout_s;
  server_options.header_timeout_s = args.header_timeout_s;
  server_options.max_connections = args.max_connections;
  server_options.max_connections_per_address = args.max_connections_per_address;
  server_options.max_request_bytes = options.max_upload_bytes + (256u << 10);
  server_options.web_root = args.web_root;
  std::string fingerprint;
  if (args.tls) {
    char hostname[256] = {};
    ::gethostname(hostname, sizeof hostname - 1);
    const net::TlsFiles files = net::EnsureSelfSignedCertificate(
        args.data / "tls", {address, "127.0.0.1", "localhost", hostname});
    server_options.tls_certificate_file = files.certificate;
    server_options.tls_key_file = files.key;
    fingerprint = files.fingerprint;
  }
  net::HubServer server(hub, server_options);
  server.Start();
  if (options.public_url.empty()) {
    // Invitation links need an address phones can reach; the listen address is a fallback.
    spdlog::info("invitation links use {} (set --public-url for the LAN address)", server.url());
  }
  std::printf("piazza hub: data in %s, listening on %s:%u%s\n", fs::absolute(args.data).c_str(),
              address.c_str(), server.port(), args.tls ? " (TLS)" : "");
  if (args.tls) {
    std::printf("piazza hub: certificate SHA-256 fingerprint %s\n", fingerprint.c_str());
  }
  if (hub.NumUsers() == 0) {
    std::printf(
        "piazza hub: no user accounts yet; add one with\n"
        "  piazza user add --data %s --name NAME --password-file FILE\n",
        args.data.c_str());
  }
  std::fflush(stdout);
  int signal = 0;
  sigwait(&signals, &signal);
  spdlog::info("{}: finishing uploads in flight, checkpointing jobs", strsignal(signal));
  server.Stop();
  hub.Stop();
  spdlog::info("hub stopped cleanly");
  return 0;
}

struct LinkArgs {
  fs::path data;
  std::string job, user, hub;
  double expires_hours = 24;
  bool view = false;
};

// piazza link: a join link for a job (created for the user when it does not exist yet),
// made offline in the data folder, so it works beside a running hub.
void RegisterLinkCommand(CLI::App& app) {
  auto args = std::make_shared<LinkArgs>();
  args->data = DefaultDataDir();
  CLI::App* command = app.add_subcommand(
      "link", "Print a link that lets a phone capture into a job (or, with --view, look at it)");
  command->add_option("--data", args->data, "Data folder of the hub")->capture_default_str();
  command->add_option("--job", args->job, "Job name (created for --user when missing)")->required();
  command->add_option("--user", args->user, "Account the link acts for")->required();
  command->add_option("--hub", args->hub,
                      "Address phones reach the hub at, e.g. https://192.168.1.10:8080");
  command->add_option("--expires", args->expires_hours, "Hours the link stays valid")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 366.0 * 24));
  command->add_flag("--view", args->view, "A viewer link (look only) instead of a capture link");
  command->callback([args] {
    if (!fs::exists(args->data / "hub.db")) throw IoError(args->data, "holds no hub database");
    hub::HubOptions options;
    options.data_dir = args->data;
    options.start_runtimes = false;
    hub::Hub hub(options);
    const auto user = hub.FindUser(args->user);
    if (!user) throw CLI::ValidationError("--user", "no account '" + args->user + "' on this hub");
    const auto existing = hub.JobByName(args->job);
    const hub::Job job =
        existing ? hub.OpenJob(*user, existing->id) : hub.CreateJob(*user, args->job);
    const hub::JoinLinkResult made = hub.CreateJoinLink(
        *user, job.id, args->view ? hub::JoinKind::kView : hub::JoinKind::kCapture,
        args->expires_hours * 3600);
    std::string base = args->hub;
    while (!base.empty() && base.back() == '/') base.pop_back();
    std::string path = made.path;
    const fs::path certificate = args->data / "tls" / "cert.pem";
    if (base.rfind("https://", 0) == 0 && fs::exists(certificate)) {
      // The page shows the fingerprint for the user to compare with the browser's.
      std::string fingerprint = net::CertificateFingerprint(ReadFileToString(certificate));
      std::string escaped;
      for (const char c : fingerprint) escaped += c == ':' ? std::string("%3A") : std::string(1, c);
      const size_t fragment = path.find('#');
      const bool query = path.substr(0, fragment).find('?') != std::string::npos;
      path.insert(fragment, (query ? "&fp=" : "?fp=") + escaped);
    }
    std::printf("%s%s\n", base.c_str(), path.c_str());
    std::fprintf(stderr, "piazza link: %s link %lld for job '%s', valid %.1f h%s\n",
                 args->view ? "view" : "capture", static_cast<long long>(made.link.id),
                 job.name.c_str(), args->expires_hours,
                 base.empty() ? " (prefix it with the hub's address, or pass --hub)" : "");
  });
}

}  // namespace

std::string ReadSecretFile(const fs::path& file) {
  std::string secret = ReadFileToString(file);
  secret = secret.substr(0, secret.find_first_of("\r\n"));
  return secret;
}

void RegisterHubCommands(CLI::App& app) {
  auto serve = std::make_shared<ServeArgs>();
  serve->data = DefaultDataDir();
  CLI::App* command =
      app.add_subcommand("serve", "Run the headless hub: phones stream frames into jobs");
  command->add_option("--data", serve->data, "Data folder (database, images, checkpoints)")
      ->capture_default_str();
  command->add_option("--listen", serve->listen, "ADDRESS:PORT to listen on (port 0: any)")
      ->capture_default_str();
  command->add_flag("--open-registration", serve->open_registration,
                    "Let anyone create an account through the API");
  command->add_option("--public-url", serve->public_url,
                      "Base URL phones reach the hub at, for invitation links");
  command->add_option("--max-upload-mb", serve->max_upload_mb, "Largest frame upload, MiB")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 1024.0));
  command
      ->add_option("--max-image-mp", serve->max_image_mp,
                   "Largest frame, megapixels, as its header claims (refused before decoding)")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 1000.0));
  command
      ->add_option("--descriptor-memory-mb", serve->descriptor_memory_mb,
                   "Per job: MiB of checkpointed frames' descriptors kept in memory (the rest "
                   "are read back from the checkpoint when matched)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1048576.0));
  command->add_option("--threads", serve->threads, "Network threads")
      ->capture_default_str()
      ->check(CLI::Range(1, 64));
  command
      ->add_option("--workers", serve->workers,
                   "Threads that handle requests (storing frames, answering queries)")
      ->capture_default_str()
      ->check(CLI::Range(1, 64));
  command
      ->add_option(
          "--features", serve->features,
          "Features of new jobs: sift (accurate) or orb (faster extraction, less accurate; jobs "
          "resumed from a checkpoint keep theirs)")
      ->check(CLI::IsMember({"sift", "orb"}))
      ->capture_default_str();
  command->add_option("--smtp-url", serve->smtp_url,
                      "Mail invitations through this server, e.g. smtp://mail.example.org:587");
  command->add_option("--smtp-from", serve->smtp_from, "Sender of invitation mails")
      ->capture_default_str();
  command->add_option("--smtp-user", serve->smtp_user, "SMTP login");
  command
      ->add_option("--smtp-password-file", serve->smtp_password_file,
                   "File whose first line is the SMTP password")
      ->check(CLI::ExistingFile);
  command->add_flag("--live-dense", serve->live_dense,
                    "Densify each job in the background while frames arrive, at low priority: "
                    "views whose poses have settled get depth maps, the cloud is republished "
                    "as it grows");
  command
      ->add_option("--live-dense-interval", serve->live_dense_interval_s,
                   "Seconds between two live densification rounds, at least")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 3600.0));
  command
      ->add_option("--dense-max-image-size", serve->dense_max_image_size,
                   "Longer side of the images depth maps are computed on, pixels")
      ->capture_default_str()
      ->check(CLI::Range(64, 16384));
  command->add_flag("--tls", serve->tls,
                    "Serve HTTPS with a self-signed certificate kept in DATA/tls (made on first "
                    "start; its fingerprint is printed)");
  command
      ->add_option("--read-timeout", serve->read_timeout_s,
                   "Longest pause, in seconds, while a client sends a request's body")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 3600.0));
  command
      ->add_option("--header-timeout", serve->header_timeout_s,
                   "Seconds a client may take to send a request's header (or stay idle "
                   "between requests)")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 3600.0));
  command
      ->add_option("--max-connections", serve->max_connections,
                   "Connections open at once (more are answered 503); also kept under the "
                   "descriptor limit")
      ->capture_default_str()
      ->check(CLI::Range(8, 1000000));
  command
      ->add_option("--max-connections-per-address", serve->max_connections_per_address,
                   "Connections open at once from one client address")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  command
      ->add_option("--web-root", serve->web_root,
                   "Folder of the built web pages (default: the one installed with piazza)")
      ->check(CLI::ExistingDirectory);
  command->callback([serve] {
    if (const int status = Serve(*serve)) throw CLI::RuntimeError(status);
  });

  RegisterLinkCommand(app);

  CLI::App* user = app.add_subcommand("user", "Manage the hub's user accounts");
  user->require_subcommand(1);
  CLI::App* add = user->add_subcommand("add", "Create an account (offline, in a data folder)");
  auto data = std::make_shared<fs::path>(DefaultDataDir());
  auto name = std::make_shared<std::string>();
  auto password_file = std::make_shared<fs::path>();
  auto email = std::make_shared<std::string>();
  add->add_option("--data", *data, "Data folder of the hub")->capture_default_str();
  add->add_option("--name", *name, "User name")->required();
  add->add_option("--password-file", *password_file, "File whose first line is the password")
      ->required()
      ->check(CLI::ExistingFile);
  add->add_option("--email", *email, "E-mail address");
  add->callback([=] {
    hub::HubOptions options;
    options.data_dir = *data;
    options.start_runtimes = false;
    hub::Hub hub(options);
    const hub::User created = hub.AddUser(*name, ReadSecretFile(*password_file), *email);
    std::printf("user '%s' created (id %lld)\n", created.name.c_str(),
                static_cast<long long>(created.id));
  });

  CLI::App* exporter =
      app.add_subcommand("export", "Export a job's model from a hub's data folder");
  auto export_data = std::make_shared<fs::path>(DefaultDataDir());
  auto job = std::make_shared<std::string>();
  auto format = std::make_shared<std::string>("colmap-bin");
  auto output = std::make_shared<fs::path>();
  exporter->add_option("--data", *export_data, "Data folder of the hub")->capture_default_str();
  exporter->add_option("--job", *job, "Job name")->required();
  exporter
      ->add_option("--format", *format,
                   "colmap-txt, colmap-bin, ply (sparse points) or dense-ply (the latest dense "
                   "cloud)")
      ->capture_default_str()
      ->check(CLI::IsMember({"colmap-txt", "colmap-bin", "ply", "dense-ply"}));
  exporter->add_option("--output", *output, "Folder (COLMAP) or file (PLY) to write")->required();
  exporter->callback([=] {
    hub::HubOptions options;
    options.data_dir = *export_data;
    options.start_runtimes = false;
    if (!fs::exists(*export_data / "hub.db")) throw IoError(*export_data, "holds no hub database");
    hub::Hub hub(options);
    hub.ExportOffline(*job, hub::ExportFormatFromName(*format), *output);
    std::printf("exported job '%s' to %s\n", job->c_str(), output->c_str());
  });
}

}  // namespace piazza::app
