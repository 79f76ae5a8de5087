#pragma once
// The phone protocol, /api/v1 (docs/protocol.md, docs/openapi.yaml): maps HTTP requests onto
// hub::Hub calls and their results onto JSON. Knows the wire format, not the algorithms.
// Handle() never throws: every failure becomes a status and {"error": "..."}.

#include <nlohmann/json.hpp>

#include <string>

#include "core/hub/hub.h"
#include "net/http_message.h"
#include "net/model_wire.h"
#include "net/request_parsing.h"
#include "net/web_pages.h"

namespace piazza::net {

// The HTTP status for a hub error kind.
int StatusFor(hub::ErrorKind kind);

class ApiRouter {
 public:
  // `web_root`: the built web pages (see WebPages); empty serves the API only.
  explicit ApiRouter(hub::Hub& hub, std::filesystem::path web_root = {})
      : hub_(hub), pages_(std::move(web_root)) {}
  HttpResponse Handle(const HttpRequest& request);
  // Requests that take long on purpose or by nature: log-in and registration (Argon2id),
  // exports, invitations (mail). The server gives them their own workers.
  static bool IsSlow(const HttpRequest& request);
  // Whether Route() asks for a token before anything else on this request: every /api/v1
  // resource but health, log-in, registration, join and the capture settings (and methods
  // that are refused outright). The server checks the token of such a request on its headers
  // alone, before reading the body; the others may only carry small bodies.
  static bool NeedsToken(const std::string& method, const Target& target);
  // The user behind the request's token (Authorization: Bearer; `?token=` only when
  // `websocket`: a browser cannot set headers on a WebSocket); throws HubError(kUnauthorized).
  hub::User Authenticate(const HttpRequest& request, const Target& target, bool websocket = false);
  hub::Hub& hub() { return hub_; }

 private:
  HttpResponse Route(const HttpRequest& request);
  HttpResponse JobRoute(const HttpRequest& request, const Target& target,
                        const std::vector<std::string>& segments);
  hub::Hub& hub_;
  WebPages pages_;
  WireModelCache wire_cache_;  // Recent model versions as sent, for deltas.
};

}  // namespace piazza::net
