#pragma once
// Exports of a job's model: COLMAP text or binary, or the sparse cloud as PLY (colour, track
// length, reprojection error and the number of observing devices per point).

#include <filesystem>
#include <string>

#include "core/scene/point_cloud.h"
#include "core/scene/reconstruction.h"
#include "core/sfm/streaming_reconstructor.h"

namespace piazza::hub {

// kDensePly is the job's latest dense cloud (a file of its own, not part of the model).
enum class ExportFormat { kColmapText, kColmapBinary, kPly, kDensePly };
// "colmap-txt", "colmap-bin", "ply" or "dense-ply"; throws HubError(kBadRequest) otherwise.
ExportFormat ExportFormatFromName(const std::string& name);

// The model's points with colours and per-point fields.
PointCloud SparseCloud(const Reconstruction& model);
// The same from a snapshot (a kept model version).
PointCloud SparseCloud(const ModelSnapshot& snapshot);
// COLMAP formats write a folder at `path`; PLY writes a file. kDensePly is refused here
// (CheckError): the hub copies the dense cloud file.
void ExportModel(const Reconstruction& model, ExportFormat format,
                 const std::filesystem::path& path);

}  // namespace piazza::hub
