#pragma once
// The frames' descriptors, held in memory up to a budget. A frame's descriptors are the
// largest part of what a job keeps per frame (3000 SIFT descriptors: 750 KB in half
// precision); once they are also in a file (a checkpoint's features), they may leave memory,
// least recently used first, and are read back from the file when next matched. So a long
// job's memory stops growing with its descriptors past the budget, and matching reads a
// few files per frame (from the page cache, most often) instead.

#include <opencv2/core.hpp>

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <set>
#include <utility>
#include <vector>

#include "core/scene/types.h"

namespace piazza {

class DescriptorCache {
 public:
  // Reads an image's descriptors back from its file (as Add took them, or CV_32F for SIFT).
  using Loader = std::function<cv::Mat(image_t, const std::filesystem::path&)>;
  // `budget_bytes`: descriptors kept in memory beyond those without a file (0: none kept
  // once on file). `loader` reads a file given to SetFile.
  DescriptorCache(size_t budget_bytes, Loader loader);

  // SIFT descriptors (CV_32F) are kept as 16-bit floats (extraction rounds them so: exact),
  // ORB ones (CV_8U) as their bytes. Throws CheckError for an id already in.
  void Add(image_t image_id, const cv::Mat& descriptors);
  // The image's descriptors as matching and retrieval take them (CV_32F or CV_8U), read back
  // from its file if they left memory. Safe to call from several threads at once (and with
  // SetFile). Throws std::out_of_range for an unknown id. A file that cannot be read back
  // (gone, cut short, another image's) is reported once and the image has no descriptors
  // from then on (an empty matrix of its type and width): it is no longer matched, and
  // nothing else fails with it.
  cv::Mat Get(image_t image_id) const;
  // The image's descriptors are (also) in `file`: they may leave memory from now on.
  void SetFile(image_t image_id, std::filesystem::path file);

  bool Contains(image_t image_id) const;
  std::vector<image_t> Ids() const;  // Ascending.
  size_t size() const;
  size_t resident_bytes() const;  // Of the descriptors in memory.
  size_t num_reads() const;       // Files read back so far.
  size_t num_lost() const;        // Images whose file could not be read back.

  static cv::Mat Compact(const cv::Mat& descriptors);  // CV_32F -> CV_16F; others as given.
  static cv::Mat Widen(const cv::Mat& stored);         // CV_16F -> CV_32F; others as given.

 private:
  struct Entry {
    cv::Mat stored;
    bool in_memory = false;  // Else only in `file`.
    std::filesystem::path file;
    uint64_t last_use = 0;
    int type = 0;  // Of `stored`, and its width: what an empty matrix for a lost file has.
    int cols = 0;
    bool lost = false;  // Its file could not be read back.
  };
  // Drops the least recently used entries that have a file until the budget holds.
  void EvictLocked() const;
  // Marks the entry used now (its place in `evictable_order_` too, when it is there).
  void TouchLocked(image_t image_id, Entry& entry) const;

  size_t budget_;
  Loader loader_;
  mutable std::mutex mutex_;
  mutable std::map<image_t, Entry> entries_;
  mutable uint64_t clock_ = 0;
  mutable size_t resident_ = 0;   // Bytes of every entry in memory.
  mutable size_t evictable_ = 0;  // Bytes of those in memory that have a file.
  // Those entries by last use, oldest first: eviction takes from the front in O(log n).
  mutable std::set<std::pair<uint64_t, image_t>> evictable_order_;
  mutable size_t reads_ = 0;
  mutable size_t lost_ = 0;
};

}  // namespace piazza
