#include "core/synthetic/texture.h"

#include <algorithm>
#include <array>
#include <cmath>

namespace piazza::synthetic {
namespace {

float Smooth(float x) { return x * x * (3.0f - 2.0f * x); }

// Weight of detail of spatial frequency `frequency` (cycles per metre) when one pixel covers
// `footprint` metres: 1 below a quarter cycle per pixel, 0 from half a cycle (Nyquist) on.
float BandWeight(double frequency, double footprint) {
  const double cycles_per_pixel = frequency * footprint;
  return static_cast<float>(std::clamp((0.5 - cycles_per_pixel) / 0.25, 0.0, 1.0));
}

// A soft step from 0 to 1 across `edge` at a width of about one pixel: anti-aliased edges.
float SoftStep(double distance, double footprint) {
  const double width = std::max(footprint, 1e-6);
  return static_cast<float>(std::clamp(0.5 + distance / width, 0.0, 1.0));
}

uint32_t CellIndex(double x) { return static_cast<uint32_t>(static_cast<int64_t>(std::floor(x))); }

// Sparse round spots (dirt, chips, rivets) of random size and contrast, at most one per
// square cell of `cell` metres and never crossing its border: distinct blobs for detectors.
// Returns a multiplicative tone around 1.
float Spots(double s, double t, double cell, double footprint, uint32_t seed) {
  if (BandWeight(2.0 / cell, footprint) <= 0.0f) return 1.0f;  // Spots would be sub-pixel.
  const double cs = std::floor(s / cell);
  const double ct = std::floor(t / cell);
  const uint32_t id = Hash(CellIndex(cs), CellIndex(ct), 31, seed);
  if (HashUnit(id, 1, 0, seed) > 0.45f) return 1.0f;
  const double radius = cell * (0.12 + 0.25 * HashUnit(id, 2, 0, seed));
  const double cx =
      (cs + 0.5) * cell + (cell * 0.5 - radius) * (2.0 * HashUnit(id, 3, 0, seed) - 1.0);
  const double cy =
      (ct + 0.5) * cell + (cell * 0.5 - radius) * (2.0 * HashUnit(id, 4, 0, seed) - 1.0);
  const float inside = SoftStep(radius - std::hypot(s - cx, t - cy), footprint);
  const float contrast = 0.55f * (2.0f * HashUnit(id, 5, 0, seed) - 1.0f);
  return 1.0f + BandWeight(2.0 / cell, footprint) * contrast * inside;
}

}  // namespace

uint32_t Hash(uint32_t a, uint32_t b, uint32_t c, uint32_t seed) {
  // Multiplicative combination of the inputs, then MurmurHash3's 32-bit finaliser.
  uint32_t h = seed ^ (a * 0x8da6b343u) ^ (b * 0xd8163841u) ^ (c * 0xcb1ab31fu);
  h ^= h >> 16;
  h *= 0x85ebca6bu;
  h ^= h >> 13;
  h *= 0xc2b2ae35u;
  h ^= h >> 16;
  return h;
}

float HashUnit(uint32_t a, uint32_t b, uint32_t c, uint32_t seed) {
  return static_cast<float>(Hash(a, b, c, seed) >> 8) * (1.0f / 16777216.0f);
}

float ValueNoise(double x, double y, uint32_t seed) {
  const double fx = std::floor(x);
  const double fy = std::floor(y);
  const uint32_t ix = CellIndex(fx);
  const uint32_t iy = CellIndex(fy);
  const float tx = Smooth(static_cast<float>(x - fx));
  const float ty = Smooth(static_cast<float>(y - fy));
  auto lattice = [&](uint32_t dx, uint32_t dy) {
    return 2.0f * HashUnit(ix + dx, iy + dy, 0x51u, seed) - 1.0f;
  };
  const float a = lattice(0, 0) + tx * (lattice(1, 0) - lattice(0, 0));
  const float b = lattice(0, 1) + tx * (lattice(1, 1) - lattice(0, 1));
  return a + ty * (b - a);
}

float FractalNoise(double x, double y, double wavelength, int octaves, double footprint,
                   uint32_t seed, float gain) {
  // Each octave is rotated and offset so the lattices of different octaves do not align.
  struct OctaveFrame {
    double cos_a, sin_a, offset_u, offset_v;
  };
  static const std::array<OctaveFrame, 16> kFrames = [] {
    std::array<OctaveFrame, 16> frames{};
    for (int i = 0; i < 16; ++i) {
      const double angle = 0.9 * i + 0.3;
      frames[i] = {std::cos(angle), std::sin(angle), 17.3 * i, -9.1 * i};
    }
    return frames;
  }();
  float sum = 0.0f;
  float amplitude = 1.0f;
  float norm = 0.0f;
  double frequency = 1.0 / wavelength;
  for (int octave = 0; octave < std::min(octaves, 16); ++octave) {
    const float weight = BandWeight(frequency, footprint);
    if (weight <= 0.0f) break;
    const OctaveFrame& f = kFrames[octave];
    const double u = (f.cos_a * x - f.sin_a * y) * frequency + f.offset_u;
    const double v = (f.sin_a * x + f.cos_a * y) * frequency + f.offset_v;
    sum += weight * amplitude * ValueNoise(u, v, seed + 7919u * static_cast<uint32_t>(octave));
    norm += amplitude;
    amplitude *= gain;
    frequency *= 2.0;
  }
  return norm > 0.0f ? sum / norm * 1.6f : 0.0f;
}

Eigen::Vector3f Texture::Evaluate(double s, double t, double footprint) const {
  const double cell = cell_size;
  // Multi-scale grain common to every pattern: from a cell down to millimetres.
  const float grain = FractalNoise(s, t, cell, 9, footprint, seed, 0.72f);
  const float stains = FractalNoise(s, t, 4.0 * cell, 3, footprint, seed ^ 0xabcdu);
  float mix = std::clamp(0.5f + 0.45f * grain, 0.0f, 1.0f);
  float tone = (1.0f + 0.25f * stains) * (1.0f + 0.5f * grain) *
               Spots(s, t, 0.3 * cell, footprint, seed) *
               Spots(s, t, 0.07 * cell, footprint, seed ^ 0x9e37u);

  switch (pattern) {
    case Pattern::kStone: {
      // Courses of blocks of varying length, each course offset; mortar joints between.
      const double course_height = 0.5 * cell;
      const double row = std::floor(t / course_height);
      const uint32_t row_id = CellIndex(row);
      const double offset = HashUnit(row_id, 1, 2, seed) * cell;
      const double block_length = cell * (0.8 + 0.6 * HashUnit(row_id, 3, 4, seed));
      const double column = std::floor((s + offset) / block_length);
      const uint32_t block_id = Hash(row_id, CellIndex(column), 5, seed);
      const double ds = (s + offset) / block_length - column;
      const double dt = t / course_height - row;
      const double joint = 0.04;
      const double edge_distance = std::min({ds * block_length, (1.0 - ds) * block_length,
                                             dt * course_height, (1.0 - dt) * course_height}) -
                                   joint * cell * 0.5;
      const float inside = SoftStep(edge_distance, footprint) * 1.0f;
      const float block_tone = 0.75f + 0.5f * HashUnit(block_id, 6, 7, seed);
      const float mortar_weight = BandWeight(1.0 / (joint * cell), footprint * 0.25);
      tone *= (1.0f - mortar_weight) * block_tone +
              mortar_weight * (inside * block_tone + (1.0f - inside) * 0.45f);
      break;
    }
    case Pattern::kTiles: {
      const double us = s / cell;
      const double vt = t / cell;
      const double cs = std::floor(us);
      const double ct = std::floor(vt);
      const uint32_t tile_id = Hash(CellIndex(cs), CellIndex(ct), 11, seed);
      const double edge_distance =
          cell * std::min({us - cs, 1.0 - (us - cs), vt - ct, 1.0 - (vt - ct)}) - 0.02 * cell;
      const float inside = SoftStep(edge_distance, footprint);
      const float tile_tone = 0.7f + 0.6f * HashUnit(tile_id, 12, 13, seed);
      const float joint_weight = BandWeight(1.0 / (0.04 * cell), footprint * 0.25);
      tone *= (1.0f - joint_weight) * tile_tone +
              joint_weight * (inside * tile_tone + (1.0f - inside) * 0.35f);
      // A few tiles carry a distinct mark (a dark spot): strong, unique corners and blobs.
      if (HashUnit(tile_id, 14, 15, seed) < 0.25f) {
        const double px = cs + 0.2 + 0.6 * HashUnit(tile_id, 16, 17, seed);
        const double py = ct + 0.2 + 0.6 * HashUnit(tile_id, 18, 19, seed);
        const double r = cell * std::hypot(us - px, vt - py);
        tone *= 1.0f - 0.6f * SoftStep(0.12 * cell - r, footprint);
      }
      break;
    }
    case Pattern::kWindows: {
      const double spacing_s = 2.0 * cell;
      const double spacing_t = 2.6 * cell;
      const double cs = std::floor(s / spacing_s);
      const double ct = std::floor(t / spacing_t);
      const uint32_t window_id = Hash(CellIndex(cs), CellIndex(ct), 21, seed);
      const double ls = s / spacing_s - cs;
      const double lt = t / spacing_t - ct;
      // Window opening occupies the middle of the cell; lower storey cells may be doors.
      const double half_w = 0.22 + 0.06 * HashUnit(window_id, 22, 23, seed);
      const double half_h = 0.28;
      const double inside_distance =
          std::min(half_w - std::abs(ls - 0.5), half_h - std::abs(lt - 0.55)) *
          std::min(spacing_s, spacing_t);
      const float in_window = SoftStep(inside_distance, footprint);
      const float in_frame = SoftStep(inside_distance + 0.06 * cell, footprint);
      const float glass = 0.18f + 0.25f * HashUnit(window_id, 24, 25, seed) +
                          0.1f * FractalNoise(s, t, 0.3 * cell, 4, footprint, window_id);
      const float frame = 0.95f;
      const float wall = tone;
      tone = wall * (1.0f - in_frame) + frame * (in_frame - in_window) + glass * in_window;
      mix *= 1.0f - 0.7f * in_window;
      break;
    }
    case Pattern::kMottled: {
      const float speckle = FractalNoise(s, t, 0.15 * cell, 5, footprint, seed ^ 0x5555u);
      tone *= 0.8f + 0.4f * std::clamp(speckle * 1.5f, -1.0f, 1.0f);
      mix = std::clamp(mix + 0.4f * speckle, 0.0f, 1.0f);
      break;
    }
  }
  tone = 1.0f + contrast * (tone - 1.0f);
  const Eigen::Vector3f color = (1.0f - mix) * base_color + mix * accent_color;
  return (tone * color).cwiseMax(0.0f).cwiseMin(1.0f);
}

}  // namespace piazza::synthetic
