#pragma once
// The hub's HTTP/1.1 and WebSocket server (Boost.Beast): one session object per connection,
// a timeout on every read (shorter for headers than for bodies), a body limit answered with
// 413, the token checked on the headers before a body is read, caps on connections and body
// memory (per address and in all) answered with 503, a bounded write queue per WebSocket,
// and a graceful stop that lets requests in flight finish. Requests go to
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
  double header_timeout_s = 10.0;   // For a request's header (and an idle keep-alive).
  double read_timeout_s = 30.0;     // Longest pause while a body arrives.
  size_t max_request_bytes = (32u << 20) + (256u << 10);  // Body limit (413 above it).
  // Bodies of requests that need no token (log-in, registration, join): 413 above this.
  size_t max_public_request_bytes = 64u << 10;
  // Connections open at once (WebSockets included), in all and from one address; more are
  // answered 503 with Retry-After and closed. The total is also kept under the descriptor
  // limit, which Start() raises to its hard maximum.
  size_t max_connections = 1000;
  size_t max_connections_per_address = 64;
  // Request bodies being received or handled at once (by their announced length, or the body
  // limit for a chunked one), in all and from one address: 503 above.
  size_t max_body_memory_bytes = 512u << 20;
  size_t max_body_memory_per_address = 128u << 20;
  size_t max_queued_messages = 256;  // Per WebSocket; newer are dropped.
  double drain_timeout_s = 30.0;     // Stop() waits this long for requests in flight.
  // HTTPS when set (PEM files, e.g. from EnsureSelfSignedCertificate in tls.h).
  std::filesystem::path tls_certificate_file;
  std::filesystem::path tls_key_file;
  // The built web pages (net/web_pages.h); empty: DefaultWebRoot(), next to the program.
  std::filesystem::path web_root;
};

// Raises the process's soft limit on open descriptors to its hard limit (a hub holds one per
// connection); returns the soft limit now in force.
size_t RaiseDescriptorLimit();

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
  // The connection cap in force: max_connections, lowered to fit the descriptor limit.
  size_t connection_limit() const;
  std::string url() const;  // "http://address:port" (https with TLS)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace piazza::net
