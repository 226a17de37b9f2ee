#include "bfa/viz.hpp"

#include "bfa/io/file.hpp"

#include <png.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>

namespace bfa::viz {
namespace {

// ---------------------------------------------------------------------------------------
// Sizes and checks

std::size_t checked_pixels(long long width, long long height, const char* what) {
  BFA_CHECK(width >= 0 && height >= 0, what, " has a negative size (", width, " x ", height, ")");
  // Checked in two steps so the product itself cannot overflow.
  BFA_CHECK(
      width <= static_cast<long long>(kMaxImagePixels) &&
          height <= static_cast<long long>(kMaxImagePixels) &&
          static_cast<std::size_t>(width) * static_cast<std::size_t>(height) <= kMaxImagePixels,
      what, " would be ", width, " x ", height, " pixels but the limit is ", kMaxImagePixels,
      " pixels");
  return static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
}

void check_image(const Image& image, const char* what) {
  const std::size_t pixels = checked_pixels(image.width, image.height, what);
  BFA_CHECK(image.rgb.size() == 3 * pixels, what, " is ", image.width, " x ", image.height,
            " and needs ", 3 * pixels, " bytes of RGB but holds ", image.rgb.size());
}

void check_style(const FigureStyle& style) {
  BFA_CHECK(style.text_scale >= 1 && style.text_scale <= 16, "style.text_scale is ",
            style.text_scale, " but must be in [1, 16]");
  BFA_CHECK(style.margin >= 0 && style.margin <= 1024, "style.margin is ", style.margin,
            " but must be in [0, 1024]");
  BFA_CHECK(style.gap >= 0 && style.gap <= 1024, "style.gap is ", style.gap,
            " but must be in [0, 1024]");
}

void check_cell(int cell) {
  BFA_CHECK(cell >= 1 && cell <= 512, "cell is ", cell, " pixels but must be in [1, 512]");
}

void check_layout(const ViewLayout& layout) {
  BFA_CHECK(layout.num_views() >= 1, "the layout has no view (V=0)");
}

void check_names(const std::vector<std::string>& names, Index views, const char* what) {
  BFA_CHECK(names.empty() || static_cast<Index>(names.size()) == views, what, " has ", names.size(),
            " entries but there are ", views, " views (give none or one each)");
}

void check_images(const std::vector<Image>& images, Index views) {
  BFA_CHECK(images.empty() || static_cast<Index>(images.size()) == views, "images has ",
            images.size(), " entries but the layout has V=", views,
            " views (give none or one each)");
  for (const Image& image : images) check_image(image, "a camera image");
}

std::string name_of(const std::vector<std::string>& names, Index v) {
  return names.empty() ? detail::concat("view ", v) : names[static_cast<std::size_t>(v)];
}

/// Pixel size of view v's patch block, checked before any int arithmetic on it.
Rect panel_size(const ViewLayout& layout, Index v, int cell) {
  const Grid& g = layout.grid(v);
  const Index w = g.cols * cell;
  const Index h = g.rows * cell;
  BFA_CHECK(w <= 32768 && h <= 32768, "view ", v, " (grid ", g.rows, "x", g.cols,
            ") at cell=", cell, " would be ", w, " x ", h,
            " pixels but a view is at most 32768 on a side");
  return Rect{0, 0, static_cast<int>(w), static_cast<int>(h)};
}

// ---------------------------------------------------------------------------------------
// Pixels

std::uint8_t to_byte(double v) noexcept {
  return static_cast<std::uint8_t>(std::clamp(std::lround(v), 0L, 255L));
}

Rgb mix(Rgb a, Rgb b, double t) noexcept {
  return Rgb{to_byte(a.r + (b.r - a.r) * t), to_byte(a.g + (b.g - a.g) * t),
             to_byte(a.b + (b.b - a.b) * t)};
}

Rgb scaled(Rgb c, double k) noexcept {
  return Rgb{to_byte(c.r * k), to_byte(c.g * k), to_byte(c.b * k)};
}

Rect intersect(const Rect& a, const Rect& b) noexcept {
  const int x0 = std::max(a.x, b.x);
  const int y0 = std::max(a.y, b.y);
  const int x1 = std::min(a.x + a.width, b.x + b.width);
  const int y1 = std::min(a.y + a.height, b.y + b.height);
  return Rect{x0, y0, std::max(0, x1 - x0), std::max(0, y1 - y0)};
}

Rect bounds(const Image& image) noexcept {
  return Rect{0, 0, image.width, image.height};
}

void fill_clipped(Image& image, const Rect& rect, Rgb colour, const Rect& clip) noexcept {
  const Rect r = intersect(intersect(rect, clip), bounds(image));
  for (int y = r.y; y < r.y + r.height; ++y)
    for (int x = r.x; x < r.x + r.width; ++x) image.set_pixel(x, y, colour);
}

/// A 1-px frame just outside `inner`.
void frame_around(Image& image, const Rect& inner, Rgb colour) noexcept {
  const Rect o{inner.x - 1, inner.y - 1, inner.width + 2, inner.height + 2};
  fill_rect(image, Rect{o.x, o.y, o.width, 1}, colour);
  fill_rect(image, Rect{o.x, o.y + o.height - 1, o.width, 1}, colour);
  fill_rect(image, Rect{o.x, o.y, 1, o.height}, colour);
  fill_rect(image, Rect{o.x + o.width - 1, o.y, 1, o.height}, colour);
}

/// Copies `src` with its top-left corner at (x, y), clipped.
void blit(Image& dst, const Image& src, int x, int y) noexcept {
  const Rect r = intersect(Rect{x, y, src.width, src.height}, bounds(dst));
  for (int yy = r.y; yy < r.y + r.height; ++yy) {
    const std::uint8_t* from =
        src.rgb.data() + 3 * (static_cast<std::size_t>(yy - y) * src.width + (r.x - x));
    std::uint8_t* to = dst.rgb.data() + 3 * (static_cast<std::size_t>(yy) * dst.width + r.x);
    std::memcpy(to, from, 3 * static_cast<std::size_t>(r.width));
  }
}

/// A segment `width` px thick between pixel centres, rasterised without anti-aliasing
/// (every pixel within width/2 of the segment), so the line keeps its exact colour.
void draw_segment(Image& image, double x0, double y0, double x1, double y1, int width, Rgb colour,
                  const Rect& clip) noexcept {
  const double radius = 0.5 * width;
  const int pad = static_cast<int>(std::ceil(radius));
  const Rect box{static_cast<int>(std::floor(std::min(x0, x1))) - pad,
                 static_cast<int>(std::floor(std::min(y0, y1))) - pad,
                 static_cast<int>(std::ceil(std::abs(x1 - x0))) + 2 * pad + 2,
                 static_cast<int>(std::ceil(std::abs(y1 - y0))) + 2 * pad + 2};
  const Rect r = intersect(intersect(box, clip), bounds(image));
  const double dx = x1 - x0;
  const double dy = y1 - y0;
  const double len2 = dx * dx + dy * dy;
  for (int y = r.y; y < r.y + r.height; ++y)
    for (int x = r.x; x < r.x + r.width; ++x) {
      double t = len2 > 0 ? ((x - x0) * dx + (y - y0) * dy) / len2 : 0.0;
      t = std::clamp(t, 0.0, 1.0);
      const double ex = x - (x0 + t * dx);
      const double ey = y - (y0 + t * dy);
      if (ex * ex + ey * ey <= radius * radius) image.set_pixel(x, y, colour);
    }
}

// ---------------------------------------------------------------------------------------
// Font: printable ASCII, 5 columns x 9 rows per glyph (rows 0-6 above the baseline, 7-8
// descenders), one byte per row, bit 4 the leftmost column.

constexpr std::uint8_t kFont[95][9] = {
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // space
    {0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x04, 0x00, 0x00},  // !
    {0x0A, 0x0A, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // "
    {0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A, 0x00, 0x00},  // #
    {0x04, 0x0F, 0x14, 0x0E, 0x05, 0x1E, 0x04, 0x00, 0x00},  // $
    {0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03, 0x00, 0x00},  // %
    {0x0C, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0D, 0x00, 0x00},  // &
    {0x04, 0x04, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // '
    {0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02, 0x00, 0x00},  // (
    {0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08, 0x00, 0x00},  // )
    {0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00, 0x00, 0x00},  // *
    {0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00, 0x00, 0x00},  // +
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C, 0x04, 0x08},  // ,
    {0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00, 0x00, 0x00},  // -
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C, 0x00, 0x00},  // .
    {0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10, 0x00, 0x00},  // /
    {0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E, 0x00, 0x00},  // 0
    {0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00, 0x00},  // 1
    {0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F, 0x00, 0x00},  // 2
    {0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E, 0x00, 0x00},  // 3
    {0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02, 0x00, 0x00},  // 4
    {0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E, 0x00, 0x00},  // 5
    {0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E, 0x00, 0x00},  // 6
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08, 0x00, 0x00},  // 7
    {0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E, 0x00, 0x00},  // 8
    {0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C, 0x00, 0x00},  // 9
    {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00, 0x00, 0x00},  // :
    {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x04, 0x08, 0x00},  // ;
    {0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02, 0x00, 0x00},  // <
    {0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00, 0x00, 0x00},  // =
    {0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08, 0x00, 0x00},  // >
    {0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04, 0x00, 0x00},  // ?
    {0x0E, 0x11, 0x17, 0x15, 0x17, 0x10, 0x0F, 0x00, 0x00},  // @
    {0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11, 0x00, 0x00},  // A
    {0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E, 0x00, 0x00},  // B
    {0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E, 0x00, 0x00},  // C
    {0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C, 0x00, 0x00},  // D
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F, 0x00, 0x00},  // E
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10, 0x00, 0x00},  // F
    {0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F, 0x00, 0x00},  // G
    {0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11, 0x00, 0x00},  // H
    {0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00, 0x00},  // I
    {0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C, 0x00, 0x00},  // J
    {0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11, 0x00, 0x00},  // K
    {0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F, 0x00, 0x00},  // L
    {0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11, 0x00, 0x00},  // M
    {0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11, 0x00, 0x00},  // N
    {0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E, 0x00, 0x00},  // O
    {0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10, 0x00, 0x00},  // P
    {0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D, 0x00, 0x00},  // Q
    {0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11, 0x00, 0x00},  // R
    {0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E, 0x00, 0x00},  // S
    {0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x00},  // T
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E, 0x00, 0x00},  // U
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04, 0x00, 0x00},  // V
    {0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A, 0x00, 0x00},  // W
    {0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11, 0x00, 0x00},  // X
    {0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04, 0x00, 0x00},  // Y
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F, 0x00, 0x00},  // Z
    {0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E, 0x00, 0x00},  // [
    {0x10, 0x10, 0x08, 0x04, 0x02, 0x01, 0x01, 0x00, 0x00},  // backslash
    {0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E, 0x00, 0x00},  // ]
    {0x04, 0x0A, 0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // ^
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F, 0x00},  // _
    {0x08, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // `
    {0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F, 0x00, 0x00},  // a
    {0x10, 0x10, 0x1E, 0x11, 0x11, 0x11, 0x1E, 0x00, 0x00},  // b
    {0x00, 0x00, 0x0F, 0x10, 0x10, 0x10, 0x0F, 0x00, 0x00},  // c
    {0x01, 0x01, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x00, 0x00},  // d
    {0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E, 0x00, 0x00},  // e
    {0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08, 0x00, 0x00},  // f
    {0x00, 0x00, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x0E},  // g
    {0x10, 0x10, 0x1E, 0x11, 0x11, 0x11, 0x11, 0x00, 0x00},  // h
    {0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E, 0x00, 0x00},  // i
    {0x02, 0x00, 0x06, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C},  // j
    {0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12, 0x00, 0x00},  // k
    {0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00, 0x00},  // l
    {0x00, 0x00, 0x1A, 0x15, 0x15, 0x15, 0x15, 0x00, 0x00},  // m
    {0x00, 0x00, 0x1E, 0x11, 0x11, 0x11, 0x11, 0x00, 0x00},  // n
    {0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E, 0x00, 0x00},  // o
    {0x00, 0x00, 0x1E, 0x11, 0x11, 0x11, 0x1E, 0x10, 0x10},  // p
    {0x00, 0x00, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x01},  // q
    {0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10, 0x00, 0x00},  // r
    {0x00, 0x00, 0x0F, 0x10, 0x0E, 0x01, 0x1E, 0x00, 0x00},  // s
    {0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06, 0x00, 0x00},  // t
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D, 0x00, 0x00},  // u
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04, 0x00, 0x00},  // v
    {0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A, 0x00, 0x00},  // w
    {0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00, 0x00},  // x
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x0E},  // y
    {0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F, 0x00, 0x00},  // z
    {0x03, 0x04, 0x04, 0x08, 0x04, 0x04, 0x03, 0x00, 0x00},  // {
    {0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x00},  // |
    {0x18, 0x04, 0x04, 0x02, 0x04, 0x04, 0x18, 0x00, 0x00},  // }
    {0x00, 0x00, 0x08, 0x15, 0x02, 0x00, 0x00, 0x00, 0x00},  // ~
};
// Drawn for any character without a glyph.
constexpr std::uint8_t kMissingGlyph[9] = {0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F, 0x00, 0x00};

/// Calls f(rows, column, line) for each character; a UTF-8 sequence counts as one.
template <class F>
void for_each_glyph(const std::string& text, F&& f) {
  int column = 0;
  int line = 0;
  std::size_t i = 0;
  while (i < text.size()) {
    const auto c = static_cast<unsigned char>(text[i++]);
    if (c == '\n') {
      ++line;
      column = 0;
      continue;
    }
    const std::uint8_t* rows = kMissingGlyph;
    if (c >= 32 && c < 127) {
      rows = kFont[c - 32];
    } else {
      while (i < text.size() && (static_cast<unsigned char>(text[i]) & 0xC0) == 0x80) ++i;
    }
    f(rows, column, line);
    ++column;
  }
}

void draw_text_clipped(Image& image, int x, int y, const std::string& text, Rgb colour, int scale,
                       const Rect& clip) {
  BFA_CHECK(scale >= 1, "text scale is ", scale, " but must be >= 1");
  for_each_glyph(text, [&](const std::uint8_t* rows, int column, int line) {
    const int gx = x + column * kGlyphAdvance * scale;
    const int gy = y + line * kLinePitch * scale;
    for (int r = 0; r < kGlyphHeight; ++r)
      for (int c = 0; c < kGlyphWidth; ++c)
        if (rows[r] & (0x10 >> c))
          fill_clipped(image, Rect{gx + c * scale, gy + r * scale, scale, scale}, colour, clip);
  });
}

/// Height of a label row: one line of text.
int line_height(const FigureStyle& style) noexcept {
  return kGlyphHeight * style.text_scale;
}

/// The capitals' height, used to centre a label on a tick.
int cap_height(const FigureStyle& style) noexcept {
  return 7 * style.text_scale;
}

/// Keeps the leading characters of a one-line label that fit in `width` pixels.
std::string fit_label(const std::string& label, int width, int scale) {
  std::string out;
  for (std::size_t i = 0; i < label.size();) {
    std::size_t j = i + 1;
    while (j < label.size() && (static_cast<unsigned char>(label[j]) & 0xC0) == 0x80) ++j;
    const std::string longer = out + label.substr(i, j - i);
    if (text_width(longer, scale) > width) break;
    out = longer;
    i = j;
  }
  return out;
}

/// A tick label: decimals follow the span of the axis, so 0..1 reads "0.00 0.50 1.00" and
/// a SAW sum in the hundreds reads "0 250 500".
std::string format_value(double v, double span) {
  char buf[48];
  if (std::abs(v) >= 1e6 || (span > 0 && span < 1e-6)) {
    std::snprintf(buf, sizeof buf, "%.3g", v);
  } else {
    int decimals = 2;
    if (span > 0) decimals = std::clamp(2 - static_cast<int>(std::floor(std::log10(span))), 0, 6);
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  }
  std::string s = buf;
  // "-0.00" is a rounding artefact of a tiny negative; show it as zero.
  if (s[0] == '-' && s.find_first_not_of("-0.") == std::string::npos) s.erase(0, 1);
  return s;
}

// ---------------------------------------------------------------------------------------
// Resizing helpers

/// For each output index, the source indices it covers and their weights (sum 1).
struct Taps {
  std::vector<int> begin;  // into index/weight, size out + 1
  std::vector<int> index;
  std::vector<double> weight;
};

Taps area_taps(int in, int out) {
  Taps t;
  t.begin.reserve(static_cast<std::size_t>(out) + 1);
  const double step = static_cast<double>(in) / out;
  for (int o = 0; o < out; ++o) {
    t.begin.push_back(static_cast<int>(t.index.size()));
    const double a = o * step;
    const double b = (o + 1 == out) ? in : (o + 1) * step;
    const int first = static_cast<int>(std::floor(a));
    const int last = std::min(in - 1, static_cast<int>(std::ceil(b)) - 1);
    for (int i = first; i <= last; ++i) {
      const double cover = std::min<double>(b, i + 1) - std::max<double>(a, i);
      if (cover <= 0) continue;
      t.index.push_back(i);
      t.weight.push_back(cover / (b - a));
    }
  }
  t.begin.push_back(static_cast<int>(t.index.size()));
  return t;
}

Taps bilinear_taps(int in, int out) {
  Taps t;
  const double step = static_cast<double>(in) / out;
  for (int o = 0; o < out; ++o) {
    t.begin.push_back(static_cast<int>(t.index.size()));
    const double s = std::clamp((o + 0.5) * step - 0.5, 0.0, static_cast<double>(in - 1));
    const int i0 = static_cast<int>(std::floor(s));
    const int i1 = std::min(i0 + 1, in - 1);
    const double f = s - i0;
    t.index.push_back(i0);
    t.weight.push_back(1.0 - f);
    if (i1 != i0 && f > 0) {
      t.index.push_back(i1);
      t.weight.push_back(f);
    }
  }
  t.begin.push_back(static_cast<int>(t.index.size()));
  return t;
}

/// Chooses area when shrinking (it averages every source pixel) and bilinear otherwise.
Image fit_to(const Image& image, int width, int height) {
  if (image.width == width && image.height == height) return image;
  const bool shrinks = width < image.width || height < image.height;
  return resize(image, width, height, shrinks ? ResizeFilter::area : ResizeFilter::bilinear);
}

// ---------------------------------------------------------------------------------------
// Files

// Refuses files far larger than any PNG of kMaxImagePixels could be, before reading them.
constexpr std::size_t kMaxPngFileBytes = std::size_t{1} << 30;

constexpr Rgb kNonFinite{128, 128, 128};
constexpr Rgb kGridLight{228, 228, 228};

}  // namespace

// ---------------------------------------------------------------------------------------
// Image

Image::Image(int w, int h, Rgb fill) : width(w), height(h) {
  const std::size_t pixels = checked_pixels(w, h, "an image");
  rgb.resize(3 * pixels);
  for (std::size_t i = 0; i < pixels; ++i) {
    rgb[3 * i] = fill.r;
    rgb[3 * i + 1] = fill.g;
    rgb[3 * i + 2] = fill.b;
  }
}

Image::Image(int w, int h, std::vector<std::uint8_t> data)
    : width(w), height(h), rgb(std::move(data)) {
  check_image(*this, "an image");
}

// ---------------------------------------------------------------------------------------
// PNG through libpng's simplified API: it does every conversion (palette, gray, alpha,
// 16-bit, interlace) and reports errors in png_image::message instead of longjmp-ing
// through our frames.

std::vector<std::uint8_t> encode_png(const Image& image) {
  check_image(image, "the image to encode");
  BFA_CHECK(!image.empty(), "cannot encode an empty image (", image.width, " x ", image.height,
            "): a PNG is at least 1 x 1");
  png_image png;
  std::memset(&png, 0, sizeof png);
  png.version = PNG_IMAGE_VERSION;
  png.width = static_cast<png_uint_32>(image.width);
  png.height = static_cast<png_uint_32>(image.height);
  png.format = PNG_FORMAT_RGB;
  png_alloc_size_t size = 0;
  if (!png_image_write_get_memory_size(png, size, 0, image.rgb.data(), 0, nullptr))
    detail::fail<IoError>(detail::concat("libpng could not encode a ", image.width, " x ",
                                         image.height, " image: ", png.message));
  std::vector<std::uint8_t> bytes(size);
  if (!png_image_write_to_memory(&png, bytes.data(), &size, 0, image.rgb.data(), 0, nullptr))
    detail::fail<IoError>(detail::concat("libpng could not encode a ", image.width, " x ",
                                         image.height, " image: ", png.message));
  bytes.resize(size);
  return bytes;
}

void write_png(const std::string& path, const Image& image) {
  io::write_file_atomically(path, encode_png(image));
}

Image decode_png(const std::uint8_t* data, std::size_t size, const std::string& name) {
  BFA_CHECK(data != nullptr || size == 0, name, ": a null buffer of ", size, " bytes");
  BFA_CHECK_AS(FormatError, size >= 8, name, ": ", size,
               " bytes is too short for a PNG (its signature alone is 8 bytes)");
  BFA_CHECK_AS(FormatError, png_sig_cmp(data, 0, 8) == 0, name,
               ": not a PNG file (the first 8 bytes are not the PNG signature)");
  png_image png;
  std::memset(&png, 0, sizeof png);
  png.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&png, data, size)) {
    const std::string why = png.message;
    png_image_free(&png);
    detail::fail<FormatError>(detail::concat(name, ": not a readable PNG (libpng: ", why, ")"));
  }
  // Frees libpng's state on every exit below; a second free after finish_read is a no-op.
  struct Release {
    png_image* png;
    ~Release() { png_image_free(png); }
  } release{&png};
  const std::size_t pixels = static_cast<std::size_t>(png.width) * png.height;
  if (png.width == 0 || png.height == 0 || png.width > kMaxImagePixels ||
      png.height > kMaxImagePixels || pixels > kMaxImagePixels)
    detail::fail<FormatError>(detail::concat(name, ": declares a ", png.width, " x ", png.height,
                                             " picture but the limit is ", kMaxImagePixels,
                                             " pixels"));
  png.format = PNG_FORMAT_RGB;
  Image image(static_cast<int>(png.width), static_cast<int>(png.height));
  png_color white{255, 255, 255};
  if (!png_image_finish_read(&png, &white, image.rgb.data(), 0, nullptr))
    detail::fail<FormatError>(
        detail::concat(name, ": corrupt or truncated PNG (libpng: ", png.message, ")"));
  return image;
}

Image read_png(const std::string& path) {
  // Refused before reading: a FIFO or device (no blocking), and a file too large for a
  // PNG of at most kMaxImagePixels.
  const std::vector<std::uint8_t> bytes = io::read_regular_file(path, "PNG file", kMaxPngFileBytes);
  return decode_png(bytes.data(), bytes.size(), path);
}

// ---------------------------------------------------------------------------------------
// Resizing (separable: rows first, then columns, in double)

Image resize(const Image& image, int width, int height, ResizeFilter filter) {
  check_image(image, "the image to resize");
  BFA_CHECK(!image.empty(), "cannot resize an empty image (", image.width, " x ", image.height,
            ")");
  BFA_CHECK(width >= 1 && height >= 1, "resize target is ", width, " x ", height,
            " but both sides must be >= 1");
  Image out(width, height);
  const Taps tx = filter == ResizeFilter::area ? area_taps(image.width, width)
                                               : bilinear_taps(image.width, width);
  const Taps ty = filter == ResizeFilter::area ? area_taps(image.height, height)
                                               : bilinear_taps(image.height, height);
  std::vector<double> rows(static_cast<std::size_t>(image.height) * width * 3);
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < width; ++x) {
      double acc[3] = {0, 0, 0};
      for (int k = tx.begin[x]; k < tx.begin[x + 1]; ++k) {
        const std::uint8_t* p =
            image.rgb.data() + 3 * (static_cast<std::size_t>(y) * image.width + tx.index[k]);
        for (int ch = 0; ch < 3; ++ch) acc[ch] += tx.weight[k] * p[ch];
      }
      double* q = rows.data() + 3 * (static_cast<std::size_t>(y) * width + x);
      for (int ch = 0; ch < 3; ++ch) q[ch] = acc[ch];
    }
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      double acc[3] = {0, 0, 0};
      for (int k = ty.begin[y]; k < ty.begin[y + 1]; ++k) {
        const double* q = rows.data() + 3 * (static_cast<std::size_t>(ty.index[k]) * width + x);
        for (int ch = 0; ch < 3; ++ch) acc[ch] += ty.weight[k] * q[ch];
      }
      out.set_pixel(x, y, Rgb{to_byte(acc[0]), to_byte(acc[1]), to_byte(acc[2])});
    }
  return out;
}

// ---------------------------------------------------------------------------------------
// Colours

Rgb viridis(double t) noexcept {
  // The published viridis at t = 0, 0.1, ..., 1 (sRGB). Between control points the map
  // is close enough to a straight line that linear interpolation stays within a few
  // levels of the 256-entry table.
  static constexpr Rgb kStops[11] = {
      {68, 1, 84},    {72, 36, 117},  {65, 68, 135},  {53, 95, 141},
      {42, 120, 142}, {33, 145, 140}, {34, 168, 132}, {68, 191, 112},
      {122, 209, 81}, {189, 223, 38}, {253, 231, 37},
  };
  static_assert(kStops[0] == kViridisFirst && kStops[10] == kViridisLast);
  if (!(t > 0.0)) return kViridisFirst;  // also NaN
  if (t >= 1.0) return kViridisLast;
  const double u = t * 10.0;
  const int i = std::min(static_cast<int>(u), 9);
  return mix(kStops[i], kStops[i + 1], u - i);
}

Rgb category_colour(int i) noexcept {
  // Okabe-Ito's colour-blind-safe hues, less its yellow (unreadable on white), then two
  // neutral-ish extras.
  static constexpr Rgb kPalette[kCategoryColours] = {
      {0, 114, 178}, {213, 94, 0},   {0, 158, 115}, {204, 121, 167},
      {230, 159, 0}, {86, 180, 233}, {140, 90, 40}, {110, 110, 110},
  };
  const int k = ((i % kCategoryColours) + kCategoryColours) % kCategoryColours;
  return kPalette[k];
}

// ---------------------------------------------------------------------------------------
// Text

int text_width(const std::string& text, int scale) noexcept {
  std::vector<int> columns(1, 0);
  for_each_glyph(text, [&](const std::uint8_t*, int column, int line) {
    if (static_cast<std::size_t>(line) >= columns.size()) columns.resize(line + 1, 0);
    columns[static_cast<std::size_t>(line)] = column + 1;
  });
  const int widest = *std::max_element(columns.begin(), columns.end());
  // The last glyph of a line has no spacing column after it.
  return widest == 0 ? 0 : (widest * kGlyphAdvance - 1) * scale;
}

int text_height(const std::string& text, int scale) noexcept {
  if (text.empty()) return 0;
  const auto lines = 1 + static_cast<int>(std::count(text.begin(), text.end(), '\n'));
  return (kGlyphHeight + (lines - 1) * kLinePitch) * scale;
}

void draw_text(Image& image, int x, int y, const std::string& text, Rgb colour, int scale) {
  draw_text_clipped(image, x, y, text, colour, scale, bounds(image));
}

void fill_rect(Image& image, const Rect& rect, Rgb colour) noexcept {
  fill_clipped(image, rect, colour, bounds(image));
}

// ---------------------------------------------------------------------------------------
// Heatmap

namespace {

template <class T>
Image heatmap_impl(const ViewLayout& layout, const T* values, std::size_t count,
                   const std::vector<Image>& images, const HeatmapOptions& opt,
                   std::vector<Rect>* view_rects) {
  check_layout(layout);
  check_style(opt.style);
  check_cell(opt.cell);
  BFA_CHECK(opt.heat_opacity >= 0.0 && opt.heat_opacity <= 1.0, "heat_opacity is ",
            opt.heat_opacity, " but must be in [0, 1]");
  const Index views = layout.num_views();
  const Index n = layout.num_tokens();
  BFA_CHECK(static_cast<Index>(count) == n, "heatmap values have ", count,
            " entries but the layout has N=", n, " tokens");
  BFA_CHECK(values != nullptr, "heatmap values are a null pointer with N=", n);
  check_names(opt.view_names, views, "view_names");
  check_images(images, views);

  double lo = 0.0;
  double hi = 1.0;
  if (opt.range == ValueRange::data) {
    bool any = false;
    for (std::size_t i = 0; i < count; ++i) {
      const double v = static_cast<double>(values[i]);
      if (!std::isfinite(v)) continue;
      lo = any ? std::min(lo, v) : v;
      hi = any ? std::max(hi, v) : v;
      any = true;
    }
    if (!any) {
      lo = 0.0;
      hi = 1.0;
    } else if (hi == lo) {
      // A constant field: centre it, so it reads as "this value" rather than an extreme.
      lo -= 0.5;
      hi += 0.5;
    }
  }

  const FigureStyle& st = opt.style;
  const int s = st.text_scale;
  const int line = line_height(st);
  const int cap = cap_height(st);

  std::vector<Rect> panels(static_cast<std::size_t>(views));
  std::vector<std::string> names(static_cast<std::size_t>(views));
  int x = st.margin;
  int max_h = 0;
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    names[k] = name_of(opt.view_names, v);
    panels[k] = panel_size(layout, v, opt.cell);
    panels[k].x = x;
    // A name wider than its view keeps a gap's room, so neighbouring names stay apart.
    x += std::max(panels[k].width, text_width(names[k], s) + st.gap) + st.gap;
    max_h = std::max(max_h, panels[k].height);
  }
  const int views_right = x - st.gap;
  const int title_h = opt.title.empty() ? 0 : text_height(opt.title, s) + 2 * st.gap;
  const int names_y = st.margin + title_h;
  const int panel_y = names_y + line + st.gap;
  for (Rect& p : panels) p.y = panel_y;

  // Legend: a vertical bar as tall as the views (at least room for its three labels).
  const int bar_x = views_right + 2 * st.gap;
  const int bar_w = 8 * s;
  const int bar_h = std::max(max_h, 3 * line + 2 * st.gap);
  const int tick = 2 * s;
  const int label_x = bar_x + bar_w + 1 + tick + s;
  const std::string labels[3] = {format_value(hi, hi - lo), format_value(0.5 * (lo + hi), hi - lo),
                                 format_value(lo, hi - lo)};
  const int tick_y[3] = {panel_y, panel_y + (bar_h - 1) / 2, panel_y + bar_h - 1};
  int label_w = 0;
  for (const std::string& l : labels) label_w = std::max(label_w, text_width(l, s));

  const int width =
      std::max(label_x + label_w + st.margin, 2 * st.margin + text_width(opt.title, s));
  // The bar's frame and the bottom label (centred on its tick) may reach into the margin
  // but not past the picture's edge.
  const int height = std::max(panel_y + std::max(max_h, bar_h) + std::max(st.margin, 1),
                              tick_y[2] - cap / 2 + cap + s);
  Image out(width, height, st.background);

  if (!opt.title.empty()) draw_text(out, st.margin, st.margin, opt.title, st.foreground, s);
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    const Rect& p = panels[k];
    draw_text(out, p.x, names_y, names[k], st.foreground, s);
    const bool has_image = !images.empty() && !images[k].empty();
    const Image camera = has_image ? fit_to(images[k], p.width, p.height) : Image();
    const Grid& g = layout.grid(v);
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) {
        const double value = static_cast<double>(values[layout.global(v, r, c)]);
        const Rgb colour = std::isfinite(value) ? viridis((value - lo) / (hi - lo)) : kNonFinite;
        const int cx = static_cast<int>(c) * opt.cell;
        const int cy = static_cast<int>(r) * opt.cell;
        if (!has_image) {
          fill_rect(out, Rect{p.x + cx, p.y + cy, opt.cell, opt.cell}, colour);
          continue;
        }
        for (int yy = cy; yy < cy + opt.cell; ++yy)
          for (int xx = cx; xx < cx + opt.cell; ++xx)
            out.set_pixel(p.x + xx, p.y + yy, mix(camera.pixel(xx, yy), colour, opt.heat_opacity));
      }
  }

  for (int yy = 0; yy < bar_h; ++yy) {
    const double t = bar_h == 1 ? 1.0 : 1.0 - static_cast<double>(yy) / (bar_h - 1);
    fill_rect(out, Rect{bar_x, panel_y + yy, bar_w, 1}, viridis(t));
  }
  frame_around(out, Rect{bar_x, panel_y, bar_w, bar_h}, st.foreground);
  for (int i = 0; i < 3; ++i) {
    fill_rect(out, Rect{bar_x + bar_w + 1, tick_y[i], tick, std::max(1, s / 2)}, st.foreground);
    draw_text(out, label_x, tick_y[i] - cap / 2, labels[i], st.foreground, s);
  }

  if (view_rects) *view_rects = panels;
  return out;
}

}  // namespace

Image render_heatmap(const ViewLayout& layout, const float* values, std::size_t count,
                     const std::vector<Image>& images, const HeatmapOptions& options,
                     std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects);
}

Image render_heatmap(const ViewLayout& layout, const double* values, std::size_t count,
                     const std::vector<Image>& images, const HeatmapOptions& options,
                     std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects);
}

// ---------------------------------------------------------------------------------------
// Kept-token overlay

Image render_kept_overlay(const ViewLayout& layout, const Index* kept, std::size_t count,
                          const std::vector<Image>& images, const OverlayOptions& opt,
                          std::vector<Rect>* view_rects) {
  check_layout(layout);
  check_style(opt.style);
  check_cell(opt.cell);
  BFA_CHECK(opt.pruned_brightness >= 0.0 && opt.pruned_brightness <= 1.0, "pruned_brightness is ",
            opt.pruned_brightness, " but must be in [0, 1]");
  BFA_CHECK(opt.outline_width >= 0 && opt.outline_width <= 16, "outline_width is ",
            opt.outline_width, " but must be in [0, 16]");
  const Index views = layout.num_views();
  const Index n = layout.num_tokens();
  BFA_CHECK(kept != nullptr || count == 0, "kept is a null pointer with ", count, " entries");
  check_names(opt.view_names, views, "view_names");
  check_images(images, views);

  std::vector<char> is_kept(static_cast<std::size_t>(n), 0);
  std::vector<Index> per_view(static_cast<std::size_t>(views), 0);
  for (std::size_t i = 0; i < count; ++i) {
    const Index g = kept[i];
    BFA_CHECK(g >= 0 && g < n, "kept[", i, "]=", g, " is outside [0, N=", n, ")");
    BFA_CHECK(i == 0 || g > kept[i - 1], "kept[", i, "]=", g, " does not exceed kept[", i - 1,
              "]=", (i == 0 ? 0 : kept[i - 1]), " (kept must be strictly ascending)");
    is_kept[static_cast<std::size_t>(g)] = 1;
    ++per_view[static_cast<std::size_t>(layout.view_of(g))];
  }

  const FigureStyle& st = opt.style;
  const int s = st.text_scale;
  const int line = line_height(st);

  std::vector<Rect> panels(static_cast<std::size_t>(views));
  std::vector<std::string> names(static_cast<std::size_t>(views));
  std::vector<std::string> counts(static_cast<std::size_t>(views));
  int x = st.margin;
  int max_h = 0;
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    names[k] = name_of(opt.view_names, v);
    counts[k] = detail::concat("kept ", per_view[k], "/", layout.view_size(v));
    panels[k] = panel_size(layout, v, opt.cell);
    panels[k].x = x;
    x += std::max({panels[k].width, text_width(names[k], s) + st.gap,
                   text_width(counts[k], s) + st.gap}) +
         st.gap;
    max_h = std::max(max_h, panels[k].height);
  }
  const int views_right = x - st.gap;
  const int title_h = opt.title.empty() ? 0 : text_height(opt.title, s) + 2 * st.gap;
  const int names_y = st.margin + title_h;
  const int panel_y = names_y + line + st.gap;
  for (Rect& p : panels) p.y = panel_y;
  const int counts_y = panel_y + max_h + st.gap;
  const int caption_y = counts_y + line + st.gap;
  char percent[32];
  std::snprintf(percent, sizeof percent, "%.1f%%", 100.0 * static_cast<double>(count) / n);
  const std::string caption =
      detail::concat("K = ", count, " of ", n, " tokens kept (", percent, ")");

  const int width = std::max({views_right + st.margin, 2 * st.margin + text_width(caption, s),
                              2 * st.margin + text_width(opt.title, s)});
  const int height = caption_y + line + st.margin;
  Image out(width, height, st.background);

  if (!opt.title.empty()) draw_text(out, st.margin, st.margin, opt.title, st.foreground, s);
  const Rgb grid_line = scaled(opt.canvas, 0.9);
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    const Rect& p = panels[k];
    const Grid& g = layout.grid(v);
    draw_text(out, p.x, names_y, names[k], st.foreground, s);
    draw_text(out, p.x, counts_y, counts[k], st.foreground, s);

    Image panel;
    if (!images.empty() && !images[k].empty()) {
      panel = fit_to(images[k], p.width, p.height);
    } else {
      // Without a picture, a faint patch grid shows where the tokens are.
      panel = Image(p.width, p.height, opt.canvas);
      if (opt.cell >= 4)
        for (Index r = 0; r < g.rows; ++r)
          for (Index c = 0; c < g.cols; ++c) {
            const int cx = static_cast<int>(c) * opt.cell;
            const int cy = static_cast<int>(r) * opt.cell;
            fill_rect(panel, Rect{cx, cy, opt.cell, 1}, grid_line);
            fill_rect(panel, Rect{cx, cy, 1, opt.cell}, grid_line);
          }
    }
    auto kept_at = [&](Index r, Index c) {
      return r >= 0 && c >= 0 && r < g.rows && c < g.cols &&
             is_kept[static_cast<std::size_t>(layout.global(v, r, c))] != 0;
    };
    const int cell = opt.cell;
    const int ow = std::min(opt.outline_width, cell);
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) {
        const int cx = static_cast<int>(c) * cell;
        const int cy = static_cast<int>(r) * cell;
        if (!kept_at(r, c)) {
          for (int yy = cy; yy < cy + cell; ++yy)
            for (int xx = cx; xx < cx + cell; ++xx)
              panel.set_pixel(xx, yy, scaled(panel.pixel(xx, yy), opt.pruned_brightness));
          continue;
        }
        // Outline only where the kept region ends, so a block of kept patches reads as one
        // region and the picture inside it stays visible.
        if (ow == 0) continue;
        if (!kept_at(r - 1, c)) fill_rect(panel, Rect{cx, cy, cell, ow}, opt.outline);
        if (!kept_at(r + 1, c)) fill_rect(panel, Rect{cx, cy + cell - ow, cell, ow}, opt.outline);
        if (!kept_at(r, c - 1)) fill_rect(panel, Rect{cx, cy, ow, cell}, opt.outline);
        if (!kept_at(r, c + 1)) fill_rect(panel, Rect{cx + cell - ow, cy, ow, cell}, opt.outline);
      }
    blit(out, panel, p.x, p.y);
  }
  draw_text(out, st.margin, caption_y, caption, st.foreground, s);

  if (view_rects) *view_rects = panels;
  return out;
}

// ---------------------------------------------------------------------------------------
// Inter-view timeline

namespace {

/// A tick step of 1, 2 or 5 times a power of ten giving about `target` intervals.
Index nice_step(Index span, int target) {
  if (span <= 0) return 1;
  const double raw = static_cast<double>(span) / target;
  double base = std::pow(10.0, std::floor(std::log10(std::max(raw, 1.0))));
  for (const double m : {1.0, 2.0, 5.0, 10.0})
    if (m * base >= raw) return std::max<Index>(1, static_cast<Index>(std::llround(m * base)));
  return std::max<Index>(1, static_cast<Index>(std::llround(10 * base)));
}

template <class T>
Image timeline_impl(const T* scores, Index frames, Index views, const TimelineOptions& opt,
                    Rect* plot_area) {
  check_style(opt.style);
  BFA_CHECK(frames >= 1, "the timeline has frames=", frames, " but needs at least 1");
  BFA_CHECK(views >= 1 && views <= 256, "the timeline has views=", views,
            " but must have 1 to 256");
  BFA_CHECK(scores != nullptr, "timeline scores are a null pointer with ", frames, " x ", views,
            " entries");
  BFA_CHECK(opt.plot_width >= 32 && opt.plot_width <= 16384, "plot_width is ", opt.plot_width,
            " but must be in [32, 16384]");
  BFA_CHECK(opt.plot_height >= 32 && opt.plot_height <= 16384, "plot_height is ", opt.plot_height,
            " but must be in [32, 16384]");
  BFA_CHECK(opt.line_width >= 1 && opt.line_width <= 16, "line_width is ", opt.line_width,
            " but must be in [1, 16]");
  check_names(opt.camera_names, views, "camera_names");
  for (std::size_t i = 0; i < opt.phases.size(); ++i) {
    const Phase& ph = opt.phases[i];
    BFA_CHECK(ph.first_frame >= 0 && ph.last_frame < frames && ph.first_frame <= ph.last_frame,
              "phase ", i, " ('", ph.label, "') covers frames [", ph.first_frame, ", ",
              ph.last_frame, "] but must be a non-empty interval inside [0, ", frames - 1, "]");
  }

  const FigureStyle& st = opt.style;
  const int s = st.text_scale;
  const int line = line_height(st);
  const int cap = cap_height(st);
  const int tick = 3 * s;

  const double y_ticks[5] = {1.0, 0.75, 0.5, 0.25, 0.0};
  int y_label_w = 0;
  for (const double t : y_ticks) y_label_w = std::max(y_label_w, text_width(format_value(t, 1), s));

  int y = st.margin;
  const int title_y = y;
  if (!opt.title.empty()) y += text_height(opt.title, s) + 2 * st.gap;
  const int y_axis_label_y = y;
  y += line + st.gap;
  const int phase_label_y = y;
  if (!opt.phases.empty()) y += line + st.gap / 2;

  const Rect plot{st.margin + y_label_w + s + tick, y, opt.plot_width, opt.plot_height};
  const int plot_right = plot.x + plot.width;
  const int plot_bottom = plot.y + plot.height;
  auto frame_x = [&](double f) {
    if (frames == 1) return static_cast<double>(plot.x + (plot.width - 1) / 2);
    return static_cast<double>(plot.x) +
           std::round(f * (plot.width - 1) / static_cast<double>(frames - 1));
  };
  auto score_y = [&](double v) {
    return static_cast<double>(plot.y) +
           std::round((1.0 - std::clamp(v, 0.0, 1.0)) * (plot.height - 1));
  };

  const Index step = nice_step(frames - 1, std::max(2, opt.plot_width / (40 * s)));
  std::vector<Index> x_ticks;
  for (Index f = 0; f < frames; f += step) x_ticks.push_back(f);
  const int x_tick_label_y = plot_bottom + tick + s;
  const int x_axis_label_y = x_tick_label_y + line + st.gap / 2;
  int last_label_right = plot_right;
  for (const Index f : x_ticks) {
    const std::string l = detail::concat(f);
    last_label_right =
        std::max(last_label_right, static_cast<int>(frame_x(f)) + text_width(l, s) / 2 + 1);
  }

  // Legend: one entry per camera, a line sample in its colour and its name, in a box.
  std::vector<std::string> names(static_cast<std::size_t>(views));
  int name_w = 0;
  for (Index v = 0; v < views; ++v) {
    names[static_cast<std::size_t>(v)] = name_of(opt.camera_names, v);
    name_w = std::max(name_w, text_width(names[static_cast<std::size_t>(v)], s));
  }
  const int pad = 3 * s;
  const int sample_w = 12 * s;
  const int pitch = line + st.gap / 2;
  const Rect legend{std::max(plot_right + 2 * st.gap, last_label_right + st.gap), plot.y,
                    pad + sample_w + 2 * s + name_w + pad,
                    pad + static_cast<int>(views) * pitch - st.gap / 2 + pad};

  const int width =
      std::max(legend.x + legend.width + st.margin, 2 * st.margin + text_width(opt.title, s));
  const int height =
      std::max({x_axis_label_y + line, legend.y + legend.height, plot_bottom}) + st.margin;
  Image out(width, height, st.background);

  if (!opt.title.empty()) draw_text(out, st.margin, title_y, opt.title, st.foreground, s);
  draw_text(out, st.margin, y_axis_label_y, opt.y_label, st.foreground, s);

  // Phase bands, behind everything else in the plot; each spans half a frame either side
  // of its first and last frames, its label centred above the plot.
  static constexpr Rgb kBands[4] = {
      {226, 234, 246}, {248, 236, 218}, {226, 242, 228}, {242, 228, 240}};
  const double half = frames == 1 ? plot.width : 0.5 * (plot.width - 1) / (frames - 1);
  for (std::size_t i = 0; i < opt.phases.size(); ++i) {
    const Phase& ph = opt.phases[i];
    const int x0 = static_cast<int>(std::floor(frame_x(ph.first_frame) - half + 0.5));
    const int x1 = static_cast<int>(std::floor(frame_x(ph.last_frame) + half + 0.5));
    const Rect band = intersect(Rect{x0, plot.y, x1 - x0 + 1, plot.height}, plot);
    fill_rect(out, band, kBands[i % 4]);
    // A label too long for its band is drawn at scale 1 if that fits, else cut short.
    int ls = s;
    std::string label = fit_label(ph.label, band.width, ls);
    if (label.size() < ph.label.size() && s > 1 && text_width(ph.label, 1) <= band.width) {
      ls = 1;
      label = ph.label;
    }
    draw_text(out, band.x + (band.width - text_width(label, ls)) / 2,
              phase_label_y + (s - ls) * kGlyphHeight, label, st.foreground, ls);
    fill_rect(out, Rect{band.x, phase_label_y + line, band.width, std::max(1, s / 2)},
              scaled(kBands[i % 4], 0.8));
  }

  // Grid lines, the axes box, ticks and tick labels.
  for (const double t : y_ticks) {
    const int yy = static_cast<int>(score_y(t));
    fill_rect(out, Rect{plot.x, yy, plot.width, 1}, kGridLight);
    fill_rect(out, Rect{plot.x - tick, yy, tick, 1}, st.foreground);
    draw_text(out, plot.x - tick - s - text_width(format_value(t, 1), s), yy - cap / 2,
              format_value(t, 1), st.foreground, s);
  }
  for (const Index f : x_ticks) {
    const int xx = static_cast<int>(frame_x(f));
    fill_rect(out, Rect{xx, plot.y, 1, plot.height}, kGridLight);
    fill_rect(out, Rect{xx, plot_bottom, 1, tick}, st.foreground);
    const std::string l = detail::concat(f);
    draw_text(out, xx - text_width(l, s) / 2, x_tick_label_y, l, st.foreground, s);
  }
  frame_around(out, plot, st.foreground);
  draw_text(out, plot.x + (plot.width - text_width(opt.x_label, s)) / 2, x_axis_label_y,
            opt.x_label, st.foreground, s);

  // One polyline per camera, in camera order (a later camera is drawn over an earlier one).
  for (Index v = 0; v < views; ++v) {
    const Rgb colour = category_colour(static_cast<int>(v));
    for (Index f = 0; f < frames; ++f) {
      const double a = static_cast<double>(scores[f * views + v]);
      if (!std::isfinite(a)) continue;
      const bool next_ok =
          f + 1 < frames && std::isfinite(static_cast<double>(scores[(f + 1) * views + v]));
      const bool prev_ok = f > 0 && std::isfinite(static_cast<double>(scores[(f - 1) * views + v]));
      if (next_ok) {
        const double b = static_cast<double>(scores[(f + 1) * views + v]);
        draw_segment(out, frame_x(f), score_y(a), frame_x(f + 1), score_y(b), opt.line_width,
                     colour, plot);
      } else if (!prev_ok) {
        // An isolated sample still shows, as a dot.
        draw_segment(out, frame_x(f), score_y(a), frame_x(f), score_y(a), opt.line_width + 2,
                     colour, plot);
      }
    }
  }

  // Legend box.
  fill_rect(out, legend, st.background);
  frame_around(out, Rect{legend.x + 1, legend.y + 1, legend.width - 2, legend.height - 2},
               Rgb{170, 170, 170});
  for (Index v = 0; v < views; ++v) {
    const int ey = legend.y + pad + static_cast<int>(v) * pitch;
    const double mid = ey + cap / 2.0;
    draw_segment(out, legend.x + pad, mid, legend.x + pad + sample_w - 1, mid, opt.line_width,
                 category_colour(static_cast<int>(v)), bounds(out));
    draw_text(out, legend.x + pad + sample_w + 2 * s, ey, names[static_cast<std::size_t>(v)],
              st.foreground, s);
  }

  if (plot_area) *plot_area = plot;
  return out;
}

}  // namespace

Image render_inter_timeline(const float* scores, Index frames, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area);
}

Image render_inter_timeline(const double* scores, Index frames, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area);
}

Image render_inter_timeline(const std::vector<float>& scores, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  BFA_CHECK(views >= 1, "the timeline has views=", views, " but needs at least 1");
  BFA_CHECK(static_cast<Index>(scores.size()) % views == 0, "timeline scores have ", scores.size(),
            " entries, not a multiple of views=", views);
  return timeline_impl(scores.data(), static_cast<Index>(scores.size()) / views, views, options,
                       plot_area);
}

// ---------------------------------------------------------------------------------------
// Compose

Image stack_vertical(const std::vector<Image>& images, int gap, Rgb background) {
  BFA_CHECK(gap >= 0, "stack gap is ", gap, " but must be >= 0");
  long long width = 0;
  long long height = 0;
  int parts = 0;
  for (const Image& image : images) {
    check_image(image, "a picture to stack");
    if (image.empty()) continue;
    width = std::max<long long>(width, image.width);
    height += image.height + (parts++ > 0 ? gap : 0);
  }
  if (parts == 0) return Image();
  checked_pixels(width, height, "the stacked picture");
  Image out(static_cast<int>(width), static_cast<int>(height), background);
  int y = 0;
  for (const Image& image : images) {
    if (image.empty()) continue;
    blit(out, image, static_cast<int>((width - image.width) / 2), y);
    y += image.height + gap;
  }
  return out;
}

}  // namespace bfa::viz
