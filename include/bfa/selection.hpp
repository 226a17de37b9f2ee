#pragma once
/// @file selection.hpp
/// Hierarchical local/global selection (SPEC §4), usable on its own from scores.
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
#include <vector>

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
/// @note Thread safety: `select` uses the object's scratch; one call at a time per object
///       (copy the object for another thread).
class HierarchicalSelector {
 public:
  HierarchicalSelector() = default;

  /// @param alpha  one ratio for all views, or one per view, each in [0, 1]
  ///               (empty: default_alpha(V))
  /// @param beta   global drop ratio in [0, 1)
  /// @throws InvalidArgument for ratios out of range, a wrong number of ratios, or K = 0.
  HierarchicalSelector(const ViewLayout& layout, std::vector<double> alpha, double beta)
      : layout_(layout), beta_(beta) {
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
    scratch_.resize(n);
    survivor_.resize(n);
    global_key_.resize(n);
    survivor_end_.resize(std::size_t(V));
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
  void select(const double* refined, const double* inter, Index* kept,
              Index* kept_per_view) noexcept {
    // Local stage: the keep_v best of each view, by (Ŝ desc, index asc); the survivors
    // come out view by view, ascending, with their global key F = S_inter·Ŝ.
    const Index V = layout_.num_views();
    Index m = 0;
    for (Index v = 0; v < V; ++v) {
      const Index off = layout_.offset(v), n = layout_.view_size(v), keep = local_keep(v);
      const double* r = refined + off;
      double* key = key_.data();
      for (Index i = 0; i < n; ++i) key[i] = detail::rank_key(r[i]);
      Index* out = survivor_.data() + m;
      const Index got = keep_best(key, n, keep, off, out);
      BFA_ASSERT(got == keep);
      for (Index j = 0; j < got; ++j)
        global_key_[std::size_t(m + j)] = detail::rank_key(inter[v] * refined[out[j]]);
      m += got;
      survivor_end_[std::size_t(v)] = m;
    }
    // Global stage over the M survivors, by (S_inter·Ŝ desc, index asc). The survivors
    // are ascending, so a position among them orders as its global index does.
    const double threshold = kth_largest(global_key_.data(), m, k_);
    Index above = 0;
    for (Index j = 0; j < m; ++j) above += global_key_[std::size_t(j)] > threshold;
    Index equal_left = k_ - above, c = 0, begin = 0;
    for (Index v = 0; v < V; ++v) {
      const Index end = survivor_end_[std::size_t(v)];
      Index count = 0;
      for (Index j = begin; j < end; ++j) {
        if (wins(global_key_[std::size_t(j)], threshold, equal_left)) {
          kept[c++] = survivor_[std::size_t(j)];
          ++count;
        }
      }
      kept_per_view[v] = count;
      begin = end;
    }
    BFA_ASSERT(c == k_);
  }

 private:
  // The k-th largest of key[0..n) (1 <= k <= n), from a selection on a copy.
  double kth_largest(const double* key, Index n, Index k) noexcept {
    double* tmp = scratch_.data();
    std::copy(key, key + n, tmp);
    if (k == n) return *std::min_element(tmp, tmp + n);
    std::nth_element(tmp, tmp + (k - 1), tmp + n, std::greater<double>());
    return tmp[k - 1];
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
    Index above = 0;
    for (Index i = 0; i < n; ++i) above += key[i] > threshold;
    Index equal_left = k - above, c = 0;
    for (Index i = 0; i < n; ++i)
      if (wins(key[i], threshold, equal_left)) out[c++] = base + i;
    return c;
  }

  // In a pass in ascending index order: a key above the threshold is kept, and so are
  // the first `equal_left` keys equal to it.
  static bool wins(double key, double threshold, Index& equal_left) noexcept {
    if (key > threshold) return true;
    if (key == threshold && equal_left > 0) {
      --equal_left;
      return true;
    }
    return false;
  }

  ViewLayout layout_;
  std::vector<double> alpha_;
  double beta_ = kDefaultBeta;
  std::vector<Index> keep_;
  Index survivors_ = 0;
  Index k_ = 0;
  std::vector<double> key_;          // one view's local keys
  std::vector<double> scratch_;      // a copy of keys for the k-th largest
  std::vector<Index> survivor_;      // the M local survivors, ascending
  std::vector<double> global_key_;   // F of each survivor
  std::vector<Index> survivor_end_;  // V ends of each view's survivors in survivor_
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
/// @note Thread safety: one `select` at a time per object; copy it for another thread.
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
        inter_(std::size_t(layout.num_views())) {}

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
    BFA_CHECK(out.kept.size() == std::size_t(output_size()) && out.intra.size() == s_.size() &&
                  out.inter.size() == inter_.size(),
              "the result holds ", out.kept.size(), " indices and ", out.intra.size(),
              " scores but this selector needs ", output_size(), " and ", s_.size(),
              " (make it with make_result())");
    Index replaced = 0;
    const Index N = layout().num_tokens(), V = layout().num_views();
    for (Index g = 0; g < N; ++g) {
      double x = double(intra[g]);
      if (BFA_UNLIKELY(!std::isfinite(x))) {
        if (options_.strict) fail_nonfinite("S_intra", g, x);
        x = 0.0;
        ++replaced;
      }
      s_[std::size_t(g)] = x;
      out.intra[std::size_t(g)] = Scalar(x);
    }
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
    saw_.apply(s_.data(), refined_.data());
    for (Index g = 0; g < N; ++g) out.refined[std::size_t(g)] = Scalar(refined_[std::size_t(g)]);
    selector_.select(refined_.data(), inter_.data(), out.kept.data(), out.kept_per_view.data());
    out.replaced_nonfinite = replaced;
  }

  /// Allocating convenience.
  BasicSelection<Scalar> select(const Scalar* intra, const Scalar* inter) {
    BasicSelection<Scalar> r = make_result();
    select(intra, inter, r);
    return r;
  }

 private:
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
};

extern template class Selector<float>;
extern template class Selector<double>;

}  // namespace bfa
