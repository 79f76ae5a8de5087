#include "core/features/matching.h"

#include <opencv2/core.hpp>

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#if defined(__linux__)
#include <sys/syscall.h>
#include <unistd.h>
#endif
#define PIAZZA_HAVE_AVX2_KERNEL 1
#endif

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <utility>

#include "core/util/check.h"

namespace piazza {
namespace {

constexpr int kNoMatch = -1;

struct NearestTwo {
  int best = kNoMatch;
  float best_squared = std::numeric_limits<float>::max();  // Squared L2 distances.
  float second_squared = std::numeric_limits<float>::max();

  void Offer(int index, float squared) {
    if (squared >= second_squared) return;  // The common case: neither of the two nearest.
    if (squared < best_squared) {
      second_squared = best_squared;
      best_squared = squared;
      best = index;
    } else if (squared < second_squared) {
      second_squared = squared;
    }
  }
  // A distance known not to be the nearest (its index does not matter).
  void OfferSecond(float squared) { second_squared = std::min(second_squared, squared); }
  // Lowe's ratio test and the absolute distance test on L2 distances.
  int Accepted(const MatchOptions& options, bool has_second) const {
    if (best == kNoMatch) return kNoMatch;
    const double best_distance = std::sqrt(std::max(0.0f, best_squared));
    if (best_distance > options.max_distance) return kNoMatch;
    if (has_second &&
        best_distance >= options.max_ratio * std::sqrt(std::max(0.0f, second_squared))) {
      return kNoMatch;
    }
    return best;
  }
};

std::vector<float> SquaredNorms(const cv::Mat& descriptors) {
  std::vector<float> norms(descriptors.rows);
  for (int i = 0; i < descriptors.rows; ++i) {
    norms[i] = static_cast<float>(descriptors.row(i).dot(descriptors.row(i)));
  }
  return norms;
}

#ifdef PIAZZA_HAVE_AVX2_KERNEL
// out[i * rows_b + j] = a_i . b_j for rows of length `dim` (a multiple of 8), with AVX2 and
// FMA: a 3 x 4 block of dot products at a time in twelve accumulators. The project builds
// for baseline x86-64, so this is compiled for AVX2 alone and chosen at run time.
#define PIAZZA_AVX2 __attribute__((target("avx2,fma")))

// The four sums of four vectors.
PIAZZA_AVX2 inline __m128 Reduce4(__m256 c0, __m256 c1, __m256 c2, __m256 c3) {
  const __m256 s = _mm256_hadd_ps(_mm256_hadd_ps(c0, c1), _mm256_hadd_ps(c2, c3));
  return _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
}

// c0 += x0 y, c1 += x1 y, c2 += x2 y (inlined: the accumulators stay in registers).
PIAZZA_AVX2 __attribute__((always_inline)) inline void Fma3(__m256 x0, __m256 x1, __m256 x2,
                                                            __m256 y, __m256& c0, __m256& c1,
                                                            __m256& c2) {
  c0 = _mm256_fmadd_ps(x0, y, c0);
  c1 = _mm256_fmadd_ps(x1, y, c1);
  c2 = _mm256_fmadd_ps(x2, y, c2);
}

PIAZZA_AVX2 inline float Dot(const float* x, const float* y, int dim) {
  __m256 sum = _mm256_setzero_ps();
  for (int k = 0; k < dim; k += 8) {
    sum = _mm256_fmadd_ps(_mm256_loadu_ps(x + k), _mm256_loadu_ps(y + k), sum);
  }
  const __m128 half = _mm_add_ps(_mm256_castps256_ps128(sum), _mm256_extractf128_ps(sum, 1));
  const __m128 pair = _mm_add_ps(half, _mm_movehl_ps(half, half));
  return _mm_cvtss_f32(_mm_add_ss(pair, _mm_shuffle_ps(pair, pair, 1)));
}

// out[i * stride + j] for rows [0, rows_a) of a and [0, rows_b) of b.
PIAZZA_AVX2 void DotsAvx2Block(const float* a, int rows_a, const float* b, int rows_b, int dim,
                               float* out, int stride) {
  int i = 0;
  for (; i + 3 <= rows_a; i += 3) {
    const float* a0 = a + static_cast<size_t>(i) * dim;
    const float* a1 = a0 + dim;
    const float* a2 = a1 + dim;
    int j = 0;
    for (; j + 4 <= rows_b; j += 4) {
      const float* b0 = b + static_cast<size_t>(j) * dim;
      // Twelve named accumulators (an array indexed in loops would live in memory at -O2).
      __m256 c00 = _mm256_setzero_ps(), c01 = c00, c02 = c00, c03 = c00;
      __m256 c10 = c00, c11 = c00, c12 = c00, c13 = c00;
      __m256 c20 = c00, c21 = c00, c22 = c00, c23 = c00;
      const float* b1 = b0 + dim;
      const float* b2 = b1 + dim;
      const float* b3 = b2 + dim;
      for (int k = 0; k < dim; k += 8) {
        const __m256 x0 = _mm256_loadu_ps(a0 + k);
        const __m256 x1 = _mm256_loadu_ps(a1 + k);
        const __m256 x2 = _mm256_loadu_ps(a2 + k);
        Fma3(x0, x1, x2, _mm256_loadu_ps(b0 + k), c00, c10, c20);
        Fma3(x0, x1, x2, _mm256_loadu_ps(b1 + k), c01, c11, c21);
        Fma3(x0, x1, x2, _mm256_loadu_ps(b2 + k), c02, c12, c22);
        Fma3(x0, x1, x2, _mm256_loadu_ps(b3 + k), c03, c13, c23);
      }
      float* o = out + static_cast<size_t>(i) * stride + j;
      _mm_storeu_ps(o, Reduce4(c00, c01, c02, c03));
      _mm_storeu_ps(o + stride, Reduce4(c10, c11, c12, c13));
      _mm_storeu_ps(o + 2 * static_cast<size_t>(stride), Reduce4(c20, c21, c22, c23));
    }
    for (; j < rows_b; ++j) {
      const float* bj = b + static_cast<size_t>(j) * dim;
      for (int r = 0; r < 3; ++r) {
        out[static_cast<size_t>(i + r) * stride + j] =
            Dot(a0 + static_cast<size_t>(r) * dim, bj, dim);
      }
    }
  }
  for (; i < rows_a; ++i) {
    for (int j = 0; j < rows_b; ++j) {
      out[static_cast<size_t>(i) * stride + j] =
          Dot(a + static_cast<size_t>(i) * dim, b + static_cast<size_t>(j) * dim, dim);
    }
  }
}

// out = a * b^T (rows_a x rows_b, row-major) for rows of length `dim` (a multiple of 8),
// with AVX2 and FMA: 3 x 4 blocks of dot products in twelve accumulators, over chunks of b
// small enough to stay in cache while every row of a passes. The project builds for
// baseline x86-64, so this is compiled for AVX2 alone and chosen at run time.
PIAZZA_AVX2 void DotsAvx2(const float* a, int rows_a, const float* b, int rows_b, int dim,
                          float* out) {
  constexpr int kChunkRows = 96;  // 48 KiB of 128-float descriptors.
  for (int j = 0; j < rows_b; j += kChunkRows) {
    DotsAvx2Block(a, rows_a, b + static_cast<size_t>(j) * dim, std::min(kChunkRows, rows_b - j),
                  dim, out + j, rows_b);
  }
}

bool HasAvx2() {
  static const bool has = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return has;
}

// --- AVX-512: a GEMM micro-kernel against packed columns --------------------------------------
// The second set's rows are packed once per pair into panels of kPanelColumns rows stored
// column by column (panel[k * kPanelColumns + c] = b[panel_start + c][k], zero past the last
// row), so one 512-bit load holds component k of 16 descriptors. A block of kKernelRows rows
// of the first set then takes 2 x kKernelRows fused multiply-adds per component, each lane
// summing one dot product: 24 accumulators, no horizontal sums, nothing leaves registers
// until the block is done. A panel (16 KiB for 128-float descriptors) stays in L1 while every
// row of a passes.
#define PIAZZA_AVX512 __attribute__((target("avx512f")))
constexpr int kPanelColumns = 32;
constexpr int kKernelRows = 12;

bool HasAvx512() {
  static const bool has = __builtin_cpu_supports("avx512f");
  return has;
}

int PaddedColumns(int rows_b) {
  return (rows_b + kPanelColumns - 1) / kPanelColumns * kPanelColumns;
}

void PackPanels(const cv::Mat& b, std::vector<float>& panels) {
  const int dim = b.cols;
  panels.assign(static_cast<size_t>(PaddedColumns(b.rows)) * dim, 0.0f);
  for (int j = 0; j < b.rows; ++j) {
    float* column = panels.data() + static_cast<size_t>(j / kPanelColumns) * dim * kPanelColumns +
                    j % kPanelColumns;
    const float* row = b.ptr<float>(j);
    for (int k = 0; k < dim; ++k) column[static_cast<size_t>(k) * kPanelColumns] = row[k];
  }
}

// out[r * stride + c] = a_r . b_c for R rows of a and one panel's 32 columns.
template <int R>
PIAZZA_AVX512 void Avx512Kernel(const float* a, int dim, const float* panel, float* out,
                                size_t stride) {
  __m512 low[R], high[R];
#pragma GCC unroll 12
  for (int r = 0; r < R; ++r) low[r] = high[r] = _mm512_setzero_ps();
  for (int k = 0; k < dim; ++k) {
    const __m512 b0 = _mm512_loadu_ps(panel + static_cast<size_t>(k) * kPanelColumns);
    const __m512 b1 = _mm512_loadu_ps(panel + static_cast<size_t>(k) * kPanelColumns + 16);
#pragma GCC unroll 12
    for (int r = 0; r < R; ++r) {
      const __m512 x = _mm512_set1_ps(a[static_cast<size_t>(r) * dim + k]);
      low[r] = _mm512_fmadd_ps(x, b0, low[r]);
      high[r] = _mm512_fmadd_ps(x, b1, high[r]);
    }
  }
#pragma GCC unroll 12
  for (int r = 0; r < R; ++r) {
    _mm512_storeu_ps(out + r * stride, low[r]);
    _mm512_storeu_ps(out + r * stride + 16, high[r]);
  }
}

template <int... R>
void Avx512Rest(int rows, const float* a, int dim, const float* panel, float* out, size_t stride,
                std::integer_sequence<int, R...>) {
  // rows in [1, kKernelRows): the instantiation for exactly that many rows.
  ((rows == R + 1 ? Avx512Kernel<R + 1>(a, dim, panel, out, stride) : void()), ...);
}

// --- AMX: tiles of bfloat16 products summed in float -------------------------------------------
// TDPBF16PS multiplies a 16 x 32 tile of bfloat16 (16 rows of the first set, 32 components)
// with a 32 x 16 one (32 components of 16 rows of the second set, pairs of components
// interleaved as the instruction wants) into a 16 x 16 tile of float sums. Rows of both sets
// are split into bfloat16 parts (ToBfloat16Parts) and padded with zero rows to whole 32-row
// blocks; each step holds 2 x 2 result tiles, two of each input.
#define PIAZZA_AMX __attribute__((target("amx-tile,amx-bf16,avx512f,avx512bf16")))
// GCC 12 warns inside its own AVX-512 intrinsics (an "undefined" source operand, by design),
// down to the row scan below.
#pragma GCC diagnostic push
#if !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
constexpr int kAmxRows = 32;  // Rows of either set per 2 x 2 tiles.

bool HasAmx() {
  static const bool has = [] {
#if defined(__clang__) && __clang_major__ < 16
    return false;  // Clang before 16 cannot ask for AMX; the GCC build (the product) does.
#else
    if (!__builtin_cpu_supports("amx-tile") || !__builtin_cpu_supports("amx-bf16") ||
        !__builtin_cpu_supports("avx512bf16")) {
      return false;
    }
#endif
#if defined(__linux__)
    // Linux hands out the tile state only on request (once per process).
    constexpr long kRequestPermission = 0x1023;  // ARCH_REQ_XCOMP_PERM
    constexpr long kTileData = 18;               // XFEATURE_XTILEDATA
    return syscall(SYS_arch_prctl, kRequestPermission, kTileData) == 0;
#else
    return false;
#endif
  }();
  return has;
}

struct TileConfig {
  uint8_t palette = 1;
  uint8_t start_row = 0;
  uint8_t reserved[14] = {};
  uint16_t bytes_per_row[16] = {};
  uint8_t rows[16] = {};
};

// Each row x of `m` split into bfloat16 parts, x = hi + lo + (what neither holds: below 2^-16
// of x), written as three blocks of m.cols components, in the order `parts` gives (0: hi,
// 1: lo); rows_padded rows, zeros past m.rows. With [hi, lo, hi] for one set and [hi, hi, lo]
// for the other, one product of 3 m.cols components is a.b less a_lo.b_lo: a float's
// accuracy from bfloat16 tiles. (The engine's descriptors are rounded to half precision, 11
// significant bits, which hi and lo hold exactly.)
PIAZZA_AMX void ToBfloat16Parts(const cv::Mat& m, int rows_padded, const std::array<int, 3>& parts,
                                std::vector<uint16_t>& out) {
  const int dim = m.cols;
  const size_t width = static_cast<size_t>(3) * dim;
  out.assign(static_cast<size_t>(rows_padded) * width, 0);
  for (int i = 0; i < m.rows; ++i) {
    const float* row = m.ptr<float>(i);
    uint16_t* dst = out.data() + static_cast<size_t>(i) * width;
    for (int k = 0; k < dim; k += 32) {
      const __m512 x0 = _mm512_loadu_ps(row + k), x1 = _mm512_loadu_ps(row + k + 16);
      const __m512bh hi = _mm512_cvtne2ps_pbh(x1, x0);
      const __m512i hi_bits = reinterpret_cast<const __m512i&>(hi);
      // hi back to float: each bfloat16 is the upper half of its float.
      const __m512 hi0 = _mm512_castsi512_ps(
          _mm512_slli_epi32(_mm512_cvtepu16_epi32(_mm512_castsi512_si256(hi_bits)), 16));
      const __m512 hi1 = _mm512_castsi512_ps(
          _mm512_slli_epi32(_mm512_cvtepu16_epi32(_mm512_extracti64x4_epi64(hi_bits, 1)), 16));
      const __m512bh lo = _mm512_cvtne2ps_pbh(_mm512_sub_ps(x1, hi1), _mm512_sub_ps(x0, hi0));
      for (int block = 0; block < 3; ++block) {
        const __m512bh& part = parts[block] == 0 ? hi : lo;
        _mm512_storeu_si512(dst + static_cast<size_t>(block) * dim + k,
                            reinterpret_cast<const __m512i&>(part));
      }
    }
  }
}

// B tiles: for every 16 rows of the second set (bfloat16, row-major) and every 32 components,
// one 16 x 64-byte tile whose row p holds components 2p and 2p+1 of each of the 16 rows.
void PackTiles(const std::vector<uint16_t>& rows, int num_rows, int dim,
               std::vector<uint32_t>& out) {
  const int chunks = dim / 32;
  out.assign(static_cast<size_t>(num_rows / 16) * chunks * 256, 0);
  const uint32_t* pairs = reinterpret_cast<const uint32_t*>(rows.data());  // Two components.
  const int pairs_per_row = dim / 2;
  for (int j = 0; j < num_rows; ++j) {
    uint32_t* block = out.data() + static_cast<size_t>(j / 16) * chunks * 256;
    for (int p = 0; p < pairs_per_row; ++p) {
      block[(p / 16) * 256 + (p % 16) * 16 + j % 16] =
          pairs[static_cast<size_t>(j) * pairs_per_row + p];
    }
  }
}

// out[r * stride + c] = a_r . b_c for rows [0, rows_a) of a (a multiple of 32; bfloat16 rows)
// and every column of the packed tiles (cols, a multiple of 32).
PIAZZA_AMX void DotsAmx(const uint16_t* a, int rows_a, const uint32_t* tiles, int cols, int dim,
                        float* out, size_t stride) {
  TileConfig config;
  for (int t = 0; t < 8; ++t) {
    config.rows[t] = 16;
    config.bytes_per_row[t] = 64;
  }
  _tile_loadconfig(&config);
  const int chunks = dim / 32;
  const size_t a_stride = static_cast<size_t>(dim) * sizeof(uint16_t);
  const size_t out_stride = stride * sizeof(float);
  for (int c = 0; c < cols; c += kAmxRows) {
    const uint32_t* b0 = tiles + static_cast<size_t>(c / 16) * chunks * 256;
    const uint32_t* b1 = b0 + static_cast<size_t>(chunks) * 256;
    for (int r = 0; r < rows_a; r += kAmxRows) {
      const uint16_t* a0 = a + static_cast<size_t>(r) * dim;
      const uint16_t* a1 = a0 + static_cast<size_t>(16) * dim;
      _tile_zero(0);
      _tile_zero(1);
      _tile_zero(2);
      _tile_zero(3);
      for (int k = 0; k < chunks; ++k) {
        _tile_loadd(4, a0 + k * 32, a_stride);
        _tile_loadd(5, a1 + k * 32, a_stride);
        _tile_loadd(6, b0 + k * 256, 64);
        _tile_loadd(7, b1 + k * 256, 64);
        _tile_dpbf16ps(0, 4, 6);
        _tile_dpbf16ps(1, 4, 7);
        _tile_dpbf16ps(2, 5, 6);
        _tile_dpbf16ps(3, 5, 7);
      }
      float* o = out + static_cast<size_t>(r) * stride + c;
      _tile_stored(0, o, out_stride);
      _tile_stored(1, o + 16, out_stride);
      _tile_stored(2, o + 16 * stride, out_stride);
      _tile_stored(3, o + 16 * stride + 16, out_stride);
    }
  }
  _tile_release();
}

// The row scan of ScanRowAvx2 below with 16 lanes and masks (see there).
PIAZZA_AVX512 int ScanRowAvx512(const float* dots, float norm_i, const float* norms2, int n, int i,
                                float* columns_best, float* columns_second, int* columns_index,
                                float* lane_best, float* lane_second, int* lane_index) {
  const __m512 infinity = _mm512_set1_ps(std::numeric_limits<float>::max());
  __m512 row_best = infinity, row_second = infinity;
  __m512i row_index = _mm512_set1_epi32(kNoMatch);
  __m512i lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i sixteen = _mm512_set1_epi32(16);
  const __m512 norm = _mm512_set1_ps(norm_i);
  const __m512 minus_two = _mm512_set1_ps(-2.0f);
  const __m512i row_id = _mm512_set1_epi32(i);
  int j = 0;
  for (; j + 16 <= n; j += 16, lanes = _mm512_add_epi32(lanes, sixteen)) {
    const __m512 squared = _mm512_fmadd_ps(minus_two, _mm512_loadu_ps(dots + j),
                                           _mm512_add_ps(norm, _mm512_loadu_ps(norms2 + j)));
    const __mmask16 row_closer = _mm512_cmp_ps_mask(squared, row_best, _CMP_LT_OQ);
    row_second = _mm512_mask_mov_ps(_mm512_min_ps(row_second, squared), row_closer, row_best);
    row_index = _mm512_mask_mov_epi32(row_index, row_closer, lanes);
    row_best = _mm512_mask_mov_ps(row_best, row_closer, squared);

    const __m512 best = _mm512_loadu_ps(columns_best + j);
    const __m512 second = _mm512_loadu_ps(columns_second + j);
    const __mmask16 closer = _mm512_cmp_ps_mask(squared, best, _CMP_LT_OQ);
    _mm512_storeu_ps(columns_second + j,
                     _mm512_mask_mov_ps(_mm512_min_ps(second, squared), closer, best));
    _mm512_mask_storeu_ps(columns_best + j, closer, squared);
    _mm512_mask_storeu_epi32(columns_index + j, closer, row_id);
  }
  _mm512_storeu_ps(lane_best, row_best);
  _mm512_storeu_ps(lane_second, row_second);
  _mm512_storeu_si512(lane_index, row_index);
  return j;
}
#pragma GCC diagnostic pop

// out (rows_a x PaddedColumns(rows_b), row stride `stride`) = a * b^T from packed panels.
void DotsAvx512(const float* a, int rows_a, const std::vector<float>& panels, int dim, float* out,
                size_t stride) {
  const size_t panel_size = static_cast<size_t>(dim) * kPanelColumns;
  const size_t num_panels = panels.size() / panel_size;
  for (size_t p = 0; p < num_panels; ++p) {
    const float* panel = panels.data() + p * panel_size;
    float* out_panel = out + p * kPanelColumns;
    int i = 0;
    for (; i + kKernelRows <= rows_a; i += kKernelRows) {
      Avx512Kernel<kKernelRows>(a + static_cast<size_t>(i) * dim, dim, panel,
                                out_panel + i * stride, stride);
    }
    if (i < rows_a) {
      Avx512Rest(rows_a - i, a + static_cast<size_t>(i) * dim, dim, panel, out_panel + i * stride,
                 stride, std::make_integer_sequence<int, kKernelRows - 1>());
    }
  }
}
#endif

// The two nearest of every column (row of the second set) so far, as separate arrays.
struct ColumnNearest {
  explicit ColumnNearest(int n)
      : best(n, std::numeric_limits<float>::max()),
        second(n, std::numeric_limits<float>::max()),
        index(n, kNoMatch) {}
  std::vector<float> best, second;
  std::vector<int> index;
};

// Columns [begin, n) of one row of squared distances |a_i|^2 + |b_j|^2 - 2 a_i.b_j: offers
// them to the row's two nearest and updates each column's two nearest with row i.
void ScanRow(const float* dots, float norm_i, const float* norms2, int begin, int n, int i,
             ColumnNearest& columns, NearestTwo& row) {
  for (int j = begin; j < n; ++j) {
    const float squared = norm_i + norms2[j] - 2.0f * dots[j];
    row.Offer(j, squared);
    if (squared < columns.second[j]) {
      if (squared < columns.best[j]) {
        columns.second[j] = columns.best[j];
        columns.best[j] = squared;
        columns.index[j] = i;
      } else {
        columns.second[j] = squared;
      }
    }
  }
}

// A row's two nearest from per-lane two nearest, merged in index order of the lanes' best so
// that ties keep the lower index (as the scalar scan does).
template <int kLanes>
NearestTwo MergeLanes(const float* lane_best, const float* lane_second, const int* lane_index) {
  std::array<int, kLanes> order;
  for (int lane = 0; lane < kLanes; ++lane) order[lane] = lane;
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return lane_index[a] < lane_index[b]; });
  NearestTwo row;
  for (const int lane : order) {
    if (lane_index[lane] != kNoMatch) row.Offer(lane_index[lane], lane_best[lane]);
    row.OfferSecond(lane_second[lane]);
  }
  return row;
}

#ifdef PIAZZA_HAVE_AVX2_KERNEL
// The same, eight columns at a time without branches (blends); the row's two nearest are
// kept per lane and merged at the end. Ties go to the lower index, as in the scalar scan.
PIAZZA_AVX2 NearestTwo ScanRowAvx2(const float* dots, float norm_i, const float* norms2, int n,
                                   int i, ColumnNearest& columns) {
  const __m256 infinity = _mm256_set1_ps(std::numeric_limits<float>::max());
  __m256 row_best = infinity, row_second = infinity;
  __m256i row_index = _mm256_set1_epi32(kNoMatch);
  __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const __m256i eight = _mm256_set1_epi32(8);
  const __m256 norm = _mm256_set1_ps(norm_i);
  const __m256 minus_two = _mm256_set1_ps(-2.0f);
  const __m256i row_id = _mm256_set1_epi32(i);
  int j = 0;
  for (; j + 8 <= n; j += 8, lanes = _mm256_add_epi32(lanes, eight)) {
    const __m256 squared = _mm256_fmadd_ps(minus_two, _mm256_loadu_ps(dots + j),
                                           _mm256_add_ps(norm, _mm256_loadu_ps(norms2 + j)));
    const __m256 row_closer = _mm256_cmp_ps(squared, row_best, _CMP_LT_OQ);
    row_second = _mm256_blendv_ps(_mm256_min_ps(row_second, squared), row_best, row_closer);
    row_index = _mm256_castps_si256(
        _mm256_blendv_ps(_mm256_castsi256_ps(row_index), _mm256_castsi256_ps(lanes), row_closer));
    row_best = _mm256_blendv_ps(row_best, squared, row_closer);

    const __m256 best = _mm256_loadu_ps(columns.best.data() + j);
    const __m256 second = _mm256_loadu_ps(columns.second.data() + j);
    const __m256 closer = _mm256_cmp_ps(squared, best, _CMP_LT_OQ);
    _mm256_storeu_ps(columns.second.data() + j,
                     _mm256_blendv_ps(_mm256_min_ps(second, squared), best, closer));
    _mm256_storeu_ps(columns.best.data() + j, _mm256_blendv_ps(best, squared, closer));
    int* index = columns.index.data() + j;
    const __m256 old_index = _mm256_loadu_ps(reinterpret_cast<const float*>(index));
    _mm256_storeu_ps(reinterpret_cast<float*>(index),
                     _mm256_blendv_ps(old_index, _mm256_castsi256_ps(row_id), closer));
  }
  alignas(32) float lane_best[8], lane_second[8];
  alignas(32) int lane_index[8];
  _mm256_store_ps(lane_best, row_best);
  _mm256_store_ps(lane_second, row_second);
  _mm256_store_si256(reinterpret_cast<__m256i*>(lane_index), row_index);
  NearestTwo row = MergeLanes<8>(lane_best, lane_second, lane_index);
  ScanRow(dots, norm_i, norms2, j, n, i, columns, row);  // The last n % 8 columns.
  return row;
}

// The same with 16 lanes (AVX-512).
NearestTwo ScanRowWide(const float* dots, float norm_i, const float* norms2, int n, int i,
                       ColumnNearest& columns) {
  float lane_best[16], lane_second[16];
  int lane_index[16];
  const int j =
      ScanRowAvx512(dots, norm_i, norms2, n, i, columns.best.data(), columns.second.data(),
                    columns.index.data(), lane_best, lane_second, lane_index);
  NearestTwo row = MergeLanes<16>(lane_best, lane_second, lane_index);
  ScanRow(dots, norm_i, norms2, j, n, i, columns, row);  // The last n % 16 columns.
  return row;
}
#endif

// The kernel for this pair: the fastest available for kAuto; the portable one when the
// matrices do not suit the chosen kernel (rows not contiguous, AVX2: length not a multiple of 8).
MatchKernel Resolve(MatchKernel kernel, const cv::Mat& descriptors1, const cv::Mat& descriptors2) {
#ifdef PIAZZA_HAVE_AVX2_KERNEL
  const int dim = descriptors1.cols;
  if (kernel == MatchKernel::kAuto) {
    kernel = MatchKernelAvailable(MatchKernel::kAmx) && dim % 32 == 0 ? MatchKernel::kAmx
             : MatchKernelAvailable(MatchKernel::kAvx512)             ? MatchKernel::kAvx512
             : HasAvx2()                                              ? MatchKernel::kAvx2
                                                                      : MatchKernel::kPortable;
  }
  const bool continuous = descriptors1.isContinuous() && descriptors2.isContinuous();
  // (HasAmx also asks the kernel for the tile state: it must have run before any tile use.)
  if (kernel == MatchKernel::kAmx && (dim % 32 != 0 || !HasAmx())) return MatchKernel::kPortable;
  if (kernel == MatchKernel::kAvx512 && !continuous) return MatchKernel::kPortable;
  if (kernel == MatchKernel::kAvx2 && !(continuous && dim % 8 == 0)) return MatchKernel::kPortable;
  return kernel;
#else
  (void)descriptors1;
  (void)descriptors2;
  (void)kernel;
  return MatchKernel::kPortable;
#endif
}

// dots = block * descriptors2^T (rows of dot products; with the AVX-512 kernel the rows are
// padded to whole panels), by the chosen kernel.
void BlockDots(MatchKernel kernel, const cv::Mat& block, const cv::Mat& descriptors2,
               const std::vector<float>& panels, cv::Mat& dots) {
#ifdef PIAZZA_HAVE_AVX2_KERNEL
  if (kernel == MatchKernel::kAvx512) {
    dots.create(block.rows, PaddedColumns(descriptors2.rows), CV_32F);
    DotsAvx512(block.ptr<float>(), block.rows, panels, block.cols, dots.ptr<float>(), dots.step1());
    return;
  }
  if (kernel == MatchKernel::kAvx2) {
    dots.create(block.rows, descriptors2.rows, CV_32F);
    DotsAvx2(block.ptr<float>(), block.rows, descriptors2.ptr<float>(), descriptors2.rows,
             block.cols, dots.ptr<float>());
    return;
  }
#else
  (void)kernel;
  (void)panels;
#endif
  cv::gemm(block, descriptors2, 1.0, cv::noArray(), 0.0, dots, cv::GEMM_2_T);
}

// Nearest neighbours in both directions by brute force on |a - b|^2 = |a|^2 + |b|^2 - 2 a.b:
// dot products come from a GEMM over blocks of rows of the first set (a small reused
// buffer, so no large matrix is allocated per pair); each block is scanned once for the
// rows' two nearest and once to update the columns' two nearest.
void NearestNeighboursBothWays(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                               const MatchOptions& options, std::vector<int>* forward,
                               std::vector<int>* backward) {
  const MatchKernel kernel = Resolve(options.kernel, descriptors1, descriptors2);
  // AMX writes 32-row blocks of products: fewer rows per block keep them in L2.
  const int block_rows = kernel == MatchKernel::kAmx ? 64 : 256;
  const std::vector<float> norms1 = SquaredNorms(descriptors1);
  const std::vector<float> norms2 = SquaredNorms(descriptors2);
  const int n1 = descriptors1.rows;
  const int n2 = descriptors2.rows;
  ColumnNearest columns(n2);
  forward->assign(n1, kNoMatch);
  thread_local cv::Mat dots;
  thread_local std::vector<float> panels;
#ifdef PIAZZA_HAVE_AVX2_KERNEL
  thread_local std::vector<uint16_t> rows1, rows2;
  thread_local std::vector<uint32_t> tiles;
  const int dim = descriptors1.cols;
  auto whole_blocks = [](int rows) { return (rows + kAmxRows - 1) / kAmxRows * kAmxRows; };
  const int amx_dim = 3 * dim;  // [hi, lo, hi] . [hi, hi, lo]
  if (kernel == MatchKernel::kAmx) {
    ToBfloat16Parts(descriptors1, whole_blocks(n1), {0, 1, 0}, rows1);
    ToBfloat16Parts(descriptors2, whole_blocks(n2), {0, 0, 1}, rows2);
    PackTiles(rows2, whole_blocks(n2), amx_dim, tiles);
    dots.create(block_rows, whole_blocks(n2), CV_32F);
  }
  if (kernel == MatchKernel::kAvx512) PackPanels(descriptors2, panels);
  const bool wide_scan = kernel == MatchKernel::kAvx512 || kernel == MatchKernel::kAmx;
  const bool vector_scan = wide_scan || kernel == MatchKernel::kAvx2;
#endif
  for (int start = 0; start < n1; start += block_rows) {
    const int stop = std::min(n1, start + block_rows);
#ifdef PIAZZA_HAVE_AVX2_KERNEL
    if (kernel == MatchKernel::kAmx) {
      DotsAmx(rows1.data() + static_cast<size_t>(start) * amx_dim, whole_blocks(stop - start),
              tiles.data(), whole_blocks(n2), amx_dim, dots.ptr<float>(), dots.step1());
    } else {
      BlockDots(kernel, descriptors1.rowRange(start, stop), descriptors2, panels, dots);
    }
#else
    BlockDots(kernel, descriptors1.rowRange(start, stop), descriptors2, panels, dots);
#endif
    for (int i = start; i < stop; ++i) {
      const float* row = dots.ptr<float>(i - start);
      NearestTwo best;
#ifdef PIAZZA_HAVE_AVX2_KERNEL
      if (wide_scan) {
        best = ScanRowWide(row, norms1[i], norms2.data(), n2, i, columns);
      } else if (vector_scan) {
        best = ScanRowAvx2(row, norms1[i], norms2.data(), n2, i, columns);
      } else {
        ScanRow(row, norms1[i], norms2.data(), 0, n2, i, columns, best);
      }
#else
      ScanRow(row, norms1[i], norms2.data(), 0, n2, i, columns, best);
#endif
      (*forward)[i] = best.Accepted(options, n2 > 1);
    }
  }
  backward->assign(n2, kNoMatch);
  for (int j = 0; j < n2; ++j) {
    const NearestTwo column{columns.index[j], columns.best[j], columns.second[j]};
    (*backward)[j] = column.Accepted(options, n1 > 1);
  }
}

// The two nearest by Hamming distance (integers; ties keep the lower index).
struct NearestTwoHamming {
  int best = kNoMatch;
  int best_distance = std::numeric_limits<int>::max();
  int second_distance = std::numeric_limits<int>::max();

  void Offer(int index, int distance) {
    if (distance < best_distance) {
      second_distance = best_distance;
      best_distance = distance;
      best = index;
    } else if (distance < second_distance) {
      second_distance = distance;
    }
  }
  int Accepted(const MatchOptions& options, bool has_second) const {
    if (best == kNoMatch || best_distance > options.max_hamming_distance) return kNoMatch;
    if (has_second && best_distance >= options.max_ratio_hamming * second_distance) {
      return kNoMatch;
    }
    return best;
  }
};

// The rows of a CV_8U matrix as 64-bit words (rows of `words` words each).
std::vector<uint64_t> AsWords(const cv::Mat& descriptors, int words) {
  std::vector<uint64_t> out(static_cast<size_t>(descriptors.rows) * words);
  for (int i = 0; i < descriptors.rows; ++i) {
    std::memcpy(out.data() + static_cast<size_t>(i) * words, descriptors.ptr<uint8_t>(i),
                static_cast<size_t>(words) * sizeof(uint64_t));
  }
  return out;
}

// The two nearest of every column so far, as separate arrays (so the update vectorises).
struct ColumnNearestHamming {
  explicit ColumnNearestHamming(int n)
      : best(n, std::numeric_limits<int>::max()),
        second(n, std::numeric_limits<int>::max()),
        index(n, kNoMatch) {}
  std::vector<int> best, second, index;
};

// Every Hamming distance: one row of distances at a time, offered to the row's two nearest
// and, without branches, to every column's two nearest.
__attribute__((always_inline)) inline void HammingScanBody(const uint64_t* a, int rows_a,
                                                           const uint64_t* b, int rows_b, int words,
                                                           std::vector<NearestTwoHamming>* rows,
                                                           ColumnNearestHamming* columns) {
  std::vector<int> distances(rows_b);
  int* best = columns->best.data();
  int* second = columns->second.data();
  int* index = columns->index.data();
  for (int i = 0; i < rows_a; ++i) {
    const uint64_t* x = a + static_cast<size_t>(i) * words;
    for (int j = 0; j < rows_b; ++j) {
      const uint64_t* y = b + static_cast<size_t>(j) * words;
      int distance = 0;
      for (int k = 0; k < words; ++k) distance += __builtin_popcountll(x[k] ^ y[k]);
      distances[j] = distance;
    }
    NearestTwoHamming& row = (*rows)[i];
    for (int j = 0; j < rows_b; ++j) {
      if (distances[j] < row.second_distance) row.Offer(j, distances[j]);
    }
    for (int j = 0; j < rows_b; ++j) {
      const int d = distances[j];
      const bool closer = d < best[j];
      second[j] = closer ? best[j] : std::min(second[j], d);
      index[j] = closer ? i : index[j];
      best[j] = closer ? d : best[j];
    }
  }
}

// Baseline x86-64 has neither POPCNT nor AVX2: a copy compiled for them is chosen at run time.
#if defined(__x86_64__) && defined(__GNUC__)
#if defined(__clang__)
#define PIAZZA_VECTORIZE  // Clang vectorises at -O2 already (and has no optimize attribute).
#else
#define PIAZZA_VECTORIZE optimize("tree-vectorize")
#endif
__attribute__((target("popcnt,avx2"), PIAZZA_VECTORIZE)) void HammingScanFast(
    const uint64_t* a, int rows_a, const uint64_t* b, int rows_b, int words,
    std::vector<NearestTwoHamming>* rows, ColumnNearestHamming* columns) {
  HammingScanBody(a, rows_a, b, rows_b, words, rows, columns);
}
#endif

void HammingNeighboursBothWays(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                               const MatchOptions& options, std::vector<int>* forward,
                               std::vector<int>* backward) {
  const int words = descriptors1.cols / 8;
  const std::vector<uint64_t> a = AsWords(descriptors1, words);
  const std::vector<uint64_t> b = AsWords(descriptors2, words);
  std::vector<NearestTwoHamming> rows(descriptors1.rows);
  ColumnNearestHamming columns(descriptors2.rows);
#if defined(__x86_64__) && defined(__GNUC__)
  static const bool fast = __builtin_cpu_supports("popcnt") && __builtin_cpu_supports("avx2");
  if (fast) {
    HammingScanFast(a.data(), descriptors1.rows, b.data(), descriptors2.rows, words, &rows,
                    &columns);
  } else {
    HammingScanBody(a.data(), descriptors1.rows, b.data(), descriptors2.rows, words, &rows,
                    &columns);
  }
#else
  HammingScanBody(a.data(), descriptors1.rows, b.data(), descriptors2.rows, words, &rows, &columns);
#endif
  forward->resize(rows.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    (*forward)[i] = rows[i].Accepted(options, descriptors2.rows > 1);
  }
  backward->resize(columns.index.size());
  for (size_t j = 0; j < columns.index.size(); ++j) {
    const NearestTwoHamming column{columns.index[j], columns.best[j], columns.second[j]};
    (*backward)[j] = column.Accepted(options, descriptors1.rows > 1);
  }
}

}  // namespace

bool MatchKernelAvailable(MatchKernel kernel) {
  switch (kernel) {
    case MatchKernel::kAuto:
    case MatchKernel::kPortable:
      return true;
#ifdef PIAZZA_HAVE_AVX2_KERNEL
    case MatchKernel::kAvx2:
      return HasAvx2();
    case MatchKernel::kAvx512:
      return HasAvx512() && HasAvx2();
    case MatchKernel::kAmx:
      return HasAmx() && HasAvx512() && HasAvx2();
#else
    case MatchKernel::kAvx2:
    case MatchKernel::kAvx512:
    case MatchKernel::kAmx:
      return false;
#endif
  }
  return false;
}

bool MatchOptions::Check() const {
  return MatchKernelAvailable(kernel) && max_ratio > 0 && max_ratio <= 1 && max_distance > 0 &&
         max_ratio_hamming > 0 && max_ratio_hamming <= 1 && max_hamming_distance >= 0;
}

std::vector<FeatureMatch> MatchFeatures(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                                        const MatchOptions& options) {
  PZ_CHECK(options.Check()) << "invalid match options";
  if (descriptors1.empty() || descriptors2.empty()) return {};
  PZ_CHECK(descriptors1.type() == CV_32F || descriptors1.type() == CV_8U)
      << "descriptors must be CV_32F or CV_8U";
  PZ_CHECK_EQ(descriptors1.type(), descriptors2.type()) << "descriptor types differ";
  PZ_CHECK_EQ(descriptors1.cols, descriptors2.cols) << "descriptor lengths differ";
  PZ_CHECK_LE(static_cast<size_t>(std::max(descriptors1.rows, descriptors2.rows)),
              static_cast<size_t>(std::numeric_limits<point2D_t>::max()));

  std::vector<int> forward, backward;
  if (descriptors1.type() == CV_8U) {
    PZ_CHECK_EQ(descriptors1.cols % 8, 0) << "binary descriptors must be whole 64-bit words";
    HammingNeighboursBothWays(descriptors1, descriptors2, options, &forward, &backward);
  } else {
    NearestNeighboursBothWays(descriptors1, descriptors2, options, &forward, &backward);
  }

  std::vector<FeatureMatch> matches;
  for (size_t i = 0; i < forward.size(); ++i) {
    const int j = forward[i];
    if (j == kNoMatch) continue;
    if (options.cross_check && backward[j] != static_cast<int>(i)) continue;
    matches.push_back({static_cast<point2D_t>(i), static_cast<point2D_t>(j)});
  }
  return matches;
}

}  // namespace piazza
