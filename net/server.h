#pragma once
// The hub's HTTP/1.1 and WebSocket server (Boost.Beast): one session object per connection,
// a timeout on every read, a body limit answered with 413, a bounded write queue per
// WebSocket, and a graceful stop that lets requests in flight finish. Requests go to
// ApiRouter; GET /api/v1/jobs/{id}/events upgrades to a WebSocket of the job's events.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

#include "core/hub/hub.h"

namespace piazza::net {

struct ServerOptions {
  std::string address = "0.0.0.0";  // The LAN; tests use 127.0.0.1.
  uint16_t port = 8080;             // 0: an ephemeral port (see HubServer::port()).
  int threads = 2;                  // io_context threads (network only).
  int request_threads = 4;          // Workers that handle requests (disk, SQLite).
  int slow_threads = 2;             // Workers for password hashing, exports and mail.
  double read_timeout_s = 30.0;     // For each request (header and body).
  size_t max_request_bytes = (32u << 20) + (256u << 10);  // Body limit (413 above it).
  size_t max_queued_messages = 256;                       // Per WebSocket; newer are dropped.
  double drain_timeout_s = 30.0;  // Stop() waits this long for requests in flight.
  // HTTPS when set (PEM files, e.g. from EnsureSelfSignedCertificate in tls.h).
  std::filesystem::path tls_certificate_file;
  std::filesystem::path tls_key_file;
  // The built web pages (net/web_pages.h); empty: DefaultWebRoot(), next to the program.
  std::filesystem::path web_root;
};

class HubServer {
 public:
  HubServer(hub::Hub& hub, ServerOptions options);
  ~HubServer();
  HubServer(const HubServer&) = delete;
  HubServer& operator=(const HubServer&) = delete;

  // Binds, listens and starts the threads. Throws std::runtime_error when the address
  // cannot be bound.
  void Start();
  // Stops accepting, waits for requests in flight (up to drain_timeout_s), closes
  // WebSockets and joins the threads. Does not stop the hub.
  void Stop();
  uint16_t port() const;
  std::string url() const;  // "http://address:port" (https with TLS)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace piazza::net
