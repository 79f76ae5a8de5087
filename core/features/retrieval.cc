#include "core/features/retrieval.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <random>

#include "core/util/check.h"

namespace piazza {
namespace {

constexpr uint64_t kKmeansSeed = 0x5eed'1234'abcdULL;
constexpr uint32_t kSubsampleSeed = 20100613u;

using RowMajorMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

Eigen::Map<const RowMajorMatrixXf> AsEigen(const cv::Mat& continuous) {
  return {continuous.ptr<float>(), continuous.rows, continuous.cols};
}

// Binary descriptors (CV_8U) as float vectors: each bit b -> (2b - 1) / sqrt(bits), of unit
// norm, so squared L2 distances are 4 / bits times the Hamming distance and k-means and VLAD
// work on them as on SIFT. Float descriptors pass through.
cv::Mat AsFloatDescriptors(const cv::Mat& descriptors) {
  if (descriptors.type() != CV_8U) return descriptors;
  const int bits = descriptors.cols * 8;
  const float value = 1.0f / std::sqrt(static_cast<float>(bits));
  cv::Mat out(descriptors.rows, bits, CV_32F);
  for (int i = 0; i < descriptors.rows; ++i) {
    const uint8_t* in = descriptors.ptr<uint8_t>(i);
    float* row = out.ptr<float>(i);
    for (int k = 0; k < bits; ++k) row[k] = ((in[k / 8] >> (k % 8)) & 1) ? value : -value;
  }
  return out;
}

}  // namespace

bool RetrievalOptions::Check() const {
  return num_words >= 1 && min_training_images >= 1 && max_training_descriptors >= num_words &&
         kmeans_attempts >= 1 && kmeans_iterations >= 1;
}

ImageRetrieval::ImageRetrieval(const RetrievalOptions& options) : options_(options) {
  PZ_CHECK(options_.Check()) << "invalid retrieval options";
}

void ImageRetrieval::CheckDescriptors(const cv::Mat& descriptors) const {
  if (descriptors.empty()) return;
  PZ_CHECK_EQ(descriptors.type(), CV_32F) << "descriptors must be CV_32F or CV_8U";
  if (descriptor_length_ > 0) {
    PZ_CHECK_EQ(descriptors.cols, descriptor_length_) << "descriptor length differs";
  }
}

void ImageRetrieval::Add(image_t image_id, const cv::Mat& given) {
  const cv::Mat descriptors = AsFloatDescriptors(given);
  CheckDescriptors(descriptors);
  PZ_CHECK(std::none_of(images_.begin(), images_.end(),
                        [&](const Entry& entry) { return entry.image_id == image_id; }))
      << "image " << image_id << " was added before";
  if (!descriptors.empty()) descriptor_length_ = descriptors.cols;
  Entry entry;
  entry.image_id = image_id;
  if (IsTrained()) {
    entry.vlad = ComputeVlad(descriptors);
  } else {
    entry.descriptors = descriptors.clone();
  }
  images_.push_back(std::move(entry));
  if (!IsTrained() && images_.size() >= static_cast<size_t>(options_.min_training_images)) {
    Train();
  }
}

bool ImageRetrieval::Train() {
  if (IsTrained()) return true;
  // Row offsets of each image's descriptors in the concatenation of all.
  std::vector<size_t> offsets = {0};
  for (const Entry& entry : images_) offsets.push_back(offsets.back() + entry.descriptors.rows);
  const size_t total = offsets.back();
  if (total < static_cast<size_t>(options_.num_words)) return false;

  // A deterministic random subsample: a partial Fisher-Yates shuffle, then sorted.
  std::vector<size_t> picks(total);
  std::iota(picks.begin(), picks.end(), size_t{0});
  const size_t num_samples =
      std::min(total, static_cast<size_t>(options_.max_training_descriptors));
  if (num_samples < total) {
    std::mt19937_64 rng(kSubsampleSeed);
    for (size_t i = 0; i < num_samples; ++i) {
      const size_t j = i + static_cast<size_t>(rng() % (total - i));
      std::swap(picks[i], picks[j]);
    }
    picks.resize(num_samples);
    std::sort(picks.begin(), picks.end());
  }
  cv::Mat samples(static_cast<int>(num_samples), descriptor_length_, CV_32F);
  size_t image = 0;
  for (size_t i = 0; i < num_samples; ++i) {
    while (picks[i] >= offsets[image + 1]) ++image;
    images_[image]
        .descriptors.row(static_cast<int>(picks[i] - offsets[image]))
        .copyTo(samples.row(static_cast<int>(i)));
  }

  // k-means++ seeding (Arthur & Vassilvitskii, SODA 2007) draws from OpenCV's thread-local
  // RNG: seed it for repeatable vocabularies and give the caller its state back.
  cv::RNG& rng = cv::theRNG();
  const uint64_t saved_state = rng.state;
  rng.state = kKmeansSeed;
  cv::Mat labels;
  cv::Mat centers;
  cv::kmeans(samples, options_.num_words, labels,
             cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS,
                              options_.kmeans_iterations, 1e-4),
             options_.kmeans_attempts, cv::KMEANS_PP_CENTERS, centers);
  rng.state = saved_state;
  PZ_CHECK_EQ(centers.rows, options_.num_words);
  vocabulary_ = centers.isContinuous() ? centers : centers.clone();
  word_norms_ = AsEigen(vocabulary_).rowwise().squaredNorm();

  for (Entry& entry : images_) {
    entry.vlad = ComputeVlad(entry.descriptors);
    entry.descriptors.release();
  }
  return true;
}

Eigen::VectorXf ImageRetrieval::ComputeVlad(const cv::Mat& descriptors) const {
  PZ_CHECK(IsTrained());
  const int num_words = vocabulary_.rows;
  const int length = vocabulary_.cols;
  RowMajorMatrixXf vlad = RowMajorMatrixXf::Zero(num_words, length);
  if (!descriptors.empty()) {
    const cv::Mat continuous = descriptors.isContinuous() ? descriptors : descriptors.clone();
    const Eigen::Map<const RowMajorMatrixXf> x = AsEigen(continuous);
    const Eigen::Map<const RowMajorMatrixXf> words = AsEigen(vocabulary_);
    // Hard assignment to the nearest word: argmin |c|^2 - 2 x.c.
    const Eigen::MatrixXf distances =
        (-2.0f * (x * words.transpose())).rowwise() + word_norms_.transpose();
    for (Eigen::Index i = 0; i < x.rows(); ++i) {
      Eigen::Index word = 0;
      distances.row(i).minCoeff(&word);
      vlad.row(word) += x.row(i) - words.row(word);
    }
  }
  // Signed square root, then each word's block to unit length (intra-normalisation), then the
  // whole vector to unit length.
  vlad = vlad.array().sign() * vlad.array().abs().sqrt();
  for (int word = 0; word < num_words; ++word) {
    const float norm = vlad.row(word).norm();
    if (norm > 0) vlad.row(word) /= norm;
  }
  Eigen::VectorXf flat = Eigen::Map<const Eigen::VectorXf>(vlad.data(), vlad.size());
  const float norm = flat.norm();
  if (norm > 0) flat /= norm;
  return flat;
}

std::vector<std::pair<image_t, double>> ImageRetrieval::Query(const cv::Mat& given, size_t k,
                                                              const std::vector<image_t>& exclude) {
  const cv::Mat descriptors = AsFloatDescriptors(given);
  CheckDescriptors(descriptors);
  if (!IsTrained() && images_.size() >= 2) Train();
  std::vector<image_t> excluded = exclude;
  std::sort(excluded.begin(), excluded.end());

  std::vector<std::pair<image_t, double>> results;
  const Eigen::VectorXf query = IsTrained() ? ComputeVlad(descriptors) : Eigen::VectorXf();
  for (const Entry& entry : images_) {
    if (std::binary_search(excluded.begin(), excluded.end(), entry.image_id)) continue;
    const double similarity = IsTrained() ? static_cast<double>(query.dot(entry.vlad)) : 0.0;
    results.emplace_back(entry.image_id, similarity);
  }
  auto better = [](const std::pair<image_t, double>& a, const std::pair<image_t, double>& b) {
    return a.second != b.second ? a.second > b.second : a.first < b.first;
  };
  const size_t count = std::min(k, results.size());
  std::partial_sort(results.begin(), results.begin() + count, results.end(), better);
  results.resize(count);
  return results;
}

}  // namespace piazza
