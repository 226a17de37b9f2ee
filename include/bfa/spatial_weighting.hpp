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

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdlib>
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
    // One kernel per distinct grid, H rows of 1/(sqrt(dr² + dc²) + ε) for dc from −(W−1)
    // to W−1 (the kernel depends on the offset only), padded with zeros to the width a
    // row of packets reads; H·(2W + packet) doubles, small enough to stay in L1.
    view_table_.resize(std::size_t(layout.num_views()));
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Grid g = layout.grid(v);
      std::size_t t = 0;
      while (t < tables_.size() && tables_[t].grid != g) ++t;
      if (t == tables_.size()) {
        const Index w = g.cols, padded = (w + kLanes - 1) / kLanes * kLanes;
        Table table{g, padded + w - 1, {}};
        table.kernel.assign(std::size_t(g.rows * table.stride), 0.0);
        for (Index dr = 0; dr < g.rows; ++dr)
          for (Index dc = -(w - 1); dc <= w - 1; ++dc)
            table.kernel[std::size_t(dr * table.stride + dc + w - 1)] =
                1.0 / (std::sqrt(double(dr * dr) + double(dc * dc)) + options_.eps);
        tables_.push_back(std::move(table));
      }
      view_table_[std::size_t(v)] = t;
    }
  }

  const SawOptions& options() const noexcept { return options_; }
  const ViewLayout& layout() const noexcept { return layout_; }

  /// R of view v (Eq. 3) from its N_v scores; `s` and `r` hold N_v entries, raster order.
  /// Each R[n] is summed over sources in ascending raster order, starting from 0: the
  /// same additions in the same order as the double loop, so the same bits. Several
  /// targets (a few rows of packets) are summed at once in registers, one source at a
  /// time. Allocation-free.
  void weigh(Index v, const double* s, double* r) const noexcept {
    const Table& t = tables_[view_table_[std::size_t(v)]];
    const Index packets = (t.grid.cols + kLanes - 1) / kLanes;
    for (Index first = 0; first < packets; first += kMaxPackets) {
      const Index c0 = first * kLanes;
      switch (std::min(packets - first, kMaxPackets)) {
        case 1:
          weigh_columns<1>(t, s, c0, r);
          break;
        case 2:
          weigh_columns<2>(t, s, c0, r);
          break;
        case 3:
          weigh_columns<3>(t, s, c0, r);
          break;
        case 4:
          weigh_columns<4>(t, s, c0, r);
          break;
        case 5:
          weigh_columns<5>(t, s, c0, r);
          break;
        case 6:
          weigh_columns<6>(t, s, c0, r);
          break;
        case 7:
          weigh_columns<7>(t, s, c0, r);
          break;
        default:
          weigh_columns<8>(t, s, c0, r);
          break;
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
  using Packet = typename Eigen::internal::packet_traits<double>::type;
  static constexpr Index kLanes = Eigen::internal::packet_traits<double>::size;
  static constexpr Index kMaxPackets = 8;  // target columns summed at once: 8 packets

  struct Table {
    Grid grid;
    Index stride = 0;            // padded width + W − 1
    std::vector<double> kernel;  // [H, stride]; entry dc + W − 1 of row dr
  };

  // Target columns [c0, c0 + NP·lanes) of every row, a few rows at a time: as many
  // independent sums as half the vector registers hold, which hides the latency of the
  // multiply-adds (8 sums are latency-bound on AVX-512, 16 are not).
  template <int NP>
  static void weigh_columns(const Table& t, const double* s, Index c0, double* r) noexcept {
    constexpr int kSums = EIGEN_ARCH_DEFAULT_NUMBER_OF_REGISTERS / 2;
    weigh_rows<NP, (kSums / NP > 1 ? kSums / NP : 1)>(t, s, 0, c0, r);
  }

  // Rows [rt, H) in blocks of NR rows, the rest in blocks of NR/2, ...
  template <int NP, int NR>
  static void weigh_rows(const Table& t, const double* s, Index rt, Index c0, double* r) noexcept {
    for (; rt + NR <= t.grid.rows; rt += NR) weigh_block<NP, NR>(t, s, rt, c0, r);
    if constexpr (NR > 1) weigh_rows<NP, NR / 2>(t, s, rt, c0, r);
  }

  // R at rows [rt0, rt0 + NR) x columns [c0, c0 + NP·lanes) ∩ the grid. Source (rs, cs)
  // meets target column c through kernel entry c − cs + W − 1 of row |rt − rs|: for a
  // packet of consecutive targets that is one contiguous load.
  template <int NP, int NR>
  static void weigh_block(const Table& t, const double* s, Index rt0, Index c0,
                          double* r) noexcept {
    namespace ei = Eigen::internal;
    const Index h = t.grid.rows, w = t.grid.cols;
    Packet acc[NR][NP];
    for (int a = 0; a < NR; ++a)
      for (int p = 0; p < NP; ++p) acc[a][p] = ei::pset1<Packet>(0.0);
    for (Index rs = 0; rs < h; ++rs) {
      const double* k[NR];
      for (int a = 0; a < NR; ++a)
        k[a] = t.kernel.data() + std::abs(rt0 + a - rs) * t.stride + (w - 1) + c0;
      const double* src = s + rs * w;
      for (Index cs = 0; cs < w; ++cs) {
        const Packet b = ei::pset1<Packet>(src[cs]);
        for (int a = 0; a < NR; ++a)
          for (int p = 0; p < NP; ++p)
            acc[a][p] = ei::pmadd(b, ei::ploadu<Packet>(k[a] - cs + p * kLanes), acc[a][p]);
      }
    }
    for (int a = 0; a < NR; ++a) {
      double* out = r + (rt0 + a) * w;
      for (int p = 0; p < NP; ++p) {
        const Index c = c0 + p * kLanes;
        if (c + kLanes <= w) {
          ei::pstoreu(out + c, acc[a][p]);
        } else if (c < w) {  // the last, partial packet of a row
          double lanes[kLanes];
          ei::pstoreu(lanes, acc[a][p]);
          std::copy(lanes, lanes + (w - c), out + c);
        }
      }
    }
  }

  ViewLayout layout_;
  SawOptions options_;
  std::vector<Table> tables_;
  std::vector<std::size_t> view_table_;
};

}  // namespace bfa
