#pragma once
// What the parts of bfa::viz share: size checks and small colour helpers. Internal.
#include "bfa/viz.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

namespace bfa::viz::internal {
namespace detail = ::bfa::detail;

inline std::size_t checked_pixels(long long width, long long height, const char* what) {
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

inline void check_image(const Image& image, const char* what) {
  const std::size_t pixels = checked_pixels(image.width, image.height, what);
  BFA_CHECK(image.rgb.size() == 3 * pixels, what, " is ", image.width, " x ", image.height,
            " and needs ", 3 * pixels, " bytes of RGB but holds ", image.rgb.size());
}

// The size of `items` stacked top to bottom, `gap` pixels apart, empty ones skipped
// (0 x 0 when all are): `size_of(item)` gives an item's Rect, `what` names the result in
// the size check. stack_figures and stack_vertical share it.
template <class Items, class SizeOf>
Rect stacked_size(const Items& items, int gap, SizeOf size_of, const char* what) {
  BFA_CHECK(gap >= 0, "stack gap is ", gap, " but must be >= 0");
  long long width = 0;
  long long height = 0;
  int parts = 0;
  for (const auto& item : items) {
    const Rect r = size_of(item);
    if (r.width <= 0 || r.height <= 0) continue;
    width = std::max<long long>(width, r.width);
    height += r.height + (parts++ > 0 ? gap : 0);
  }
  if (parts == 0) return Rect{};
  checked_pixels(width, height, what);
  return Rect{0, 0, static_cast<int>(width), static_cast<int>(height)};
}

inline void check_style(const FigureStyle& style) {
  BFA_CHECK(style.font_size >= 4.0 && style.font_size <= 128.0, "style.font_size is ",
            style.font_size, " pixels but must be in [4, 128]");
  BFA_CHECK(style.margin >= 0 && style.margin <= 1024, "style.margin is ", style.margin,
            " but must be in [0, 1024]");
  BFA_CHECK(style.gap >= 0 && style.gap <= 1024, "style.gap is ", style.gap,
            " but must be in [0, 1024]");
}

inline void check_cell(int cell) {
  BFA_CHECK(cell >= 1 && cell <= 512, "cell is ", cell, " pixels but must be in [1, 512]");
}

inline void check_layout(const ViewLayout& layout) {
  BFA_CHECK(layout.num_views() >= 1, "the layout has no view (V=0)");
}

inline void check_names(const std::vector<std::string>& names, Index views, const char* what) {
  BFA_CHECK(names.empty() || static_cast<Index>(names.size()) == views, what, " has ", names.size(),
            " entries but there are ", views, " views (give none or one each)");
}

inline void check_images(const std::vector<Image>& images, Index views) {
  BFA_CHECK(images.empty() || static_cast<Index>(images.size()) == views, "images has ",
            images.size(), " entries but the layout has V=", views,
            " views (give none or one each)");
  for (const Image& image : images) check_image(image, "a camera image");
}

inline std::string name_of(const std::vector<std::string>& names, Index v) {
  return names.empty() ? detail::concat("view ", v) : names[static_cast<std::size_t>(v)];
}

/// Pixel size of view v's patch block, checked before any int arithmetic on it.
inline Rect panel_size(const ViewLayout& layout, Index v, int cell) {
  const Grid& g = layout.grid(v);
  const Index w = g.cols * cell;
  const Index h = g.rows * cell;
  BFA_CHECK(w <= 32768 && h <= 32768, "view ", v, " (grid ", g.rows, "x", g.cols,
            ") at cell=", cell, " would be ", w, " x ", h,
            " pixels but a view is at most 32768 on a side");
  return Rect{0, 0, static_cast<int>(w), static_cast<int>(h)};
}

inline std::uint8_t to_byte(double v) noexcept {
  return static_cast<std::uint8_t>(std::clamp(std::lround(v), 0L, 255L));
}

inline Rgb mix(Rgb a, Rgb b, double t) noexcept {
  return Rgb{to_byte(a.r + (b.r - a.r) * t), to_byte(a.g + (b.g - a.g) * t),
             to_byte(a.b + (b.b - a.b) * t)};
}

inline Rgb scaled(Rgb c, double k) noexcept {
  return Rgb{to_byte(c.r * k), to_byte(c.g * k), to_byte(c.b * k)};
}

/// A tick label: decimals follow the span of the axis, so 0..1 reads "0.00 0.50 1.00" and
/// a SAW sum in the hundreds reads "0 250 500".
inline std::string format_value(double v, double span) {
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

}  // namespace bfa::viz::internal
