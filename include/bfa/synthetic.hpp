#pragma once
/// @file synthetic.hpp
/// Seeded multi-view manipulation episodes with ground truth, for tests, the demo and the
/// quality benchmark: V = 1 + arms cameras (view 0 the head camera, view 1 + a the wrist
/// camera of arm a), each arm going idle → approaching → starting-operation →
/// moving-with-object → retracting → idle on its own target object, with distractor
/// objects on the table.
///
/// Every token row is a per-view background direction, plus a class signature (gripper,
/// target, distractor: fixed random unit directions, shared by all episodes of one
/// `signature_seed`) scaled by the strength and by the fraction of the patch the class's
/// boxes cover, plus Gaussian noise. Distractors carry a signature as strong as the
/// target's but in another direction, so "anything that is not background" is the wrong
/// detector and the intra head has something to learn.
///
/// Ground truth follows docs/annotation.md through annotate.hpp: patch labels are
/// patch_labels_from_boxes over the gripper and target boxes of each view; view labels
/// are view_labels_from_phases (head always 1, a wrist camera 1 exactly while its arm is
/// in starting-operation or moving-with-object). The scene model is written out in
/// docs/synthetic.md.
///
/// Determinism: std::mt19937_64 (fully specified by the standard) with this file's own
/// mapping to uniform and Gaussian numbers (Box–Muller), so one (options, seed) gives the
/// same episode bit for bit with the same compiler and math library.

#include <cstdint>
#include <vector>

#include "bfa/annotate.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// The knobs of the scene. Table coordinates are [0, 1] x [0, 1], y pointing towards the
/// robot (down in the head image).
struct SceneOptions {
  Index num_arms = 2;           ///< 1 or 2; V = 1 + num_arms
  Grid head_grid{16, 16};       ///< H_0 x W_0 patches of the head camera
  Grid wrist_grid{16, 16};      ///< H_v x W_v patches of every wrist camera
  Index patch_px = 14;          ///< patch side in encoder pixels (pi0's SigLIP: 14)
  Index token_dim = 64;         ///< D
  double noise = 1.0;           ///< σ of the i.i.d. Gaussian noise per channel
  double signature = 3.0;       ///< length of a fully covered patch's class signature
  double background = 1.0;      ///< length of the per-view background direction
  Index num_distractors = 3;    ///< objects that are neither target nor gripper
  Index num_frames = 60;        ///< F ≥ 8
  double object_size = 0.10;    ///< side of every object, table units
  double gripper_size = 0.08;   ///< side of a gripper's box in the head view, table units
  double wrist_fov_far = 0.6;   ///< table width a wrist camera sees at rest height
  double wrist_fov_near = 0.2;  ///< table width a wrist camera sees at grasp height
  /// Seed of the class directions; episodes of one signature_seed share them, so a head
  /// trained on some episodes transfers to others.
  std::uint64_t signature_seed = 0x5eedb0a5;

  /// @throws InvalidArgument naming the knob and its value when it is out of range.
  void validate() const;
};

/// The boxes of one view in that view's encoder pixels ([0, W_v·p) x [0, H_v·p)),
/// clipped to the image; a box of an object the camera does not see is empty (Box{}).
struct ViewBoxes {
  std::vector<Box> grippers;     ///< one per arm (a wrist camera sees only its own gripper)
  std::vector<Box> targets;      ///< one per arm: the object arm a moves
  std::vector<Box> distractors;  ///< one per distractor
};

/// One time step.
struct Frame {
  RowMatrixX<float> tokens;         ///< N x D, view-major raster order (docs/semantics.md)
  std::vector<float> patch_labels;  ///< N, 0/1: patch meets a gripper or target box
  std::vector<float> view_labels;   ///< V, 0/1 (docs/annotation.md)
  std::vector<Phase> phases;        ///< one per arm
  std::vector<ViewBoxes> boxes;     ///< one per view
};

/// The class directions the tokens are built from (unit vectors, orthonormal when
/// D ≥ 3 + V).
struct SceneSignatures {
  VectorX<float> gripper;        ///< D
  VectorX<float> target;         ///< D
  VectorX<float> distractor;     ///< D
  RowMatrixX<float> background;  ///< V x D, one direction per view
};

/// A whole episode.
struct Episode {
  SceneOptions options;
  std::uint64_t seed = 0;
  ViewLayout layout;  ///< head grid, then one wrist grid per arm
  CameraRoles roles;  ///< head = 0, wrist[a] = 1 + a
  PatchSize patch;    ///< patch_px x patch_px
  SceneSignatures signatures;
  std::vector<Frame> frames;  ///< F frames

  Index num_views() const noexcept { return layout.num_views(); }
  Index num_arms() const noexcept { return roles.num_arms(); }
  Index num_frames() const noexcept { return Index(frames.size()); }
};

/// The class directions of a configuration (a function of signature_seed, D and V only).
/// @throws InvalidArgument as SceneOptions::validate.
SceneSignatures make_signatures(const SceneOptions& options);

/// Generates one episode.
/// @param options  the scene's knobs (validated)
/// @param seed     the episode: object placement, phase timing and noise
/// @return F frames of N x D tokens with their ground truth
/// @throws InvalidArgument as SceneOptions::validate.
/// @note Thread safety: pure function of its arguments.
Episode make_episode(const SceneOptions& options, std::uint64_t seed);

}  // namespace bfa
