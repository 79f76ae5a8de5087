#pragma once
// Estimation of a similarity transform between corresponding point sets.

#include <Eigen/Core>

#include <optional>
#include <span>

#include "core/geometry/rigid3.h"

namespace piazza {

// Least-squares similarity b_from_a with dst[i] ~ b_from_a * src[i] (Umeyama, "Least-squares
// estimation of transformation parameters between two point patterns", PAMI 1991).
// nullopt for fewer than 3 pairs or degenerate (collinear or coincident) source points.
// With `estimate_scale` false the scale is fixed to 1 (a rigid fit).
std::optional<Sim3d> EstimateSim3d(std::span<const Eigen::Vector3d> src,
                                   std::span<const Eigen::Vector3d> dst,
                                   bool estimate_scale = true);

}  // namespace piazza
