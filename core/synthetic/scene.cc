#include "core/synthetic/scene.h"

#include <algorithm>
#include <cmath>

#include "core/util/check.h"

namespace piazza::synthetic {
namespace {

Quad MakeQuad(const Eigen::Vector3d& origin, const Eigen::Vector3d& u_edge,
              const Eigen::Vector3d& v_edge, int texture, std::string name) {
  Quad quad;
  quad.origin = origin;
  quad.u_length = u_edge.norm();
  quad.v_length = v_edge.norm();
  quad.u_axis = u_edge / quad.u_length;
  quad.v_axis = v_edge / quad.v_length;
  quad.texture = texture;
  quad.name = std::move(name);
  return quad;
}

// Adds the four walls (outward normals) and the top of an axis-aligned box standing on the
// ground (z = base). `wall_textures` are used in turn; `roof_texture` for the top.
void AddBox(Scene* scene, const Eigen::Vector3d& min, const Eigen::Vector3d& max,
            const std::vector<int>& wall_textures, int roof_texture, const std::string& name) {
  const Eigen::Vector3d size = max - min;
  const Eigen::Vector3d up(0, 0, size.z());
  const Eigen::Vector3d ex(size.x(), 0, 0);
  const Eigen::Vector3d ey(0, size.y(), 0);
  auto wall = [&](int i) { return wall_textures[i % wall_textures.size()]; };
  // Front (y = min, faces -y), right (x = max, +x), back (y = max, +y), left (x = min, -x).
  scene->quads.push_back(MakeQuad(min, ex, up, wall(0), name + "/south"));
  scene->quads.push_back(MakeQuad(min + ex, ey, up, wall(1), name + "/east"));
  scene->quads.push_back(MakeQuad(min + ex + ey, -ex, up, wall(2), name + "/north"));
  scene->quads.push_back(MakeQuad(min + ey, -ey, up, wall(3), name + "/west"));
  scene->quads.push_back(MakeQuad(min + up, ex, ey, roof_texture, name + "/top"));
}

Texture MakeTexture(Pattern pattern, const Eigen::Vector3f& base, const Eigen::Vector3f& accent,
                    float cell, uint32_t seed) {
  Texture texture;
  texture.pattern = pattern;
  texture.base_color = base;
  texture.accent_color = accent;
  texture.cell_size = cell;
  texture.seed = seed;
  return texture;
}

Scene MakeBuilding(uint32_t seed) {
  Scene scene;
  scene.preset = "building";
  // 0: paving; 1-4: facades; 5: roof; 6-7: statue.
  scene.textures.push_back(MakeTexture(Pattern::kTiles, {0.62f, 0.58f, 0.52f}, {0.35f, 0.33f, 0.3f},
                                       0.6f, seed * 101 + 1));
  scene.textures.push_back(MakeTexture(Pattern::kWindows, {0.85f, 0.75f, 0.6f},
                                       {0.6f, 0.45f, 0.35f}, 0.9f, seed * 101 + 2));
  scene.textures.push_back(MakeTexture(Pattern::kStone, {0.7f, 0.68f, 0.62f}, {0.45f, 0.42f, 0.38f},
                                       0.8f, seed * 101 + 3));
  scene.textures.push_back(MakeTexture(Pattern::kWindows, {0.75f, 0.8f, 0.78f},
                                       {0.45f, 0.55f, 0.5f}, 0.85f, seed * 101 + 4));
  scene.textures.push_back(
      MakeTexture(Pattern::kStone, {0.8f, 0.62f, 0.5f}, {0.5f, 0.35f, 0.3f}, 0.7f, seed * 101 + 5));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.4f, 0.3f, 0.28f}, {0.25f, 0.2f, 0.2f},
                                       1.0f, seed * 101 + 6));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.55f, 0.6f, 0.7f}, {0.2f, 0.25f, 0.4f},
                                       0.3f, seed * 101 + 7));
  scene.textures.push_back(MakeTexture(Pattern::kStone, {0.75f, 0.72f, 0.65f}, {0.4f, 0.4f, 0.4f},
                                       0.35f, seed * 101 + 8));

  const double half_ground = 45.0;
  scene.quads.push_back(MakeQuad({-half_ground, -half_ground, 0}, {2 * half_ground, 0, 0},
                                 {0, 2 * half_ground, 0}, 0, "ground"));
  AddBox(&scene, {-6, -4, 0}, {6, 4, 9}, {1, 2, 3, 4}, 5, "building");
  AddBox(&scene, {7.5, -8.5, 0}, {9.0, -7.0, 2.2}, {6, 7}, 7, "statue");
  AddBox(&scene, {-10.0, 6.0, 0}, {-8.0, 6.6, 1.1}, {7, 6}, 6, "wall");
  scene.focus = {0, 0, 3.5};
  scene.subject_radius = std::hypot(6.0, 4.0);
  scene.size = Eigen::Vector3d(12, 8, 9).norm();
  scene.camera_height = 1.6;
  return scene;
}

Scene MakeObject(uint32_t seed) {
  Scene scene;
  scene.preset = "object";
  scene.textures.push_back(MakeTexture(Pattern::kTiles, {0.55f, 0.42f, 0.3f}, {0.35f, 0.25f, 0.18f},
                                       0.08f, seed * 101 + 1));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.8f, 0.3f, 0.25f}, {0.95f, 0.85f, 0.4f},
                                       0.12f, seed * 101 + 2));
  scene.textures.push_back(
      MakeTexture(Pattern::kStone, {0.3f, 0.5f, 0.75f}, {0.8f, 0.85f, 0.9f}, 0.1f, seed * 101 + 3));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.3f, 0.65f, 0.35f}, {0.1f, 0.2f, 0.1f},
                                       0.08f, seed * 101 + 4));
  scene.quads.push_back(MakeQuad({-2, -2, 0}, {4, 0, 0}, {0, 4, 0}, 0, "table"));
  AddBox(&scene, {-0.25, -0.18, 0}, {0.25, 0.18, 0.3}, {1, 2, 3, 2}, 3, "box");
  AddBox(&scene, {0.35, -0.35, 0}, {0.5, -0.2, 0.12}, {3, 1}, 2, "cube");
  scene.focus = {0, 0, 0.12};
  scene.subject_radius = std::hypot(0.25, 0.18);
  scene.size = Eigen::Vector3d(0.5, 0.36, 0.3).norm();
  scene.camera_height = 0.45;
  scene.sun_direction = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  return scene;
}

// Repeated structure: four identical walls (one patch of one texture), a top in faint paint
// and a plain table, so little but the walls' texture is there to match.
Scene MakeCube(uint32_t seed) {
  Scene scene;
  scene.preset = "cube";
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.62f, 0.6f, 0.57f},
                                       {0.58f, 0.56f, 0.54f}, 0.3f, seed * 101 + 1));
  scene.textures.push_back(MakeTexture(Pattern::kStone, {0.8f, 0.55f, 0.4f}, {0.3f, 0.25f, 0.3f},
                                       0.07f, seed * 101 + 2));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.7f, 0.7f, 0.72f}, {0.66f, 0.66f, 0.7f},
                                       0.2f, seed * 101 + 3));
  scene.textures[0].contrast = 0.08f;
  scene.textures[2].contrast = 0.08f;
  scene.quads.push_back(MakeQuad({-2, -2, 0}, {4, 0, 0}, {0, 4, 0}, 0, "table"));
  AddBox(&scene, {-0.2, -0.2, 0}, {0.2, 0.2, 0.3}, {1, 1, 1, 1}, 2, "cube");
  for (Quad& quad : scene.quads) quad.own_patch = quad.name == "table" || quad.name == "cube/top";
  scene.focus = {0, 0, 0.15};
  scene.subject_radius = std::hypot(0.2, 0.2);
  scene.size = Eigen::Vector3d(0.4, 0.4, 0.3).norm();
  scene.camera_height = 0.45;
  scene.sun_direction = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  return scene;
}

// Weak texture: faint paint whose two colours differ by a few per cent, on a plain table.
Scene MakeWeak(uint32_t seed) {
  Scene scene;
  scene.preset = "weak";
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.6f, 0.6f, 0.6f}, {0.58f, 0.58f, 0.58f},
                                       0.4f, seed * 101 + 1));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.82f, 0.8f, 0.76f},
                                       {0.78f, 0.76f, 0.73f}, 0.15f, seed * 101 + 2));
  scene.textures.push_back(MakeTexture(Pattern::kMottled, {0.8f, 0.8f, 0.78f},
                                       {0.76f, 0.77f, 0.75f}, 0.1f, seed * 101 + 3));
  for (Texture& texture : scene.textures) texture.contrast = 0.06f;
  scene.quads.push_back(MakeQuad({-2, -2, 0}, {4, 0, 0}, {0, 4, 0}, 0, "table"));
  AddBox(&scene, {-0.25, -0.18, 0}, {0.25, 0.18, 0.3}, {1, 2}, 2, "box");
  AddBox(&scene, {0.3, -0.3, 0}, {0.45, -0.15, 0.2}, {2, 1}, 1, "block");
  scene.focus = {0, 0, 0.12};
  scene.subject_radius = std::hypot(0.25, 0.18);
  scene.size = Eigen::Vector3d(0.5, 0.36, 0.3).norm();
  scene.camera_height = 0.45;
  scene.sun_direction = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  return scene;
}

}  // namespace

std::vector<std::string> ScenePresets() { return {"building", "object", "cube", "weak"}; }

Scene MakeScene(const std::string& preset, uint32_t seed) {
  Scene scene;
  if (preset == "building") {
    scene = MakeBuilding(seed);
  } else if (preset == "object") {
    scene = MakeObject(seed);
  } else if (preset == "cube") {
    scene = MakeCube(seed);
  } else if (preset == "weak") {
    scene = MakeWeak(seed);
  } else {
    PZ_CHECK(false) << "unknown scene preset '" << preset
                    << "' (expected building, object, cube or weak)";
  }
  scene.sun_direction.normalize();
  // Each face its own patch of its material, far apart in texture space (tens of texture
  // cells), so no two faces repeat each other exactly.
  for (size_t i = 0; i < scene.quads.size(); ++i) {
    if (!scene.quads[i].own_patch) continue;
    const double k = static_cast<double>(i);
    scene.quads[i].texture_offset = Eigen::Vector2d(37.0 * k, 23.0 * k) * scene.size / 15.0;
  }
  return scene;
}

std::optional<RayHit> Scene::Intersect(const Eigen::Vector3d& origin,
                                       const Eigen::Vector3d& direction,
                                       double min_distance) const {
  std::optional<RayHit> best;
  for (size_t i = 0; i < quads.size(); ++i) {
    const Quad& quad = quads[i];
    const Eigen::Vector3d normal = quad.Normal();
    const double denom = normal.dot(direction);
    if (denom >= -1e-12) continue;  // Back-facing or parallel: quads are one-sided.
    const double distance = normal.dot(quad.origin - origin) / denom;
    if (distance <= min_distance || (best && distance >= best->distance)) continue;
    const Eigen::Vector3d local = origin + distance * direction - quad.origin;
    const double s = local.dot(quad.u_axis);
    const double t = local.dot(quad.v_axis);
    if (s < 0 || t < 0 || s > quad.u_length || t > quad.v_length) continue;
    best = RayHit{distance, static_cast<int>(i), s, t};
  }
  return best;
}

Eigen::Vector3d Scene::HitPoint(const RayHit& hit) const {
  const Quad& quad = quads[hit.quad];
  return quad.origin + hit.s * quad.u_axis + hit.t * quad.v_axis;
}

bool Scene::IsLit(const Eigen::Vector3d& point) const {
  // Shadow rays test every quad from both sides: a closed box shadows with its far walls too.
  for (const Quad& quad : quads) {
    const Eigen::Vector3d normal = quad.Normal();
    const double denom = normal.dot(sun_direction);
    if (std::abs(denom) < 1e-12) continue;
    const double distance = normal.dot(quad.origin - point) / denom;
    if (distance <= 1e-6 * (1.0 + size)) continue;
    const Eigen::Vector3d local = point + distance * sun_direction - quad.origin;
    const double s = local.dot(quad.u_axis);
    const double t = local.dot(quad.v_axis);
    if (s >= 0 && t >= 0 && s <= quad.u_length && t <= quad.v_length) return false;
  }
  return true;
}

Eigen::Vector3f Scene::Albedo(int quad, double s, double t, double footprint) const {
  const Quad& face = quads[quad];
  return textures[face.texture].Evaluate(s + face.texture_offset.x(), t + face.texture_offset.y(),
                                         footprint);
}

Eigen::Vector3f Scene::Shade(const RayHit& hit, double footprint) const {
  const Quad& quad = quads[hit.quad];
  const Eigen::Vector3f albedo = Albedo(hit.quad, hit.s, hit.t, footprint);
  const double cos_sun = std::max(0.0, quad.Normal().dot(sun_direction));
  const double sun = cos_sun > 0 && IsLit(HitPoint(hit)) ? cos_sun : 0.0;
  const float light = static_cast<float>(0.4 + 0.7 * sun);
  return albedo * light;
}

PointCloud Scene::SampleSurface(double spacing, double max_range) const {
  PZ_CHECK_GT(spacing, 0.0);
  PointCloud cloud;
  for (size_t q = 0; q < quads.size(); ++q) {
    const Quad& quad = quads[q];
    const Eigen::Vector3d normal = quad.Normal();
    for (double t = 0.5 * spacing; t < quad.v_length; t += spacing) {
      for (double s = 0.5 * spacing; s < quad.u_length; s += spacing) {
        const Eigen::Vector3d point = quad.origin + s * quad.u_axis + t * quad.v_axis;
        if ((point - focus).head<2>().norm() > max_range) continue;
        const Eigen::Vector3f color = Albedo(static_cast<int>(q), s, t, 0.0);
        cloud.points.push_back(point);
        cloud.normals.push_back(normal.cast<float>());
        cloud.colors.push_back({static_cast<uint8_t>(std::lround(255.0f * color.x())),
                                static_cast<uint8_t>(std::lround(255.0f * color.y())),
                                static_cast<uint8_t>(std::lround(255.0f * color.z()))});
      }
    }
  }
  return cloud;
}

}  // namespace piazza::synthetic
