// bfa::viz's figures: the Cairo canvas they are drawn on, and their PNG, SVG and PDF files.
#include "canvas.hpp"

#include <cairo-pdf.h>
#include <cairo-svg.h>

#include <cctype>

#include "bfa/io/file.hpp"

namespace bfa::viz {

Figure::Impl::~Impl() {
  if (recording) cairo_surface_destroy(recording);
  for (cairo_surface_t* s : referenced) cairo_surface_destroy(s);
}

namespace internal {
namespace {

std::vector<std::string> split_lines(const std::string& text) {
  std::vector<std::string> lines(1);
  for (const char c : text) {
    if (c == '\n')
      lines.emplace_back();
    else
      lines.back() += c;
  }
  return lines;
}

void check_cairo(cairo_status_t status, const char* what) {
  if (status != CAIRO_STATUS_SUCCESS)
    detail::fail<IoError>(
        detail::concat("Cairo could not ", what, ": ", cairo_status_to_string(status)));
}

}  // namespace

Canvas::Canvas(const FigureStyle& style) {
  check_style(style);
  surface_ = cairo_recording_surface_create(CAIRO_CONTENT_COLOR_ALPHA, nullptr);
  cr_ = cairo_create(surface_);
  check_cairo(cairo_status(cr_), "start a drawing");
  // Unhinted metrics and greyscale anti-aliasing: a label measures the same on every
  // surface it is drawn on (raster or vector), and the pixels do not depend on the display.
  cairo_font_options_t* fo = cairo_font_options_create();
  cairo_font_options_set_hint_metrics(fo, CAIRO_HINT_METRICS_OFF);
  cairo_font_options_set_hint_style(fo, CAIRO_HINT_STYLE_NONE);
  cairo_font_options_set_antialias(fo, CAIRO_ANTIALIAS_GRAY);
  cairo_set_font_options(cr_, fo);
  cairo_font_options_destroy(fo);
  // The toy text API: fontconfig resolves the family and substitutes an installed font
  // when it is missing.
  cairo_select_font_face(cr_, style.font_family.c_str(), CAIRO_FONT_SLANT_NORMAL,
                         CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_font_size(cr_, style.font_size);
  cairo_font_extents_t fe;
  cairo_font_extents(cr_, &fe);
  ascent_ = fe.ascent;
  descent_ = fe.descent;
  if (!(ascent_ + descent_ > 0)) {  // no usable font at all: keep the layout sane
    ascent_ = 0.8 * style.font_size;
    descent_ = 0.2 * style.font_size;
  }
  cairo_set_line_join(cr_, CAIRO_LINE_JOIN_ROUND);
  cairo_set_line_cap(cr_, CAIRO_LINE_CAP_ROUND);
}

Canvas::~Canvas() {
  if (cr_) cairo_destroy(cr_);
  if (surface_) cairo_surface_destroy(surface_);
  for (cairo_surface_t* s : referenced_) cairo_surface_destroy(s);
}

double Canvas::text_width(const std::string& text) {
  double w = 0;
  for (const std::string& line : split_lines(text)) {
    if (line.empty()) continue;
    cairo_text_extents_t te;
    cairo_text_extents(cr_, line.c_str(), &te);
    w = std::max(w, te.x_advance);
  }
  return w;
}

double Canvas::text_height(const std::string& text) const {
  if (text.empty()) return 0;
  return line_height() * static_cast<double>(1 + std::count(text.begin(), text.end(), '\n'));
}

TextBox Canvas::text(double x, double y, const std::string& text, Rgb colour, Anchor anchor) {
  const double w = text_width(text);
  const double left = anchor == Anchor::left ? x : anchor == Anchor::centre ? x - w / 2 : x - w;
  set_source(cr_, colour);
  double baseline = y + ascent_;
  for (const std::string& line : split_lines(text)) {
    if (!line.empty()) {
      const double lw = anchor == Anchor::left ? 0.0 : w - text_width(line);
      cairo_move_to(cr_, left + (anchor == Anchor::centre ? lw / 2 : lw), baseline);
      cairo_show_text(cr_, line.c_str());
    }
    baseline += line_height();
  }
  cairo_new_path(cr_);
  TextBox box{left, y, w, text_height(text), text};
  if (!text.empty()) boxes_.push_back(box);
  return box;
}

TextBox Canvas::text_up(double x, double y_centre, const std::string& text, Rgb colour) {
  const double w = text_width(text);
  cairo_save(cr_);
  cairo_translate(cr_, x + ascent_, y_centre + w / 2);
  cairo_rotate(cr_, -M_PI / 2);
  set_source(cr_, colour);
  cairo_move_to(cr_, 0, 0);
  cairo_show_text(cr_, text.c_str());
  cairo_new_path(cr_);
  cairo_restore(cr_);
  TextBox box{x, y_centre - w / 2, line_height(), w, text};
  if (!text.empty()) boxes_.push_back(box);
  return box;
}

void Canvas::fill(double x, double y, double w, double h, Rgb colour, double alpha) {
  if (w <= 0 || h <= 0) return;
  set_source(cr_, colour, alpha);
  cairo_rectangle(cr_, x, y, w, h);
  cairo_fill(cr_);
}

void Canvas::frame_around(const Rect& in, Rgb colour) {
  fill(in.x - 1, in.y - 1, in.width + 2, 1, colour);
  fill(in.x - 1, in.y + in.height, in.width + 2, 1, colour);
  fill(in.x - 1, in.y, 1, in.height, colour);
  fill(in.x + in.width, in.y, 1, in.height, colour);
}

void Canvas::polyline(const std::vector<std::pair<double, double>>& points, double width,
                      Rgb colour) {
  if (points.empty()) return;
  set_source(cr_, colour);
  cairo_set_line_width(cr_, width);
  cairo_move_to(cr_, points[0].first, points[0].second);
  if (points.size() == 1) {
    // A lone sample: a round dot a little wider than the line.
    cairo_new_path(cr_);
    cairo_arc(cr_, points[0].first, points[0].second, 0.5 * width + 1.0, 0, 2 * M_PI);
    cairo_fill(cr_);
    return;
  }
  for (std::size_t i = 1; i < points.size(); ++i)
    cairo_line_to(cr_, points[i].first, points[i].second);
  cairo_stroke(cr_);
}

void Canvas::image(const Image& im, double x, double y, double w, double h, const Rect& clip) {
  if (im.empty() || w <= 0 || h <= 0) return;
  cairo_surface_t* s = cairo_image_surface_create(CAIRO_FORMAT_RGB24, im.width, im.height);
  check_cairo(cairo_surface_status(s), "hold a camera image");
  cairo_surface_flush(s);
  unsigned char* data = cairo_image_surface_get_data(s);
  const int stride = cairo_image_surface_get_stride(s);
  for (int yy = 0; yy < im.height; ++yy) {
    auto* row = reinterpret_cast<std::uint32_t*>(data + static_cast<std::ptrdiff_t>(yy) * stride);
    for (int xx = 0; xx < im.width; ++xx) {
      const Rgb c = im.pixel(xx, yy);
      row[xx] = 0xFF000000u | (std::uint32_t{c.r} << 16) | (std::uint32_t{c.g} << 8) | c.b;
    }
  }
  cairo_surface_mark_dirty(s);
  referenced_.push_back(s);
  cairo_save(cr_);
  cairo_rectangle(cr_, clip.x, clip.y, clip.width, clip.height);
  cairo_clip(cr_);
  cairo_rectangle(cr_, x, y, w, h);
  cairo_clip(cr_);
  cairo_translate(cr_, x, y);
  cairo_scale(cr_, w / im.width, h / im.height);
  cairo_set_source_surface(cr_, s, 0, 0);
  cairo_pattern_set_filter(cairo_get_source(cr_), CAIRO_FILTER_GOOD);
  cairo_pattern_set_extend(cairo_get_source(cr_), CAIRO_EXTEND_PAD);
  cairo_paint(cr_);
  cairo_restore(cr_);
}

void Canvas::clip(const Rect& r) {
  cairo_save(cr_);
  cairo_rectangle(cr_, r.x, r.y, r.width, r.height);
  cairo_clip(cr_);
}

void Canvas::unclip() {
  cairo_restore(cr_);
}

Figure Canvas::finish(int width, int height, Rgb background) {
  checked_pixels(width, height, "the figure");
  check_cairo(cairo_status(cr_), "draw the figure");
  auto impl = std::make_shared<Figure::Impl>();
  impl->width = width;
  impl->height = height;
  impl->background = background;
  impl->boxes = std::move(boxes_);
  cairo_destroy(cr_);
  cr_ = nullptr;
  impl->recording = surface_;
  surface_ = nullptr;
  impl->referenced = std::move(referenced_);
  referenced_.clear();
  return Figure(std::move(impl));
}

namespace {

/// Draws a figure's background and its drawing onto `cr` at (x, y).
void lock_all(const Figure::Impl& f, std::vector<std::unique_lock<std::recursive_mutex>>& locks) {
  locks.emplace_back(f.replaying);
  for (const Figure& part : f.parts) lock_all(*part.impl(), locks);
}

void replay(cairo_t* cr, const Figure::Impl& f, double x, double y) {
  std::vector<std::unique_lock<std::recursive_mutex>> locks;
  lock_all(f, locks);
  set_source(cr, f.background);
  cairo_rectangle(cr, x, y, f.width, f.height);
  cairo_fill(cr);
  cairo_save(cr);
  cairo_rectangle(cr, x, y, f.width, f.height);
  cairo_clip(cr);
  cairo_set_source_surface(cr, f.recording, x, y);
  cairo_paint(cr);
  cairo_restore(cr);
}

cairo_status_t append_bytes(void* closure, const unsigned char* data, unsigned int length) {
  auto* out = static_cast<std::vector<std::uint8_t>*>(closure);
  out->insert(out->end(), data, data + length);
  return CAIRO_STATUS_SUCCESS;
}

const Figure::Impl& drawn(const Figure& f, const char* what) {
  BFA_CHECK(!f.empty(), "cannot ", what, " an empty figure (", f.width(), " x ", f.height(), ")");
  return *f.impl();
}

}  // namespace
}  // namespace internal

// ---------------------------------------------------------------------------------------
// Figure

int Figure::width() const noexcept {
  return impl_ ? impl_->width : 0;
}

int Figure::height() const noexcept {
  return impl_ ? impl_->height : 0;
}

const std::vector<TextBox>& Figure::text_boxes() const noexcept {
  static const std::vector<TextBox> none;
  return impl_ ? impl_->boxes : none;
}

Image Figure::rasterise() const {
  const Impl& f = internal::drawn(*this, "rasterise");
  cairo_surface_t* s = cairo_image_surface_create(CAIRO_FORMAT_RGB24, f.width, f.height);
  cairo_t* cr = cairo_create(s);
  internal::replay(cr, f, 0, 0);
  const cairo_status_t status = cairo_status(cr);
  cairo_destroy(cr);
  cairo_surface_flush(s);
  if (status != CAIRO_STATUS_SUCCESS) {
    cairo_surface_destroy(s);
    internal::check_cairo(status, "rasterise the figure");
  }
  Image out(f.width, f.height);
  const unsigned char* data = cairo_image_surface_get_data(s);
  const int stride = cairo_image_surface_get_stride(s);
  for (int y = 0; y < f.height; ++y) {
    const auto* row =
        reinterpret_cast<const std::uint32_t*>(data + static_cast<std::ptrdiff_t>(y) * stride);
    for (int x = 0; x < f.width; ++x)
      out.set_pixel(x, y,
                    Rgb{static_cast<std::uint8_t>(row[x] >> 16),
                        static_cast<std::uint8_t>(row[x] >> 8), static_cast<std::uint8_t>(row[x])});
  }
  cairo_surface_destroy(s);
  return out;
}

std::vector<std::uint8_t> Figure::encode(FileFormat format) const {
  const Impl& f = internal::drawn(*this, "encode");
  if (format == FileFormat::png) return encode_png(rasterise());
  std::vector<std::uint8_t> bytes;
  cairo_surface_t* s = nullptr;
  if (format == FileFormat::svg) {
    s = cairo_svg_surface_create_for_stream(internal::append_bytes, &bytes, f.width, f.height);
#if CAIRO_VERSION >= CAIRO_VERSION_ENCODE(1, 16, 0)
    cairo_svg_surface_set_document_unit(s, CAIRO_SVG_UNIT_PX);
#endif
  } else {
    s = cairo_pdf_surface_create_for_stream(internal::append_bytes, &bytes, f.width, f.height);
  }
  cairo_t* cr = cairo_create(s);
  internal::replay(cr, f, 0, 0);
  cairo_status_t status = cairo_status(cr);
  cairo_destroy(cr);
  cairo_surface_finish(s);
  if (status == CAIRO_STATUS_SUCCESS) status = cairo_surface_status(s);
  cairo_surface_destroy(s);
  internal::check_cairo(status, format == FileFormat::svg ? "write SVG" : "write PDF");
  return bytes;
}

void Figure::write(const std::string& path, FileFormat format) const {
  io::write_file_atomically(path, encode(format));
}

void Figure::write(const std::string& path) const {
  write(path, file_format_of(path));
}

FileFormat parse_file_format(const std::string& name) {
  if (name == "png") return FileFormat::png;
  if (name == "svg") return FileFormat::svg;
  if (name == "pdf") return FileFormat::pdf;
  detail::fail<InvalidArgument>(
      detail::concat("picture format '", name, "' is none of png, svg, pdf"));
}

FileFormat file_format_of(const std::string& path) {
  const std::size_t dot = path.find_last_of('.');
  const std::size_t slash = path.find_last_of('/');
  std::string ext;
  if (dot != std::string::npos && (slash == std::string::npos || dot > slash))
    for (const char c : path.substr(dot + 1))
      ext += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  BFA_CHECK(ext == "png" || ext == "svg" || ext == "pdf", "'", path,
            "' does not end in .png, .svg or .pdf, so its picture format is unknown");
  return parse_file_format(ext);
}

const char* file_format_name(FileFormat format) noexcept {
  switch (format) {
    case FileFormat::png:
      return "png";
    case FileFormat::svg:
      return "svg";
    case FileFormat::pdf:
      return "pdf";
  }
  return "?";
}

Figure stack_figures(const std::vector<Figure>& figures, int gap, Rgb background) {
  const Rect size = internal::stacked_size(
      figures, gap,
      [](const Figure& f) {
        return Rect{0, 0, f.width(), f.height()};
      },
      "the stacked figure");
  if (size.width == 0) return Figure();
  auto impl = std::make_shared<Figure::Impl>();
  impl->width = size.width;
  impl->height = size.height;
  impl->background = background;
  impl->recording = cairo_recording_surface_create(CAIRO_CONTENT_COLOR_ALPHA, nullptr);
  cairo_t* cr = cairo_create(impl->recording);
  int y = 0;
  for (const Figure& f : figures) {
    if (f.empty()) continue;
    internal::replay(cr, *f.impl(), 0, y);
    impl->parts.push_back(f);
    for (TextBox b : f.text_boxes()) {
      b.y += y;
      impl->boxes.push_back(std::move(b));
    }
    y += f.height() + gap;
  }
  const cairo_status_t status = cairo_status(cr);
  cairo_destroy(cr);
  internal::check_cairo(status, "stack figures");
  return Figure(std::move(impl));
}

double text_width(const std::string& text, const FigureStyle& style) {
  internal::Canvas canvas(style);
  return canvas.text_width(text);
}

double line_height(const FigureStyle& style) {
  internal::Canvas canvas(style);
  return canvas.line_height();
}

}  // namespace bfa::viz
