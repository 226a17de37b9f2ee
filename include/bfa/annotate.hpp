#pragma once
/// @file annotate.hpp
/// Offline supervision for the two importance heads (docs/annotation.md; the paper's "Offline
/// Two-Level Importance Annotation"): 0/1 patch labels from boxes or masks, the encoder's
/// resize (plain or openpi's resize-with-pad), 0/1 view labels from arm phases or from
/// gripper/object overlap, the plain-text phase-interval and box files, and one call that
/// turns a box table into per-frame labels for every view.
///
/// The semantics and the file formats are written out in docs/annotation.md.
///
/// Conventions: pixel coordinates are continuous, x to the right, y down; pixel (i, j) of
/// an image covers [j, j+1) x [i, i+1). Patch (r, c) of a grid with patch size pw x ph
/// covers [c*pw, (c+1)*pw) x [r*ph, (r+1)*ph) of the encoder's input, and its label sits
/// at n = r*W + c (raster order, as in layout.hpp).

#include <cstddef>
#include <cstdint>
#include <iosfwd>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// Largest image side, or grid side times patch side, in pixels. Bounding it keeps every
/// product in the exact box/patch comparisons below 2^53, so no comparison rounds.
inline constexpr Index kMaxPixelExtent = Index{1} << 20;

/// Largest frame number the phase and box files (and `PhaseTable`) accept: a guard
/// against a typo that would make `annotate` allocate labels for billions of frames.
inline constexpr Index kMaxFrame = 9'999'999;

// ------------------------------------------------------------------------------------
// Boxes and patch sizes

/// An axis-aligned box in pixels, half-open: [x0, x1) x [y0, y1).
/// A box with x0 == x1 or y0 == y1 is empty (it labels nothing); x1 < x0 or y1 < y0 is
/// refused where a box enters the library.
struct Box {
  double x0 = 0;
  double y0 = 0;
  double x1 = 0;
  double y1 = 0;

  /// True when the box has no area (x0 >= x1 or y0 >= y1, or a NaN coordinate).
  bool empty() const noexcept { return !(x0 < x1 && y0 < y1); }
  friend bool operator==(const Box& a, const Box& b) noexcept {
    return a.x0 == b.x0 && a.y0 == b.y0 && a.x1 == b.x1 && a.y1 == b.y1;
  }
  friend bool operator!=(const Box& a, const Box& b) noexcept { return !(a == b); }
};

/// True when a and b overlap with positive area (boxes that only share an edge or a
/// corner do not). Empty and reversed boxes overlap nothing.
inline bool overlaps(const Box& a, const Box& b) noexcept {
  const double x0 = a.x0 > b.x0 ? a.x0 : b.x0;
  const double x1 = a.x1 < b.x1 ? a.x1 : b.x1;
  const double y0 = a.y0 > b.y0 ? a.y0 : b.y0;
  const double y1 = a.y1 < b.y1 ? a.y1 : b.y1;
  return x0 < x1 && y0 < y1 && !a.empty() && !b.empty();
}

/// The encoder's patch size in its input pixels (pi0's SigLIP: 14 x 14).
struct PatchSize {
  Index width = 0;   ///< pw
  Index height = 0;  ///< ph
};

// ------------------------------------------------------------------------------------
// The encoder's resize

/// How camera images become the encoder's input.
enum class ResizeMode : std::uint8_t {
  none,     ///< coordinates are already in the encoder's input pixels
  plain,    ///< independent x and y scale, w0 x h0 -> w x h
  with_pad  ///< openpi's resize_with_pad: keep the aspect ratio, centre, pad
};

/// The map from a camera image (w0 x h0) to the encoder's input (w x h).
///
/// Both resizing modes map x to pad_left + x * rw / w0 and y to pad_top + y * rh / h0,
/// with rw x rh the size of the resized image content inside the encoder input (the
/// continuous-coordinate convention of image resamplers: pixel edges map to pixel edges).
/// - plain: rw = w, rh = h, no padding.
/// - with_pad, exactly as openpi computes it in double precision: ratio = max(w0/w, h0/h),
///   rw = int(w0/ratio), rh = int(h0/ratio) (truncation), pad_left = (w - rw) / 2,
///   pad_top = (h - rh) / 2 (integer division; the odd pixel of padding goes right/bottom).
///   The truncation can lose a pixel: 246 x 240 into 224 x 224 gives rw = 223, not 224,
///   because 246/(246/224) evaluates to 223.99999999999997.
/// @note Thread safety: immutable after construction.
class ImageResize {
 public:
  /// Mode none: boxes and masks are already in the encoder's input pixels.
  ImageResize() = default;

  /// Plain resize of a w0 x h0 camera image to w x h.
  /// @throws InvalidArgument when a size is < 1 or > kMaxPixelExtent.
  static ImageResize plain(Index src_width, Index src_height, Index dst_width, Index dst_height);

  /// openpi's resize_with_pad of a w0 x h0 camera image into w x h (see the class note).
  /// @throws InvalidArgument when a size is < 1 or > kMaxPixelExtent, or when the resized
  ///         content would be 0 pixels wide or high.
  static ImageResize with_pad(Index src_width, Index src_height, Index dst_width, Index dst_height);

  ResizeMode mode() const noexcept { return mode_; }
  /// w0, h0 (0 for mode none).
  Index src_width() const noexcept { return src_w_; }
  Index src_height() const noexcept { return src_h_; }
  /// w, h: the encoder's input size (0 for mode none).
  Index dst_width() const noexcept { return dst_w_; }
  Index dst_height() const noexcept { return dst_h_; }
  /// rw, rh: size of the image content inside the encoder input (0 for mode none).
  Index resized_width() const noexcept { return rw_; }
  Index resized_height() const noexcept { return rh_; }
  /// Padding columns on the left and rows on the top.
  Index pad_left() const noexcept { return pad_x_; }
  Index pad_top() const noexcept { return pad_y_; }

  /// The box's corners mapped into encoder pixels, rounded to double, not clipped; for
  /// display and inspection. Labelling does not go through this rounding: it compares the
  /// exact mapped coordinates (see patch_labels_from_boxes).
  Box map(const Box& box) const noexcept;

  friend bool operator==(const ImageResize& a, const ImageResize& b) noexcept {
    return a.mode_ == b.mode_ && a.src_w_ == b.src_w_ && a.src_h_ == b.src_h_ &&
           a.dst_w_ == b.dst_w_ && a.dst_h_ == b.dst_h_;
  }

 private:
  ResizeMode mode_ = ResizeMode::none;
  Index src_w_ = 0, src_h_ = 0;
  Index dst_w_ = 0, dst_h_ = 0;
  Index rw_ = 0, rh_ = 0;
  Index pad_x_ = 0, pad_y_ = 0;
};

// ------------------------------------------------------------------------------------
// Patch labels

/// Patch labels from boxes (docs/annotation.md): n = r*W + c is 1 when patch (r, c) meets some
/// box with positive area, else 0.
///
/// With a resize, boxes are in the camera image's pixels: each box is first clipped to the
/// camera image [0, w0) x [0, h0) (so it never spills into the padding), then mapped; with
/// mode none it is in encoder pixels. Either way only the grid's area [0, W*pw) x
/// [0, H*ph) is labelled: parts beyond it are clipped. The comparisons between mapped box
/// edges and patch edges are exact (no rounding), so a box edge that lands exactly on a
/// patch edge never labels the patch on the other side.
///
/// @param[in]  boxes   any number of boxes; empty ones label nothing
/// @param[in]  grid    H x W patches
/// @param[in]  patch   pw x ph encoder pixels
/// @param[in]  resize  camera -> encoder map; with a resize, the encoder input must
///                     patchify into the grid: floor(w/pw) = W and floor(h/ph) = H
/// @param[out] out     H*W floats, raster order, overwritten with 0 or 1
/// @throws InvalidArgument for a box with a non-finite coordinate or x1 < x0 or y1 < y0
///         (the message names the box's index and values), a grid or patch side < 1, a
///         grid extent beyond kMaxPixelExtent, a grid that does not match the resize, or
///         out.size() != H*W.
/// @note Thread safety: pure function of its arguments.
void patch_labels_from_boxes(const std::vector<Box>& boxes, const Grid& grid,
                             const PatchSize& patch, const ImageResize& resize,
                             Eigen::Ref<VectorX<float>> out);

/// Convenience form of patch_labels_from_boxes returning the H*W labels.
VectorX<float> patch_labels_from_boxes(const std::vector<Box>& boxes, const Grid& grid,
                                       const PatchSize& patch,
                                       const ImageResize& resize = ImageResize());

/// A read-only view of a row-major 8-bit mask in caller memory; nonzero = set.
/// @note Thread safety: a pointer and three integers; share it freely.
class MaskView {
 public:
  MaskView() = default;
  /// @param data        first byte of row 0 (caller-owned, must outlive the view)
  /// @param height      H_px rows
  /// @param width       W_px columns
  /// @param row_stride  bytes between the starts of consecutive rows (>= width); defaults
  ///                    to width (dense)
  /// @throws InvalidArgument for a negative shape, a stride < width or a null pointer
  ///         with a non-empty shape.
  MaskView(const std::uint8_t* data, Index height, Index width, Index row_stride = -1);

  const std::uint8_t* data() const noexcept { return data_; }
  Index height() const noexcept { return height_; }
  Index width() const noexcept { return width_; }
  Index row_stride() const noexcept { return stride_; }
  const std::uint8_t* row(Index i) const noexcept { return data_ + i * stride_; }

 private:
  const std::uint8_t* data_ = nullptr;
  Index height_ = 0;
  Index width_ = 0;
  Index stride_ = 0;
};

/// Patch labels from a pixel mask (the paper: "if a patch contains pixels within the mask,
/// we assign it a score of 1, otherwise, 0").
///
/// - Mode none: the mask is in encoder pixels and a patch is 1 when any of its pixels is
///   set. The mask must patchify into the grid the way a stride-p convolution does:
///   floor(H_px/ph) = H and floor(W_px/pw) = W; the trailing H_px - H*ph rows and
///   W_px - W*pw columns are seen by no patch and are ignored (SigLIP at 384 px with
///   14 px patches: 27 x 27 patches cover 378 px).
/// - With a resize: the mask is in camera pixels and must be exactly w0 x h0. It labels
///   what the union of its set pixels, each the unit box [j, j+1) x [i, i+1), labels
///   through patch_labels_from_boxes with the same resize: exact, with no resampling of
///   the mask.
///
/// @param[in]  mask    H_px x W_px bytes, any row stride
/// @param[out] out     H*W floats, raster order, overwritten with 0 or 1
/// @throws InvalidArgument when the mask does not match the grid or the resize (the
///         message names both sizes), or as patch_labels_from_boxes.
/// @note Thread safety: pure function of its arguments.
void patch_labels_from_mask(const MaskView& mask, const Grid& grid, const PatchSize& patch,
                            const ImageResize& resize, Eigen::Ref<VectorX<float>> out);

/// Convenience form of patch_labels_from_mask returning the H*W labels.
VectorX<float> patch_labels_from_mask(const MaskView& mask, const Grid& grid,
                                      const PatchSize& patch,
                                      const ImageResize& resize = ImageResize());

// ------------------------------------------------------------------------------------
// Arm phases and view labels

/// What an arm does in a frame (the paper's four phases, plus idle for "not annotated").
enum class Phase : std::uint8_t {
  idle,
  approaching,
  starting_operation,
  moving_with_object,
  retracting
};

/// An arm interacts with an object in starting-operation and moving-with-object.
constexpr bool interacts(Phase p) noexcept {
  return p == Phase::starting_operation || p == Phase::moving_with_object;
}

/// "idle", "approaching", "starting-operation", "moving-with-object", "retracting".
const char* phase_name(Phase p) noexcept;

/// The phase with that name; each '-' may be written '_' ("moving_with_object").
/// Case-sensitive. std::nullopt for anything else.
std::optional<Phase> phase_from_name(std::string_view name) noexcept;

/// Which view plays which role. The head (global) camera is always labelled 1; the wrist
/// camera of arm a is labelled 1 exactly when arm a interacts; a view with no role is
/// always 0 (it never captures the interaction the labels stand for).
struct CameraRoles {
  /// Marks an arm without a wrist camera.
  static constexpr Index kNoView = -1;

  Index num_views = 0;       ///< V
  Index head = 0;            ///< the global camera's view index
  std::vector<Index> wrist;  ///< wrist[a]: the view of arm a's wrist camera, or kNoView

  /// Number of arms (wrist.size()).
  Index num_arms() const noexcept { return static_cast<Index>(wrist.size()); }

  /// The paper's setting: 3 views, 0 = head, 1 = left wrist (arm 0), 2 = right wrist
  /// (arm 1).
  static CameraRoles paper_default() { return CameraRoles{3, 0, {1, 2}}; }

  /// @throws InvalidArgument when V < 1, a view index is outside [0, V), or a view has two
  ///         roles.
  void validate() const;
};

/// View labels from per-arm interaction flags.
/// @param[in]  interacting  one flag per arm (size roles.num_arms())
/// @param[out] out          V floats, overwritten with 0 or 1
/// @throws InvalidArgument for invalid roles, a flag count != number of arms, or
///         out.size() != V.
void view_labels_from_interaction(const CameraRoles& roles, const std::vector<bool>& interacting,
                                  Eigen::Ref<VectorX<float>> out);
VectorX<float> view_labels_from_interaction(const CameraRoles& roles,
                                            const std::vector<bool>& interacting);

/// View labels from per-arm phases (interaction = interacts(phase)).
/// @param[in]  phases  one phase per arm (size roles.num_arms())
/// @param[out] out     V floats, overwritten with 0 or 1
void view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases,
                             Eigen::Ref<VectorX<float>> out);
VectorX<float> view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases);

/// Interaction from boxes (docs/annotation.md): true when some gripper box overlaps some object box
/// with positive area (both in the head view's pixels; overlap is the same before and
/// after a resize, so no mapping is needed).
bool boxes_interact(const std::vector<Box>& gripper_boxes,
                    const std::vector<Box>& object_boxes) noexcept;

/// Removes flickers from per-frame flags (an addition to the paper: detector boxes
/// flicker, manual phases do not).
///
/// The flags are split into runs (maximal stretches of equal value). While some run is
/// shorter than min_run and is not the only run, the shortest such run (the earliest one
/// among equally short runs) is flipped, which merges it with its neighbours. So:
/// - no run of the result is shorter than min_run, unless the result is a single run;
/// - a run of at least min_run frames in the input keeps all its frames (runs only grow);
/// - min_run <= 1 returns the flags unchanged.
/// @throws InvalidArgument when min_run < 0.
/// @note Runs in O(F log F) for F flags.
std::vector<bool> smooth_flags(const std::vector<bool>& flags, Index min_run);

// ------------------------------------------------------------------------------------
// Phase intervals (manual annotation)

/// One line of a phase file: arm `arm` of episode `episode` is in `phase` for frames
/// first ... last (inclusive).
struct PhaseInterval {
  Index episode = 0;
  Index arm = 0;
  Phase phase = Phase::idle;
  Index first = 0;
  Index last = 0;
  friend bool operator==(const PhaseInterval& a, const PhaseInterval& b) noexcept {
    return a.episode == b.episode && a.arm == b.arm && a.phase == b.phase && a.first == b.first &&
           a.last == b.last;
  }
};

/// Per-episode, per-arm, per-frame phases, stored as the disjoint intervals they were
/// given in (explicit idle intervals included); a frame no interval covers is idle.
/// @note Thread safety: const members may be called concurrently.
class PhaseTable {
 public:
  /// Adds one interval.
  /// @throws InvalidArgument when episode, arm or first is negative, first > last,
  ///         last > kMaxFrame, or the interval overlaps one of the same episode and arm.
  void add(const PhaseInterval& interval);

  /// The interval of the same episode and arm that shares a frame with `interval`, if any
  /// (the one with the largest first frame among them).
  std::optional<PhaseInterval> overlapping(const PhaseInterval& interval) const;

  /// The phase of an arm in a frame (idle when no interval covers it).
  Phase phase(Index episode, Index arm, Index frame) const;

  /// Frames 0 ... num_frames-1 of one arm, one phase each.
  std::vector<Phase> frames(Index episode, Index arm, Index num_frames) const;

  /// All intervals, sorted by (episode, arm, first).
  std::vector<PhaseInterval> intervals() const;

  /// The episodes that have at least one interval, ascending.
  std::vector<Index> episodes() const;

  /// 1 + the largest last frame of the episode's intervals (0 when it has none).
  Index end_frame(Index episode) const;

  /// Number of intervals.
  std::size_t size() const noexcept { return size_; }
  bool empty() const noexcept { return size_ == 0; }

  friend bool operator==(const PhaseTable& a, const PhaseTable& b) {
    return a.by_key_ == b.by_key_;
  }
  friend bool operator!=(const PhaseTable& a, const PhaseTable& b) { return !(a == b); }

 private:
  struct Span {
    Index last = 0;
    Phase phase = Phase::idle;
    friend bool operator==(const Span& a, const Span& b) noexcept {
      return a.last == b.last && a.phase == b.phase;
    }
  };
  // (episode, arm) -> first frame -> (last frame, phase); intervals of a key are disjoint.
  std::map<std::pair<Index, Index>, std::map<Index, Span>> by_key_;
  std::size_t size_ = 0;
};

/// Reads a phase file: one interval per line, `episode arm phase first_frame last_frame`,
/// whitespace-separated; `#` starts a comment; blank lines are skipped (docs/annotation.md).
/// @param source  the name errors give (a file name)
/// @throws FormatError "source:line: what is wrong" for a wrong field count, a bad
///         integer, an unknown phase, first > last, a frame beyond kMaxFrame, or an
///         interval overlapping an earlier one of the same episode and arm (both lines are
///         named).
PhaseTable read_phase_intervals(std::istream& in, const std::string& source = "<stream>");
/// read_phase_intervals on a string.
PhaseTable parse_phase_intervals(const std::string& text, const std::string& source = "<string>");
/// read_phase_intervals on a file. @throws IoError when it cannot be opened.
PhaseTable load_phase_intervals(const std::string& path);

/// Writes the table in the format read_phase_intervals reads (a header comment, then one
/// line per interval in intervals() order, hyphenated phase names), so that
/// parse_phase_intervals(format_phase_intervals(t)) == t.
void write_phase_intervals(std::ostream& out, const PhaseTable& table);
std::string format_phase_intervals(const PhaseTable& table);
/// @throws IoError when the file cannot be written.
void save_phase_intervals(const std::string& path, const PhaseTable& table);

// ------------------------------------------------------------------------------------
// Box files and whole-episode annotation

/// What a detected box shows.
enum class BoxKind : std::uint8_t {
  target,  ///< a task-relevant region: labels patches only
  object,  ///< an object an arm can interact with: labels patches, and a gripper box
           ///< overlapping it in the head view marks interaction
  gripper  ///< an arm's gripper (LabeledBox::arm): labels patches, interacts with objects
};

/// One line of a box file.
struct LabeledBox {
  Index episode = 0;
  Index frame = 0;
  Index view = 0;
  BoxKind kind = BoxKind::target;
  Index arm = -1;  ///< the gripper's arm; ignored for other kinds
  Box box;         ///< in the view's camera pixels (encoder pixels for resize mode none)
  Index line = 0;  ///< line in the source file (0 when built in code), for error messages
};

/// A box file's contents.
struct BoxTable {
  std::string source;             ///< the name errors give
  std::vector<LabeledBox> boxes;  ///< in file order
};

/// Reads a box file: one box per line, `episode frame view kind x0 y0 x1 y1` with kind
/// `target`, `object` or `gripper:<arm>`; `#` comments and blank lines as in the phase
/// file (docs/annotation.md).
/// @throws FormatError "source:line: what is wrong" for a wrong field count, a bad
///         integer or number, an unknown kind, a non-finite coordinate, x1 < x0 or
///         y1 < y0, or a frame beyond kMaxFrame.
BoxTable read_boxes(std::istream& in, const std::string& source = "<stream>");
BoxTable parse_boxes(const std::string& text, const std::string& source = "<string>");
/// @throws IoError when the file cannot be opened.
BoxTable load_boxes(const std::string& path);

/// The encoder geometry of one view.
struct ViewGeometry {
  Grid grid;           ///< H_v x W_v patches
  PatchSize patch;     ///< pw x ph encoder pixels
  ImageResize resize;  ///< camera -> encoder input (mode none: boxes in encoder pixels)
};

/// Everything `annotate` needs besides the boxes.
struct AnnotationConfig {
  std::vector<ViewGeometry> views;  ///< V views, in the order of the stacked tokens
  CameraRoles roles;                ///< roles.num_views must be V
  /// Minimum run of box-derived interaction flags, per arm (smooth_flags); 1 = off.
  /// Not applied to phases, which are trusted as annotated.
  Index min_interaction_run = 1;
  bool label_targets = true;   ///< target boxes label patches
  bool label_objects = true;   ///< object boxes label patches
  bool label_grippers = true;  ///< gripper boxes label patches

  /// The V grids as a layout (patch label columns follow it).
  ViewLayout layout() const;
  /// @throws InvalidArgument for no view, a grid or patch side < 1, a grid that does not
  ///         match its view's resize, invalid roles, roles.num_views != V, or
  ///         min_interaction_run < 1.
  void validate() const;
};

/// The labels of one episode, one row per frame 0 ... F-1.
struct EpisodeLabels {
  Index episode = 0;
  /// F x N, N = sum of H_v*W_v: row f is frame f's patch labels, view after view (the
  /// column of patch (r, c) of view v is off_v + r*W_v + c, as in layout.hpp).
  RowMatrixX<float> patch;
  /// F x V: row f is frame f's view labels.
  RowMatrixX<float> view;
  Index num_frames() const noexcept { return patch.rows(); }
};

/// Turns a box table (and optional manual phases) into per-frame labels.
///
/// Episodes: every episode that has a box or (when given) a phase interval, ascending.
/// Frames of an episode: 0 ... F-1 with F = 1 + the largest frame number it has in the
/// boxes or the phases (a frame with no box gets zero patch labels; an empty box is a
/// way to extend an episode).
/// Patch labels of frame f, view v: patch_labels_from_boxes over the boxes of (f, v) whose
/// kind is enabled, through the view's geometry.
/// View labels: from phases when `phases` is given (frames and arms without an interval
/// are idle); otherwise arm a interacts in frame f when its gripper boxes in the head
/// view overlap an object box there (boxes_interact), smoothed per arm over the episode
/// with min_interaction_run; then view_labels_from_interaction.
///
/// @throws InvalidArgument for an invalid config, or a box (named by source:line) whose
///         view is outside [0, V), whose gripper arm is outside [0, arms), whose box is
///         reversed or non-finite, or whose episode or frame is out of range; or a phase
///         interval whose arm is outside [0, arms).
/// @note Thread safety: pure function of its arguments.
std::vector<EpisodeLabels> annotate(const BoxTable& boxes, const AnnotationConfig& config,
                                    const PhaseTable* phases = nullptr);

}  // namespace bfa
