#pragma once
// Image retrieval with an aggregated global descriptor: VLAD (Jegou, Douze, Schmid & Perez,
// "Aggregating local descriptors into a compact image representation", CVPR 2010) with the
// signed square root (Jegou et al., TPAMI 2012) and intra-normalisation (Arandjelovic &
// Zisserman, "All about VLAD", CVPR 2013). Images are ranked by the cosine similarity of
// their VLAD vectors.

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <cstddef>
#include <utility>
#include <vector>

#include "core/scene/types.h"

namespace piazza {

struct RetrievalOptions {
  // Visual words (k-means centres) of the vocabulary.
  int num_words = 64;
  // Images whose descriptors train the vocabulary: Add() trains once this many are in.
  // Train() or the first Query() trains earlier on what is there.
  int min_training_images = 8;
  // Descriptors drawn (deterministic random subsample) from the training images for k-means.
  int max_training_descriptors = 50000;
  // k-means: restarts (the most compact is kept) and Lloyd iterations per restart.
  int kmeans_attempts = 2;
  int kmeans_iterations = 20;
  bool Check() const;
};

// Thread-compatible (not thread-safe): calls on one object must not overlap.
class ImageRetrieval {
 public:
  explicit ImageRetrieval(const RetrievalOptions& options = {});

  // Adds an image's descriptors (CV_32F rows, or CV_8U rows of binary descriptors, which are
  // embedded as +-1 per bit; every image the same type and length; any number of rows, none
  // is allowed and never matches). Before training the descriptors are
  // kept (and train the vocabulary once options.min_training_images images are in); after
  // training only the image's VLAD vector is kept. Throws CheckError for an id added before
  // or descriptors of the wrong type or length.
  void Add(image_t image_id, const cv::Mat& descriptors);

  // Trains the vocabulary on the images added so far and replaces their descriptors by
  // their VLAD vectors. Returns false (and stays untrained) when there are fewer
  // descriptors than options.num_words; true if trained, also when already trained.
  bool Train();

  // The `k` images most similar to `descriptors` (cosine similarity of VLAD vectors in
  // [-1, 1], highest first, ties by ascending id), leaving out the ids in `exclude`. Trains
  // first if not trained and at least two images are in. If the vocabulary cannot be
  // trained, returns the candidates in ascending id order with similarity 0.
  std::vector<std::pair<image_t, double>> Query(const cv::Mat& descriptors, size_t k,
                                                const std::vector<image_t>& exclude = {});

  size_t size() const { return images_.size(); }
  bool IsTrained() const { return !vocabulary_.empty(); }

 private:
  struct Entry {
    image_t image_id = kInvalidImageId;
    cv::Mat descriptors;   // Until trained.
    Eigen::VectorXf vlad;  // Once trained: unit norm, or zero for an image without features.
  };

  Eigen::VectorXf ComputeVlad(const cv::Mat& descriptors) const;
  void CheckDescriptors(const cv::Mat& descriptors) const;

  RetrievalOptions options_;
  std::vector<Entry> images_;   // In the order added.
  int descriptor_length_ = 0;   // 0 until the first non-empty descriptors.
  cv::Mat vocabulary_;          // CV_32F, num_words x descriptor_length_, once trained.
  Eigen::VectorXf word_norms_;  // Squared norms of the vocabulary rows.
};

}  // namespace piazza
