#include "core/compare/workflows.h"

#include <algorithm>
#include <cmath>
#include <optional>

#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/util/file.h"

namespace piazza {

AlignFilesOutcome AlignCloudFiles(const AlignFilesRequest& request, const Progress& progress,
                                  const std::function<void(const std::string&)>& log) {
  const auto say = [&](const std::string& line) {
    if (log) log(line);
  };
  request.icp.Check();
  CloudFormatOf(request.output);  // An unknown extension fails before the work.
  const CloudFile reference = ReadCloudFile(request.reference);
  CloudFile cloud = ReadCloudFile(request.cloud);
  say("reference " + std::to_string(reference.cloud.size()) + " points, cloud " +
      std::to_string(cloud.cloud.size()) + " points");
  progress.ThrowIfCancelled();
  const SpatialIndex index(reference.cloud.points, GlobalShiftFor(reference.cloud));
  AlignFilesOutcome outcome;
  Sim3d initial;
  if (!request.pairs.empty()) {
    std::vector<Eigen::Vector3d> from, to;
    ReadPointPairs(request.pairs, &from, &to);
    const std::optional<Sim3d> coarse = AlignFromPairs(from, to, request.icp.estimate_scale);
    if (!coarse) throw IoError(request.pairs, "the point pairs are degenerate (collinear?)");
    initial = *coarse;
    outcome.coarse = std::to_string(from.size()) + " point pairs";
  } else {
    initial = AlignByMoments(index, cloud.cloud, request.icp);
    outcome.coarse = "moments";
  }
  say("coarse fit from " + outcome.coarse + ": scale " + std::to_string(initial.scale));
  outcome.result = AlignIcp(index, cloud.cloud, initial, request.icp, progress);
  const AlignmentResult& result = outcome.result;
  TransformCloud(result.reference_from_cloud, &cloud.cloud);
  const AlignmentVerdict verdict =
      VerifyAlignment(index, cloud.cloud, result, /*from_pairs=*/!request.pairs.empty());
  if (!verdict.verified()) {
    outcome.refusal = "the alignment is not verified (" + verdict.refusal + "; " +
                      result.Summary() +
                      "); nothing written. Give point pairs, a better overlap share, or more "
                      "iterations";
    return outcome;
  }
  // The points now live in the reference's frame: a LAS output takes the reference's scale,
  // offset and coordinate system (and keeps the cloud's own point format and attributes).
  std::optional<LasHeader> header;
  if (cloud.las) {
    header = *cloud.las;
    header->vlrs.clear();
    header->global_encoding = 0;
    header->scale = Eigen::Vector3d::Zero();  // Chosen to fit, unless the reference has one.
  }
  if (reference.las) {
    if (!header) header.emplace();
    header->point_format = cloud.las ? cloud.las->point_format : reference.las->point_format;
    header->scale = reference.las->scale;
    header->offset = reference.las->offset;
    header->vlrs = reference.las->vlrs;
    header->global_encoding = reference.las->global_encoding;
  }
  WriteCloud(request.output, cloud.cloud, header ? &*header : nullptr);
  if (!request.matrix.empty()) {
    WriteFileAtomic(request.matrix, FormatMatrix(result.reference_from_cloud.ToMatrix()));
  }
  outcome.written = true;
  return outcome;
}

PointCloud CompareCloudFiles(const M3c2FilesRequest& request, const Progress& progress,
                             const std::function<void(const std::string&)>& log) {
  request.options.Check();
  CloudFormatOf(request.output);
  for (const std::filesystem::path& input : {request.reference, request.compared}) {
    std::error_code error;
    if (std::filesystem::equivalent(input, request.output, error)) {
      throw IoError(request.output, "is an input of the comparison; choose another result file");
    }
  }
  const PointCloud cloud1 = ReadCloud(request.reference);
  const PointCloud cloud2 = ReadCloud(request.compared);
  progress.ThrowIfCancelled();
  std::vector<Eigen::Vector3d> core;
  if (!request.core.empty()) {
    core = ReadCloud(request.core).points;
  } else if (request.core_spacing > 0.0) {
    for (const size_t i : SpacingFilter(cloud1.points, request.core_spacing)) {
      core.push_back(cloud1.points[i]);
    }
  } else {
    core = cloud1.points;
  }
  if (log) {
    log("cloud 1 " + std::to_string(cloud1.size()) + " points, cloud 2 " +
        std::to_string(cloud2.size()) + " points, " + std::to_string(core.size()) + " core points");
  }
  PointCloud result = ComputeM3c2(cloud1, cloud2, core, request.options, progress);
  WriteCloud(request.output, result);
  if (!request.csv.empty()) WriteM3c2Csv(request.csv, result);
  return result;
}

}  // namespace piazza
