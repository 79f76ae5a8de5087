#include "net/api.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>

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

bool ApiRouter::IsSlow(const HttpRequest& request) {
  const std::string path = request.target.substr(0, request.target.find('?'));
  auto ends_with = [&](const std::string& suffix) {
    return path.size() >= suffix.size() &&
           path.compare(path.size() - suffix.size(), suffix.size(), suffix) == 0;
  };
  if (request.method == "POST") {
    return path == "/api/v1/login" || path == "/api/v1/users" || ends_with("/invitations") ||
           ends_with("/dense") ||  // Waits for the job thread to copy the model.
           ends_with("/survey") || ends_with("/inspection");  // Read whole clouds.
  }
  return request.method == "GET" && (ends_with("/export") || ends_with("/dense") ||
                                     ends_with("/inspection") || ends_with("/inspection/map"));
}

bool ApiRouter::NeedsToken(const std::string& method, const Target& target) {
  if (method != "GET" && method != "POST" && method != "DELETE") return false;  // 405 first.
  const std::vector<std::string> segments = target.Segments();
  if (segments.size() < 3 || segments[0] != "api" || segments[1] != "v1") return false;
  const std::string& resource = segments[2];
  if (method == "GET") {
    return !(resource == "health" ||
             (resource == "capture" && segments.size() == 4 && segments[3] == "settings"));
  }
  if (method == "POST" && segments.size() == 3) {
    return !(resource == "users" || resource == "login" || resource == "join");
  }
  return true;
}

HttpResponse ApiRouter::Handle(const HttpRequest& request) {
  try {
    return Route(request);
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

HttpResponse ApiRouter::Route(const HttpRequest& request) {
  const Target target = ParseTarget(request.target);
  const std::vector<std::string> segments = target.Segments();
  const std::string& method = request.method;
  if (method != "GET" && method != "POST" && method != "DELETE") {  // Before any token check.
    HttpResponse refusal =
        Error(405, "method " + method + " is not served; use GET, POST or DELETE");
    refusal.headers.emplace_back("Allow", "GET, POST, DELETE");
    return refusal;
  }
  if (method == "GET" && (segments.empty() || segments[0] != "api")) {
    if (auto page = pages_.Serve(target)) return *page;
  }
  if (segments.size() < 3 || segments[0] != "api" || segments[1] != "v1") {
    return Error(404, "no such resource: " + target.path + " (the API is under /api/v1)");
  }
  const std::string& resource = segments[2];
  if (resource == "health" && method == "GET") {
    return Json(200, {{"ok", true}, {"api", "v1"}});
  }
  if (resource == "users" && segments.size() == 3 && method == "POST") {
    const json body = ParseJsonObject(request.body);
    const hub::User user = hub_.RegisterUser(
        StringField(body, "name"), StringField(body, "password"), OptionalString(body, "email"));
    return Json(201, {{"id", user.id}, {"name", user.name}});
  }
  if (resource == "login" && method == "POST") {
    const json body = ParseJsonObject(request.body);
    const std::string name = StringField(body, "name");
    const std::string token = hub_.Login(name, StringField(body, "password"));
    const hub::User user = hub_.Authenticate(token);
    return Json(200, {{"token", token}, {"user", {{"id", user.id}, {"name", user.name}}}});
  }
  if (resource == "capture" && segments.size() == 4 && segments[3] == "settings" &&
      method == "GET") {
    // The capture page selects frames by the CLI phone's rules with these thresholds: one
    // set of defaults (FrameSelectorOptions) for both.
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
  if (resource == "join" && segments.size() == 3 && method == "POST") {
    const json body = ParseJsonObject(request.body);
    const hub::JoinResult joined = hub_.Join(StringField(body, "code"));
    const hub::User user = hub_.Authenticate(joined.token);
    return Json(200, {{"token", joined.token},
                      {"kind", hub::JoinKindName(joined.kind)},
                      {"expires", joined.expires},
                      {"job", JobToJson(joined.job, user)},
                      {"user", {{"id", user.id}, {"name", user.name}}}});
  }
  const hub::User user = Authenticate(request, target);
  if (resource == "me" && segments.size() == 3 && method == "GET") {
    json me = {{"id", user.id}, {"name", user.name}};
    if (user.scope_job != 0) {
      me["job"] = user.scope_job;
      me["kind"] = user.view_only ? "view" : "capture";
    }
    return Json(200, me);
  }
  if (resource == "logout" && method == "POST") {
    hub_.Logout(BearerToken(request, target, false));
    return Json(200, {{"ok", true}});
  }
  if (resource == "devices" && segments.size() == 3 && method == "POST") {
    const json body = ParseJsonObject(request.body);
    const hub::DeviceRecord device =
        hub_.RegisterDevice(user, OptionalString(body, "manufacturer"),
                            OptionalString(body, "model"), OptionalString(body, "os"));
    return Json(201, {{"id", device.id}, {"stable_key", device.stable_key}});
  }
  if (resource == "invitations" && segments.size() == 5 && segments[4] == "accept" &&
      method == "POST") {
    const hub::Job job = hub_.AcceptInvitation(user, segments[3]);
    return Json(200, JobToJson(job, user));
  }
  if (resource == "jobs") return JobRoute(request, target, segments);
  return Error(404, "no such resource: " + target.path);
}

HttpResponse ApiRouter::JobRoute(const HttpRequest& request, const Target& target,
                                 const std::vector<std::string>& segments) {
  const std::string& method = request.method;
  const hub::User user = Authenticate(request, target);
  if (segments.size() == 3) {
    if (method == "GET") {
      json jobs = json::array();
      for (const hub::Job& job : hub_.ListJobs(user)) {
        if (target.query.count("name") && target.query.at("name") != job.name) continue;
        jobs.push_back(JobToJson(job, user));
      }
      return Json(200, {{"jobs", jobs}});
    }
    if (method == "POST") {
      const json body = ParseJsonObject(request.body);
      return Json(201, JobToJson(hub_.CreateJob(user, StringField(body, "name")), user));
    }
    return Error(405, "use GET or POST on /api/v1/jobs");
  }
  const hub::row_t job_id = IdSegment(segments[3], "job");
  const hub::Job job = hub_.OpenJob(user, job_id);
  const std::string sub = segments.size() > 4 ? segments[4] : "";
  if (sub.empty() && method == "GET") {
    json result = JobToJson(job, user);
    const hub::RuntimeStatus status = hub_.Status(user, job_id);
    const hub::FrameCounts counts = hub_.CountFrames(user, job_id);
    result["frames"] = {
        {"total", counts.total}, {"registered", counts.registered}, {"failed", counts.failed}};
    result["queue"] = status.queued;
    result["idle"] = status.idle;
    result["version"] = status.version;
    return Json(200, result);
  }
  if (sub == "sessions" && segments.size() == 5 && method == "POST") {
    const json body = ParseJsonObject(request.body);
    const hub::SessionRecord session =
        hub_.StartSession(user, job_id, IntegerField(body, "device"));
    return Json(201, {{"id", session.id}, {"device", session.device_id}});
  }
  if (sub == "sessions" && segments.size() == 7 && segments[6] == "end" && method == "POST") {
    hub_.EndSession(user, job_id, IdSegment(segments[5], "session"));
    return Json(200, {{"ok", true}});
  }
  if (sub == "frames" && segments.size() == 5 && method == "POST") {
    const hub::FrameUpload upload =
        ParseFrameUpload(ParseMultipart(request.Header("content-type"), request.body));
    const hub::UploadResult result = hub_.UploadFrame(user, job_id, upload);
    json body = FrameToJson(result.frame);
    body["duplicate"] = result.duplicate;
    return Json(result.duplicate ? 200 : 201, body);
  }
  if (sub == "frames" && segments.size() == 5 && method == "GET") {
    json frames = json::array();
    for (const hub::FrameRecord& frame : hub_.Frames(user, job_id)) {
      frames.push_back(FrameToJson(frame));
    }
    return Json(200, {{"frames", frames}});
  }
  if (sub == "model" && method == "GET") {
    const auto snapshot = hub_.Snapshot(user, job_id);
    const uint64_t since =
        target.query.count("since") ? IdSegment(target.query.at("since"), "version") : 0;
    const size_t max_points = target.query.count("max_points")
                                  ? IdSegment(target.query.at("max_points"), "point count")
                                  : 0;
    if (!snapshot) return Json(200, {{"version", 0}, {"changed", since != 0}});
    if (target.query.count("since") && snapshot->version == since) {
      return Json(200, {{"version", since}, {"changed", false}});
    }
    const auto model = wire_cache_.Encode(job_id, *snapshot, max_points);
    if (target.query.count("since")) {
      if (const auto base = wire_cache_.Find(job_id, since, max_points)) {
        return Json(200, ModelDeltaJson(*base, *model));
      }
    }
    return Json(200, FullModelJson(*model));
  }
  if (sub == "versions" && method == "GET") {
    if (segments.size() == 5) {
      json versions = json::array();
      for (const hub::ModelVersionInfo& info : hub_.ModelVersionsOf(user, job_id)) {
        versions.push_back({{"version", info.version},
                            {"saved", info.saved},
                            {"cameras", info.cameras},
                            {"points", info.points},
                            {"models", info.models},
                            {"frames", info.frames}});
      }
      return Json(200, {{"versions", versions}});
    }
    const uint64_t version = IdSegment(segments[5], "version");
    const auto snapshot = hub_.ModelVersion(user, job_id, version);
    if (segments.size() == 6) {  // The model as GET /model answers it, whole.
      const size_t max_points = target.query.count("max_points")
                                    ? IdSegment(target.query.at("max_points"), "point count")
                                    : 0;
      return Json(200, FullModelJson(EncodeModel(*snapshot, max_points)));
    }
    if (segments.size() == 7 && segments[6] == "ply") {
      const std::filesystem::path temp =
          hub_.JobDir(job_id) / ("version.tmp" + hub::RandomSecret().substr(0, 16) + ".ply");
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
    return Error(404, "no such resource: " + target.path);
  }
  if (sub == "cameras" && method == "GET") {
    json cameras = json::array();
    if (const auto snapshot = hub_.Snapshot(user, job_id)) {
      std::map<camera_t, Camera> unique;
      for (const auto& view : snapshot->cameras) unique[view.camera.camera_id] = view.camera;
      for (const auto& [id, camera] : unique) cameras.push_back(CameraToJson(camera));
    }
    return Json(200, {{"cameras", cameras}});
  }
  if (sub == "export" && method == "GET") {
    const std::string format = target.query.count("format") ? target.query.at("format") : "";
    const hub::ExportFormat kind = hub::ExportFormatFromName(format);
    const std::filesystem::path temp =
        hub_.JobDir(job_id) /
        ("export.tmp" + std::to_string(static_cast<long>(hub::NowSeconds() * 1e6)));
    HttpResponse response;
    try {
      hub_.Export(user, job_id, kind, temp);
      if (kind == hub::ExportFormat::kPly || kind == hub::ExportFormat::kDensePly) {
        response.content_type = "application/octet-stream";
        response.body = ReadFileToString(temp);
        response.headers.emplace_back(
            "Content-Disposition", "attachment; filename=\"" + DownloadName(job.name) + ".ply\"");
      } else {
        std::vector<std::pair<std::string, std::string>> files;
        for (const auto& entry : std::filesystem::directory_iterator(temp)) {
          files.emplace_back("sparse/" + entry.path().filename().string(),
                             ReadFileToString(entry.path()));
        }
        std::sort(files.begin(), files.end());
        response.content_type = "application/x-tar";
        response.body = MakeTar(files);
        response.headers.emplace_back(
            "Content-Disposition", "attachment; filename=\"" + DownloadName(job.name) + ".tar\"");
      }
    } catch (...) {
      std::filesystem::remove_all(temp);
      throw;
    }
    std::filesystem::remove_all(temp);
    return response;
  }
  if (sub == "dense") {
    auto status_json = [](const hub::DenseStatus& status) {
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
    };
    if (segments.size() == 5 && method == "POST") {
      return Json(202, status_json(hub_.StartDense(user, job_id)));
    }
    if (segments.size() == 5 && method == "DELETE") {  // Cancel; finished maps stay.
      hub_.CancelDense(user, job_id);
      return Json(202, status_json(hub_.DenseStatusOf(user, job_id)));
    }
    if (segments.size() == 6 && segments[5] == "status" && method == "GET") {
      return Json(200, status_json(hub_.DenseStatusOf(user, job_id)));
    }
    if (segments.size() == 5 && method == "GET") {
      const auto [path, version] = hub_.DenseCloud(user, job_id);
      HttpResponse response;
      response.status = 200;
      response.content_type = "application/octet-stream";
      response.body = ReadFileToString(path);
      response.headers.emplace_back("X-Piazza-Model-Version", std::to_string(version));
      response.headers.emplace_back(
          "Content-Disposition",
          "attachment; filename=\"" + DownloadName(job.name) + "-dense.ply\"");
      return response;
    }
    return Error(405,
                 "use POST (start), DELETE (cancel) or GET (the cloud) on /dense, GET on "
                 "/dense/status");
  }
  if (sub == "survey" && segments.size() == 5) {
    auto info_json = [](const hub::SurveyInfo& info) {
      return json{{"present", info.present},
                  {"name", info.name},
                  {"points", info.points},
                  {"fields", info.fields},
                  {"uploaded", info.uploaded}};
    };
    if (method == "POST") {  // The file itself is the body; ?name= gives its format.
      const std::string name = target.query.count("name") ? target.query.at("name") : "";
      return Json(201, info_json(hub_.UploadSurvey(user, job_id, name, request.body)));
    }
    if (method == "GET") return Json(200, info_json(hub_.InspectionStatusOf(user, job_id).survey));
    return Error(405, "use POST (upload, ?name=FILE.las|.ply|.xyz) or GET on /survey");
  }
  if (sub == "inspection") {
    auto status_json = [](const hub::InspectionStatus& status) {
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
    };
    if (segments.size() == 5 && method == "POST") {
      const json body = request.body.empty() ? json::object() : ParseJsonObject(request.body);
      return Json(202, status_json(hub_.StartInspection(user, job_id,
                                                        hub::InspectionRequestFromJson(body))));
    }
    if (segments.size() == 5 && method == "DELETE") {
      hub_.CancelInspection(user, job_id);
      return Json(202, status_json(hub_.InspectionStatusOf(user, job_id)));
    }
    if (segments.size() == 6 && segments[5] == "status" && method == "GET") {
      return Json(200, status_json(hub_.InspectionStatusOf(user, job_id)));
    }
    if (segments.size() == 5 && method == "GET") {  // The deviation map as PLY, survey frame.
      HttpResponse response;
      response.content_type = "application/octet-stream";
      response.body = ReadFileToString(hub_.DeviationFile(user, job_id));
      response.headers.emplace_back(
          "Content-Disposition",
          "attachment; filename=\"" + DownloadName(job.name) + "-deviation.ply\"");
      return response;
    }
    if (segments.size() == 6 && segments[5] == "map" && method == "GET") {
      // For the viewer: in the model's frame, values as float (NaN as null).
      const hub::DeviationMap map = hub_.DeviationMapOf(user, job_id);
      json points = json::array(), distance = json::array(), uncertainty = json::array();
      auto finite = [](double v) {
        return std::isfinite(v) ? json(static_cast<float>(v)) : json();
      };
      // A viewer draws at most kMaxMapPoints (an even subsample: a map of millions of core
      // points would cost a gigabyte of JSON); the PLY has them all.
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
    return Error(405,
                 "use POST (start), DELETE (cancel) or GET (the PLY) on /inspection, GET on "
                 "/inspection/status and /inspection/map");
  }
  if (sub == "links") {
    if (segments.size() == 5 && method == "POST") {
      const json body = ParseJsonObject(request.body);
      const std::string kind = body.contains("kind") ? StringField(body, "kind") : "capture";
      const double hours =
          body.contains("expires_hours") ? NumberField(body, "expires_hours") : 24.0;
      const hub::JoinLinkResult made =
          hub_.CreateJoinLink(user, job_id, hub::JoinKindFromName(kind), hours * 3600.0);
      json answer = JoinLinkToJson(made.link);
      answer["code"] = made.link.code;
      answer["path"] = made.path;
      if (!hub_.options().public_url.empty()) {
        answer["link"] = hub_.options().public_url + made.path;
      }
      return Json(201, answer);
    }
    if (segments.size() == 5 && method == "GET") {
      json links = json::array();
      for (const auto& link : hub_.JoinLinks(user, job_id)) links.push_back(JoinLinkToJson(link));
      return Json(200, {{"links", links}});
    }
    if (segments.size() == 6 && method == "DELETE") {
      hub_.RevokeJoinLink(user, job_id, IdSegment(segments[5], "link"));
      return Json(200, {{"ok", true}});
    }
    return Error(405, "use POST or GET on /links, DELETE on /links/{id}");
  }
  if (sub == "invitations") {
    if (segments.size() == 5 && method == "POST") {
      const json body = ParseJsonObject(request.body);
      const hub::InvitationResult invitation =
          hub_.Invite(user, job_id, StringField(body, "email"));
      json answer = {{"id", invitation.id},
                     {"link", invitation.link},
                     {"code", invitation.code},
                     {"mailed", invitation.mailed}};
      if (!invitation.mail_error.empty()) answer["mail_error"] = invitation.mail_error;
      return Json(201, answer);
    }
    if (segments.size() == 5 && method == "GET") {
      json list = json::array();
      for (const hub::InvitationRecord& record : hub_.Invitations(user, job_id)) {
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
    if (segments.size() == 6 && method == "DELETE") {
      hub_.RevokeInvitation(user, job_id, IdSegment(segments[5], "invitation"));
      return Json(200, {{"ok", true}});
    }
    return Error(405, "use POST or GET on /invitations, DELETE on /invitations/{id}");
  }
  if (sub == "contributors") {
    if (segments.size() == 5 && method == "GET") {
      json list = json::array();
      for (const hub::User& contributor : hub_.Contributors(user, job_id)) {
        list.push_back({{"id", contributor.id}, {"name", contributor.name}});
      }
      return Json(200, {{"contributors", list}});
    }
    if (segments.size() == 6 && method == "DELETE") {
      hub_.RemoveContributor(user, job_id, IdSegment(segments[5], "user"));
      return Json(200, {{"ok", true}});
    }
    return Error(405, "use GET on /contributors, DELETE on /contributors/{user id}");
  }
  return Error(404, "no such resource: " + target.path);
}

}  // namespace piazza::net
