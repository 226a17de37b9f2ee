#include "bfa/annotate.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>
#include <string>
#include <vector>

namespace bfa {
namespace {

using std::int64_t;

// ------------------------------------------------------------------------------------
// Helpers

/// Indices of the 1 labels, ascending; every label must be exactly 0 or 1.
std::vector<Index> ones(const VectorX<float>& labels) {
  std::vector<Index> out;
  for (Index i = 0; i < labels.size(); ++i) {
    EXPECT_TRUE(labels[i] == 0.0f || labels[i] == 1.0f) << "label " << i << " = " << labels[i];
    if (labels[i] == 1.0f) out.push_back(i);
  }
  return out;
}

/// Indices of the patches (r, c) with r in [r0, r1) and c in [c0, c1), grid width W.
std::vector<Index> rect(Index W, Index r0, Index r1, Index c0, Index c1) {
  std::vector<Index> out;
  for (Index r = r0; r < r1; ++r)
    for (Index c = c0; c < c1; ++c) out.push_back(r * W + c);
  return out;
}

template <class E, class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const E& e) {
    return e.what();
  }
  return "<no exception>";
}

std::string phase_error(const std::string& text) {
  return error_of<FormatError>([&] { parse_phase_intervals(text, "phases.txt"); });
}

std::string box_error(const std::string& text) {
  return error_of<FormatError>([&] { parse_boxes(text, "boxes.txt"); });
}

bool starts_with(const std::string& s, const std::string& prefix) {
  return s.compare(0, prefix.size(), prefix) == 0;
}

std::filesystem::path temp_dir() {
  const char* env = std::getenv("BFA_TEST_TMP");
  std::filesystem::path dir =
      env != nullptr ? std::filesystem::path(env) : std::filesystem::temp_directory_path();
  dir /= "bfa_annotate_test";
  std::filesystem::create_directories(dir);
  return dir;
}

// ------------------------------------------------------------------------------------
// Independent oracles, in integer arithmetic.
//
// A box coordinate is X/D for an integer X and D in {1, 4, 2^20}, so doubles hold it
// exactly. One axis of the map is u -> pad + u*num/den; patch k's extent, mapped back to
// camera coordinates and scaled by D*num, is [(k*cell - pad)*den*D, ((k+1)*cell - pad)*den*D)
// and the box's is [X0*num, X1*num): intersect the two per patch, with no rounding at all.

struct OracleAxis {
  int64_t pad = 0;
  int64_t num = 1;
  int64_t den = 1;
  bool clip = false;  // clip to the camera image [0, den) first
};

OracleAxis axis_of(const ImageResize& r, bool x) {
  if (r.mode() == ResizeMode::none) return OracleAxis{};
  return x ? OracleAxis{r.pad_left(), r.resized_width(), r.src_width(), true}
           : OracleAxis{r.pad_top(), r.resized_height(), r.src_height(), true};
}

std::vector<bool> oracle_axis(int64_t X0, int64_t X1, int64_t D, Index cells, Index cell,
                              const OracleAxis& a) {
  if (a.clip) {
    X0 = std::max<int64_t>(X0, 0);
    X1 = std::min<int64_t>(X1, a.den * D);
  }
  std::vector<bool> hit(static_cast<std::size_t>(cells), false);
  if (X0 >= X1) return hit;
  for (Index k = 0; k < cells; ++k) {
    const int64_t lo = (k * cell - a.pad) * a.den * D;
    const int64_t hi = ((k + 1) * cell - a.pad) * a.den * D;
    hit[static_cast<std::size_t>(k)] = std::max(lo, X0 * a.num) < std::min(hi, X1 * a.num);
  }
  return hit;
}

struct LatticeBox {
  int64_t X0, Y0, X1, Y1;
};

void oracle_mark(const LatticeBox& b, int64_t D, const Grid& g, const PatchSize& p,
                 const ImageResize& r, std::vector<float>& out) {
  const std::vector<bool> cols = oracle_axis(b.X0, b.X1, D, g.cols, p.width, axis_of(r, true));
  const std::vector<bool> rows = oracle_axis(b.Y0, b.Y1, D, g.rows, p.height, axis_of(r, false));
  for (Index i = 0; i < g.rows; ++i)
    for (Index j = 0; j < g.cols; ++j)
      if (rows[static_cast<std::size_t>(i)] && cols[static_cast<std::size_t>(j)])
        out[static_cast<std::size_t>(i * g.cols + j)] = 1.0f;
}

/// Per-sub-pixel rasterisation for boxes in encoder pixels on the 1/4 lattice: every
/// quarter-pixel cell fully inside the box marks the patch that holds it.
std::vector<float> raster_oracle(const std::vector<LatticeBox>& boxes, const Grid& g,
                                 const PatchSize& p) {
  std::vector<float> out(static_cast<std::size_t>(g.size()), 0.0f);
  const int64_t sw = g.cols * p.width * 4, sh = g.rows * p.height * 4;
  for (const LatticeBox& b : boxes)
    for (int64_t sy = 0; sy < sh; ++sy)
      for (int64_t sx = 0; sx < sw; ++sx)
        if (b.X0 <= sx && sx + 1 <= b.X1 && b.Y0 <= sy && sy + 1 <= b.Y1)
          out[static_cast<std::size_t>((sy / 4 / p.height) * g.cols + sx / 4 / p.width)] = 1.0f;
  return out;
}

std::vector<float> to_std(const VectorX<float>& v) {
  return std::vector<float>(v.data(), v.data() + v.size());
}

// ------------------------------------------------------------------------------------
// Boxes

TEST(Box, OverlapNeedsPositiveArea) {
  const Box a{0, 0, 10, 10};
  EXPECT_TRUE(overlaps(a, Box{5, 5, 15, 15}));
  EXPECT_TRUE(overlaps(a, Box{9.5, -3, 20, 0.5}));
  EXPECT_FALSE(overlaps(a, Box{10, 0, 20, 10}));   // shares an edge
  EXPECT_FALSE(overlaps(a, Box{10, 10, 20, 20}));  // shares a corner
  EXPECT_FALSE(overlaps(a, Box{3, 3, 3, 8}));      // empty
  EXPECT_FALSE(overlaps(a, Box{8, 2, 2, 8}));      // reversed
  EXPECT_TRUE(Box({4, 4, 4, 9}).empty());
  EXPECT_FALSE(Box({4, 4, 4.5, 9}).empty());
}

// ------------------------------------------------------------------------------------
// Resize

TEST(ImageResize, WithPad640x480Into224MatchesHandComputation) {
  const ImageResize r = ImageResize::with_pad(640, 480, 224, 224);
  // ratio = max(640/224, 480/224) = 20/7; 640/ratio = 224, 480/ratio = 168.
  EXPECT_EQ(r.mode(), ResizeMode::with_pad);
  EXPECT_EQ(r.resized_width(), 224);
  EXPECT_EQ(r.resized_height(), 168);
  EXPECT_EQ(r.pad_left(), 0);
  EXPECT_EQ(r.pad_top(), 28);  // (224 - 168) / 2
  // scale 224/640 = 0.35 on both axes
  const Box m = r.map(Box{100, 0, 200, 480});
  EXPECT_DOUBLE_EQ(m.x0, 35.0);
  EXPECT_DOUBLE_EQ(m.x1, 70.0);
  EXPECT_DOUBLE_EQ(m.y0, 28.0);
  EXPECT_DOUBLE_EQ(m.y1, 196.0);
}

TEST(ImageResize, WithPadTruncatesLikeOpenpi) {
  // 246/(246/224) evaluates to 223.99999999999997 in double, which int() truncates.
  const ImageResize r = ImageResize::with_pad(246, 240, 224, 224);
  EXPECT_EQ(r.resized_width(), 223);
  EXPECT_EQ(r.resized_height(), 218);  // int(218.536...)
  EXPECT_EQ(r.pad_left(), 0);          // (224 - 223) // 2
  EXPECT_EQ(r.pad_top(), 3);           // (224 - 218) // 2
  // An odd amount of padding leaves the extra row at the bottom.
  const ImageResize odd = ImageResize::with_pad(640, 480, 224, 225);
  EXPECT_EQ(odd.resized_height(), 168);
  EXPECT_EQ(odd.pad_top(), 28);  // 57 // 2
  // Portrait into landscape: pad left and right.
  const ImageResize portrait = ImageResize::with_pad(480, 640, 224, 224);
  EXPECT_EQ(portrait.resized_width(), 168);
  EXPECT_EQ(portrait.resized_height(), 224);
  EXPECT_EQ(portrait.pad_left(), 28);
  EXPECT_EQ(portrait.pad_top(), 0);
  // Same size: the identity.
  const ImageResize same = ImageResize::with_pad(224, 224, 224, 224);
  EXPECT_EQ(same.resized_width(), 224);
  EXPECT_EQ(same.pad_left(), 0);
}

TEST(ImageResize, PlainScalesEachAxis) {
  const ImageResize r = ImageResize::plain(640, 480, 224, 224);
  EXPECT_EQ(r.resized_width(), 224);
  EXPECT_EQ(r.resized_height(), 224);
  EXPECT_EQ(r.pad_left(), 0);
  EXPECT_EQ(r.pad_top(), 0);
  const Box m = r.map(Box{0, 240, 320, 480});
  EXPECT_DOUBLE_EQ(m.x1, 112.0);
  EXPECT_DOUBLE_EQ(m.y0, 112.0);
  EXPECT_DOUBLE_EQ(m.y1, 224.0);
  EXPECT_EQ(ImageResize().map(Box{1, 2, 3, 4}), (Box{1, 2, 3, 4}));
}

TEST(ImageResize, RefusesBadSizes) {
  EXPECT_NE(error_of<InvalidArgument>([] {
              ImageResize::plain(0, 480, 224, 224);
            }).find("source width is 0"),
            std::string::npos);
  EXPECT_NE(error_of<InvalidArgument>([] {
              ImageResize::with_pad(640, 480, 224, -3);
            }).find("target height is -3"),
            std::string::npos);
  // 1 x 1000 into 224 x 224: int(1/ratio) = 0 columns.
  EXPECT_NE(error_of<InvalidArgument>([] {
              ImageResize::with_pad(1, 1000, 224, 224);
            }).find("leaves a 0x224 image"),
            std::string::npos);
}

// ------------------------------------------------------------------------------------
// Patch labels from boxes

const Grid k4x4{4, 4};
const PatchSize k14{14, 14};

TEST(PatchLabelsFromBoxes, BoxCoveringExactlyOnePatch) {
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{14, 28, 28, 42}}, k4x4, k14)),
            (std::vector<Index>{9}));  // (2, 1)
  // Half a pixel more to the right reaches (2, 2).
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{14, 28, 28.5, 42}}, k4x4, k14)),
            (std::vector<Index>{9, 10}));
  // A sliver inside one patch still labels it.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{13.999, 0, 14, 0.001}}, k4x4, k14)),
            (std::vector<Index>{0}));
}

TEST(PatchLabelsFromBoxes, TouchingABoundaryIsNotOverlap) {
  // Ends exactly where patch 1 begins: patch 1 is not labelled.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{10, 0, 14, 5}}, k4x4, k14)), (std::vector<Index>{0}));
  // Starts exactly where patch 1 ends.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{28, 13, 30, 14}}, k4x4, k14)),
            (std::vector<Index>{2}));
  // Degenerate boxes label nothing, even inside a patch.
  EXPECT_TRUE(
      ones(patch_labels_from_boxes({Box{5, 5, 5, 10}, Box{3, 7, 9, 7}}, k4x4, k14)).empty());
}

TEST(PatchLabelsFromBoxes, BoxesBeyondTheImageAreClipped) {
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{-100, 50, 5, 1000}}, k4x4, k14)),
            (std::vector<Index>{12}));  // row 3, column 0
  EXPECT_TRUE(ones(patch_labels_from_boxes({Box{56, 0, 80, 10}, Box{-10, -10, -1, 60}}, k4x4, k14))
                  .empty());
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{-1e300, -1e300, 1e300, 1e300}}, k4x4, k14)),
            rect(4, 0, 4, 0, 4));
  // 384 px SigLIP input with 14 px patches: 27 x 27 patches cover 378 px, the rest is seen
  // by no patch.
  EXPECT_TRUE(ones(patch_labels_from_boxes({Box{378, 0, 384, 384}}, Grid{27, 27}, k14)).empty());
}

TEST(PatchLabelsFromBoxes, UnionOfSeveralBoxes) {
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{0, 0, 1, 1}, Box{50, 50, 51, 51}}, k4x4, k14)),
            (std::vector<Index>{0, 15}));
}

TEST(PatchLabelsFromBoxes, WithPad640x480Into224ByHand) {
  const ImageResize r = ImageResize::with_pad(640, 480, 224, 224);
  const Grid g{16, 16};
  // x: [35, 70) -> columns 2, 3, 4 (column 5 starts at 70); y: [28, 196) -> rows 2 ... 13.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{100, 0, 200, 480}}, g, k14, r)),
            rect(16, 2, 14, 2, 5));
  // The whole camera image fills rows 2 ... 13; the padding rows 0, 1, 14, 15 stay 0.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{0, 0, 640, 480}}, g, k14, r)),
            rect(16, 2, 14, 0, 16));
  // A box beyond the camera image is clipped to it first, so it never reaches the padding.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{-50, -50, 700, 530}}, g, k14, r)),
            rect(16, 2, 14, 0, 16));
  // [0, 40) maps to [0, 14) in x and [28, 42) in y: exactly patch (2, 0).
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{0, 0, 40, 40}}, g, k14, r)),
            (std::vector<Index>{32}));
}

TEST(PatchLabelsFromBoxes, ComparisonsAreExactBelowOneUlp) {
  // 246 x 240 into 224 x 224: x' = x * 223/246. For these two doubles x' lies within
  // 2e-15 of a patch edge while x * 223 / 246 in double rounds onto the edge itself:
  //   46.33183856502242 * 223/246  = 42 + 1.3e-15  (reaches into column 3)
  //   15.443946188340806 * 223/246 = 14 - 6.5e-16  (starts inside column 0)
  // Rounding first would lose both slivers. y: [100, 101) -> [93.8, 94.7): row 6.
  const ImageResize r = ImageResize::with_pad(246, 240, 224, 224);
  const Grid g{16, 16};
  EXPECT_EQ(r.map(Box{0, 0, 46.33183856502242, 1}).x1, 42.0);  // the rounded map
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{0, 100, 46.33183856502242, 101}}, g, k14, r)),
            rect(16, 6, 7, 0, 4));
  EXPECT_EQ(r.map(Box{15.443946188340806, 0, 20, 1}).x0, 14.0);
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{15.443946188340806, 100, 20, 101}}, g, k14, r)),
            rect(16, 6, 7, 0, 2));
}

TEST(PatchLabelsFromBoxes, PlainResizeByHand) {
  const ImageResize r = ImageResize::plain(640, 480, 224, 224);
  // x: [0, 112) -> columns 0 ... 7; y: [112, 224) -> rows 8 ... 15.
  EXPECT_EQ(ones(patch_labels_from_boxes({Box{0, 240, 320, 480}}, Grid{16, 16}, k14, r)),
            rect(16, 8, 16, 0, 8));
}

TEST(PatchLabelsFromBoxes, WritesIntoCallerMemory) {
  float buffer[16];
  std::fill(std::begin(buffer), std::end(buffer), 7.0f);
  Eigen::Map<VectorX<float>> out(buffer, 16);
  patch_labels_from_boxes({Box{14, 28, 28, 42}}, k4x4, k14, ImageResize(), out);
  for (int i = 0; i < 16; ++i) EXPECT_EQ(buffer[i], i == 9 ? 1.0f : 0.0f) << i;
}

TEST(PatchLabelsFromBoxes, RefusesBadInput) {
  const std::string reversed = error_of<InvalidArgument>([] {
    patch_labels_from_boxes({Box{0, 0, 1, 1}, Box{5, 0, 2, 4}}, k4x4, k14);
  });
  EXPECT_NE(reversed.find("box 1"), std::string::npos) << reversed;
  EXPECT_NE(reversed.find("x1=2 < x0=5"), std::string::npos) << reversed;
  const std::string flipped_y = error_of<InvalidArgument>([] {
    patch_labels_from_boxes({Box{0, 9, 1, 1}}, k4x4, k14);
  });
  EXPECT_NE(flipped_y.find("y1=1 < y0=9"), std::string::npos) << flipped_y;
  const std::string nan = error_of<InvalidArgument>([] {
    patch_labels_from_boxes({Box{0, 0, std::numeric_limits<double>::quiet_NaN(), 1}}, k4x4, k14);
  });
  EXPECT_NE(nan.find("non-finite"), std::string::npos) << nan;
  const std::string size = error_of<InvalidArgument>([] {
    VectorX<float> out(15);
    patch_labels_from_boxes({}, k4x4, k14, ImageResize(), out);
  });
  EXPECT_NE(size.find("size 15 but needs 16"), std::string::npos) << size;
  const std::string grid = error_of<InvalidArgument>([] {
    patch_labels_from_boxes({}, Grid{16, 15}, k14, ImageResize::with_pad(640, 480, 224, 224));
  });
  EXPECT_NE(grid.find("224 px wide, which patchifies into 16 columns of 14 px, but the grid "
                      "has 15 columns"),
            std::string::npos)
      << grid;
  const std::string patch = error_of<InvalidArgument>([] {
    patch_labels_from_boxes({}, k4x4, PatchSize{0, 14});
  });
  EXPECT_NE(patch.find("patch size is 0x14"), std::string::npos) << patch;
  EXPECT_NE(error_of<InvalidArgument>([] {
              patch_labels_from_boxes({}, Grid{0, 4}, k14);
            }).find("grid has 0x4"),
            std::string::npos);
}

/// Random grids, patch sizes, resizes (all three modes) and boxes on three lattices,
/// against the integer oracle; mode none also against sub-pixel rasterisation.
TEST(PatchLabelsFromBoxes, MatchesIntegerOracleOnRandomInput) {
  std::mt19937_64 rng(20260220);
  auto uniform = [&](int64_t lo, int64_t hi) {  // [lo, hi]
    return lo + static_cast<int64_t>(rng() % static_cast<std::uint64_t>(hi - lo + 1));
  };
  const int64_t lattices[] = {1, 4, int64_t{1} << 20};
  int checked = 0, ones_seen = 0, rasterised = 0;
  for (int trial = 0; trial < 600; ++trial) {
    const Grid g{uniform(1, 12), uniform(1, 12)};
    const PatchSize p{uniform(1, 16), uniform(1, 16)};
    const int64_t mode = uniform(0, 2);
    const int64_t dst_w = g.cols * p.width + uniform(0, p.width - 1);
    const int64_t dst_h = g.rows * p.height + uniform(0, p.height - 1);
    ImageResize r;
    if (mode > 0) {
      const int64_t w0 = uniform(8, 900), h0 = uniform(8, 900);
      try {
        r = mode == 1 ? ImageResize::plain(w0, h0, dst_w, dst_h)
                      : ImageResize::with_pad(w0, h0, dst_w, dst_h);
      } catch (const InvalidArgument&) {
        continue;  // content rounds to 0 pixels
      }
    }
    const int64_t D = lattices[uniform(0, 2)];
    const int64_t extent_x = mode > 0 ? r.src_width() : dst_w;
    const int64_t extent_y = mode > 0 ? r.src_height() : dst_h;
    std::vector<LatticeBox> lattice;
    std::vector<Box> boxes;
    const int64_t count = uniform(0, 4);
    for (int64_t k = 0; k < count; ++k) {
      auto coord = [&](int64_t extent) { return uniform(-extent * D / 5, extent * D * 6 / 5); };
      int64_t X0 = coord(extent_x), X1 = coord(extent_x), Y0 = coord(extent_y),
              Y1 = coord(extent_y);
      if (uniform(0, 9) == 0) X1 = X0;  // some degenerate boxes
      if (X1 < X0) std::swap(X0, X1);
      if (Y1 < Y0) std::swap(Y0, Y1);
      lattice.push_back({X0, Y0, X1, Y1});
      const double d = static_cast<double>(D);
      boxes.push_back(Box{static_cast<double>(X0) / d, static_cast<double>(Y0) / d,
                          static_cast<double>(X1) / d, static_cast<double>(Y1) / d});
    }
    std::vector<float> expected(static_cast<std::size_t>(g.size()), 0.0f);
    for (const LatticeBox& b : lattice) oracle_mark(b, D, g, p, r, expected);
    const std::vector<float> got = to_std(patch_labels_from_boxes(boxes, g, p, r));
    ASSERT_EQ(got, expected) << "trial " << trial << " grid " << g.rows << "x" << g.cols
                             << " patch " << p.width << "x" << p.height << " mode " << mode
                             << " lattice " << D;
    if (mode == 0 && D == 4 && g.size() <= 64) {
      ASSERT_EQ(got, raster_oracle(lattice, g, p)) << "trial " << trial;
      ++rasterised;
    }
    ++checked;
    ones_seen += static_cast<int>(std::count(got.begin(), got.end(), 1.0f));
  }
  EXPECT_GT(checked, 500);
  EXPECT_GT(rasterised, 10);
  EXPECT_GT(ones_seen, 1000);  // the oracle comparison is not between two empty labellings
}

// ------------------------------------------------------------------------------------
// Patch labels from masks

TEST(PatchLabelsFromMask, AnySetPixelLabelsItsPatch) {
  // 28 x 28 mask in a 32-byte stride whose padding bytes are set: they must not be read.
  std::vector<std::uint8_t> buffer(28 * 32, 0);
  for (int y = 0; y < 28; ++y)
    for (int x = 28; x < 32; ++x) buffer[static_cast<std::size_t>(y * 32 + x)] = 255;
  buffer[13 * 32 + 14] = 1;  // pixel (13, 14): patch (0, 1)
  const MaskView mask(buffer.data(), 28, 28, 32);
  EXPECT_EQ(ones(patch_labels_from_mask(mask, Grid{2, 2}, k14)), (std::vector<Index>{1}));
  buffer[14 * 32 + 13] = 9;  // pixel (14, 13): patch (1, 0)
  EXPECT_EQ(ones(patch_labels_from_mask(mask, Grid{2, 2}, k14)), (std::vector<Index>{1, 2}));
}

TEST(PatchLabelsFromMask, PixelsBeyondTheGridAreIgnored) {
  // 30 x 29 px patchify into 2 x 2 patches of 14 px; row 29 and column 28 are unseen.
  std::vector<std::uint8_t> buffer(30 * 29, 0);
  buffer[29 * 29 + 28] = 1;
  buffer[28 * 29 + 0] = 1;
  EXPECT_TRUE(
      ones(patch_labels_from_mask(MaskView(buffer.data(), 30, 29), Grid{2, 2}, k14)).empty());
}

TEST(PatchLabelsFromMask, RefusesMismatchedSizes) {
  std::vector<std::uint8_t> buffer(27 * 28, 0);
  const std::string high = error_of<InvalidArgument>([&] {
    patch_labels_from_mask(MaskView(buffer.data(), 27, 28), Grid{2, 2}, k14);
  });
  EXPECT_NE(high.find("mask is 27 px high, which patchifies into 1 rows of 14 px, but the grid "
                      "has 2 rows"),
            std::string::npos)
      << high;
  const std::string camera = error_of<InvalidArgument>([&] {
    patch_labels_from_mask(MaskView(buffer.data(), 27, 28), Grid{16, 16}, k14,
                           ImageResize::with_pad(640, 480, 224, 224));
  });
  EXPECT_NE(camera.find("mask is 28x27 px but the resize maps camera images of 640x480 px"),
            std::string::npos)
      << camera;
  EXPECT_NE(error_of<InvalidArgument>([&] {
              MaskView(buffer.data(), 2, 8, 7);
            }).find("row_stride=7 but width=8"),
            std::string::npos);
  EXPECT_NE(error_of<InvalidArgument>([] { MaskView(nullptr, 2, 2); }).find("null pointer"),
            std::string::npos);
}

TEST(PatchLabelsFromMask, CameraMaskThroughResizeWithPadByHand) {
  const ImageResize r = ImageResize::with_pad(640, 480, 224, 224);
  std::vector<std::uint8_t> buffer(640 * 480, 0);
  const MaskView mask(buffer.data(), 480, 640);
  buffer[0] = 1;  // pixel (0, 0) -> [0, 0.35) x [28, 28.35): patch (2, 0)
  EXPECT_EQ(ones(patch_labels_from_mask(mask, Grid{16, 16}, k14, r)), (std::vector<Index>{32}));
  buffer[0] = 0;
  buffer[479 * 640 + 639] = 1;  // [223.65, 224) x [195.65, 196): patch (13, 15)
  EXPECT_EQ(ones(patch_labels_from_mask(mask, Grid{16, 16}, k14, r)),
            (std::vector<Index>{13 * 16 + 15}));
  // Camera column 40 maps to [14, 14.35): column 1, not column 0.
  buffer[479 * 640 + 639] = 0;
  buffer[200 * 640 + 40] = 1;
  EXPECT_EQ(ones(patch_labels_from_mask(mask, Grid{16, 16}, k14, r)),
            (std::vector<Index>{(98 / 14) * 16 + 1}));  // y: 28 + 70 = 98 -> row 7
}

TEST(PatchLabelsFromMask, MatchesPixelOraclesOnRandomMasks) {
  std::mt19937_64 rng(7);
  auto uniform = [&](int64_t lo, int64_t hi) {
    return lo + static_cast<int64_t>(rng() % static_cast<std::uint64_t>(hi - lo + 1));
  };
  int set_patches = 0;
  for (int trial = 0; trial < 150; ++trial) {
    const Grid g{uniform(1, 8), uniform(1, 8)};
    const PatchSize p{uniform(1, 12), uniform(1, 12)};
    const int64_t mode = uniform(0, 2);
    const int64_t dst_w = g.cols * p.width + uniform(0, p.width - 1);
    const int64_t dst_h = g.rows * p.height + uniform(0, p.height - 1);
    ImageResize r;
    int64_t mw = dst_w, mh = dst_h;
    if (mode > 0) {
      mw = uniform(4, 120);
      mh = uniform(4, 120);
      try {
        r = mode == 1 ? ImageResize::plain(mw, mh, dst_w, dst_h)
                      : ImageResize::with_pad(mw, mh, dst_w, dst_h);
      } catch (const InvalidArgument&) {
        continue;
      }
    }
    const int64_t stride = mw + uniform(0, 3);
    const int64_t density = uniform(1, 200);  // per mille
    std::vector<std::uint8_t> buffer(static_cast<std::size_t>(mh * stride), 0);
    for (int64_t y = 0; y < mh; ++y)
      for (int64_t x = 0; x < stride; ++x)
        buffer[static_cast<std::size_t>(y * stride + x)] =
            x >= mw ? 1
                    : static_cast<std::uint8_t>(uniform(0, 999) < density ? uniform(1, 255) : 0);
    std::vector<float> expected(static_cast<std::size_t>(g.size()), 0.0f);
    for (int64_t y = 0; y < mh; ++y) {
      for (int64_t x = 0; x < mw; ++x) {
        if (buffer[static_cast<std::size_t>(y * stride + x)] == 0) continue;
        if (mode == 0) {
          // The patch that holds the pixel, if any.
          if (y < g.rows * p.height && x < g.cols * p.width)
            expected[static_cast<std::size_t>((y / p.height) * g.cols + x / p.width)] = 1.0f;
        } else {
          oracle_mark(LatticeBox{x, y, x + 1, y + 1}, 1, g, p, r, expected);
        }
      }
    }
    const MaskView mask(buffer.data(), mh, mw, stride);
    const std::vector<float> got = to_std(patch_labels_from_mask(mask, g, p, r));
    ASSERT_EQ(got, expected) << "trial " << trial << " mode " << mode;
    set_patches += static_cast<int>(std::count(got.begin(), got.end(), 1.0f));
  }
  EXPECT_GT(set_patches, 500);
}

TEST(PatchLabelsFromMask, IdentityResizeAgreesWithEncoderPixelMask) {
  std::mt19937_64 rng(11);
  std::vector<std::uint8_t> buffer(28 * 42);
  for (int trial = 0; trial < 20; ++trial) {
    for (auto& b : buffer) b = (rng() % 50 == 0) ? 1 : 0;
    const MaskView mask(buffer.data(), 28, 42);
    EXPECT_EQ(
        to_std(patch_labels_from_mask(mask, Grid{2, 3}, k14)),
        to_std(patch_labels_from_mask(mask, Grid{2, 3}, k14, ImageResize::plain(42, 28, 42, 28))));
  }
}

// ------------------------------------------------------------------------------------
// Phases, roles and view labels

TEST(Phase, NamesAndInteraction) {
  EXPECT_FALSE(interacts(Phase::idle));
  EXPECT_FALSE(interacts(Phase::approaching));
  EXPECT_TRUE(interacts(Phase::starting_operation));
  EXPECT_TRUE(interacts(Phase::moving_with_object));
  EXPECT_FALSE(interacts(Phase::retracting));
  for (Phase p : {Phase::idle, Phase::approaching, Phase::starting_operation,
                  Phase::moving_with_object, Phase::retracting})
    EXPECT_EQ(phase_from_name(phase_name(p)), p);
  EXPECT_STREQ(phase_name(Phase::starting_operation), "starting-operation");
  EXPECT_EQ(phase_from_name("moving_with_object"), Phase::moving_with_object);
  EXPECT_EQ(phase_from_name("starting_operation"), Phase::starting_operation);
  EXPECT_EQ(phase_from_name("Approaching"), std::nullopt);
  EXPECT_EQ(phase_from_name("approach"), std::nullopt);
  EXPECT_EQ(phase_from_name(""), std::nullopt);
}

std::vector<float> views(const VectorX<float>& v) {
  return to_std(v);
}

TEST(ViewLabels, PaperCameraLabelsFromPhases) {
  const CameraRoles roles = CameraRoles::paper_default();
  using P = Phase;
  EXPECT_EQ(views(view_labels_from_phases(roles, {P::idle, P::idle})),
            (std::vector<float>{1, 0, 0}));
  EXPECT_EQ(views(view_labels_from_phases(roles, {P::approaching, P::retracting})),
            (std::vector<float>{1, 0, 0}));
  EXPECT_EQ(views(view_labels_from_phases(roles, {P::starting_operation, P::retracting})),
            (std::vector<float>{1, 1, 0}));
  EXPECT_EQ(views(view_labels_from_phases(roles, {P::approaching, P::moving_with_object})),
            (std::vector<float>{1, 0, 1}));
  EXPECT_EQ(views(view_labels_from_phases(roles, {P::moving_with_object, P::starting_operation})),
            (std::vector<float>{1, 1, 1}));
}

TEST(ViewLabels, ConfiguredRoles) {
  // Head camera is view 2, arm 0's wrist is view 0, arm 1 has no wrist camera, arm 2's is
  // view 3; view 1 has no role and stays 0.
  const CameraRoles roles{4, 2, {0, CameraRoles::kNoView, 3}};
  EXPECT_EQ(views(view_labels_from_interaction(roles, {true, true, true})),
            (std::vector<float>{1, 0, 1, 1}));
  EXPECT_EQ(views(view_labels_from_interaction(roles, {false, true, false})),
            (std::vector<float>{0, 0, 1, 0}));
  // A single head camera and no arms.
  EXPECT_EQ(views(view_labels_from_interaction(CameraRoles{1, 0, {}}, {})),
            (std::vector<float>{1}));
  float buffer[4] = {5, 5, 5, 5};
  view_labels_from_interaction(roles, {true, false, false}, Eigen::Map<VectorX<float>>(buffer, 4));
  EXPECT_EQ(std::vector<float>(buffer, buffer + 4), (std::vector<float>{1, 0, 1, 0}));
}

TEST(ViewLabels, RefusesBadRoles) {
  auto err = [](const CameraRoles& r) { return error_of<InvalidArgument>([&] { r.validate(); }); };
  EXPECT_NE(err({3, 3, {1, 2}}).find("head camera is view 3 but there are V=3"), std::string::npos);
  EXPECT_NE(err({3, 0, {1, 0}}).find("arm 1 has wrist camera view 0, which is also the head"),
            std::string::npos);
  EXPECT_NE(err({3, 0, {2, 2}}).find("arms 0 and 1 both have wrist camera view 2"),
            std::string::npos);
  EXPECT_NE(err({3, 0, {1, 5}}).find("arm 1 has wrist camera view 5 but there are V=3"),
            std::string::npos);
  EXPECT_NE(err({0, 0, {}}).find("num_views=0"), std::string::npos);
  const std::string count = error_of<InvalidArgument>(
      [] { view_labels_from_phases(CameraRoles::paper_default(), {Phase::idle}); });
  EXPECT_NE(count.find("got 1 arm phases but the camera roles have 2 arms"), std::string::npos)
      << count;
}

TEST(Interaction, GripperAndObjectBoxesMustOverlap) {
  const std::vector<Box> objects{{100, 100, 200, 200}, {300, 300, 310, 310}};
  EXPECT_TRUE(boxes_interact({{190, 190, 250, 250}}, objects));
  EXPECT_TRUE(boxes_interact({{0, 0, 1, 1}, {305, 0, 306, 301}}, objects));
  EXPECT_FALSE(boxes_interact({{200, 100, 250, 200}}, objects));  // touching edge
  EXPECT_FALSE(boxes_interact({{0, 0, 50, 50}}, objects));
  EXPECT_FALSE(boxes_interact({}, objects));
  EXPECT_FALSE(boxes_interact({{150, 150, 160, 160}}, {}));
}

// ------------------------------------------------------------------------------------
// Smoothing

std::vector<bool> bits(const std::string& s) {
  std::vector<bool> out;
  for (char c : s) out.push_back(c == '1');
  return out;
}

std::string str(const std::vector<bool>& b) {
  std::string s;
  for (bool v : b) s += v ? '1' : '0';
  return s;
}

TEST(SmoothFlags, HandCases) {
  EXPECT_EQ(str(smooth_flags(bits("1110111"), 2)), "1111111");
  EXPECT_EQ(str(smooth_flags(bits("000110000"), 3)), "000000000");
  EXPECT_EQ(str(smooth_flags(bits("000110000"), 2)), "000110000");
  // Equally short runs: the earliest flips first (the lone 0 at index 5 here).
  EXPECT_EQ(str(smooth_flags(bits("111110100000"), 3)), "111111100000");
  // A run at the edge has one neighbour.
  EXPECT_EQ(str(smooth_flags(bits("1000"), 2)), "0000");
  EXPECT_EQ(str(smooth_flags(bits("00001"), 2)), "00000");
  // The lone 0 (shortest) flips first; that leaves "00" | "1111" | "0000", and then the
  // edge run "00", still short, flips too.
  EXPECT_EQ(str(smooth_flags(bits("0011010000"), 3)), "1111110000");
  // "00" flips first, then the run of four 0s is the shortest left and is still short.
  EXPECT_EQ(str(smooth_flags(bits("0011110000"), 5)), "1111111111");
  // A single run is left alone even when short.
  EXPECT_EQ(str(smooth_flags(bits("11"), 5)), "11");
  EXPECT_EQ(str(smooth_flags(bits("0101"), 1)), "0101");
  EXPECT_EQ(str(smooth_flags(bits("0101"), 0)), "0101");
  EXPECT_TRUE(smooth_flags({}, 3).empty());
  EXPECT_NE(error_of<InvalidArgument>([] { smooth_flags(bits("01"), -1); }).find("min_run=-1"),
            std::string::npos);
}

/// The rule in its plainest form: recompute all runs, flip the shortest short one.
std::vector<bool> naive_smooth(std::vector<bool> f, Index min_run) {
  while (true) {
    std::vector<std::pair<std::size_t, std::size_t>> runs;  // (start, length)
    for (std::size_t i = 0; i < f.size();) {
      std::size_t j = i;
      while (j < f.size() && f[j] == f[i]) ++j;
      runs.push_back({i, j - i});
      i = j;
    }
    if (runs.size() <= 1) return f;
    std::size_t best = runs.size();
    for (std::size_t k = 0; k < runs.size(); ++k)
      if (static_cast<Index>(runs[k].second) < min_run &&
          (best == runs.size() || runs[k].second < runs[best].second))
        best = k;
    if (best == runs.size()) return f;
    for (std::size_t i = runs[best].first; i < runs[best].first + runs[best].second; ++i)
      f[i] = !f[i];
  }
}

TEST(SmoothFlags, MatchesNaiveRuleAndKeepsLongRuns) {
  std::mt19937_64 rng(3);
  for (int trial = 0; trial < 400; ++trial) {
    const std::size_t n = rng() % 60;
    const Index min_run = static_cast<Index>(rng() % 7);
    const unsigned flip = 1 + static_cast<unsigned>(rng() % 5);
    std::vector<bool> f(n);
    bool v = rng() % 2 == 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (rng() % flip == 0) v = !v;
      f[i] = v;
    }
    const std::vector<bool> s = smooth_flags(f, min_run);
    ASSERT_EQ(str(s), str(naive_smooth(f, min_run))) << str(f) << " min_run " << min_run;
    EXPECT_EQ(smooth_flags(s, min_run), s);  // idempotent
    // Runs of at least min_run frames in the input are untouched.
    for (std::size_t i = 0; i < n;) {
      std::size_t j = i;
      while (j < n && f[j] == f[i]) ++j;
      if (static_cast<Index>(j - i) >= min_run) {
        for (std::size_t k = i; k < j; ++k) ASSERT_EQ(s[k], f[k]);
      }
      i = j;
    }
  }
}

// ------------------------------------------------------------------------------------
// Phase files

TEST(PhaseFile, ParsesIntervalsCommentsAndBothSpellings) {
  const std::string text =
      "# episode arm phase first last\n"
      "\n"
      "0 0 approaching 0 9   # reach\n"
      "0\t0\tstarting_operation\t10\t12\r\n"
      "0 0 moving-with-object 13 20\n"
      "   # indented comment\n"
      "0 1 idle 0 30\n"
      "4 1 retracting 5 5\n";
  const PhaseTable t = parse_phase_intervals(text, "phases.txt");
  EXPECT_EQ(t.size(), 5u);
  EXPECT_EQ(t.phase(0, 0, 0), Phase::approaching);
  EXPECT_EQ(t.phase(0, 0, 9), Phase::approaching);
  EXPECT_EQ(t.phase(0, 0, 10), Phase::starting_operation);
  EXPECT_EQ(t.phase(0, 0, 20), Phase::moving_with_object);
  EXPECT_EQ(t.phase(0, 0, 21), Phase::idle);  // not covered
  EXPECT_EQ(t.phase(0, 1, 15), Phase::idle);
  EXPECT_EQ(t.phase(4, 1, 5), Phase::retracting);
  EXPECT_EQ(t.phase(4, 1, 4), Phase::idle);
  EXPECT_EQ(t.phase(4, 0, 5), Phase::idle);
  EXPECT_EQ(t.phase(9, 0, 0), Phase::idle);
  EXPECT_EQ(t.episodes(), (std::vector<Index>{0, 4}));
  EXPECT_EQ(t.end_frame(0), 31);
  EXPECT_EQ(t.end_frame(4), 6);
  EXPECT_EQ(t.end_frame(2), 0);
  const std::vector<Phase> frames = t.frames(0, 0, 23);
  ASSERT_EQ(frames.size(), 23u);
  EXPECT_EQ(frames[9], Phase::approaching);
  EXPECT_EQ(frames[11], Phase::starting_operation);
  EXPECT_EQ(frames[14], Phase::moving_with_object);
  EXPECT_EQ(frames[22], Phase::idle);
  EXPECT_EQ(t.frames(0, 0, 5).size(), 5u);
}

TEST(PhaseFile, EveryErrorNamesFileAndLine) {
  const std::string head = "# header\n\n";  // the bad line is line 3
  struct Case {
    std::string line;
    std::string says;
  };
  const std::vector<Case> cases = {
      {"0 0 approaching 5",
       "expected 5 fields (episode arm phase first_frame last_frame) but "
       "found 4"},
      {"0 0 approaching 5 6 7", "but found 6"},
      {"e1 0 approaching 0 5", "episode 'e1' is not a non-negative integer"},
      {"0 x approaching 0 5", "arm 'x' is not a non-negative integer"},
      {"0 0 approaching -1 5", "first_frame '-1' is not a non-negative integer"},
      {"0 0 approaching 0 5x", "last_frame '5x' is not a non-negative integer"},
      {"0 0 approaching +1 5", "first_frame '+1' is not a non-negative integer"},
      {"99999999999999999999 0 idle 0 1", "episode '99999999999999999999' is out of range"},
      {"0 0 idle 0 10000000",
       "last_frame 10000000 exceeds the largest supported frame number "
       "9999999"},
      {"0 0 grasping 0 5", "unknown phase 'grasping'"},
      {"0 0 Approaching 0 5", "unknown phase 'Approaching'"},
      {"0 0 approaching 9 3", "first_frame 9 is after last_frame 3"},
  };
  for (const Case& c : cases) {
    const std::string e = phase_error(head + c.line + "\n0 0 idle 100 200\n");
    EXPECT_TRUE(starts_with(e, "phases.txt:3: ")) << c.line << " -> " << e;
    EXPECT_NE(e.find(c.says), std::string::npos) << c.line << " -> " << e;
  }
}

TEST(PhaseFile, OverlapNamesBothLines) {
  const std::string text =
      "0 1 approaching 0 10\n"
      "0 0 approaching 5 10\n"  // other arm: fine
      "1 1 approaching 5 10\n"  // other episode: fine
      "0 1 starting-operation 11 20\n"
      "# comment\n"
      "0 1 retracting 20 25\n";  // shares frame 20 with line 4
  const std::string e = phase_error(text);
  EXPECT_EQ(e, "phases.txt:6: episode 0 arm 1 frames 20..25 overlap frames 11..20 on line 4");
  // An interval inside an earlier one, and one that encloses earlier ones.
  EXPECT_NE(phase_error("0 0 idle 0 100\n0 0 approaching 40 50\n")
                .find("phases.txt:2: episode 0 arm 0 frames 40..50 overlap frames 0..100 on "
                      "line 1"),
            std::string::npos);
  EXPECT_NE(phase_error("0 0 idle 10 20\n0 0 idle 30 40\n0 0 approaching 0 100\n")
                .find("phases.txt:3: episode 0 arm 0 frames 0..100 overlap frames 30..40 on "
                      "line 2"),
            std::string::npos);
}

TEST(PhaseFile, TableRefusesBadIntervals) {
  PhaseTable t;
  t.add({0, 0, Phase::approaching, 0, 10});
  EXPECT_NE(error_of<InvalidArgument>([&] {
              t.add({0, 0, Phase::retracting, 10, 12});
            }).find("overlaps frames 0..10 (approaching)"),
            std::string::npos);
  EXPECT_NE(error_of<InvalidArgument>([&] {
              t.add({0, 0, Phase::idle, 20, 19});
            }).find("first frame 20 after last frame 19"),
            std::string::npos);
  EXPECT_NE(error_of<InvalidArgument>([&] {
              t.add({0, -1, Phase::idle, 0, 1});
            }).find("arm=-1"),
            std::string::npos);
  EXPECT_EQ(t.size(), 1u);
}

TEST(PhaseFile, WritesCanonicalText) {
  const PhaseTable t = parse_phase_intervals(
      "2 0 retracting 30 40\n0 1 moving_with_object 5 9  # c\n0 0 approaching 0 4\n");
  EXPECT_EQ(format_phase_intervals(t),
            "# episode arm phase first_frame last_frame\n"
            "0 0 approaching 0 4\n"
            "0 1 moving-with-object 5 9\n"
            "2 0 retracting 30 40\n");
}

TEST(PhaseFile, RoundTripsRandomTables) {
  std::mt19937_64 rng(5);
  const Phase all[] = {Phase::idle, Phase::approaching, Phase::starting_operation,
                       Phase::moving_with_object, Phase::retracting};
  for (int trial = 0; trial < 50; ++trial) {
    PhaseTable t;
    for (Index e = 0; e < 3; ++e) {
      for (Index a = 0; a < 3; ++a) {
        Index frame = static_cast<Index>(rng() % 5);
        const int count = static_cast<int>(rng() % 6);
        for (int k = 0; k < count; ++k) {
          const Index len = static_cast<Index>(rng() % 20);
          t.add({e * 7, a, all[rng() % 5], frame, frame + len});
          frame += len + 1 + static_cast<Index>(rng() % 3);
        }
      }
    }
    const std::string text = format_phase_intervals(t);
    const PhaseTable back = parse_phase_intervals(text);
    EXPECT_EQ(back, t) << text;
    EXPECT_EQ(back.intervals(), t.intervals());
    EXPECT_EQ(format_phase_intervals(back), text);
  }
}

TEST(PhaseFile, SavesAndLoadsFiles) {
  const std::filesystem::path path = temp_dir() / "phases.txt";
  PhaseTable t;
  t.add({3, 1, Phase::starting_operation, 7, 9});
  t.add({3, 0, Phase::approaching, 0, 6});
  save_phase_intervals(path.string(), t);
  EXPECT_EQ(load_phase_intervals(path.string()), t);
  {
    std::ofstream out(path);
    out << "# ok\n3 0 approaching 0 6\n3 0 hovering 7 9\n";
  }
  const std::string e = error_of<FormatError>([&] { load_phase_intervals(path.string()); });
  EXPECT_TRUE(starts_with(e, path.string() + ":3: unknown phase 'hovering'")) << e;
  const std::string missing = (temp_dir() / "no-such-file.txt").string();
  EXPECT_NE(error_of<IoError>([&] { load_phase_intervals(missing); }).find(missing),
            std::string::npos);
}

// ------------------------------------------------------------------------------------
// Box files

TEST(BoxFile, ParsesKindsAndCoordinates) {
  const BoxTable t = parse_boxes(
      "# episode frame view kind x0 y0 x1 y1\n"
      "0 12 1 gripper:1 10.5 20 30 40.25\n"
      "\n"
      "3 0 0 object -5 1e2 7 100   # partly outside\n"
      "3 0 2 target 0 0 0 0\n",
      "boxes.txt");
  EXPECT_EQ(t.source, "boxes.txt");
  ASSERT_EQ(t.boxes.size(), 3u);
  const LabeledBox& g = t.boxes[0];
  EXPECT_EQ(g.episode, 0);
  EXPECT_EQ(g.frame, 12);
  EXPECT_EQ(g.view, 1);
  EXPECT_EQ(g.kind, BoxKind::gripper);
  EXPECT_EQ(g.arm, 1);
  EXPECT_EQ(g.box, (Box{10.5, 20, 30, 40.25}));
  EXPECT_EQ(g.line, 2);
  EXPECT_EQ(t.boxes[1].kind, BoxKind::object);
  EXPECT_EQ(t.boxes[1].box, (Box{-5, 100, 7, 100}));
  EXPECT_EQ(t.boxes[1].line, 4);
  EXPECT_EQ(t.boxes[2].kind, BoxKind::target);
  EXPECT_EQ(t.boxes[2].arm, -1);
}

TEST(BoxFile, EveryErrorNamesFileAndLine) {
  const std::string head = "0 0 0 target 0 0 1 1\n# comment\n";  // the bad line is line 3
  struct Case {
    std::string line;
    std::string says;
  };
  const std::vector<Case> cases = {
      {"0 0 0 target 0 0 1",
       "expected 8 fields (episode frame view kind x0 y0 x1 y1) but "
       "found 7"},
      {"0 0 0 target 0 0 1 1 1", "but found 9"},
      {"a 0 0 target 0 0 1 1", "episode 'a' is not a non-negative integer"},
      {"0 -2 0 target 0 0 1 1", "frame '-2' is not a non-negative integer"},
      {"0 10000000 0 target 0 0 1 1", "frame 10000000 exceeds the largest supported frame"},
      {"0 0 v0 target 0 0 1 1", "view 'v0' is not a non-negative integer"},
      {"0 0 0 hand 0 0 1 1", "unknown kind 'hand' (expected target, object or gripper:<arm>)"},
      {"0 0 0 gripper 0 0 1 1", "kind 'gripper' needs an arm: gripper:<arm>"},
      {"0 0 0 gripper: 0 0 1 1", "kind 'gripper:' needs an arm"},
      {"0 0 0 gripper-1 0 0 1 1", "kind 'gripper-1' needs an arm"},
      {"0 0 0 gripper:x 0 0 1 1", "gripper arm 'x' is not a non-negative integer"},
      {"0 0 0 object 1.2.3 0 1 1", "x0 '1.2.3' is not a number"},
      {"0 0 0 object 0 abc 1 1", "y0 'abc' is not a number"},
      {"0 0 0 object 0 0 nan 1", "x1 'nan' is not a finite number"},
      {"0 0 0 object 0 0 1 inf", "y1 'inf' is not a finite number"},
      {"0 0 0 object 0 0 1 1e999", "y1 '1e999' is out of range"},
      {"0 0 0 object 5 0 2 1", "x1=2 is less than x0=5 (the fields are x0 y0 x1 y1)"},
      {"0 0 0 object 0 4 1 3.5", "y1=3.5 is less than y0=4"},
  };
  for (const Case& c : cases) {
    const std::string e = box_error(head + c.line + "\n");
    EXPECT_TRUE(starts_with(e, "boxes.txt:3: ")) << c.line << " -> " << e;
    EXPECT_NE(e.find(c.says), std::string::npos) << c.line << " -> " << e;
  }
  const std::string missing = (temp_dir() / "no-boxes.txt").string();
  EXPECT_NE(error_of<IoError>([&] { load_boxes(missing); }).find(missing), std::string::npos);
}

// ------------------------------------------------------------------------------------
// Whole episodes

/// View 0: head camera 640x480 through resize_with_pad; views 1, 2: wrist cameras 320x240
/// through a plain resize; all 224x224 inputs of 16x16 patches of 14 px.
AnnotationConfig pi0_like() {
  AnnotationConfig c;
  c.views = {ViewGeometry{Grid{16, 16}, k14, ImageResize::with_pad(640, 480, 224, 224)},
             ViewGeometry{Grid{16, 16}, k14, ImageResize::plain(320, 240, 224, 224)},
             ViewGeometry{Grid{16, 16}, k14, ImageResize::plain(320, 240, 224, 224)}};
  c.roles = CameraRoles::paper_default();
  return c;
}

const char* kBoxes =
    "# episode frame view kind x0 y0 x1 y1\n"
    "0 0 0 object 100 100 200 200\n"
    "0 0 0 gripper:0 150 150 250 250\n"  // overlaps the object: arm 0 interacts in frame 0
    "0 0 1 target 0 0 160 120\n"
    "0 1 0 gripper:1 0 0 50 50\n"  // no object in frame 1
    "0 2 0 object 0 0 10 10\n"
    "0 3 2 target 0 0 0 0\n"  // empty: only makes the episode 4 frames long
    "3 0 0 gripper:1 0 0 100 100\n"
    "3 0 0 object 100 0 200 100\n";  // touches the gripper box only

VectorX<float> segment(const EpisodeLabels& l, Index frame, Index view) {
  return l.patch.row(frame).segment(view * 256, 256).transpose();
}

TEST(Annotate, PatchAndViewLabelsFromBoxes) {
  const AnnotationConfig config = pi0_like();
  const std::vector<EpisodeLabels> out = annotate(parse_boxes(kBoxes, "boxes.txt"), config);
  ASSERT_EQ(out.size(), 2u);
  const EpisodeLabels& e0 = out[0];
  EXPECT_EQ(e0.episode, 0);
  ASSERT_EQ(e0.num_frames(), 4);
  ASSERT_EQ(e0.patch.cols(), 768);
  ASSERT_EQ(e0.view.cols(), 3);
  const ImageResize& head = config.views[0].resize;
  const ImageResize& wrist = config.views[1].resize;
  EXPECT_EQ(to_std(segment(e0, 0, 0)),
            to_std(patch_labels_from_boxes({Box{100, 100, 200, 200}, Box{150, 150, 250, 250}},
                                           Grid{16, 16}, k14, head)));
  // Wrist view: [0, 160) x [0, 120) of 320 x 240 is the top-left quarter: 8 x 8 patches.
  EXPECT_EQ(ones(segment(e0, 0, 1)), rect(16, 0, 8, 0, 8));
  EXPECT_TRUE(ones(segment(e0, 0, 2)).empty());
  EXPECT_EQ(to_std(segment(e0, 1, 0)),
            to_std(patch_labels_from_boxes({Box{0, 0, 50, 50}}, Grid{16, 16}, k14, head)));
  EXPECT_FALSE(ones(segment(e0, 1, 0)).empty());
  EXPECT_TRUE(ones(segment(e0, 3, 2)).empty());
  EXPECT_TRUE(ones(segment(e0, 1, 1)).empty());
  (void)wrist;
  RowMatrixX<float> expected_views(4, 3);
  expected_views << 1, 1, 0,  //
      1, 0, 0,                //
      1, 0, 0,                //
      1, 0, 0;
  EXPECT_EQ(e0.view, expected_views);

  const EpisodeLabels& e3 = out[1];
  EXPECT_EQ(e3.episode, 3);
  ASSERT_EQ(e3.num_frames(), 1);
  EXPECT_EQ(to_std(e3.view.row(0).transpose()), (std::vector<float>{1, 0, 0}));
}

TEST(Annotate, KindsCanBeLeftOutOfPatchLabels) {
  AnnotationConfig config = pi0_like();
  config.label_grippers = false;
  const std::vector<EpisodeLabels> out = annotate(parse_boxes(kBoxes), config);
  EXPECT_EQ(to_std(segment(out[0], 0, 0)),
            to_std(patch_labels_from_boxes({Box{100, 100, 200, 200}}, Grid{16, 16}, k14,
                                           config.views[0].resize)));
  EXPECT_TRUE(ones(segment(out[0], 1, 0)).empty());
  // Interaction still comes from the gripper boxes.
  EXPECT_EQ(out[0].view(0, 1), 1.0f);
  config.label_targets = false;
  EXPECT_TRUE(ones(segment(annotate(parse_boxes(kBoxes), config)[0], 0, 1)).empty());
}

TEST(Annotate, PhasesOverrideBoxInteraction) {
  const PhaseTable phases =
      parse_phase_intervals("0 1 moving-with-object 1 2\n5 0 approaching 0 9\n");
  const std::vector<EpisodeLabels> out = annotate(parse_boxes(kBoxes), pi0_like(), &phases);
  ASSERT_EQ(out.size(), 3u);
  RowMatrixX<float> expected(4, 3);
  expected << 1, 0, 0,  // arm 0 is idle per the phases, whatever the boxes show
      1, 0, 1,          //
      1, 0, 1,          //
      1, 0, 0;
  EXPECT_EQ(out[0].view, expected);
  EXPECT_EQ(out[1].episode, 3);
  EXPECT_EQ(out[2].episode, 5);  // phases only: 10 frames, no patch labels
  ASSERT_EQ(out[2].num_frames(), 10);
  EXPECT_EQ(out[2].patch.sum(), 0.0f);
  EXPECT_EQ(out[2].view.col(0).sum(), 10.0f);
  EXPECT_EQ(out[2].view.rightCols(2).sum(), 0.0f);
}

TEST(Annotate, SmoothsBoxInteraction) {
  std::ostringstream text;
  for (int f = 0; f < 10; ++f) {
    text << "7 " << f << " 0 object 100 100 200 200\n";
    if (f != 4) text << "7 " << f << " 0 gripper:0 190 190 300 300\n";
  }
  AnnotationConfig config = pi0_like();
  const EpisodeLabels raw = annotate(parse_boxes(text.str()), config)[0];
  EXPECT_EQ(raw.view(4, 1), 0.0f);
  EXPECT_EQ(raw.view.col(1).sum(), 9.0f);
  config.min_interaction_run = 2;
  const EpisodeLabels smooth = annotate(parse_boxes(text.str()), config)[0];
  EXPECT_EQ(smooth.view.col(1).sum(), 10.0f);
  EXPECT_EQ(smooth.view.col(2).sum(), 0.0f);
  // Gripper boxes in a wrist view do not count: interaction is judged in the head view.
  const EpisodeLabels wrist =
      annotate(parse_boxes("0 0 1 object 0 0 10 10\n0 0 1 gripper:0 0 0 10 10\n"), pi0_like())[0];
  EXPECT_EQ(wrist.view(0, 1), 0.0f);
}

TEST(Annotate, RefusesInconsistentInput) {
  const AnnotationConfig config = pi0_like();
  auto err = [&](const std::string& text) {
    return error_of<InvalidArgument>([&] { annotate(parse_boxes(text, "boxes.txt"), config); });
  };
  EXPECT_EQ(err("0 0 0 object 0 0 1 1\n0 0 3 object 0 0 1 1\n"),
            "boxes.txt:2: view 3 is outside the V=3 configured views");
  EXPECT_EQ(err("0 0 0 gripper:2 0 0 1 1\n"),
            "boxes.txt:1: gripper:2 names an arm outside the 2 arms of the camera roles");
  BoxTable code;
  code.boxes.push_back(LabeledBox{0, 0, 0, BoxKind::target, -1, Box{3, 0, 1, 1}, 0});
  const std::string reversed = error_of<InvalidArgument>([&] { annotate(code, config); });
  EXPECT_TRUE(starts_with(reversed, "box 0: box [3, 1) x [0, 1) has x1=1 < x0=3")) << reversed;

  AnnotationConfig bad = pi0_like();
  bad.roles.num_views = 4;
  EXPECT_NE(error_of<InvalidArgument>([&] {
              annotate(BoxTable{}, bad);
            }).find("camera roles have num_views=4 but the config has V=3 views"),
            std::string::npos);
  bad = pi0_like();
  bad.views[2].grid = Grid{15, 16};
  EXPECT_NE(error_of<InvalidArgument>([&] {
              annotate(BoxTable{}, bad);
            }).find("view 2: the encoder input is 224 px high, which patchifies into 16 rows"),
            std::string::npos);
  bad = pi0_like();
  bad.min_interaction_run = 0;
  EXPECT_NE(
      error_of<InvalidArgument>([&] { annotate(BoxTable{}, bad); }).find("min_interaction_run=0"),
      std::string::npos);
  const PhaseTable phases = parse_phase_intervals("1 2 approaching 0 3\n");
  EXPECT_EQ(error_of<InvalidArgument>([&] { annotate(BoxTable{}, config, &phases); }),
            "phase table: episode 1 has arm 2 but the camera roles have 2 arms");
  EXPECT_TRUE(annotate(BoxTable{}, config).empty());
}

}  // namespace
}  // namespace bfa
