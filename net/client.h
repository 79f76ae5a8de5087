#pragma once
// A small synchronous client for the hub's protocol, on the same stack as the server
// (Boost.Beast): JSON and multipart requests with a token, and a WebSocket event stream on
// its own thread. Used by `piazza phone` and the tests.

#include <nlohmann/json.hpp>

#include <functional>
#include <memory>
#include <stdexcept>
#include <string>

#include "net/http_message.h"

namespace piazza::net {

// The hub could not be reached, or the connection broke or timed out. (A pinned fingerprint
// that does not match is a std::runtime_error: retrying will not help.)
class ConnectionError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct ClientResponse {
  int status = 0;
  std::string content_type;
  std::string body;
  // The body as JSON (null when it is not JSON).
  nlohmann::json Json() const;
  // The "error" message of an error answer, or the body.
  std::string ErrorMessage() const;
};

class HubClient {
 public:
  // `url` is "http://host:port" or "https://host:port"; throws ParseError otherwise.
  explicit HubClient(const std::string& url, double timeout_s = 30.0);
  // Over TLS, accept only a hub whose certificate has this SHA-256 fingerprint (as
  // `piazza serve --tls` prints it). Without one the certificate is not checked.
  void PinFingerprint(const std::string& fingerprint);
  bool tls() const { return tls_; }
  const std::string& fingerprint() const { return fingerprint_; }
  void SetToken(std::string token) { token_ = std::move(token); }
  const std::string& token() const { return token_; }
  const std::string& host() const { return host_; }
  const std::string& port() const { return port_; }

  // Each throws ConnectionError when no answer arrives.
  ClientResponse Get(const std::string& target);
  ClientResponse PostJson(const std::string& target, const nlohmann::json& body);
  ClientResponse Post(const std::string& target, const std::string& content_type, std::string body);
  ClientResponse Request(const std::string& method, const std::string& target,
                         const std::string& content_type, std::string body);

 private:
  std::string host_, port_, token_, fingerprint_;
  double timeout_s_;
  bool tls_ = false;
};

// A WebSocket subscription to a job's events (over TLS too, with the client's pinned
// fingerprint); messages arrive on the stream's own thread.
class EventStream {
 public:
  using Handler = std::function<void(const std::string& message)>;
  // Connects and starts reading; throws ConnectionError when the upgrade fails.
  EventStream(const HubClient& client, const std::string& target, Handler on_message);
  ~EventStream();
  EventStream(const EventStream&) = delete;
  EventStream& operator=(const EventStream&) = delete;
  void Close();
  bool open() const;

  struct Impl;  // Defined in client.cc (TCP and TLS variants).

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace piazza::net
