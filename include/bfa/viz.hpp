#pragma once
/// @file viz.hpp
/// Pictures of a selection: per-view score heatmaps (S_intra, Ŝ), kept-token overlays,
/// and the inter-view timeline of an episode (the three panels of the paper's Fig. 6),
/// plus the small toolkit around them: an 8-bit RGB image, PNG encode/decode through
/// libpng, resizing and the viridis colormap.
///
/// The figures are drawn with Cairo (anti-aliased text and lines, text in a font chosen
/// by family name through fontconfig, which falls back to another installed font when
/// that one is missing) into a Figure, which is written as PNG, SVG or PDF. Cairo stays
/// inside the library bfa::viz: this header includes none of its headers, and the core
/// library bfa::bfa neither includes nor links it.
///
/// Everything here takes plain inputs (pointers and sizes, std::vector, ViewLayout), so
/// the command-line tool and the demo call it without the pruner's types. Patches,
/// legend swatches and outlines lie on whole pixels, so in a PNG they have exactly their
/// nominal colour, which is what lets a test (or a script) read a picture back; lines
/// and text are anti-aliased. Every label's box is recorded (Figure::text_boxes), so a
/// test can check that none is cut or overlaps another.
/// See docs/visualisation.md for the geometry of each picture.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "bfa/annotate.hpp"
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

/// Fills a rectangle of an Image, clipped to it (the demo paints its synthetic scenes so).
void fill_rect(Image& image, const Rect& rect, Rgb colour) noexcept;

// ---------------------------------------------------------------------------------------
// Figures and their files

/// The file formats a Figure is written in.
enum class FileFormat {
  png,  ///< 8-bit RGB raster, one figure pixel per image pixel
  svg,  ///< vector; camera images are embedded as PNG
  pdf,  ///< vector, one page of width x height points (1 px = 1 pt)
};

/// "png", "svg" or "pdf". @throws InvalidArgument naming the text otherwise.
FileFormat parse_file_format(const std::string& name);
/// The format named by a path's extension (.png, .svg or .pdf, any case).
/// @throws InvalidArgument naming the path when the extension is none of them.
FileFormat file_format_of(const std::string& path);
/// "png", "svg" or "pdf".
const char* file_format_name(FileFormat format) noexcept;

/// Where one label was drawn, in figure pixels: the box spans the text's advance width
/// and the font's ascent + descent (rotated with the text for a vertical label), so two
/// labels whose boxes are disjoint cannot touch.
struct TextBox {
  double x = 0;
  double y = 0;
  double width = 0;
  double height = 0;
  std::string text;
};

/// A drawn picture, kept as vector drawing commands: rasterise it, or encode or write it
/// as PNG, SVG or PDF. Copies share the (immutable) drawing.
/// @note Thread safety: const members may be called from any number of threads.
class Figure {
 public:
  struct Impl;

  /// An empty figure (0 x 0); it cannot be rasterised or written.
  Figure() = default;
  explicit Figure(std::shared_ptr<const Impl> impl) noexcept : impl_(std::move(impl)) {}

  int width() const noexcept;
  int height() const noexcept;
  bool empty() const noexcept { return width() <= 0 || height() <= 0; }
  /// Every label, in drawing order.
  const std::vector<TextBox>& text_boxes() const noexcept;

  /// The figure as pixels (Cairo's rasteriser, anti-aliased, on the figure's background).
  /// @throws InvalidArgument when the figure is empty.
  Image rasterise() const;
  /// The figure's file in `format`.
  /// @throws InvalidArgument when the figure is empty; IoError when Cairo fails.
  std::vector<std::uint8_t> encode(FileFormat format) const;
  /// Writes the file (replacing it, atomically), in `format`.
  /// @throws as encode; IoError naming the file when it cannot be written.
  void write(const std::string& path, FileFormat format) const;
  /// As above, the format taken from the path's extension (see file_format_of).
  void write(const std::string& path) const;

  const Impl* impl() const noexcept { return impl_.get(); }

 private:
  std::shared_ptr<const Impl> impl_;
};

/// Stacks figures top to bottom, `gap` pixels apart, each with its left edge at x = 0, so
/// figures laid out with the same margin and the same view columns (a heatmap and an
/// overlay of one layout, names and style) have their panels exactly above each other.
/// The result is as wide as the widest, on `background`. Empty figures are skipped; none
/// left gives an empty Figure.
/// @throws InvalidArgument when gap < 0 or the result exceeds kMaxImagePixels.
Figure stack_figures(const std::vector<Figure>& figures, int gap = 0, Rgb background = kWhite);

/// Stacks pictures top to bottom, each with its left edge at x = 0 (as stack_figures),
/// `gap` pixels apart, on `background` (the demo's summary picture). Empty pictures are
/// skipped; none left gives an empty Image.
/// @throws InvalidArgument when gap < 0 or the result exceeds kMaxImagePixels.
Image stack_vertical(const std::vector<Image>& images, int gap = 0, Rgb background = kWhite);

// ---------------------------------------------------------------------------------------
// Figures of a selection

/// What every figure shares: the font, spacing and the two neutral colours.
struct FigureStyle {
  std::string font_family = "DejaVu Sans";  ///< any fontconfig family; missing: a fallback
  double font_size = 14.0;                  ///< pixels per em of every label (4 to 128)
  int margin = 12;                          ///< blank border around the picture, in pixels
  int gap = 8;  ///< space between views, and between a label row and what it names
  Rgb background = kWhite;
  Rgb foreground{34, 34, 34};  ///< text, axes and ticks
};

/// Advance width in pixels of the widest line of `text` ('\n' separates lines) in the
/// style's font, as the figures measure it (Cairo's text extents, unhinted metrics).
/// @throws InvalidArgument when the style's font size is out of range.
double text_width(const std::string& text, const FigureStyle& style = {});
/// Height of one line of text in the style's font: its ascent + descent, in pixels.
double line_height(const FigureStyle& style = {});

/// How a heatmap maps values to colours.
enum class ValueRange {
  unit,  ///< [0, 1], values outside are clamped (sigmoid scores, minmax-normalised Ŝ)
  data,  ///< [min, max] of the finite values of all views together, so views compare
};

/// Where a view's camera image lies over its patch grid, in patch units: the image's
/// content covers columns [x0, x1) and rows [y0, y1) of the grid (fractions allowed);
/// the rest of the grid is padding, drawn black as the encoder sees it. The default
/// (x1 or y1 <= x0 or y0) stretches the image over the whole grid.
struct ImagePlacement {
  double x0 = 0;
  double y0 = 0;
  double x1 = 0;
  double y1 = 0;
  bool stretched() const noexcept { return !(x1 > x0 && y1 > y0); }
};

/// The placement that registers a src_width x src_height camera image with a view's
/// grid the way the encoder's resize put it there (annotate's ImageResize, the same map
/// its boxes went through): `mode` plain stretches it over the grid; with_pad keeps its
/// aspect ratio, centred, padded, with openpi's integer rounding on a grid of
/// `patch_width` x `patch_height` encoder pixels per patch; none gives the default
/// (stretched).
/// @throws InvalidArgument for a size < 1 (as ImageResize).
ImagePlacement placement_for(ResizeMode mode, Index src_width, Index src_height, const Grid& grid,
                             const PatchSize& patch);

struct HeatmapOptions {
  int cell = 16;                        ///< pixels per patch side (1 to 512)
  std::string title;                    ///< above the views, e.g. "S_intra" or "refined S"
  std::vector<std::string> view_names;  ///< empty: "view 0", "view 1", …; else one per view
  ValueRange range = ValueRange::unit;
  double heat_opacity = 0.6;  ///< weight of the colour over a camera image, when one is given
  std::vector<ImagePlacement> placements;  ///< empty, or one per view (see ImagePlacement)
  FigureStyle style;
};

/// Draws one score per token as patches of `cell` pixels coloured by viridis, the views
/// side by side in view columns (see below), a title row, one name per view, and a
/// vertical legend bar on the right labelled with the range's minimum, middle and maximum.
/// Non-finite scores are drawn mid-grey (128, 128, 128), which viridis never produces.
///
/// View columns, shared with the overlay so the two line up when stacked: column v is
/// as wide as the widest of its patches, its name + style.gap and the label
/// "kept N_v/N_v" + style.gap; columns start at style.margin, style.gap apart.
///
/// @param[in] layout     the V grids; values[g] belongs to token g = off_v + r*W_v + c
/// @param[in] values     N scores in global view-major raster order (S_intra or Ŝ)
/// @param[in] count      must equal layout.num_tokens()
/// @param[in] images     empty, or one camera image per view (an empty Image: none for that
///                       view); each is placed on its grid as options.placements says and
///                       the colours are laid over it with opacity heat_opacity
/// @param[out] view_rects  if given, receives where each view's patches were drawn
/// @throws InvalidArgument when count != N, names, images or placements do not number V,
///         or an option is out of range; messages name the quantity and both values.
/// @note Thread safety: a pure function of its arguments.
Figure heatmap_figure(const ViewLayout& layout, const float* values, std::size_t count,
                      const std::vector<Image>& images = {}, const HeatmapOptions& options = {},
                      std::vector<Rect>* view_rects = nullptr);
Figure heatmap_figure(const ViewLayout& layout, const double* values, std::size_t count,
                      const std::vector<Image>& images = {}, const HeatmapOptions& options = {},
                      std::vector<Rect>* view_rects = nullptr);

/// heatmap_figure, rasterised.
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
  int cell = 16;                           ///< pixels per patch side (1 to 512)
  std::string title;                       ///< above the views
  std::vector<std::string> view_names;     ///< empty: "view 0", …; else one per view
  double pruned_brightness = 0.3;          ///< pruned patches are scaled to this brightness
  int outline_width = 2;                   ///< border drawn around kept regions (0: none)
  Rgb outline{255, 64, 0};                 ///< its colour
  Rgb canvas{200, 200, 200};               ///< a view without a camera image is this grey
  std::vector<ImagePlacement> placements;  ///< empty, or one per view (see ImagePlacement)
  FigureStyle style;
};

/// Shows which tokens survive: per view the camera image (placed on the grid as
/// options.placements says) or a neutral grey canvas with a faint patch grid, pruned
/// patches dimmed to pruned_brightness, the boundary of the kept patches outlined inside
/// the kept patches, views in the same columns as heatmap_figure, "kept k/N_v" under
/// each view and a caption with K.
///
/// @param[in] kept    the K kept global indices, strictly ascending, each in [0, N)
///                    (Selection::kept)
/// @param[in] images  empty, or one per view (an empty Image: canvas for that view)
/// @param[out] view_rects  if given, receives where each view's patches were drawn
/// @throws InvalidArgument when kept is not strictly ascending or out of range, names,
///         images or placements do not number V, or an option is out of range.
/// @note Thread safety: a pure function of its arguments.
Figure kept_overlay_figure(const ViewLayout& layout, const Index* kept, std::size_t count,
                           const std::vector<Image>& images = {},
                           const OverlayOptions& options = {},
                           std::vector<Rect>* view_rects = nullptr);
/// kept_overlay_figure, rasterised.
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
  Phase() = default;
  Phase(Index first, Index last, std::string label_text, std::string lane_name = {})
      : first_frame(first),
        last_frame(last),
        label(std::move(label_text)),
        lane(std::move(lane_name)) {}

  Index first_frame = 0;
  Index last_frame = 0;
  std::string label;
  /// The row of bands it belongs to, named at the left of that row (e.g. "arm 1"): bands
  /// of different lanes may overlap in time, those of one lane should not. Empty: the
  /// unnamed lane.
  std::string lane;
};

struct TimelineOptions {
  std::string title;
  std::vector<std::string> camera_names;  ///< empty: "view 0", …; else one per camera
  std::vector<Phase> phases;              ///< bands behind the lines, labelled above the plot
  int plot_width = 640;                   ///< size of the plot area in pixels (>= 32)
  int plot_height = 240;                  ///< (>= 32)
  int line_width = 2;                     ///< 1 to 16
  std::string x_label = "frame";
  std::string y_label = "S_inter";  ///< written upwards beside the y axis
  FigureStyle style;
};

/// Plots S_inter of each camera over the frames of an episode: one polyline per camera in
/// category_colour(v), on axes with ticks (frames on x, 0..1 on y, light grid lines), a
/// legend with one entry per camera right of the plot, and optional phase bands.
///
/// Phases: one lane per distinct Phase::lane (in order of first appearance), each a strip
/// above the plot with the lane's name at its left; a band's label is centred over its
/// frames in that strip, or moved to a further row of the strip when it would touch
/// another label, so no label is cut or overlaps; a coloured bar under the label marks
/// its frames. Inside the plot each band is shaded (translucent, so bands of two lanes at
/// once both show); one colour per distinct label.
///
/// Frame f is drawn at x = plot.x + round(f*(plot.width-1)/(frames-1)) + 0.5 (the middle
/// for a single frame), score s at y = plot.y + round((1-s)*(plot.height-1)) + 0.5, i.e.
/// the centre of that pixel; scores are clamped to [0, 1] and a non-finite score breaks
/// its line.
///
/// @param[in] scores  frames x views, row-major: scores[f*views + v] is camera v at frame f
/// @param[out] plot_area  if given, receives the plot rectangle (`plot` above)
/// @throws InvalidArgument when frames or views is < 1, names do not number the views, a
///         phase is empty or outside [0, frames), or an option is out of range.
/// @note Thread safety: a pure function of its arguments.
Figure inter_timeline_figure(const float* scores, Index frames, Index views,
                             const TimelineOptions& options = {}, Rect* plot_area = nullptr);
Figure inter_timeline_figure(const double* scores, Index frames, Index views,
                             const TimelineOptions& options = {}, Rect* plot_area = nullptr);
/// inter_timeline_figure, rasterised.
Image render_inter_timeline(const float* scores, Index frames, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);
Image render_inter_timeline(const double* scores, Index frames, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);
/// As above with the frames x views matrix in a vector; its size must be a multiple of views.
Image render_inter_timeline(const std::vector<float>& scores, Index views,
                            const TimelineOptions& options = {}, Rect* plot_area = nullptr);

}  // namespace bfa::viz
