// bfa::viz's timeline: S_inter of each camera over an episode's frames, with the phases
// of one or more lanes (arms) as bands.
#include <map>

#include "canvas.hpp"

namespace bfa::viz {
namespace {

using internal::Anchor;
using internal::Canvas;
using internal::check_names;
using internal::check_style;
using internal::format_value;
using internal::name_of;

constexpr Rgb kGridLight{228, 228, 228};
// Band hues, laid over the plot translucently (light tints on white, mixed where the
// bands of two lanes overlap) and drawn solid as the marker under each label.
constexpr Rgb kBandHues[6] = {{66, 133, 244}, {244, 160, 0}, {52, 168, 83},
                              {171, 71, 188}, {0, 172, 193}, {255, 112, 67}};
constexpr double kBandAlpha = 0.2;

int ceil_px(double v) {
  return static_cast<int>(std::ceil(v - 1e-9));
}

/// A tick step of 1, 2 or 5 times a power of ten giving at most about `target` intervals.
Index nice_step(Index span, int target) {
  if (span <= 0) return 1;
  const double raw = static_cast<double>(span) / std::max(1, target);
  const double base = std::pow(10.0, std::floor(std::log10(std::max(raw, 1.0))));
  for (const double m : {1.0, 2.0, 5.0, 10.0})
    if (m * base >= raw) return std::max<Index>(1, static_cast<Index>(std::llround(m * base)));
  return std::max<Index>(1, static_cast<Index>(std::llround(10 * base)));
}

/// One band's label, placed in a row of its lane's strip.
struct PlacedLabel {
  std::size_t phase = 0;
  double left = 0;
  double width = 0;
  int row = 0;
};

template <class T>
Figure timeline_impl(const T* scores, Index frames, Index views, const TimelineOptions& opt,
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
  Canvas canvas(st);
  const double lh = canvas.line_height();
  const int line = ceil_px(lh);
  const int tick = std::max(3, static_cast<int>(std::lround(0.25 * st.font_size)));
  const int pw = opt.plot_width, ph = opt.plot_height;

  // y ticks: as many of 0, 0.25, ..., 1 as have room for their labels.
  std::vector<double> y_ticks = {1.0, 0.75, 0.5, 0.25, 0.0};
  if ((ph - 1) / 4.0 < lh + 2) y_ticks = {1.0, 0.5, 0.0};
  if ((ph - 1) / 2.0 < lh + 2) y_ticks = {1.0, 0.0};
  int y_label_w = 0;
  for (const double t : y_ticks)
    y_label_w = std::max(y_label_w, ceil_px(canvas.text_width(format_value(t, 1))));

  // Lanes, in order of first appearance, and one colour per distinct label.
  std::vector<std::string> lanes;
  std::vector<std::size_t> lane_of(opt.phases.size());
  std::map<std::string, std::size_t> hue_of;
  for (std::size_t i = 0; i < opt.phases.size(); ++i) {
    const Phase& p = opt.phases[i];
    const auto it = std::find(lanes.begin(), lanes.end(), p.lane);
    lane_of[i] = static_cast<std::size_t>(it - lanes.begin());
    if (it == lanes.end()) lanes.push_back(p.lane);
    hue_of.emplace(p.label, hue_of.size());
  }
  int lane_name_w = 0;
  for (const std::string& l : lanes)
    lane_name_w = std::max(lane_name_w, ceil_px(canvas.text_width(l)));

  // The left column: the y-axis title (written upwards), then tick labels and lane names
  // right-aligned against the ticks.
  const int y_title_w = opt.y_label.empty() ? 0 : line + st.gap;
  const int left_w = std::max(y_label_w, lane_name_w);
  const int plot_x = st.margin + y_title_w + left_w + 2 + tick;
  const int plot_right = plot_x + pw;
  auto frame_x = [&](double f) {
    if (frames == 1) return plot_x + (pw - 1) / 2 + 0.5;
    return plot_x + std::round(f * (pw - 1) / static_cast<double>(frames - 1)) + 0.5;
  };
  const double half = frames == 1 ? pw : 0.5 * (pw - 1) / static_cast<double>(frames - 1);
  auto band_x0 = [&](const Phase& p) {
    return std::max<double>(plot_x, std::floor(frame_x(p.first_frame) - half + 0.5));
  };
  auto band_x1 = [&](const Phase& p) {
    return std::min<double>(plot_right, std::floor(frame_x(p.last_frame) + half + 0.5) + 1);
  };

  // Labels: centred over their band, kept inside the plot's width when they fit, each in
  // the first row of its lane where it is at least a gap away from every other label.
  const int marker_h = 3;
  const int row_h = line + marker_h + 2;
  std::vector<PlacedLabel> placed;
  std::vector<int> lane_rows(lanes.size(), 0);
  for (std::size_t lane = 0; lane < lanes.size(); ++lane) {
    std::vector<std::size_t> order;
    for (std::size_t i = 0; i < opt.phases.size(); ++i)
      if (lane_of[i] == lane) order.push_back(i);
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
      return opt.phases[a].first_frame < opt.phases[b].first_frame;
    });
    std::vector<std::vector<std::pair<double, double>>> rows;
    for (const std::size_t i : order) {
      const Phase& p = opt.phases[i];
      const double w = canvas.text_width(p.label);
      double left = 0.5 * (band_x0(p) + band_x1(p)) - w / 2;
      left = std::max<double>(plot_x, std::min(left, plot_right - w));
      left = std::max<double>(left, plot_x);
      int row = 0;
      for (;; ++row) {
        if (row == static_cast<int>(rows.size())) rows.emplace_back();
        bool free = true;
        for (const auto& [a, b] : rows[static_cast<std::size_t>(row)])
          if (left < b + st.gap && a < left + w + st.gap) free = false;
        if (free) break;
      }
      rows[static_cast<std::size_t>(row)].push_back({left, left + w});
      placed.push_back({i, left, w, row});
    }
    lane_rows[lane] = static_cast<int>(rows.size());
  }

  int y = st.margin;
  const int title_y = y;
  if (!opt.title.empty()) y += ceil_px(canvas.text_height(opt.title)) + st.gap;
  std::vector<int> lane_y(lanes.size());
  for (std::size_t lane = 0; lane < lanes.size(); ++lane) {
    lane_y[lane] = y;
    y += lane_rows[lane] * row_h + (lane + 1 < lanes.size() ? st.gap / 2 : 0);
  }
  // Room above the plot for the top tick label, which is centred on the plot's top edge.
  y += (line + 1) / 2 + 2;
  // And for the y-axis title, centred on the plot, when it is longer than the plot is high.
  const double y_title_len = canvas.text_width(opt.y_label);
  y = std::max(y, st.margin + ceil_px(y_title_len / 2 - ph / 2.0));
  const Rect plot{plot_x, y, pw, ph};
  const int plot_bottom = plot.y + ph;
  auto score_y = [&](double v) {
    return plot.y + std::round((1.0 - std::clamp(v, 0.0, 1.0)) * (ph - 1)) + 0.5;
  };

  // x ticks: a step whose labels have room, a gap apart.
  const int x_label_room = ceil_px(canvas.text_width(detail::concat(frames - 1))) + 2 * st.gap;
  const Index step = nice_step(frames - 1, std::max(1, pw / std::max(1, x_label_room)));
  std::vector<Index> x_ticks;
  for (Index f = 0; f < frames; f += step) x_ticks.push_back(f);
  const int x_tick_label_y = plot_bottom + std::max(tick, (line + 1) / 2) + 2;
  const int x_axis_label_y = x_tick_label_y + line + st.gap / 2;
  double last_label_right = plot_right;
  for (const Index f : x_ticks)
    last_label_right =
        std::max(last_label_right, frame_x(f) + canvas.text_width(detail::concat(f)) / 2);

  // Legend: one entry per camera, a line sample in its colour and its name, in a box.
  std::vector<std::string> names(static_cast<std::size_t>(views));
  int name_w = 0;
  for (Index v = 0; v < views; ++v) {
    names[static_cast<std::size_t>(v)] = name_of(opt.camera_names, v);
    name_w = std::max(name_w, ceil_px(canvas.text_width(names[static_cast<std::size_t>(v)])));
  }
  const int pad = std::max(3, static_cast<int>(std::lround(0.3 * st.font_size)));
  const int sample_w = static_cast<int>(std::lround(1.6 * st.font_size));
  const int pitch = line + st.gap / 2;
  const Rect legend{std::max(plot_right + 2 * st.gap, ceil_px(last_label_right) + st.gap), plot.y,
                    pad + sample_w + pad + name_w + pad,
                    pad + static_cast<int>(views) * pitch - st.gap / 2 + pad};

  int width = std::max(legend.x + legend.width + st.margin,
                       2 * st.margin + ceil_px(canvas.text_width(opt.title)));
  for (const PlacedLabel& l : placed)
    width = std::max(width, ceil_px(l.left + l.width) + st.margin);
  const double y_title_centre = plot.y + ph / 2.0;
  const int height = std::max({x_axis_label_y + line, legend.y + legend.height, plot_bottom,
                               ceil_px(y_title_centre + y_title_len / 2)}) +
                     st.margin;

  if (!opt.title.empty()) canvas.text(st.margin, title_y, opt.title, st.foreground);
  if (!opt.y_label.empty()) canvas.text_up(st.margin, y_title_centre, opt.y_label, st.foreground);

  // Lane names, labels and their markers; then the bands inside the plot, behind the rest.
  const double names_right = plot_x - tick - 2;
  for (std::size_t lane = 0; lane < lanes.size(); ++lane)
    if (!lanes[lane].empty())
      canvas.text(names_right, lane_y[lane], lanes[lane], st.foreground, Anchor::right);
  for (const PlacedLabel& l : placed) {
    const Phase& p = opt.phases[l.phase];
    const Rgb hue = kBandHues[hue_of[p.label] % 6];
    const double top = lane_y[lane_of[l.phase]] + l.row * row_h;
    canvas.text(l.left, top, p.label, st.foreground);
    canvas.fill(band_x0(p), top + line + 1, band_x1(p) - band_x0(p), marker_h, hue);
  }
  for (std::size_t i = 0; i < opt.phases.size(); ++i) {
    const Phase& p = opt.phases[i];
    canvas.fill(band_x0(p), plot.y, band_x1(p) - band_x0(p), ph, kBandHues[hue_of[p.label] % 6],
                kBandAlpha);
  }

  // Grid lines, the axes box, ticks and tick labels.
  for (const double t : y_ticks) {
    const double yy = std::floor(score_y(t));
    canvas.fill(plot.x, yy, pw, 1, kGridLight);
    canvas.fill(plot.x - tick, yy, tick, 1, st.foreground);
    canvas.text(names_right, yy + 0.5 - lh / 2, format_value(t, 1), st.foreground, Anchor::right);
  }
  for (const Index f : x_ticks) {
    const double xx = std::floor(frame_x(f));
    canvas.fill(xx, plot.y, 1, ph, kGridLight);
    canvas.fill(xx, plot_bottom, 1, tick, st.foreground);
    canvas.text(xx + 0.5, x_tick_label_y, detail::concat(f), st.foreground, Anchor::centre);
  }
  canvas.frame_around(plot, st.foreground);
  if (!opt.x_label.empty())
    canvas.text(plot.x + pw / 2.0, x_axis_label_y, opt.x_label, st.foreground, Anchor::centre);

  // One polyline per camera and run of finite scores, in camera order (a later camera is
  // drawn over an earlier one); an isolated sample shows as a dot.
  canvas.clip(plot);
  for (Index v = 0; v < views; ++v) {
    const Rgb colour = category_colour(static_cast<int>(v));
    std::vector<std::pair<double, double>> run;
    for (Index f = 0; f <= frames; ++f) {
      const double a = f < frames ? static_cast<double>(scores[f * views + v]) : std::nan("");
      if (std::isfinite(a)) {
        run.emplace_back(frame_x(static_cast<double>(f)), score_y(a));
        continue;
      }
      canvas.polyline(run, opt.line_width, colour);
      run.clear();
    }
  }
  canvas.unclip();

  // Legend box.
  canvas.fill(legend, st.background);
  canvas.frame_around(Rect{legend.x + 1, legend.y + 1, legend.width - 2, legend.height - 2},
                      Rgb{170, 170, 170});
  for (Index v = 0; v < views; ++v) {
    const int ey = legend.y + pad + static_cast<int>(v) * pitch;
    const double mid = std::floor(ey + lh / 2) + 0.5;
    canvas.polyline({{legend.x + pad, mid}, {legend.x + pad + sample_w - 1, mid}}, opt.line_width,
                    category_colour(static_cast<int>(v)));
    canvas.text(legend.x + pad + sample_w + pad, ey, names[static_cast<std::size_t>(v)],
                st.foreground);
  }

  if (plot_area) *plot_area = plot;
  return canvas.finish(width, height, st.background);
}

}  // namespace

Figure inter_timeline_figure(const float* scores, Index frames, Index views,
                             const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area);
}

Figure inter_timeline_figure(const double* scores, Index frames, Index views,
                             const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area);
}

Image render_inter_timeline(const float* scores, Index frames, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area).rasterise();
}

Image render_inter_timeline(const double* scores, Index frames, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  return timeline_impl(scores, frames, views, options, plot_area).rasterise();
}

Image render_inter_timeline(const std::vector<float>& scores, Index views,
                            const TimelineOptions& options, Rect* plot_area) {
  BFA_CHECK(views >= 1, "the timeline has views=", views, " but needs at least 1");
  BFA_CHECK(static_cast<Index>(scores.size()) % views == 0, "timeline scores have ", scores.size(),
            " entries, not a multiple of views=", views);
  return timeline_impl(scores.data(), static_cast<Index>(scores.size()) / views, views, options,
                       plot_area)
      .rasterise();
}

}  // namespace bfa::viz
