#pragma once
// A synthetic scene of textured planar rectangles (ground, building facades and roof, an
// object on the ground) with a sun, for rendering test images with known truth. World
// frame: metres, +Z up.

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <optional>
#include <string>
#include <vector>

#include "core/scene/point_cloud.h"
#include "core/synthetic/texture.h"

namespace piazza::synthetic {

// The rectangle origin + s * u_axis + t * v_axis for s in [0, u_length], t in
// [0, v_length] (u_axis, v_axis orthonormal); faces towards normal = u_axis x v_axis.
struct Quad {
  Eigen::Vector3d origin;
  Eigen::Vector3d u_axis;
  Eigen::Vector3d v_axis;
  double u_length = 1.0;
  double v_length = 1.0;
  int texture = 0;  // Index into Scene::textures.
  // Where the face's (s, t) origin lies in its texture: faces sharing a material show
  // different patches of it, as two walls of the same brick do. Without it, they would be
  // exact copies of each other (doppelgangers no two-view check can tell apart).
  Eigen::Vector2d texture_offset = Eigen::Vector2d::Zero();
  // False for faces meant to be exact copies of each other (the repeated-structure presets):
  // MakeScene then leaves their texture_offset at zero.
  bool own_patch = true;
  std::string name;

  Eigen::Vector3d Normal() const { return u_axis.cross(v_axis); }
  double Area() const { return u_length * v_length; }
};

struct RayHit {
  double distance = 0.0;  // Along the unit ray, metres.
  int quad = -1;
  double s = 0.0;  // Surface coordinates on the quad, metres.
  double t = 0.0;
};

struct Scene {
  std::string preset;
  std::vector<Quad> quads;
  std::vector<Texture> textures;
  Eigen::Vector3d sun_direction{0.4, -0.3, 0.87};  // Unit vector towards the sun.
  Eigen::Vector3d focus{0, 0, 0};                  // Point the virtual phones look at, metres.
  double subject_radius = 1.0;  // Radius of the subject (building or object), metres.
  double size = 1.0;            // Extent used for relative errors, metres (subject diagonal).
  double camera_height = 1.6;   // Eye height of the virtual phones, metres.

  // Nearest hit of the ray origin + d * direction (direction unit length), d > min_distance.
  std::optional<RayHit> Intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                                  double min_distance = 1e-6) const;
  // True if `point` (on a surface) is lit by the sun, i.e. not in a cast shadow.
  bool IsLit(const Eigen::Vector3d& point) const;
  // Shaded RGB in [0, 1] of a hit (sun with cast shadows plus sky light); `footprint` as in
  // Texture::Evaluate. View-independent, so a surface point has one colour in every view.
  Eigen::Vector3f Shade(const RayHit& hit, double footprint) const;
  // Unshaded RGB in [0, 1] of quad `quad` at face coordinates (s, t).
  Eigen::Vector3f Albedo(int quad, double s, double t, double footprint) const;
  Eigen::Vector3d HitPoint(const RayHit& hit) const;

  // True surface samples on a grid of `spacing` metres on every quad within `max_range`
  // metres (horizontally) of the focus, with normals and colours (at full detail).
  PointCloud SampleSurface(double spacing, double max_range) const;
};

// Preset names: "building" (a 12 x 8 x 9 m building with a statue, on a paved square;
// phones at about 20 m), "object" (a 0.5 m box with a smaller box on a table top; phones
// at about 1.2 m), and two hard cases of the object's size: "cube" (a cube whose four walls
// are exact copies of each other, on a plain table: repeated structure a turn of 90 degrees
// maps onto itself) and "weak" (two boxes in faint, low-contrast
// paint on a plain table: few and weak features, as a plaster cast on a turntable).
// Deterministic from `seed`. Throws CheckError for an unknown preset.
Scene MakeScene(const std::string& preset, uint32_t seed);
std::vector<std::string> ScenePresets();

}  // namespace piazza::synthetic
