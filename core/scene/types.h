#pragma once
// Typed ids of the scene. Values match COLMAP's on-disk widths (camera and image ids are
// 32-bit, point ids 64-bit).

#include <cstdint>
#include <limits>

namespace piazza {

using camera_t = uint32_t;
using image_t = uint32_t;
using point2D_t = uint32_t;
using point3D_t = uint64_t;
using device_t = uint32_t;
using session_t = uint32_t;

inline constexpr camera_t kInvalidCameraId = std::numeric_limits<camera_t>::max();
inline constexpr image_t kInvalidImageId = std::numeric_limits<image_t>::max();
inline constexpr point2D_t kInvalidPoint2DIdx = std::numeric_limits<point2D_t>::max();
inline constexpr point3D_t kInvalidPoint3DId = std::numeric_limits<point3D_t>::max();
inline constexpr device_t kInvalidDeviceId = std::numeric_limits<device_t>::max();
inline constexpr session_t kInvalidSessionId = std::numeric_limits<session_t>::max();

}  // namespace piazza
