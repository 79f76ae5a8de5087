#pragma once
// The model as a phone or web page receives it, and the changes between two versions.
//
// A client polls GET /api/v1/jobs/{id}/model?since=V: when the hub still holds the wire form
// of version V it answers with what changed since V (cameras added, moved or gone; points
// added, moved, recoloured or gone), else with the whole model. Points carry their ids so a
// client can apply the changes. Positions are rounded to 1/1000 of the model unit (a
// millimetre for a model in metres), so a point "moved" when its rounded position did.
//
// Subsampling to at most N points keeps the N points with the smallest hash of their id (a
// bottom-k sample): the sample is the same for the same model, and a growing model changes
// it only where new points displace old ones, so deltas stay small.

#include <nlohmann/json.hpp>

#include <array>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <vector>

#include "core/sfm/streaming_reconstructor.h"

namespace piazza::net {

struct WirePoint {
  point3D_t id = 0;
  std::array<int64_t, 3> xyz_milli{};  // Position x 1000, rounded.
  std::array<uint8_t, 3> rgb{};
  uint32_t devices = 0;  // Distinct devices observing the point.
  bool operator==(const WirePoint& other) const = default;
};

// One version of a model in the form sent on the wire.
struct WireModel {
  uint64_t version = 0;
  size_t max_points = 0;  // The subsample it was made for (0: all points).
  size_t num_models = 0, num_frames = 0, num_points = 0;  // num_points: before subsampling.
  nlohmann::json devices = nlohmann::json::object();
  std::vector<std::pair<image_t, nlohmann::json>> cameras;  // Sorted by image id.
  std::vector<WirePoint> points;                            // Sorted by id.
};

// A calibration group as JSON: {"id", "model", "width", "height", "params"}.
nlohmann::json CameraToJson(const Camera& camera);

WireModel EncodeModel(const ModelSnapshot& snapshot, size_t max_points);

// {"version", "changed": true, "delta": false, "models", "frames", "devices", "cameras",
//  "num_points", "points": {"id", "xyz", "rgb", "devices"}}
nlohmann::json FullModelJson(const WireModel& model);

// What changed from `base` to `model`: the same keys as FullModelJson with "delta": true and
// "since", where "cameras" and "points" hold only what was added or changed, plus
// "removed_cameras" (image ids) and "removed_points" (point ids).
nlohmann::json ModelDeltaJson(const WireModel& base, const WireModel& model);

// Applies a full or delta answer to a client's copy (a full answer replaces it). Throws
// std::invalid_argument when a delta does not start at the copy's version. What a client
// does; the tests use it to check that deltas reproduce the full model.
void ApplyModelJson(nlohmann::json& copy, const nlohmann::json& answer);

// The wire forms of recent versions, per job and subsample size, so that a poll can be
// answered with a delta. Bounded: the least recently used entries go first.
class WireModelCache {
 public:
  explicit WireModelCache(size_t capacity = 16) : capacity_(capacity) {}
  // The wire form of `snapshot` (encoded once per job, version and subsample size).
  std::shared_ptr<const WireModel> Encode(int64_t job_id, const ModelSnapshot& snapshot,
                                          size_t max_points);
  // The wire form of an earlier version, if still held.
  std::shared_ptr<const WireModel> Find(int64_t job_id, uint64_t version, size_t max_points);

 private:
  std::shared_ptr<const WireModel> FindLocked(int64_t job_id, uint64_t version,
                                              size_t max_points);  // mutex_ held.
  struct Entry {
    int64_t job_id;
    std::shared_ptr<const WireModel> model;
  };
  std::mutex mutex_;
  size_t capacity_;
  std::list<Entry> entries_;  // Most recently used first.
};

}  // namespace piazza::net
