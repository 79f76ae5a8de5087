#include "net/client.h"

#include <boost/asio.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/beast.hpp>
#include <boost/beast/ssl.hpp>

#include <atomic>
#include <chrono>
#include <thread>

#include "net/tls.h"

namespace piazza::net {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(s));
}

}  // namespace

nlohmann::json ClientResponse::Json() const {
  nlohmann::json json = nlohmann::json::parse(body, nullptr, false);
  return json.is_discarded() ? nlohmann::json() : json;
}

std::string ClientResponse::ErrorMessage() const {
  const nlohmann::json json = Json();
  if (json.is_object() && json.contains("error") && json["error"].is_string()) {
    return json["error"].get<std::string>();
  }
  return body.substr(0, 200);
}

HubClient::HubClient(const std::string& url, double timeout_s) : timeout_s_(timeout_s) {
  tls_ = url.rfind("https://", 0) == 0;
  if (!tls_ && url.rfind("http://", 0) != 0) {
    throw ParseError("hub URL must start with http:// or https://: " + url);
  }
  std::string rest = url.substr(tls_ ? 8 : 7);
  if (const size_t slash = rest.find('/'); slash != std::string::npos) rest.resize(slash);
  const size_t colon = rest.rfind(':');
  host_ = colon == std::string::npos ? rest : rest.substr(0, colon);
  port_ = colon == std::string::npos ? "80" : rest.substr(colon + 1);
  if (tls_ && colon == std::string::npos) port_ = "443";
  if (host_.empty() || port_.empty()) throw ParseError("no host or port in hub URL " + url);
}

void HubClient::PinFingerprint(const std::string& fingerprint) {
  fingerprint_ = NormaliseFingerprint(fingerprint);
}

namespace {

// Throws when a fingerprint is pinned and the peer's certificate does not have it.
void CheckPinnedFingerprint(SSL* ssl, const std::string& expected, const std::string& peer) {
  if (expected.empty()) return;
  X509* certificate = SSL_get1_peer_certificate(ssl);
  std::string seen;
  if (certificate) {
    unsigned char* der = nullptr;
    const int size = i2d_X509(certificate, &der);
    if (size > 0) seen = DerFingerprint(der, static_cast<size_t>(size));
    OPENSSL_free(der);
    X509_free(certificate);
  }
  if (seen != expected) {
    throw std::runtime_error("hub " + peer + ": certificate fingerprint " + seen +
                             " is not the pinned " + expected);
  }
}

// Writes the request and reads the answer on a connected stream (TCP or TLS).
template <class Stream>
ClientResponse Exchange(Stream& stream, http::request<http::string_body>& request) {
  beast::error_code write_error;
  http::write(stream, request, write_error);
  // A hub that refuses a request early (413) answers before the body is sent: read the
  // answer even when writing the rest failed.
  if (write_error && write_error != asio::error::broken_pipe &&
      write_error != asio::error::connection_reset) {
    throw boost::system::system_error(write_error);
  }
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(1u << 30);
  http::read(stream, buffer, parser);
  auto response = parser.release();
  ClientResponse result;
  result.status = static_cast<int>(response.result_int());
  result.content_type = std::string(response[http::field::content_type]);
  result.body = std::move(response.body());
  return result;
}

}  // namespace

ClientResponse HubClient::Get(const std::string& target) { return Request("GET", target, "", ""); }

ClientResponse HubClient::PostJson(const std::string& target, const nlohmann::json& body) {
  return Request("POST", target, "application/json", body.dump());
}

ClientResponse HubClient::Post(const std::string& target, const std::string& content_type,
                               std::string body) {
  return Request("POST", target, content_type, std::move(body));
}

ClientResponse HubClient::Request(const std::string& method, const std::string& target,
                                  const std::string& content_type, std::string body) {
  http::request<http::string_body> request(http::string_to_verb(method), target, 11);
  request.set(http::field::host, host_ + ":" + port_);
  request.set(http::field::user_agent, "piazza-client");
  if (!token_.empty()) request.set(http::field::authorization, "Bearer " + token_);
  if (!content_type.empty()) request.set(http::field::content_type, content_type);
  request.body() = std::move(body);
  request.keep_alive(false);
  request.prepare_payload();
  try {
    asio::io_context io;
    tcp::resolver resolver(io);
    if (!tls_) {
      beast::tcp_stream stream(io);
      stream.expires_after(Seconds(timeout_s_));
      stream.connect(resolver.resolve(host_, port_));
      ClientResponse result = Exchange(stream, request);
      beast::error_code ignored;
      stream.socket().shutdown(tcp::socket::shutdown_both, ignored);
      return result;
    }
    // The hub's certificate is self-signed: it is trusted by its pinned fingerprint, or,
    // without one, not checked at all (the caller was told so).
    asio::ssl::context context(asio::ssl::context::tls_client);
    context.set_verify_mode(asio::ssl::verify_none);
    beast::ssl_stream<beast::tcp_stream> stream(io, context);
    SSL_set_tlsext_host_name(stream.native_handle(), host_.c_str());
    beast::get_lowest_layer(stream).expires_after(Seconds(timeout_s_));
    beast::get_lowest_layer(stream).connect(resolver.resolve(host_, port_));
    stream.handshake(asio::ssl::stream_base::client);
    CheckPinnedFingerprint(stream.native_handle(), fingerprint_, host_ + ":" + port_);
    ClientResponse result = Exchange(stream, request);
    beast::error_code ignored;
    beast::get_lowest_layer(stream).socket().shutdown(tcp::socket::shutdown_both, ignored);
    return result;
  } catch (const boost::system::system_error& error) {
    throw ConnectionError("hub " + host_ + ":" + port_ + ": " + error.code().message());
  }
}

// The event stream's state, over TCP or TLS (StreamImpl below).
struct EventStream::Impl {
  virtual ~Impl() = default;
  virtual void Connect(const HubClient& client, const std::string& target) = 0;
  virtual void DoRead() = 0;
  virtual void PostClose() = 0;
  asio::io_context io;
  beast::flat_buffer buffer;
  Handler handler;
  std::thread thread;
  std::atomic<bool> open{false};

  void Deliver() {
    const std::string message = beast::buffers_to_string(buffer.data());
    buffer.consume(buffer.size());
    try {
      handler(message);
    } catch (const std::exception&) {  // A bad message must not end the client.
    }
  }
};

namespace {

template <bool kTls>
struct StreamImpl final : EventStream::Impl {
  using Next = std::conditional_t<kTls, beast::ssl_stream<beast::tcp_stream>, beast::tcp_stream>;
  asio::ssl::context context{asio::ssl::context::tls_client};  // Used over TLS only.
  websocket::stream<Next> ws = MakeStream();

  websocket::stream<Next> MakeStream() {
    if constexpr (kTls) {
      context.set_verify_mode(asio::ssl::verify_none);  // Self-signed: pinned below instead.
      return websocket::stream<Next>(io, context);
    } else {
      return websocket::stream<Next>(io);
    }
  }

  void Connect(const HubClient& client, const std::string& target) override {
    tcp::resolver resolver(io);
    auto& lowest = beast::get_lowest_layer(ws);
    lowest.expires_after(std::chrono::seconds(10));
    lowest.connect(resolver.resolve(client.host(), client.port()));
    if constexpr (kTls) {
      SSL_set_tlsext_host_name(ws.next_layer().native_handle(), client.host().c_str());
      ws.next_layer().handshake(asio::ssl::stream_base::client);
      CheckPinnedFingerprint(ws.next_layer().native_handle(), client.fingerprint(),
                             client.host() + ":" + client.port());
    }
    lowest.expires_never();
    ws.set_option(websocket::stream_base::timeout::suggested(beast::role_type::client));
    const std::string token = client.token();
    ws.set_option(websocket::stream_base::decorator([token](websocket::request_type& req) {
      if (!token.empty()) req.set(http::field::authorization, "Bearer " + token);
    }));
    ws.handshake(client.host() + ":" + client.port(), target);
  }

  void DoRead() override {
    ws.async_read(buffer, [this](beast::error_code error, size_t) {
      if (error) {
        open = false;
        return;
      }
      Deliver();
      DoRead();
    });
  }

  void PostClose() override {
    asio::post(io, [this] {
      if (ws.is_open()) ws.async_close(websocket::close_code::normal, [](beast::error_code) {});
    });
  }
};

}  // namespace

EventStream::EventStream(const HubClient& client, const std::string& target, Handler on_message) {
  if (client.tls()) {
    impl_ = std::make_unique<StreamImpl<true>>();
  } else {
    impl_ = std::make_unique<StreamImpl<false>>();
  }
  impl_->handler = std::move(on_message);
  try {
    impl_->Connect(client, target);
  } catch (const boost::system::system_error& error) {
    throw ConnectionError("event stream " + target + ": " + error.code().message());
  }
  impl_->open = true;
  impl_->DoRead();
  impl_->thread = std::thread([impl = impl_.get()] { impl->io.run(); });
}

EventStream::~EventStream() { Close(); }

void EventStream::Close() {
  if (!impl_->thread.joinable()) return;
  impl_->PostClose();
  // The close handshake ends the read loop; bound the wait in case the hub is gone.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(2);
  while (impl_->open && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  impl_->io.stop();
  impl_->thread.join();
  impl_->open = false;
}

bool EventStream::open() const { return impl_->open; }

}  // namespace piazza::net
