#include "core/dense/patch_match.h"

#include <immintrin.h>
#include <opencv2/imgproc.hpp>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <limits>
#include <memory>

#include "core/util/check.h"
#include "core/util/thread_pool.h"

namespace piazza::dense {
namespace {

constexpr int kMaxViews = 32;
constexpr int kMaxSamples = 128;
constexpr int kMaxCandidates = 9;
constexpr float kMaxCost = 2.0f;

// A small, fast generator seeded per pixel and sweep so results do not depend on threads.
class Random {
 public:
  Random(uint32_t x, uint32_t y, uint32_t sweep) {
    uint64_t h = (static_cast<uint64_t>(x) * 0x9E3779B97F4A7C15ULL) ^
                 (static_cast<uint64_t>(y) * 0xC2B2AE3D27D4EB4FULL) ^
                 (static_cast<uint64_t>(sweep + 1) * 0x165667B19E3779F9ULL);
    h ^= h >> 29;
    h *= 0xBF58476D1CE4E5B9ULL;
    h ^= h >> 32;
    state_ = static_cast<uint32_t>(h) | 1u;
  }
  float Uniform() {  // [0, 1)
    state_ ^= state_ << 13;
    state_ ^= state_ >> 17;
    state_ ^= state_ << 5;
    return static_cast<float>(state_ >> 8) * (1.0f / 16777216.0f);
  }

 private:
  uint32_t state_;
};

struct Hypothesis {
  float depth = 0.0f;
  Eigen::Vector3f normal = -Eigen::Vector3f::UnitZ();
};

// The eight candidate regions of ACMH's adaptive checkerboard, for a pixel of one colour:
// every offset has an odd coordinate sum, so it points at a pixel of the other colour.
std::array<std::vector<Eigen::Vector2i>, 8> CheckerboardRegions() {
  std::vector<Eigen::Vector2i> near_up = {{0, -1}, {-1, -2}, {1, -2}, {-2, -3},
                                          {2, -3}, {-3, -4}, {3, -4}};
  std::vector<Eigen::Vector2i> far_up;
  for (int b = 3; b <= 23; b += 2) far_up.emplace_back(0, -b);
  auto rotate = [](const std::vector<Eigen::Vector2i>& up, int direction) {
    std::vector<Eigen::Vector2i> out;
    for (const Eigen::Vector2i& o : up) {
      const int a = o.x(), b = -o.y();  // b > 0 along the direction.
      switch (direction) {
        case 0:
          out.emplace_back(a, -b);
          break;  // up
        case 1:
          out.emplace_back(a, b);
          break;  // down
        case 2:
          out.emplace_back(-b, a);
          break;  // left
        default:
          out.emplace_back(b, a);
          break;  // right
      }
    }
    return out;
  };
  std::array<std::vector<Eigen::Vector2i>, 8> regions;
  for (int d = 0; d < 4; ++d) {
    regions[d] = rotate(near_up, d);
    regions[4 + d] = rotate(far_up, d);
  }
  return regions;
}

struct SourceGeometry {
  Eigen::Matrix3f rotation;     // src_from_ref
  Eigen::Vector3f translation;  // src_from_ref
  Eigen::Matrix3f calibration;
  Eigen::Matrix3f calibration_inverse;
  // The plane homography is K_s (R - t n^T / d) K_r^-1 = A - b c^T with c = K_r^-T n / d.
  Eigen::Matrix<float, 3, 3, Eigen::RowMajor> homography_a;
  Eigen::Vector3f homography_b;
  // Back from the source: K_r R^T K_s^-1 and K_r R^T t.
  Eigen::Matrix<float, 3, 3, Eigen::RowMajor> back_c;
  Eigen::Vector3f back_d;
  const cv::Mat* gray = nullptr;
  const float* pixels = nullptr;
  int step = 0;
  float max_u = 0.0f;
  float max_v = 0.0f;
  const cv::Mat* depth = nullptr;
};

// What a source needs for the costs and the geometric checks against `reference`
// (`reference_inverse` is its inverse calibration).
SourceGeometry MakeSourceGeometry(const StereoView& reference,
                                  const Eigen::Matrix3f& reference_inverse,
                                  const StereoView& source) {
  SourceGeometry g;
  g.rotation = source.rotation * reference.rotation.transpose();
  g.translation = source.translation - g.rotation * reference.translation;
  g.calibration = source.calibration;
  g.calibration_inverse = source.calibration.inverse();
  g.gray = &source.gray;
  g.pixels = source.gray.empty() ? nullptr : source.gray.ptr<float>(0);
  g.step = static_cast<int>(source.gray.step1());
  g.max_u = static_cast<float>(source.gray.cols - 1);
  g.max_v = static_cast<float>(source.gray.rows - 1);
  g.homography_a = g.calibration * g.rotation * reference_inverse;
  g.homography_b = g.calibration * g.translation;
  g.back_c = reference.calibration * g.rotation.transpose() * g.calibration_inverse;
  g.back_d = reference.calibration * g.rotation.transpose() * g.translation;
  g.depth = source.depth.empty() ? nullptr : &source.depth;
  return g;
}

StereoView ScaleView(const StereoView& view, int width, int height) {
  StereoView scaled;
  cv::resize(view.gray, scaled.gray, cv::Size(width, height), 0, 0, cv::INTER_AREA);
  const float sx = static_cast<float>(width) / view.gray.cols;
  const float sy = static_cast<float>(height) / view.gray.rows;
  scaled.calibration = view.calibration;
  scaled.calibration(0, 0) *= sx;
  scaled.calibration(0, 1) *= sx;
  scaled.calibration(1, 1) *= sy;
  scaled.calibration(0, 2) = (view.calibration(0, 2) + 0.5f) * sx - 0.5f;
  scaled.calibration(1, 2) = (view.calibration(1, 2) + 0.5f) * sy - 0.5f;
  scaled.rotation = view.rotation;
  scaled.translation = view.translation;
  return scaled;
}

// The window's NCC sums in a source image through a homography, eight samples at a time.
// Returns false when a sample falls outside the image or behind the camera. `dx`, `dy`,
// `weight` and `value` hold `count` entries, a multiple of 8 (padding has weight 0 and
// repeats a real offset).
struct WindowSums {
  float sum = 0.0f;     // sum w s
  float sum_ss = 0.0f;  // sum w s^2
  float sum_rs = 0.0f;  // sum w r s
};

#define PIAZZA_AVX2 __attribute__((target("avx2,fma")))

PIAZZA_AVX2 bool WindowSumsAvx2(const float* h, float x, float y, const float* dx, const float* dy,
                                const float* weight, const float* value, int count,
                                const float* data, int step, float max_u, float max_v,
                                WindowSums* out) {
  const __m256 h00 = _mm256_set1_ps(h[0]), h01 = _mm256_set1_ps(h[1]), h02 = _mm256_set1_ps(h[2]);
  const __m256 h10 = _mm256_set1_ps(h[3]), h11 = _mm256_set1_ps(h[4]), h12 = _mm256_set1_ps(h[5]);
  const __m256 h20 = _mm256_set1_ps(h[6]), h21 = _mm256_set1_ps(h[7]), h22 = _mm256_set1_ps(h[8]);
  const __m256 vx = _mm256_set1_ps(x), vy = _mm256_set1_ps(y);
  const __m256 zero = _mm256_setzero_ps(), eps = _mm256_set1_ps(1e-6f);
  const __m256 vmax_u = _mm256_set1_ps(max_u), vmax_v = _mm256_set1_ps(max_v);
  const __m256i vstep = _mm256_set1_epi32(step);
  const __m256i one = _mm256_set1_epi32(1);
  __m256 sum = zero, sum_ss = zero, sum_rs = zero;
  for (int i = 0; i < count; i += 8) {
    const __m256 px = _mm256_add_ps(vx, _mm256_loadu_ps(dx + i));
    const __m256 py = _mm256_add_ps(vy, _mm256_loadu_ps(dy + i));
    const __m256 hz = _mm256_fmadd_ps(h20, px, _mm256_fmadd_ps(h21, py, h22));
    const __m256 hu = _mm256_fmadd_ps(h00, px, _mm256_fmadd_ps(h01, py, h02));
    const __m256 hv = _mm256_fmadd_ps(h10, px, _mm256_fmadd_ps(h11, py, h12));
    const __m256 inv = _mm256_div_ps(_mm256_set1_ps(1.0f), hz);
    const __m256 u = _mm256_mul_ps(hu, inv), v = _mm256_mul_ps(hv, inv);
    __m256 ok = _mm256_cmp_ps(hz, eps, _CMP_GT_OQ);
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(u, zero, _CMP_GE_OQ));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(v, zero, _CMP_GE_OQ));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(u, vmax_u, _CMP_LT_OQ));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(v, vmax_v, _CMP_LT_OQ));
    if (_mm256_movemask_ps(ok) != 0xFF) return false;
    const __m256i u0 = _mm256_cvttps_epi32(u), v0 = _mm256_cvttps_epi32(v);
    const __m256 fu = _mm256_sub_ps(u, _mm256_cvtepi32_ps(u0));
    const __m256 fv = _mm256_sub_ps(v, _mm256_cvtepi32_ps(v0));
    const __m256i idx = _mm256_add_epi32(_mm256_mullo_epi32(v0, vstep), u0);
    const __m256 p00 = _mm256_i32gather_ps(data, idx, 4);
    const __m256 p01 = _mm256_i32gather_ps(data, _mm256_add_epi32(idx, one), 4);
    const __m256i idx1 = _mm256_add_epi32(idx, vstep);
    const __m256 p10 = _mm256_i32gather_ps(data, idx1, 4);
    const __m256 p11 = _mm256_i32gather_ps(data, _mm256_add_epi32(idx1, one), 4);
    const __m256 top = _mm256_fmadd_ps(fu, _mm256_sub_ps(p01, p00), p00);
    const __m256 bottom = _mm256_fmadd_ps(fu, _mm256_sub_ps(p11, p10), p10);
    const __m256 s = _mm256_fmadd_ps(fv, _mm256_sub_ps(bottom, top), top);
    const __m256 ws = _mm256_mul_ps(_mm256_loadu_ps(weight + i), s);
    sum = _mm256_add_ps(sum, ws);
    sum_ss = _mm256_fmadd_ps(ws, s, sum_ss);
    sum_rs = _mm256_fmadd_ps(ws, _mm256_loadu_ps(value + i), sum_rs);
  }
  alignas(32) float a[8], b[8], c[8];
  _mm256_store_ps(a, sum);
  _mm256_store_ps(b, sum_ss);
  _mm256_store_ps(c, sum_rs);
  for (int k = 0; k < 8; ++k) {
    out->sum += a[k];
    out->sum_ss += b[k];
    out->sum_rs += c[k];
  }
  return true;
}

bool WindowSumsScalar(const float* h, float x, float y, const float* dx, const float* dy,
                      const float* weight, const float* value, int count, const float* data,
                      int step, float max_u, float max_v, WindowSums* out) {
  for (int i = 0; i < count; ++i) {
    const float px = x + dx[i], py = y + dy[i];
    const float hz = h[6] * px + h[7] * py + h[8];
    if (hz <= 1e-6f) return false;
    const float inv = 1.0f / hz;
    const float u = (h[0] * px + h[1] * py + h[2]) * inv;
    const float v = (h[3] * px + h[4] * py + h[5]) * inv;
    if (!(u >= 0.0f && v >= 0.0f && u < max_u && v < max_v)) return false;
    const int u0 = static_cast<int>(u), v0 = static_cast<int>(v);
    const float fu = u - u0, fv = v - v0;
    const float* row0 = data + v0 * step + u0;
    const float* row1 = row0 + step;
    const float top = row0[0] + fu * (row0[1] - row0[0]);
    const float bottom = row1[0] + fu * (row1[1] - row1[0]);
    const float s = top + fv * (bottom - top);
    const float ws = weight[i] * s;
    out->sum += ws;
    out->sum_ss += ws * s;
    out->sum_rs += ws * value[i];
  }
  return true;
}

bool HasAvx2() {
  static const bool has = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return has;
}

class PatchMatcher {
 public:
  PatchMatcher(const StereoView& reference, const std::vector<StereoView>& sources, float depth_min,
               float depth_max, const PatchMatchOptions& options, bool geometric)
      : ref_(reference),
        options_(options),
        geometric_(geometric),
        width_(reference.gray.cols),
        height_(reference.gray.rows),
        inverse_min_(1.0f / depth_max),
        inverse_max_(1.0f / depth_min),
        depth_min_(depth_min),
        depth_max_(depth_max) {
    PZ_CHECK(!sources.empty() && sources.size() <= static_cast<size_t>(kMaxViews));
    PZ_CHECK(depth_min > 0 && depth_max > depth_min);
    PZ_CHECK_EQ(reference.gray.type(), CV_32FC1);
    calibration_inverse_ = reference.calibration.inverse();
    for (const StereoView& source : sources) {
      PZ_CHECK_EQ(source.gray.type(), CV_32FC1);
      if (geometric) {
        PZ_CHECK(!source.depth.empty() && source.depth.type() == CV_32FC1);
      }
      SourceGeometry g = MakeSourceGeometry(reference, calibration_inverse_, source);
      sources_.push_back(g);
    }
    for (int dy = -options.window_radius; dy <= options.window_radius; dy += options.window_step) {
      for (int dx = -options.window_radius; dx <= options.window_radius;
           dx += options.window_step) {
        offsets_.emplace_back(dx, dy);
        spatial_.push_back(std::sqrt(static_cast<float>(dx * dx + dy * dy)) /
                           (2.0f * options.sigma_spatial * options.sigma_spatial));
      }
    }
    PZ_CHECK_LE(offsets_.size(), static_cast<size_t>(kMaxSamples));
    num_samples_ = static_cast<int>(offsets_.size());
    padded_samples_ = (num_samples_ + 7) / 8 * 8;
    for (int i = 0; i < padded_samples_; ++i) {
      const Eigen::Vector2i& o = offsets_[std::min(i, num_samples_ - 1)];
      offset_x_[i] = static_cast<float>(o.x());
      offset_y_[i] = static_cast<float>(o.y());
    }
    for (int i = 0; i < 256; ++i) {
      color_lut_[i] = static_cast<float>(i) / (2.0f * options.sigma_color * options.sigma_color);
    }
    const size_t n = static_cast<size_t>(width_) * height_;
    depth_.assign(n, 0.0f);
    normal_.assign(n, -Eigen::Vector3f::UnitZ());
    cost_.assign(n, kMaxCost);
    photo_.assign(n, kMaxCost);
    views_.assign(n, 0u);
    regions_ = CheckerboardRegions();
  }

  void Initialise(const DepthNormalMap* coarse) {
    Parallel([&](int y) {
      for (int x = 0; x < width_; ++x) {
        const size_t idx = Index(x, y);
        Random random(x, y, 0);
        Hypothesis h;
        bool from_coarse = false;
        if (coarse != nullptr && !coarse->depth.empty()) {
          const int cx = std::min(coarse->depth.cols - 1, (x * coarse->depth.cols) / width_);
          const int cy = std::min(coarse->depth.rows - 1, (y * coarse->depth.rows) / height_);
          const float d = coarse->depth.at<float>(cy, cx);
          if (d > 0) {
            const cv::Vec3f n = coarse->normal.at<cv::Vec3f>(cy, cx);
            h.depth = std::clamp(d, depth_min_, depth_max_);
            h.normal = Eigen::Vector3f(n[0], n[1], n[2]).normalized();
            from_coarse = h.normal.allFinite() && h.normal.dot(Ray(x, y)) < 0;
          }
        }
        if (!from_coarse) h = RandomHypothesis(x, y, &random);
        depth_[idx] = h.depth;
        normal_[idx] = h.normal;
        float costs[kMaxViews];
        Patch patch;
        if (!MakePatch(x, y, &patch)) continue;
        const int n = NumViews();
        for (int j = 0; j < n; ++j) costs[j] = PhotometricCost(patch, x, y, h, j);
        // Like ACMH, start from the mean of the best few views.
        int order[kMaxViews];
        for (int j = 0; j < n; ++j) order[j] = j;
        const int k = std::min(n, 3);
        std::partial_sort(order, order + k, order + n,
                          [&](int a, int b) { return costs[a] < costs[b]; });
        float photo = 0.0f, total = 0.0f;
        uint32_t mask = 0;
        for (int i = 0; i < k; ++i) {
          photo += costs[order[i]];
          total += costs[order[i]] + GeometricTerm(x, y, h.depth, order[i]);
          mask |= 1u << order[i];
        }
        photo_[idx] = photo / k;
        cost_[idx] = total / k;
        views_[idx] = mask;
      }
    });
  }

  // `explore`: also try random depths and normals (the coarsest level, which starts from
  // random hypotheses); finer levels and the geometric pass only perturb what they have.
  void Sweep(int iteration, bool explore) {
    for (int color = 0; color < 2; ++color) {
      Parallel([&](int y) {
        for (int x = (y + color) & 1; x < width_; x += 2) UpdatePixel(x, y, iteration, explore);
      });
    }
  }

  DepthNormalMap Result() const {
    DepthNormalMap map;
    map.depth.create(height_, width_, CV_32FC1);
    map.normal.create(height_, width_, CV_32FC3);
    map.cost.create(height_, width_, CV_32FC1);
    for (int y = 0; y < height_; ++y) {
      for (int x = 0; x < width_; ++x) {
        const size_t idx = Index(x, y);
        const bool valid = photo_[idx] < kMaxCost;
        map.depth.at<float>(y, x) = valid ? depth_[idx] : 0.0f;
        const Eigen::Vector3f& n = normal_[idx];
        map.normal.at<cv::Vec3f>(y, x) =
            valid ? cv::Vec3f(n.x(), n.y(), n.z()) : cv::Vec3f(0, 0, 0);
        map.cost.at<float>(y, x) = photo_[idx];
      }
    }
    return map;
  }

 private:
  struct Patch {
    float weight[kMaxSamples];
    float value[kMaxSamples];
    float weight_sum = 0.0f;
    float mean = 0.0f;
    float variance = 0.0f;
  };

  size_t Index(int x, int y) const { return static_cast<size_t>(y) * width_ + x; }
  int NumViews() const { return static_cast<int>(sources_.size()); }

  // Rows in parallel: on the shared pool, or on `options.threads` threads (the caller's
  // thread among them).
  template <typename Fn>
  void Parallel(Fn&& fn) {
    if (options_.threads == 1) {
      for (int y = 0; y < height_; ++y) fn(y);
      return;
    }
    if (options_.threads > 1 && !pool_) pool_ = std::make_unique<ThreadPool>(options_.threads - 1);
    ThreadPool& pool = pool_ ? *pool_ : ThreadPool::Shared();
    pool.ParallelFor(0, static_cast<size_t>(height_), [&](size_t y) { fn(static_cast<int>(y)); });
  }

  Eigen::Vector3f Ray(int x, int y) const {
    return calibration_inverse_ * Eigen::Vector3f(static_cast<float>(x), static_cast<float>(y), 1);
  }

  float RandomDepth(Random* random) const {
    return 1.0f / (inverse_min_ + random->Uniform() * (inverse_max_ - inverse_min_));
  }

  Eigen::Vector3f RandomNormal(int x, int y, Random* random) const {
    const float z = 2.0f * random->Uniform() - 1.0f;
    const float phi = 2.0f * static_cast<float>(M_PI) * random->Uniform();
    const float r = std::sqrt(std::max(0.0f, 1.0f - z * z));
    Eigen::Vector3f n(r * std::cos(phi), r * std::sin(phi), z);
    if (n.dot(Ray(x, y)) > 0) n = -n;
    return n;
  }

  Hypothesis RandomHypothesis(int x, int y, Random* random) const {
    Hypothesis h;
    h.depth = RandomDepth(random);
    h.normal = RandomNormal(x, y, random);
    return h;
  }

  bool MakePatch(int x, int y, Patch* patch) const {
    const float center = ref_.gray.at<float>(y, x);
    float sum = 0.0f, sum_v = 0.0f, sum_vv = 0.0f;
    for (size_t i = 0; i < offsets_.size(); ++i) {
      const int px = std::clamp(x + offsets_[i].x(), 0, width_ - 1);
      const int py = std::clamp(y + offsets_[i].y(), 0, height_ - 1);
      const float v = ref_.gray.at<float>(py, px);
      const int diff = std::min(255, static_cast<int>(std::abs(v - center) + 0.5f));
      const float w = std::exp(-spatial_[i] - color_lut_[diff]);
      patch->weight[i] = w;
      patch->value[i] = v;
      sum += w;
      sum_v += w * v;
      sum_vv += w * v * v;
    }
    for (int i = num_samples_; i < padded_samples_; ++i) {
      patch->weight[i] = 0.0f;
      patch->value[i] = 0.0f;
    }
    patch->weight_sum = sum;
    patch->mean = sum_v / sum;
    patch->variance = sum_vv / sum - patch->mean * patch->mean;
    // A flat patch (e.g. sky, a blank wall) matches anything: no depth from it.
    return patch->variance > 0.25f;
  }

  float PhotometricCost(const Patch& patch, int x, int y, const Hypothesis& h, int view) const {
    const SourceGeometry& s = sources_[view];
    const Eigen::Vector3f point = h.depth * Ray(x, y);
    const float distance = -h.normal.dot(point);  // Plane: n . X + distance = 0.
    if (distance <= 1e-6f) return kMaxCost;
    const Eigen::Vector3f c = calibration_inverse_.transpose() * h.normal / distance;
    float hm[9];
    for (int r = 0; r < 3; ++r) {
      for (int col = 0; col < 3; ++col) {
        hm[3 * r + col] = s.homography_a(r, col) - s.homography_b[r] * c[col];
      }
    }
    WindowSums sums;
    const auto kernel = HasAvx2() ? WindowSumsAvx2 : WindowSumsScalar;
    if (!kernel(hm, static_cast<float>(x), static_cast<float>(y), offset_x_, offset_y_,
                patch.weight, patch.value, padded_samples_, s.pixels, s.step, s.max_u, s.max_v,
                &sums)) {
      return kMaxCost;
    }
    const float sum = sums.sum, sum_ss = sums.sum_ss, sum_rs = sums.sum_rs;
    const float mean = sum / patch.weight_sum;
    const float variance = sum_ss / patch.weight_sum - mean * mean;
    if (variance <= 1e-3f) return kMaxCost;
    const float covariance = sum_rs / patch.weight_sum - patch.mean * mean;
    const float ncc = covariance / std::sqrt(patch.variance * variance);
    return std::clamp(1.0f - ncc, 0.0f, kMaxCost);
  }

  // Forward-backward reprojection error through the source's depth map, in pixels.
  // Forward-backward reprojection error through the source's depth map, in pixels: the
  // pixel at `depth` goes to the source (A (x, y, 1) depth + b), takes the source's depth
  // there, and comes back (C (u, v, 1) depth_s - d).
  float ForwardBackwardError(int x, int y, float depth, const SourceGeometry& s) const {
    const Eigen::Vector3f pixel(static_cast<float>(x), static_cast<float>(y), 1.0f);
    const Eigen::Vector3f projected = depth * (s.homography_a * pixel) + s.homography_b;
    if (projected.z() <= 0) return std::numeric_limits<float>::infinity();
    const float u = projected.x() / projected.z(), v = projected.y() / projected.z();
    const float source_depth = SampleDepth(*s.depth, u, v);
    if (source_depth <= 0) return std::numeric_limits<float>::infinity();
    const Eigen::Vector3f back = source_depth * (s.back_c * Eigen::Vector3f(u, v, 1.0f)) - s.back_d;
    if (back.z() <= 0) return std::numeric_limits<float>::infinity();
    const float dx = back.x() / back.z() - static_cast<float>(x);
    const float dy = back.y() / back.z() - static_cast<float>(y);
    return std::sqrt(dx * dx + dy * dy);
  }

  float GeometricTerm(int x, int y, float depth, int view) const {
    if (!geometric_) return 0.0f;
    return options_.geom_weight *
           std::min(ForwardBackwardError(x, y, depth, sources_[view]), options_.geom_max_error);
  }

  // Weighted mean of per-view costs; views with weight 0 are skipped.
  static float Aggregate(const float* costs, const float* weights, int n) {
    float sum = 0.0f, weight_sum = 0.0f;
    for (int j = 0; j < n; ++j) {
      if (weights[j] <= 0) continue;
      sum += weights[j] * costs[j];
      weight_sum += weights[j];
    }
    return weight_sum > 0 ? sum / weight_sum : kMaxCost;
  }

  void UpdatePixel(int x, int y, int iteration, bool explore) {
    Patch patch;
    if (!MakePatch(x, y, &patch)) return;
    const size_t idx = Index(x, y);
    const int n = NumViews();

    // Candidates: the current hypothesis and the best of each checkerboard region.
    Hypothesis candidates[kMaxCandidates];
    int num_candidates = 0;
    candidates[num_candidates++] = {depth_[idx], normal_[idx]};
    for (const std::vector<Eigen::Vector2i>& region : regions_) {
      float best = std::numeric_limits<float>::infinity();
      size_t best_idx = 0;
      for (const Eigen::Vector2i& o : region) {
        const int nx = x + o.x(), ny = y + o.y();
        if (nx < 0 || ny < 0 || nx >= width_ || ny >= height_) continue;
        const size_t nidx = Index(nx, ny);
        if (cost_[nidx] < best) {
          best = cost_[nidx];
          best_idx = nidx;
        }
      }
      if (best < kMaxCost) candidates[num_candidates++] = {depth_[best_idx], normal_[best_idx]};
    }

    float photo[kMaxCandidates][kMaxViews];
    float total[kMaxCandidates][kMaxViews];
    for (int k = 0; k < num_candidates; ++k) {
      // Converged neighbours often carry the same hypothesis: score it once.
      int same = -1;
      for (int m = 0; m < k && same < 0; ++m) {
        if (candidates[m].depth == candidates[k].depth &&
            candidates[m].normal == candidates[k].normal) {
          same = m;
        }
      }
      for (int j = 0; j < n; ++j) {
        if (same >= 0) {
          photo[k][j] = photo[same][j];
          continue;
        }
        photo[k][j] = PhotometricCost(patch, x, y, candidates[k], j);
      }
    }

    // View selection from the cost matrix (ACMH).
    const float good =
        options_.good_cost * std::exp(-static_cast<float>(iteration * iteration) / 90.0f);
    float weights[kMaxViews];
    uint32_t mask = 0;
    for (int j = 0; j < n; ++j) {
      int num_good = 0, num_bad = 0;
      float confidence = 0.0f;
      for (int k = 0; k < num_candidates; ++k) {
        const float c = photo[k][j];
        if (c < good) {
          ++num_good;
          confidence += std::exp(-c * c / (2.0f * options_.weight_sigma * options_.weight_sigma));
        } else if (c > options_.bad_cost) {
          ++num_bad;
        }
      }
      weights[j] = 0.0f;
      if (num_good > options_.min_good && num_bad < options_.max_bad) {
        weights[j] = confidence / static_cast<float>(num_good);
        mask |= 1u << j;
      }
    }
    if (mask == 0) {
      // No view stands out: keep the views that served this pixel before.
      for (int j = 0; j < n; ++j) weights[j] = (views_[idx] >> j) & 1u ? 1.0f : 0.0f;
      mask = views_[idx];
    }
    if (mask == 0) return;

    // The geometric term, for the views that count only.
    for (int k = 0; k < num_candidates; ++k) {
      for (int j = 0; j < n; ++j) {
        total[k][j] = weights[j] > 0 ? photo[k][j] + GeometricTerm(x, y, candidates[k].depth, j)
                                     : photo[k][j];
      }
    }
    int best_k = 0;
    float best_total = std::numeric_limits<float>::infinity();
    for (int k = 0; k < num_candidates; ++k) {
      const float c = Aggregate(total[k], weights, n);
      if (c < best_total) {
        best_total = c;
        best_k = k;
      }
    }
    Hypothesis current = candidates[best_k];
    float current_photo = Aggregate(photo[best_k], weights, n);

    // Refinement: random and perturbed depths and normals, alone and together.
    Random random(x, y, static_cast<uint32_t>(iteration + 1));
    const float scale =
        std::max(0.005f, options_.perturbation / static_cast<float>(1 << std::min(iteration, 8)));
    Hypothesis trials[6];
    const float random_depth = RandomDepth(&random);
    const Eigen::Vector3f random_normal = RandomNormal(x, y, &random);
    const float perturbed_depth = std::clamp(
        current.depth * (1.0f + scale * (2.0f * random.Uniform() - 1.0f)), depth_min_, depth_max_);
    Eigen::Vector3f perturbed_normal =
        (current.normal + scale * static_cast<float>(M_PI) *
                              Eigen::Vector3f(2 * random.Uniform() - 1, 2 * random.Uniform() - 1,
                                              2 * random.Uniform() - 1))
            .normalized();
    if (perturbed_normal.dot(Ray(x, y)) >= 0) perturbed_normal = current.normal;
    trials[0] = {random_depth, current.normal};
    trials[1] = {current.depth, random_normal};
    trials[2] = {random_depth, random_normal};
    trials[3] = {perturbed_depth, current.normal};
    trials[4] = {current.depth, perturbed_normal};
    trials[5] = {perturbed_depth, perturbed_normal};
    for (int t = explore ? 0 : 3; t < 6; ++t) {
      const Hypothesis& trial = trials[t];
      float trial_photo[kMaxViews], trial_total[kMaxViews];
      for (int j = 0; j < n; ++j) {
        if (weights[j] <= 0) {
          trial_photo[j] = trial_total[j] = kMaxCost;
          continue;
        }
        trial_photo[j] = PhotometricCost(patch, x, y, trial, j);
        trial_total[j] = trial_photo[j] + GeometricTerm(x, y, trial.depth, j);
      }
      const float c = Aggregate(trial_total, weights, n);
      if (c < best_total) {
        best_total = c;
        current = trial;
        current_photo = Aggregate(trial_photo, weights, n);
      }
    }
    depth_[idx] = current.depth;
    normal_[idx] = current.normal;
    cost_[idx] = best_total;
    photo_[idx] = current_photo;
    views_[idx] = mask;
  }

  const StereoView& ref_;
  const PatchMatchOptions& options_;
  const bool geometric_;
  const int width_;
  const int height_;
  const float inverse_min_;
  const float inverse_max_;
  const float depth_min_;
  const float depth_max_;
  Eigen::Matrix3f calibration_inverse_;
  std::vector<SourceGeometry> sources_;
  std::vector<Eigen::Vector2i> offsets_;
  std::vector<float> spatial_;
  int num_samples_ = 0;
  int padded_samples_ = 0;
  float offset_x_[kMaxSamples] = {};
  float offset_y_[kMaxSamples] = {};
  float color_lut_[256];
  std::array<std::vector<Eigen::Vector2i>, 8> regions_;
  std::vector<float> depth_;
  std::vector<Eigen::Vector3f> normal_;
  std::vector<float> cost_;   // Aggregated cost with the geometric term: what propagation compares.
  std::vector<float> photo_;  // Its photometric part.
  std::vector<uint32_t> views_;
  std::unique_ptr<ThreadPool> pool_;
};

}  // namespace

float SampleDepth(const cv::Mat& depth, float u, float v) {
  if (!(u > -0.5f && v > -0.5f && u < depth.cols - 0.5f && v < depth.rows - 0.5f)) return 0.0f;
  const int u0 = static_cast<int>(std::floor(u)), v0 = static_cast<int>(std::floor(v));
  if (u0 >= 0 && v0 >= 0 && u0 + 1 < depth.cols && v0 + 1 < depth.rows) {
    const float d00 = depth.at<float>(v0, u0), d01 = depth.at<float>(v0, u0 + 1);
    const float d10 = depth.at<float>(v0 + 1, u0), d11 = depth.at<float>(v0 + 1, u0 + 1);
    const float lo = std::min(std::min(d00, d01), std::min(d10, d11));
    const float hi = std::max(std::max(d00, d01), std::max(d10, d11));
    if (lo > 0 && hi <= 1.05f * lo) {
      const float fu = u - u0, fv = v - v0;
      const float top = d00 + fu * (d01 - d00), bottom = d10 + fu * (d11 - d10);
      return top + fv * (bottom - top);
    }
  }
  const int ui = std::clamp(static_cast<int>(std::lround(u)), 0, depth.cols - 1);
  const int vi = std::clamp(static_cast<int>(std::lround(v)), 0, depth.rows - 1);
  return depth.at<float>(vi, ui);
}

DepthNormalMap EstimateDepthMap(const StereoView& reference, const std::vector<StereoView>& sources,
                                float depth_min, float depth_max, const PatchMatchOptions& options,
                                const Progress& progress) {
  PZ_CHECK(options.Check());
  PZ_CHECK(!sources.empty());
  const int longer = std::max(reference.gray.cols, reference.gray.rows);
  int levels = 0;
  while ((longer >> levels) > options.coarse_max_size) ++levels;
  DepthNormalMap previous;
  for (int level = levels; level >= 0; --level) {
    const float factor = 1.0f / static_cast<float>(1 << level);
    auto size_at = [&](const StereoView& view) {
      return cv::Size(std::max(1, static_cast<int>(std::lround(view.gray.cols * factor))),
                      std::max(1, static_cast<int>(std::lround(view.gray.rows * factor))));
    };
    StereoView ref_level =
        level == 0 ? reference
                   : ScaleView(reference, size_at(reference).width, size_at(reference).height);
    std::vector<StereoView> source_levels;
    for (const StereoView& source : sources) {
      source_levels.push_back(
          level == 0 ? source : ScaleView(source, size_at(source).width, size_at(source).height));
      source_levels.back().depth = cv::Mat();
    }
    PatchMatcher matcher(ref_level, source_levels, depth_min, depth_max, options, false);
    matcher.Initialise(level == levels ? nullptr : &previous);
    const int sweeps = level == levels ? options.num_iterations : options.num_fine_iterations;
    for (int i = 0; i < sweeps; ++i) {
      progress.ThrowIfCancelled();
      matcher.Sweep(level == levels ? i : i + 1, level == levels);
    }
    previous = matcher.Result();
  }
  return previous;
}

DepthNormalMap RefineGeometric(const StereoView& reference, const std::vector<StereoView>& sources,
                               const DepthNormalMap& initial, float depth_min, float depth_max,
                               const PatchMatchOptions& options, const Progress& progress) {
  PZ_CHECK(options.Check());
  PZ_CHECK_EQ(initial.depth.cols, reference.gray.cols);
  PZ_CHECK_EQ(initial.depth.rows, reference.gray.rows);
  PatchMatcher matcher(reference, sources, depth_min, depth_max, options, true);
  matcher.Initialise(&initial);
  const int sweeps = options.num_geometric_iterations;
  for (int i = 0; i < sweeps; ++i) {
    progress.ThrowIfCancelled();
    matcher.Sweep(options.num_iterations + i, false);
  }
  return matcher.Result();
}

size_t FilterDepthMap(DepthNormalMap* map, const StereoView& reference,
                      const std::vector<StereoView>& sources, const DepthFilterOptions& options) {
  PZ_CHECK(options.Check());
  const Eigen::Matrix3f calibration_inverse = reference.calibration.inverse();
  std::vector<SourceGeometry> geometry;
  for (const StereoView& source : sources) {
    if (!source.depth.empty()) {
      geometry.push_back(MakeSourceGeometry(reference, calibration_inverse, source));
    }
  }
  std::atomic<size_t> kept{0};
  ThreadPool::Shared().ParallelFor(0, static_cast<size_t>(map->depth.rows), [&](size_t row) {
    const int y = static_cast<int>(row);
    size_t kept_row = 0;
    for (int x = 0; x < map->depth.cols; ++x) {
      float& depth = map->depth.at<float>(y, x);
      if (depth <= 0) continue;
      bool keep = map->cost.at<float>(y, x) <= options.max_cost;
      if (keep && options.min_consistent_views > 0) {
        const Eigen::Vector3f point =
            depth * (calibration_inverse *
                     Eigen::Vector3f(static_cast<float>(x), static_cast<float>(y), 1));
        int consistent = 0;
        for (const SourceGeometry& g : geometry) {
          const Eigen::Vector3f in_source = g.rotation * point + g.translation;
          if (in_source.z() <= 0) continue;
          const Eigen::Vector3f p = g.calibration * in_source;
          const float u = p.x() / p.z(), v = p.y() / p.z();
          const float source_depth = SampleDepth(*g.depth, u, v);
          if (source_depth <= 0) continue;
          if (std::abs(source_depth - in_source.z()) > options.max_relative_depth * source_depth)
            continue;
          const Eigen::Vector3f back =
              g.calibration_inverse * Eigen::Vector3f(u, v, 1) * source_depth;
          const Eigen::Vector3f in_reference = g.rotation.transpose() * (back - g.translation);
          const Eigen::Vector3f q = reference.calibration * in_reference;
          const float dx = q.x() / q.z() - static_cast<float>(x),
                      dy = q.y() / q.z() - static_cast<float>(y);
          if (dx * dx + dy * dy <= options.max_reprojection_px * options.max_reprojection_px)
            ++consistent;
        }
        keep = consistent >= options.min_consistent_views;
      }
      if (keep) {
        ++kept_row;
      } else {
        depth = 0.0f;
        map->normal.at<cv::Vec3f>(y, x) = cv::Vec3f(0, 0, 0);
      }
    }
    kept += kept_row;
  });
  return kept.load();
}

}  // namespace piazza::dense
