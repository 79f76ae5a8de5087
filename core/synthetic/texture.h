#pragma once
// Procedural surface textures for synthetic scenes: deterministic from a seed, defined in
// metric surface coordinates (so a surface point looks the same from every view), rich at
// many scales for SIFT (blobs) and ORB (corners), and band-limited by the pixel footprint
// so distant surfaces do not alias.

#include <Eigen/Core>

#include <cstdint>

namespace piazza::synthetic {

enum class Pattern {
  kStone,    // Irregular stone blocks with mortar joints and multi-scale grain (facades).
  kTiles,    // Paving tiles with per-tile tone and grain (ground).
  kWindows,  // Plaster with a grid of framed dark windows and stains (facades).
  kMottled   // Multi-octave coloured noise with speckles (objects).
};

struct Texture {
  Pattern pattern = Pattern::kMottled;
  Eigen::Vector3f base_color{0.7f, 0.6f, 0.5f};     // Display RGB in [0, 1].
  Eigen::Vector3f accent_color{0.3f, 0.3f, 0.35f};  // Second colour mixed in by the noise.
  float cell_size = 0.5f;  // Metres: block, tile or window spacing; noise base wavelength.
  uint32_t seed = 1;
  // Scales the pattern's brightness variation about its mean: 1 as designed, 0.05 a faint
  // paint that gives few and weak features (the weak-texture presets).
  float contrast = 1.0f;

  // Colour at surface coordinates (s, t) in metres. `footprint` is the size of one pixel on
  // the surface, in metres; detail finer than about two pixels is faded out.
  Eigen::Vector3f Evaluate(double s, double t, double footprint) const;
};

// Smooth value noise in [-1, 1] with unit lattice spacing (C1 continuous).
float ValueNoise(double x, double y, uint32_t seed);
// Fractal sum of ValueNoise octaves starting at `wavelength` metres, each octave half the
// wavelength and `gain` times the amplitude, band-limited by `footprint`. Result ~[-1, 1].
float FractalNoise(double x, double y, double wavelength, int octaves, double footprint,
                   uint32_t seed, float gain = 0.55f);
// 32-bit integer hash (well mixed), used for lattice values and per-cell randomness.
uint32_t Hash(uint32_t a, uint32_t b, uint32_t c, uint32_t seed);
// Hash mapped to [0, 1).
float HashUnit(uint32_t a, uint32_t b, uint32_t c, uint32_t seed);

}  // namespace piazza::synthetic
