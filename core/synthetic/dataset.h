#pragma once
// A synthetic dataset: a scene, virtual phones filming it, and the true model (cameras,
// poses, and true 3D points with their exact projections as keypoints). Written to disk as
// images, depth maps, a COLMAP model of the truth and the true surface as PLY.

#include <filesystem>
#include <string>
#include <vector>

#include "core/scene/reconstruction.h"
#include "core/synthetic/phones.h"
#include "core/synthetic/renderer.h"
#include "core/synthetic/scene.h"
#include "core/util/progress.h"

namespace piazza::synthetic {

struct SyntheticOptions {
  std::string preset = "building";  // See ScenePresets().
  uint32_t seed = 1;                // Seeds the scene textures, phones and truth points.
  PhoneOptions phones;              // phones.seed is derived from `seed`.
  RenderOptions render;
  int num_truth_points = 4000;   // Surface samples tried as true 3D points.
  bool write_depth = true;       // depth/<name>.bin (COLMAP depth-map layout).
  bool write_blurred = false;    // blurred/<name>: a motion-blurred copy of each frame.
  double surface_spacing = 0.0;  // Metres between true surface samples; 0 = size / 200.
  int jpeg_quality = 95;
  bool Check() const;
};

// One frame of the dataset, in capture order per phone.
struct SyntheticFrame {
  image_t image_id = kInvalidImageId;
  int phone = 0;     // Index into SyntheticDataset::phones.
  int index = 0;     // Frame index along the phone's trajectory.
  std::string name;  // "phone<k>/frame_<nnnn>.jpg"
};

struct SyntheticDataset {
  SyntheticOptions options;
  Scene scene;
  std::vector<VirtualPhone> phones;
  std::vector<SyntheticFrame> frames;
  // One camera and one device per phone, every frame registered at its true pose, true
  // points observed where they are visible (no occlusion, inside the image) in >= 2 frames.
  Reconstruction truth;
};

// Builds the dataset in memory (no rendering). Throws CheckError for invalid options.
SyntheticDataset MakeSyntheticDataset(const SyntheticOptions& options);

struct WriteSummary {
  size_t num_frames = 0;
  size_t num_surface_points = 0;
  double render_seconds = 0.0;
};

// Renders every frame and writes, under `dir`: images/<name> (JPEG), depth/<name>.bin,
// blurred/<name> (if asked), sparse/ (the truth as a COLMAP binary model with provenance),
// surface.ply (true surface samples with normals and colours), frames.csv (name, device,
// capture time, gravity in the camera frame) and scene.json. Reports progress per frame
// and honours cancellation between frames.
WriteSummary WriteSyntheticDataset(const SyntheticDataset& dataset,
                                   const std::filesystem::path& dir, const Progress& progress = {});

// The demo scene (the default options: three phones filming a building) in `dir`, rendered
// unless `dir` already holds it (scene.json and the true model). True when it was rendered.
bool EnsureDemoScene(const std::filesystem::path& dir, const Progress& progress = {});

// COLMAP's depth-map layout: "width&height&1&" followed by row-major float32.
void WriteDepthMap(const std::filesystem::path& path, const cv::Mat& depth);
cv::Mat ReadDepthMap(const std::filesystem::path& path);

}  // namespace piazza::synthetic
