#pragma once
// What each depth map of a dense workspace was computed from, so a rerun on a model that
// has moved on (more frames, another bundle adjustment) recomputes only the maps whose
// inputs really changed.
//
// A view's geometry is its pose and its original camera (model, size, parameters, so a
// change of distortion counts) plus a typical scene depth. Two geometries of a view differ
// by the largest shift, in dense-image pixels, of a 3x3 grid of its pixels back-projected
// at that depth with one geometry and projected with the other: one figure for changes of
// rotation, translation, focal length and distortion alike. A map is kept while the view
// and its sources have moved less than a tolerance (default 1 px) from the geometry the
// map was computed with.
//
// The record file (stereo/piazza-views.json) holds per view the geometry seen at the last
// run and, per pass, what its maps on disk were computed from: a token naming that
// computation, the geometries of the view and of each source as they were then, and the
// tokens of the maps it read (the geometric pass reads the photometric maps, filtering the
// raw geometric ones). A map is reused only when its files are whole, its sources are the
// same views, the view and every source are still within the tolerance of the geometry used
// then (so a kept map is never more than the tolerance off), and the maps it read are still
// the ones on disk (same tokens). Options that change wipe every map.

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"
#include "core/scene/reconstruction.h"

namespace piazza::dense {

struct ViewGeometry {
  Rigid3d cam_from_world;
  Camera camera;             // The original (distorted) camera of the view.
  double depth = 0.0;        // Typical depth of the scene in the view (model units).
  double dense_scale = 1.0;  // Dense-image pixels per original pixel.
};

// The geometry of a registered image of `model`: depth is the 10th percentile of the depths
// of the sparse points it observes (near points move most under a translation); 0 when it
// observes none.
ViewGeometry GeometryOf(const Reconstruction& model, const Image& image, double dense_scale);

// Largest shift in dense-image pixels between the two geometries (see above); +infinity
// when they cannot be compared (other image size or camera model, no depth, a grid point
// behind the camera).
double PixelShift(const ViewGeometry& from, const ViewGeometry& to);

// What one pass's maps of a view were computed from.
struct MapRecord {
  std::string token;  // Names this computation; "" = no map on disk.
  std::vector<std::pair<std::string, ViewGeometry>> used;  // The view first, then its sources.
  std::vector<std::string> inputs;                         // Tokens of the maps it read, in order.
};

struct ViewRecord {
  std::optional<ViewGeometry> seen;  // At the last run.
  MapRecord photometric, raw, filtered;
};

struct ViewRecords {
  std::string options;  // Stamp of the options the maps were computed with.
  std::map<std::string, ViewRecord> views;
};

// Reads the records; empty records when the file is missing or damaged (a damaged file is
// logged: every map is then recomputed, which is safe).
ViewRecords ReadViewRecords(const std::filesystem::path& path);
// Writes atomically. Throws IoError.
void WriteViewRecords(const std::filesystem::path& path, const ViewRecords& records);

// 64-bit FNV-1a of `text`, as 16 hex digits.
std::string Stamp(const std::string& text);
// A token no earlier computation had: time, process and a counter, hashed.
std::string NewToken();

}  // namespace piazza::dense
