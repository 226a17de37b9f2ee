/// @file annotate/patch_labels.cpp
/// Patch labels (annotate.hpp): the encoder's resize, and the exact geometry that decides
/// which patches a box, or a mask's set pixels, meet.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "bfa/annotate.hpp"
#include "internal.hpp"

namespace bfa {

using annotate_internal::AxisMap;
using annotate_internal::check_box;
using annotate_internal::check_out;
using annotate_internal::make_raster;
using annotate_internal::mark_box;
using annotate_internal::Raster;

namespace {

// ------------------------------------------------------------------------------------
// Exact geometry.
//
// Along one axis a box edge u (camera pixels) lands at pad + u*num/den (encoder pixels),
// and patch k spans [k*cell, (k+1)*cell). Rather than rounding the mapped edge and then
// comparing, every test is rewritten as  integer  <=>  u*num  with the integer side
// (k*cell - pad)*den exact (below 2^53 thanks to kMaxPixelExtent) and the product u*num
// split exactly into its rounded value and its error with one fma.

/// Sign of L - x*m in exact arithmetic, for an integer |L| < 2^53, a finite x and an
/// integer 1 <= m < 2^53 with x*m finite.
int compare_exact(Index L, double x, Index m) noexcept {
  const double md = static_cast<double>(m);
  const double p = x * md;
  // x*m == p + e exactly. The error term can only be inexact when the product underflows,
  // and then p is tiny and nonzero, so it never equals the integer L and e is not used.
  const double e = std::fma(x, md, -p);
  const double l = static_cast<double>(L);
  if (l < p) return -1;  // L <= pred(p) < x*m, as L is representable
  if (l > p) return 1;
  return e > 0 ? -1 : (e < 0 ? 1 : 0);
}

/// Half-open range of patch indices.
struct CellSpan {
  Index lo = 0;
  Index hi = 0;
};

/// First k in [0, n) with pred(k), or n; pred must be false ... false true ... true.
template <class Pred>
Index first_true(Index n, Pred pred) {
  Index lo = 0;
  Index hi = n;
  while (lo < hi) {
    const Index mid = lo + (hi - lo) / 2;
    if (pred(mid))
      hi = mid;
    else
      lo = mid + 1;
  }
  return lo;
}

/// The cells k in [0, cells) whose interval meets the mapped (a0, a1) with positive
/// length, for a0 < a1:  k*cell < pad + a1*num/den  and  (k+1)*cell > pad + a0*num/den.
CellSpan axis_span(double a0, double a1, Index cells, Index cell, const AxisMap& m) {
  const Index lo = first_true(cells, [&](Index k) {
    return compare_exact(((k + 1) * cell - m.pad) * m.den, a0, m.num) > 0;
  });
  const Index hi = first_true(
      cells, [&](Index k) { return compare_exact((k * cell - m.pad) * m.den, a1, m.num) >= 0; });
  return {lo, std::max(lo, hi)};
}

void check_extent(Index v, const char* what) {
  BFA_CHECK(v >= 1 && v <= kMaxPixelExtent, "resize ", what, " is ", v, " px but must be in [1, ",
            kMaxPixelExtent, "]");
}

}  // namespace

namespace annotate_internal {

Raster make_raster(const Grid& grid, const PatchSize& patch, const ImageResize& resize,
                   const std::string& what) {
  BFA_CHECK(grid.rows >= 1 && grid.cols >= 1, what, "grid has ", grid.rows, "x", grid.cols,
            " patches but both sides must be >= 1");
  BFA_CHECK(patch.width >= 1 && patch.height >= 1, what, "patch size is ", patch.width, "x",
            patch.height, " px but both sides must be >= 1");
  BFA_CHECK(grid.cols <= kMaxPixelExtent / patch.width, what, "grid is ", grid.cols, " patches of ",
            patch.width, " px wide, beyond the largest supported extent of ", kMaxPixelExtent,
            " px");
  BFA_CHECK(grid.rows <= kMaxPixelExtent / patch.height, what, "grid is ", grid.rows,
            " patches of ", patch.height, " px high, beyond the largest supported extent of ",
            kMaxPixelExtent, " px");
  Raster r;
  r.rows = grid.rows;
  r.cols = grid.cols;
  r.pw = patch.width;
  r.ph = patch.height;
  if (resize.mode() == ResizeMode::none) return r;

  // A stride-p patchify convolution turns w pixels into floor(w/p) patches.
  BFA_CHECK(resize.dst_width() / patch.width == grid.cols, what, "the encoder input is ",
            resize.dst_width(), " px wide, which patchifies into ",
            resize.dst_width() / patch.width, " columns of ", patch.width, " px, but the grid has ",
            grid.cols, " columns");
  BFA_CHECK(resize.dst_height() / patch.height == grid.rows, what, "the encoder input is ",
            resize.dst_height(), " px high, which patchifies into ",
            resize.dst_height() / patch.height, " rows of ", patch.height, " px, but the grid has ",
            grid.rows, " rows");
  r.mx = AxisMap{resize.pad_left(), resize.resized_width(), resize.src_width()};
  r.my = AxisMap{resize.pad_top(), resize.resized_height(), resize.src_height()};
  r.clip_to_source = true;
  r.src_w = static_cast<double>(resize.src_width());
  r.src_h = static_cast<double>(resize.src_height());
  return r;
}

void check_box(const Box& b, const std::string& what) {
  BFA_CHECK(
      std::isfinite(b.x0) && std::isfinite(b.y0) && std::isfinite(b.x1) && std::isfinite(b.y1),
      what, " [", b.x0, ", ", b.x1, ") x [", b.y0, ", ", b.y1, ") has a non-finite coordinate");
  BFA_CHECK(b.x0 <= b.x1, what, " [", b.x0, ", ", b.x1, ") x [", b.y0, ", ", b.y1,
            ") has x1=", b.x1, " < x0=", b.x0);
  BFA_CHECK(b.y0 <= b.y1, what, " [", b.x0, ", ", b.x1, ") x [", b.y0, ", ", b.y1,
            ") has y1=", b.y1, " < y0=", b.y0);
}

void mark_box(const Raster& r, const Box& b, float* out) noexcept {
  double x0 = b.x0, x1 = b.x1, y0 = b.y0, y1 = b.y1;
  if (r.clip_to_source) {
    // A box that leaves the camera image must not reach into the padding.
    x0 = std::max(x0, 0.0);
    y0 = std::max(y0, 0.0);
    x1 = std::min(x1, r.src_w);
    y1 = std::min(y1, r.src_h);
  }
  // Degenerate boxes have no area; the span test alone would catch a patch around them.
  if (!(x0 < x1 && y0 < y1)) return;
  const CellSpan cs = axis_span(x0, x1, r.cols, r.pw, r.mx);
  const CellSpan rs = axis_span(y0, y1, r.rows, r.ph, r.my);
  for (Index row = rs.lo; row < rs.hi; ++row)
    std::fill(out + row * r.cols + cs.lo, out + row * r.cols + cs.hi, 1.0f);
}

void check_out(Index size, Index expected, const char* what) {
  BFA_CHECK(size == expected, what, " output has size ", size, " but needs ", expected);
}

}  // namespace annotate_internal

// ------------------------------------------------------------------------------------
// ImageResize

ImageResize ImageResize::plain(Index src_width, Index src_height, Index dst_width,
                               Index dst_height) {
  check_extent(src_width, "source width");
  check_extent(src_height, "source height");
  check_extent(dst_width, "target width");
  check_extent(dst_height, "target height");
  ImageResize r;
  r.mode_ = ResizeMode::plain;
  r.src_w_ = src_width;
  r.src_h_ = src_height;
  r.dst_w_ = r.rw_ = dst_width;
  r.dst_h_ = r.rh_ = dst_height;
  return r;
}

ImageResize ImageResize::with_pad(Index src_width, Index src_height, Index dst_width,
                                  Index dst_height) {
  check_extent(src_width, "source width");
  check_extent(src_height, "source height");
  check_extent(dst_width, "target width");
  check_extent(dst_height, "target height");
  // The same double-precision operations as openpi, so the truncation agrees with it to
  // the pixel, including where w0/ratio falls just below an integer.
  const double w0 = static_cast<double>(src_width);
  const double h0 = static_cast<double>(src_height);
  const double ratio =
      std::max(w0 / static_cast<double>(dst_width), h0 / static_cast<double>(dst_height));
  const Index rw = static_cast<Index>(w0 / ratio);
  const Index rh = static_cast<Index>(h0 / ratio);
  BFA_CHECK(rw >= 1 && rh >= 1, "resize_with_pad of ", src_width, "x", src_height, " into ",
            dst_width, "x", dst_height, " leaves a ", rw, "x", rh, " image");
  ImageResize r;
  r.mode_ = ResizeMode::with_pad;
  r.src_w_ = src_width;
  r.src_h_ = src_height;
  r.dst_w_ = dst_width;
  r.dst_h_ = dst_height;
  r.rw_ = rw;
  r.rh_ = rh;
  r.pad_x_ = (dst_width - rw) / 2;
  r.pad_y_ = (dst_height - rh) / 2;
  return r;
}

Box ImageResize::map(const Box& b) const noexcept {
  if (mode_ == ResizeMode::none) return b;
  const double sx = static_cast<double>(rw_), sy = static_cast<double>(rh_);
  const double w0 = static_cast<double>(src_w_), h0 = static_cast<double>(src_h_);
  const double px = static_cast<double>(pad_x_), py = static_cast<double>(pad_y_);
  return Box{px + b.x0 * sx / w0, py + b.y0 * sy / h0, px + b.x1 * sx / w0, py + b.y1 * sy / h0};
}

// ------------------------------------------------------------------------------------
// Patch labels

void patch_labels_from_boxes(const std::vector<Box>& boxes, const Grid& grid,
                             const PatchSize& patch, const ImageResize& resize,
                             Eigen::Ref<VectorX<float>> out) {
  const Raster r = make_raster(grid, patch, resize, "");
  check_out(out.size(), grid.size(), "patch label");
  for (std::size_t i = 0; i < boxes.size(); ++i) check_box(boxes[i], detail::concat("box ", i));
  out.setZero();
  for (const Box& b : boxes) mark_box(r, b, out.data());
}

VectorX<float> patch_labels_from_boxes(const std::vector<Box>& boxes, const Grid& grid,
                                       const PatchSize& patch, const ImageResize& resize) {
  VectorX<float> out(std::max<Index>(grid.size(), 0));
  patch_labels_from_boxes(boxes, grid, patch, resize, out);
  return out;
}

MaskView::MaskView(const std::uint8_t* data, Index height, Index width, Index row_stride)
    : data_(data), height_(height), width_(width), stride_(row_stride < 0 ? width : row_stride) {
  BFA_CHECK(height_ >= 0 && width_ >= 0, "mask has a negative shape (", height_, " x ", width_,
            ")");
  BFA_CHECK(stride_ >= width_, "mask has row_stride=", stride_, " but width=", width_,
            " (the stride must be >= width)");
  BFA_CHECK(data_ != nullptr || height_ * width_ == 0, "mask is a null pointer with shape ",
            height_, " x ", width_);
}

void patch_labels_from_mask(const MaskView& mask, const Grid& grid, const PatchSize& patch,
                            const ImageResize& resize, Eigen::Ref<VectorX<float>> out) {
  const Raster r = make_raster(grid, patch, resize, "");
  check_out(out.size(), grid.size(), "patch label");
  float* labels = out.data();

  if (resize.mode() == ResizeMode::none) {
    BFA_CHECK(mask.height() / patch.height == grid.rows, "mask is ", mask.height(),
              " px high, which patchifies into ", mask.height() / patch.height, " rows of ",
              patch.height, " px, but the grid has ", grid.rows, " rows");
    BFA_CHECK(mask.width() / patch.width == grid.cols, "mask is ", mask.width(),
              " px wide, which patchifies into ", mask.width() / patch.width, " columns of ",
              patch.width, " px, but the grid has ", grid.cols, " columns");
    for (Index pr = 0; pr < grid.rows; ++pr) {
      for (Index pc = 0; pc < grid.cols; ++pc) {
        bool set = false;
        for (Index y = pr * patch.height; y < (pr + 1) * patch.height && !set; ++y) {
          const std::uint8_t* row = mask.row(y) + pc * patch.width;
          set = std::any_of(row, row + patch.width, [](std::uint8_t v) { return v != 0; });
        }
        labels[pr * grid.cols + pc] = set ? 1.0f : 0.0f;
      }
    }
    return;
  }

  BFA_CHECK(mask.width() == resize.src_width() && mask.height() == resize.src_height(), "mask is ",
            mask.width(), "x", mask.height(), " px but the resize maps camera images of ",
            resize.src_width(), "x", resize.src_height(), " px");
  out.setZero();
  // The union of the set pixels' unit boxes, one row at a time: a run of set pixels is
  // one box, which meets exactly the patches its pixels meet.
  for (Index y = 0; y < mask.height(); ++y) {
    const CellSpan rows =
        axis_span(static_cast<double>(y), static_cast<double>(y + 1), r.rows, r.ph, r.my);
    if (rows.lo >= rows.hi) continue;
    const std::uint8_t* row = mask.row(y);
    Index x = 0;
    while (x < mask.width()) {
      if (row[x] == 0) {
        ++x;
        continue;
      }
      const Index x0 = x;
      while (x < mask.width() && row[x] != 0) ++x;
      const CellSpan cols =
          axis_span(static_cast<double>(x0), static_cast<double>(x), r.cols, r.pw, r.mx);
      for (Index pr = rows.lo; pr < rows.hi; ++pr)
        std::fill(labels + pr * r.cols + cols.lo, labels + pr * r.cols + cols.hi, 1.0f);
    }
  }
}

VectorX<float> patch_labels_from_mask(const MaskView& mask, const Grid& grid,
                                      const PatchSize& patch, const ImageResize& resize) {
  VectorX<float> out(std::max<Index>(grid.size(), 0));
  patch_labels_from_mask(mask, grid, patch, resize, out);
  return out;
}

}  // namespace bfa
