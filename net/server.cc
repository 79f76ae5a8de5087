#include "net/server.h"

#include <boost/asio.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/beast.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket/ssl.hpp>

#include <sys/resource.h>

#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <optional>
#include <thread>
#include <unordered_map>
#include <utility>
#include <vector>

#include "core/util/logging.h"
#include "net/api.h"

namespace piazza::net {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;

template <class Stream>
constexpr bool kIsTls = std::is_same_v<Stream, TlsStream>;

std::string Mebibytes(size_t bytes) {
  return fmt::format("{:.1f} MiB", static_cast<double>(bytes) / (1u << 20));
}

struct ServerState {
  ServerState(hub::Hub& hub_in, ServerOptions options_in)
      : hub(hub_in),
        router(hub_in, options_in.web_root.empty() ? DefaultWebRoot() : options_in.web_root),
        options(std::move(options_in)) {}
  hub::Hub& hub;
  ApiRouter router;
  ServerOptions options;
  std::atomic<bool> stopping{false};
  std::unique_ptr<asio::thread_pool> request_pool;  // Handles requests (see OnBody).
  std::unique_ptr<asio::thread_pool> slow_pool;     // Password hashing, exports, mail.
  std::mutex mutex;
  std::condition_variable drained;
  int in_flight = 0;  // Requests whose header arrived and whose answer is not yet written.
  // Close every WebSocket (under mutex); the weak pointer tells whether it is still open.
  std::vector<std::pair<std::weak_ptr<void>, std::function<void()>>> closers;

  void BeginRequest() {
    std::lock_guard lock(mutex);
    ++in_flight;
  }
  void EndRequest() {
    std::lock_guard lock(mutex);
    --in_flight;
    drained.notify_all();
  }

  // Authorization headers whose token the pre-check accepted lately. The pre-check only
  // decides whether a body is read at all; every request is still authenticated against the
  // database when it is handled, so a token revoked meanwhile is refused all the same.
  std::mutex tokens_mutex;
  std::unordered_map<std::string, std::chrono::steady_clock::time_point> recent_tokens;

  bool RecentlyAccepted(const std::string& authorization) {
    std::lock_guard lock(tokens_mutex);
    const auto found = recent_tokens.find(authorization);
    return found != recent_tokens.end() &&
           std::chrono::steady_clock::now() - found->second < std::chrono::seconds(10);
  }
  void Accepted(const std::string& authorization) {
    std::lock_guard lock(tokens_mutex);
    if (recent_tokens.size() > 4096) recent_tokens.clear();  // Bounded; refilled as used.
    recent_tokens[authorization] = std::chrono::steady_clock::now();
  }

  // What is open and reserved, in all and per client address (under limits_mutex).
  std::mutex limits_mutex;
  size_t connection_limit = 0;  // Set by Start(): max_connections within the descriptors.
  size_t connections = 0;
  std::unordered_map<std::string, size_t> connections_by_address;
  size_t body_bytes = 0;
  std::unordered_map<std::string, size_t> body_bytes_by_address;
  std::chrono::steady_clock::time_point last_refusal_log;
  size_t refusals_since_log = 0;
  std::atomic<size_t> refusing{0};  // Refused connections still being answered.

  // Takes a connection slot for `address`; "" when admitted, else why not.
  std::string AdmitConnection(const std::string& address) {
    std::lock_guard lock(limits_mutex);
    size_t& mine = connections_by_address[address];
    std::string refusal;
    if (connections >= connection_limit) {
      refusal = "the hub has " + std::to_string(connections) + " connections open, its limit";
    } else if (mine >= options.max_connections_per_address) {
      refusal = "your address has " + std::to_string(mine) + " connections open, the limit";
    }
    if (refusal.empty()) {
      ++connections;
      ++mine;
      return refusal;
    }
    if (mine == 0) connections_by_address.erase(address);
    LogRefusal(address, refusal);
    return refusal + "; retry shortly";
  }
  void ReleaseConnection(const std::string& address) {
    std::lock_guard lock(limits_mutex);
    --connections;
    if (--connections_by_address[address] == 0) connections_by_address.erase(address);
  }
  // Reserves `bytes` of body memory for `address`; "" when granted, else why not.
  std::string ReserveBody(const std::string& address, size_t bytes) {
    std::lock_guard lock(limits_mutex);
    size_t& mine = body_bytes_by_address[address];
    std::string refusal;
    if (body_bytes + bytes > options.max_body_memory_bytes) {
      refusal = "the hub is receiving " + Mebibytes(body_bytes) + " of requests, its limit";
    } else if (mine + bytes > options.max_body_memory_per_address) {
      refusal = "your address is sending " + Mebibytes(mine) + " of requests at once, the limit";
    }
    if (refusal.empty()) {
      body_bytes += bytes;
      mine += bytes;
      return refusal;
    }
    if (mine == 0) body_bytes_by_address.erase(address);
    LogRefusal(address, refusal);
    return refusal + "; retry shortly";
  }
  void ReleaseBody(const std::string& address, size_t bytes) {
    std::lock_guard lock(limits_mutex);
    body_bytes -= bytes;
    size_t& mine = body_bytes_by_address[address];
    mine -= bytes;
    if (mine == 0) body_bytes_by_address.erase(address);
  }

 private:
  // Under limits_mutex. A flood must not flood the log: one line every 5 s at most.
  void LogRefusal(const std::string& address, const std::string& refusal) {
    ++refusals_since_log;
    const auto now = std::chrono::steady_clock::now();
    if (now - last_refusal_log < std::chrono::seconds(5)) return;
    spdlog::warn("{}: answered 503 ({}); {} refusals in the last 5 s", address, refusal,
                 refusals_since_log);
    last_refusal_log = now;
    refusals_since_log = 0;
  }
};

// A connection counted against the caps while any session holds it.
class ConnectionSlot {
 public:
  ConnectionSlot(ServerState& state, std::string address)
      : state_(state), address_(std::move(address)) {}
  ~ConnectionSlot() { state_.ReleaseConnection(address_); }
  ConnectionSlot(const ConnectionSlot&) = delete;
  ConnectionSlot& operator=(const ConnectionSlot&) = delete;

 private:
  ServerState& state_;
  std::string address_;
};

HttpResponse ErrorResponse(int status, const std::string& message) {
  HttpResponse response;
  response.status = status;
  response.body = nlohmann::json{{"error", message}}.dump(
      -1, ' ', false, nlohmann::json::error_handler_t::replace);  // It may quote the client.
  if (status == 503) response.headers.emplace_back("Retry-After", "2");
  return response;
}

// Beast's parser found the request malformed (not a connection that closed or stalled).
bool IsParseError(const beast::error_code& error) {
  return error && error.category() == http::make_error_code(http::error::bad_target).category() &&
         error != http::error::end_of_stream && error != http::error::partial_message;
}

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(s));
}

// A job's event stream over the HTTP session's stream (TCP or TLS).
template <class NextLayer>
class WebSocketSession : public std::enable_shared_from_this<WebSocketSession<NextLayer>> {
 public:
  // `allowed` says whether the subscriber may still see the job (its token still valid, the
  // user still the owner or a contributor): checked again every few seconds while events
  // flow, so a removed contributor or a revoked link stops receiving them.
  WebSocketSession(NextLayer&& next, ServerState& state, std::shared_ptr<ConnectionSlot> slot,
                   hub::row_t job_id, std::string peer, std::function<bool()> allowed)
      : ws_(std::move(next)),
        state_(state),
        slot_(std::move(slot)),
        job_id_(job_id),
        peer_(std::move(peer)),
        allowed_(std::move(allowed)) {}

  ~WebSocketSession() {
    if (subscription_) state_.hub.events().Unsubscribe(subscription_);
  }

  // Subscribes to the job's events first, then completes the handshake: an event published
  // while the 101 is on its way is queued and sent right after it, not lost.
  void Run(http::request<http::string_body> request) {
    Subscribe();
    beast::get_lowest_layer(ws_).expires_never();
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.async_accept(
        request, beast::bind_front_handler(&WebSocketSession::OnAccept, this->shared_from_this()));
  }

  // Thread-safe: queues the message on the session's strand.
  void Send(std::string message) {
    asio::post(ws_.get_executor(),
               [self = this->shared_from_this(), m = std::move(message)]() mutable {
                 self->Queue(std::move(m));
               });
  }

  void Close() {
    asio::post(ws_.get_executor(), [self = this->shared_from_this()] {
      if (!self->accepted_) {
        self->close_requested_ = true;  // Closed as soon as the handshake is done.
      } else if (self->ws_.is_open()) {
        self->ws_.async_close(websocket::close_code::going_away, [self](beast::error_code) {});
      }
    });
  }

 private:
  bool StillAllowed() {
    std::lock_guard lock(allowed_mutex_);
    if (!still_allowed_) return false;
    const auto now = std::chrono::steady_clock::now();
    if (now - last_check_ < std::chrono::seconds(2)) return true;
    last_check_ = now;
    try {
      still_allowed_ = allowed_();
    } catch (const std::exception&) {
      still_allowed_ = false;  // An expired token or a job the user may no longer open.
    }
    return still_allowed_;
  }

  void Subscribe() {
    std::weak_ptr<WebSocketSession> weak = this->weak_from_this();
    subscription_ = state_.hub.events().Subscribe(job_id_, [weak](const hub::HubEvent& event) {
      auto self = weak.lock();
      if (!self) return;
      if (!self->StillAllowed()) {
        spdlog::info("{}: events of job {} closed: access ended", self->peer_, self->job_id_);
        self->Close();
        return;
      }
      self->Send(event.ToJson());
    });
    {
      std::lock_guard lock(state_.mutex);
      // Drop the closers of sessions that are gone, so the list does not grow forever.
      std::erase_if(state_.closers, [](const auto& closer) { return closer.first.expired(); });
      state_.closers.emplace_back(weak, [weak] {
        if (auto self = weak.lock()) self->Close();
      });
    }
  }

  void OnAccept(beast::error_code error) {
    if (error) {
      state_.hub.events().Unsubscribe(subscription_);
      subscription_ = 0;
      queue_.clear();
      return;
    }
    spdlog::info("{}: events of job {} subscribed", peer_, job_id_);
    accepted_ = true;
    if (close_requested_) {
      ws_.async_close(websocket::close_code::going_away,
                      [self = this->shared_from_this()](beast::error_code) {});
      return;
    }
    if (!queue_.empty()) DoWrite();  // What arrived during the handshake.
    DoRead();
  }

  void Queue(std::string message) {
    if (queue_.size() >= state_.options.max_queued_messages) {
      ++dropped_;  // A slow reader: it can always fetch the model itself.
      return;
    }
    queue_.push_back(std::move(message));
    if (accepted_ && queue_.size() == 1) DoWrite();
  }

  void DoWrite() {
    ws_.text(true);
    ws_.async_write(
        asio::buffer(queue_.front()),
        beast::bind_front_handler(&WebSocketSession::OnWrite, this->shared_from_this()));
  }

  void OnWrite(beast::error_code error, size_t) {
    if (error) {
      queue_.clear();
      return;
    }
    queue_.pop_front();
    if (!queue_.empty()) DoWrite();
  }

  void DoRead() {
    ws_.async_read(buffer_,
                   beast::bind_front_handler(&WebSocketSession::OnRead, this->shared_from_this()));
  }

  void OnRead(beast::error_code error, size_t) {
    if (error) {
      if (subscription_) state_.hub.events().Unsubscribe(subscription_);
      subscription_ = 0;
      return;
    }
    buffer_.consume(buffer_.size());  // Clients have nothing to say; keep the connection.
    DoRead();
  }

  websocket::stream<NextLayer> ws_;
  beast::flat_buffer buffer_;
  ServerState& state_;
  std::shared_ptr<ConnectionSlot> slot_;
  hub::row_t job_id_;
  std::string peer_;
  std::function<bool()> allowed_;
  std::mutex allowed_mutex_;
  std::chrono::steady_clock::time_point last_check_ = std::chrono::steady_clock::now();
  bool still_allowed_ = true;
  uint64_t subscription_ = 0;
  bool accepted_ = false;  // The handshake is done: queued events may be written.
  bool close_requested_ = false;
  std::deque<std::string> queue_;
  size_t dropped_ = 0;
};

// A plain-TCP connection over a cap: a 503 written at once, what the client already sent
// read and dropped so the answer is not lost to a reset, all within a second, then closed.
// Such connections hold no slot, so they are bounded by number instead (kMaxRefusing).
class Refusal : public std::enable_shared_from_this<Refusal> {
 public:
  static constexpr size_t kMaxRefusing = 256;

  Refusal(tcp::socket socket, ServerState& state, const std::string& reason)
      : stream_(std::move(socket)), state_(state) {
    ++state_.refusing;
    const HttpResponse message = ErrorResponse(503, reason);
    response_.version(11);
    response_.result(http::status::service_unavailable);
    response_.set(http::field::server, "piazza-hub");
    response_.set(http::field::content_type, message.content_type);
    for (const auto& [name, value] : message.headers) response_.set(name, value);
    response_.keep_alive(false);
    response_.body() = message.body;
    response_.prepare_payload();
  }
  ~Refusal() { --state_.refusing; }
  Refusal(const Refusal&) = delete;
  Refusal& operator=(const Refusal&) = delete;

  void Run() {
    stream_.expires_after(std::chrono::seconds(1));
    http::async_write(stream_, response_,
                      [self = shared_from_this()](beast::error_code error, size_t) {
                        if (error) return;
                        beast::error_code ignored;
                        self->stream_.socket().shutdown(tcp::socket::shutdown_send, ignored);
                        self->Drain();
                      });
  }

 private:
  void Drain() {
    stream_.async_read_some(asio::buffer(drain_),
                            [self = shared_from_this()](beast::error_code error, size_t) {
                              if (!error) self->Drain();
                            });
  }

  beast::tcp_stream stream_;
  ServerState& state_;
  http::response<http::string_body> response_;
  std::array<char, 4096> drain_;
};

// One admitted connection: requests read one after the other (keep-alive), over TCP or TLS.
template <class Stream>
class HttpSession : public std::enable_shared_from_this<HttpSession<Stream>> {
 public:
  HttpSession(Stream&& stream, ServerState& state, std::string address, std::string peer,
              std::shared_ptr<ConnectionSlot> slot)
      : stream_(std::move(stream)),
        state_(state),
        address_(std::move(address)),
        peer_(std::move(peer)),
        slot_(std::move(slot)) {}

  ~HttpSession() { ReleaseBody(); }

  void Run() {
    if constexpr (kIsTls<Stream>) {
      beast::get_lowest_layer(stream_).expires_after(Seconds(state_.options.header_timeout_s));
      stream_.async_handshake(asio::ssl::stream_base::server, [self = this->shared_from_this()](
                                                                  beast::error_code error) {
        if (error) {
          spdlog::info("{}: TLS handshake failed: {}", self->peer_, error.message());
          return;
        }
        self->DoRead();
      });
    } else {
      asio::dispatch(stream_.get_executor(),
                     beast::bind_front_handler(&HttpSession::DoRead, this->shared_from_this()));
    }
  }

 private:
  void DoRead() {
    parser_.emplace();
    parser_->header_limit(16 * 1024);
    parser_->body_limit(state_.options.max_request_bytes);
    beast::get_lowest_layer(stream_).expires_after(Seconds(state_.options.header_timeout_s));
    http::async_read_header(
        stream_, buffer_, *parser_,
        beast::bind_front_handler(&HttpSession::OnHeader, this->shared_from_this()));
  }

  void OnHeader(beast::error_code error, size_t) {
    if (error == http::error::body_limit) {  // The Content-Length alone is over the limit.
      WriteError(413,
                 "the request is larger than the limit of " +
                     std::to_string(state_.options.max_request_bytes) + " bytes",
                 true);
      return;
    }
    if (error) {
      if (IsParseError(error)) {
        WriteError(400, "malformed HTTP request: " + error.message(), true);
      } else {
        Shutdown();
      }
      return;
    }
    state_.BeginRequest();
    counted_ = true;
    authenticated_.reset();
    traits_ = {};
    const auto length = parser_->content_length();
    if (length && *length > state_.options.max_request_bytes) {
      WriteError(413,
                 "the request has " + std::to_string(*length) + " bytes, more than the limit of " +
                     std::to_string(state_.options.max_request_bytes),
                 true);
      return;
    }
    const bool has_body = parser_->chunked() || (length && *length > 0);
    if (!has_body) {
      ReadBody();
      return;
    }
    const auto& header = parser_->get();
    Target target;
    try {
      target = ParseTarget(std::string(header.target()));
    } catch (const std::exception& bad) {
      WriteError(400, bad.what(), true);
      return;
    }
    const std::string method(header.method_string());
    traits_ = ApiRouter::Traits(method, target);
    const bool needs_token = traits_.needs_token;
    const size_t limit =
        needs_token ? state_.options.max_request_bytes : state_.options.max_public_request_bytes;
    if (length && *length > limit) {
      WriteError(413,
                 "the request has " + std::to_string(*length) + " bytes, more than the limit of " +
                     std::to_string(limit) + (needs_token ? "" : " for a request without a token"),
                 true);
      return;
    }
    parser_->body_limit(limit);
    const size_t size = length ? static_cast<size_t>(*length) : limit;
    // However slowly it trickles in, a body has a deadline: the read timeout plus its size at
    // 32 KiB/s (a phone on poor Wi-Fi sends its frames faster); one without a token, the
    // header timeout.
    body_deadline_ =
        std::chrono::steady_clock::now() +
        (needs_token
             ? Seconds(state_.options.read_timeout_s + static_cast<double>(size) / (32u << 10))
             : Seconds(state_.options.header_timeout_s));
    if (!needs_token) {
      ReserveAndReadBody(size);
      return;
    }
    // The token is checked on the headers alone (SQLite: on a worker), so a client without
    // one cannot make the hub receive and buffer a body.
    HttpRequest probe;
    probe.method = method;
    probe.target = std::string(header.target());
    probe.headers["authorization"] = std::string(header[http::field::authorization]);
    if (!probe.headers["authorization"].empty() &&
        state_.RecentlyAccepted(probe.headers["authorization"])) {
      ReserveAndReadBody(size);  // Frame after frame from one phone: no worker round trip.
      return;
    }
    asio::post(*state_.request_pool, [self = this->shared_from_this(), probe = std::move(probe),
                                      target = std::move(target), size]() {
      std::optional<HttpResponse> refusal;
      std::optional<hub::User> user;
      // Read before the check: a revocation that races with it counts as one after it.
      const uint64_t revocations = self->state_.router.hub().token_revocations();
      try {
        user = self->state_.router.Authenticate(probe, target);
        self->state_.Accepted(probe.headers.at("authorization"));
      } catch (const hub::HubError& refused) {
        refusal = ErrorResponse(StatusFor(refused.kind()), refused.what());
      } catch (const std::exception& failure) {
        spdlog::error("{} {}: {}", probe.method, LoggablePath(probe.target), failure.what());
        refusal = ErrorResponse(500, "internal error; the details are in the hub's log");
      }
      if (refusal) {
        spdlog::info("{} {} {} -> {} before its body", self->peer_, probe.method,
                     LoggablePath(probe.target), refusal->status);
      }
      asio::post(self->stream_.get_executor(),
                 [self, refusal = std::move(refusal), user = std::move(user), size, revocations]() {
                   if (refusal) {
                     self->Write(*refusal, true);
                   } else {
                     self->authenticated_ = user;  // The router need not look it up again.
                     self->authenticated_at_revocations_ = revocations;
                     self->ReserveAndReadBody(size);
                   }
                 });
    });
  }

  // Body memory is reserved (by the announced size, or the limit for a chunked body) only once
  // the request may send one: a request without a valid token reserves nothing.
  void ReserveAndReadBody(size_t size) {
    if (const std::string busy = state_.ReserveBody(address_, size); !busy.empty()) {
      WriteError(503, busy, true);
      return;
    }
    reserved_body_ = size;
    ReadBody();
  }

  // The body arrives in parts: the read timeout is the longest pause between two of them,
  // within the body's deadline.
  void ReadBody() {
    if (parser_->is_done()) {
      asio::post(stream_.get_executor(),
                 [self = this->shared_from_this()] { self->OnBody(beast::error_code(), 0); });
      return;
    }
    parser_->eager(true);  // A chunked body: parse every chunk that has arrived.
    beast::get_lowest_layer(stream_).expires_at(std::min(
        std::chrono::steady_clock::now() + Seconds(state_.options.read_timeout_s), body_deadline_));
    http::async_read_some(
        stream_, buffer_, *parser_,
        beast::bind_front_handler(&HttpSession::OnBodyPart, this->shared_from_this()));
  }

  void OnBodyPart(beast::error_code error, size_t) {
    if (!error && !parser_->is_done()) {
      ReadBody();
      return;
    }
    OnBody(error, 0);
  }

  void OnBody(beast::error_code error, size_t) {
    if (error == http::error::body_limit) {
      WriteError(413, "the request body is over the limit", true);
      return;
    }
    if (error == beast::error::timeout) {  // tcp_stream has closed the socket already.
      spdlog::warn("{}: disconnected: the request did not arrive within {} s", peer_,
                   state_.options.read_timeout_s);
      Finish();
      return;
    }
    if (IsParseError(error)) {  // A malformed chunk size, say: answered, then closed.
      WriteError(400, "malformed HTTP request body: " + error.message(), true);
      return;
    }
    if (error) {
      Finish();
      Shutdown();
      return;
    }
    http::request<http::string_body> request = parser_->release();
    if (websocket::is_upgrade(request)) {
      if (state_.stopping) {
        WriteError(503, "the hub is stopping", true);
        return;
      }
      // The token and the job are checked on a worker (SQLite), never on an io thread.
      auto shared = std::make_shared<http::request<http::string_body>>(std::move(request));
      asio::post(*state_.request_pool, [self = this->shared_from_this(), shared]() {
        auto checked = std::make_shared<UpgradeCheck>(self->CheckUpgrade(*shared));
        asio::post(self->stream_.get_executor(),
                   [self, shared, checked]() { self->Upgrade(std::move(*shared), *checked); });
      });
      return;
    }
    HttpRequest message;
    message.method = std::string(request.method_string());
    message.target = std::string(request.target());
    for (const auto& field : request) {
      std::string name(field.name_string());
      std::transform(name.begin(), name.end(), name.begin(),
                     [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
      message.headers[name] = std::string(field.value());
    }
    message.body = std::move(request.body());
    // The work (disk, SQLite, password hashing, exports, mail) runs on a worker pool, never
    // on the io threads, so a slow request does not hold up the others' reads and writes.
    // Password hashing, exports and invitations have a pool of their own.
    asio::thread_pool& pool = traits_.slow ? *state_.slow_pool : *state_.request_pool;
    // A token revoked while the body came in (a log-out, a revoked link) is checked again.
    if (authenticated_ &&
        state_.router.hub().token_revocations() != authenticated_at_revocations_) {
      authenticated_.reset();
    }
    asio::post(pool, [self = this->shared_from_this(), message = std::move(message),
                      user = std::exchange(authenticated_, std::nullopt),
                      close = !request.keep_alive()]() {
      HttpResponse response = self->state_.router.Handle(message, user);
      if (message.method == "POST" || response.status >= 400) {
        spdlog::info("{} {} {} -> {}", self->peer_, message.method, LoggablePath(message.target),
                     response.status);
      }
      asio::post(self->stream_.get_executor(), [self, response = std::move(response), close]() {
        self->Write(response, close || self->state_.stopping);
      });
    });
  }

  struct UpgradeCheck {
    hub::row_t job_id = 0;
    std::optional<HttpResponse> refusal;
    std::function<bool()> allowed;
  };

  // On a worker: whether the upgrade's token may follow the job's events.
  UpgradeCheck CheckUpgrade(const http::request<http::string_body>& request) {
    UpgradeCheck check;
    try {
      const Target target = ParseTarget(std::string(request.target()));
      const auto segments = target.Segments();
      if (segments.size() != 5 || segments[0] != "api" || segments[1] != "v1" ||
          segments[2] != "jobs" || segments[4] != "events") {
        throw hub::HubError(hub::ErrorKind::kNotFound,
                            "WebSockets are served at /api/v1/jobs/{id}/events");
      }
      HttpRequest upgrade;
      upgrade.headers["authorization"] = std::string(request[http::field::authorization]);
      const hub::User user = state_.router.Authenticate(upgrade, target, /*websocket=*/true);
      const std::string& id = segments[3];
      if (id.empty() || id.size() > 18 || id.find_first_not_of("0123456789") != std::string::npos) {
        throw hub::HubError(hub::ErrorKind::kBadRequest, "'" + id + "' is not a job id");
      }
      const hub::row_t job_id = std::stoll(id);
      state_.hub.OpenJob(user, job_id);
      check.job_id = job_id;
      check.allowed = [&state = state_, upgrade, target, job_id] {
        state.hub.OpenJob(state.router.Authenticate(upgrade, target, /*websocket=*/true), job_id);
        return true;
      };
    } catch (const hub::HubError& error) {
      check.refusal = ErrorResponse(StatusFor(error.kind()), error.what());
    } catch (const std::exception& error) {
      check.refusal = ErrorResponse(400, error.what());
    }
    return check;
  }

  // Back on the connection's strand.
  void Upgrade(http::request<http::string_body> request, UpgradeCheck& check) {
    if (check.refusal) {
      Write(*check.refusal, true);
      return;
    }
    if (state_.stopping) {  // Stop() may have closed the WebSockets while this was checked.
      Write(ErrorResponse(503, "the hub is stopping"), true);
      return;
    }
    Finish();
    std::make_shared<WebSocketSession<Stream>>(std::move(stream_), state_, slot_, check.job_id,
                                               peer_, std::move(check.allowed))
        ->Run(std::move(request));
  }

  void WriteError(int status, const std::string& message, bool close) {
    spdlog::info("{}: {} {}", peer_, status, message);
    Write(ErrorResponse(status, message), close);
  }

  void Write(const HttpResponse& message, bool close) {
    auto response = std::make_shared<http::response<http::string_body>>();
    response->version(11);
    response->result(static_cast<http::status>(message.status));
    response->set(http::field::server, "piazza-hub");
    response->set(http::field::content_type, message.content_type);
    for (const auto& [name, value] : message.headers) response->set(name, value);
    response->keep_alive(!close);
    response->body() = message.body;
    response->prepare_payload();
    beast::get_lowest_layer(stream_).expires_after(Seconds(state_.options.read_timeout_s));
    http::async_write(
        stream_, *response,
        [self = this->shared_from_this(), response, close](beast::error_code error, size_t) {
          self->Finish();
          if (error || close) {
            self->Shutdown();
          } else {
            self->DoRead();
          }
        });
  }

  void Finish() {
    if (counted_) state_.EndRequest();
    counted_ = false;
    parser_.reset();  // What it holds of a body is memory the reservation stood for.
    ReleaseBody();
  }

  void ReleaseBody() {
    if (reserved_body_ != 0) state_.ReleaseBody(address_, reserved_body_);
    reserved_body_ = 0;
  }

  void Shutdown() {
    if constexpr (kIsTls<Stream>) {
      beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(5));
      stream_.async_shutdown([self = this->shared_from_this()](beast::error_code) {});
      return;
    }
    beast::error_code ignored;
    beast::get_lowest_layer(stream_).socket().shutdown(tcp::socket::shutdown_send, ignored);
    // Read and drop what the client still sends (e.g. the rest of a body over the limit), so
    // closing does not reset the connection before it has read the answer. Bounded in time.
    beast::get_lowest_layer(stream_).expires_after(
        Seconds(std::min(5.0, state_.options.read_timeout_s)));
    Drain();
  }

  void Drain() {
    stream_.async_read_some(asio::buffer(drain_buffer_),
                            [self = this->shared_from_this()](beast::error_code error, size_t) {
                              if (!error) self->Drain();
                            });
  }

  Stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  ServerState& state_;
  std::string address_;  // The client's IP address, the key of its caps.
  std::string peer_;     // Address and port, for the log.
  std::shared_ptr<ConnectionSlot> slot_;
  size_t reserved_body_ = 0;
  // The user of this request's token, when it was checked on the headers (before the body).
  std::optional<hub::User> authenticated_;
  uint64_t authenticated_at_revocations_ = 0;  // Hub::token_revocations() before that check.
  ApiRouter::RouteTraits traits_;              // Of this request, read on its headers.
  // When a body must have arrived; a request without one never reads past its header.
  std::chrono::steady_clock::time_point body_deadline_ =
      std::chrono::steady_clock::time_point::max();
  bool counted_ = false;
  std::array<char, 16384> drain_buffer_;
};

}  // namespace

size_t RaiseDescriptorLimit() {
  rlimit limit{};
  if (::getrlimit(RLIMIT_NOFILE, &limit) != 0) return 1024;
  constexpr rlim_t kCeiling = 1u << 20;  // An unlimited hard limit is not a soft one.
  const rlim_t wanted = limit.rlim_max == RLIM_INFINITY ? kCeiling : limit.rlim_max;
  if (limit.rlim_cur != RLIM_INFINITY && limit.rlim_cur < wanted) {
    const rlim_t before = limit.rlim_cur;
    limit.rlim_cur = wanted;
    if (::setrlimit(RLIMIT_NOFILE, &limit) == 0) {
      spdlog::info("open descriptor limit raised from {} to {}", before, wanted);
    } else {
      ::getrlimit(RLIMIT_NOFILE, &limit);
    }
  }
  return limit.rlim_cur == RLIM_INFINITY ? kCeiling : static_cast<size_t>(limit.rlim_cur);
}

struct HubServer::Impl {
  Impl(hub::Hub& hub, ServerOptions options)
      : state(hub, std::move(options)), acceptor(asio::make_strand(io)) {}

  void DoAccept() {
    acceptor.async_accept(
        asio::make_strand(io), [this](beast::error_code error, tcp::socket socket) {
          if (error) {
            if (state.stopping || !acceptor.is_open()) return;
            // E.g. out of file descriptors: try again shortly instead of spinning.
            auto timer = std::make_shared<asio::steady_timer>(io, std::chrono::milliseconds(100));
            timer->async_wait([this, timer](beast::error_code) { DoAccept(); });
            return;
          }
          beast::error_code ignored;
          const auto endpoint = socket.remote_endpoint(ignored);
          const std::string address = endpoint.address().to_string();
          const std::string peer = address + ":" + std::to_string(endpoint.port());
          const std::string refusal = state.AdmitConnection(address);
          if (!refusal.empty()) {
            // Over a cap. Plain HTTP gets its 503; over TLS (the handshake alone would cost what
            // the cap saves) or with too many refusals under way, the connection is just closed.
            if (!tls && state.refusing < Refusal::kMaxRefusing) {
              std::make_shared<Refusal>(std::move(socket), state, refusal)->Run();
            }
            DoAccept();
            return;
          }
          spdlog::debug("connection from {}", peer);  // One per poll: not for the Log dock.
          auto slot = std::make_shared<ConnectionSlot>(state, address);
          if (tls) {
            std::make_shared<HttpSession<TlsStream>>(TlsStream(std::move(socket), *tls), state,
                                                     address, peer, std::move(slot))
                ->Run();
          } else {
            std::make_shared<HttpSession<beast::tcp_stream>>(beast::tcp_stream(std::move(socket)),
                                                             state, address, peer, std::move(slot))
                ->Run();
          }
          DoAccept();
        });
  }

  // `state` is declared first so that it outlives the io_context: destroying the
  // io_context destroys pending handlers, which may release the last WebSocket session,
  // whose destructor unsubscribes through `state`.
  ServerState state;
  asio::io_context io;
  tcp::acceptor acceptor;
  std::unique_ptr<asio::ssl::context> tls;  // Set when serving HTTPS.
  std::vector<std::thread> threads;
  uint16_t port = 0;
};

HubServer::HubServer(hub::Hub& hub, ServerOptions options)
    : impl_(std::make_unique<Impl>(hub, std::move(options))) {}

HubServer::~HubServer() { Stop(); }

void HubServer::Start() {
  Impl& impl = *impl_;
  const ServerOptions& options = impl.state.options;
  beast::error_code error;
  const auto address = asio::ip::make_address(options.address, error);
  if (error) throw std::runtime_error("'" + options.address + "' is not an IP address");
  const tcp::endpoint endpoint(address, options.port);
  impl.acceptor.open(endpoint.protocol(), error);
  if (!error) impl.acceptor.set_option(asio::socket_base::reuse_address(true), error);
  if (!error) impl.acceptor.bind(endpoint, error);
  if (!error) impl.acceptor.listen(asio::socket_base::max_listen_connections, error);
  if (error) {
    throw std::runtime_error("cannot listen on " + options.address + ":" +
                             std::to_string(options.port) + ": " + error.message());
  }
  impl.port = impl.acceptor.local_endpoint().port();
  if (!options.tls_certificate_file.empty()) {
    impl.tls = std::make_unique<asio::ssl::context>(asio::ssl::context::tls_server);
    impl.tls->set_options(asio::ssl::context::default_workarounds | asio::ssl::context::no_sslv2 |
                          asio::ssl::context::no_sslv3 | asio::ssl::context::no_tlsv1 |
                          asio::ssl::context::no_tlsv1_1);
    impl.tls->use_certificate_chain_file(options.tls_certificate_file.string(), error);
    if (!error)
      impl.tls->use_private_key_file(options.tls_key_file.string(), asio::ssl::context::pem, error);
    if (error) throw std::runtime_error("cannot load the TLS certificate: " + error.message());
  }
  // Every connection holds a descriptor; the hub also needs some for its database, images,
  // checkpoints and exports.
  constexpr size_t kReserved = 128;
  const size_t descriptors = RaiseDescriptorLimit();
  impl.state.connection_limit = std::max<size_t>(
      8, std::min(options.max_connections,
                  descriptors > 2 * kReserved ? descriptors - kReserved : descriptors / 2));
  impl.state.request_pool =
      std::make_unique<asio::thread_pool>(std::max(1, options.request_threads));
  impl.state.slow_pool = std::make_unique<asio::thread_pool>(std::max(1, options.slow_threads));
  impl.DoAccept();
  for (int i = 0; i < std::max(1, options.threads); ++i) {
    impl.threads.emplace_back([&impl] { impl.io.run(); });
  }
  spdlog::info("hub listening on {} (up to {} connections, {} from one address)", url(),
               impl.state.connection_limit, options.max_connections_per_address);
}

void HubServer::Stop() {
  Impl& impl = *impl_;
  if (impl.threads.empty()) return;
  impl.state.stopping = true;
  asio::post(impl.acceptor.get_executor(), [&impl] {
    beast::error_code ignored;
    impl.acceptor.close(ignored);
  });
  {
    std::unique_lock lock(impl.state.mutex);
    if (!impl.state.drained.wait_for(lock, Seconds(impl.state.options.drain_timeout_s),
                                     [&] { return impl.state.in_flight == 0; })) {
      spdlog::warn("stopping with {} requests still in flight", impl.state.in_flight);
    }
    for (const auto& [session, close] : impl.state.closers) close();
  }
  // Requests not started by now are dropped; the ones running finish.
  for (auto* pool : {impl.state.request_pool.get(), impl.state.slow_pool.get()}) {
    pool->stop();
    pool->join();
  }
  // Let the close frames go out (until every WebSocket session has ended, at most 1 s), then
  // end every remaining connection.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(1);
  while (std::chrono::steady_clock::now() < deadline) {
    {
      std::lock_guard lock(impl.state.mutex);
      if (std::all_of(impl.state.closers.begin(), impl.state.closers.end(),
                      [](const auto& closer) { return closer.first.expired(); })) {
        break;
      }
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  impl.io.stop();
  for (std::thread& thread : impl.threads) thread.join();
  impl.threads.clear();
  // Work the pools never ran holds sessions: release it while the state they use is whole.
  impl.state.request_pool.reset();
  impl.state.slow_pool.reset();
  spdlog::info("hub stopped listening");
}

uint16_t HubServer::port() const { return impl_->port; }

size_t HubServer::connection_limit() const {
  std::lock_guard lock(impl_->state.limits_mutex);
  return impl_->state.connection_limit;
}

std::string HubServer::url() const {
  std::string host = impl_->state.options.address;
  if (host == "0.0.0.0") host = "127.0.0.1";
  return std::string(impl_->tls ? "https://" : "http://") + host + ":" + std::to_string(port());
}

}  // namespace piazza::net
