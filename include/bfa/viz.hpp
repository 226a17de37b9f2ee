#pragma once
/// @file viz.hpp
/// Pictures of a selection, written as PNG: per-view score heatmaps (S_intra, Ŝ),
/// kept-token overlays, and the inter-view timeline of an episode (the three panels of
/// the paper's Fig. 6), plus the small toolkit they are made with: an 8-bit RGB image,
/// PNG encode/decode through libpng, resizing, the viridis colormap and a built-in
/// bitmap font, so a picture carries its own labels with no font dependency.
///
/// Everything here takes plain inputs (pointers and sizes, std::vector, ViewLayout), so
/// the command-line tool and the demo call it without the pruner's types. Pixels are
/// drawn without anti-aliasing: every line, patch and legend swatch has exactly its
/// nominal colour, which is what lets a test (or a script) read a picture back.
/// See docs/visualisation.md for the geometry of each picture.

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa::viz {

/// One 8-bit sRGB colour.
struct Rgb {
  std::uint8_t r = 0;
  std::uint8_t g = 0;
  std::uint8_t b = 0;
  friend constexpr bool operator==(Rgb a, Rgb b) noexcept {
    return a.r == b.r && a.g == b.g && a.b == b.b;
  }
  friend constexpr bool operator!=(Rgb a, Rgb b) noexcept { return !(a == b); }
};

inline constexpr Rgb kWhite{255, 255, 255};
inline constexpr Rgb kBlack{0, 0, 0};

/// An axis-aligned box of pixels: columns [x, x+width), rows [y, y+height).
struct Rect {
  int x = 0;
  int y = 0;
  int width = 0;
  int height = 0;
};

/// The largest picture (width x height) this module makes, reads or resizes to: 64 Mpx
/// (192 MB of RGB). It bounds what a hostile PNG header can make the reader allocate.
inline constexpr std::size_t kMaxImagePixels = std::size_t{1} << 26;

/// An 8-bit RGB picture, row-major, 3 bytes per pixel, no padding between rows:
/// pixel (x, y) is rgb[3*(y*width + x) + {0,1,2}].
struct Image {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> rgb;

  Image() = default;
  /// A width x height picture filled with one colour.
  /// @throws InvalidArgument when a side is negative or the picture exceeds kMaxImagePixels.
  Image(int width, int height, Rgb fill = kWhite);
  /// Takes over caller pixels. @throws InvalidArgument when rgb.size() != 3*width*height.
  Image(int width, int height, std::vector<std::uint8_t> rgb);

  bool empty() const noexcept { return width <= 0 || height <= 0; }
  /// Pixel (x, y); both must be inside the picture (checked by BFA_ASSERT only).
  Rgb pixel(int x, int y) const noexcept {
    BFA_ASSERT(x >= 0 && x < width && y >= 0 && y < height);
    const std::uint8_t* p = rgb.data() + 3 * (static_cast<std::size_t>(y) * width + x);
    return Rgb{p[0], p[1], p[2]};
  }
  void set_pixel(int x, int y, Rgb c) noexcept {
    BFA_ASSERT(x >= 0 && x < width && y >= 0 && y < height);
    std::uint8_t* p = rgb.data() + 3 * (static_cast<std::size_t>(y) * width + x);
    p[0] = c.r;
    p[1] = c.g;
    p[2] = c.b;
  }
};

// ---------------------------------------------------------------------------------------
// PNG (libpng)

/// Encodes an image as an 8-bit RGB PNG.
/// @throws InvalidArgument when the image is empty or its buffer does not match its size;
///         IoError when libpng fails.
std::vector<std::uint8_t> encode_png(const Image& image);

/// Writes an image to a PNG file (replacing it).
/// @throws InvalidArgument as encode_png; IoError naming the file when it cannot be
///         opened or written.
void write_png(const std::string& path, const Image& image);

/// Decodes a PNG held in memory. Any PNG libpng reads is accepted: gray, gray+alpha,
/// palette (with or without tRNS), RGB, RGBA, 1 to 16 bits, interlaced; it comes back as
/// 8-bit RGB (16-bit samples are converted to sRGB, transparent pixels are composited
/// onto white).
/// @param[in] name  how error messages call the buffer (a file name, or "<memory>")
/// @throws FormatError naming `name` when the bytes are not a PNG, are truncated or
///         corrupt, or declare a picture larger than kMaxImagePixels.
Image decode_png(const std::uint8_t* data, std::size_t size, const std::string& name = "<memory>");
inline Image decode_png(const std::vector<std::uint8_t>& bytes,
                        const std::string& name = "<memory>") {
  return decode_png(bytes.data(), bytes.size(), name);
}

/// Reads a PNG file (see decode_png for what is accepted).
/// @throws IoError naming the file when it cannot be opened or read; FormatError naming
///         it when its bytes are not a valid PNG.
Image read_png(const std::string& path);

// ---------------------------------------------------------------------------------------
// Resizing

enum class ResizeFilter {
  bilinear,  ///< samples at pixel centres, edges clamped; best for enlarging
  area,      ///< each output pixel is the mean of the input area it covers; best for shrinking
};

/// Resizes to width x height (the aspect ratio is not kept: callers choose the target).
/// @throws InvalidArgument when the source is empty or malformed or a target side is < 1.
Image resize(const Image& image, int width, int height, ResizeFilter filter);

// ---------------------------------------------------------------------------------------
// Colours

/// The first and last colours of viridis (matplotlib's end points, #440154 and #fde725).
inline constexpr Rgb kViridisFirst{68, 1, 84};
inline constexpr Rgb kViridisLast{253, 231, 37};

/// Viridis, the perceptually uniform colormap: t = 0 gives kViridisFirst, t = 1 gives
/// kViridisLast, in between a piecewise-linear curve through 11 control points of the
/// published map (t = 0, 0.1, …, 1). t is clamped to [0, 1]; NaN gives kViridisFirst.
Rgb viridis(double t) noexcept;

/// Number of distinct colours category_colour cycles through.
inline constexpr int kCategoryColours = 8;
/// A colour-blind-safe categorical palette for one line per camera (dark enough to read
/// on white); index i and i + kCategoryColours give the same colour. Negative i is
/// taken modulo kCategoryColours.
Rgb category_colour(int i) noexcept;

// ---------------------------------------------------------------------------------------
// Text (built-in 5x7 bitmap font with descenders)

/// Font metrics at scale 1: glyphs are 5 px wide and 7 px tall above the baseline, with
/// 2 more rows for descenders (g, j, p, q, y, comma); each character advances 6 px and
/// each line 11 px. At scale s every font pixel is an s x s block.
inline constexpr int kGlyphWidth = 5;
inline constexpr int kGlyphHeight = 9;
inline constexpr int kGlyphAdvance = 6;
inline constexpr int kLinePitch = 11;

/// Width in pixels of the widest line of `text` ('\n' separates lines) at `scale`.
/// Printable ASCII has glyphs; any other character (a whole UTF-8 sequence) is drawn
/// as one hollow box, so unsupported input stays visible instead of vanishing.
int text_width(const std::string& text, int scale = 1) noexcept;
/// Height in pixels of `text` at `scale`: 9*scale for one line, plus 11*scale per
/// further line.
int text_height(const std::string& text, int scale = 1) noexcept;
/// Draws `text` with its top-left corner at (x, y), clipped to the image.
/// @throws InvalidArgument when scale < 1.
void draw_text(Image& image, int x, int y, const std::string& text, Rgb colour, int scale = 1);

/// Fills a rectangle, clipped to the image.
void fill_rect(Image& image, const Rect& rect, Rgb colour) noexcept;

// ---------------------------------------------------------------------------------------
// Figures

/// What every figure shares: text size, spacing and the two neutral colours.
struct FigureStyle {
  int text_scale = 2;  ///< font scale for every label (2 gives 10 x 14 px capitals)
  int margin = 12;     ///< blank border around the picture, in pixels
  int gap = 8;         ///< space between views, and between a label row and what it names
  Rgb background = kWhite;
  Rgb foreground{34, 34, 34};  ///< text, axes and ticks
};

/// How a heatmap maps values to colours.
enum class ValueRange {
  unit,  ///< [0, 1], values outside are clamped (sigmoid scores, minmax-normalised Ŝ)
  data,  ///< [min, max] of the finite values of all views together, so views compare
};

struct HeatmapOptions {
  int cell = 16;                        ///< pixels per patch side (1 to 512)
  std::string title;                    ///< above the views, e.g. "S_intra" or "refined S"
  std::vector<std::string> view_names;  ///< empty: "view 0", "view 1", …; else one per view
  ValueRange range = ValueRange::unit;
  double heat_opacity = 0.6;  ///< weight of the colour over a camera image, when one is given
  FigureStyle style;
};

/// Draws one score per token as patches of `cell` pixels coloured by viridis, the views
/// side by side (each in a column as wide as its patches, or as its name plus style.gap
/// if wider, style.gap between columns), a title row, one name per view, and a vertical
/// legend bar on the right labelled with the range's minimum, middle and maximum.
/// Non-finite scores are drawn mid-grey (128, 128, 128), which viridis never produces.
///
/// @param[in] layout     the V grids; values[g] belongs to token g = off_v + r*W_v + c
/// @param[in] values     N scores in global view-major raster order (S_intra or Ŝ)
/// @param[in] count      must equal layout.num_tokens()
/// @param[in] images     empty, or one camera image per view (an empty Image: none for that
///                       view); each is resized to W_v*cell x H_v*cell and the colours are
///                       laid over it with opacity heat_opacity
/// @param[out] view_rects  if given, receives where each view's patches were drawn
/// @throws InvalidArgument when count != N, names or images do not number V, or an
///         option is out of range; messages name the quantity and both values.
/// @note Thread safety: a pure function of its arguments.
Image render_heatmap(const ViewLayout& layout, const float* values, std::size_t count,
                     const std::vector<Image>& images = {}, const HeatmapOptions& options = {},
                     std::vector<Rect>* view_rects = nullptr);
Image render_heatmap(const ViewLayout& layout, const double* values, std::size_t count,
                     const std::vector<Image>& images = {}, const HeatmapOptions& options = {},
                     std::vector<Rect>* view_rects = nullptr);
inline Image render_heatmap(const ViewLayout& layout, const std::vector<float>& values,
                            const std::vector<Image>& images = {},
                            const HeatmapOptions& options = {},
                            std::vector<Rect>* view_rects = nullptr) {
  return render_heatmap(layout, values.data(), values.size(), images, options, view_rects);
}
inline Image render_heatmap(const ViewLayout& layout, const std::vector<double>& values,
                            const std::vector<Image>& images = {},
                            const HeatmapOptions& options = {},
                            std::vector<Rect>* view_rects = nullptr) {
  return render_heatmap(layout, values.data(), values.size(), images, options, view_rects);
}

struct OverlayOptions {
  int cell = 16;                        ///< pixels per patch side (1 to 512)
  std::string title;                    ///< above the views
  std::vector<std::string> view_names;  ///< empty: "view 0", …; else one per view
  double pruned_brightness = 0.3;       ///< pruned patches are scaled to this brightness
  int outline_width = 2;                ///< border drawn around kept regions (0: none)
  Rgb outline{255, 64, 0};              ///< its colour
  Rgb canvas{200, 200, 200};            ///< a view without a camera image is this grey
  FigureStyle style;
};

/// Shows which tokens survive: per view the camera image (resized to W_v*cell x H_v*cell)
/// or a neutral grey canvas with a faint patch grid, pruned patches dimmed to
/// pruned_brightness, the boundary of the kept patches outlined inside the kept patches,
/// views side by side, "kept k/N_v" under each view and a caption with K.
///
/// @param[in] kept    the K kept global indices, strictly ascending, each in [0, N)
///                    (Selection::kept)
/// @param[in] images  empty, or one per view (an empty Image: canvas for that view)
/// @param[out] view_rects  if given, receives where each view's patches were drawn
/// @throws InvalidArgument when kept is not strictly ascending or out of range, names or
///         images do not number V, or an option is out of range.
/// @note Thread safety: a pure function of its arguments.
Image render_kept_overlay(const ViewLayout& layout, const Index* kept, std::size_t count,
                          const std::vector<Image>& images = {}, const OverlayOptions& options = {},
                          std::vector<Rect>* view_rects = nullptr);
inline Image render_kept_overlay(const ViewLayout& layout, const std::vector<Index>& kept,
                                 const std::vector<Image>& images = {},
                                 const OverlayOptions& options = {},
                                 std::vector<Rect>* view_rects = nullptr) {
  return render_kept_overlay(layout, kept.data(), kept.size(), images, options, view_rects);
}

/// An annotated interval of an episode, frames first..last inclusive.
struct Phase {
  Index first_frame = 0;
  Index last_frame = 0;
  std::string label;
};

struct TimelineOptions {
  std::string title;
  std::vector<std::string> camera_names;  ///< empty: "view 0", …; else one per camera
  std::vector<Phase> phases;              ///< light bands behind the lines, labelled at the top
  int plot_width = 640;                   ///< size of the plot area in pixels (>= 32)
  int plot_height = 240;                  ///< (>= 32)
  int line_width = 2;                     ///< 1 to 16
  std::string x_label = "frame";
  std::string y_label = "S_inter";
  FigureStyle style;
};

/// Plots S_inter of each camera over the frames of an episode: one polyline per camera in
/// category_colour(v), on axes with ticks (frames on x, 0..1 on y, light grid lines), a
/// legend with one entry per camera, and optional phase bands.
///
/// Frame f is drawn at x = plot.x + round(f*(plot.width-1)/(frames-1)) (the middle for a
/// single frame), score s at y = plot.y + round((1-s)*(plot.height-1)); scores are clamped
/// to [0, 1] and a non-finite score breaks its line.
///
/// @param[in] scores  frames x views, row-major: scores[f*views + v] is camera v at frame f
/// @param[out] plot_area  if given, receives the plot rectangle (`plot` above)
/// @throws InvalidArgument when frames or views is < 1, names do not number the views, a
///         phase is empty or outside [0, frames), or an option is out of range.
/// @note Thread safety: a pure function of its arguments.
Image render_inter_timeline(const float* scores, Index frames, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);
Image render_inter_timeline(const double* scores, Index frames, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);
/// As above with the frames x views matrix in a vector; its size must be a multiple of views.
Image render_inter_timeline(const std::vector<float>& scores, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);

/// Stacks pictures top to bottom, each centred horizontally, `gap` pixels apart, on
/// `background` (the demo's summary picture). Empty pictures are skipped; none left gives
/// an empty Image.
/// @throws InvalidArgument when gap < 0 or the result exceeds kMaxImagePixels.
Image stack_vertical(const std::vector<Image>& images, int gap = 0, Rgb background = kWhite);

}  // namespace bfa::viz
