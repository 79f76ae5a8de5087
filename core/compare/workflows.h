#pragma once
// The file-level comparisons behind `piazza align` and `piazza compare` and their desktop
// twins: read the clouds, run the algorithm, write what it gives. One implementation, so
// the command line and the GUI cannot drift apart.

#include <Eigen/Core>

#include <filesystem>
#include <functional>
#include <string>

#include "core/compare/alignment.h"
#include "core/compare/m3c2.h"
#include "core/util/progress.h"

namespace piazza {

struct AlignFilesRequest {
  std::filesystem::path reference, cloud, output;
  std::filesystem::path pairs;   // Optional: point pairs for the coarse fit.
  std::filesystem::path matrix;  // Optional: the 4x4 matrix as CloudCompare's text.
  IcpOptions icp;
};

struct AlignFilesOutcome {
  AlignmentResult result;
  std::string coarse;  // How the coarse fit was made ("3 point pairs", "moments").
  bool written = false;
  std::string refusal;  // Why nothing was written (a fit that is not verified).
};

// Reads both clouds, fits (pairs or moments, then ICP), and writes the moved cloud only when
// the fit converged without hitting a scale bound; a LAS output takes the reference's scale,
// offset and coordinate system records. `log` gets progress lines.
AlignFilesOutcome AlignCloudFiles(const AlignFilesRequest& request, const Progress& progress,
                                  const std::function<void(const std::string&)>& log = {});

struct M3c2FilesRequest {
  std::filesystem::path reference, compared, output;
  std::filesystem::path core;  // Optional core points file; else `core_spacing`, else all.
  double core_spacing = 0.0;
  std::filesystem::path csv;  // Optional: one CSV row per core point.
  M3c2Options options;
};

// Reads the clouds, picks the core points, computes M3C2, writes the result (and the CSV).
PointCloud CompareCloudFiles(const M3c2FilesRequest& request, const Progress& progress,
                             const std::function<void(const std::string&)>& log = {});

}  // namespace piazza
