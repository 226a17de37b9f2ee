// bfa::viz's pixels: the RGB image, PNG through libpng, resizing, colours, stacking.
#include "bfa/io/file.hpp"
#include "common.hpp"

#include <png.h>

#include <cstring>

namespace bfa::viz {
namespace {

using internal::check_image;
using internal::checked_pixels;
using internal::mix;
using internal::to_byte;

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

// Refuses files far larger than any PNG of kMaxImagePixels could be, before reading them.
constexpr std::size_t kMaxPngFileBytes = std::size_t{1} << 30;

/// Copies `src` with its top-left corner at (x, y), clipped.
void blit(Image& dst, const Image& src, int x, int y) noexcept {
  const int x0 = std::max(0, x), y0 = std::max(0, y);
  const int x1 = std::min(dst.width, x + src.width), y1 = std::min(dst.height, y + src.height);
  for (int yy = y0; yy < y1; ++yy) {
    const std::uint8_t* from =
        src.rgb.data() + 3 * (static_cast<std::size_t>(yy - y) * src.width + (x0 - x));
    std::uint8_t* to = dst.rgb.data() + 3 * (static_cast<std::size_t>(yy) * dst.width + x0);
    if (x1 > x0) std::memcpy(to, from, 3 * static_cast<std::size_t>(x1 - x0));
  }
}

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
// Drawing on an Image

void fill_rect(Image& image, const Rect& rect, Rgb colour) noexcept {
  const int x0 = std::max(0, rect.x), y0 = std::max(0, rect.y);
  const int x1 = std::min(image.width, rect.x + rect.width);
  const int y1 = std::min(image.height, rect.y + rect.height);
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) image.set_pixel(x, y, colour);
}

Image stack_vertical(const std::vector<Image>& images, int gap, Rgb background) {
  const Rect size = internal::stacked_size(
      images, gap,
      [](const Image& image) {
        check_image(image, "a picture to stack");
        return Rect{0, 0, image.width, image.height};
      },
      "the stacked picture");
  if (size.width == 0) return Image();
  Image out(size.width, size.height, background);
  int y = 0;
  for (const Image& image : images) {
    if (image.empty()) continue;
    blit(out, image, 0, y);
    y += image.height + gap;
  }
  return out;
}

}  // namespace bfa::viz
