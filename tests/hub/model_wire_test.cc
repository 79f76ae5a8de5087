// The model a phone polls: deltas between versions reproduce the full model exactly, stay
// small when little changed, and the point sample is stable as the model grows.

#include <gtest/gtest.h>

#include <random>

#include "net/model_wire.h"

namespace piazza {
namespace {

using nlohmann::json;

ModelSnapshot::CameraView MakeCamera(image_t id, double x) {
  ModelSnapshot::CameraView view;
  view.image_id = id;
  view.name = "frame" + std::to_string(id) + ".jpg";
  view.device_id = 1 + id % 3;
  view.session_id = 1;
  view.cam_from_world.rotation = Eigen::Quaterniond::Identity();
  view.cam_from_world.translation = Eigen::Vector3d(x, 0, 0);
  view.camera = Camera::Create(1, CameraModelId::kSimpleRadial, 1000, 640, 480);
  return view;
}

ModelSnapshot::PointView MakePoint(point3D_t id, const Eigen::Vector3d& xyz) {
  ModelSnapshot::PointView view;
  view.id = id;
  view.xyz = xyz;
  view.color = {static_cast<uint8_t>(id % 256), 10, 20};
  view.devices = {1, 2};
  view.track_length = 2;
  view.error = 0.5f;
  return view;
}

ModelSnapshot Scene(uint64_t version, size_t num_points, size_t num_cameras) {
  ModelSnapshot snapshot;
  snapshot.version = version;
  snapshot.num_models = 1;
  snapshot.num_frames = num_cameras;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> coordinate(-10, 10);
  for (size_t i = 0; i < num_points; ++i) {
    const Eigen::Vector3d xyz(coordinate(rng), coordinate(rng), coordinate(rng));
    snapshot.points.push_back(MakePoint(3 * i + 1, xyz));
  }
  for (size_t i = 0; i < num_cameras; ++i) snapshot.cameras.push_back(MakeCamera(i + 1, 0.1 * i));
  return snapshot;
}

TEST(ModelWireTest, ADeltaAppliedToTheOldModelGivesTheNewOne) {
  const ModelSnapshot a = Scene(4, 5000, 20);
  ModelSnapshot b = a;
  b.version = 9;
  b.num_frames = 22;
  b.points.erase(b.points.begin() + 100, b.points.begin() + 150);      // 50 removed.
  for (size_t i = 0; i < 30; ++i) b.points[1000 + i].xyz.x() += 0.01;  // 30 moved by 10 mm.
  b.points[2000].xyz.y() += 0.0001;                                    // Below the rounding.
  b.points[3000].color = {1, 2, 3};                                    // Recoloured.
  b.points[3001].devices.push_back(3);                                 // Seen by one more.
  for (point3D_t id = 100000; id < 100040; ++id) b.points.push_back(MakePoint(id, {1, 2, 3}));
  b.cameras.erase(b.cameras.begin() + 3);             // Left the model.
  b.cameras[5].cam_from_world.translation.y() = 0.5;  // Moved.
  b.cameras.push_back(MakeCamera(21, 3.0));           // New.
  b.cameras.push_back(MakeCamera(22, 3.1));

  const net::WireModel wire_a = net::EncodeModel(a, 0);
  const net::WireModel wire_b = net::EncodeModel(b, 0);
  const json delta = net::ModelDeltaJson(wire_a, wire_b);
  EXPECT_TRUE(delta["delta"].get<bool>());
  EXPECT_EQ(delta["since"], 4);
  EXPECT_EQ(delta["version"], 9);
  EXPECT_EQ(delta["removed_points"].size(), 50u);
  EXPECT_EQ(delta["points"]["id"].size(), 30u + 1 + 1 + 40);
  EXPECT_EQ(delta["points"]["xyz"].size(), 3 * delta["points"]["id"].size());
  EXPECT_EQ(delta["removed_cameras"], json::array({4}));
  EXPECT_EQ(delta["cameras"].size(), 3u);
  EXPECT_EQ(delta["num_points"], b.points.size());

  json copy = net::FullModelJson(wire_a);
  EXPECT_FALSE(copy["delta"].get<bool>());
  EXPECT_EQ(copy["points"]["id"].size(), 5000u);
  net::ApplyModelJson(copy, delta);
  EXPECT_EQ(copy, net::FullModelJson(wire_b));

  // Small changes give a small answer: here under 3 % of the full model's bytes.
  const size_t full_bytes = net::FullModelJson(wire_b).dump().size();
  const size_t delta_bytes = delta.dump().size();
  EXPECT_LT(delta_bytes, full_bytes * 3 / 100) << delta_bytes << " of " << full_bytes;

  // A delta from another version is refused, not applied wrongly.
  json stale = net::FullModelJson(wire_b);
  EXPECT_THROW(net::ApplyModelJson(stale, delta), std::invalid_argument);
}

TEST(ModelWireTest, TheSampleIsBoundedAndStableAsTheModelGrows) {
  const ModelSnapshot a = Scene(1, 20000, 5);
  ModelSnapshot b = Scene(2, 22000, 5);  // The same first 20 000 points, 2 000 more.
  const net::WireModel wire_a = net::EncodeModel(a, 1000);
  const net::WireModel wire_b = net::EncodeModel(b, 1000);
  EXPECT_EQ(wire_a.points.size(), 1000u);
  EXPECT_EQ(wire_b.points.size(), 1000u);
  EXPECT_EQ(wire_b.num_points, 22000u);
  // Growing by 10 % replaces about 1000 x 2000 / 22000 = 91 sample points, not the sample.
  const json delta = net::ModelDeltaJson(wire_a, wire_b);
  const size_t replaced = delta["removed_points"].size();
  EXPECT_EQ(delta["points"]["id"].size(), replaced);
  EXPECT_GT(replaced, 40u);
  EXPECT_LT(replaced, 160u);
  json copy = net::FullModelJson(wire_a);
  net::ApplyModelJson(copy, delta);
  EXPECT_EQ(copy, net::FullModelJson(wire_b));
  // The same model gives the same sample.
  EXPECT_EQ(net::FullModelJson(net::EncodeModel(a, 1000)), net::FullModelJson(wire_a));
}

TEST(ModelWireTest, TheCacheKeepsRecentVersionsPerJobAndSampleSize) {
  net::WireModelCache cache(3);
  const ModelSnapshot v1 = Scene(1, 100, 2), v2 = Scene(2, 120, 2);
  EXPECT_EQ(cache.Find(1, 1, 0), nullptr);
  const auto first = cache.Encode(1, v1, 0);
  EXPECT_EQ(cache.Encode(1, v1, 0), first);  // Encoded once.
  EXPECT_EQ(cache.Find(1, 1, 0), first);
  EXPECT_EQ(cache.Find(2, 1, 0), nullptr);   // Another job.
  EXPECT_EQ(cache.Find(1, 1, 50), nullptr);  // Another sample size.
  cache.Encode(1, v2, 0);
  cache.Encode(2, v1, 0);
  cache.Encode(2, v2, 0);  // Four entries in a cache of three: the oldest went.
  EXPECT_EQ(cache.Find(1, 1, 0), nullptr);
  EXPECT_NE(cache.Find(1, 2, 0), nullptr);
}

}  // namespace
}  // namespace piazza
