/// @file timing.cpp
/// Medians, the composition at full depth, and the reports of policy_step (timing.hpp).

#include "timing.hpp"

#include <cairo.h>

#include <algorithm>
#include <ios>
#include <sstream>
#include <string>
#include <vector>

#include "bfa/error.hpp"

namespace policy_step {

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void Summary::add(const Times& t) {
  total_reference.push_back(t.total_reference());
  adapt.push_back(t.adapt);
  act_reference.push_back(t.act_reference);
  encode.push_back(t.encode);
  heads.push_back(t.heads);
  bfa.push_back(t.bfa);
  backbone.push_back(t.backbone);
  act.push_back(t.act);
  total.push_back(t.total());
  max_allocations = std::max(max_allocations, t.allocations);
}
Times Summary::med() const {
  Times t;
  t.encode = median(encode);
  t.heads = median(heads);
  t.bfa = median(bfa);
  t.backbone = median(backbone);
  t.act = median(act);
  t.adapt = median(adapt);
  t.act_reference = median(act_reference);
  t.allocations = max_allocations;
  return t;
}

Times compose(const Times& t1, const Times& t2, const std::vector<long>& d1,
              const std::vector<long>& d2, const std::vector<long>& full) {
  auto lin = [](double a, double b, long x1, long x2, long x) {
    return a + double(x - x1) * (b - a) / double(x2 - x1);
  };
  Times t = t1;
  t.encode = lin(t1.encode, t2.encode, d1[0], d2[0], full[0]);
  t.backbone = lin(t1.backbone, t2.backbone, d1[1], d2[1], full[1]);
  t.act = lin(t1.act, t2.act, d1[2], d2[2], full[2]);
  t.adapt = 0.5 * (t1.adapt + t2.adapt);  // the adaptors have no layers: same work at any depth
  t.act_reference = lin(t1.act_reference, t2.act_reference, d1[2], d2[2], full[2]);
  return t;
}

std::vector<long> full_depth(const std::string& policy) {
  return policy == "pi0" ? std::vector<long>{27, 18, 18} : std::vector<long>{27, 28, 28};
}

std::string depth_name(const std::vector<long>& d) {
  std::ostringstream s;
  s << d[0] << "/" << d[1] << "/" << d[2];
  return s.str();
}

std::string fmt(double x, int prec) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(prec);
  s << x;
  return s.str();
}

void row(std::ostream& o, const std::string& what, int threads, const std::string& depth,
         const std::vector<Mode>& modes, const std::vector<Times>& times, bool reference) {
  for (int r = 0; r < (reference ? 2 : 1); ++r) {
    auto total = [&](const Times& t) { return r ? t.total_reference() : t.total(); };
    const double full = total(times[0]);
    for (std::size_t i = 0; i < modes.size(); ++i) {
      const Times& t = times[i];
      o << "| " << what << " | " << threads << " | " << depth << " | " << mode_name(modes[i])
        << (r ? ", K/V per denoising step" : "") << " | " << fmt(t.encode) << " | " << fmt(t.heads)
        << " | " << fmt(t.bfa, 2) << " | " << fmt(r ? t.adapt : t.backbone) << " | "
        << fmt(r ? t.act_reference : t.act) << " | **" << fmt(total(t)) << "** | ";
      if (modes[i] == Mode::full) {
        o << " | |\n";
        continue;
      }
      const bool bold = modes[i] == Mode::pruned;
      o << (bold ? "**" : "") << fmt(full / total(t), 2) << "x" << (bold ? "**" : "") << " | "
        << fmt(100.0 * t.bfa / total(t), 2) << "% |\n";
    }
  }
}

void draw_curve(const std::string& path, const std::string& title, const std::vector<double>& betas,
                const std::vector<double>& ms, const std::vector<double>& recall, double full_ms) {
  const int W = 760, H = 480, left = 80, right = 80, top = 50, bottom = 110;
  const double pw = W - left - right, ph = H - top - bottom;
  struct Colour {
    double r, g, b;
  };
  const Colour axis{0.24, 0.24, 0.24}, blue{0.12, 0.47, 0.71}, orange{0.90, 0.47, 0.08},
      grey{0.6, 0.6, 0.6}, rule{0.9, 0.9, 0.9};
  cairo_surface_t* surface = cairo_image_surface_create(CAIRO_FORMAT_RGB24, W, H);
  cairo_t* cr = cairo_create(surface);
  auto colour = [&](Colour c) { cairo_set_source_rgb(cr, c.r, c.g, c.b); };
  // Text anchored at (x, y): ax = 0 left, 0.5 centred, 1 right; y is the baseline.
  auto text = [&](double x, double y, const std::string& t, Colour c, double ax = 0) {
    cairo_text_extents_t e;
    cairo_text_extents(cr, t.c_str(), &e);
    colour(c);
    cairo_move_to(cr, x - ax * e.x_advance, y);
    cairo_show_text(cr, t.c_str());
  };
  colour({1, 1, 1});
  cairo_paint(cr);
  cairo_select_font_face(cr, "DejaVu Sans", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_font_size(cr, 13);
  const double tmax = std::max(full_ms, *std::max_element(ms.begin(), ms.end())) * 1.1;
  auto X = [&](double b) { return left + b / 0.8 * pw; };
  auto Yt = [&](double t) { return top + ph - t / tmax * ph; };
  auto Yr = [&](double r) { return top + ph - r * ph; };
  cairo_set_line_width(cr, 1);
  for (int i = 0; i <= 4; ++i) {  // rules and tick labels of both axes
    const double y = top + ph - ph * i / 4;
    colour(rule);
    cairo_move_to(cr, left, y + 0.5);
    cairo_line_to(cr, left + pw, y + 0.5);
    cairo_stroke(cr);
    text(left - 8, y + 4, fmt(tmax / 1000.0 * i / 4, 1) + " s", blue, 1);
    text(left + pw + 8, y + 4, fmt(i * 25.0, 0) + " %", orange);
  }
  for (double b : betas) text(X(b), top + ph + 18, fmt(b, 1), axis, 0.5);
  colour(axis);
  cairo_rectangle(cr, left + 0.5, top + 0.5, pw, ph);
  cairo_stroke(cr);
  const double dash[] = {5, 4};  // the unpruned step
  cairo_set_dash(cr, dash, 2, 0);
  colour(grey);
  cairo_move_to(cr, left, Yt(full_ms));
  cairo_line_to(cr, left + pw, Yt(full_ms));
  cairo_stroke(cr);
  cairo_set_dash(cr, nullptr, 0, 0);
  cairo_set_line_width(cr, 2.5);
  auto curve = [&](const std::vector<double>& v, auto&& Y, Colour c) {
    colour(c);
    for (std::size_t i = 0; i < betas.size(); ++i)
      (i == 0 ? cairo_move_to : cairo_line_to)(cr, X(betas[i]), Y(v[i]));
    cairo_stroke(cr);
    for (std::size_t i = 0; i < betas.size(); ++i) {
      cairo_arc(cr, X(betas[i]), Y(v[i]), 3.5, 0, 6.2832);
      cairo_fill(cr);
    }
  };
  curve(ms, Yt, blue);
  curve(recall, Yr, orange);
  cairo_set_font_size(cr, 15);
  text(left, 28, title, axis);
  cairo_set_font_size(cr, 13);
  text(left + pw / 2, top + ph + 38, "global drop ratio \xce\xb2", axis, 0.5);
  text(left, H - 44, "blue, left axis: step time (full depth, composed)", blue);
  text(left, H - 27, "orange, right axis: recall of task-relevant tokens", orange);
  text(left, H - 10, "grey dashes: the unpruned step", grey);
  cairo_destroy(cr);
  const cairo_status_t st = cairo_surface_write_to_png(surface, path.c_str());
  cairo_surface_destroy(surface);
  BFA_CHECK(st == CAIRO_STATUS_SUCCESS, "cannot write the curve to ", path, ": ",
            cairo_status_to_string(st));
}

}  // namespace policy_step
