#pragma once
/// @file spatial_weighting.hpp
/// Spatial adaptive weighting (SAW, docs/semantics.md, the paper's Eq. 3) and the three
/// normalisations.
///
///     R[v,n] = Σ_{i<N_v} S_intra[v,i] / (‖p_n − p_i‖₂ + ε)
///
/// within each view independently; the self term weighs S_intra[v,n]/ε. Everything that
/// depends only on the grid (the 1/(d + ε) kernel) is computed once, at construction.
/// Arithmetic is in double whatever the caller's Scalar, so the ranking that follows does
/// not depend on float rounding of the sums.

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <new>
#include <string_view>
#include <type_traits>
#include <vector>

#include "bfa/detail/dispatch.hpp"
#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/limits.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

namespace detail {
/// Allocates on 64-byte boundaries (a cache line, the widest packet), whatever Eigen's
/// alignment is in this translation unit.
template <class T>
struct CacheAlignedAllocator {
  using value_type = T;
  CacheAlignedAllocator() = default;
  template <class U>
  CacheAlignedAllocator(const CacheAlignedAllocator<U>&) noexcept {}
  T* allocate(std::size_t n) {
    return static_cast<T*>(::operator new(n * sizeof(T), std::align_val_t(64)));
  }
  void deallocate(T* p, std::size_t) noexcept { ::operator delete(p, std::align_val_t(64)); }
  template <class U>
  bool operator==(const CacheAlignedAllocator<U>&) const noexcept {
    return true;
  }
  template <class U>
  bool operator!=(const CacheAlignedAllocator<U>&) const noexcept {
    return false;
  }
};
}  // namespace detail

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

/// Ŝ of one value x of a view whose R has extremes mn and mx (docs/semantics.md), literally the
/// formula `normalize` applies.
inline double normalized_value(Normalization mode, double x, double mn, double mx) noexcept {
  switch (mode) {
    case Normalization::minmax:
      return mx > mn ? (x - mn) / (mx - mn) : 1.0;
    case Normalization::max:
      return mx > 0.0 ? x / mx : 1.0;
    case Normalization::none:
      break;
  }
  return x;
}

/// Normalises r[0..n) in place with the view's extremes mn and mx already known: the
/// same bits as `normalized_value` per entry (the division by kernel set `k`).
inline void normalize(const detail::Kernels& k, Normalization mode, double* r, Index n, double mn,
                      double mx) noexcept {
  if (mode == Normalization::none) return;
  if (mode == Normalization::minmax ? !(mx > mn) : !(mx > 0.0)) {
    std::fill(r, r + n, 1.0);
  } else if (mode == Normalization::minmax) {
    k.shift_divide(r, n, mn, mx - mn, true);
  } else {
    k.shift_divide(r, n, 0.0, mx, false);
  }
}

/// `normalize` with the active kernel set.
inline void normalize(Normalization mode, double* r, Index n, double mn, double mx) {
  normalize(detail::kernels(), mode, r, n, mn, mx);
}

/// Normalises r[0..n) in place as docs/semantics.md says (the division by kernel set `k`).
inline void normalize(const detail::Kernels& k, Normalization mode, double* r, Index n) noexcept {
  if (n == 0 || mode == Normalization::none) return;
  const auto [lo, hi] = std::minmax_element(r, r + n);
  normalize(k, mode, r, n, *lo, *hi);
}

/// `normalize` with the active kernel set.
inline void normalize(Normalization mode, double* r, Index n) {
  normalize(detail::kernels(), mode, r, n);
}

/// The SAW operator of one layout, with its grid-only kernels precomputed.
/// @note Thread safety: const after construction; every member may run concurrently on
///       different buffers.
class SpatialWeighting {
 public:
  SpatialWeighting() = default;

  /// @throws InvalidArgument when ε is not finite and > 0, or, with SAW on, when a view has
  ///         more than kMaxSawViewTokens tokens (SAW costs N_v² per call).
  SpatialWeighting(const ViewLayout& layout, SawOptions options)
      : layout_(layout), options_(options), kernels_(&detail::kernels()) {
    BFA_CHECK(std::isfinite(options.eps) && options.eps > 0.0, "SAW eps=", options.eps,
              " but must be finite and > 0");
    if (!options_.enabled) return;
    for (Index v = 0; v < layout.num_views(); ++v)
      BFA_CHECK(layout.view_size(v) <= kMaxSawViewTokens, "view ", v, " has ", layout.view_size(v),
                " tokens (", layout.grid(v).rows, "x", layout.grid(v).cols,
                ") but SAW allows at most kMaxSawViewTokens = ", kMaxSawViewTokens,
                " per view (its cost grows as N_v squared); turn SAW off for larger views");
    view_grid_.resize(std::size_t(layout.num_views()));
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Grid g = layout.grid(v);
      std::size_t t = 0;
      while (t < grids_.size() && grids_[t].grid != g) ++t;
      if (t == grids_.size()) grids_.push_back(make_grid_kernels(g, options_.eps, *kernels_));
      grids_[t].views.push_back(v);
      view_grid_[std::size_t(v)] = t;
    }
  }

  const SawOptions& options() const noexcept { return options_; }
  const ViewLayout& layout() const noexcept { return layout_; }

  /// R of view v (Eq. 3) from its N_v scores; `s` and `r` hold N_v entries, raster order.
  /// Each R[n] is summed over sources in ascending raster order, starting from 0, each
  /// product rounded and then added (no fused multiply-add, on every instruction set):
  /// the same additions in the same order as the double loop, so the same bits.
  /// Allocation-free.
  void weigh(Index v, const double* s, double* r) const noexcept {
    const double* src[1] = {s};
    double* dst[1] = {r};
    kernels_->saw_double(view(grids_[view_grid_[std::size_t(v)]].d), 1, src, dst);
  }

  /// Ŝ for all views: SAW (unless disabled) then the normalisation, view by view.
  /// Views that share a grid are weighed together (each kernel entry loaded once for all
  /// of them); every R[n] is still its own raster-order sum, so the bits are those of
  /// `weigh` view by view.
  /// @param[in]  s        N scores S_intra, view-major raster order
  /// @param[out] refined  N values Ŝ (may alias nothing in s)
  void apply(const double* s, double* refined) const noexcept {
    if (options_.enabled) weigh_all<double>(s, refined);
    for (Index v = 0; v < layout_.num_views(); ++v) {
      const Index off = layout_.offset(v), n = layout_.view_size(v);
      if (!options_.enabled) std::copy(s + off, s + off + n, refined + off);
      normalize(*kernels_, options_.normalization, refined + off, n);
    }
  }

  /// R of every view in float (twice the lanes per instruction); no normalisation. For
  /// target row rt the scores of source rows rt − d and rt + d (the same kernel values
  /// for every target of the row) are added first; each such pair of rows is summed over
  /// its W columns on its own, then the pairs, d ascending (where a row of the kernel
  /// set's tiles holds fewer than 6 accumulators, e.g. 16 columns of 16 lanes, each source
  /// row in raster order is summed on its own instead, then the rows: within the same
  /// bound, with no pair sums). Within `float_error_bound` of
  /// the double R; `Selector<float>` ranks on these and recomputes in double, with
  /// `exact_weights`, every token whose rank the bound leaves open.
  /// Requires options().enabled. `scratch` holds N floats (N = layout().num_tokens());
  /// allocation-free.
  void weigh_float(const float* s, float* r, float* scratch) const noexcept {
    weigh_all<float>(s, r, scratch);
  }
  /// `weigh_float` with its own scratch (allocates).
  void weigh_float(const float* s, float* r) const {
    std::vector<float> scratch(std::size_t(layout_.num_tokens()));
    weigh_all<float>(s, r, scratch.data());
  }

  /// The double R (the bits of `apply` before normalisation) of `count` tokens, given by
  /// global index in any order, from all N double scores: out[j] is R of token g[j].
  /// O(N_v) per token; up to 8 tokens on one grid (of any views) are summed side by side,
  /// so a batch costs little more than one token. Requires options().enabled.
  void exact_weights(const double* s, const Index* g, Index count, double* out) const noexcept {
    Index j = 0;
    while (j < count) {
      const std::size_t grid = view_grid_[std::size_t(layout_.view_of(g[j]))];
      Index e = j + 1;  // a run of tokens on the same grid, at most 8
      while (e < count && e - j < 8 && view_grid_[std::size_t(layout_.view_of(g[e]))] == grid) ++e;
      const GridKernels& k = grids_[grid];
      const double* src[8];
      Index tr[8], tc[8];
      for (Index q = j; q < e; ++q) {
        const Index v = layout_.view_of(g[q]), n = g[q] - layout_.offset(v);
        src[q - j] = s + layout_.offset(v);
        tr[q - j] = n / k.grid.cols;
        tc[q - j] = n % k.grid.cols;
      }
      kernels_->saw_exact(k.mirror.data(), k.grid.rows, k.grid.cols, src, tr, tc, int(e - j),
                          out + j);
      j = e;
    }
  }

  /// max over targets n of Σ_i 1/(d_ni + ε) on view v's grid. Requires options().enabled.
  double max_kernel_sum(Index v) const noexcept {
    return grids_[view_grid_[std::size_t(v)]].max_kernel_sum;
  }

  /// A bound on |R_float[n] − R_double[n]| for every target of view v, given the largest
  /// |score| of the view. With T = Σ_i k_ni·|s_i| ≤ max|s|·max_n Σ_i k_ni and u = 2⁻²⁴,
  /// the float pass of one target (weigh_float) rounds:
  ///  - each float kernel value, each pair sum s_a + s_b and (unfused) each product, by
  ///    at most u of the term: at most 3u·T over all terms together;
  ///  - each of the W steps of a pair of rows' sum by at most u of that sum's partial
  ///    sums, which are at most the pair's share of T: at most W·u·T over all pairs;
  ///  - each of the at most H additions of a pair's sum to the total by at most u·T;
  /// so at most (W + H + 3)·u·T to first order (1.01 covers the rest; 5 spare steps).
  /// The raster-order form (source rows instead of pairs) rounds the same way, less the
  /// pair sums.
  /// The double sum's own N_v steps and flushed or subnormal floats (at most 2⁻¹²⁶ per
  /// step, fewer than 4·N_v steps) add the rest. Requires options().enabled.
  double float_error_bound(Index v, double max_abs_score) const noexcept {
    const GridKernels& k = grids_[view_grid_[std::size_t(v)]];
    const double n = double(k.grid.size()), steps = double(k.grid.rows + k.grid.cols) + 8.0;
    const double u = std::ldexp(1.0, -24), ud = std::ldexp(1.0, -53);
    return (steps * u * 1.01 + (2.0 * n + 8.0) * ud) * max_abs_score * k.max_kernel_sum +
           (2.0 * n + 8.0) * std::ldexp(1.0, -125);
  }

 private:
  static constexpr int kMaxViews = 6;  // views of one grid weighed in one pass

  // The targets of a view are covered by tiles of TR rows x TC columns (TR·TC = lanes of
  // the kernel set's packet, the shape that wastes the fewest lanes on this grid); one
  // packet holds one tile. For a tile whose top-left target is (rt, ct) and a source
  // (rs, cs), the packet of kernel values depends on the offset (rt − rs, ct − cs) only:
  // `windows` holds one aligned packet per offset, (2H − 1)·(2W − 1) of them, so the
  // kernel's loads are aligned and shared by every view of the grid. The lanes are the
  // run-time kernel set's (src/kernels/), not this translation unit's.
  template <class T>
  struct Table {
    Grid grid;
    int lanes = 1, tile_rows = 1, tile_cols = 1;
    Index tiles_down = 0, tiles_across = 0;
    std::vector<T, detail::CacheAlignedAllocator<T>> windows;
  };

  struct GridKernels {
    Grid grid;
    Table<double> d;
    Table<float> f;
    std::vector<double> mirror;   // [H, 2W − 1]: the kernel at offset (dr, dc − W + 1)
    double max_kernel_sum = 0.0;  // max over targets n of Σ_i k_ni
    std::vector<Index> views;     // the views of the layout on this grid
  };

  template <class T>
  static detail::SawTable<T> view(const Table<T>& t) noexcept {
    return {t.windows.data(), t.grid.rows,  t.grid.cols,   t.tile_rows,
            t.tile_cols,      t.tiles_down, t.tiles_across};
  }

  // The kernel value at an offset: the one formula every path uses, so every path
  // multiplies by the same double.
  static double kernel_value(Index dr, Index dc, double eps) noexcept {
    const double y = double(dr), x = double(dc);
    return 1.0 / (std::sqrt(y * y + x * x) + eps);
  }

  // one_row: tiles of one row (the float pass pairs mirrored source rows, which needs
  // every lane of a tile on the same row); otherwise the shape that wastes fewest lanes.
  template <class T>
  static Table<T> make_table(Grid g, double eps, int lanes, bool one_row) {
    Table<T> t;
    t.grid = g;
    t.lanes = lanes;
    t.tile_cols = lanes;
    Index best = -1;
    for (int tr = one_row ? 1 : lanes; tr >= 1; tr /= 2) {  // prefer wide tiles on equal waste
      const int tc = lanes / tr;
      const Index down = (g.rows + tr - 1) / tr, across = (g.cols + tc - 1) / tc;
      const Index used = down * across * lanes;
      if (best < 0 || used < best || (used == best && tc > t.tile_cols)) {
        best = used;
        t.tile_rows = tr;
        t.tile_cols = tc;
        t.tiles_down = down;
        t.tiles_across = across;
      }
    }
    const Index h = g.rows, w = g.cols, span = 2 * w - 1;
    t.windows.assign(std::size_t((2 * h - 1) * span * lanes), T(0));
    for (Index dr = -(h - 1); dr <= h - 1; ++dr)
      for (Index dc = -(w - 1); dc <= w - 1; ++dc) {
        T* p = t.windows.data() + ((dr + h - 1) * span + dc + w - 1) * lanes;
        for (int a = 0; a < t.tile_rows; ++a)
          for (int b = 0; b < t.tile_cols; ++b)
            p[a * t.tile_cols + b] = T(kernel_value(dr + a, dc + b, eps));
      }
    return t;
  }

  static GridKernels make_grid_kernels(Grid g, double eps, const detail::Kernels& kern) {
    GridKernels k;
    k.grid = g;
    k.d = make_table<double>(g, eps, kern.lanes_double, false);
    k.f = make_table<float>(g, eps, kern.lanes_float, true);
    const Index span = 2 * g.cols - 1;
    k.mirror.resize(std::size_t(g.rows * span));
    for (Index dr = 0; dr < g.rows; ++dr)
      for (Index dc = -(g.cols - 1); dc < g.cols; ++dc)
        k.mirror[std::size_t(dr * span + dc + g.cols - 1)] = kernel_value(dr, dc, eps);
    // Σ_i k_ni for every target: the double kernel applied to ones.
    const std::vector<double> ones(std::size_t(g.size()), 1.0);
    std::vector<double> sums(ones.size());
    const double* src[1] = {ones.data()};
    double* dst[1] = {sums.data()};
    kern.saw_double(view(k.d), 1, src, dst);
    k.max_kernel_sum = *std::max_element(sums.begin(), sums.end());
    return k;
  }

  // Every view, in T: groups of up to kMaxViews views of one grid per pass.
  template <class T>
  void weigh_all(const T* s, T* r, [[maybe_unused]] float* scratch = nullptr) const noexcept {
    for (const GridKernels& k : grids_) {
      const std::size_t nv = k.views.size();
      for (std::size_t first = 0; first < nv; first += kMaxViews) {
        const T* src[kMaxViews];
        T* dst[kMaxViews];
        const std::size_t count = std::min<std::size_t>(nv - first, kMaxViews);
        for (std::size_t j = 0; j < count; ++j) {
          const Index off = layout_.offset(k.views[first + j]);
          src[j] = s + off;
          dst[j] = r + off;
        }
        if constexpr (std::is_same_v<T, double>)
          kernels_->saw_double(view(k.d), int(count), src, dst);
        else
          kernels_->saw_float(view(k.f), int(count), src, dst, scratch);
      }
    }
  }

  ViewLayout layout_;
  SawOptions options_;
  const detail::Kernels* kernels_ = nullptr;  // the set the tables were built for
  std::vector<GridKernels> grids_;
  std::vector<std::size_t> view_grid_;
};

}  // namespace bfa
