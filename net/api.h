#pragma once
// The phone protocol, /api/v1 (docs/protocol.md, docs/openapi.yaml): maps HTTP requests onto
// hub::Hub calls and their results onto JSON. Knows the wire format, not the algorithms.
// Handle() never throws: every failure becomes a status and {"error": "..."}.

#include <nlohmann/json.hpp>

#include <optional>
#include <string>
#include <vector>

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
  // `user`: the request's user when the server has checked its token already (on the
  // headers, before the body); without it the router authenticates the request where its
  // route asks for a token. Either way, once.
  HttpResponse Handle(const HttpRequest& request, const std::optional<hub::User>& user = {});
  // What the route table says of a request before its body is read, in one lookup (the
  // server keeps it for the request):
  // - needs_token: every /api/v1 route but health, log-in, registration, join and the
  //   capture settings, and a request under /api/v1 that matches no route (answered 404 or
  //   405 once its token is checked); false for methods refused outright (405 first) and for
  //   the web pages. The server checks such a request's token on its headers alone, before
  //   reading the body; the others may only carry small bodies.
  // - slow: requests that take long on purpose or by nature (log-in and registration with
  //   Argon2id, exports, invitations by mail, whole clouds): the server gives them their own
  //   workers.
  struct RouteTraits {
    bool needs_token = false, slow = false;
  };
  static RouteTraits Traits(const std::string& method, const Target& target);
  // The user behind the request's token (Authorization: Bearer; `?token=` only when
  // `websocket`: a browser cannot set headers on a WebSocket); throws HubError(kUnauthorized).
  hub::User Authenticate(const HttpRequest& request, const Target& target, bool websocket = false);
  hub::Hub& hub() { return hub_; }

  // The route table as docs/openapi.yaml lists it ("/api/v1/jobs/{job}/frames"), for tests
  // and docs. The WebSocket (/api/v1/jobs/{job}/events) is the server's, not in it.
  struct RouteInfo {
    std::string method, path;
    bool needs_token = false, slow = false;
  };
  static std::vector<RouteInfo> Routes();

  struct Context;  // One request on its way through a route (api.cc).

 private:
  HttpResponse Route(const HttpRequest& request, const std::optional<hub::User>& user);

  // The handlers, one per route of the table in api.cc.
  HttpResponse Health(Context& c);
  HttpResponse RegisterUser(Context& c);
  HttpResponse Login(Context& c);
  HttpResponse CaptureSettings(Context& c);
  HttpResponse Join(Context& c);
  HttpResponse Me(Context& c);
  HttpResponse Logout(Context& c);
  HttpResponse RegisterDevice(Context& c);
  HttpResponse AcceptInvitation(Context& c);
  HttpResponse ListJobs(Context& c);
  HttpResponse CreateJob(Context& c);
  HttpResponse JobDetail(Context& c);
  HttpResponse StartSession(Context& c);
  HttpResponse EndSession(Context& c);
  HttpResponse UploadFrame(Context& c);
  HttpResponse ListFrames(Context& c);
  HttpResponse Model(Context& c);
  HttpResponse ListVersions(Context& c);
  HttpResponse Version(Context& c);
  HttpResponse VersionPly(Context& c);
  HttpResponse Cameras(Context& c);
  HttpResponse Export(Context& c);
  HttpResponse StartDense(Context& c);
  HttpResponse CancelDense(Context& c);
  HttpResponse DenseStatus(Context& c);
  HttpResponse DenseCloud(Context& c);
  HttpResponse UploadSurvey(Context& c);
  HttpResponse SurveyInfo(Context& c);
  HttpResponse StartInspection(Context& c);
  HttpResponse CancelInspection(Context& c);
  HttpResponse InspectionStatus(Context& c);
  HttpResponse DeviationPly(Context& c);
  HttpResponse DeviationMap(Context& c);
  HttpResponse CreateLink(Context& c);
  HttpResponse ListLinks(Context& c);
  HttpResponse RevokeLink(Context& c);
  HttpResponse Invite(Context& c);
  HttpResponse ListInvitations(Context& c);
  HttpResponse RevokeInvitation(Context& c);
  HttpResponse ListContributors(Context& c);
  HttpResponse RemoveContributor(Context& c);

  friend struct RouteTable;
  hub::Hub& hub_;
  WebPages pages_;
  WireModelCache wire_cache_;  // Recent model versions as sent, for deltas.
};

}  // namespace piazza::net
