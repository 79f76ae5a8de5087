#pragma once
// Inspection of a job against a reference survey on the hub (POST /jobs/{id}/survey, then
// POST /jobs/{id}/inspection): the job's cloud (dense, or the sparse points) is aligned to
// the survey by ICP with scale, then M3C2 distances are computed on core points of the
// survey, the result kept as JOB_DIR/inspection/deviation-<time>.ply (survey coordinates,
// CloudCompare's field names) with the alignment and a summary in result.json, written
// after the cloud. One run at a time per job on its own thread; progress as events.
//
// A fit that cannot be verified (ICP not converged, scale at a bound, too little overlap)
// gives no deviation map: the run fails with the reason, and the previous map stays.

#include <nlohmann/json.hpp>

#include <Eigen/Core>

#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/hub/events.h"
#include "core/scene/point_cloud.h"
#include "core/util/progress.h"

namespace piazza::hub {

struct SurveyInfo {
  bool present = false;
  std::string name;  // As uploaded, e.g. "site.las".
  size_t points = 0;
  std::vector<std::string> fields;  // Scalar fields the survey carries.
  double uploaded = 0.0;            // Unix seconds.
};

// What to compare and how. Sizes are in the survey's units (usually metres); 0 = chosen
// from the point spacing of both clouds (docs/architecture.md, "Inspection against a survey").
struct InspectionRequest {
  std::string source = "dense";  // "dense" or "sparse": which of the job's clouds.
  double normal_radius = 0.0;
  double cylinder_radius = 0.0;
  double cylinder_half_length = 0.0;
  double core_spacing = 0.0;
  double overlap = 1.0;  // Share of the job's cloud expected on the survey (trimmed ICP).
  double registration_error = 0.0;
  bool median = false;
  size_t max_core_points = 100000;  // The automatic core spacing grows until under this.
  // Optional coarse fit: pairs of (job cloud point, survey point), at least 3.
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> pairs;
  void Check() const;  // HubError(kBadRequest) naming the bad value.
};
// Reads a request from a JSON object (the API's body); HubError(kBadRequest) on bad fields.
InspectionRequest InspectionRequestFromJson(const nlohmann::json& body);

// The job's cloud to compare, in the model's frame, with the camera centres (normals are
// oriented towards the nearest camera) and the model version it comes from.
struct InspectionInput {
  PointCloud cloud;
  std::vector<Eigen::Vector3d> sensors;
  uint64_t version = 0;
};

struct InspectionStatus {
  bool running = false;
  std::string stage;  // Of the run going on.
  size_t done = 0, total = 0;
  bool has_result = false;
  std::string error;  // Why the last run failed or was refused; empty after a success.
  SurveyInfo survey;
  nlohmann::json result;  // Of the last finished run (see result.json); null when none.
};

// The deviation map in the job model's frame, for the viewer (three.js draws in float: the
// model frame is small, a survey's georeferenced frame is not).
struct DeviationMap {
  std::vector<Eigen::Vector3d> points;
  std::vector<double> distance, uncertainty;  // NaN where M3C2 gave none.
  std::vector<uint8_t> significant;
  nlohmann::json result;
};

class InspectionJob {
 public:
  InspectionJob(EventBus& events, row_t job_id, const std::filesystem::path& job_dir);
  ~InspectionJob();  // Cancels a run going on and waits for it.
  InspectionJob(const InspectionJob&) = delete;
  InspectionJob& operator=(const InspectionJob&) = delete;

  // Stores an uploaded survey (replacing the previous one) after reading it whole:
  // HubError(kUnprocessable) with the reader's message for a file Piazza cannot read (LAZ,
  // E57, a damaged LAS, NaN coordinates, an empty cloud), kConflict while a run goes on.
  SurveyInfo SetSurvey(const std::string& file_name, std::string_view bytes);
  // Starts a run; kConflict when one is going on, kNotFound without a survey.
  void Start(InspectionInput input, InspectionRequest request);
  void Cancel();
  InspectionStatus Status() const;
  // The last finished map (JOB_DIR/inspection/deviation-<time>.ply); empty when none.
  std::filesystem::path DeviationPath() const;
  // kNotFound when there is no finished map.
  DeviationMap MapInModelFrame() const;

 private:
  void Run(const InspectionInput& input, const InspectionRequest& request);
  void Publish(const char* type, nlohmann::json data);
  std::optional<std::filesystem::path> SurveyPath() const;

  EventBus& events_;
  const row_t job_id_;
  const std::filesystem::path dir_;  // JOB_DIR/inspection
  std::mutex upload_mutex_;          // One survey upload at a time.
  mutable std::mutex mutex_;
  InspectionStatus status_;
  CancelToken cancel_;
  std::thread thread_;
};

}  // namespace piazza::hub
