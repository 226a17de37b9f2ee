// bfa::viz's figures of one observation: the score heatmap and the kept-token overlay,
// which share their view columns so that stacked they line up.
#include "canvas.hpp"

namespace bfa::viz {
namespace {

using internal::Anchor;
using internal::Canvas;
using internal::check_cell;
using internal::check_images;
using internal::check_layout;
using internal::check_names;
using internal::format_value;
using internal::name_of;
using internal::panel_size;
using internal::scaled;

constexpr Rgb kNonFinite{128, 128, 128};
constexpr Rgb kPadding = kBlack;  // what the encoder sees around a padded image

int ceil_px(double v) {
  return static_cast<int>(std::ceil(v - 1e-9));
}

/// The view columns and label rows both figures share: the title, the names' row, then
/// the panels, at the same places in both, so that stacked they line up.
struct Columns {
  std::vector<Rect> panels;  // x, y and size
  std::vector<std::string> names;
  int right = 0;  // right edge of the last column
  int max_height = 0;
  int line = 0;     // height of a label row
  int names_y = 0;  // top of the names' row
  int panel_y = 0;  // top of the panels
};

Columns view_columns(Canvas& canvas, const ViewLayout& layout,
                     const std::vector<std::string>& names, int cell, const std::string& title,
                     const FigureStyle& st) {
  const Index views = layout.num_views();
  Columns c;
  c.panels.resize(static_cast<std::size_t>(views));
  c.names.resize(static_cast<std::size_t>(views));
  int x = st.margin;
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    c.names[k] = name_of(names, v);
    c.panels[k] = panel_size(layout, v, cell);
    c.panels[k].x = x;
    // The widest "kept k/N_v" has k = N_v; a name or count wider than its view keeps a
    // gap's room, so neighbouring labels stay apart.
    const std::string widest_count =
        detail::concat("kept ", layout.view_size(v), "/", layout.view_size(v));
    x += std::max({c.panels[k].width, ceil_px(canvas.text_width(c.names[k])) + st.gap,
                   ceil_px(canvas.text_width(widest_count)) + st.gap}) +
         st.gap;
    c.max_height = std::max(c.max_height, c.panels[k].height);
  }
  c.right = x - st.gap;
  c.line = ceil_px(canvas.line_height());
  const int title_h = title.empty() ? 0 : ceil_px(canvas.text_height(title)) + st.gap;
  c.names_y = st.margin + title_h;
  c.panel_y = c.names_y + c.line + st.gap / 2;
  for (Rect& p : c.panels) p.y = c.panel_y;
  return c;
}

void check_placements(const std::vector<ImagePlacement>& placements, Index views) {
  BFA_CHECK(placements.empty() || static_cast<Index>(placements.size()) == views, "placements has ",
            placements.size(), " entries but the layout has V=", views,
            " views (give none or one each)");
  for (std::size_t i = 0; i < placements.size(); ++i) {
    const ImagePlacement& p = placements[i];
    BFA_CHECK(
        std::isfinite(p.x0) && std::isfinite(p.x1) && std::isfinite(p.y0) && std::isfinite(p.y1),
        "placements[", i, "] has a non-finite coordinate");
  }
}

/// Paints view v's camera image over its panel: padding black, the image where its
/// placement puts it.
void paint_camera(Canvas& canvas, const Image& image, const Rect& p, int cell,
                  const std::vector<ImagePlacement>& placements, std::size_t v) {
  canvas.fill(p, kPadding);
  const ImagePlacement pl = placements.empty() ? ImagePlacement{} : placements[v];
  if (pl.stretched()) {
    canvas.image(image, p.x, p.y, p.width, p.height, p);
  } else {
    canvas.image(image, p.x + pl.x0 * cell, p.y + pl.y0 * cell, (pl.x1 - pl.x0) * cell,
                 (pl.y1 - pl.y0) * cell, p);
  }
}

template <class T>
Figure heatmap_impl(const ViewLayout& layout, const T* values, std::size_t count,
                    const std::vector<Image>& images, const HeatmapOptions& opt,
                    std::vector<Rect>* view_rects) {
  check_layout(layout);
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
  check_placements(opt.placements, views);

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
  Canvas canvas(st);
  const Columns cols = view_columns(canvas, layout, opt.view_names, opt.cell, opt.title, st);
  const int line = cols.line, names_y = cols.names_y, panel_y = cols.panel_y;

  // Legend: a vertical bar as tall as the views (at least room for its three labels).
  const int bar_x = cols.right + 2 * st.gap;
  const int bar_w = std::max(4, static_cast<int>(std::lround(0.6 * st.font_size)));
  const int bar_h = std::max(cols.max_height, 3 * line + 2 * st.gap);
  const int tick = std::max(2, static_cast<int>(std::lround(0.2 * st.font_size)));
  const int label_x = bar_x + bar_w + 1 + tick + 2;
  const std::string labels[3] = {format_value(hi, hi - lo), format_value(0.5 * (lo + hi), hi - lo),
                                 format_value(lo, hi - lo)};
  const int tick_y[3] = {panel_y, panel_y + (bar_h - 1) / 2, panel_y + bar_h - 1};
  int label_w = 0;
  for (const std::string& l : labels) label_w = std::max(label_w, ceil_px(canvas.text_width(l)));

  const int width = std::max(
      {label_x + label_w + st.margin, 2 * st.margin + ceil_px(canvas.text_width(opt.title))});
  // The bottom label is centred on its tick: room for its lower half.
  const int height = std::max(panel_y + std::max(cols.max_height, bar_h) + st.margin,
                              tick_y[2] + (line + 1) / 2 + std::max(st.margin, 1));

  if (!opt.title.empty()) canvas.text(st.margin, st.margin, opt.title, st.foreground);
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    const Rect& p = cols.panels[k];
    canvas.text(p.x, names_y, cols.names[k], st.foreground);
    const bool has_image = !images.empty() && !images[k].empty();
    if (has_image) paint_camera(canvas, images[k], p, opt.cell, opt.placements, k);
    const Grid& g = layout.grid(v);
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) {
        const double value = static_cast<double>(values[layout.global(v, r, c)]);
        const Rgb colour = std::isfinite(value) ? viridis((value - lo) / (hi - lo)) : kNonFinite;
        canvas.fill(p.x + static_cast<int>(c) * opt.cell, p.y + static_cast<int>(r) * opt.cell,
                    opt.cell, opt.cell, colour, has_image ? opt.heat_opacity : 1.0);
      }
  }

  for (int yy = 0; yy < bar_h; ++yy) {
    const double t = bar_h == 1 ? 1.0 : 1.0 - static_cast<double>(yy) / (bar_h - 1);
    canvas.fill(bar_x, panel_y + yy, bar_w, 1, viridis(t));
  }
  canvas.frame_around(Rect{bar_x, panel_y, bar_w, bar_h}, st.foreground);
  for (int i = 0; i < 3; ++i) {
    canvas.fill(bar_x + bar_w + 1, tick_y[i], tick, 1, st.foreground);
    canvas.text(label_x, tick_y[i] + 0.5 - canvas.line_height() / 2, labels[i], st.foreground);
  }

  if (view_rects) *view_rects = cols.panels;
  return canvas.finish(width, height, st.background);
}

}  // namespace

ImagePlacement placement_for(ResizeMode mode, Index src_width, Index src_height, const Grid& grid,
                             const PatchSize& patch) {
  BFA_CHECK(grid.rows >= 1 && grid.cols >= 1, "the grid is ", grid.rows, "x", grid.cols,
            " but both sides must be >= 1");
  BFA_CHECK(patch.width >= 1 && patch.height >= 1, "the patch is ", patch.width, "x", patch.height,
            " pixels but both sides must be >= 1");
  const Index w = grid.cols * patch.width, h = grid.rows * patch.height;
  if (mode == ResizeMode::none) return ImagePlacement{};
  if (mode == ResizeMode::plain) {
    (void)ImageResize::plain(src_width, src_height, w, h);  // the same checks
    return ImagePlacement{0, 0, static_cast<double>(grid.cols), static_cast<double>(grid.rows)};
  }
  const ImageResize r = ImageResize::with_pad(src_width, src_height, w, h);
  const double pw = static_cast<double>(patch.width), ph = static_cast<double>(patch.height);
  return ImagePlacement{r.pad_left() / pw, r.pad_top() / ph,
                        (r.pad_left() + r.resized_width()) / pw,
                        (r.pad_top() + r.resized_height()) / ph};
}

Figure heatmap_figure(const ViewLayout& layout, const float* values, std::size_t count,
                      const std::vector<Image>& images, const HeatmapOptions& options,
                      std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects);
}

Figure heatmap_figure(const ViewLayout& layout, const double* values, std::size_t count,
                      const std::vector<Image>& images, const HeatmapOptions& options,
                      std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects);
}

Image render_heatmap(const ViewLayout& layout, const float* values, std::size_t count,
                     const std::vector<Image>& images, const HeatmapOptions& options,
                     std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects).rasterise();
}

Image render_heatmap(const ViewLayout& layout, const double* values, std::size_t count,
                     const std::vector<Image>& images, const HeatmapOptions& options,
                     std::vector<Rect>* view_rects) {
  return heatmap_impl(layout, values, count, images, options, view_rects).rasterise();
}

// ---------------------------------------------------------------------------------------
// Kept-token overlay

Figure kept_overlay_figure(const ViewLayout& layout, const Index* kept, std::size_t count,
                           const std::vector<Image>& images, const OverlayOptions& opt,
                           std::vector<Rect>* view_rects) {
  check_layout(layout);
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
  check_placements(opt.placements, views);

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
  Canvas canvas(st);
  const Columns cols = view_columns(canvas, layout, opt.view_names, opt.cell, opt.title, st);
  const int line = cols.line, names_y = cols.names_y, panel_y = cols.panel_y;
  const int counts_y = panel_y + cols.max_height + st.gap / 2;
  const int caption_y = counts_y + line + st.gap / 2;
  char percent[32];
  std::snprintf(percent, sizeof percent, "%.1f%%", 100.0 * static_cast<double>(count) / n);
  const std::string caption =
      detail::concat("K = ", count, " of ", n, " tokens kept (", percent, ")");

  const int width =
      std::max({cols.right + st.margin, 2 * st.margin + ceil_px(canvas.text_width(caption)),
                2 * st.margin + ceil_px(canvas.text_width(opt.title))});
  const int height = caption_y + line + st.margin;

  if (!opt.title.empty()) canvas.text(st.margin, st.margin, opt.title, st.foreground);
  const Rgb grid_line = scaled(opt.canvas, 0.9);
  const double dim = 1.0 - opt.pruned_brightness;
  for (Index v = 0; v < views; ++v) {
    const auto k = static_cast<std::size_t>(v);
    const Rect& p = cols.panels[k];
    const Grid& g = layout.grid(v);
    canvas.text(p.x, names_y, cols.names[k], st.foreground);
    canvas.text(p.x, counts_y, detail::concat("kept ", per_view[k], "/", layout.view_size(v)),
                st.foreground);
    const int cell = opt.cell;
    if (!images.empty() && !images[k].empty()) {
      paint_camera(canvas, images[k], p, cell, opt.placements, k);
    } else {
      // Without a picture, a faint patch grid shows where the tokens are.
      canvas.fill(p, opt.canvas);
      if (cell >= 4)
        for (Index r = 0; r < g.rows; ++r)
          for (Index c = 0; c < g.cols; ++c) {
            const int cx = p.x + static_cast<int>(c) * cell;
            const int cy = p.y + static_cast<int>(r) * cell;
            canvas.fill(cx, cy, cell, 1, grid_line);
            canvas.fill(cx, cy, 1, cell, grid_line);
          }
    }
    auto kept_at = [&](Index r, Index c) {
      return r >= 0 && c >= 0 && r < g.rows && c < g.cols &&
             is_kept[static_cast<std::size_t>(layout.global(v, r, c))] != 0;
    };
    const int ow = std::min(opt.outline_width, cell);
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) {
        const int cx = p.x + static_cast<int>(c) * cell;
        const int cy = p.y + static_cast<int>(r) * cell;
        if (!kept_at(r, c)) {
          if (dim > 0) canvas.fill(cx, cy, cell, cell, kBlack, dim);
          continue;
        }
        // Outline only where the kept region ends, so a block of kept patches reads as one
        // region and the picture inside it stays visible.
        if (ow == 0) continue;
        if (!kept_at(r - 1, c)) canvas.fill(cx, cy, cell, ow, opt.outline);
        if (!kept_at(r + 1, c)) canvas.fill(cx, cy + cell - ow, cell, ow, opt.outline);
        if (!kept_at(r, c - 1)) canvas.fill(cx, cy, ow, cell, opt.outline);
        if (!kept_at(r, c + 1)) canvas.fill(cx + cell - ow, cy, ow, cell, opt.outline);
      }
  }
  canvas.text(st.margin, caption_y, caption, st.foreground);

  if (view_rects) *view_rects = cols.panels;
  return canvas.finish(width, height, st.background);
}

Image render_kept_overlay(const ViewLayout& layout, const Index* kept, std::size_t count,
                          const std::vector<Image>& images, const OverlayOptions& options,
                          std::vector<Rect>* view_rects) {
  return kept_overlay_figure(layout, kept, count, images, options, view_rects).rasterise();
}

}  // namespace bfa::viz
