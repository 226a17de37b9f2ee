#pragma once
// The drawing surface of bfa::viz's figures: a Cairo recording surface with the figure's
// font, that measures labels, draws them and remembers their boxes, and becomes a Figure.
// Internal: nothing outside src/viz includes Cairo.
#include <cairo.h>

#include <mutex>
#include <utility>

#include "common.hpp"

namespace bfa::viz {

struct Figure::Impl {
  int width = 0;
  int height = 0;
  Rgb background = kWhite;
  std::vector<TextBox> boxes;
  cairo_surface_t* recording = nullptr;      // owned: the drawing
  std::vector<cairo_surface_t*> referenced;  // owned references to what it paints from
  std::vector<Figure> parts;                 // the figures a stack paints (kept alive with it)
  // Replaying a recording surface may build its index on first use: one replay at a time
  // of this drawing and of the parts it paints (recursive: a stack may hold one part twice).
  mutable std::recursive_mutex replaying;
  Impl() = default;
  Impl(const Impl&) = delete;
  Impl& operator=(const Impl&) = delete;
  ~Impl();
};

namespace internal {

/// Where a label goes relative to the point given.
enum class Anchor { left, centre, right };

class Canvas {
 public:
  explicit Canvas(const FigureStyle& style);
  Canvas(const Canvas&) = delete;
  Canvas& operator=(const Canvas&) = delete;
  ~Canvas();

  /// Advance width of the widest line of `text`.
  double text_width(const std::string& text);
  /// Ascent + descent of the font: the height of one line's box.
  double line_height() const noexcept { return ascent_ + descent_; }
  /// Height of `text`'s box: one line_height per line (0 for "").
  double text_height(const std::string& text) const;

  /// Draws `text` (lines separated by '\n') with the top of its box at y and its left
  /// edge, centre or right edge at x, and records the box.
  TextBox text(double x, double y, const std::string& text, Rgb colour,
               Anchor anchor = Anchor::left);
  /// One line written upwards (rotated a quarter turn anticlockwise), its box's left edge
  /// at x and its centre at height y_centre.
  TextBox text_up(double x, double y_centre, const std::string& text, Rgb colour);

  void fill(double x, double y, double w, double h, Rgb colour, double alpha = 1.0);
  void fill(const Rect& r, Rgb colour, double alpha = 1.0) {
    fill(r.x, r.y, r.width, r.height, colour, alpha);
  }
  /// A 1-px frame just outside `inner`.
  void frame_around(const Rect& inner, Rgb colour);
  /// An anti-aliased polyline with round joins and caps; one point draws a dot.
  void polyline(const std::vector<std::pair<double, double>>& points, double width, Rgb colour);
  /// Paints `image` scaled into the box (x, y, w, h), bilinear/area filtered, edges
  /// extended (no dark seam), clipped to the box and to `clip`.
  void image(const Image& image, double x, double y, double w, double h, const Rect& clip);

  void clip(const Rect& r);
  void unclip();

  /// The drawing as a figure of width x height on `background`.
  Figure finish(int width, int height, Rgb background);

 private:
  cairo_surface_t* surface_ = nullptr;
  cairo_t* cr_ = nullptr;
  double ascent_ = 0;
  double descent_ = 0;
  std::vector<TextBox> boxes_;
  std::vector<cairo_surface_t*> referenced_;
};

/// Sets a Cairo source colour from an Rgb.
inline void set_source(cairo_t* cr, Rgb c, double alpha = 1.0) {
  cairo_set_source_rgba(cr, c.r / 255.0, c.g / 255.0, c.b / 255.0, alpha);
}

}  // namespace internal
}  // namespace bfa::viz
