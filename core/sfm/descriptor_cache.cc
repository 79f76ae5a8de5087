#include "core/sfm/descriptor_cache.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <stdexcept>
#include <utility>

#include "core/util/check.h"

namespace piazza {
namespace {

size_t Bytes(const cv::Mat& m) { return m.total() * m.elemSize(); }

// No descriptors, as Get gives those it cannot read back: of the widened type and the width.
cv::Mat NoDescriptors(int stored_type, int cols) {
  return cv::Mat(0, cols, stored_type == CV_16F ? CV_32F : stored_type);
}

}  // namespace

DescriptorCache::DescriptorCache(size_t budget_bytes, Loader loader)
    : budget_(budget_bytes), loader_(std::move(loader)) {}

cv::Mat DescriptorCache::Compact(const cv::Mat& descriptors) {
  if (descriptors.type() != CV_32F) return descriptors;
  cv::Mat half;
  descriptors.convertTo(half, CV_16F);
  return half;
}

cv::Mat DescriptorCache::Widen(const cv::Mat& stored) {
  if (stored.type() != CV_16F) return stored;
  cv::Mat full;
  stored.convertTo(full, CV_32F);
  return full;
}

void DescriptorCache::Add(image_t image_id, const cv::Mat& descriptors) {
  cv::Mat stored = Compact(descriptors);
  std::lock_guard lock(mutex_);
  Entry entry;
  entry.stored = std::move(stored);
  entry.in_memory = true;
  entry.last_use = ++clock_;
  entry.type = entry.stored.type();
  entry.cols = entry.stored.cols;
  const size_t bytes = Bytes(entry.stored);
  PZ_CHECK(entries_.emplace(image_id, std::move(entry)).second)
      << "descriptors of image " << image_id << " added twice";
  resident_ += bytes;  // Only once it is in.
}

cv::Mat DescriptorCache::Get(image_t image_id) const {
  cv::Mat in_memory;  // Shares the entry's data: widened outside the lock.
  std::filesystem::path file;
  int type = 0;
  int cols = 0;
  {
    std::lock_guard lock(mutex_);
    Entry& entry = entries_.at(image_id);
    TouchLocked(image_id, entry);
    type = entry.type;
    cols = entry.cols;
    if (entry.lost) return NoDescriptors(type, cols);
    if (entry.in_memory) {
      in_memory = entry.stored;
    } else {
      file = entry.file;  // Never empty for an entry that left memory.
    }
  }
  if (file.empty()) return Widen(in_memory);
  // Read outside the lock, so other threads' matches go on meanwhile.
  cv::Mat stored;
  try {
    stored = Compact(loader_(image_id, file));
    if (stored.type() != type || stored.cols != cols) {
      throw std::runtime_error("holds descriptors of another kind");
    }
  } catch (const std::exception& error) {
    std::lock_guard lock(mutex_);
    Entry& entry = entries_.at(image_id);
    if (!entry.lost && !entry.in_memory) {
      entry.lost = true;
      ++lost_;
      spdlog::warn(
          "descriptors of image {} could not be read back from {}: {}; it is not "
          "matched again",
          image_id, file.string(), error.what());
    }
    return NoDescriptors(type, cols);
  }
  {
    std::lock_guard lock(mutex_);
    ++reads_;
    Entry& entry = entries_.at(image_id);
    if (!entry.in_memory) {  // Unless another thread read it meanwhile.
      entry.stored = stored;
      entry.in_memory = true;
      resident_ += Bytes(stored);
      evictable_ += Bytes(stored);
      evictable_order_.emplace(entry.last_use, image_id);
      EvictLocked();
    }
  }
  return Widen(stored);
}

void DescriptorCache::SetFile(image_t image_id, std::filesystem::path file) {
  std::lock_guard lock(mutex_);
  Entry& entry = entries_.at(image_id);
  if (entry.file.empty() && entry.in_memory) {
    evictable_ += Bytes(entry.stored);
    evictable_order_.emplace(entry.last_use, image_id);
  }
  entry.file = std::move(file);
  EvictLocked();
}

void DescriptorCache::TouchLocked(image_t image_id, Entry& entry) const {
  const bool evictable = entry.in_memory && !entry.file.empty();
  if (evictable) evictable_order_.erase({entry.last_use, image_id});
  entry.last_use = ++clock_;
  if (evictable) evictable_order_.emplace(entry.last_use, image_id);
}

void DescriptorCache::EvictLocked() const {
  while (evictable_ > budget_ && !evictable_order_.empty()) {
    const image_t id = evictable_order_.begin()->second;
    evictable_order_.erase(evictable_order_.begin());
    Entry& entry = entries_.at(id);
    const size_t bytes = Bytes(entry.stored);
    resident_ -= bytes;
    evictable_ -= bytes;
    entry.stored = cv::Mat();
    entry.in_memory = false;
  }
}

bool DescriptorCache::Contains(image_t image_id) const {
  std::lock_guard lock(mutex_);
  return entries_.count(image_id) > 0;
}

std::vector<image_t> DescriptorCache::Ids() const {
  std::lock_guard lock(mutex_);
  std::vector<image_t> ids;
  ids.reserve(entries_.size());
  for (const auto& [id, entry] : entries_) ids.push_back(id);
  return ids;
}

size_t DescriptorCache::size() const {
  std::lock_guard lock(mutex_);
  return entries_.size();
}

size_t DescriptorCache::resident_bytes() const {
  std::lock_guard lock(mutex_);
  return resident_;
}

size_t DescriptorCache::num_reads() const {
  std::lock_guard lock(mutex_);
  return reads_;
}

size_t DescriptorCache::num_lost() const {
  std::lock_guard lock(mutex_);
  return lost_;
}

}  // namespace piazza
