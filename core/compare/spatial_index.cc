#include "core/compare/spatial_index.h"

#include <algorithm>
#include <array>
#include <cstdint>
#include <limits>
#include <thread>

#include "core/util/check.h"

namespace piazza {
namespace {

constexpr size_t kSmallK = 32;

}  // namespace

// A balanced k-d tree in float. The points are copied once, shifted, into an array the build
// reorders so that every node owns one contiguous range of it (16 bytes a point: x, y, z and
// the caller's index); nodes sit in pre-order, a node's left child right after it. Splits
// are at the median of the range along its bounding box's longest axis, so a node's size and
// its subtree's node count follow from the range length alone, and the two halves of the top
// levels are built on separate threads into node ranges known in advance.
//
// Queries descend to the nearest leaf first and visit a far child only when the box it
// stands for can still hold a closer point; the distance to that box is updated one axis at
// a time (Arya and Mount's incremental distance), which prunes much more than comparing with
// the splitting plane alone.
struct SpatialIndex::Tree {
  struct Entry {
    float xyz[3];
    uint32_t id;
  };
  struct Node {
    uint32_t begin = 0, end = 0;  // Range in `entries`.
    uint32_t right = 0;           // Index of the right child; 0 for a leaf.
    int32_t axis = -1;            // Splitting axis; -1 for a leaf.
    float low = 0.0f;             // Largest coordinate on `axis` in the left child.
    float high = 0.0f;            // Smallest coordinate on `axis` in the right child.
  };
  static constexpr uint32_t kLeafSize = 24;

  std::vector<Entry> entries;
  std::vector<Node> nodes;
  std::array<float, 3> box_min{}, box_max{};

  static size_t NodeCount(size_t n) {
    return n <= kLeafSize ? 1 : 1 + NodeCount(n / 2) + NodeCount(n - n / 2);
  }

  void Build(uint32_t node, uint32_t begin, uint32_t end, int parallel_depth) {
    Node& out = nodes[node];
    out.begin = begin;
    out.end = end;
    if (end - begin <= kLeafSize) return;
    float lo[3], hi[3];
    for (int a = 0; a < 3; ++a) lo[a] = hi[a] = entries[begin].xyz[a];
    for (uint32_t i = begin + 1; i < end; ++i) {
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], entries[i].xyz[a]);
        hi[a] = std::max(hi[a], entries[i].xyz[a]);
      }
    }
    int axis = 0;
    for (int a = 1; a < 3; ++a) {
      if (hi[a] - lo[a] > hi[axis] - lo[axis]) axis = a;
    }
    const uint32_t mid = begin + (end - begin) / 2;
    const auto by_axis = [axis](const Entry& a, const Entry& b) {
      return a.xyz[axis] < b.xyz[axis];
    };
    std::nth_element(entries.begin() + begin, entries.begin() + mid, entries.begin() + end,
                     by_axis);
    float low = entries[begin].xyz[axis];
    for (uint32_t i = begin + 1; i < mid; ++i) low = std::max(low, entries[i].xyz[axis]);
    out.axis = axis;
    out.low = low;
    out.high = entries[mid].xyz[axis];  // nth_element: everything after mid is not smaller.
    const uint32_t left = node + 1;
    const uint32_t right = left + static_cast<uint32_t>(NodeCount(mid - begin));
    out.right = right;
    if (parallel_depth > 0) {
      std::thread half([&] { Build(left, begin, mid, parallel_depth - 1); });
      Build(right, mid, end, parallel_depth - 1);
      half.join();
    } else {
      Build(left, begin, mid, 0);
      Build(right, mid, end, 0);
    }
  }

  static float Squared(const Entry& e, const float* q) {
    const float dx = e.xyz[0] - q[0], dy = e.xyz[1] - q[1], dz = e.xyz[2] - q[2];
    return dx * dx + dy * dy + dz * dz;
  }

  // Distance along each axis from the query to the root's box, and its square sum.
  float BoxDistance(const float* q, float* offset) const {
    float sum = 0.0f;
    for (int a = 0; a < 3; ++a) {
      offset[a] =
          q[a] < box_min[a] ? box_min[a] - q[a] : (q[a] > box_max[a] ? q[a] - box_max[a] : 0.0f);
      sum += offset[a] * offset[a];
    }
    return sum;
  }

  // Visits every entry closer than sqrt(bound()) in some order; `bound` may shrink as
  // `visit` is called (k nearest) or stay fixed (radius).
  // Iterative: down to the nearest leaf, each far child put aside with its box distance,
  // then the far children latest first (the order a recursion would take), each skipped when
  // the bound has shrunk below its distance by then.
  template <typename Visit, typename Bound>
  void Search(const float* q, float box_distance, const float* box_offset, Visit& visit,
              Bound& bound) const {
    struct Pending {
      uint32_t node;
      float distance;
      float offset[3];
    };
    // One entry per level at most: 2^64 points would not fill it.
    Pending stack[64];
    int top = 0;
    stack[top++] = {0, box_distance, {box_offset[0], box_offset[1], box_offset[2]}};
    while (top > 0) {
      Pending pending = stack[--top];
      // A little slack: the running sums round a few ulps per level, and a point exactly at
      // the bound must not be pruned (the leaf test decides).
      if (pending.distance * (1.0f - 1e-5f) > bound()) continue;
      uint32_t node = pending.node;
      for (;;) {
        const Node& n = nodes[node];
        if (n.axis < 0) {
          for (uint32_t i = n.begin; i < n.end; ++i) {
            const float d = Squared(entries[i], q);
            if (d <= bound()) visit(d, entries[i].id);
          }
          break;
        }
        const int axis = n.axis;
        const float to_low = q[axis] - n.low;      // > 0: the query is right of the left child.
        const float to_high = n.high - q[axis];    // > 0: the query is left of the right child.
        const bool left_first = to_low < to_high;  // Nearer the left child (low <= high).
        const float gap = left_first ? to_high : to_low;  // To the far child's box side.
        const float old = pending.offset[axis];
        const float now = std::max(gap, old);
        const float far_distance = pending.distance - old * old + now * now;
        if (far_distance * (1.0f - 1e-5f) <= bound()) {
          Pending& far = stack[top++];
          far = pending;
          far.node = left_first ? n.right : node + 1;
          far.distance = far_distance;
          far.offset[axis] = now;
        }
        node = left_first ? node + 1 : n.right;
      }
    }
  }
};

SpatialIndex::SpatialIndex(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& shift)
    : points_(points), shift_(shift), tree_(std::make_unique<Tree>()) {
  if (points.empty()) return;
  PZ_CHECK_LE(points.size(), size_t{std::numeric_limits<int>::max()})
      << "a k-d tree holds at most 2^31 - 1 points";
  Tree& tree = *tree_;
  tree.entries.resize(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3f local = (points[i] - shift).cast<float>();
    // NaN would break the ordering the build sorts by; infinity the box distances.
    PZ_CHECK(local.allFinite()) << "point " << i << " has a non-finite coordinate";
    tree.entries[i] = {{local.x(), local.y(), local.z()}, static_cast<uint32_t>(i)};
  }
  for (int a = 0; a < 3; ++a) {
    tree.box_min[a] = std::numeric_limits<float>::max();
    tree.box_max[a] = std::numeric_limits<float>::lowest();
  }
  for (const Tree::Entry& e : tree.entries) {
    for (int a = 0; a < 3; ++a) {
      tree.box_min[a] = std::min(tree.box_min[a], e.xyz[a]);
      tree.box_max[a] = std::max(tree.box_max[a], e.xyz[a]);
    }
  }
  tree.nodes.resize(Tree::NodeCount(points.size()));
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  int parallel_depth = 0;  // 2^depth subtrees built at once, only for large clouds.
  while (points.size() > 200000 && (1u << parallel_depth) < threads && parallel_depth < 3) {
    ++parallel_depth;
  }
  tree.Build(0, 0, static_cast<uint32_t>(points.size()), parallel_depth);
}

SpatialIndex::~SpatialIndex() = default;

size_t SpatialIndex::TreeOrderId(size_t k) const { return tree_->entries[k].id; }

size_t SpatialIndex::Radius(const Eigen::Vector3d& query, double radius,
                            std::vector<int>* indices) const {
  indices->clear();
  if (points_.empty() || !(radius > 0.0)) return 0;
  const Eigen::Vector3f local = (query - shift_).cast<float>();
  const float q[3] = {local.x(), local.y(), local.z()};
  float offset[3];
  const float box_distance = tree_->BoxDistance(q, offset);
  const float squared_radius = static_cast<float>(radius * radius);
  if (box_distance > squared_radius) return 0;
  auto visit = [indices](float, uint32_t id) { indices->push_back(static_cast<int>(id)); };
  auto bound = [squared_radius] { return squared_radius; };
  tree_->Search(q, box_distance, offset, visit, bound);
  return indices->size();
}

size_t SpatialIndex::Nearest(const Eigen::Vector3d& query, int k, std::vector<int>* indices,
                             std::vector<float>* squared_distances) const {
  indices->clear();
  squared_distances->clear();
  if (points_.empty() || k <= 0) return 0;
  const size_t wanted = std::min(static_cast<size_t>(k), points_.size());
  const Eigen::Vector3f local = (query - shift_).cast<float>();
  const float q[3] = {local.x(), local.y(), local.z()};
  float offset[3];
  const float box_distance = tree_->BoxDistance(q, offset);
  if (wanted <= kSmallK) {  // A sorted array beats a heap for the few neighbours of SOR, normals.
    std::array<std::pair<float, uint32_t>, kSmallK> best;
    size_t have = 0;
    float worst = std::numeric_limits<float>::infinity();
    auto visit = [&](float d, uint32_t id) {
      if (have == wanted && !(d < worst)) return;
      size_t at = have < wanted ? have++ : wanted - 1;
      for (; at > 0 && best[at - 1].first > d; --at) best[at] = best[at - 1];
      best[at] = {d, id};
      if (have == wanted) worst = best[wanted - 1].first;
    };
    auto bound = [&worst] { return worst; };
    tree_->Search(q, box_distance, offset, visit, bound);
    indices->resize(have);
    squared_distances->resize(have);
    for (size_t i = 0; i < have; ++i) {
      (*indices)[i] = static_cast<int>(best[i].second);
      (*squared_distances)[i] = best[i].first;
    }
    return have;
  }
  // A max-heap of the best so far on (squared distance, id); its top is the worst kept.
  thread_local std::vector<std::pair<float, uint32_t>> heap;
  heap.clear();
  heap.reserve(wanted);
  float worst = std::numeric_limits<float>::infinity();
  auto visit = [&](float d, uint32_t id) {
    if (heap.size() < wanted) {
      heap.emplace_back(d, id);
      std::push_heap(heap.begin(), heap.end());
      if (heap.size() == wanted) worst = heap.front().first;
    } else if (d < worst) {
      std::pop_heap(heap.begin(), heap.end());
      heap.back() = {d, id};
      std::push_heap(heap.begin(), heap.end());
      worst = heap.front().first;
    }
  };
  auto bound = [&worst] { return worst; };
  tree_->Search(q, box_distance, offset, visit, bound);
  std::sort_heap(heap.begin(), heap.end());
  indices->reserve(heap.size());
  squared_distances->reserve(heap.size());
  for (const auto& [d, id] : heap) {
    indices->push_back(static_cast<int>(id));
    squared_distances->push_back(d);
  }
  return indices->size();
}

}  // namespace piazza
