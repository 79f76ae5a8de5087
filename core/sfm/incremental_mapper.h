#pragma once
// The incremental mapper: the stateful engine of structure from motion. It knows nothing of
// threads or policy; its verbs are called by a pipeline (StreamingReconstructor) that decides
// when to initialise, register, triangulate, adjust and filter.
//
// The reconstruction holds every known image (registered or not) with its keypoints; the
// correspondence graph holds the verified matches between them.
//
// Several independent models can grow in the one reconstruction, each in its own frame (a
// group of frames that cannot join the first starts a second); tracks never cross models.
// MergeModels() brings two into one frame once they share enough points.

#include <opencv2/core.hpp>
#include <opencv2/core/types.hpp>

#include <functional>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "core/features/two_view_geometry.h"
#include "core/scene/reconstruction.h"
#include "core/sfm/bundle_adjustment.h"
#include "core/sfm/correspondence_graph.h"

namespace piazza {

// Identifies one independent model within the reconstruction; 0 is no model.
using model_t = uint32_t;
constexpr model_t kNoModel = 0;

struct MapperOptions {
  // Initial pair.
  int init_min_num_inliers = 80;           // Verified matches of the pair.
  double init_min_tri_angle_deg = 3.0;     // Median triangulation angle of its points.
  int init_max_pairs_tried = 30;           // Best pairs evaluated per attempt.
  double init_max_homography_ratio = 0.9;  // Homography inliers / essential inliers, at most.
  // Registration (absolute pose).
  double abs_pose_max_error_px = 6.0;  // RANSAC threshold.
  int abs_pose_min_num_inliers = 20;
  double abs_pose_min_inlier_ratio = 0.2;
  // A registered pose must agree with the relative rotations that the essential matrices of
  // its verified pairs give (median over registered neighbours, weighted by their matches):
  // guards against wrong poses from repeated structure (windows, bricks). Under
  // guard_repeated_structure a frame with a neighbour in time is judged by that neighbour
  // instead (pairs through copies of the structure give rotations that disagree with a right
  // pose).
  double abs_pose_max_relative_rotation_deg = 15.0;
  // Pairs verified without intrinsics (no focal length given: self-calibration) have no
  // essential matrix, and without it the check above never ran on such captures: a
  // Middlebury temple view registered 23 deg off through it. Their rotation is computed at
  // the check from the pair's inlier matches and the cameras' current intrinsics, once each
  // camera with a guessed focal length has this many other registered images (adjusted with
  // them since). Computed for at most `relative_rotation_max_neighbours` neighbours per
  // check, those with the most matches.
  bool relative_rotations_from_current_intrinsics = true;
  int relative_rotation_min_images_of_camera = 3;
  int relative_rotation_max_neighbours = 6;
  // A registered pose must also explain the verified matches of the image's registered
  // neighbours: a neighbour contradicts the pose when the epipolar geometry of the two poses
  // explains fewer than `abs_pose_max_pair_contradiction` of the pair's matches (Sampson
  // distance below `abs_pose_max_epipolar_error_px`; no known intrinsics needed). The
  // pose is refused when the image's neighbour in time (see NeighbourInTime: the registered
  // neighbour of the same device and session at most `temporal_neighbour_max_seconds` away,
  // earlier frames first: a phone's consecutive frames overlap for real) contradicts it or
  // its pair's two-view rotation disagrees, or, without one,
  // when contradicting neighbours hold more than `abs_pose_max_contradicting_share` of the
  // neighbours' matches: repeated structure (identical walls, windows, tiles) gives poses
  // that agree with the copies and contradict the frames really around them. A refused pose
  // gives way to a second consensus (among the correspondences it did not explain) and to a
  // pose tracked from the points the frames nearest in time see. A second consensus of at
  // least `abs_pose_ambiguity_ratio` of the first's inliers makes the image ambiguous: it
  // registers only when its neighbour in time accepts the pose.
  // Off by default: with it on, the three-phone hub crash test lost up to 8 of a phone's 15
  // frames (refused), so the guards below are opt-in (`piazza reconstruct
  // --guard-repeated-structure`, StreamingOptions::mapper) until that is understood.
  bool guard_repeated_structure = false;
  double abs_pose_max_epipolar_error_px = 8.0;
  double abs_pose_max_pair_contradiction = 0.25;
  double abs_pose_max_contradicting_share = 0.25;
  double temporal_neighbour_max_seconds = 3.0;
  double abs_pose_ambiguity_ratio = 0.3;
  // Inlier points whose spread across their thinnest direction is below this fraction of
  // the widest are treated as planar; their two IPPE poses must differ in reprojection error
  // by at least this ratio, else the frame is deferred.
  double abs_pose_planarity = 0.01;
  double abs_pose_planar_ambiguity_ratio = 1.5;
  // Focal search: the first image of a camera whose focal length is only a guess (see
  // SetFocalLengthUnknown) tries focal lengths from min to max times the longer image side,
  // log-spaced in `steps` (then a finer pass around the best), and registers with the one
  // whose PnP has the most inliers.
  double focal_search_min_factor = 0.3;
  double focal_search_max_factor = 4.0;
  int focal_search_steps = 24;
  // ... when it has at least this many 2D-3D correspondences (fewer cannot tell focal
  // lengths apart; it registers with the guess, or waits).
  int focal_search_min_correspondences = 100;
  // Triangulation.
  double tri_min_angle_deg = 1.5;
  double tri_max_error_px = 4.0;  // Reprojection error to create or extend a track.
  // Track completion and merging after adjustments (as COLMAP's triangulator): a track takes
  // in the matched keypoints of registered images it reprojects onto, and two tracks linked
  // by matches become one when one position explains every observation of both.
  double complete_max_error_px = 4.0;
  double merge_tracks_max_error_px = 4.0;
  // Completion by projection (CompleteTracksByProjection, when the model is finished): a track
  // of at least projection_min_track_length observations (a third view has confirmed it)
  // takes in a keypoint without a point of a registered image of its model that no verified
  // pair links to any of its observers (in such a pair the matcher already refused the
  // keypoint; measured on the Middlebury temple, taking such keypoints in as well moved its
  // self-calibrated camera centres from 0.25 to 0.29 % of the ring, to colmap's level), that
  // sees the point within projection_max_view_angle_deg of an observer's view, when the
  // keypoint lies within projection_max_error_px of the point's projection and its descriptor
  // passes Lowe's test against the track's nearest descriptor twice: among the keypoints of
  // that window and among all the image's keypoints (distance at most
  // projection_max_descriptor_distance for unit float descriptors, Hamming bits at most
  // projection_max_hamming_distance for binary ones, and below projection_max_ratio times the
  // next keypoint's). A keypoint wanted by several points goes to the nearest by descriptor.
  bool complete_tracks_by_projection = true;
  int projection_min_track_length = 3;
  double projection_max_error_px = 2.0;
  double projection_max_view_angle_deg = 45.0;
  double projection_max_descriptor_distance = 0.7;
  int projection_max_hamming_distance = 64;
  double projection_max_ratio = 0.8;
  // Filtering after adjustment.
  double filter_max_error_px = 4.0;
  double filter_min_tri_angle_deg = 1.0;
  // The finished model (after the final adjustment) keeps no point that rests on a single
  // pair's match: two observations whose keypoints are matched with each other only. Nothing
  // but the epipolar constraint checks such a point (any mismatch along the epipolar line
  // makes one), and COLMAP never triangulates them (`ignore_two_view_tracks`). The final
  // adjustment still uses them (the pair's matches constrain the poses; measured: without
  // them the Middlebury temple's camera centres came out 40 % further off), and while
  // frames arrive they stay: the next frame finds its 2D-3D correspondences among the
  // points of the last two, and that frame's match is what makes them three-view points.
  bool finish_without_two_view_points = true;
  // Local bundle adjustment: the new image and its most connected registered images.
  int local_ba_num_images = 6;
  // Merging models: 3D-3D pairs (points of the two models linked by verified matches) that
  // a similarity must explain, within this fraction of the point's distance to a camera.
  int merge_min_num_points = 15;
  double merge_min_inlier_ratio = 0.5;
  double merge_max_relative_error = 0.02;
  bool Check() const;
};

struct RegistrationResult {
  bool success = false;
  std::string reason;              // Why it failed, for reports.
  size_t num_correspondences = 0;  // 2D-3D candidates.
  size_t num_inliers = 0;
};

class IncrementalMapper {
 public:
  IncrementalMapper(Reconstruction* reconstruction, const CorrespondenceGraph* graph)
      : reconstruction_(reconstruction), graph_(graph) {}

  // The best unregistered pair among `candidates` for initialisation, if any passes the
  // checks (inliers, triangulation angle, not a pure rotation). General pairs are preferred;
  // a plane seen with parallax (one facade) is used when there is no other.
  std::optional<std::pair<image_t, image_t>> FindInitialPair(
      const MapperOptions& options, const TwoViewOptions& two_view_options,
      const std::set<image_t>& candidates) const;
  // Starts a new model: registers the two images (the first at the origin, the second at
  // unit distance) and triangulates their matches. A planar pair starts from the
  // homography's decompositions; the one a third image (the unregistered image with most
  // matches to the first) best agrees with by PnP is kept, and the start is deferred while
  // no third image tells them apart. False (and nothing changed) if too few points survive.
  bool InitializeFromPair(image_t image1, image_t image2, const MapperOptions& options,
                          const TwoViewOptions& two_view_options);

  // Estimates the pose of an unregistered image from its 2D-3D correspondences (PnP in
  // RANSAC, then refinement; intrinsics are refined too when the image's camera has no
  // other registered image) and adds its inlier observations.
  // The image joins the model it has most correspondences with.
  RegistrationResult RegisterImage(image_t image_id, const MapperOptions& options,
                                   const BundleAdjustmentOptions& ba_options);
  // Median angle (deg), weighted by the pairs' verified matches, between the rotation from
  // the image's pose to each registered neighbour's and the rotation the pair's essential
  // matrix gives; nullopt with fewer than two such neighbours (one pair's essential matrix
  // can be wrong on repeated structure).
  // Pairs verified without intrinsics get their rotation from the cameras' current ones (see
  // relative_rotations_from_current_intrinsics).
  std::optional<double> RelativeRotationDisagreementDeg(image_t image_id,
                                                        const MapperOptions& options) const;
  // The angle (deg) between the rotation from the image's pose to the registered `other`'s
  // and the pair's two-view rotation (stored, or computed from the current intrinsics when
  // the options allow and `computations_left`, when given, is positive: a computation
  // decrements it); nullopt when the pair has none.
  std::optional<double> PairRotationDisagreementDeg(image_t image_id, image_t other_id,
                                                    const MapperOptions& options,
                                                    int* computations_left = nullptr) const;
  // The image's neighbour in time: the registered image of its model, device and session
  // with verified matches to it, at most `temporal_neighbour_max_seconds` away, earlier
  // frames first, then the nearest; nullptr when there is none.
  const Image* NeighbourInTime(image_t image_id, const MapperOptions& options) const;
  // Rotations computed so far for pairs verified without intrinsics (tests, profiling).
  size_t num_computed_rotations() const { return num_computed_rotations_; }
  // Whether the image's registered neighbours' verified matches refuse its current pose, and
  // why (see abs_pose_max_epipolar_error_px).
  struct NeighbourVerdict {
    std::string refusal;                // Empty when the neighbours accept the pose.
    bool by_neighbour_in_time = false;  // Decided by the neighbour in time.
    image_t neighbour_in_time = kInvalidImageId;
  };
  NeighbourVerdict CheckPoseAgainstNeighbours(image_t image_id, const MapperOptions& options) const;
  // Fraction of the verified matches of (image1, image2) that the two images' poses and
  // intrinsics explain (Sampson distance in pixels below `max_error_px`).
  double PairAgreement(image_t image1, image_t image2, double max_error_px) const;
  // The same for given poses of the two images.
  double PairAgreement(image_t image1, const Rigid3d& cam1_from_world, image_t image2,
                       const Rigid3d& cam2_from_world, double max_error_px) const;
  // Registered images whose poses disagree with their neighbours' two-view rotations by more
  // than abs_pose_max_relative_rotation_deg (median), with the disagreement. An image
  // registered early through wrong but consistent matches (repeated structure) is found this
  // way once the neighbours it really overlaps have registered.
  // Only `among` are examined when given.
  // Also images whose neighbour in time (the nearest earlier frame of the same device and
  // session, else the nearest later one) no longer explains their verified matches.
  struct Inconsistency {
    image_t image_id = kInvalidImageId;
    double severity = 0.0;  // Degrees of disagreement, or 180 x the share left unexplained.
    std::string reason;
  };
  std::vector<Inconsistency> FindInconsistentImages(const MapperOptions& options,
                                                    const std::set<image_t>& among = {}) const;
  // Removes the image's observations (and points left with fewer than two) and unregisters it;
  // when that leaves its model with one image, that image too. Returns the images removed.
  std::vector<image_t> DeregisterImage(image_t image_id);

  // Extends tracks into the image and triangulates new points with its registered
  // neighbours. Returns the number of observations added.
  size_t TriangulateImage(image_t image_id, const MapperOptions& options);

  // Extends the tracks of `point3D_ids` (all points when empty) with matched keypoints of
  // registered images of the same model that have no point and that the point reprojects
  // onto, following matches of matches. Returns the number of observations added.
  size_t CompleteTracks(const MapperOptions& options, const std::set<point3D_t>& point3D_ids = {});
  // Merges each point of `point3D_ids` (all when empty) with the points its keypoints' matches
  // observe in the same model, when their track-weighted mean position reprojects onto every
  // observation of both and no image sees both. Returns the number of merges.
  size_t MergeTracks(const MapperOptions& options, const std::set<point3D_t>& point3D_ids = {});
  // Extends every confirmed track (projection_min_track_length) into the registered images of
  // its model that see the point but have no verified pair with its observers: matching looks at
  // a few candidate pairs per image (retrieval), so a point seen all round an object is
  // otherwise cut into pieces where the candidates break. The keypoint is
  // found by the point's projection and confirmed by its descriptor (see
  // complete_tracks_by_projection); `descriptors_of` gives an image's descriptors, one row per
  // keypoint. Then completes and merges the extended tracks. Returns the number of
  // observations added by projection.
  size_t CompleteTracksByProjection(const MapperOptions& options,
                                    const std::function<cv::Mat(image_t)>& descriptors_of);
  // Completion, then merging, then completion of the merged points.
  size_t CompleteAndMergeTracks(const MapperOptions& options,
                                const std::set<point3D_t>& point3D_ids = {});

  BundleAdjustmentSummary AdjustLocalBundle(image_t image_id, const MapperOptions& options,
                                            const BundleAdjustmentOptions& ba_options);
  BundleAdjustmentSummary AdjustGlobalBundle(const BundleAdjustmentOptions& ba_options);
  // The global problem: every registered image, each model's gauge, the gravity priors.
  BundleAdjustmentConfig GlobalBundleConfig() const;

  // Removes observations with large reprojection errors and points with small triangulation
  // angles among `point3D_ids` (all points when empty). Returns observations removed.
  size_t FilterPoints(const MapperOptions& options, const std::set<point3D_t>& point3D_ids = {});
  // Removes the points seen by two images whose keypoints are matched with each other only
  // (see finish_without_two_view_points). Returns the points removed.
  size_t RemoveTwoViewPoints();

  // Number of 2D-3D correspondences an unregistered image has (to order registrations).
  size_t NumVisibleCorrespondences(image_t image_id) const;
  size_t NumRegisteredImages() const { return model_of_.size(); }

  // Gravity measured for an image (camera frame, pointing down): a prior on roll and pitch in
  // local and global bundle adjustment.
  void SetGravity(image_t image_id, const Eigen::Vector3d& gravity_in_cam) {
    gravity_[image_id] = gravity_in_cam;
  }
  const std::map<image_t, Eigen::Vector3d>& gravity() const { return gravity_; }

  // A camera whose focal length is only a guess (no EXIF, no device registry, no
  // calibration): the first of its images to register searches for the focal length.
  void SetFocalLengthUnknown(camera_t camera_id) { focal_unknown_.insert(camera_id); }
  bool IsFocalLengthKnown(camera_t camera_id) const { return !focal_unknown_.count(camera_id); }
  // Whether the camera's intrinsics are checked: its focal length was given, or at least
  // `min_images` of its images other than `except` are registered, so that adjustment fixes
  // them from its own observations (the one rule behind the pose checks that need
  // intrinsics and the refusal of models resting on guesses).
  bool IsCameraChecked(camera_t camera_id, size_t min_images,
                       image_t except = kInvalidImageId) const;
  // The models with at least one registered image of a checked camera (IsCameraChecked).
  // A model without one rests on guessed intrinsics that nothing checked.
  std::set<model_t> CheckedModels(size_t min_images) const;

  // Frames whose neighbour in time refused every pose the model offered them (repeated
  // structure breaks the sequence there), and frames refused for being next to one: a frame
  // of the same session near them in time registers only when a neighbour in time accepts
  // its pose, since the model around it is suspect. The pipeline sets them from its pending reasons
  // before each registration.
  void SetContinuityBreaks(std::set<image_t> images) { continuity_breaks_ = std::move(images); }
  // Whether a registration failure reason is such a refusal.
  static bool IsContinuityBreak(const std::string& reason) {
    return reason.find(kRefusedByNeighbourInTime) != std::string::npos ||
           reason.find(kUnconfirmedNearBreak) != std::string::npos;
  }

  // --- several models -----------------------------------------------------------------
  model_t ModelOf(image_t image_id) const;  // kNoModel when unregistered.
  model_t ModelOfPoint(point3D_t point3D_id) const;
  // Registered images per model.
  std::map<model_t, size_t> ModelSizes() const;
  // Verified matches from the image's keypoints to points of other models than its own, per
  // model: where a merge may be possible.
  std::map<model_t, size_t> LinksToOtherModels(image_t image_id) const;
  // Estimates the similarity from `from` to `into` from their linked points (RANSAC), moves
  // `from` into `into`'s frame and fuses the linked points. False (nothing changed) when too
  // few pairs agree.
  bool MergeModels(model_t into, model_t from, const MapperOptions& options);
  // A copy of the reconstruction in which only `model`'s images are registered.
  Reconstruction ExtractModel(model_t model) const;

  // What the mapper keeps beside the reconstruction (for checkpoints).
  struct State {
    std::map<image_t, model_t> model_of;
    std::map<model_t, std::pair<image_t, image_t>> initial_pairs;
    model_t next_model = 1;
  };
  State GetState() const { return {model_of_, initial_pairs_, next_model_}; }
  void SetState(State state);

 private:
  // `point3D_ids` as a list, or every point when it is empty.
  std::vector<point3D_t> PointIds(const std::set<point3D_t>& point3D_ids) const;
  struct AbsolutePose {
    std::optional<Rigid3d> pose;  // cam_from_world; nullopt on failure.
    std::vector<int> inliers;     // Indices into the correspondences.
    std::string reason;           // Why it failed.
  };
  // Points triangulated from a pair with image2 at cam2_from_cam1 (image1 at the origin),
  // with the angle and reprojection checks.
  std::vector<std::pair<Eigen::Vector3d, FeatureMatch>> TriangulatePair(
      image_t image1_id, image_t image2_id, const Rigid3d& cam2_from_cam1,
      const std::vector<FeatureMatch>& matches, const MapperOptions& options) const;
  // Registers the image at `cam_from_world` with the inlier correspondences, refines the
  // pose, and checks it (inlier count and ratio, the neighbours' matches, the two-view
  // rotations); unregisters it again and returns why when a check fails.
  std::string TryPose(image_t image_id, const Rigid3d& cam_from_world,
                      const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
                      const std::vector<int>& inliers, model_t model, bool ambiguous,
                      const MapperOptions& options, const BundleAdjustmentOptions& ba_options,
                      size_t* num_inliers);
  // The registered images of the same device and session nearest to the image in capture
  // time before and after it (at most temporal_neighbour_max_seconds away).
  std::set<image_t> RegisteredNearInTime(image_t image_id, const MapperOptions& options) const;
  static constexpr const char* kRefusedByNeighbours = "pose refused by its neighbours: ";
  static constexpr const char* kRefusedByNeighbourInTime = "its neighbour in time ";
  static constexpr const char* kUnconfirmedNearBreak = "no neighbour in time confirms it";
  // PnP inliers of a third image against a pair's points (0 when there is no third image).
  size_t ThirdViewSupport(image_t image1_id, image_t image2_id,
                          const std::vector<std::pair<Eigen::Vector3d, FeatureMatch>>& points,
                          const MapperOptions& options) const;
  // PnP (P3P in RANSAC, IPPE for planar point sets) on keypoint-to-point correspondences of
  // an image, with its camera's current intrinsics. Changes nothing.
  AbsolutePose SolveAbsolutePose(image_t image_id,
                                 const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
                                 const MapperOptions& options) const;
  // The correspondences as PnP input: the points' coordinates and the keypoints
  // undistorted and normalised by `camera`.
  void CorrespondencePoints(const Image& image, const Camera& camera,
                            const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
                            std::vector<cv::Point3d>* object_points,
                            std::vector<cv::Point2d>* image_points) const;
  // The focal length (pixels) with the lowest MSAC cost for the image, over the search range
  // of `options`; nullopt when no candidate reaches the minimum inlier count.
  std::optional<double> SearchFocalLength(image_t image_id,
                                          const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
                                          const MapperOptions& options) const;
  bool HasRegisteredImageOf(camera_t camera_id) const {
    return NumRegisteredImagesOf(camera_id) > 0;
  }
  size_t NumRegisteredImagesOf(camera_t camera_id, image_t except = kInvalidImageId) const;
  // Every change of the registered set goes through these two (model_of_ and the
  // per-camera counts stay in step).
  void MarkRegistered(image_t image_id, model_t model);
  void MarkUnregistered(image_t image_id);
  // For a pair verified without intrinsics: its relative rotations (cam of `image_id` from
  // cam of `other_id`) from its inlier matches and the cameras' current intrinsics, once
  // each camera with a guessed focal length has enough other registered images; empty
  // before, or without parallax.
  std::vector<Eigen::Quaterniond> ComputedRelativeRotations(image_t other_id, image_t image_id,
                                                            const MapperOptions& options) const;
  // 3D-3D pairs (src in `from`, dst in `into`, with tolerances) through bridge images: an
  // image of one model posed in the other by PnP, whose keypoints with points in its own
  // model are triangulated in the other (with the corresponding keypoints there).
  void AddBridgePairs(model_t into, model_t from, const MapperOptions& options,
                      std::vector<Eigen::Vector3d>* src, std::vector<Eigen::Vector3d>* dst,
                      std::vector<double>* tolerance) const;
  double MaxTriangulationAngleDeg(const Point3D& point) const;
  // Two registered images of the model that fix its gauge (preferably its initial pair).
  std::pair<image_t, image_t> GaugeImages(model_t model) const;

  Reconstruction* reconstruction_;
  const CorrespondenceGraph* graph_;
  void AddGravityPriors(BundleAdjustmentConfig* config) const;
  // Marks the cameras whose focal length was given (not SetFocalLengthUnknown).
  void AddGivenFocalLengths(BundleAdjustmentConfig* config) const;

  std::map<image_t, Eigen::Vector3d> gravity_;
  std::set<camera_t> focal_unknown_;
  // Rotations computed for pairs verified without intrinsics (ComputedRelativeRotations),
  // with the focal lengths' grid cells they were computed in. A cache (engine thread only;
  // not checkpointed: a resumed run computes the same ones again).
  struct ComputedRotations {
    int cell1 = 0;
    int cell2 = 0;
    std::vector<Eigen::Quaterniond> rotations;
  };
  mutable std::map<std::pair<image_t, image_t>, ComputedRotations> computed_rotations_;
  mutable size_t num_computed_rotations_ = 0;
  std::set<image_t> continuity_breaks_;
  std::map<image_t, model_t> model_of_;                           // Registered images.
  std::map<camera_t, size_t> registered_of_camera_;               // Registered images per camera.
  std::map<model_t, std::pair<image_t, image_t>> initial_pairs_;  // Per model.
  model_t next_model_ = 1;
};

}  // namespace piazza
