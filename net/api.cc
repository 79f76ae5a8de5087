#include "net/api.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string_view>
#include <vector>

#include "core/capture/frame_selector.h"
#include "core/hub/sqlite.h"
#include "core/scene/ply_io.h"
#include "core/util/file.h"
#include "core/util/logging.h"

namespace piazza::net {
namespace {

using nlohmann::json;

HttpResponse Json(int status, const json& body) {
  HttpResponse response;
  response.status = status;
  // Messages may quote what the client sent, which need not be UTF-8.
  response.body = body.dump(-1, ' ', false, json::error_handler_t::replace);
  return response;
}

HttpResponse Error(int status, const std::string& message) {
  return Json(status, {{"error", message}});
}

hub::row_t IdSegment(const std::string& segment, const char* what) {
  if (segment.empty() || segment.size() > 18 ||
      segment.find_first_not_of("0123456789") != std::string::npos) {
    throw ParseError(std::string("'") + segment + "' is not a " + what + " id");
  }
  return std::stoll(segment);
}

// A job name made safe for a Content-Disposition file name (no quotes, controls or
// separators that could end the header).
std::string DownloadName(const std::string& name) {
  std::string safe;
  for (const char c : name) {
    const auto u = static_cast<unsigned char>(c);
    safe.push_back(u < 0x20 || u == 0x7f || c == '"' || c == '\\' || c == '/' ? '_' : c);
  }
  return safe;
}

json JobToJson(const hub::Job& job, const hub::User& user) {
  return {{"id", job.id},
          {"name", job.name},
          {"owner", job.owner_id},
          {"role", job.owner_id == user.id ? "owner" : "contributor"},
          {"created", job.created}};
}

json JoinLinkToJson(const hub::JoinLinkRecord& link) {
  json answer = {
      {"id", link.id},           {"job", link.job_id},      {"kind", hub::JoinKindName(link.kind)},
      {"created", link.created}, {"expires", link.expires}, {"revoked", link.revoked.has_value()}};
  return answer;
}

json FrameToJson(const hub::FrameRecord& frame) {
  return {{"id", frame.id},
          {"frame_id", frame.client_id},
          {"device", frame.device_id},
          {"session", frame.session_id},
          {"capture_time", frame.capture_time},
          {"state", hub::FrameStateName(frame.state)},
          {"reason", frame.reason},
          {"sha256", frame.sha256}};
}

// The Authorization header's token; `?token=` only where a browser cannot set a header (the
// WebSocket upgrade): anywhere else a token in the URL ends up in logs and histories.
std::string BearerToken(const HttpRequest& request, const Target& target, bool websocket) {
  const std::string header = request.Header("authorization");
  if (header.rfind("Bearer ", 0) == 0) return header.substr(7);
  if (!websocket) return {};
  const auto query = target.query.find("token");
  return query == target.query.end() ? std::string() : query->second;
}

}  // namespace

int StatusFor(hub::ErrorKind kind) {
  switch (kind) {
    case hub::ErrorKind::kBadRequest:
      return 400;
    case hub::ErrorKind::kUnauthorized:
      return 401;
    case hub::ErrorKind::kForbidden:
      return 403;
    case hub::ErrorKind::kNotFound:
      return 404;
    case hub::ErrorKind::kConflict:
      return 409;
    case hub::ErrorKind::kTooLarge:
      return 413;
    case hub::ErrorKind::kUnprocessable:
      return 422;
    case hub::ErrorKind::kTooManyRequests:
      return 429;
  }
  return 500;
}

namespace {

// A 500 for what the hub did not expect, naming none of the hub's files (messages of files,
// SQLite and checks carry paths; the whole message is in the hub's log); 507 for a full disk.
HttpResponse InternalError(const std::exception& error) {
  int error_number = 0;
  if (const auto* io = dynamic_cast<const IoError*>(&error)) error_number = io->error_number();
  if (const auto* fs = dynamic_cast<const std::filesystem::filesystem_error*>(&error)) {
    error_number = fs->code().value();
  }
  const auto* store = dynamic_cast<const hub::StoreError*>(&error);
  if (error_number == ENOSPC || error_number == EDQUOT || error_number == EFBIG ||
      (store != nullptr && store->disk_full())) {
    return Error(507,
                 "the hub has no room to store this (its disk is full or a storage limit "
                 "is reached): nothing was stored; retry once space is freed");
  }
  if (error_number != 0) {
    return Error(500, std::string("internal error: the hub could not read or write a file (") +
                          std::strerror(error_number) + "); the details are in its log");
  }
  if (store != nullptr) {
    return Error(500, "internal error: the hub's database failed; the details are in its log");
  }
  return Error(500, "internal error; the details are in the hub's log");
}

}  // namespace

hub::User ApiRouter::Authenticate(const HttpRequest& request, const Target& target,
                                  bool websocket) {
  return hub_.Authenticate(BearerToken(request, target, websocket));
}

// One request on its way through its route: the path's variable parts, the user (routes
// that take a token) and the job (routes under /jobs/{job}).
struct ApiRouter::Context {
  const HttpRequest& request;
  const Target& target;
  std::vector<std::string> params;  // The segments at the pattern's "{...}", in order.
  std::optional<hub::User> user;
  hub::row_t job_id = 0;

  const hub::User& User() const { return *user; }
  const std::string& method() const { return request.method; }
  // The query parameter, or `fallback` when absent.
  std::string Query(const std::string& name, const std::string& fallback = "") const {
    const auto it = target.query.find(name);
    return it == target.query.end() ? fallback : it->second;
  }
  bool HasQuery(const std::string& name) const { return target.query.count(name) > 0; }
};

namespace {

enum class Access { kPublic, kToken };
enum class Pool { kRequest, kSlow };  // The server's pools: slow is Argon2id, files, mail.

struct RouteEntry {
  const char* method;
  // The path after /api/v1, as docs/openapi.yaml writes it: literal segments and "{name}"
  // (any one segment, handed to the handler; "{job}" second is the job the route works on).
  std::vector<std::string_view> pattern;
  Access access;
  Pool pool;
  HttpResponse (ApiRouter::*handler)(ApiRouter::Context&);
};

bool IsServedMethod(const std::string& method) {
  return method == "GET" || method == "POST" || method == "DELETE";
}

}  // namespace

// The API, one line a route: method, path, whether it takes a token, the pool it runs on and
// its handler. Routing, the token check before the body, the choice of pool and the 405's
// Allow header all read this table.
struct RouteTable {
  static const std::vector<RouteEntry>& Get() {
    using R = ApiRouter;
    constexpr Access kPub = Access::kPublic, kTok = Access::kToken;
    constexpr Pool kFast = Pool::kRequest, kSlow = Pool::kSlow;
    static const std::vector<RouteEntry> routes = {
        {"GET", {"health"}, kPub, kFast, &R::Health},
        {"POST", {"users"}, kPub, kSlow, &R::RegisterUser},
        {"POST", {"login"}, kPub, kSlow, &R::Login},
        {"GET", {"capture", "settings"}, kPub, kFast, &R::CaptureSettings},
        {"POST", {"join"}, kPub, kFast, &R::Join},
        {"GET", {"me"}, kTok, kFast, &R::Me},
        {"POST", {"logout"}, kTok, kFast, &R::Logout},
        {"POST", {"devices"}, kTok, kFast, &R::RegisterDevice},
        {"POST", {"invitations", "{code}", "accept"}, kTok, kFast, &R::AcceptInvitation},
        {"GET", {"jobs"}, kTok, kFast, &R::ListJobs},
        {"POST", {"jobs"}, kTok, kFast, &R::CreateJob},
        {"GET", {"jobs", "{job}"}, kTok, kFast, &R::JobDetail},
        {"POST", {"jobs", "{job}", "sessions"}, kTok, kFast, &R::StartSession},
        {"POST", {"jobs", "{job}", "sessions", "{session}", "end"}, kTok, kFast, &R::EndSession},
        {"POST", {"jobs", "{job}", "frames"}, kTok, kFast, &R::UploadFrame},
        {"GET", {"jobs", "{job}", "frames"}, kTok, kFast, &R::ListFrames},
        {"GET", {"jobs", "{job}", "model"}, kTok, kFast, &R::Model},
        {"GET", {"jobs", "{job}", "versions"}, kTok, kFast, &R::ListVersions},
        {"GET", {"jobs", "{job}", "versions", "{version}"}, kTok, kFast, &R::Version},
        {"GET", {"jobs", "{job}", "versions", "{version}", "ply"}, kTok, kFast, &R::VersionPly},
        {"GET", {"jobs", "{job}", "cameras"}, kTok, kFast, &R::Cameras},
        {"GET", {"jobs", "{job}", "export"}, kTok, kSlow, &R::Export},
        // Starting waits for the job thread to copy the model.
        {"POST", {"jobs", "{job}", "dense"}, kTok, kSlow, &R::StartDense},
        {"DELETE", {"jobs", "{job}", "dense"}, kTok, kFast, &R::CancelDense},
        {"GET", {"jobs", "{job}", "dense"}, kTok, kSlow, &R::DenseCloud},
        {"GET", {"jobs", "{job}", "dense", "status"}, kTok, kFast, &R::DenseStatus},
        {"POST", {"jobs", "{job}", "survey"}, kTok, kSlow, &R::UploadSurvey},
        {"GET", {"jobs", "{job}", "survey"}, kTok, kFast, &R::SurveyInfo},
        {"POST", {"jobs", "{job}", "inspection"}, kTok, kSlow, &R::StartInspection},
        {"DELETE", {"jobs", "{job}", "inspection"}, kTok, kFast, &R::CancelInspection},
        {"GET", {"jobs", "{job}", "inspection"}, kTok, kSlow, &R::DeviationPly},
        {"GET", {"jobs", "{job}", "inspection", "status"}, kTok, kFast, &R::InspectionStatus},
        {"GET", {"jobs", "{job}", "inspection", "map"}, kTok, kSlow, &R::DeviationMap},
        {"POST", {"jobs", "{job}", "links"}, kTok, kFast, &R::CreateLink},
        {"GET", {"jobs", "{job}", "links"}, kTok, kFast, &R::ListLinks},
        {"DELETE", {"jobs", "{job}", "links", "{link}"}, kTok, kFast, &R::RevokeLink},
        {"POST", {"jobs", "{job}", "invitations"}, kTok, kSlow, &R::Invite},  // Mail.
        {"GET", {"jobs", "{job}", "invitations"}, kTok, kFast, &R::ListInvitations},
        {"DELETE",
         {"jobs", "{job}", "invitations", "{invitation}"},
         kTok,
         kFast,
         &R::RevokeInvitation},
        {"GET", {"jobs", "{job}", "contributors"}, kTok, kFast, &R::ListContributors},
        {"DELETE", {"jobs", "{job}", "contributors", "{user}"}, kTok, kFast, &R::RemoveContributor},
    };
    return routes;
  }
};

namespace {

struct RouteMatch {
  const RouteEntry* route = nullptr;  // Null: no route has this method and path.
  std::vector<std::string> params;
  std::string allowed;  // The methods of the routes with this path ("GET, POST"), if any.
};

// `segments`: the whole path, api/v1 included (checked by the caller).
RouteMatch FindRoute(const std::string& method, const std::vector<std::string>& segments) {
  RouteMatch match;
  std::vector<std::string> allowed;
  for (const RouteEntry& route : RouteTable::Get()) {
    if (route.pattern.size() + 2 != segments.size()) continue;
    std::vector<std::string> params;
    bool fits = true;
    for (size_t i = 0; i < route.pattern.size() && fits; ++i) {
      const std::string& segment = segments[i + 2];
      if (route.pattern[i].front() == '{') {
        params.push_back(segment);
      } else {
        fits = route.pattern[i] == segment;
      }
    }
    if (!fits) continue;
    if (method != route.method) {
      if (std::find(allowed.begin(), allowed.end(), route.method) == allowed.end()) {
        allowed.push_back(route.method);
      }
      continue;
    }
    match.route = &route;
    match.params = std::move(params);
    return match;
  }
  for (const char* other : {"GET", "POST", "DELETE"}) {  // In the order a 405 lists them.
    if (std::find(allowed.begin(), allowed.end(), other) == allowed.end()) continue;
    match.allowed += std::string(match.allowed.empty() ? "" : ", ") + other;
  }
  return match;
}

bool IsApiPath(const std::vector<std::string>& segments) {
  return segments.size() >= 3 && segments[0] == "api" && segments[1] == "v1";
}

}  // namespace

std::vector<ApiRouter::RouteInfo> ApiRouter::Routes() {
  std::vector<RouteInfo> routes;
  for (const RouteEntry& route : RouteTable::Get()) {
    std::string path = "/api/v1";
    for (const std::string_view part : route.pattern) path += "/" + std::string(part);
    routes.push_back(
        {route.method, path, route.access == Access::kToken, route.pool == Pool::kSlow});
  }
  return routes;
}

ApiRouter::RouteTraits ApiRouter::Traits(const std::string& method, const Target& target) {
  if (!IsServedMethod(method)) return {};  // 405 first.
  const std::vector<std::string> segments = target.Segments();
  if (!IsApiPath(segments)) return {};
  const RouteMatch match = FindRoute(method, segments);
  if (match.route == nullptr) return {.needs_token = true, .slow = false};
  return {.needs_token = match.route->access == Access::kToken,
          .slow = match.route->pool == Pool::kSlow};
}

HttpResponse ApiRouter::Handle(const HttpRequest& request, const std::optional<hub::User>& user) {
  try {
    return Route(request, user);
  } catch (const hub::HubError& error) {
    return Error(StatusFor(error.kind()), error.what());
  } catch (const ParseError& error) {
    return Error(400, error.what());
  } catch (const json::exception& error) {
    return Error(400, std::string("malformed JSON field: ") + error.what());
  } catch (const std::exception& error) {
    // The full message goes to the log only: it may name the hub's files.
    spdlog::error("{} {}: {}", request.method, LoggablePath(request.target), error.what());
    return InternalError(error);
  }
}

HttpResponse ApiRouter::Route(const HttpRequest& request, const std::optional<hub::User>& user) {
  const Target target = ParseTarget(request.target);
  const std::vector<std::string> segments = target.Segments();
  const std::string& method = request.method;
  if (!IsServedMethod(method)) {  // Before any token check.
    HttpResponse refusal =
        Error(405, "method " + method + " is not served; use GET, POST or DELETE");
    refusal.headers.emplace_back("Allow", "GET, POST, DELETE");
    return refusal;
  }
  if (method == "GET" && (segments.empty() || segments[0] != "api")) {
    if (auto page = pages_.Serve(target)) return *page;
  }
  if (!IsApiPath(segments)) {
    return Error(404, "no such resource: " + target.path + " (the API is under /api/v1)");
  }
  RouteMatch match = FindRoute(method, segments);
  Context context{request, target, std::move(match.params), std::nullopt, 0};
  if (match.route == nullptr || match.route->access == Access::kToken) {
    context.user = user ? *user : Authenticate(request, target);
  }
  if (match.route == nullptr) {
    if (match.allowed.empty()) return Error(404, "no such resource: " + target.path);
    HttpResponse refusal = Error(405, "use " + match.allowed + " on " + target.path);
    refusal.headers.emplace_back("Allow", match.allowed);
    return refusal;
  }
  if (match.route->pattern.size() >= 2 && match.route->pattern[1] == "{job}") {
    context.job_id = IdSegment(context.params.front(), "job");
  }
  return (this->*match.route->handler)(context);
}

// --- accounts, devices, joining -----------------------------------------------------------

HttpResponse ApiRouter::Health(Context&) { return Json(200, {{"ok", true}, {"api", "v1"}}); }

HttpResponse ApiRouter::RegisterUser(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const hub::User user = hub_.RegisterUser(StringField(body, "name"), StringField(body, "password"),
                                           OptionalString(body, "email"));
  return Json(201, {{"id", user.id}, {"name", user.name}});
}

HttpResponse ApiRouter::Login(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const std::string token = hub_.Login(StringField(body, "name"), StringField(body, "password"));
  const hub::User user = hub_.Authenticate(token);
  return Json(200, {{"token", token}, {"user", {{"id", user.id}, {"name", user.name}}}});
}

HttpResponse ApiRouter::CaptureSettings(Context&) {
  // The capture page selects frames by the CLI phone's rules with these thresholds: one set
  // of defaults (FrameSelectorOptions) for both.
  const FrameSelectorOptions selector;
  return Json(200, {{"selector",
                     {{"analysis_width", selector.analysis_width},
                      {"min_sharpness_ratio", selector.min_sharpness_ratio},
                      {"min_sharpness", selector.min_sharpness},
                      {"sharpness_window", selector.sharpness_window},
                      {"max_overlap", selector.max_overlap},
                      {"min_interval_s", selector.min_interval_s},
                      {"max_interval_s", selector.max_interval_s},
                      {"num_orb_features", selector.num_orb_features},
                      {"max_hamming_distance", selector.max_hamming_distance}}},
                    {"analysis_fps", 8},
                    {"max_image_size", 1920},
                    {"max_rotation_deg_s", 90},
                    {"preview_points", 20000}});
}

HttpResponse ApiRouter::Join(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const hub::JoinResult joined = hub_.Join(StringField(body, "code"));
  const hub::User user = hub_.Authenticate(joined.token);
  return Json(200, {{"token", joined.token},
                    {"kind", hub::JoinKindName(joined.kind)},
                    {"expires", joined.expires},
                    {"job", JobToJson(joined.job, user)},
                    {"user", {{"id", user.id}, {"name", user.name}}}});
}

HttpResponse ApiRouter::Me(Context& c) {
  const hub::User& user = c.User();
  json me = {{"id", user.id}, {"name", user.name}};
  if (user.scope_job != 0) {
    me["job"] = user.scope_job;
    me["kind"] = user.view_only ? "view" : "capture";
  }
  return Json(200, me);
}

HttpResponse ApiRouter::Logout(Context& c) {
  hub_.Logout(BearerToken(c.request, c.target, false));
  return Json(200, {{"ok", true}});
}

HttpResponse ApiRouter::RegisterDevice(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const hub::DeviceRecord device =
      hub_.RegisterDevice(c.User(), OptionalString(body, "manufacturer"),
                          OptionalString(body, "model"), OptionalString(body, "os"));
  return Json(201, {{"id", device.id}, {"stable_key", device.stable_key}});
}

HttpResponse ApiRouter::AcceptInvitation(Context& c) {
  const hub::Job job = hub_.AcceptInvitation(c.User(), c.params[0]);
  return Json(200, JobToJson(job, c.User()));
}

// --- jobs, sessions, frames, models ------------------------------------------------------

HttpResponse ApiRouter::ListJobs(Context& c) {
  json jobs = json::array();
  for (const hub::Job& job : hub_.ListJobs(c.User())) {
    if (c.HasQuery("name") && c.Query("name") != job.name) continue;
    jobs.push_back(JobToJson(job, c.User()));
  }
  return Json(200, {{"jobs", jobs}});
}

HttpResponse ApiRouter::CreateJob(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  return Json(201, JobToJson(hub_.CreateJob(c.User(), StringField(body, "name")), c.User()));
}

HttpResponse ApiRouter::JobDetail(Context& c) {
  const hub::JobSummary summary = hub_.Summary(c.User(), c.job_id);
  json result = JobToJson(summary.job, c.User());
  result["frames"] = {{"total", summary.frames.total},
                      {"registered", summary.frames.registered},
                      {"failed", summary.frames.failed}};
  result["queue"] = summary.status.queued;
  result["idle"] = summary.status.idle;
  result["version"] = summary.status.version;
  return Json(200, result);
}

HttpResponse ApiRouter::StartSession(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const hub::SessionRecord session =
      hub_.StartSession(c.User(), c.job_id, IntegerField(body, "device"));
  return Json(201, {{"id", session.id}, {"device", session.device_id}});
}

HttpResponse ApiRouter::EndSession(Context& c) {
  hub_.EndSession(c.User(), c.job_id, IdSegment(c.params[1], "session"));
  return Json(200, {{"ok", true}});
}

HttpResponse ApiRouter::UploadFrame(Context& c) {
  const hub::FrameUpload upload =
      ParseFrameUpload(ParseMultipart(c.request.Header("content-type"), c.request.body));
  const hub::UploadResult result = hub_.UploadFrame(c.User(), c.job_id, upload);
  json body = FrameToJson(result.frame);
  body["duplicate"] = result.duplicate;
  return Json(result.duplicate ? 200 : 201, body);
}

HttpResponse ApiRouter::ListFrames(Context& c) {
  json frames = json::array();
  for (const hub::FrameRecord& frame : hub_.Frames(c.User(), c.job_id)) {
    frames.push_back(FrameToJson(frame));
  }
  return Json(200, {{"frames", frames}});
}

namespace {

size_t MaxPoints(const ApiRouter::Context& c) {
  return c.HasQuery("max_points") ? IdSegment(c.Query("max_points"), "point count") : 0;
}

}  // namespace

HttpResponse ApiRouter::Model(Context& c) {
  const auto snapshot = hub_.Snapshot(c.User(), c.job_id);
  const bool has_since = c.HasQuery("since");
  const uint64_t since = has_since ? IdSegment(c.Query("since"), "version") : 0;
  const size_t max_points = MaxPoints(c);
  if (!snapshot) return Json(200, {{"version", 0}, {"changed", since != 0}});
  if (has_since && snapshot->version == since) {
    return Json(200, {{"version", since}, {"changed", false}});
  }
  const auto model = wire_cache_.Encode(c.job_id, *snapshot, max_points);
  if (has_since) {
    if (const auto base = wire_cache_.Find(c.job_id, since, max_points)) {
      return Json(200, ModelDeltaJson(*base, *model));
    }
  }
  return Json(200, FullModelJson(*model));
}

HttpResponse ApiRouter::ListVersions(Context& c) {
  json versions = json::array();
  for (const hub::ModelVersionInfo& info : hub_.ModelVersionsOf(c.User(), c.job_id)) {
    versions.push_back({{"version", info.version},
                        {"saved", info.saved},
                        {"cameras", info.cameras},
                        {"points", info.points},
                        {"models", info.models},
                        {"frames", info.frames}});
  }
  return Json(200, {{"versions", versions}});
}

HttpResponse ApiRouter::Version(Context& c) {  // The model as GET /model answers it, whole.
  const uint64_t version = IdSegment(c.params[1], "version");
  const auto snapshot = hub_.ModelVersion(c.User(), c.job_id, version);
  return Json(200, FullModelJson(EncodeModel(*snapshot, MaxPoints(c))));
}

HttpResponse ApiRouter::VersionPly(Context& c) {
  const uint64_t version = IdSegment(c.params[1], "version");
  const auto snapshot = hub_.ModelVersion(c.User(), c.job_id, version);
  const hub::Job job = hub_.OpenJob(c.User(), c.job_id);  // For the file's name.
  const std::filesystem::path temp =
      hub_.JobDir(c.job_id) / ("version.tmp" + hub::RandomSecret().substr(0, 16) + ".ply");
  HttpResponse response;
  try {
    WritePly(temp, hub::SparseCloud(*snapshot), PlyFormat::kBinaryLittleEndian, true);
    response.body = ReadFileToString(temp);
  } catch (...) {
    std::filesystem::remove(temp);
    throw;
  }
  std::filesystem::remove(temp);
  response.content_type = "application/octet-stream";
  response.headers.emplace_back("Content-Disposition", "attachment; filename=\"" +
                                                           DownloadName(job.name) + "-v" +
                                                           std::to_string(version) + ".ply\"");
  return response;
}

HttpResponse ApiRouter::Cameras(Context& c) {
  json cameras = json::array();
  if (const auto snapshot = hub_.Snapshot(c.User(), c.job_id)) {
    std::map<camera_t, Camera> unique;
    for (const auto& view : snapshot->cameras) unique[view.camera.camera_id] = view.camera;
    for (const auto& [id, camera] : unique) cameras.push_back(CameraToJson(camera));
  }
  return Json(200, {{"cameras", cameras}});
}

HttpResponse ApiRouter::Export(Context& c) {
  const hub::Job job = hub_.OpenJob(c.User(), c.job_id);
  const hub::ExportFormat kind = hub::ExportFormatFromName(c.Query("format"));
  const std::filesystem::path temp =
      hub_.JobDir(c.job_id) /
      ("export.tmp" + std::to_string(static_cast<long>(hub::NowSeconds() * 1e6)));
  HttpResponse response;
  try {
    hub_.Export(c.User(), c.job_id, kind, temp);
    if (kind == hub::ExportFormat::kPly || kind == hub::ExportFormat::kDensePly) {
      response.content_type = "application/octet-stream";
      response.body = ReadFileToString(temp);
      response.headers.emplace_back("Content-Disposition",
                                    "attachment; filename=\"" + DownloadName(job.name) + ".ply\"");
    } else {
      std::vector<std::pair<std::string, std::string>> files;
      for (const auto& entry : std::filesystem::directory_iterator(temp)) {
        files.emplace_back("sparse/" + entry.path().filename().string(),
                           ReadFileToString(entry.path()));
      }
      std::sort(files.begin(), files.end());
      response.content_type = "application/x-tar";
      response.body = MakeTar(files);
      response.headers.emplace_back("Content-Disposition",
                                    "attachment; filename=\"" + DownloadName(job.name) + ".tar\"");
    }
  } catch (...) {
    std::filesystem::remove_all(temp);
    throw;
  }
  std::filesystem::remove_all(temp);
  return response;
}

// --- dense clouds, surveys, inspection --------------------------------------------------

namespace {

json DenseStatusJson(const hub::DenseStatus& status) {
  json answer = {{"running", status.running},
                 {"has_cloud", status.has_cloud},
                 {"version", status.version},
                 {"points", status.points},
                 {"live", status.live}};
  if (status.running) {
    answer["running_version"] = status.running_version;
    answer["stage"] = status.stage;
    answer["done"] = status.done;
    answer["total"] = status.total;
  }
  if (!status.error.empty()) answer["error"] = status.error;
  return answer;
}

json SurveyJson(const hub::SurveyInfo& info) {
  return json{{"present", info.present},
              {"name", info.name},
              {"points", info.points},
              {"fields", info.fields},
              {"uploaded", info.uploaded}};
}

json InspectionStatusJson(const hub::InspectionStatus& status) {
  json answer = {{"running", status.running},
                 {"has_result", status.has_result},
                 {"survey", status.survey.present ? json(status.survey.name) : json(nullptr)}};
  if (status.running) {
    answer["stage"] = status.stage;
    answer["done"] = status.done;
    answer["total"] = status.total;
  }
  if (!status.error.empty()) answer["error"] = status.error;
  if (status.has_result) answer["result"] = status.result;
  return answer;
}

// A file of the job as a download named after the job ("<job><suffix>").
HttpResponse Download(const std::filesystem::path& path, const std::string& job_name,
                      const std::string& suffix) {
  HttpResponse response;
  response.status = 200;
  response.content_type = "application/octet-stream";
  response.body = ReadFileToString(path);
  response.headers.emplace_back("Content-Disposition",
                                "attachment; filename=\"" + DownloadName(job_name) + suffix + "\"");
  return response;
}

}  // namespace

HttpResponse ApiRouter::StartDense(Context& c) {
  return Json(202, DenseStatusJson(hub_.StartDense(c.User(), c.job_id)));
}

HttpResponse ApiRouter::CancelDense(Context& c) {  // Finished maps stay.
  hub_.CancelDense(c.User(), c.job_id);
  return Json(202, DenseStatusJson(hub_.DenseStatusOf(c.User(), c.job_id)));
}

HttpResponse ApiRouter::DenseStatus(Context& c) {
  return Json(200, DenseStatusJson(hub_.DenseStatusOf(c.User(), c.job_id)));
}

HttpResponse ApiRouter::DenseCloud(Context& c) {
  const auto [path, version] = hub_.DenseCloud(c.User(), c.job_id);
  HttpResponse response = Download(path, hub_.OpenJob(c.User(), c.job_id).name, "-dense.ply");
  response.headers.emplace_back("X-Piazza-Model-Version", std::to_string(version));
  return response;
}

HttpResponse ApiRouter::UploadSurvey(Context& c) {  // The file is the body; ?name= its format.
  return Json(201,
              SurveyJson(hub_.UploadSurvey(c.User(), c.job_id, c.Query("name"), c.request.body)));
}

HttpResponse ApiRouter::SurveyInfo(Context& c) {
  return Json(200, SurveyJson(hub_.InspectionStatusOf(c.User(), c.job_id).survey));
}

HttpResponse ApiRouter::StartInspection(Context& c) {
  const json body = c.request.body.empty() ? json::object() : ParseJsonObject(c.request.body);
  return Json(202, InspectionStatusJson(hub_.StartInspection(
                       c.User(), c.job_id, hub::InspectionRequestFromJson(body))));
}

HttpResponse ApiRouter::CancelInspection(Context& c) {
  hub_.CancelInspection(c.User(), c.job_id);
  return Json(202, InspectionStatusJson(hub_.InspectionStatusOf(c.User(), c.job_id)));
}

HttpResponse ApiRouter::InspectionStatus(Context& c) {
  return Json(200, InspectionStatusJson(hub_.InspectionStatusOf(c.User(), c.job_id)));
}

HttpResponse ApiRouter::DeviationPly(Context& c) {  // The deviation map, in the survey's frame.
  const std::filesystem::path path = hub_.DeviationFile(c.User(), c.job_id);
  return Download(path, hub_.OpenJob(c.User(), c.job_id).name, "-deviation.ply");
}

HttpResponse ApiRouter::DeviationMap(Context& c) {
  // For the viewer: in the model's frame, values as float (NaN as null).
  const hub::DeviationMap map = hub_.DeviationMapOf(c.User(), c.job_id);
  json points = json::array(), distance = json::array(), uncertainty = json::array();
  auto finite = [](double v) { return std::isfinite(v) ? json(static_cast<float>(v)) : json(); };
  // A viewer draws at most kMaxMapPoints (an even subsample: a map of millions of core points
  // would cost a gigabyte of JSON); the PLY has them all.
  constexpr size_t kMaxMapPoints = 1000000;
  const size_t step = map.points.size() / kMaxMapPoints + 1;
  json significant = json::array();
  for (size_t i = 0; i < map.points.size(); i += step) {
    for (int k = 0; k < 3; ++k) points.push_back(static_cast<float>(map.points[i][k]));
    distance.push_back(finite(map.distance[i]));
    uncertainty.push_back(finite(map.uncertainty[i]));
    significant.push_back(map.significant[i]);
  }
  return Json(200, {{"points", points},
                    {"distance", distance},
                    {"uncertainty", uncertainty},
                    {"significant", significant},
                    {"every", step},
                    {"result", map.result}});
}

// --- sharing: join links, invitations, contributors -------------------------------------

HttpResponse ApiRouter::CreateLink(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const std::string kind = body.contains("kind") ? StringField(body, "kind") : "capture";
  const double hours = body.contains("expires_hours") ? NumberField(body, "expires_hours") : 24.0;
  const hub::JoinLinkResult made =
      hub_.CreateJoinLink(c.User(), c.job_id, hub::JoinKindFromName(kind), hours * 3600.0);
  json answer = JoinLinkToJson(made.link);
  answer["code"] = made.link.code;
  answer["path"] = made.path;
  if (!hub_.options().public_url.empty()) answer["link"] = hub_.options().public_url + made.path;
  return Json(201, answer);
}

HttpResponse ApiRouter::ListLinks(Context& c) {
  json links = json::array();
  for (const auto& link : hub_.JoinLinks(c.User(), c.job_id)) links.push_back(JoinLinkToJson(link));
  return Json(200, {{"links", links}});
}

HttpResponse ApiRouter::RevokeLink(Context& c) {
  hub_.RevokeJoinLink(c.User(), c.job_id, IdSegment(c.params[1], "link"));
  return Json(200, {{"ok", true}});
}

HttpResponse ApiRouter::Invite(Context& c) {
  const json body = ParseJsonObject(c.request.body);
  const hub::InvitationResult invitation =
      hub_.Invite(c.User(), c.job_id, StringField(body, "email"));
  json answer = {{"id", invitation.id},
                 {"link", invitation.link},
                 {"code", invitation.code},
                 {"mailed", invitation.mailed}};
  if (!invitation.mail_error.empty()) answer["mail_error"] = invitation.mail_error;
  return Json(201, answer);
}

HttpResponse ApiRouter::ListInvitations(Context& c) {
  json list = json::array();
  for (const hub::InvitationRecord& record : hub_.Invitations(c.User(), c.job_id)) {
    json item = {{"id", record.id},
                 {"email", record.email},
                 {"created", record.created},
                 {"expires", record.expires},
                 {"revoked", record.revoked.has_value()}};
    if (record.accepted_by != 0) {
      item["accepted_by"] = record.accepted_by;
      item["accepted"] = record.accepted.value_or(0.0);
    }
    list.push_back(item);
  }
  return Json(200, {{"invitations", list}});
}

HttpResponse ApiRouter::RevokeInvitation(Context& c) {
  hub_.RevokeInvitation(c.User(), c.job_id, IdSegment(c.params[1], "invitation"));
  return Json(200, {{"ok", true}});
}

HttpResponse ApiRouter::ListContributors(Context& c) {
  json list = json::array();
  for (const hub::User& contributor : hub_.Contributors(c.User(), c.job_id)) {
    list.push_back({{"id", contributor.id}, {"name", contributor.name}});
  }
  return Json(200, {{"contributors", list}});
}

HttpResponse ApiRouter::RemoveContributor(Context& c) {
  hub_.RemoveContributor(c.User(), c.job_id, IdSegment(c.params[1], "user"));
  return Json(200, {{"ok", true}});
}

}  // namespace piazza::net
