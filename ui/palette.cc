#include "ui/palette.h"

#include <algorithm>
#include <cmath>

namespace piazza::ui {

Rgb DeviceColor(size_t index) {
  // Qualitative, without yellow (kept for shared points) and readable on a dark background.
  static constexpr Rgb kColors[] = {
      {31, 119, 180},  {44, 160, 44},  {214, 39, 40}, {148, 103, 189}, {23, 190, 207},
      {227, 119, 194}, {255, 127, 14}, {140, 86, 75}, {127, 127, 127}, {188, 189, 34}};
  return kColors[index % (sizeof kColors / sizeof kColors[0])];
}

Rgb SharedPointColor() { return {255, 221, 0}; }

Rgb RampColor(double t) {
  t = std::clamp(std::isfinite(t) ? t : 1.0, 0.0, 1.0);
  // Blue -> cyan -> green -> yellow -> red.
  static constexpr double kStops[5][3] = {
      {0.23, 0.30, 0.75}, {0.0, 0.75, 0.85}, {0.2, 0.75, 0.2}, {0.95, 0.85, 0.1}, {0.85, 0.1, 0.1}};
  const double x = t * 4.0;
  const int i = std::min(3, static_cast<int>(x));
  const double f = x - i;
  Rgb out{};
  for (int k = 0; k < 3; ++k) {
    out[k] =
        static_cast<uint8_t>(std::lround(255.0 * (kStops[i][k] * (1 - f) + kStops[i + 1][k] * f)));
  }
  return out;
}

}  // namespace piazza::ui
