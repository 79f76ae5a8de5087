#include "core/hub/inspection_job.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "core/compare/alignment.h"
#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/compare/m3c2.h"
#include "core/compare/spatial_index.h"
#include "core/hub/errors.h"
#include "core/hub/store.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza::hub {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr const char* kSurveyStem = "survey";

// A name as the user or the file gave it, made safe to store, log and put in JSON: printable
// ASCII (other bytes, which may not be UTF-8, become '_'), at most 200 bytes.
std::string CleanText(const std::string& text) {
  std::string clean = text.substr(0, 200);
  for (char& c : clean) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u >= 0x7f) c = '_';
  }
  return clean;
}

// The file name's last component, cleaned.
std::string CleanName(const std::string& name) {
  return CleanText(fs::path(name).filename().string());
}

// A reader's message with the hub's own file path replaced by the user's file name.
std::string Reworded(const std::string& message, const fs::path& stored, const std::string& name) {
  std::string text = message;
  const std::string path = stored.string();
  for (size_t at = text.find(path); at != std::string::npos; at = text.find(path, at)) {
    text.replace(at, path.size(), name);
    at += name.size();
  }
  return text;
}

json SimToJson(const Sim3d& sim) {
  json matrix = json::array();
  const Eigen::Matrix4d m = sim.ToMatrix();
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) matrix.push_back(m(r, c));
  }
  return {
      {"matrix", matrix},
      {"scale", sim.scale},
      {"rotation_wxyz", {sim.rotation.w(), sim.rotation.x(), sim.rotation.y(), sim.rotation.z()}},
      {"translation", {sim.translation.x(), sim.translation.y(), sim.translation.z()}}};
}

Sim3d SimFromJson(const json& value) {
  const json& q = value.at("rotation_wxyz");
  const json& t = value.at("translation");
  return Sim3d(
      value.at("scale").get<double>(),
      Eigen::Quaterniond(q.at(0).get<double>(), q.at(1).get<double>(), q.at(2).get<double>(),
                         q.at(3).get<double>())
          .normalized(),
      Eigen::Vector3d(t.at(0).get<double>(), t.at(1).get<double>(), t.at(2).get<double>()));
}

// NaN and infinities are not JSON: null instead.
json Finite(double value) { return std::isfinite(value) ? json(value) : json(nullptr); }

double PositiveOrZero(const json& body, const char* name) {
  if (!body.contains(name)) return 0.0;
  if (!body[name].is_number()) {
    throw HubError(ErrorKind::kBadRequest, std::string("'") + name + "' must be a number");
  }
  return body[name].get<double>();
}

}  // namespace

void InspectionRequest::Check() const {
  auto bad = [](const std::string& message) { throw HubError(ErrorKind::kBadRequest, message); };
  if (source != "dense" && source != "sparse") bad("'source' must be \"dense\" or \"sparse\"");
  for (const auto& [name, value] : {std::pair{"normal_radius", normal_radius},
                                    {"cylinder_radius", cylinder_radius},
                                    {"cylinder_half_length", cylinder_half_length},
                                    {"core_spacing", core_spacing},
                                    {"registration_error", registration_error}}) {
    if (!std::isfinite(value) || value < 0.0) {
      bad(std::string("'") + name + "' must be a finite number >= 0 (0: chosen from the data)");
    }
  }
  if (!(overlap > 0.0 && overlap <= 1.0)) bad("'overlap' must be in (0, 1]");
  if (!pairs.empty() && pairs.size() < 3) bad("'pairs' needs at least 3 point pairs");
  if (max_core_points < 100 || max_core_points > 5000000) {
    bad("'max_core_points' must be in [100, 5000000]");
  }
}

InspectionRequest InspectionRequestFromJson(const json& body) {
  if (!body.is_object()) throw HubError(ErrorKind::kBadRequest, "the body must be a JSON object");
  static const std::vector<std::string> known = {
      "source",  "normal_radius",      "cylinder_radius", "cylinder_half_length", "core_spacing",
      "overlap", "registration_error", "median",          "max_core_points",      "pairs"};
  for (const auto& [key, value] : body.items()) {
    if (std::find(known.begin(), known.end(), key) == known.end()) {
      throw HubError(ErrorKind::kBadRequest, "unknown field '" + key + "'");
    }
  }
  InspectionRequest request;
  if (body.contains("source")) {
    if (!body["source"].is_string()) throw HubError(ErrorKind::kBadRequest, "'source' is text");
    request.source = body["source"].get<std::string>();
  }
  request.normal_radius = PositiveOrZero(body, "normal_radius");
  request.cylinder_radius = PositiveOrZero(body, "cylinder_radius");
  request.cylinder_half_length = PositiveOrZero(body, "cylinder_half_length");
  request.core_spacing = PositiveOrZero(body, "core_spacing");
  request.registration_error = PositiveOrZero(body, "registration_error");
  if (body.contains("overlap")) request.overlap = PositiveOrZero(body, "overlap");
  if (body.contains("median")) {
    if (!body["median"].is_boolean())
      throw HubError(ErrorKind::kBadRequest, "'median' is true or false");
    request.median = body["median"].get<bool>();
  }
  if (body.contains("max_core_points")) {
    if (!body["max_core_points"].is_number_unsigned()) {
      throw HubError(ErrorKind::kBadRequest, "'max_core_points' is a whole number");
    }
    request.max_core_points = body["max_core_points"].get<size_t>();
  }
  if (body.contains("pairs")) {
    const json& pairs = body["pairs"];
    if (!pairs.is_array() || pairs.size() > 1000) {
      throw HubError(ErrorKind::kBadRequest, "'pairs' is a list of at most 1000 pairs");
    }
    for (const json& pair : pairs) {
      if (!pair.is_array() || pair.size() != 6) {
        throw HubError(ErrorKind::kBadRequest,
                       "each pair is [x, y, z, X, Y, Z]: a point of the job's cloud, then the "
                       "survey's");
      }
      double v[6];
      for (int i = 0; i < 6; ++i) {
        if (!pair[i].is_number() || !std::isfinite(pair[i].get<double>())) {
          throw HubError(ErrorKind::kBadRequest, "pair coordinates must be finite numbers");
        }
        v[i] = pair[i].get<double>();
      }
      request.pairs.emplace_back(Eigen::Vector3d(v[0], v[1], v[2]),
                                 Eigen::Vector3d(v[3], v[4], v[5]));
    }
  }
  request.Check();
  return request;
}

InspectionJob::InspectionJob(EventBus& events, row_t job_id, const fs::path& job_dir)
    : events_(events), job_id_(job_id), dir_(job_dir / "inspection") {
  try {
    if (fs::exists(dir_ / "survey.json") && SurveyPath()) {
      const json info = json::parse(ReadFileToString(dir_ / "survey.json"));
      status_.survey.present = true;
      status_.survey.name = info.at("name").get<std::string>();
      status_.survey.points = info.at("points").get<size_t>();
      status_.survey.fields = info.at("fields").get<std::vector<std::string>>();
      status_.survey.uploaded = info.at("uploaded").get<double>();
    }
    if (fs::exists(dir_ / "result.json")) {
      json result = json::parse(ReadFileToString(dir_ / "result.json"));
      if (fs::exists(dir_ / result.at("file").get<std::string>())) {
        status_.result = std::move(result);
        status_.has_result = true;
      }
    }
  } catch (const std::exception& error) {
    spdlog::warn("job {}: ignoring the stored inspection state: {}", job_id_, error.what());
  }
}

InspectionJob::~InspectionJob() {
  Cancel();
  if (thread_.joinable()) thread_.join();
}

std::optional<fs::path> InspectionJob::SurveyPath() const {
  std::error_code error;
  for (const auto& entry : fs::directory_iterator(dir_, error)) {
    if (entry.path().stem() == kSurveyStem && entry.path().extension() != ".json") {
      return entry.path();
    }
  }
  return std::nullopt;
}

SurveyInfo InspectionJob::SetSurvey(const std::string& file_name, std::string_view bytes) {
  const std::string name = CleanName(file_name);
  std::string extension = fs::path(name).extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (name.empty() || extension.empty()) {
    throw HubError(ErrorKind::kBadRequest,
                   "name the survey file with its extension (?name=site.las; LAS, PLY or "
                   "XYZ/TXT/CSV text)");
  }
  {
    std::lock_guard lock(mutex_);
    if (status_.running) {
      throw HubError(ErrorKind::kConflict, "an inspection is running; wait for it or cancel it");
    }
  }
  // One upload at a time per job (two at once would replace each other's file halfway).
  std::lock_guard upload_lock(upload_mutex_);
  // A name of its own (the reader goes by the extension), removed whatever fails.
  const fs::path upload =
      dir_ / ("upload-" + std::to_string(static_cast<long long>(NowSeconds() * 1e6)) + extension);
  struct Remove {
    const fs::path& path;
    bool keep = false;
    ~Remove() {
      std::error_code ignored;
      if (!keep) fs::remove(path, ignored);
    }
  } remove{upload};
  PointCloud cloud;
  try {
    CloudFormatOf(upload);  // LAZ, E57 and unknown extensions: refused before writing.
    EnsureDirectory(dir_);
    WriteFileAtomic(upload, bytes);
    cloud = ReadCloud(upload);
  } catch (const IoError& error) {
    throw HubError(ErrorKind::kUnprocessable, Reworded(error.what(), upload, name));
  } catch (const CheckError& error) {
    throw HubError(ErrorKind::kUnprocessable, name + ": " + error.what());
  }
  SurveyInfo info;
  info.present = true;
  info.name = name;
  info.points = cloud.size();
  for (const ScalarField& field : cloud.fields) info.fields.push_back(CleanText(field.name));
  info.uploaded = NowSeconds();
  const std::string record = json{
      {"name", info.name},
      {"points", info.points},
      {"fields", info.fields},
      {"uploaded",
       info.uploaded}}.dump();
  std::lock_guard lock(mutex_);
  if (status_.running) {
    throw HubError(ErrorKind::kConflict, "an inspection started meanwhile; upload again later");
  }
  const std::optional<fs::path> old = SurveyPath();
  const fs::path target = dir_ / (kSurveyStem + extension);
  try {
    fs::rename(upload, target);  // Replaces a survey of the same format in one step.
    remove.keep = true;
    if (old && *old != target) fs::remove(*old);
    WriteFileAtomic(dir_ / "survey.json", record);
  } catch (const std::exception& error) {  // Disk full, permissions: no paths to the user.
    spdlog::error("job {}: storing survey {} failed: {}", job_id_, name, error.what());
    throw std::runtime_error("the survey could not be stored on the hub (see its log)");
  }
  status_.survey = info;
  spdlog::info("job {}: survey {} stored ({} points)", job_id_, info.name, info.points);
  return info;
}

void InspectionJob::Start(InspectionInput input, InspectionRequest request) {
  request.Check();
  std::unique_lock lock(mutex_);
  if (status_.running) {
    throw HubError(ErrorKind::kConflict, "an inspection is running; wait for it or cancel it");
  }
  if (!status_.survey.present) {
    throw HubError(ErrorKind::kNotFound,
                   "job " + std::to_string(job_id_) +
                       " has no survey yet: POST the reference cloud to /survey first");
  }
  if (input.cloud.size() < 10) {
    throw HubError(ErrorKind::kUnprocessable, "the job's " + request.source + " cloud has only " +
                                                  std::to_string(input.cloud.size()) + " points");
  }
  if (thread_.joinable()) {  // The previous run has ended; its last event may still go out.
    std::thread previous = std::move(thread_);
    lock.unlock();
    previous.join();
    lock.lock();
    if (status_.running || thread_.joinable()) {
      throw HubError(ErrorKind::kConflict, "an inspection is running; wait for it or cancel it");
    }
  }
  status_.running = true;
  status_.stage.clear();
  status_.done = status_.total = 0;
  status_.error.clear();
  cancel_ = CancelToken();
  thread_ = std::thread(
      [this, input = std::move(input), request = std::move(request)] { Run(input, request); });
}

void InspectionJob::Cancel() {
  std::lock_guard lock(mutex_);
  cancel_.Cancel();
}

std::filesystem::path InspectionJob::DeviationPath() const {
  std::lock_guard lock(mutex_);
  if (!status_.has_result) return {};
  return dir_ / status_.result.at("file").get<std::string>();
}

InspectionStatus InspectionJob::Status() const {
  std::lock_guard lock(mutex_);
  return status_;
}

void InspectionJob::Publish(const char* type, json data) {
  PublishJobEvent(events_, job_id_, type, std::move(data));
}

void InspectionJob::Run(const InspectionInput& input, const InspectionRequest& request) {
  CancelToken cancel;
  {
    std::lock_guard lock(mutex_);
    cancel = cancel_;
  }
  const auto started = std::chrono::steady_clock::now();
  ProgressThrottle throttle;
  Progress progress(
      [&](const ProgressEvent& event) {
        {
          std::lock_guard lock(mutex_);
          status_.stage = event.stage;
          status_.done = event.done;
          status_.total = event.total;
        }
        if (throttle.ShouldSend(event)) {
          Publish(event_type::kInspectionProgress,
                  {{"stage", event.stage}, {"done", event.done}, {"total", event.total}});
        }
      },
      cancel);
  auto fail = [&](const std::string& given) {
    // No hub paths in what users see (status, events): the job folder by that name only.
    const std::string message = Reworded(given, dir_, "<job folder>");
    {
      std::lock_guard lock(mutex_);
      status_.running = false;
      status_.error = message;
    }
    spdlog::warn("job {}: inspection: {}", job_id_, message);
    Publish(event_type::kInspectionFailed, {{"version", input.version}, {"error", message}});
  };
  try {
    progress.BeginStage("reading the survey", 0);
    const std::optional<fs::path> survey_path = SurveyPath();
    if (!survey_path) return fail("the survey file is missing from the job folder");
    const PointCloud survey = ReadCloud(*survey_path);
    progress.EndStage();
    progress.ThrowIfCancelled();
    const SpatialIndex survey_index(survey.points, GlobalShiftFor(survey));

    // Alignment of the job's cloud (model frame, arbitrary scale) to the survey.
    IcpOptions icp;
    icp.overlap = request.overlap;
    Sim3d initial;
    std::string coarse;
    if (!request.pairs.empty()) {
      std::vector<Eigen::Vector3d> from, to;
      for (const auto& [a, b] : request.pairs) {
        from.push_back(a);
        to.push_back(b);
      }
      const std::optional<Sim3d> fit = AlignFromPairs(from, to, /*estimate_scale=*/true);
      if (!fit) return fail("the point pairs are degenerate (collinear?)");
      initial = *fit;
      coarse = std::to_string(from.size()) + " point pairs";
    } else {
      progress.BeginStage("coarse alignment", 0);
      initial = AlignByMoments(survey_index, input.cloud, icp);
      progress.EndStage();
      coarse = "moments";
    }
    spdlog::info("job {}: inspection: coarse fit from {}: scale {:.6g}, translation {} {} {}",
                 job_id_, coarse, initial.scale, initial.translation.x(), initial.translation.y(),
                 initial.translation.z());
    progress.ThrowIfCancelled();
    // Only the part of the job's cloud over the survey can be compared, and points beyond it
    // (background, far ground) would pull the fit towards the survey's edge: after the coarse
    // fit, the cloud is cropped to the survey's box grown by 5 % of its diagonal.
    Eigen::Vector3d low = survey.points.front(), high = survey.points.front();
    for (const Eigen::Vector3d& p : survey.points) {
      low = low.cwiseMin(p);
      high = high.cwiseMax(p);
    }
    const Eigen::Vector3d margin = Eigen::Vector3d::Constant(0.05 * (high - low).norm());
    Indices inside;
    for (size_t i = 0; i < input.cloud.size(); ++i) {
      const Eigen::Vector3d p = initial * input.cloud.points[i];
      if ((p.array() >= (low - margin).array()).all() &&
          (p.array() <= (high + margin).array()).all()) {
        inside.push_back(i);
      }
    }
    if (inside.size() < std::max<size_t>(10, input.cloud.size() / 10)) {
      return fail("the coarse fit (" + coarse + ") puts " +
                  std::to_string(input.cloud.size() - inside.size()) + " of the job's " +
                  std::to_string(input.cloud.size()) +
                  " points outside the survey's extent; give point pairs, or a survey of the "
                  "area the job covers");
    }
    const PointCloud cropped = SelectPoints(input.cloud, inside);
    progress.BeginStage("alignment (ICP with scale)", static_cast<size_t>(icp.max_iterations));
    const AlignmentResult alignment = AlignIcp(survey_index, cropped, initial, icp, progress);
    progress.EndStage();
    PointCloud compared = cropped;
    TransformCloud(alignment.reference_from_cloud, &compared);
    const AlignmentVerdict verdict =
        VerifyAlignment(survey_index, compared, alignment, !request.pairs.empty());
    if (!verdict.verified()) {
      return fail("the alignment to the survey is not verified (" + verdict.refusal + "; " +
                  alignment.Summary() +
                  "); no deviation map. Give 3 or more point pairs, or a smaller overlap share");
    }
    const double spacing = verdict.spacing;
    std::vector<Eigen::Vector3d> sensors;
    for (const Eigen::Vector3d& centre : input.sensors) {
      sensors.push_back(alignment.reference_from_cloud * centre);
    }

    // Sizes from the data where not given: the cylinder holds about 30 points of the
    // sparser cloud, the normal scale is twice that, the search reaches ten radii.
    if (!(spacing > 0.0)) return fail("the clouds' point spacing is zero (duplicated points?)");
    M3c2Options m3c2;
    m3c2.cylinder_radius = request.cylinder_radius > 0 ? request.cylinder_radius : 3.0 * spacing;
    m3c2.normal_radii = {request.normal_radius > 0 ? request.normal_radius
                                                   : 2.0 * m3c2.cylinder_radius};
    m3c2.cylinder_half_length = request.cylinder_half_length > 0 ? request.cylinder_half_length
                                                                 : 10.0 * m3c2.cylinder_radius;
    m3c2.median = request.median;
    m3c2.registration_error = request.registration_error;
    if (!sensors.empty()) {
      m3c2.orientation = NormalOrientation::kTowardsSensors;
      m3c2.sensors = sensors;
    }
    m3c2.Check();
    double core_spacing = request.core_spacing > 0 ? request.core_spacing : m3c2.cylinder_radius;
    std::vector<Eigen::Vector3d> core;
    while (true) {
      core.clear();
      for (const size_t i : SpacingFilter(survey.points, core_spacing)) {
        core.push_back(survey.points[i]);
      }
      if (core.size() <= request.max_core_points || request.core_spacing > 0) break;
      progress.ThrowIfCancelled();
      core_spacing *= 1.5;
    }
    progress.ThrowIfCancelled();
    const PointCloud deviation = ComputeM3c2(survey, compared, core, m3c2, progress);
    const M3c2Summary summary = SummarizeM3c2(deviation);

    EnsureDirectory(dir_);
    // Each map its own file, named in result.json: a reader always pairs a map with its fit.
    const std::string file =
        "deviation-" + std::to_string(static_cast<long long>(NowSeconds() * 1e3)) + ".ply";
    WriteCloud(dir_ / file, deviation);
    json histogram = json::array();
    for (const size_t count : summary.histogram) histogram.push_back(count);
    json edges = json::array();
    for (const double edge : summary.histogram_edges) edges.push_back(Finite(edge));
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    const json result = {{"file", file},
                         {"version", input.version},
                         {"source", request.source},
                         {"survey", Status().survey.name},
                         {"alignment",
                          {{"survey_from_model", SimToJson(alignment.reference_from_cloud)},
                           {"coarse", coarse},
                           {"coarse_scale", initial.scale},
                           {"rms", alignment.rms},
                           {"median_distance", verdict.off_reference},
                           {"points_compared", compared.size()},
                           {"points_outside_survey", input.cloud.size() - compared.size()},
                           {"overlap", alignment.overlap},
                           {"pairs", alignment.pairs},
                           {"iterations", alignment.iterations},
                           {"summary", alignment.Summary()}}},
                         {"parameters",
                          {{"normal_radius", m3c2.normal_radii.front()},
                           {"cylinder_radius", m3c2.cylinder_radius},
                           {"cylinder_half_length", m3c2.cylinder_half_length},
                           {"core_spacing", core_spacing},
                           {"point_spacing", spacing},
                           {"orientation", sensors.empty() ? "+z" : "sensors"},
                           {"median", m3c2.median},
                           {"registration_error", m3c2.registration_error}}},
                         {"summary",
                          {{"core_points", summary.core_points},
                           {"valid", summary.valid},
                           {"with_lod", summary.with_lod},
                           {"significant", summary.significant},
                           {"mean", Finite(summary.mean)},
                           {"std", Finite(summary.std)},
                           {"median", Finite(summary.median)},
                           {"min", Finite(summary.min)},
                           {"max", Finite(summary.max)},
                           {"mean_lod", Finite(summary.mean_lod)},
                           {"histogram_edges", edges},
                           {"histogram", histogram}}},
                         {"seconds", seconds}};
    WriteFileAtomic(dir_ / "result.json",  // After the cloud it describes.
                    result.dump(1, ' ', false, json::error_handler_t::replace));
    std::string previous;
    {
      std::lock_guard lock(mutex_);
      if (status_.has_result) previous = status_.result.value("file", "");
      status_.running = false;
      status_.has_result = true;
      status_.result = result;
    }
    // Maps older than the one before are gone; the one before may still be read.
    std::error_code ignored;
    for (const auto& entry : fs::directory_iterator(dir_, ignored)) {
      const std::string name = entry.path().filename().string();
      if (name.rfind("deviation-", 0) == 0 && name != file && name != previous) {
        fs::remove(entry.path(), ignored);
      }
    }
    spdlog::info(
        "job {}: deviation map of model version {} against {}: {} of {} core points "
        "valid, median {:.4g}, {} significant, {:.1f} s",
        job_id_, input.version, result["survey"].get<std::string>(), summary.valid,
        summary.core_points, summary.median, summary.significant, seconds);
    Publish(event_type::kInspectionFinished, {{"version", input.version},
                                              {"core_points", summary.core_points},
                                              {"valid", summary.valid},
                                              {"significant", summary.significant},
                                              {"seconds", seconds}});
  } catch (const Cancelled&) {
    fail("cancelled");
  } catch (const std::exception& error) {
    fail(error.what());
  }
}

DeviationMap InspectionJob::MapInModelFrame() const {
  const InspectionStatus status = Status();
  if (!status.has_result) {
    throw HubError(ErrorKind::kNotFound, "job " + std::to_string(job_id_) +
                                             " has no deviation map yet" +
                                             (status.running ? " (an inspection is running)" : ""));
  }
  const PointCloud deviation = ReadCloud(dir_ / status.result.at("file").get<std::string>());
  const Sim3d model_from_survey =
      SimFromJson(status.result.at("alignment").at("survey_from_model")).Inverse();
  DeviationMap map;
  map.result = status.result;
  map.points.reserve(deviation.size());
  for (const Eigen::Vector3d& p : deviation.points) map.points.push_back(model_from_survey * p);
  const auto values = [&](const char* name) {
    const ScalarField* field = FindM3c2Field(deviation, name);
    return field ? field->values
                 : std::vector<double>(deviation.size(), std::numeric_limits<double>::quiet_NaN());
  };
  map.distance = values("M3C2 distance");
  map.uncertainty = values("distance uncertainty");
  for (const double flag : values("significant change")) {
    map.significant.push_back(flag > 0.5 ? 1 : 0);
  }
  return map;
}

}  // namespace piazza::hub
