#include "bfa/annotate.hpp"

#include "bfa/io/file.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <istream>
#include <iterator>
#include <ostream>
#include <set>
#include <sstream>
#include <system_error>
#include <tuple>

namespace bfa {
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

/// u -> pad + u*num/den along one axis.
struct AxisMap {
  Index pad = 0;
  Index num = 1;
  Index den = 1;
};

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

/// Sets to 1 the labels (rows*cols floats at out) of the patches a checked box meets.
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

void check_extent(Index v, const char* what) {
  BFA_CHECK(v >= 1 && v <= kMaxPixelExtent, "resize ", what, " is ", v, " px but must be in [1, ",
            kMaxPixelExtent, "]");
}

// ------------------------------------------------------------------------------------
// Views

constexpr const char* kPhaseNames[] = {"idle", "approaching", "starting-operation",
                                       "moving-with-object", "retracting"};

void fill_view_labels(const CameraRoles& roles, const std::vector<bool>& interacting,
                      float* out) noexcept {
  std::fill(out, out + roles.num_views, 0.0f);
  out[roles.head] = 1.0f;
  for (Index a = 0; a < roles.num_arms(); ++a) {
    const Index w = roles.wrist[static_cast<std::size_t>(a)];
    if (w != CameraRoles::kNoView && interacting[static_cast<std::size_t>(a)]) out[w] = 1.0f;
  }
}

void check_flags(const CameraRoles& roles, std::size_t n, const char* what) {
  BFA_CHECK(static_cast<Index>(n) == roles.num_arms(), "got ", n, " ", what,
            " but the camera roles have ", roles.num_arms(), " arms");
}

// ------------------------------------------------------------------------------------
// Text files

/// Splits a line at whitespace, after cutting it at '#'.
std::vector<std::string_view> split_fields(std::string_view line) {
  const std::size_t hash = line.find('#');
  if (hash != std::string_view::npos) line = line.substr(0, hash);
  std::vector<std::string_view> fields;
  constexpr std::string_view kSpace = " \t\r\v\f";
  std::size_t pos = 0;
  while (true) {
    pos = line.find_first_not_of(kSpace, pos);
    if (pos == std::string_view::npos) break;
    const std::size_t end = std::min(line.find_first_of(kSpace, pos), line.size());
    fields.push_back(line.substr(pos, end - pos));
    pos = end;
  }
  return fields;
}

/// Reads the lines of one text file, keeping the line number for error messages.
class LineReader {
 public:
  LineReader(std::istream& in, const std::string& source) : in_(in), source_(source) {}

  /// The next line with at least one field; false at the end.
  bool next(std::vector<std::string_view>& fields) {
    while (std::getline(in_, line_)) {
      ++line_no_;
      fields = split_fields(line_);
      if (!fields.empty()) return true;
    }
    if (in_.bad()) detail::fail<IoError>(detail::concat("reading ", source_, " failed"));
    return false;
  }

  Index line_no() const noexcept { return line_no_; }

  template <class... Args>
  [[noreturn]] void fail(Args&&... args) const {
    detail::fail<FormatError>(
        detail::concat(source_, ":", line_no_, ": ", std::forward<Args>(args)...));
  }

  Index index(std::string_view tok, const char* what) const {
    // from_chars would take a '-'; the formats have no negative integers.
    if (tok.empty() || tok[0] < '0' || tok[0] > '9')
      fail(what, " '", tok, "' is not a non-negative integer");
    Index v = 0;
    const auto [ptr, ec] = std::from_chars(tok.data(), tok.data() + tok.size(), v);
    if (ec == std::errc::result_out_of_range) fail(what, " '", tok, "' is out of range");
    if (ec != std::errc() || ptr != tok.data() + tok.size())
      fail(what, " '", tok, "' is not a non-negative integer");
    return v;
  }

  Index frame(std::string_view tok, const char* what) const {
    const Index f = index(tok, what);
    if (f > kMaxFrame)
      fail(what, " ", f, " exceeds the largest supported frame number ", kMaxFrame);
    return f;
  }

  double number(std::string_view tok, const char* what) const {
    double v = 0;
    const auto [ptr, ec] =
        std::from_chars(tok.data(), tok.data() + tok.size(), v, std::chars_format::general);
    if (ec == std::errc::result_out_of_range) fail(what, " '", tok, "' is out of range");
    if (ec != std::errc() || ptr != tok.data() + tok.size())
      fail(what, " '", tok, "' is not a number");
    if (!std::isfinite(v)) fail(what, " '", tok, "' is not a finite number");
    return v;
  }

 private:
  std::istream& in_;
  const std::string& source_;
  std::string line_;
  Index line_no_ = 0;
};

// The whole file, read without blocking on a FIFO and without a mapping (io/file.hpp);
// the parsers then read it from memory.
std::istringstream open_for_reading(const std::string& path, const char* what) {
  const std::vector<std::uint8_t> bytes = io::read_regular_file(path, what);
  return std::istringstream(std::string(bytes.begin(), bytes.end()));
}

}  // namespace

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

// ------------------------------------------------------------------------------------
// Phases and views

const char* phase_name(Phase p) noexcept {
  const auto i = static_cast<std::size_t>(p);
  return i < std::size(kPhaseNames) ? kPhaseNames[i] : "?";
}

std::optional<Phase> phase_from_name(std::string_view name) noexcept {
  for (std::size_t i = 0; i < std::size(kPhaseNames); ++i) {
    const std::string_view candidate = kPhaseNames[i];
    if (candidate.size() != name.size()) continue;
    bool same = true;
    for (std::size_t k = 0; k < name.size() && same; ++k)
      same = candidate[k] == (name[k] == '_' ? '-' : name[k]);
    if (same) return static_cast<Phase>(i);
  }
  return std::nullopt;
}

void CameraRoles::validate() const {
  BFA_CHECK(num_views >= 1, "camera roles have num_views=", num_views,
            " but need at least one view");
  BFA_CHECK(head >= 0 && head < num_views, "camera roles: the head camera is view ", head,
            " but there are V=", num_views, " views");
  for (std::size_t a = 0; a < wrist.size(); ++a) {
    const Index w = wrist[a];
    if (w == kNoView) continue;
    BFA_CHECK(w >= 0 && w < num_views, "camera roles: arm ", a, " has wrist camera view ", w,
              " but there are V=", num_views, " views (kNoView = -1 means none)");
    BFA_CHECK(w != head, "camera roles: arm ", a, " has wrist camera view ", w,
              ", which is also the head camera");
    for (std::size_t b = 0; b < a; ++b)
      BFA_CHECK(wrist[b] != w, "camera roles: arms ", b, " and ", a,
                " both have wrist camera view ", w);
  }
}

void view_labels_from_interaction(const CameraRoles& roles, const std::vector<bool>& interacting,
                                  Eigen::Ref<VectorX<float>> out) {
  roles.validate();
  check_flags(roles, interacting.size(), "interaction flags");
  check_out(out.size(), roles.num_views, "view label");
  fill_view_labels(roles, interacting, out.data());
}

VectorX<float> view_labels_from_interaction(const CameraRoles& roles,
                                            const std::vector<bool>& interacting) {
  VectorX<float> out(std::max<Index>(roles.num_views, 0));
  view_labels_from_interaction(roles, interacting, out);
  return out;
}

void view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases,
                             Eigen::Ref<VectorX<float>> out) {
  check_flags(roles, phases.size(), "arm phases");
  std::vector<bool> interacting(phases.size());
  for (std::size_t a = 0; a < phases.size(); ++a) interacting[a] = interacts(phases[a]);
  view_labels_from_interaction(roles, interacting, out);
}

VectorX<float> view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases) {
  VectorX<float> out(std::max<Index>(roles.num_views, 0));
  view_labels_from_phases(roles, phases, out);
  return out;
}

bool boxes_interact(const std::vector<Box>& gripper_boxes,
                    const std::vector<Box>& object_boxes) noexcept {
  for (const Box& g : gripper_boxes)
    for (const Box& o : object_boxes)
      if (overlaps(g, o)) return true;
  return false;
}

std::vector<bool> smooth_flags(const std::vector<bool>& flags, Index min_run) {
  BFA_CHECK(min_run >= 0, "min_run=", min_run, " but must be >= 0");
  if (min_run <= 1 || flags.size() < 2) return flags;

  // The runs as a doubly linked list; the short ones also in a set ordered by
  // (length, start), whose first element is the next run to flip.
  struct Run {
    Index start;
    Index len;
    bool value;
    Index prev;
    Index next;
    bool alive;
  };
  std::vector<Run> runs;
  const Index n = static_cast<Index>(flags.size());
  for (Index i = 0; i < n;) {
    Index j = i;
    while (j < n && flags[static_cast<std::size_t>(j)] == flags[static_cast<std::size_t>(i)]) ++j;
    const Index id = static_cast<Index>(runs.size());
    runs.push_back({i, j - i, flags[static_cast<std::size_t>(i)], id - 1, -1, true});
    if (id > 0) runs[static_cast<std::size_t>(id - 1)].next = id;
    i = j;
  }
  using Key = std::tuple<Index, Index, Index>;  // (len, start, id)
  std::set<Key> short_runs;
  auto key = [&](Index id) {
    const Run& r = runs[static_cast<std::size_t>(id)];
    return Key{r.len, r.start, id};
  };
  for (Index id = 0; id < static_cast<Index>(runs.size()); ++id)
    if (runs[static_cast<std::size_t>(id)].len < min_run) short_runs.insert(key(id));

  while (!short_runs.empty()) {
    const Index id = std::get<2>(*short_runs.begin());
    Run& r = runs[static_cast<std::size_t>(id)];
    if (r.prev < 0 && r.next < 0) break;  // the only run: nothing to flip it to
    short_runs.erase(short_runs.begin());
    // Flipping r makes it equal to both neighbours (flags are binary): merge all three
    // into r's slot.
    for (Index nb : {r.prev, r.next}) {
      if (nb < 0) continue;
      Run& o = runs[static_cast<std::size_t>(nb)];
      short_runs.erase(key(nb));
      o.alive = false;
    }
    if (r.prev >= 0) {
      const Run& p = runs[static_cast<std::size_t>(r.prev)];
      r.start = p.start;
      r.len += p.len;
      r.prev = p.prev;
    }
    if (r.next >= 0) {
      const Run& q = runs[static_cast<std::size_t>(r.next)];
      r.len += q.len;
      r.next = q.next;
    }
    r.value = !r.value;
    if (r.prev >= 0) runs[static_cast<std::size_t>(r.prev)].next = id;
    if (r.next >= 0) runs[static_cast<std::size_t>(r.next)].prev = id;
    if (r.len < min_run) short_runs.insert(key(id));
  }

  std::vector<bool> out(flags.size());
  for (const Run& r : runs)
    if (r.alive)
      for (Index i = r.start; i < r.start + r.len; ++i) out[static_cast<std::size_t>(i)] = r.value;
  return out;
}

// ------------------------------------------------------------------------------------
// PhaseTable

void PhaseTable::add(const PhaseInterval& iv) {
  BFA_CHECK(iv.episode >= 0, "phase interval has episode=", iv.episode, " but must be >= 0");
  BFA_CHECK(iv.arm >= 0, "phase interval has arm=", iv.arm, " but must be >= 0");
  BFA_CHECK(iv.first >= 0, "phase interval has first frame ", iv.first, " but must be >= 0");
  BFA_CHECK(iv.first <= iv.last, "phase interval has first frame ", iv.first, " after last frame ",
            iv.last);
  BFA_CHECK(iv.last <= kMaxFrame, "phase interval has last frame ", iv.last,
            " beyond the largest supported frame number ", kMaxFrame);
  BFA_CHECK(static_cast<std::size_t>(iv.phase) < std::size(kPhaseNames),
            "phase interval has an unknown phase value ", static_cast<int>(iv.phase));
  if (const auto other = overlapping(iv))
    detail::fail<InvalidArgument>(detail::concat("phase interval of episode ", iv.episode, " arm ",
                                                 iv.arm, " frames ", iv.first, "..", iv.last,
                                                 " overlaps frames ", other->first, "..",
                                                 other->last, " (", phase_name(other->phase), ")"));
  by_key_[{iv.episode, iv.arm}][iv.first] = Span{iv.last, iv.phase};
  ++size_;
}

std::optional<PhaseInterval> PhaseTable::overlapping(const PhaseInterval& iv) const {
  const auto k = by_key_.find({iv.episode, iv.arm});
  if (k == by_key_.end()) return std::nullopt;
  // Intervals of a key are disjoint, so only the last one starting at or before iv.last
  // can reach iv.first.
  auto it = k->second.upper_bound(iv.last);
  if (it == k->second.begin()) return std::nullopt;
  --it;
  if (it->second.last < iv.first) return std::nullopt;
  return PhaseInterval{iv.episode, iv.arm, it->second.phase, it->first, it->second.last};
}

Phase PhaseTable::phase(Index episode, Index arm, Index frame) const {
  const auto k = by_key_.find({episode, arm});
  if (k == by_key_.end()) return Phase::idle;
  auto it = k->second.upper_bound(frame);
  if (it == k->second.begin()) return Phase::idle;
  --it;
  return it->second.last >= frame ? it->second.phase : Phase::idle;
}

std::vector<Phase> PhaseTable::frames(Index episode, Index arm, Index num_frames) const {
  BFA_CHECK(num_frames >= 0, "num_frames=", num_frames, " but must be >= 0");
  std::vector<Phase> out(static_cast<std::size_t>(num_frames), Phase::idle);
  const auto k = by_key_.find({episode, arm});
  if (k == by_key_.end()) return out;
  for (const auto& [first, span] : k->second) {
    if (first >= num_frames) break;
    const Index end = std::min(span.last + 1, num_frames);
    std::fill(out.begin() + first, out.begin() + end, span.phase);
  }
  return out;
}

std::vector<PhaseInterval> PhaseTable::intervals() const {
  std::vector<PhaseInterval> out;
  out.reserve(size_);
  for (const auto& [k, spans] : by_key_)
    for (const auto& [first, span] : spans)
      out.push_back(PhaseInterval{k.first, k.second, span.phase, first, span.last});
  return out;
}

std::vector<Index> PhaseTable::episodes() const {
  std::vector<Index> out;
  for (const auto& entry : by_key_)
    if (out.empty() || out.back() != entry.first.first) out.push_back(entry.first.first);
  return out;
}

Index PhaseTable::end_frame(Index episode) const {
  Index end = 0;
  for (auto it = by_key_.lower_bound({episode, 0});
       it != by_key_.end() && it->first.first == episode; ++it)
    if (!it->second.empty()) end = std::max(end, std::prev(it->second.end())->second.last + 1);
  return end;
}

PhaseTable read_phase_intervals(std::istream& in, const std::string& source) {
  PhaseTable table;
  LineReader reader(in, source);
  // Where each interval came from, so an overlap can name both lines.
  std::map<std::tuple<Index, Index, Index>, Index> line_of;
  std::vector<std::string_view> f;
  while (reader.next(f)) {
    if (f.size() != 5)
      reader.fail("expected 5 fields (episode arm phase first_frame last_frame) but found ",
                  f.size());
    PhaseInterval iv;
    iv.episode = reader.index(f[0], "episode");
    iv.arm = reader.index(f[1], "arm");
    const std::optional<Phase> phase = phase_from_name(f[2]);
    if (!phase)
      reader.fail("unknown phase '", f[2],
                  "' (expected idle, approaching, starting-operation, moving-with-object or "
                  "retracting; '_' may replace '-')");
    iv.phase = *phase;
    iv.first = reader.frame(f[3], "first_frame");
    iv.last = reader.frame(f[4], "last_frame");
    if (iv.first > iv.last) reader.fail("first_frame ", iv.first, " is after last_frame ", iv.last);
    if (const auto other = table.overlapping(iv))
      reader.fail("episode ", iv.episode, " arm ", iv.arm, " frames ", iv.first, "..", iv.last,
                  " overlap frames ", other->first, "..", other->last, " on line ",
                  line_of[{iv.episode, iv.arm, other->first}]);
    table.add(iv);
    line_of[{iv.episode, iv.arm, iv.first}] = reader.line_no();
  }
  return table;
}

PhaseTable parse_phase_intervals(const std::string& text, const std::string& source) {
  std::istringstream in(text);
  return read_phase_intervals(in, source);
}

PhaseTable load_phase_intervals(const std::string& path) {
  std::istringstream in = open_for_reading(path, "phase file");
  return read_phase_intervals(in, path);
}

void write_phase_intervals(std::ostream& out, const PhaseTable& table) {
  out << "# episode arm phase first_frame last_frame\n";
  for (const PhaseInterval& iv : table.intervals())
    out << iv.episode << ' ' << iv.arm << ' ' << phase_name(iv.phase) << ' ' << iv.first << ' '
        << iv.last << '\n';
}

std::string format_phase_intervals(const PhaseTable& table) {
  std::ostringstream out;
  write_phase_intervals(out, table);
  return out.str();
}

void save_phase_intervals(const std::string& path, const PhaseTable& table) {
  io::write_file_atomically(path, format_phase_intervals(table));
}

// ------------------------------------------------------------------------------------
// Box files

BoxTable read_boxes(std::istream& in, const std::string& source) {
  BoxTable table;
  table.source = source;
  LineReader reader(in, source);
  std::vector<std::string_view> f;
  while (reader.next(f)) {
    if (f.size() != 8)
      reader.fail("expected 8 fields (episode frame view kind x0 y0 x1 y1) but found ", f.size());
    LabeledBox b;
    b.line = reader.line_no();
    b.episode = reader.index(f[0], "episode");
    b.frame = reader.frame(f[1], "frame");
    b.view = reader.index(f[2], "view");
    const std::string_view kind = f[3];
    constexpr std::string_view kGripper = "gripper";
    if (kind == "target") {
      b.kind = BoxKind::target;
    } else if (kind == "object") {
      b.kind = BoxKind::object;
    } else if (kind.substr(0, kGripper.size()) == kGripper) {
      if (kind.size() <= kGripper.size() + 1 || kind[kGripper.size()] != ':')
        reader.fail("kind '", kind, "' needs an arm: gripper:<arm>");
      b.kind = BoxKind::gripper;
      b.arm = reader.index(kind.substr(kGripper.size() + 1), "gripper arm");
    } else {
      reader.fail("unknown kind '", kind, "' (expected target, object or gripper:<arm>)");
    }
    b.box.x0 = reader.number(f[4], "x0");
    b.box.y0 = reader.number(f[5], "y0");
    b.box.x1 = reader.number(f[6], "x1");
    b.box.y1 = reader.number(f[7], "y1");
    if (b.box.x1 < b.box.x0)
      reader.fail("x1=", f[6], " is less than x0=", f[4], " (the fields are x0 y0 x1 y1)");
    if (b.box.y1 < b.box.y0)
      reader.fail("y1=", f[7], " is less than y0=", f[5], " (the fields are x0 y0 x1 y1)");
    table.boxes.push_back(b);
  }
  return table;
}

BoxTable parse_boxes(const std::string& text, const std::string& source) {
  std::istringstream in(text);
  return read_boxes(in, source);
}

BoxTable load_boxes(const std::string& path) {
  std::istringstream in = open_for_reading(path, "box file");
  return read_boxes(in, path);
}

// ------------------------------------------------------------------------------------
// Whole episodes

ViewLayout AnnotationConfig::layout() const {
  std::vector<Grid> grids;
  grids.reserve(views.size());
  for (const ViewGeometry& g : views) grids.push_back(g.grid);
  return ViewLayout(std::move(grids));
}

void AnnotationConfig::validate() const {
  BFA_CHECK(!views.empty(), "annotation config has no views (V=0)");
  for (std::size_t v = 0; v < views.size(); ++v)
    make_raster(views[v].grid, views[v].patch, views[v].resize, detail::concat("view ", v, ": "));
  roles.validate();
  BFA_CHECK(roles.num_views == static_cast<Index>(views.size()),
            "camera roles have num_views=", roles.num_views, " but the config has V=", views.size(),
            " views");
  BFA_CHECK(min_interaction_run >= 1, "min_interaction_run=", min_interaction_run,
            " but must be >= 1 (1 = no smoothing)");
}

std::vector<EpisodeLabels> annotate(const BoxTable& table, const AnnotationConfig& config,
                                    const PhaseTable* phases) {
  config.validate();
  const ViewLayout layout = config.layout();
  const Index V = layout.num_views();
  const Index N = layout.num_tokens();
  const Index A = config.roles.num_arms();
  const Index head = config.roles.head;
  std::vector<Raster> rasters;
  for (const ViewGeometry& g : config.views)
    rasters.push_back(make_raster(g.grid, g.patch, g.resize, ""));

  const std::string& source = table.source.empty() ? std::string("<boxes>") : table.source;
  std::map<Index, std::vector<std::size_t>> by_episode;
  for (std::size_t i = 0; i < table.boxes.size(); ++i) {
    const LabeledBox& b = table.boxes[i];
    const std::string where =
        b.line > 0 ? detail::concat(source, ":", b.line, ":") : detail::concat("box ", i, ":");
    BFA_CHECK(b.episode >= 0, where, " episode ", b.episode, " is negative");
    BFA_CHECK(b.frame >= 0 && b.frame <= kMaxFrame, where, " frame ", b.frame, " is outside [0, ",
              kMaxFrame, "]");
    BFA_CHECK(b.view >= 0 && b.view < V, where, " view ", b.view, " is outside the V=", V,
              " configured views");
    if (b.kind == BoxKind::gripper)
      BFA_CHECK(b.arm >= 0 && b.arm < A, where, " gripper:", b.arm, " names an arm outside the ", A,
                " arms of the camera roles");
    check_box(b.box, detail::concat(where, " box"));
    by_episode[b.episode].push_back(i);
  }
  if (phases != nullptr) {
    for (const PhaseInterval& iv : phases->intervals())
      BFA_CHECK(iv.arm < A, "phase table: episode ", iv.episode, " has arm ", iv.arm,
                " but the camera roles have ", A, " arms");
    for (Index e : phases->episodes()) by_episode[e];
  }

  const auto labels_patches = [&](BoxKind kind) {
    switch (kind) {
      case BoxKind::target:
        return config.label_targets;
      case BoxKind::object:
        return config.label_objects;
      case BoxKind::gripper:
        return config.label_grippers;
    }
    return false;
  };

  std::vector<EpisodeLabels> result;
  result.reserve(by_episode.size());
  for (const auto& [episode, members] : by_episode) {
    Index F = 0;
    for (std::size_t i : members) F = std::max(F, table.boxes[i].frame + 1);
    if (phases != nullptr) F = std::max(F, phases->end_frame(episode));

    EpisodeLabels labels;
    labels.episode = episode;
    labels.patch = RowMatrixX<float>::Zero(F, N);
    labels.view = RowMatrixX<float>::Zero(F, V);
    for (std::size_t i : members) {
      const LabeledBox& b = table.boxes[i];
      if (!labels_patches(b.kind)) continue;
      mark_box(rasters[static_cast<std::size_t>(b.view)], b.box,
               labels.patch.row(b.frame).data() + layout.offset(b.view));
    }

    // interacting[a][f]
    std::vector<std::vector<bool>> interacting(static_cast<std::size_t>(A),
                                               std::vector<bool>(static_cast<std::size_t>(F)));
    if (phases != nullptr) {
      for (Index a = 0; a < A; ++a) {
        const std::vector<Phase> arm = phases->frames(episode, a, F);
        for (Index f = 0; f < F; ++f)
          interacting[static_cast<std::size_t>(a)][static_cast<std::size_t>(f)] =
              interacts(arm[static_cast<std::size_t>(f)]);
      }
    } else {
      std::vector<std::vector<Box>> objects(static_cast<std::size_t>(F));
      std::map<std::pair<Index, Index>, std::vector<Box>> grippers;  // (arm, frame)
      for (std::size_t i : members) {
        const LabeledBox& b = table.boxes[i];
        if (b.view != head) continue;
        if (b.kind == BoxKind::object) objects[static_cast<std::size_t>(b.frame)].push_back(b.box);
        if (b.kind == BoxKind::gripper) grippers[{b.arm, b.frame}].push_back(b.box);
      }
      for (const auto& [key, boxes] : grippers)
        interacting[static_cast<std::size_t>(key.first)][static_cast<std::size_t>(key.second)] =
            boxes_interact(boxes, objects[static_cast<std::size_t>(key.second)]);
      for (auto& arm : interacting) arm = smooth_flags(arm, config.min_interaction_run);
    }

    std::vector<bool> frame_flags(static_cast<std::size_t>(A));
    for (Index f = 0; f < F; ++f) {
      for (Index a = 0; a < A; ++a)
        frame_flags[static_cast<std::size_t>(a)] =
            interacting[static_cast<std::size_t>(a)][static_cast<std::size_t>(f)];
      fill_view_labels(config.roles, frame_flags, labels.view.row(f).data());
    }
    result.push_back(std::move(labels));
  }
  return result;
}

}  // namespace bfa
