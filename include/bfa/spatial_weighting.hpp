#pragma once
/// @file spatial_weighting.hpp
/// Spatial adaptive weighting (SAW, SPEC §3, the paper's Eq. 3) and the three
/// normalisations.
///
///     R[v,n] = Σ_{i<N_v} S_intra[v,i] / (‖p_n − p_i‖₂ + ε)
///
/// within each view independently; the self term weighs S_intra[v,n]/ε. Everything that
/// depends only on the grid (the 1/(d + ε) kernel) is computed once, at construction.
/// Arithmetic is in double whatever the caller's Scalar, so the ranking that follows does
/// not depend on float rounding of the sums.

#include <algorithm>
#include <cmath>
#include <string_view>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// How R is mapped to Ŝ over the N_v tokens of each view.
enum class Normalization {
  minmax,  ///< (R − min R)/(max R − min R); a constant view gets 1
  max,     ///< R / max R; a view whose max is <= 0 gets 1
  none,    ///< R unchanged
};

inline const char* to_string(Normalization n) noexcept {
  switch (n) {
    case Normalization::minmax:
      return "minmax";
    case Normalization::max:
      return "max";
    case Normalization::none:
      return "none";
  }
  return "?";
}

/// Parses "minmax", "max" and "none".
inline Normalization parse_normalization(std::string_view name) {
  if (name == "minmax") return Normalization::minmax;
  if (name == "max") return Normalization::max;
  if (name == "none") return Normalization::none;
  detail::fail<InvalidArgument>(
      detail::concat("normalisation '", name, "' is unknown (minmax, max, none are)"));
}

/// SAW configuration. Paper defaults: on, ε = 0.01, minmax.
struct SawOptions {
  bool enabled = true;  ///< false: R = S_intra (the `no_saw` ablation, `--no-saw`)
  double eps = 0.01;    ///< ε > 0
  Normalization normalization = Normalization::minmax;
};

/// Normalises r[0..n) in place as SPEC §3 says.
inline void normalize(Normalization mode, double* r, Index n) noexcept {
  if (n == 0 || mode == Normalization::none) return;
  const auto [lo, hi] = std::minmax_element(r, r + n);
  const double mn = *lo, mx = *hi;
  if (mode == Normalization::minmax) {
    if (!(mx > mn)) {
      std::fill(r, r + n, 1.0);
      return;
    }
    const double range = mx - mn;
    for (Index i = 0; i < n; ++i) r[i] = (r[i] - mn) / range;
  } else {
    if (!(mx > 0.0)) {
      std::fill(r, r + n, 1.0);
      return;
    }
    for (Index i = 0; i < n; ++i) r[i] = r[i] / mx;
  }
}

/// The SAW operator of one layout, with its grid-only kernels precomputed.
/// @note Thread safety: const after construction; `weigh` and `apply` may run
///       concurrently on different buffers.
class SpatialWeighting {
 public:
  SpatialWeighting() = default;

  /// @throws InvalidArgument when ε is not finite and > 0.
  SpatialWeighting(const ViewLayout& layout, SawOptions options)
      : layout_(layout), options_(options) {
    BFA_CHECK(std::isfinite(options.eps) && options.eps > 0.0, "SAW eps=", options.eps,
              " but must be finite and > 0");
    if (!options_.enabled) return;
    // One kernel per distinct grid: blocks[dr][cs][c] = 1/(sqrt(dr² + (c − cs)²) + ε),
    // H·W² doubles, which is what the row-pair loop in `weigh` walks.
    view_table_.resize(std::size_t(layout.num_views()));
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Grid g = layout.grid(v);
      std::size_t t = 0;
      while (t < tables_.size() && tables_[t].grid != g) ++t;
      if (t == tables_.size()) {
        Table table{g, std::vector<double>(std::size_t(g.rows * g.cols * g.cols))};
        for (Index dr = 0; dr < g.rows; ++dr)
          for (Index cs = 0; cs < g.cols; ++cs)
            for (Index c = 0; c < g.cols; ++c) {
              const double dc = double(c - cs);
              table.blocks[std::size_t((dr * g.cols + cs) * g.cols + c)] =
                  1.0 / (std::sqrt(double(dr * dr) + dc * dc) + options_.eps);
            }
        tables_.push_back(std::move(table));
      }
      view_table_[std::size_t(v)] = t;
    }
  }

  const SawOptions& options() const noexcept { return options_; }
  const ViewLayout& layout() const noexcept { return layout_; }

  /// R of view v (Eq. 3) from its N_v scores; `s` and `r` hold N_v entries, raster order.
  /// Each R[n] is summed over sources in ascending raster order. Allocation-free.
  void weigh(Index v, const double* s, double* r) const noexcept {
    const Table& t = tables_[view_table_[std::size_t(v)]];
    const Index h = t.grid.rows, w = t.grid.cols;
    std::fill(r, r + h * w, 0.0);
    for (Index rt = 0; rt < h; ++rt) {
      double* out = r + rt * w;
      for (Index rs = 0; rs < h; ++rs) {
        const double* block = t.blocks.data() + std::abs(rt - rs) * w * w;
        const double* src = s + rs * w;
        for (Index cs = 0; cs < w; ++cs) {
          const double sv = src[cs];
          const double* k = block + cs * w;
          for (Index c = 0; c < w; ++c) out[c] += sv * k[c];
        }
      }
    }
  }

  /// Ŝ for all views: SAW (unless disabled) then the normalisation, view by view.
  /// @param[in]  s        N scores S_intra, view-major raster order
  /// @param[out] refined  N values Ŝ (may alias nothing in s)
  void apply(const double* s, double* refined) const noexcept {
    for (Index v = 0; v < layout_.num_views(); ++v) {
      const Index off = layout_.offset(v), n = layout_.view_size(v);
      if (options_.enabled)
        weigh(v, s + off, refined + off);
      else
        std::copy(s + off, s + off + n, refined + off);
      normalize(options_.normalization, refined + off, n);
    }
  }

 private:
  struct Table {
    Grid grid;
    std::vector<double> blocks;
  };
  ViewLayout layout_;
  SawOptions options_;
  std::vector<Table> tables_;
  std::vector<std::size_t> view_table_;
};

}  // namespace bfa
