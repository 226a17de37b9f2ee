// Tests for bfa/viz.hpp: every picture is encoded to PNG, decoded again and read back
// pixel by pixel, so what is checked is what a viewer would see.

#include "bfa/viz.hpp"

#include <gtest/gtest.h>
#include <png.h>

#include <algorithm>
#include <cmath>
#include <csetjmp>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <thread>
#include <vector>

namespace {

using bfa::Index;
using bfa::ViewLayout;
using namespace bfa::viz;

std::string temp_dir() {
  const char* env = std::getenv("BFA_TEST_TMP");
  std::filesystem::path dir = env && *env ? env : ::testing::TempDir();
  dir /= "viz";
  std::filesystem::create_directories(dir);
  return dir.string();
}

std::string temp_path(const std::string& name) {
  return temp_dir() + "/" + name;
}

/// What a viewer sees: the picture after a trip through the PNG file format.
Image through_png(const Image& image) {
  return decode_png(encode_png(image));
}

bool same_pixels(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height && a.rgb == b.rgb;
}

/// Pixels in `r` (clipped to the image) equal to `c`.
int count_colour(const Image& image, const Rect& r, Rgb c) {
  int n = 0;
  for (int y = std::max(0, r.y); y < std::min(image.height, r.y + r.height); ++y)
    for (int x = std::max(0, r.x); x < std::min(image.width, r.x + r.width); ++x)
      n += image.pixel(x, y) == c;
  return n;
}

/// Pixels in `r` that are dark and grey: where text (in the dark foreground) was drawn.
/// Viridis's dark end is a saturated purple, so it does not count.
int count_dark(const Image& image, const Rect& r) {
  int n = 0;
  for (int y = std::max(0, r.y); y < std::min(image.height, r.y + r.height); ++y)
    for (int x = std::max(0, r.x); x < std::min(image.width, r.x + r.width); ++x) {
      const Rgb p = image.pixel(x, y);
      const int hi = std::max({p.r, p.g, p.b});
      const int lo = std::min({p.r, p.g, p.b});
      n += hi < 90 && hi - lo < 24;
    }
  return n;
}

double luminance(Rgb c) {
  return 0.2126 * c.r + 0.7152 * c.g + 0.0722 * c.b;
}

Rgb centre_of_cell(const Image& image, const Rect& panel, Index r, Index c, int cell) {
  return image.pixel(panel.x + static_cast<int>(c) * cell + cell / 2,
                     panel.y + static_cast<int>(r) * cell + cell / 2);
}

// ---------------------------------------------------------------------------------------
// An independent PNG writer: libpng's low-level API, so the reader is tested on files it
// did not write itself (palette, gray, 16-bit, tRNS, interlaced).

struct PngSpec {
  int width = 0;
  int height = 0;
  int color_type = PNG_COLOR_TYPE_RGB;
  int bit_depth = 8;
  bool interlace = false;
  std::vector<png_color> palette;
  std::vector<png_byte> trns;
  std::vector<std::vector<png_byte>> rows;  // packed as the PNG stores them
};

void append_bytes(png_structp png, png_bytep data, png_size_t size) {
  auto* out = static_cast<std::vector<std::uint8_t>*>(png_get_io_ptr(png));
  out->insert(out->end(), data, data + size);
}

void no_flush(png_structp) {}

/// Writes spec into *out; false when libpng reports an error. Everything with a destructor
/// is made before setjmp, so a longjmp skips none.
bool write_with_libpng(const PngSpec& spec, std::vector<std::uint8_t>* out) {
  std::vector<png_bytep> row_pointers;
  for (const auto& row : spec.rows) row_pointers.push_back(const_cast<png_bytep>(row.data()));
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  if (!png) return false;
  png_infop info = png_create_info_struct(png);
  if (!info || setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_set_write_fn(png, out, append_bytes, no_flush);
  png_set_IHDR(png, info, spec.width, spec.height, spec.bit_depth, spec.color_type,
               spec.interlace ? PNG_INTERLACE_ADAM7 : PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  if (!spec.palette.empty())
    png_set_PLTE(png, info, spec.palette.data(), static_cast<int>(spec.palette.size()));
  if (!spec.trns.empty())
    png_set_tRNS(png, info, spec.trns.data(), static_cast<int>(spec.trns.size()), nullptr);
  png_write_info(png, info);
  if (spec.bit_depth == 16) png_set_swap(png);  // rows below are little-endian 16-bit
  png_write_image(png, row_pointers.data());
  png_write_end(png, info);
  png_destroy_write_struct(&png, &info);
  return true;
}

std::vector<std::uint8_t> libpng_bytes(const PngSpec& spec) {
  std::vector<std::uint8_t> bytes;
  EXPECT_TRUE(write_with_libpng(spec, &bytes));
  return bytes;
}

void write_file(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
}

/// CRC-32 as PNG chunks use it, so a test can forge a chunk that libpng accepts.
std::uint32_t crc32_png(const std::uint8_t* data, std::size_t size) {
  std::uint32_t crc = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < size; ++i) {
    crc ^= data[i];
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return crc ^ 0xFFFFFFFFu;
}

void put_be32(std::uint8_t* p, std::uint32_t v) {
  p[0] = static_cast<std::uint8_t>(v >> 24);
  p[1] = static_cast<std::uint8_t>(v >> 16);
  p[2] = static_cast<std::uint8_t>(v >> 8);
  p[3] = static_cast<std::uint8_t>(v);
}

Image random_image(int w, int h, unsigned seed) {
  std::mt19937 rng(seed);
  Image im(w, h);
  for (auto& b : im.rgb) b = static_cast<std::uint8_t>(rng() & 0xFF);
  return im;
}

template <class E, class F>
std::string message_of(F&& f) {
  try {
    f();
  } catch (const E& e) {
    return e.what();
  }
  ADD_FAILURE() << "no exception of the expected type was thrown";
  return {};
}

// ---------------------------------------------------------------------------------------
// Image

TEST(Image, FillsAndAddressesPixelsRowMajor) {
  Image im(3, 2, Rgb{1, 2, 3});
  ASSERT_EQ(im.rgb.size(), 18u);
  EXPECT_EQ(im.pixel(2, 1), (Rgb{1, 2, 3}));
  im.set_pixel(2, 1, Rgb{9, 8, 7});
  EXPECT_EQ(im.rgb[3 * (1 * 3 + 2)], 9);
  EXPECT_EQ(im.rgb[3 * (1 * 3 + 2) + 2], 7);
}

TEST(Image, RefusesBuffersThatDoNotMatchTheSize) {
  const std::string msg =
      message_of<bfa::InvalidArgument>([] { Image im(4, 4, std::vector<std::uint8_t>(47)); });
  EXPECT_NE(msg.find("48"), std::string::npos) << msg;
  EXPECT_NE(msg.find("47"), std::string::npos) << msg;
  EXPECT_THROW(Image(-1, 3), bfa::InvalidArgument);
  EXPECT_THROW(Image(1 << 14, 1 << 14), bfa::InvalidArgument);  // 256 Mpx > the limit
}

// ---------------------------------------------------------------------------------------
// PNG

TEST(Png, RoundTripsThroughMemoryAndFile) {
  const Image im = random_image(37, 23, 7);
  EXPECT_TRUE(same_pixels(through_png(im), im));
  const std::string path = temp_path("round_trip.png");
  write_png(path, im);
  EXPECT_TRUE(same_pixels(read_png(path), im));
}

TEST(Png, ReadsEightBitGrayWrittenByLibpng) {
  PngSpec spec;
  spec.width = 4;
  spec.height = 2;
  spec.color_type = PNG_COLOR_TYPE_GRAY;
  spec.rows = {{0, 85, 170, 255}, {10, 20, 30, 40}};
  const Image im = decode_png(libpng_bytes(spec));
  ASSERT_EQ(im.width, 4);
  ASSERT_EQ(im.height, 2);
  EXPECT_EQ(im.pixel(0, 0), (Rgb{0, 0, 0}));
  EXPECT_EQ(im.pixel(1, 0), (Rgb{85, 85, 85}));
  EXPECT_EQ(im.pixel(3, 0), (Rgb{255, 255, 255}));
  EXPECT_EQ(im.pixel(2, 1), (Rgb{30, 30, 30}));
}

TEST(Png, ReadsTwoBitPaletteWithTransparencyWrittenByLibpng) {
  PngSpec spec;
  spec.width = 4;
  spec.height = 2;
  spec.color_type = PNG_COLOR_TYPE_PALETTE;
  spec.bit_depth = 2;
  spec.palette = {{200, 10, 10}, {10, 200, 10}, {10, 10, 200}, {50, 60, 70}};
  spec.trns = {255, 255, 255, 0};  // entry 3 is fully transparent
  // Four 2-bit indices per byte, the first in the high bits: row 0 = 0 1 2 3, row 1 = 3 2 1 0.
  spec.rows = {{0x1B}, {0xE4}};
  const Image im = decode_png(libpng_bytes(spec));
  ASSERT_EQ(im.width, 4);
  EXPECT_EQ(im.pixel(0, 0), (Rgb{200, 10, 10}));
  EXPECT_EQ(im.pixel(1, 0), (Rgb{10, 200, 10}));
  EXPECT_EQ(im.pixel(2, 0), (Rgb{10, 10, 200}));
  EXPECT_EQ(im.pixel(3, 0), kWhite);  // transparent: composited onto white
  EXPECT_EQ(im.pixel(0, 1), kWhite);
  EXPECT_EQ(im.pixel(3, 1), (Rgb{200, 10, 10}));
}

TEST(Png, ReadsSixteenBitGrayAndInterlacedRgb) {
  PngSpec gray;
  gray.width = 2;
  gray.height = 1;
  gray.color_type = PNG_COLOR_TYPE_GRAY;
  gray.bit_depth = 16;
  gray.rows = {{0x00, 0x00, 0xFF, 0xFF}};  // 0 and 65535, little-endian (png_set_swap)
  const Image g = decode_png(libpng_bytes(gray));
  EXPECT_EQ(g.pixel(0, 0), kBlack);
  EXPECT_EQ(g.pixel(1, 0), kWhite);

  const Image want = random_image(19, 11, 3);
  PngSpec rgb;
  rgb.width = want.width;
  rgb.height = want.height;
  rgb.interlace = true;
  for (int y = 0; y < want.height; ++y)
    rgb.rows.emplace_back(want.rgb.begin() + 3 * y * want.width,
                          want.rgb.begin() + 3 * (y + 1) * want.width);
  EXPECT_TRUE(same_pixels(decode_png(libpng_bytes(rgb)), want));
}

TEST(Png, CompositesAlphaOntoWhite) {
  PngSpec spec;
  spec.width = 2;
  spec.height = 1;
  spec.color_type = PNG_COLOR_TYPE_RGB_ALPHA;
  spec.rows = {{10, 20, 30, 255, 10, 20, 30, 0}};
  const Image im = decode_png(libpng_bytes(spec));
  EXPECT_EQ(im.pixel(0, 0), (Rgb{10, 20, 30}));
  EXPECT_EQ(im.pixel(1, 0), kWhite);
}

TEST(Png, MissingOrUnwritableFilesAreIoErrorsNamingTheFile) {
  const std::string missing = temp_path("does_not_exist.png");
  std::filesystem::remove(missing);
  std::string msg = message_of<bfa::IoError>([&] { read_png(missing); });
  EXPECT_NE(msg.find(missing), std::string::npos) << msg;

  const std::string bad_dir = temp_path("no_such_dir/picture.png");
  msg = message_of<bfa::IoError>([&] { write_png(bad_dir, Image(2, 2)); });
  EXPECT_NE(msg.find(bad_dir), std::string::npos) << msg;

  EXPECT_THROW(read_png(temp_dir()), bfa::IoError);  // a directory is not a readable file
}

TEST(Png, BadBytesAreFormatErrorsNamingTheFile) {
  const std::vector<std::uint8_t> good = encode_png(random_image(16, 16, 1));

  auto expect_format_error = [](const std::vector<std::uint8_t>& bytes, const std::string& tag) {
    const std::string path = temp_path(tag + ".png");
    write_file(path, bytes);
    const std::string msg = message_of<bfa::FormatError>([&] { read_png(path); });
    EXPECT_NE(msg.find(path), std::string::npos) << tag << ": " << msg;
  };

  expect_format_error({}, "empty");
  expect_format_error({'h', 'e', 'l', 'l', 'o', ' ', 'w', 'o', 'r', 'l', 'd'}, "text");
  expect_format_error(std::vector<std::uint8_t>(good.begin(), good.begin() + 8), "signature_only");
  expect_format_error(std::vector<std::uint8_t>(good.begin(), good.begin() + good.size() / 2),
                      "truncated");

  std::vector<std::uint8_t> bad_crc = good;
  bad_crc[29] ^= 0xFF;  // the IHDR CRC (bytes 29..32)
  expect_format_error(bad_crc, "bad_crc");

  // An IHDR that declares 100000 x 100000 pixels, with a correct CRC: refused before any
  // allocation of that size.
  std::vector<std::uint8_t> huge = good;
  put_be32(&huge[16], 100000);
  put_be32(&huge[20], 100000);
  put_be32(&huge[29], crc32_png(&huge[12], 17));
  const std::string path = temp_path("huge.png");
  write_file(path, huge);
  const std::string msg = message_of<bfa::FormatError>([&] { read_png(path); });
  EXPECT_NE(msg.find("limit"), std::string::npos) << msg;

  EXPECT_THROW(decode_png(std::vector<std::uint8_t>(good.begin(), good.end() - 20), "buf"),
               bfa::FormatError);
}

TEST(Png, RefusesToEncodeBrokenImages) {
  EXPECT_THROW(encode_png(Image()), bfa::InvalidArgument);
  Image im(2, 2);
  im.rgb.pop_back();
  EXPECT_THROW(encode_png(im), bfa::InvalidArgument);
}

// ---------------------------------------------------------------------------------------
// Resize

TEST(Resize, AreaAveragesTheCoveredPixels) {
  Image im(4, 2);
  // Columns 0-1 black, 2-3 white; rows identical: halving gives black then white, a
  // 3-wide target gives a grey in the middle (1/3 of each side).
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 4; ++x) im.set_pixel(x, y, x < 2 ? kBlack : kWhite);
  const Image half = resize(im, 2, 1, ResizeFilter::area);
  EXPECT_EQ(half.pixel(0, 0), kBlack);
  EXPECT_EQ(half.pixel(1, 0), kWhite);
  const Image third = resize(im, 3, 1, ResizeFilter::area);
  EXPECT_EQ(third.pixel(0, 0), kBlack);
  EXPECT_NEAR(third.pixel(1, 0).g, 127.5, 0.6);
  EXPECT_EQ(third.pixel(2, 0), kWhite);
}

TEST(Resize, BilinearInterpolatesAndKeepsConstants) {
  Image flat(5, 3, Rgb{10, 100, 200});
  for (const auto f : {ResizeFilter::area, ResizeFilter::bilinear}) {
    const Image r = resize(flat, 17, 9, f);
    ASSERT_EQ(r.width, 17);
    ASSERT_EQ(r.height, 9);
    EXPECT_EQ(count_colour(r, Rect{0, 0, 17, 9}, Rgb{10, 100, 200}), 17 * 9);
  }
  Image two(2, 1);
  two.set_pixel(0, 0, kBlack);
  two.set_pixel(1, 0, kWhite);
  const Image wide = resize(two, 8, 1, ResizeFilter::bilinear);
  EXPECT_EQ(wide.pixel(0, 0), kBlack);
  EXPECT_EQ(wide.pixel(7, 0), kWhite);
  for (int x = 1; x < 8; ++x) EXPECT_GE(wide.pixel(x, 0).r, wide.pixel(x - 1, 0).r);
  EXPECT_GT(wide.pixel(4, 0).r, 0);
  EXPECT_LT(wide.pixel(3, 0).r, 255);
  EXPECT_THROW(resize(two, 0, 4, ResizeFilter::area), bfa::InvalidArgument);
  EXPECT_THROW(resize(Image(), 4, 4, ResizeFilter::area), bfa::InvalidArgument);
}

// ---------------------------------------------------------------------------------------
// Colours

TEST(Colormap, ViridisEndPointsAndClamping) {
  EXPECT_EQ(viridis(0.0), (Rgb{68, 1, 84}));
  EXPECT_EQ(viridis(1.0), (Rgb{253, 231, 37}));
  EXPECT_EQ(viridis(0.0), kViridisFirst);
  EXPECT_EQ(viridis(1.0), kViridisLast);
  EXPECT_EQ(viridis(-3.0), kViridisFirst);
  EXPECT_EQ(viridis(7.0), kViridisLast);
  EXPECT_EQ(viridis(std::numeric_limits<double>::quiet_NaN()), kViridisFirst);
  EXPECT_EQ(viridis(0.5), (Rgb{33, 145, 140}));  // the published mid point, #21918c
}

TEST(Colormap, ViridisLightnessRisesMonotonically) {
  double previous = -1;
  for (int i = 0; i <= 100; ++i) {
    const double l = luminance(viridis(i / 100.0));
    EXPECT_GT(l, previous) << "at t=" << i / 100.0;
    previous = l;
  }
}

TEST(Colormap, CategoryColoursAreDistinctAndCycle) {
  for (int i = 0; i < kCategoryColours; ++i) {
    for (int j = 0; j < i; ++j) EXPECT_NE(category_colour(i), category_colour(j));
    EXPECT_EQ(category_colour(i), category_colour(i + kCategoryColours));
    EXPECT_LT(luminance(category_colour(i)), 200) << "colour " << i << " is too light on white";
  }
  EXPECT_EQ(category_colour(-1), category_colour(kCategoryColours - 1));
}

/// Three views with different grids, as a pi0-like layout with a smaller wrist grid.
ViewLayout mixed_layout() {
  return ViewLayout({{6, 8}, {6, 8}, {4, 5}});
}

std::vector<float> ramp(Index n) {
  std::vector<float> v(static_cast<std::size_t>(n));
  for (Index i = 0; i < n; ++i) v[static_cast<std::size_t>(i)] = static_cast<float>(i) / (n - 1);
  return v;
}

// ---------------------------------------------------------------------------------------
// Text and layout helpers

/// Every label's box lies inside the figure and no two boxes meet.
void expect_boxes_inside_and_apart(const Figure& f, const std::string& what) {
  const std::vector<TextBox>& boxes = f.text_boxes();
  for (const TextBox& b : boxes) {
    EXPECT_GE(b.x, 0.0) << what << ": '" << b.text << "' starts left of the picture";
    EXPECT_GE(b.y, 0.0) << what << ": '" << b.text << "' starts above the picture";
    EXPECT_LE(b.x + b.width, f.width()) << what << ": '" << b.text << "' is cut at the right";
    EXPECT_LE(b.y + b.height, f.height()) << what << ": '" << b.text << "' is cut at the bottom";
    EXPECT_GT(b.width, 0.0) << what << ": '" << b.text << "'";
  }
  for (std::size_t i = 0; i < boxes.size(); ++i)
    for (std::size_t j = i + 1; j < boxes.size(); ++j) {
      const TextBox& a = boxes[i];
      const TextBox& b = boxes[j];
      const bool apart = a.x + a.width <= b.x || b.x + b.width <= a.x ||
                         a.y + a.height <= b.y || b.y + b.height <= a.y;
      EXPECT_TRUE(apart) << what << ": '" << a.text << "' (" << a.x << ", " << a.y << ", "
                         << a.width << " x " << a.height << ") overlaps '" << b.text << "' ("
                         << b.x << ", " << b.y << ", " << b.width << " x " << b.height << ")";
    }
}

const TextBox* find_box(const Figure& f, const std::string& text) {
  for (const TextBox& b : f.text_boxes())
    if (b.text == text) return &b;
  return nullptr;
}

Rect outer(const TextBox& b) {
  const int x = static_cast<int>(std::floor(b.x)), y = static_cast<int>(std::floor(b.y));
  return Rect{x, y, static_cast<int>(std::ceil(b.x + b.width)) - x,
              static_cast<int>(std::ceil(b.y + b.height)) - y};
}

TEST(Text, MetricsComeFromTheFont) {
  FigureStyle st;
  EXPECT_EQ(text_width("", st), 0.0);
  EXPECT_GT(text_width("a", st), 0.0);
  EXPECT_GT(text_width("view 10", st), text_width("view 1", st));
  EXPECT_DOUBLE_EQ(text_width("ab\nabcd", st), text_width("abcd", st));  // the widest line
  EXPECT_GT(line_height(st), st.font_size);  // ascent + descent exceed the em
  EXPECT_LT(line_height(st), 2 * st.font_size);
  FigureStyle big = st;
  big.font_size = 2 * st.font_size;  // unhinted metrics scale linearly
  EXPECT_NEAR(text_width("moving-while-grasping", big), 2 * text_width("moving-while-grasping", st),
              1e-6 * text_width("moving-while-grasping", big));
  FigureStyle bad = st;
  bad.font_size = 2;
  EXPECT_THROW(text_width("x", bad), bfa::InvalidArgument);
}

TEST(Text, IsDrawnInsideItsBoxAndAntiAliased) {
  const ViewLayout layout = ViewLayout::uniform(1, 2, 2);
  HeatmapOptions opt;
  opt.title = "Kept: 42% (view_1) [0.5] gjpqy";
  const Figure f = heatmap_figure(layout, ramp(4).data(), 4, {}, opt);
  const Image im = through_png(f.rasterise());
  const TextBox* title = find_box(f, opt.title);
  ASSERT_NE(title, nullptr);
  const Rect box = outer(*title);
  EXPECT_GT(count_dark(im, box), 40);
  // Above the title there is nothing but the margin; below it nothing until the names.
  EXPECT_EQ(count_dark(im, Rect{0, 0, im.width, box.y}), 0);
  // Anti-aliased: edges are in-between greys, not only background and foreground.
  int greys = 0;
  for (int y = box.y; y < box.y + box.height; ++y)
    for (int x = box.x; x < box.x + box.width; ++x) {
      const Rgb p = im.pixel(x, y);
      greys += p.r > 60 && p.r < 200 && p.r == p.g && p.g == p.b;
    }
  EXPECT_GT(greys, 20);
}

TEST(Text, AMissingFontFallsBackToAnInstalledOne) {
  const ViewLayout layout = ViewLayout::uniform(1, 2, 2);
  HeatmapOptions opt;
  opt.title = "fallback";
  opt.style.font_family = "No Such Font Family 7f3a";
  const Figure f = heatmap_figure(layout, ramp(4).data(), 4, {}, opt);
  const TextBox* title = find_box(f, opt.title);
  ASSERT_NE(title, nullptr);
  EXPECT_GT(title->width, 0.0);
  EXPECT_GT(count_dark(through_png(f.rasterise()), outer(*title)), 10);
}

// ---------------------------------------------------------------------------------------
// Heatmap

TEST(Heatmap, ViewsSitSideBySideAtTheirGridSize) {
  const ViewLayout layout = mixed_layout();
  HeatmapOptions opt;
  opt.cell = 12;
  opt.title = "S_intra";
  std::vector<Rect> rects;
  const Image im = through_png(render_heatmap(layout, ramp(layout.num_tokens()), {}, opt, &rects));
  ASSERT_EQ(rects.size(), 3u);
  const FigureStyle& st = opt.style;
  const int line = static_cast<int>(std::ceil(line_height(st)));
  const int panel_y = st.margin + line + st.gap + line + st.gap / 2;
  int x = st.margin;
  for (Index v = 0; v < 3; ++v) {
    const Rect& r = rects[static_cast<std::size_t>(v)];
    EXPECT_EQ(r.width, layout.grid(v).cols * opt.cell);
    EXPECT_EQ(r.height, layout.grid(v).rows * opt.cell);
    EXPECT_EQ(r.y, panel_y);
    EXPECT_EQ(r.x, x);
    // A column is as wide as its patches or its widest label ("kept N/N") plus a gap.
    const std::string count = "kept " + std::to_string(layout.view_size(v)) + "/" +
                              std::to_string(layout.view_size(v));
    x += std::max(r.width, static_cast<int>(std::ceil(text_width(count, st))) + st.gap) + st.gap;
  }
  // The tallest view sets the bar's height (its 72 px beat the legend's minimum); the
  // bar's bottom label, centred on its last row, reaches half a line below it, and the
  // margin stays blank under that.
  ASSERT_GT(6 * opt.cell, 3 * line + 2 * st.gap);
  EXPECT_EQ(im.height, panel_y + 6 * opt.cell - 1 + (line + 1) / 2 + st.margin);
  EXPECT_GT(im.width, rects[2].x + rects[2].width + 2 * st.gap);  // room for the legend
}

TEST(Heatmap, PatchesCarryTheirValuesColour) {
  const ViewLayout layout = mixed_layout();
  std::vector<float> values = ramp(layout.num_tokens());
  values[static_cast<std::size_t>(layout.global(1, 2, 3))] = std::nanf("");
  HeatmapOptions opt;
  opt.cell = 8;
  std::vector<Rect> rects;
  const Image im = through_png(render_heatmap(layout, values, {}, opt, &rects));
  for (Index v = 0; v < 3; ++v)
    for (Index r = 0; r < layout.grid(v).rows; ++r)
      for (Index c = 0; c < layout.grid(v).cols; ++c) {
        const float value = values[static_cast<std::size_t>(layout.global(v, r, c))];
        const Rgb want = std::isnan(value) ? Rgb{128, 128, 128} : viridis(value);
        EXPECT_EQ(centre_of_cell(im, rects[static_cast<std::size_t>(v)], r, c, opt.cell), want)
            << "view " << v << " (" << r << ", " << c << ")";
      }
  // The first token is 0 and the last 1: the colormap's two ends.
  EXPECT_EQ(centre_of_cell(im, rects[0], 0, 0, opt.cell), kViridisFirst);
  EXPECT_EQ(centre_of_cell(im, rects[2], 3, 4, opt.cell), kViridisLast);
}

TEST(Heatmap, DataRangeStretchesToTheColormapEnds) {
  const ViewLayout layout = ViewLayout::uniform(2, 3, 3);
  std::vector<double> values(18, 40.0);
  values[4] = 10.0;   // view 0 centre: the minimum
  values[13] = 70.0;  // view 1 centre: the maximum
  HeatmapOptions opt;
  opt.range = ValueRange::data;
  opt.cell = 10;
  std::vector<Rect> rects;
  const Image im = through_png(render_heatmap(layout, values, {}, opt, &rects));
  EXPECT_EQ(centre_of_cell(im, rects[0], 1, 1, opt.cell), kViridisFirst);
  EXPECT_EQ(centre_of_cell(im, rects[1], 1, 1, opt.cell), kViridisLast);
  EXPECT_EQ(centre_of_cell(im, rects[0], 0, 0, opt.cell), viridis(0.5));
  // With the unit range the same values clamp to the top colour.
  opt.range = ValueRange::unit;
  const Image unit = through_png(render_heatmap(layout, values, {}, opt, &rects));
  EXPECT_EQ(centre_of_cell(unit, rects[0], 1, 1, opt.cell), kViridisLast);
}

TEST(Heatmap, LegendBarRunsFromTheLastColourDownToTheFirst) {
  const ViewLayout layout = ViewLayout::uniform(2, 8, 8);
  HeatmapOptions opt;
  opt.cell = 12;  // 96 px tall views, taller than the legend's minimum
  std::vector<Rect> rects;
  const Image im = through_png(render_heatmap(layout, ramp(128), {}, opt, &rects));
  const int top = rects[0].y;
  const int bottom = rects[0].y + rects[0].height - 1;
  int bar_columns = 0;
  for (int x = rects[1].x + rects[1].width; x < im.width; ++x)
    bar_columns += im.pixel(x, top) == kViridisLast && im.pixel(x, bottom) == kViridisFirst;
  EXPECT_EQ(bar_columns, static_cast<int>(std::lround(0.6 * opt.style.font_size)));
  // Its labels ("1.00" at the top, "0.00" at the bottom) are dark text right of the bar.
  const Rect labels{rects[1].x + rects[1].width + 2 * opt.style.gap, top - 10, im.width,
                    rects[0].height + 20};
  EXPECT_GT(count_dark(im, labels), 3 * 40);
}

TEST(Heatmap, TitlesAndNamesAreDrawn) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 6);
  HeatmapOptions opt;
  opt.cell = 16;
  opt.title = "refined scores";
  opt.view_names = {"left wrist", "head", "right wrist"};
  std::vector<Rect> rects;
  const Figure f = heatmap_figure(layout, ramp(72).data(), 72, {}, opt, &rects);
  const Image im = through_png(f.rasterise());
  const TextBox* title = find_box(f, opt.title);
  ASSERT_NE(title, nullptr);
  EXPECT_EQ(title->x, opt.style.margin);
  EXPECT_EQ(title->y, opt.style.margin);
  EXPECT_GT(count_dark(im, outer(*title)), 60);
  for (std::size_t v = 0; v < 3; ++v) {
    const TextBox* name = find_box(f, opt.view_names[v]);
    ASSERT_NE(name, nullptr) << opt.view_names[v];
    EXPECT_EQ(name->x, rects[v].x);  // over its view, left-aligned
    EXPECT_LE(name->y + name->height, rects[v].y);
    EXPECT_GT(count_dark(im, outer(*name)), 25) << opt.view_names[v];
  }
  expect_boxes_inside_and_apart(f, "heatmap");
  // Nothing dark inside the patches (viridis's darkest is not below the threshold).
  EXPECT_EQ(count_dark(im, rects[1]), 0);
}

TEST(Heatmap, LaysColoursOverACameraImage) {
  const ViewLayout layout = ViewLayout::uniform(2, 2, 3);
  std::vector<Image> images = {Image(30, 20, Rgb{200, 100, 0}), Image()};
  HeatmapOptions opt;
  opt.cell = 10;
  std::vector<Rect> rects;
  const std::vector<float> values(12, 1.0f);
  const Image im = through_png(render_heatmap(layout, values, images, opt, &rects));
  const Rgb blended = centre_of_cell(im, rects[0], 1, 2, opt.cell);
  EXPECT_NEAR(blended.r, 0.4 * 200 + 0.6 * 253, 1);
  EXPECT_NEAR(blended.g, 0.4 * 100 + 0.6 * 231, 1);
  EXPECT_NEAR(blended.b, 0.4 * 0 + 0.6 * 37, 1);
  EXPECT_EQ(centre_of_cell(im, rects[1], 1, 2, opt.cell), kViridisLast);  // no image there
}

TEST(Heatmap, ChecksSizesAgainstTheLayout) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  const std::string msg =
      message_of<bfa::InvalidArgument>([&] { render_heatmap(layout, ramp(47)); });
  EXPECT_NE(msg.find("47"), std::string::npos) << msg;
  EXPECT_NE(msg.find("48"), std::string::npos) << msg;
  HeatmapOptions names;
  names.view_names = {"a", "b"};
  EXPECT_THROW(render_heatmap(layout, ramp(48), {}, names), bfa::InvalidArgument);
  EXPECT_THROW(render_heatmap(layout, ramp(48), std::vector<Image>(2, Image(4, 4))),
               bfa::InvalidArgument);
  HeatmapOptions cell;
  cell.cell = 0;
  EXPECT_THROW(render_heatmap(layout, ramp(48), {}, cell), bfa::InvalidArgument);
  EXPECT_THROW(render_heatmap(layout, static_cast<const float*>(nullptr), 48),
               bfa::InvalidArgument);
}

// ---------------------------------------------------------------------------------------
// Kept-token overlay

TEST(Overlay, KeptPatchesAreBrighterOnTheGreyCanvas) {
  const ViewLayout layout = ViewLayout::uniform(3, 6, 8);
  const std::vector<Index> kept = {0, 9, 10, 47, 48 + 20, 96 + 5, 96 + 6, 96 + 7};
  OverlayOptions opt;
  std::vector<Rect> rects;
  const Image im = through_png(render_kept_overlay(layout, kept, {}, opt, &rects));
  ASSERT_EQ(rects.size(), 3u);
  for (Index v = 0; v < 3; ++v) {
    EXPECT_EQ(rects[static_cast<std::size_t>(v)].width, 8 * opt.cell);
    EXPECT_EQ(rects[static_cast<std::size_t>(v)].height, 6 * opt.cell);
  }
  // Caption and per-view counts fit under these views, so the views set the width.
  EXPECT_EQ(im.width, rects[2].x + rects[2].width + opt.style.margin);
  const int line = static_cast<int>(std::ceil(line_height(opt.style)));
  EXPECT_EQ(im.height, rects[0].y + rects[0].height + opt.style.gap / 2 + line +
                           opt.style.gap / 2 + line + opt.style.margin);

  std::vector<char> is_kept(static_cast<std::size_t>(layout.num_tokens()), 0);
  for (const Index g : kept) is_kept[static_cast<std::size_t>(g)] = 1;
  for (Index g = 0; g < layout.num_tokens(); ++g) {
    const bfa::TokenPosition p = layout.locate(g);
    const Rgb c =
        centre_of_cell(im, rects[static_cast<std::size_t>(p.view)], p.row, p.col, opt.cell);
    if (is_kept[static_cast<std::size_t>(g)]) {
      EXPECT_EQ(c, opt.canvas) << "kept token " << g;
    } else {
      EXPECT_NEAR(c.r, 60, 1) << "pruned token " << g;  // 30% of 200
      EXPECT_TRUE(c.r == c.g && c.g == c.b) << "pruned token " << g;
    }
  }
}

TEST(Overlay, KeptRegionsAreOutlinedAtTheirBoundaryOnly) {
  const ViewLayout layout = ViewLayout::uniform(1, 3, 4);
  // Tokens 5 and 6: two neighbours in row 1.
  OverlayOptions opt;
  opt.cell = 20;
  std::vector<Rect> rects;
  const Image im = through_png(render_kept_overlay(layout, {5, 6}, {}, opt, &rects));
  const Rect& p = rects[0];
  const int y_mid = p.y + opt.cell + opt.cell / 2;
  EXPECT_EQ(im.pixel(p.x + opt.cell, y_mid), opt.outline);          // left edge of 5
  EXPECT_EQ(im.pixel(p.x + 3 * opt.cell - 1, y_mid), opt.outline);  // right edge of 6
  EXPECT_EQ(im.pixel(p.x + opt.cell + opt.cell / 2, p.y + opt.cell), opt.outline);  // top of 5
  // Between 5 and 6 the region continues: no border there.
  EXPECT_NE(im.pixel(p.x + 2 * opt.cell - 1, y_mid), opt.outline);
  EXPECT_NE(im.pixel(p.x + 2 * opt.cell, y_mid), opt.outline);
  // Exactly the perimeter of a 2 x 1 block, outline_width px thick, is in the outline colour.
  const int w = opt.outline_width;
  const int perimeter = 2 * (2 * opt.cell) * w + 2 * (opt.cell - 2 * w) * w;
  EXPECT_EQ(count_colour(im, p, opt.outline), perimeter);
}

TEST(Overlay, KeptPatchesAreBrighterOverACameraImage) {
  const ViewLayout layout = ViewLayout({{4, 4}, {3, 6}});
  // A view image of another aspect ratio, with a vertical gradient, is resized to the grid.
  Image camera(64, 32);
  for (int y = 0; y < 32; ++y)
    for (int x = 0; x < 64; ++x)
      camera.set_pixel(x, y, Rgb{static_cast<std::uint8_t>(120 + 4 * y), 150, 90});
  const std::vector<Image> images = {camera, Image(10, 10, Rgb{90, 200, 240})};
  OverlayOptions opt;
  opt.cell = 16;
  opt.outline_width = 1;
  std::vector<Rect> rects;
  const std::vector<Index> kept = {1, 6, 11, 16 + 0, 16 + 13};
  const Image im = through_png(render_kept_overlay(layout, kept, images, opt, &rects));
  EXPECT_EQ(rects[0].width, 64);
  EXPECT_EQ(rects[0].height, 64);
  EXPECT_EQ(rects[1].width, 96);
  EXPECT_EQ(rects[1].height, 48);
  // In each view, every kept patch is brighter than every pruned one in the same row.
  for (Index v = 0; v < 2; ++v) {
    const bfa::Grid g = layout.grid(v);
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) {
        const bool k = std::find(kept.begin(), kept.end(), layout.global(v, r, c)) != kept.end();
        if (!k) continue;
        const Rgb bright = centre_of_cell(im, rects[static_cast<std::size_t>(v)], r, c, opt.cell);
        for (Index c2 = 0; c2 < g.cols; ++c2) {
          if (std::find(kept.begin(), kept.end(), layout.global(v, r, c2)) != kept.end()) continue;
          const Rgb dim = centre_of_cell(im, rects[static_cast<std::size_t>(v)], r, c2, opt.cell);
          EXPECT_GT(luminance(bright), 2.5 * luminance(dim)) << "view " << v << " row " << r;
        }
      }
  }
  // The second view's flat image shows through unchanged where kept, at 30% where pruned.
  EXPECT_EQ(centre_of_cell(im, rects[1], 0, 0, opt.cell), (Rgb{90, 200, 240}));
  const Rgb dimmed = centre_of_cell(im, rects[1], 0, 1, opt.cell);
  EXPECT_NEAR(dimmed.r, 27, 1);
  EXPECT_NEAR(dimmed.g, 60, 1);
  EXPECT_NEAR(dimmed.b, 72, 1);
}

TEST(Overlay, CaptionsAreDrawn) {
  const ViewLayout layout = ViewLayout::uniform(3, 6, 8);
  OverlayOptions opt;
  std::vector<Rect> rects;
  const std::vector<Index> kept = {1, 2, 3};
  const Figure f = kept_overlay_figure(layout, kept.data(), kept.size(), {}, opt, &rects);
  const Image im = through_png(f.rasterise());
  for (const char* text : {"kept 3/48", "kept 0/48"}) {
    const TextBox* b = find_box(f, text);
    ASSERT_NE(b, nullptr) << text;
    EXPECT_GE(b->y, rects[0].y + rects[0].height);  // under the views
    EXPECT_GT(count_dark(im, outer(*b)), 30) << text;
  }
  EXPECT_EQ(find_box(f, "kept 3/48")->x, rects[0].x);
  EXPECT_EQ(find_box(f, "kept 0/48")->x, rects[1].x);
  const TextBox* caption = find_box(f, "K = 3 of 144 tokens kept (2.1%)");
  ASSERT_NE(caption, nullptr);
  EXPECT_GT(count_dark(im, outer(*caption)), 100);
  expect_boxes_inside_and_apart(f, "overlay");
}

TEST(Overlay, ChecksKeptIndices) {
  const ViewLayout layout = ViewLayout::uniform(2, 3, 3);
  std::string msg = message_of<bfa::InvalidArgument>([&] { render_kept_overlay(layout, {1, 18}); });
  EXPECT_NE(msg.find("18"), std::string::npos) << msg;
  msg = message_of<bfa::InvalidArgument>([&] { render_kept_overlay(layout, {4, 4}); });
  EXPECT_NE(msg.find("ascending"), std::string::npos) << msg;
  EXPECT_THROW(render_kept_overlay(layout, {5, 2}), bfa::InvalidArgument);
  EXPECT_THROW(render_kept_overlay(layout, {-1}), bfa::InvalidArgument);
  EXPECT_THROW(render_kept_overlay(layout, {1}, {Image(2, 2)}), bfa::InvalidArgument);
  OverlayOptions bad;
  bad.pruned_brightness = 1.5;
  EXPECT_THROW(render_kept_overlay(layout, {1}, {}, bad), bfa::InvalidArgument);
  EXPECT_NO_THROW(render_kept_overlay(layout, std::vector<Index>{}));  // nothing kept
}

// ---------------------------------------------------------------------------------------
// Inter-view timeline

/// frames x 3: camera v holds level[v] except where overridden.
std::vector<float> levels(Index frames, std::vector<float> level) {
  std::vector<float> s;
  for (Index f = 0; f < frames; ++f) s.insert(s.end(), level.begin(), level.end());
  return s;
}

int frame_x(const Rect& plot, Index f, Index frames) {
  return plot.x + static_cast<int>(std::lround(static_cast<double>(f) * (plot.width - 1) /
                                               static_cast<double>(frames - 1)));
}

int score_y(const Rect& plot, double s) {
  return plot.y + static_cast<int>(std::lround((1.0 - s) * (plot.height - 1)));
}

TEST(Timeline, OneLinePerCameraAtItsScore) {
  const Index frames = 50;
  std::vector<float> s = levels(frames, {0.2f, 0.5f, 0.8f});
  for (Index f = 25; f < frames; ++f) s[static_cast<std::size_t>(f * 3 + 1)] = 0.65f;
  TimelineOptions opt;
  opt.camera_names = {"left", "head", "right"};
  Rect plot;
  const Image im = through_png(render_inter_timeline(s, 3, opt, &plot));
  EXPECT_EQ(plot.width, opt.plot_width);
  EXPECT_EQ(plot.height, opt.plot_height);
  for (const Index f : {0, 10, 24, 26, 40, 49}) {
    const int x = frame_x(plot, f, frames);
    EXPECT_EQ(im.pixel(x, score_y(plot, 0.2)), category_colour(0)) << "frame " << f;
    EXPECT_EQ(im.pixel(x, score_y(plot, f < 25 ? 0.5 : 0.65)), category_colour(1)) << "frame " << f;
    EXPECT_EQ(im.pixel(x, score_y(plot, 0.8)), category_colour(2)) << "frame " << f;
  }
  // Each camera's exact colour covers about a line's worth of the plot (anti-aliased, a
  // 2-px line centred on a pixel row covers that row and half of each neighbour), and no
  // fourth line is there.
  for (int v = 0; v < 3; ++v) {
    const int n = count_colour(im, plot, category_colour(v));
    EXPECT_GE(n, opt.plot_width * (opt.line_width - 1)) << "camera " << v;
    EXPECT_LT(n, opt.plot_width * (opt.line_width + 2) + opt.plot_height * 4) << "camera " << v;
  }
  for (int v = 3; v < kCategoryColours; ++v)
    EXPECT_EQ(count_colour(im, plot, category_colour(v)), 0) << "colour " << v;
}

TEST(Timeline, LegendHasOneEntryPerCamera) {
  const std::vector<float> s = levels(20, {0.3f, 0.6f, 0.9f});
  TimelineOptions opt;
  opt.camera_names = {"left wrist", "head", "right wrist"};
  Rect plot;
  const Image im = through_png(render_inter_timeline(s, 3, opt, &plot));
  const Rect legend{plot.x + plot.width + 2, 0, im.width, im.height};
  for (int v = 0; v < 3; ++v)
    EXPECT_GE(count_colour(im, legend, category_colour(v)), static_cast<int>(opt.style.font_size))
        << "camera " << v;
  EXPECT_EQ(count_colour(im, legend, category_colour(3)), 0);
  EXPECT_GT(count_dark(im, legend), 3 * 60);  // the three names
  // Tick labels left of and under the plot.
  EXPECT_GT(count_dark(im, Rect{0, plot.y - 10, plot.x - 4, plot.height + 20}), 5 * 30);
  EXPECT_GT(count_dark(im, Rect{plot.x - 20, plot.y + plot.height + 6, plot.width + 40, 40}),
            5 * 20);
}

TEST(Timeline, PhasesAreShadedBehindTheLines) {
  const Index frames = 40;
  const std::vector<float> s = levels(frames, {0.1f, 0.5f, 0.9f});
  TimelineOptions opt;
  opt.phases = {{0, 9, "approach"}, {10, 29, "grasp"}, {30, 39, "retract"}};
  Rect plot;
  const Image im = through_png(render_inter_timeline(s, 3, opt, &plot));
  const int y = score_y(plot, 0.3);  // between lines, off the grid lines
  const Rgb first = im.pixel(frame_x(plot, 5, frames), y + 3);
  const Rgb second = im.pixel(frame_x(plot, 20, frames) + 3, y + 3);
  const Rgb third = im.pixel(frame_x(plot, 35, frames) + 3, y + 3);
  EXPECT_NE(first, kWhite);
  EXPECT_NE(second, kWhite);
  EXPECT_NE(first, second);
  EXPECT_NE(second, third);
  EXPECT_GT(luminance(first), 200);  // light: lines stay readable over them
  // The lines are drawn over the bands.
  EXPECT_EQ(im.pixel(frame_x(plot, 20, frames), score_y(plot, 0.5)), category_colour(1));
  // Labels sit above the plot.
  EXPECT_GT(count_dark(im, Rect{plot.x, plot.y - 30, plot.width, 30}), 3 * 40);

  TimelineOptions bad = opt;
  bad.phases = {{5, 40, "past the end"}};
  const std::string msg =
      message_of<bfa::InvalidArgument>([&] { render_inter_timeline(s, 3, bad); });
  EXPECT_NE(msg.find("past the end"), std::string::npos) << msg;
  bad.phases = {{7, 6, "backwards"}};
  EXPECT_THROW(render_inter_timeline(s, 3, bad), bfa::InvalidArgument);
}

TEST(Timeline, NonFiniteScoresBreakTheLine) {
  const Index frames = 30;
  std::vector<float> s = levels(frames, {0.25f, 0.75f});
  for (Index f = 10; f < 20; ++f) s[static_cast<std::size_t>(f * 2)] = std::nanf("");
  Rect plot;
  const Image im = through_png(render_inter_timeline(s.data(), frames, 2, {}, &plot));
  EXPECT_EQ(im.pixel(frame_x(plot, 5, frames), score_y(plot, 0.25)), category_colour(0));
  EXPECT_NE(im.pixel(frame_x(plot, 15, frames), score_y(plot, 0.25)), category_colour(0));
  EXPECT_EQ(im.pixel(frame_x(plot, 25, frames), score_y(plot, 0.25)), category_colour(0));
  EXPECT_EQ(im.pixel(frame_x(plot, 15, frames), score_y(plot, 0.75)), category_colour(1));
}

TEST(Timeline, HandlesOneFrameAndChecksShapes) {
  Rect plot;
  const std::vector<double> one = {0.5, 1.0};
  const Image im = through_png(render_inter_timeline(one.data(), 1, 2, {}, &plot));
  EXPECT_EQ(im.pixel(plot.x + (plot.width - 1) / 2, score_y(plot, 0.5)), category_colour(0));
  EXPECT_THROW(render_inter_timeline(std::vector<float>(7), 3), bfa::InvalidArgument);
  TimelineOptions names;
  names.camera_names = {"only one"};
  EXPECT_THROW(render_inter_timeline(std::vector<float>(6), 3, names), bfa::InvalidArgument);
  EXPECT_THROW(render_inter_timeline(static_cast<const float*>(nullptr), 2, 3),
               bfa::InvalidArgument);
}

// ---------------------------------------------------------------------------------------
// Compose

TEST(Compose, StacksLeftAlignedWithGaps) {
  const Image a(10, 4, Rgb{255, 0, 0});
  const Image b(6, 3, Rgb{0, 0, 255});
  const Image out = through_png(stack_vertical({a, Image(), b}, 2, kBlack));
  ASSERT_EQ(out.width, 10);
  ASSERT_EQ(out.height, 4 + 2 + 3);
  EXPECT_EQ(out.pixel(0, 0), (Rgb{255, 0, 0}));
  EXPECT_EQ(out.pixel(5, 4), kBlack);            // the gap
  EXPECT_EQ(out.pixel(0, 6), (Rgb{0, 0, 255}));  // left-aligned: columns 0..5
  EXPECT_EQ(out.pixel(5, 8), (Rgb{0, 0, 255}));
  EXPECT_EQ(out.pixel(6, 8), kBlack);  // beside the narrower picture
  EXPECT_TRUE(stack_vertical({}).empty());
  EXPECT_THROW(stack_vertical({a}, -1), bfa::InvalidArgument);
}

// A heatmap stacked over the overlay of the same layout (bfa viz select): every view's
// patches sit exactly above the same view's patches, with names of any length.
TEST(Compose, HeatmapAndOverlayColumnsLineUp) {
  const ViewLayout layout({{4, 4}, {6, 8}, {2, 3}});
  const Index n = layout.num_tokens();
  for (const std::vector<std::string>& names :
       {std::vector<std::string>{}, std::vector<std::string>{"a", "a much longer camera name", "w"}}) {
    HeatmapOptions h;
    h.cell = 10;
    h.title = "S_intra";
    h.view_names = names;
    OverlayOptions o;
    o.cell = 10;
    o.view_names = names;
    std::vector<Rect> top, bottom;
    const std::vector<Index> kept = {0, 5, 17, n - 1};
    const Figure a = heatmap_figure(layout, ramp(n).data(), static_cast<std::size_t>(n), {}, h, &top);
    const Figure b = kept_overlay_figure(layout, kept.data(), kept.size(), {}, o, &bottom);
    ASSERT_EQ(top.size(), bottom.size());
    for (std::size_t v = 0; v < top.size(); ++v) {
      EXPECT_EQ(top[v].x, bottom[v].x) << "view " << v;
      EXPECT_EQ(top[v].width, bottom[v].width) << "view " << v;
    }
    const int gap = 16;
    const Figure both = stack_figures({a, b}, gap);
    EXPECT_EQ(both.width(), std::max(a.width(), b.width()));
    EXPECT_EQ(both.height(), a.height() + gap + b.height());
    EXPECT_EQ(both.text_boxes().size(), a.text_boxes().size() + b.text_boxes().size());
    expect_boxes_inside_and_apart(both, "select");
    // The stacked pixels are the two figures' pixels, the lower one moved down.
    const Image im = through_png(both.rasterise());
    const Image lower = b.rasterise();
    for (std::size_t v = 0; v < bottom.size(); ++v) {
      const Rect& r = bottom[v];
      for (int y = r.y; y < r.y + r.height; y += 3)
        for (int x = r.x; x < r.x + r.width; x += 3)
          ASSERT_EQ(im.pixel(x, y + a.height() + gap), lower.pixel(x, y)) << x << ", " << y;
    }
  }
}

// ---------------------------------------------------------------------------------------
// A camera image registered with the encoder's resize

// A 160 x 120 camera image resized with padding into an 8 x 8 grid of 14-px patches
// (112 x 112): ratio 160/112, content 112 x 84, 14 rows of padding on top and bottom,
// i.e. exactly one patch row each. A red box at camera x [40, 60), y [20, 60) maps to
// encoder x [28, 42), y [28, 56): patch column 2, rows 2 and 3, which annotate labels.
TEST(Registration, APaddedImageLandsOnThePatchesItsBoxesLabel) {
  const bfa::Grid grid{8, 8};
  const bfa::PatchSize patch{14, 14};
  Image camera(160, 120, Rgb{40, 90, 200});
  fill_rect(camera, Rect{40, 20, 20, 40}, Rgb{230, 20, 20});
  const bfa::VectorX<float> labels = bfa::patch_labels_from_boxes(
      {bfa::Box{40, 20, 60, 60}}, grid, patch, bfa::ImageResize::with_pad(160, 120, 112, 112));
  const ImagePlacement pad = placement_for(bfa::ResizeMode::with_pad, 160, 120, grid, patch);
  EXPECT_DOUBLE_EQ(pad.x0, 0.0);
  EXPECT_DOUBLE_EQ(pad.x1, 8.0);
  EXPECT_DOUBLE_EQ(pad.y0, 1.0);
  EXPECT_DOUBLE_EQ(pad.y1, 7.0);

  const ViewLayout layout({grid});
  OverlayOptions o;
  o.cell = 16;
  o.outline_width = 0;
  o.pruned_brightness = 1.0;  // nothing dimmed: the image as it is
  o.placements = {pad};
  std::vector<Rect> rects;
  std::vector<Index> all(64);
  for (Index i = 0; i < 64; ++i) all[static_cast<std::size_t>(i)] = i;
  const Image im = through_png(render_kept_overlay(layout, all, {camera}, o, &rects));
  auto red = [](Rgb c) { return c.r > 180 && c.g < 80 && c.b < 80; };
  int labelled = 0;
  for (Index r = 0; r < 8; ++r)
    for (Index c = 0; c < 8; ++c) {
      const Rgb centre = centre_of_cell(im, rects[0], r, c, o.cell);
      const bool is_label = labels[r * 8 + c] > 0.5f;
      labelled += is_label;
      EXPECT_EQ(red(centre), is_label) << "patch (" << r << ", " << c << ")";
      if (r == 0 || r == 7) {
        EXPECT_EQ(centre, kBlack) << "padding row " << r;
      }
    }
  EXPECT_EQ(labelled, 2);
  EXPECT_TRUE(red(centre_of_cell(im, rects[0], 2, 2, o.cell)));
  EXPECT_TRUE(red(centre_of_cell(im, rects[0], 3, 2, o.cell)));

  // Stretched (plain), the same box covers encoder rows [18.7, 56): patch row 1 as well.
  const ImagePlacement plain = placement_for(bfa::ResizeMode::plain, 160, 120, grid, patch);
  EXPECT_DOUBLE_EQ(plain.y0, 0.0);
  EXPECT_DOUBLE_EQ(plain.y1, 8.0);
  o.placements = {plain};
  const Image stretched = through_png(render_kept_overlay(layout, all, {camera}, o, &rects));
  EXPECT_TRUE(red(centre_of_cell(stretched, rects[0], 1, 2, o.cell)));
  EXPECT_FALSE(red(centre_of_cell(im, rects[0], 1, 2, o.cell)));
  EXPECT_FALSE(red(centre_of_cell(stretched, rects[0], 0, 0, o.cell)));
  EXPECT_NE(centre_of_cell(stretched, rects[0], 0, 0, o.cell), kBlack);  // no padding

  // The heatmap places the image the same way: padding rows stay dark under the colour.
  HeatmapOptions h;
  h.cell = 16;
  h.placements = {pad};
  h.heat_opacity = 0.5;
  const std::vector<float> zeros(64, 1.0f);
  const Image heat = through_png(render_heatmap(layout, zeros, {camera}, h, &rects));
  const Rgb top = centre_of_cell(heat, rects[0], 0, 4, h.cell);
  EXPECT_NEAR(top.r, 0.5 * kViridisLast.r, 1.5);  // black under half the colour
  EXPECT_THROW(render_kept_overlay(layout, all, {camera}, [] {
                 OverlayOptions bad;
                 bad.placements = {ImagePlacement{}, ImagePlacement{}};
                 return bad;
               }()),
               bfa::InvalidArgument);
}

// ---------------------------------------------------------------------------------------
// Labels: none cut, none overlapping

TEST(Layout, TimelineLabelsFitAtAnyArmCountAndNameLength) {
  const Index frames = 131;
  std::vector<float> s = levels(frames, {0.2f, 0.5f, 0.8f});
  const std::vector<std::string> names = {"approach", "moving-while-grasping", "grasp", "lift",
                                          "a-phase-name-longer-than-its-band", "retract"};
  for (const int arms : {1, 2, 3}) {
    for (const int plot_w : {64, 200, 640}) {
      TimelineOptions opt;
      opt.title = "Inter-view scores, episode 0";
      opt.camera_names = {"left wrist camera", "head", "right wrist camera"};
      opt.plot_width = plot_w;
      opt.plot_height = plot_w == 64 ? 40 : 160;
      for (int a = 0; a < arms; ++a) {
        Index f = 3 * a;
        for (std::size_t i = 0; i < names.size() && f < frames; ++i) {
          const Index last = std::min<Index>(frames - 1, f + 4 + static_cast<Index>(i % 3) * 9);
          opt.phases.push_back({f, last, names[(i + a) % names.size()], "arm " + std::to_string(a)});
          f = last + 1 + a;
        }
      }
      const Figure fig = inter_timeline_figure(s.data(), frames, 3, opt);
      const std::string what =
          std::to_string(arms) + " arm(s), plot width " + std::to_string(plot_w);
      expect_boxes_inside_and_apart(fig, what);
      // Every label whole; every arm named; the title once.
      for (const Phase& p : opt.phases) EXPECT_NE(find_box(fig, p.label), nullptr) << p.label;
      for (int a = 0; a < arms; ++a)
        EXPECT_NE(find_box(fig, "arm " + std::to_string(a)), nullptr) << what;
      int titles = 0;
      for (const TextBox& b : fig.text_boxes()) titles += b.text == opt.title;
      EXPECT_EQ(titles, 1) << what;
      // The y-axis title is written upwards: taller than wide.
      const TextBox* y = find_box(fig, "S_inter");
      ASSERT_NE(y, nullptr);
      EXPECT_GT(y->height, y->width);
    }
  }
}

TEST(Layout, ViewFiguresKeepLabelsApartWithLongNames) {
  const ViewLayout layout({{2, 2}, {2, 2}, {3, 3}, {1, 1}});
  const Index n = layout.num_tokens();
  HeatmapOptions h;
  h.cell = 4;
  h.title = "a title wider than all the views together, twice over";
  h.view_names = {"left wrist", "a very long camera name indeed", "x", "head"};
  const Figure heat = heatmap_figure(layout, ramp(n).data(), static_cast<std::size_t>(n), {}, h);
  expect_boxes_inside_and_apart(heat, "heatmap");
  OverlayOptions o;
  o.cell = 4;
  o.title = h.title;
  o.view_names = h.view_names;
  const std::vector<Index> kept = {0, 4, 8, n - 1};
  const Figure over = kept_overlay_figure(layout, kept.data(), kept.size(), {}, o);
  expect_boxes_inside_and_apart(over, "overlay");
  // Larger text, same promise.
  h.style.font_size = 30;
  expect_boxes_inside_and_apart(
      heatmap_figure(layout, ramp(n).data(), static_cast<std::size_t>(n), {}, h), "heatmap 30px");
}

TEST(Files, AFigureAndAStackOfItRasteriseInSeveralThreadsAlike) {
  const ViewLayout layout = ViewLayout::uniform(2, 3, 4);
  const Figure f = heatmap_figure(layout, ramp(24).data(), 24);
  const Figure stack = stack_figures({f, f}, 4);
  const Image want = f.rasterise();
  const Image want_stack = stack.rasterise();
  std::vector<int> same(8, 0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 8; ++t)
    threads.emplace_back([&, t] {
      same[static_cast<std::size_t>(t)] =
          t % 2 ? same_pixels(stack.rasterise(), want_stack) : same_pixels(f.rasterise(), want);
    });
  for (std::thread& t : threads) t.join();
  for (int t = 0; t < 8; ++t) EXPECT_EQ(same[static_cast<std::size_t>(t)], 1) << "thread " << t;
}

// ---------------------------------------------------------------------------------------
// Files: PNG, SVG, PDF

TEST(Files, FormatsByNameAndExtension) {
  EXPECT_EQ(parse_file_format("svg"), FileFormat::svg);
  EXPECT_EQ(file_format_of("out/fig.PDF"), FileFormat::pdf);
  EXPECT_EQ(file_format_of("a.b/fig.png"), FileFormat::png);
  EXPECT_STREQ(file_format_name(FileFormat::svg), "svg");
  std::string msg = message_of<bfa::InvalidArgument>([] { file_format_of("fig.jpg"); });
  EXPECT_NE(msg.find("fig.jpg"), std::string::npos) << msg;
  EXPECT_THROW(file_format_of("dir.svg/fig"), bfa::InvalidArgument);
  EXPECT_THROW(parse_file_format("gif"), bfa::InvalidArgument);
  EXPECT_THROW(Figure().rasterise(), bfa::InvalidArgument);
}

TEST(Files, WritesPngSvgAndPdf) {
  const ViewLayout layout = ViewLayout::uniform(2, 3, 4);
  HeatmapOptions h;
  h.title = "S_intra <&> \"quoted\"";  // characters XML must escape
  h.view_names = {"left", "right"};
  const std::vector<Image> images = {Image(30, 20, Rgb{10, 200, 30}), Image()};
  const Figure f = heatmap_figure(layout, ramp(24).data(), 24, images, h);

  const std::string png = temp_path("figure.png");
  f.write(png);
  EXPECT_TRUE(same_pixels(read_png(png), f.rasterise()));

  const std::string svg = temp_path("figure.svg");
  f.write(svg);
  std::ifstream in(svg, std::ios::binary);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("<svg"), std::string::npos);
  EXPECT_NE(text.find("width=\"" + std::to_string(f.width())), std::string::npos);
  // A real XML parser reads it (Debian's python3, when there).
  if (std::filesystem::exists("/usr/bin/python3")) {
    const std::string cmd = "/usr/bin/python3 -c \"import sys, xml.etree.ElementTree as E; "
                            "r = E.parse(sys.argv[1]).getroot(); "
                            "sys.exit(0 if r.tag.endswith('svg') else 3)\" '" + svg + "'";
    EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
  }

  const std::vector<std::uint8_t> pdf = f.encode(FileFormat::pdf);
  ASSERT_GT(pdf.size(), 100u);
  EXPECT_EQ(std::string(pdf.begin(), pdf.begin() + 5), "%PDF-");
  const std::string tail(pdf.end() - 8, pdf.end());
  EXPECT_NE(tail.find("%%EOF"), std::string::npos);
  f.write(temp_path("figure.out"), FileFormat::pdf);  // the format given, any name
  EXPECT_THROW(f.write(temp_path("figure.gif")), bfa::InvalidArgument);
}

}  // namespace
