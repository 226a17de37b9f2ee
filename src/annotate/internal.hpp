#pragma once
// What the parts of annotate.hpp's implementation (src/annotate/) share: the checked
// raster of one view that box labelling runs on, and the camera-role rule that turns
// interaction flags into view labels. Internal, not installed.

#include <string>
#include <vector>

#include "bfa/annotate.hpp"

namespace bfa::annotate_internal {

/// u -> pad + u*num/den along one axis.
struct AxisMap {
  Index pad = 0;
  Index num = 1;
  Index den = 1;
};

/// A checked grid, patch size and resize, ready for labelling.
struct Raster {
  Index rows = 0;
  Index cols = 0;
  Index pw = 0;
  Index ph = 0;
  AxisMap mx;
  AxisMap my;
  bool clip_to_source = false;
  double src_w = 0;
  double src_h = 0;
};

/// The raster of one view; `what` prefixes the messages ("view 2: ", or "").
/// @throws InvalidArgument on a grid, patch size or resize that does not fit.
Raster make_raster(const Grid& grid, const PatchSize& patch, const ImageResize& resize,
                   const std::string& what);

/// @throws InvalidArgument on a non-finite coordinate or x1 < x0, y1 < y0.
void check_box(const Box& b, const std::string& what);

/// Sets to 1 the labels (rows*cols floats at out) of the patches a checked box meets.
void mark_box(const Raster& r, const Box& b, float* out) noexcept;

/// @throws InvalidArgument when an output's size differs from the expected one.
void check_out(Index size, Index expected, const char* what);

/// The names of the phases, in the order of `Phase`.
inline constexpr const char* kPhaseNames[] = {"idle", "approaching", "starting-operation",
                                              "moving-with-object", "retracting"};

/// The view labels of one frame (roles.num_views floats at out): the head camera, and
/// the wrist camera of every interacting arm.
void fill_view_labels(const CameraRoles& roles, const std::vector<bool>& interacting,
                      float* out) noexcept;

}  // namespace bfa::annotate_internal
