#pragma once
/// @file selection.hpp
/// Hierarchical local/global selection (docs/semantics.md), usable on its own from scores.
///
/// 1. Local: in view v keep keep_v = N_v − ⌊α_v·N_v + 1e-9⌋ tokens with the largest Ŝ.
/// 2. Global: M = Σ keep_v survivors, F = S_inter[v]·Ŝ[v,n]; keep K = M − ⌊β·M + 1e-9⌋
///    with the largest F.
/// Ties everywhere: the larger value wins, then the smaller global index. K depends only
/// on (N_v, α, β), so it is known at configuration.

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "bfa/detail/in_use.hpp"
#include "bfa/detail/kth_largest.hpp"
#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/spatial_weighting.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// Paper default of the global drop ratio β.
inline constexpr double kDefaultBeta = 0.5;

/// Paper default local drop ratios: (0.3, 0.2, 0.2) for V = 3 (head camera first),
/// 0.2 for every view otherwise.
inline std::vector<double> default_alpha(Index views) {
  if (views == 3) return {0.3, 0.2, 0.2};
  return std::vector<double>(std::size_t(std::max<Index>(views, 0)), 0.2);
}

/// The result of one selection.
template <class Scalar>
struct BasicSelection {
  std::vector<Index> kept;           ///< K global indices, ascending
  std::vector<Index> kept_per_view;  ///< V counts, summing to K
  std::vector<Scalar> intra;         ///< N scores S_intra (after non-finite replacement)
  std::vector<Scalar> refined;       ///< N scores Ŝ (after SAW and normalisation)
  std::vector<Scalar> inter;         ///< V scores S_inter (after non-finite replacement)
  Index replaced_nonfinite = 0;      ///< how many scores were non-finite and set to 0

  Index size() const noexcept { return Index(kept.size()); }
};
using Selection = BasicSelection<float>;

namespace detail {
/// Ranking key: NaN (possible only from overflowing caller scores) ranks below all.
inline double rank_key(double x) noexcept {
  return std::isnan(x) ? -std::numeric_limits<double>::infinity() : x;
}
}  // namespace detail

/// Local + global top-k on Ŝ and S_inter (steps 1 and 2 above), from the counts alone.
/// @note Thread safety: `select` and `select_refining` use the object's scratch: one call
///       at a time per object (copy the object for another thread); a concurrent or
///       re-entrant call throws ConcurrentUse.
class HierarchicalSelector {
 public:
  HierarchicalSelector() = default;

  /// @param alpha  one ratio for all views, or one per view, each in [0, 1]
  ///               (empty: default_alpha(V))
  /// @param beta   global drop ratio in [0, 1)
  /// @throws InvalidArgument for ratios out of range, a wrong number of ratios, or K = 0.
  HierarchicalSelector(const ViewLayout& layout, std::vector<double> alpha, double beta)
      : layout_(layout), beta_(beta), kernels_(&detail::kernels()) {
    const Index V = layout.num_views();
    if (alpha.empty()) alpha = default_alpha(V);
    BFA_CHECK(Index(alpha.size()) == 1 || Index(alpha.size()) == V, "alpha has ", alpha.size(),
              " values but the layout has V=", V, " views (give 1 or ", V, ")");
    if (alpha.size() == 1) alpha.assign(std::size_t(V), alpha[0]);
    alpha_ = std::move(alpha);
    for (Index v = 0; v < V; ++v)
      BFA_CHECK(alpha_[std::size_t(v)] >= 0.0 && alpha_[std::size_t(v)] <= 1.0, "alpha[", v,
                "]=", alpha_[std::size_t(v)], " is outside [0, 1]");
    BFA_CHECK(beta >= 0.0 && beta < 1.0, "beta=", beta, " is outside [0, 1)");
    keep_.resize(std::size_t(V));
    survivors_ = 0;
    for (Index v = 0; v < V; ++v) {
      const Index n = layout.view_size(v);
      const Index drop = Index(std::floor(alpha_[std::size_t(v)] * double(n) + 1e-9));
      keep_[std::size_t(v)] = n - std::min(drop, n);
      survivors_ += keep_[std::size_t(v)];
    }
    const Index drop = Index(std::floor(beta * double(survivors_) + 1e-9));
    k_ = survivors_ - std::min(drop, survivors_);
    BFA_CHECK(k_ > 0, "the configuration keeps K=0 tokens (M=", survivors_,
              " local survivors, beta=", beta, "); lower alpha or beta");
    const std::size_t n = std::size_t(layout.num_tokens());
    key_.resize(n);
    scratch_.resize(n + std::size_t(detail::kKthSlack));
    scratch_b_.resize(n + std::size_t(detail::kKthSlack));
    scratch_c_.resize(n + std::size_t(detail::kKthSlack));
    survivor_.resize(n);
    global_key_.resize(n);
    survivor_end_.resize(std::size_t(V));
    band_pos_.resize(n);
    band_key_.resize(n);
    band_.resize(n);
    band_index_.resize(n);
  }

  const ViewLayout& layout() const noexcept { return layout_; }
  const std::vector<double>& alpha() const noexcept { return alpha_; }
  double beta() const noexcept { return beta_; }
  /// K, the output size.
  Index output_size() const noexcept { return k_; }
  /// M = Σ keep_v.
  Index survivors() const noexcept { return survivors_; }
  /// keep_v.
  Index local_keep(Index v) const noexcept { return keep_[std::size_t(v)]; }

  /// @param[in]  refined        N values Ŝ, view-major raster order
  /// @param[in]  inter          V values S_inter
  /// @param[out] kept           K global indices, ascending
  /// @param[out] kept_per_view  V counts
  /// Allocation-free; O(N) on average.
  ///
  /// Each stage keeps the k best of n keys by (key desc, index asc) without sorting:
  /// T, the k-th largest key, comes from a selection on a copy of the keys; then one pass
  /// in ascending index order keeps every key > T and the first k − #{key > T} keys equal
  /// to T. That is exactly the top k under the tie rule, and it comes out ascending.
  void select(const double* refined, const double* inter, Index* kept, Index* kept_per_view) {
    const detail::UseGuard guard(busy_, "HierarchicalSelector::select", "HierarchicalSelector");
    select(detail::kUnguarded, refined, inter, kept, kept_per_view);
  }
  /// `select` without the in-use check, for an owner that holds its own (Selector).
  void select(detail::Unguarded, const double* refined, const double* inter, Index* kept,
              Index* kept_per_view) noexcept {
    // Local stage: the keep_v best of each view, by (Ŝ desc, index asc); the survivors
    // come out view by view, ascending, with their global key F = S_inter·Ŝ.
    const Index V = layout_.num_views();
    Index m = 0;
    for (Index v = 0; v < V; ++v) {
      const Index off = layout_.offset(v), n = layout_.view_size(v), keep = local_keep(v);
      double* key = key_.data();
      kernels_->rank_keys(refined + off, n, key);
      Index* out = survivor_.data() + m;
      const Index got = keep_best(key, n, keep, off, out);
      BFA_ASSERT(got == keep);
      kernels_->scaled_keys(refined, out, got, inter[v], global_key_.data() + m);
      m += got;
      survivor_end_[std::size_t(v)] = m;
    }
    // Global stage over the M survivors, by (S_inter·Ŝ desc, index asc). The survivors
    // are ascending, so a position among them orders as its global index does.
    const double threshold = kth_largest(global_key_.data(), m, k_);
    const Index above = kernels_->count_greater(global_key_.data(), m, threshold);
    Index* chosen = band_.data();  // the winners' positions among the survivors, ascending
    const Index c = kernels_->take_winners(global_key_.data(), m, threshold, k_ - above, 0, chosen);
    BFA_ASSERT(c == k_);
    write_kept(chosen, c, kept, kept_per_view);
  }

  /// The same selection from approximate Ŝ, recomputing only what the approximation
  /// leaves open. On entry every refined[g] is either exact or within err[v] of the exact
  /// Ŝ of its view v (err[v] ≥ 0); every value, exact or not, and every S_inter must be
  /// finite (Selector<float> guarantees it). `refine(g, count)` must make the listed
  /// entries of `refined` exact (it may be handed entries that already are). The result
  /// is that of `select` on the exact Ŝ, bit for bit.
  ///
  /// Each stage finds T, the k-th largest approximate key, and recomputes the band of
  /// keys within w = 2.5·e of it (e: the stage's error bound). The exact k-th largest lies
  /// within e of T (at least k approximate keys are ≥ T, fewer than k are > T), so a key
  /// above the band is exactly above it and a key below the band exactly below it, with a
  /// margin of 1.5·e; only the band's exact keys are ranked against each other. Making
  /// more entries exact never moves an entry across a band, so the global stage's
  /// recomputations leave the local result as it was.
  template <class Refine>
  void select_refining(double* refined, const double* inter, const double* err, Refine&& refine,
                       Index* kept, Index* kept_per_view) {
    const detail::UseGuard guard(busy_, "HierarchicalSelector::select_refining",
                                 "HierarchicalSelector");
    select_refining(detail::kUnguarded, refined, inter, err, std::forward<Refine>(refine), kept,
                    kept_per_view);
  }
  /// `select_refining` without the in-use check, for an owner that holds its own.
  template <class Refine>
  void select_refining(detail::Unguarded, double* refined, const double* inter, const double* err,
                       Refine&& refine, Index* kept, Index* kept_per_view) noexcept {
    const Index V = layout_.num_views();
    Index m = 0;
    for (Index v = 0; v < V; ++v) {
      const Index off = layout_.offset(v), n = layout_.view_size(v);
      Index* out = survivor_.data() + m;
      const Index got =
          keep_best_refining(refined + off, n, local_keep(v), 2.5 * err[v], off, refine, out);
      m += got;
      survivor_end_[std::size_t(v)] = m;
    }
    // Global stage: F of each survivor; e_F = max_v |S_inter[v]|·err[v], plus the
    // rounding of the product.
    double ef = 0.0, fmax = 0.0;
    for (Index v = 0, j = 0; v < V; ++v) {
      ef = std::max(ef, std::abs(inter[v]) * err[v]);
      const Index end = survivor_end_[std::size_t(v)];
      fmax = std::max(fmax, kernels_->scaled_keys(refined, survivor_.data() + j, end - j, inter[v],
                                                  global_key_.data() + j));
      j = end;
    }
    const double w = 2.5 * (ef + 4.0 * std::numeric_limits<double>::epsilon() * fmax);
    Index* chosen = band_.data();  // survivors' positions that win, ascending
    const Index c =
        top_refining(global_key_.data(), m, k_, w, 0, chosen, [&](const Index* pos, Index count) {
          for (Index j = 0; j < count; ++j)
            band_index_[std::size_t(j)] = survivor_[std::size_t(pos[j])];
          refine(band_index_.data(), count);
          for (Index j = 0; j < count; ++j) {
            const Index g = band_index_[std::size_t(j)];
            global_key_[std::size_t(pos[j])] =
                detail::rank_key(inter[layout_.view_of(g)] * refined[g]);
          }
        });
    BFA_ASSERT(c == k_);
    write_kept(chosen, c, kept, kept_per_view);
  }

 private:
  // kept[q] = the survivor at position chosen[q] (ascending), and the count per view.
  void write_kept(const Index* chosen, Index c, Index* kept, Index* kept_per_view) const noexcept {
    Index q = 0;
    for (Index v = 0; v < layout_.num_views(); ++v) {
      const Index end = survivor_end_[std::size_t(v)];
      Index count = 0;
      for (; q < c && chosen[q] < end; ++q, ++count) kept[q] = survivor_[std::size_t(chosen[q])];
      kept_per_view[v] = count;
    }
  }

  // The k-th largest of key[0..n) (1 <= k <= n); key is left as it is.
  double kth_largest(const double* key, Index n, Index k) noexcept {
    if (k == n) return *std::min_element(key, key + n);
    return detail::kth_largest_of(*kernels_, key, n, k, scratch_.data(), scratch_b_.data(),
                                  scratch_c_.data());
  }

  // Writes the global indices (base + i) of the k best of key[0..n), ascending, to out;
  // returns how many (k clamped to [0, n]).
  Index keep_best(const double* key, Index n, Index k, Index base, Index* out) noexcept {
    if (k <= 0) return 0;
    if (k >= n) {
      for (Index i = 0; i < n; ++i) out[i] = base + i;
      return n;
    }
    const double threshold = kth_largest(key, n, k);
    const Index above = kernels_->count_greater(key, n, threshold);
    // out has room for the view's n
    return kernels_->take_winners(key, n, threshold, k - above, base, out);
  }

  // The local stage of one view under select_refining: rank keys of r[0..n), the band
  // refined through `refine` (global indices base + i), survivors written ascending.
  template <class Refine>
  Index keep_best_refining(double* r, Index n, Index k, double w, Index base, Refine& refine,
                           Index* out) noexcept {
    if (k <= 0) return 0;
    if (k >= n) {
      for (Index i = 0; i < n; ++i) out[i] = base + i;
      return n;
    }
    double* key = key_.data();
    kernels_->rank_keys(r, n, key);
    return top_refining(key, n, k, w, base, out, [&](const Index* pos, Index count) {
      for (Index j = 0; j < count; ++j) band_index_[std::size_t(j)] = base + pos[j];
      refine(band_index_.data(), count);
      for (Index j = 0; j < count; ++j) key[pos[j]] = detail::rank_key(r[pos[j]]);
    });
  }

  // Positions (plus base) of the k best of key[0..n) (1 <= k <= n) by (key desc, position
  // asc), ascending, into `chosen` (room for n); `refine(pos, count)` makes the keys at the listed
  // positions exact. Keys more than w above the approximate k-th largest T win, keys more than w
  // below lose; the band between is ranked on exact keys. In place, the winners become
  // +inf and the losers −inf, so one pass with the band's own threshold keeps the k.
  // Overwrites key; `chosen` may not alias band_pos_ or band_key_.
  template <class Refine>
  Index top_refining(double* key, Index n, Index k, double w, Index base, Index* chosen,
                     Refine&& refine) noexcept {
    if (k >= n) {
      for (Index i = 0; i < n; ++i) chosen[i] = base + i;
      return n;
    }
    const double t = kth_largest(key, n, k);
    Index* band = band_pos_.data();
    Index above = 0;
    const Index nb = kernels_->split_band(key, n, t + w, t - w, band, &above);
    // The band's keys are finite (so are all keys, see select_refining): the winners
    // outside it are the +inf ones, and the band supplies the rest by its own threshold.
    // When the band's every key wins, their exact values change nothing.
    const Index need = k - above;
    BFA_ASSERT(need >= 1 && need <= nb);
    if (w > 0.0 && need < nb) refine(static_cast<const Index*>(band), nb);
    double* bkey = band_key_.data();
    kernels_->gather(key, band, nb, bkey);
    const double t2 = kth_largest(bkey, nb, need);
    const Index above2 = kernels_->count_greater(bkey, nb, t2);
    return kernels_->take_winners(key, n, t2, need - above2, base, chosen);
  }

  ViewLayout layout_;
  std::vector<double> alpha_;
  double beta_ = kDefaultBeta;
  std::vector<Index> keep_;
  Index survivors_ = 0;
  Index k_ = 0;
  std::vector<double> key_;                    // one view's local keys
  std::vector<double> scratch_;                // the k-th largest's third buffer
  std::vector<double> scratch_b_, scratch_c_;  // its partition buffers
  std::vector<Index> survivor_;                // the M local survivors, ascending
  std::vector<double> global_key_;             // F of each survivor
  std::vector<Index> survivor_end_;            // V ends of each view's survivors in survivor_
  std::vector<Index> band_pos_;                // select_refining: positions in a stage's band
  std::vector<double> band_key_;               // their exact keys
  std::vector<Index> band_;                    // the positions a stage keeps
  std::vector<Index> band_index_;              // global indices handed to `refine`
  detail::UseFlag busy_;                       // held by the running select
  const detail::Kernels* kernels_ = nullptr;   // the kernel set chosen at configuration
};

/// Options of the BFA++ selection from scores.
struct SelectionOptions {
  std::vector<double> alpha;  ///< empty: default_alpha(V)
  double beta = kDefaultBeta;
  SawOptions saw;
  /// Non-finite S_intra / S_inter: false replaces them by 0 and counts them; true throws
  /// NonFiniteError.
  bool strict = false;
};

/// Scores → Selection: non-finite handling, SAW + normalisation, hierarchical selection.
/// This is the entry point for a runtime that runs the heads elsewhere (e.g. on its own
/// accelerator) and hands over V·N scores.
/// @note Thread safety: one `select` at a time per object; copy it for another thread. A
///       concurrent call throws ConcurrentUse.
template <class Scalar>
class Selector {
 public:
  Selector() = default;
  Selector(const ViewLayout& layout, const SelectionOptions& options)
      : options_(options),
        saw_(layout, options.saw),
        selector_(layout, options.alpha, options.beta),
        s_(std::size_t(layout.num_tokens())),
        refined_(std::size_t(layout.num_tokens())),
        inter_(std::size_t(layout.num_views())),
        kernels_(&detail::kernels()) {
    if constexpr (kFloatPass) {
      if (options.saw.enabled) {
        const std::size_t n = std::size_t(layout.num_tokens()), v = std::size_t(layout.num_views());
        rf_.resize(n);
        pairs_.resize(n);
        exact_.resize(n);
        targets_.resize(n);
        extremes_.resize(n + 1);  // one past: the branch-free scan writes before it counts
        values_.resize(n);
        lo_.resize(v);
        hi_.resize(v);
        flo_.resize(v);
        fhi_.resize(v);
        bound_.resize(v);
        known_.resize(v);
        extreme_r_.resize(n);
        err_.resize(v);
      }
    }
  }

  const ViewLayout& layout() const noexcept { return selector_.layout(); }
  const SelectionOptions& options() const noexcept { return options_; }
  const HierarchicalSelector& hierarchy() const noexcept { return selector_; }
  const SpatialWeighting& spatial_weighting() const noexcept { return saw_; }
  /// K.
  Index output_size() const noexcept { return selector_.output_size(); }

  /// A result with every vector at its final size, for allocation-free `select`.
  BasicSelection<Scalar> make_result() const {
    BasicSelection<Scalar> r;
    r.kept.resize(std::size_t(output_size()));
    r.kept_per_view.resize(std::size_t(layout().num_views()));
    r.intra.resize(std::size_t(layout().num_tokens()));
    r.refined.resize(std::size_t(layout().num_tokens()));
    r.inter.resize(std::size_t(layout().num_views()));
    return r;
  }

  /// @param[in]  intra  N scores S_intra (sigmoid outputs), view-major raster order
  /// @param[in]  inter  V scores S_inter
  /// @param[out] out    from make_result(); filled in place (no allocation)
  /// @throws NonFiniteError with options().strict and a non-finite score.
  void select(const Scalar* intra, const Scalar* inter, BasicSelection<Scalar>& out) {
    const detail::UseGuard guard(busy_, "Selector::select", "Selector");
    select(detail::kUnguarded, intra, inter, out);
  }
  /// `select` without the in-use check, for an owner that holds its own (Pruner).
  void select(detail::Unguarded, const Scalar* intra, const Scalar* inter,
              BasicSelection<Scalar>& out) {
    BFA_CHECK(out.kept.size() == std::size_t(output_size()) && out.intra.size() == s_.size() &&
                  out.inter.size() == inter_.size(),
              "the result holds ", out.kept.size(), " indices and ", out.intra.size(),
              " scores but this selector needs ", output_size(), " and ", s_.size(),
              " (make it with make_result())");
    Index replaced = 0;
    const Index N = layout().num_tokens(), V = layout().num_views();
    using Array = Eigen::Array<Scalar, Eigen::Dynamic, 1>;
    bool finite;
    if constexpr (kFloatPass) {
      finite = kernels_->widen_finite(intra, N, s_.data());
    } else {
      const Eigen::Map<const Array> in(intra, N);
      finite = in.allFinite();
      if (finite) Eigen::Map<Eigen::ArrayXd>(s_.data(), N) = in.template cast<double>();
    }
    if (BFA_LIKELY(finite)) {
      std::copy(intra, intra + N, out.intra.data());
    } else {
      for (Index g = 0; g < N; ++g) {
        double x = double(intra[g]);
        if (!std::isfinite(x)) {
          if (options_.strict) fail_nonfinite("S_intra", g, x);
          x = 0.0;
          ++replaced;
        }
        s_[std::size_t(g)] = x;
        out.intra[std::size_t(g)] = Scalar(x);
      }
    }
    recomputed_ = 0;
    for (Index v = 0; v < V; ++v) {
      double x = double(inter[v]);
      if (BFA_UNLIKELY(!std::isfinite(x))) {
        if (options_.strict) fail_nonfinite("S_inter", v, x);
        x = 0.0;
        ++replaced;
      }
      inter_[std::size_t(v)] = x;
      out.inter[std::size_t(v)] = Scalar(x);
    }
    if (!float_pass(out)) {
      saw_.apply(s_.data(), refined_.data());
      selector_.select(detail::kUnguarded, refined_.data(), inter_.data(), out.kept.data(),
                       out.kept_per_view.data());
    }
    if constexpr (kFloatPass)
      kernels_->narrow(refined_.data(), N, out.refined.data());
    else
      std::copy(refined_.begin(), refined_.end(), out.refined.begin());
    out.replaced_nonfinite = replaced;
  }

  /// How many tokens the last `select` summed in double (Selector<float> with SAW: the
  /// float pass's extremes and the tokens near a threshold; otherwise every token).
  Index recomputed() const noexcept { return recomputed_; }

  /// Allocating convenience.
  BasicSelection<Scalar> select(const Scalar* intra, const Scalar* inter) {
    BasicSelection<Scalar> r = make_result();
    select(intra, inter, r);
    return r;
  }

 private:
  // Selector<float> sums SAW in float first (twice the lanes per instruction), then in
  // double only where the float error bound leaves a decision open; the selection is
  // that of the double sums, bit for bit (docs/semantics.md).
  static constexpr bool kFloatPass = std::is_same_v<Scalar, float>;

  // The float pass: R in float, the exact extremes of each view, Ŝ from them, then the
  // refining selection. False (nothing done) where it does not apply: Selector<double>,
  // SAW off, or scores large enough that a float sum could overflow.
  bool float_pass(BasicSelection<Scalar>& out) noexcept {
    if constexpr (!kFloatPass) {
      (void)out;
      recomputed_ = layout().num_tokens();
      return false;
    } else {
      if (!options_.saw.enabled) {
        recomputed_ = layout().num_tokens();
        return false;
      }
      const ViewLayout& L = layout();
      const Index V = L.num_views();
      const detail::Kernels& K = *kernels_;
      for (Index v = 0; v < V; ++v) {
        const Index off = L.offset(v), n = L.view_size(v);
        const double m = K.abs_max_float(out.intra.data() + off, n);
        if (!(m * saw_.max_kernel_sum(v) < 1e36)) {
          recomputed_ = L.num_tokens();
          return false;
        }
        bound_[std::size_t(v)] = saw_.float_error_bound(v, m);
      }
      saw_.weigh_float(out.intra.data(), rf_.data(), pairs_.data());  // non-finite ones 0
      // Ŝ from the float R and the float extremes, with a bound on its distance to the
      // exact Ŝ; the exact extremes are summed only for a view whose tokens must be made
      // exact (ensure_extremes), or at once where the float range is too narrow to bound.
      for (Index v = 0; v < V; ++v) {
        const Index off = L.offset(v), n = L.view_size(v);
        double* r = refined_.data() + off;
        double a, b;
        K.widen_range(rf_.data() + off, n, r, &a, &b);
        std::fill(exact_.begin() + off, exact_.begin() + off + n, 0);
        const double e = bound_[std::size_t(v)];
        known_[std::size_t(v)] = 0;
        flo_[std::size_t(v)] = a;
        fhi_[std::size_t(v)] = b;
        const Normalization mode = options_.saw.normalization;
        const bool narrow = mode == Normalization::minmax ? !(b - a > 8.0 * e)
                            : mode == Normalization::max  ? !(b > 2.0 * e)
                                                          : false;
        if (narrow) {
          ensure_extremes(v);
          normalize_exactly(v, r, n);
          err_[std::size_t(v)] = normalized_error(v, e);
        } else {
          normalize(K, mode, r, n, a, b);  // not narrow: a < b, b > 0
          err_[std::size_t(v)] = approximate_normalized_error(mode, a, b, e);
        }
      }
      selector_.select_refining(
          detail::kUnguarded, refined_.data(), inter_.data(), err_.data(),
          [this](const Index* g, Index count) { make_exact(g, count, /*normalized=*/true); },
          out.kept.data(), out.kept_per_view.data());
      return true;
    }
  }

  // The exact min and max of view v's R, once per call: the true extremes lie within 2E
  // of the float ones, so they are among the tokens summed in double here (which keep
  // their exact values), and every other token is strictly between them.
  void ensure_extremes(Index v) noexcept {
    if (known_[std::size_t(v)]) return;
    const ViewLayout& L = layout();
    const Index off = L.offset(v), n = L.view_size(v);
    const double e = bound_[std::size_t(v)];
    const double top = fhi_[std::size_t(v)] - 2.0 * e, bottom = flo_[std::size_t(v)] + 2.0 * e;
    const Index c = kernels_->outside(rf_.data() + off, n, top, bottom, off, extremes_.data());
    saw_.exact_weights(s_.data(), extremes_.data(), c, extreme_r_.data());
    double mn = std::numeric_limits<double>::infinity(), mx = -mn;
    for (Index j = 0; j < c; ++j) {
      mn = std::min(mn, extreme_r_[std::size_t(j)]);
      mx = std::max(mx, extreme_r_[std::size_t(j)]);
    }
    lo_[std::size_t(v)] = mn;
    hi_[std::size_t(v)] = mx;
    known_[std::size_t(v)] = 1;
    for (Index j = 0; j < c; ++j) {
      const Index g = extremes_[std::size_t(j)];
      if (!exact_[std::size_t(g)]) set_exact(v, g, extreme_r_[std::size_t(j)], true);
    }
  }

  // Bound on |Ŝ_float − exact Ŝ| when Ŝ_float uses the float extremes a, b and every
  // float R (extremes included) is within e of its double value. minmax: the difference
  // is (Δ₁(B − A) − (R − A)Δ₂)/((b − a)(B − A)) with |Δ₁|, |Δ₂| ≤ 2e and exact Ŝ in
  // [0, 1], so at most 4e/(b − a). max: (δ₁B − Rδ₂)/(bB), at most e/b + |R|e/(b(b − e)).
  // Plus a few roundings of both quotients.
  static double approximate_normalized_error(Normalization mode, double a, double b,
                                             double e) noexcept {
    const double u = std::numeric_limits<double>::epsilon();
    switch (mode) {
      case Normalization::minmax:
        return 4.0 * e / (b - a) * (1.0 + 8.0 * u) + 8.0 * u;
      case Normalization::max: {
        const double big = std::max(std::abs(a), std::abs(b)) + e;
        return (e / b + big * e / (b * (b - e))) * (1.0 + 8.0 * u) + 8.0 * u * (1.0 + big / b);
      }
      case Normalization::none:
        break;
    }
    return e * (1.0 + 8.0 * u);
  }

  // Bound on |Ŝ − exact Ŝ| of view v's float entries, from the bound e on R, plus the
  // rounding of the normalisation itself.
  double normalized_error(Index v, double e) const noexcept {
    const double mn = lo_[std::size_t(v)], mx = hi_[std::size_t(v)];
    const double eps = 4.0 * std::numeric_limits<double>::epsilon();
    switch (options_.saw.normalization) {
      case Normalization::minmax:
        if (!(mx > mn)) return 0.0;  // every Ŝ is 1
        return e / (mx - mn) * (1.0 + eps) +
               eps * (1.0 + (std::abs(mn) + std::abs(mx)) / (mx - mn));
      case Normalization::max:
        if (!(mx > 0.0)) return 0.0;
        return e / mx * (1.0 + eps) + eps * (1.0 + std::abs(mn) / mx);
      case Normalization::none:
        break;
    }
    return e + eps * std::max(std::abs(mn), std::abs(mx));
  }

  // Replaces the listed entries of refined_ (global indices, ascending) by their double
  // R, normalised with the view's exact extremes when `normalized`. The tokens of all
  // views go to SpatialWeighting::exact_weights in one batch; a view asked for more than
  // a quarter of its tokens is summed whole by the double kernel instead.
  void make_exact(const Index* g, Index count, bool normalized) noexcept {
    if constexpr (kFloatPass) {
      const ViewLayout& L = layout();
      Index c = 0, j = 0;
      while (j < count) {
        const Index v = L.view_of(g[j]), off = L.offset(v), n = L.view_size(v), first = c;
        if (normalized) ensure_extremes(v);
        for (; j < count && g[j] < off + n; ++j)
          if (!exact_[std::size_t(g[j])]) targets_[std::size_t(c++)] = g[j];
        if (4 * (c - first) > n) {
          c = first;
          saw_.weigh(v, s_.data() + off, values_.data());
          for (Index i = 0; i < n; ++i)
            if (!exact_[std::size_t(off + i)])
              set_exact(v, off + i, values_[std::size_t(i)], normalized);
        }
      }
      saw_.exact_weights(s_.data(), targets_.data(), c, values_.data());
      for (Index i = 0; i < c; ++i) {
        const Index t = targets_[std::size_t(i)];
        set_exact(L.view_of(t), t, values_[std::size_t(i)], normalized);
      }
    } else {
      (void)g;
      (void)count;
      (void)normalized;
    }
  }

  void set_exact(Index v, Index g, double r, bool normalized) noexcept {
    refined_[std::size_t(g)] = normalized ? normalized_value(v, r) : r;
    exact_[std::size_t(g)] = 1;
    ++recomputed_;
  }

  // normalized_value over the entries of view v (at r) not yet exact.
  void normalize_exactly(Index v, double* r, Index n) noexcept {
    const unsigned char* done = exact_.data() + layout().offset(v);
    for (Index i = 0; i < n; ++i)
      if (!done[i]) r[i] = normalized_value(v, r[i]);
  }

  // Ŝ of an exact R, exactly as `normalize` computes it from the view's extremes.
  double normalized_value(Index v, double x) const noexcept {
    return bfa::normalized_value(options_.saw.normalization, x, lo_[std::size_t(v)],
                                 hi_[std::size_t(v)]);
  }

  [[noreturn]] void fail_nonfinite(const char* what, Index i, double x) const {
    if (std::string(what) == "S_intra") {
      const TokenPosition p = layout().locate(i);
      detail::fail<NonFiniteError>(detail::concat(what, "[", i, "] (view ", p.view, ", row ", p.row,
                                                  ", col ", p.col, ") is ", x,
                                                  " and strict mode is on"));
    }
    detail::fail<NonFiniteError>(
        detail::concat(what, "[", i, "] is ", x, " and strict mode is on"));
  }

  SelectionOptions options_;
  SpatialWeighting saw_;
  HierarchicalSelector selector_;
  std::vector<double> s_, refined_, inter_;
  Index recomputed_ = 0;
  // The float pass (Selector<float> with SAW on), all sized at construction.
  std::vector<float> rf_;                     // R in float
  std::vector<float> pairs_;                  // weigh_float's scratch
  std::vector<unsigned char> exact_;          // 1 where refined_ holds the double value
  std::vector<Index> targets_;                // tokens to sum in double
  std::vector<Index> extremes_;               // candidates for the min and max of R
  std::vector<double> values_;                // their double R
  std::vector<double> extreme_r_;             // their double R
  std::vector<double> lo_, hi_;               // per view: exact min and max of R
  std::vector<double> flo_, fhi_, bound_;     // per view: float min and max of R, its bound E
  std::vector<unsigned char> known_;          // per view: lo_ and hi_ are known this call
  std::vector<double> err_;                   // per view: bound on |Ŝ − exact Ŝ|
  detail::UseFlag busy_;                      // held by the running select
  const detail::Kernels* kernels_ = nullptr;  // the kernel set chosen at configuration
};

extern template class Selector<float>;
extern template class Selector<double>;

}  // namespace bfa
