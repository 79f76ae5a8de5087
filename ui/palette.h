#pragma once
// Colours shared by the panes and the docks: one per device (in the order devices joined the
// model), a distinct one for points seen by several devices, and ramps for scalar values.

#include <array>
#include <cstddef>
#include <cstdint>

namespace piazza::ui {

using Rgb = std::array<uint8_t, 3>;

// The k-th device's colour (a qualitative palette, repeating after ten devices).
Rgb DeviceColor(size_t index);
// Points observed from two or more devices.
Rgb SharedPointColor();
// A blue-to-red ramp over [0, 1] (clamped).
Rgb RampColor(double t);

}  // namespace piazza::ui
