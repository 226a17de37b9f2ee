#include "bfa/strategies.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <utility>

namespace bfa {
namespace {

constexpr double kNegInf = -std::numeric_limits<double>::infinity();

// ------------------------------------------------------------------------------------
// Shared pieces

/// Moves the k best of idx[0..n) to the front: larger key[g] first, then the smaller
/// global index g (the tie rule of docs/semantics.md, "Selection"). The front is in no particular
/// order.
void top_k(Index* idx, Index n, Index k, const double* key) noexcept {
  if (k <= 0 || k >= n) return;
  std::nth_element(idx, idx + k, idx + n, [key](Index a, Index b) {
    return key[a] > key[b] || (key[a] == key[b] && a < b);
  });
}

/// Sorts out.kept ascending and counts it per view.
void finish_indices(const ViewLayout& layout, StrategyResult& out) noexcept {
  std::sort(out.kept.begin(), out.kept.end());
  std::size_t j = 0;
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Index end = layout.offset(v) + layout.view_size(v);
    Index c = 0;
    while (j < out.kept.size() && out.kept[j] < end) ++c, ++j;
    out.kept_per_view[std::size_t(v)] = c;
  }
}

[[noreturn]] void fail_nonfinite(const ViewLayout& layout, const char* what, Index i, double x,
                                 bool per_token) {
  if (per_token) {
    const TokenPosition p = layout.locate(i);
    detail::fail<NonFiniteError>(detail::concat(what, "[", i, "] (view ", p.view, ", row ", p.row,
                                                ", col ", p.col, ") is ", x,
                                                " and strict mode is on"));
  }
  detail::fail<NonFiniteError>(detail::concat(what, "[", i, "] is ", x, " and strict mode is on"));
}

/// S_intra / S_inter as the selection sees them (a non-finite score becomes 0, or throws
/// in strict mode: docs/semantics.md, "Non-finite numbers"), then SAW and the
/// normalisation (docs/semantics.md, "Scores and SAW"), all in double as in
/// Selector, so that `flat` and `adaptive_ratio` rank exactly what `bfapp` ranks.
class ScoreStage {
 public:
  ScoreStage() = default;
  ScoreStage(const ViewLayout& layout, const SawOptions& saw, bool strict)
      : layout_(layout),
        saw_(layout, saw),
        strict_(strict),
        s_(std::size_t(layout.num_tokens())),
        refined_(std::size_t(layout.num_tokens())),
        inter_(std::size_t(layout.num_views())) {}

  /// Fills s, Ŝ and S_inter (and their copies in `out`); returns how many were replaced.
  Index run(const float* intra, const float* inter, StrategyResult& out) {
    Index replaced = 0;
    const Index N = layout_.num_tokens(), V = layout_.num_views();
    for (Index g = 0; g < N; ++g) {
      double x = double(intra[g]);
      if (BFA_UNLIKELY(!std::isfinite(x))) {
        if (strict_) fail_nonfinite(layout_, "S_intra", g, x, true);
        x = 0.0;
        ++replaced;
      }
      s_[std::size_t(g)] = x;
      out.intra[std::size_t(g)] = float(x);
    }
    for (Index v = 0; v < V; ++v) {
      double x = double(inter[v]);
      if (BFA_UNLIKELY(!std::isfinite(x))) {
        if (strict_) fail_nonfinite(layout_, "S_inter", v, x, false);
        x = 0.0;
        ++replaced;
      }
      inter_[std::size_t(v)] = x;
      out.inter[std::size_t(v)] = float(x);
    }
    saw_.apply(s_.data(), refined_.data());
    for (Index g = 0; g < N; ++g) out.refined[std::size_t(g)] = float(refined_[std::size_t(g)]);
    return replaced;
  }

  const double* refined() const noexcept { return refined_.data(); }
  const double* inter() const noexcept { return inter_.data(); }

 private:
  ViewLayout layout_;
  SpatialWeighting saw_;
  bool strict_ = false;
  std::vector<double> s_, refined_, inter_;
};

// ------------------------------------------------------------------------------------
// bfapp, no_saw, no_inter: the library's Selector (docs/semantics.md, "Selection")

class HierarchicalStrategy final : public Strategy {
 public:
  HierarchicalStrategy(std::string name, const ViewLayout& layout, const StrategyOptions& options,
                       bool saw, bool use_inter)
      : Strategy(std::move(name), layout, options, OutputKind::indices, false,
                 StrategyNeeds{true, use_inter, false, false}),
        selector_(layout, with_saw(options.selection, saw)),
        selection_(selector_.make_result()),
        use_inter_(use_inter),
        ones_(std::size_t(layout.num_views()), 1.0f) {
    set_output_size(selector_.output_size());
    set_reports(true, true);
  }

 private:
  static SelectionOptions with_saw(SelectionOptions o, bool saw) {
    if (!saw) o.saw.enabled = false;
    return o;
  }

  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    selector_.select(in.intra.data, use_inter_ ? in.inter.data : ones_.data(), selection_);
    out.kept.assign(selection_.kept.begin(), selection_.kept.end());
    out.kept_per_view = selection_.kept_per_view;
    out.intra = selection_.intra;
    out.refined = selection_.refined;
    out.inter = selection_.inter;
    out.replaced_nonfinite = selection_.replaced_nonfinite;
  }

  Selector<float> selector_;
  Selection selection_;
  bool use_inter_;
  std::vector<float> ones_;
};

// ------------------------------------------------------------------------------------
// flat: one ranking of all N tokens by F = S_inter·Ŝ

class FlatStrategy final : public Strategy {
 public:
  FlatStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("flat", layout, options, OutputKind::indices, false,
                 StrategyNeeds{true, true, false, false}),
        scores_(layout, options.selection.saw, options.selection.strict),
        order_(std::size_t(layout.num_tokens())),
        key_(std::size_t(layout.num_tokens())) {
    set_output_size(budget());
    set_reports(true, true);
  }

 private:
  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    out.replaced_nonfinite = scores_.run(in.intra.data, in.inter.data, out);
    const ViewLayout& L = layout();
    for (Index v = 0; v < L.num_views(); ++v)
      for (Index g = L.offset(v); g < L.offset(v) + L.view_size(v); ++g)
        key_[std::size_t(g)] = detail::rank_key(scores_.inter()[v] * scores_.refined()[g]);
    std::iota(order_.begin(), order_.end(), Index(0));
    const Index k = budget();
    top_k(order_.data(), L.num_tokens(), k, key_.data());
    out.kept.assign(order_.begin(), order_.begin() + k);
    finish_indices(L, out);
  }

  ScoreStage scores_;
  std::vector<Index> order_;
  std::vector<double> key_;
};

// ------------------------------------------------------------------------------------
// random: K tokens drawn uniformly without replacement

/// Uniform integer in [0, bound), bound ≥ 1, by rejection: unbiased and the same on every
/// standard library (std::uniform_int_distribution's mapping is unspecified).
std::uint64_t draw_below(std::mt19937_64& rng, std::uint64_t bound) noexcept {
  const std::uint64_t threshold = (std::uint64_t(0) - bound) % bound;  // 2^64 mod bound
  for (;;) {
    const std::uint64_t r = rng();
    if (r >= threshold) return r % bound;
  }
}

class RandomStrategy final : public Strategy {
 public:
  RandomStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("random", layout, options, OutputKind::indices, false, StrategyNeeds{}),
        rng_(options.seed),
        perm_(std::size_t(layout.num_tokens())) {
    set_output_size(budget());
  }

 private:
  void do_run(const StrategyInputs&, StrategyResult& out) override {
    // The first K steps of a Fisher–Yates shuffle of the identity: a uniform K-subset.
    std::iota(perm_.begin(), perm_.end(), Index(0));
    const Index n = layout().num_tokens(), k = budget();
    for (Index i = 0; i < k; ++i) {
      const Index j = i + Index(draw_below(rng_, std::uint64_t(n - i)));
      std::swap(perm_[std::size_t(i)], perm_[std::size_t(j)]);
    }
    out.kept.assign(perm_.begin(), perm_.begin() + k);
    finish_indices(layout(), out);
  }

  std::mt19937_64 rng_;
  std::vector<Index> perm_;
};

// ------------------------------------------------------------------------------------
// view_budget: BFA's per-view budget in proportion to S_inter, uniform stride per view

constexpr double kSplitTol = 1e-9;

/// The split of docs/strategies.md. `state` is V entries of scratch. Preconditions
/// (checked by the callers): 0 ≤ budget ≤ N, weights finite and ≥ 0.
void split_budget_into(const ViewLayout& layout, Index budget, const double* weights, Index* counts,
                       Index* state) noexcept {
  enum : Index { kOpen = 0, kCapped = 1, kFinal = 2, kExtra = 3 };
  const Index V = layout.num_views();
  for (Index v = 0; v < V; ++v) state[v] = kOpen, counts[v] = 0;
  Index rest = budget;
  for (;;) {
    Index open = 0;
    double total = 0.0;
    for (Index v = 0; v < V; ++v)
      if (state[v] == kOpen) ++open, total += weights[v];
    if (open == 0) break;  // every view capped: rest is 0 since budget ≤ N
    const bool equal = !(total > 0.0);
    auto quota = [&](Index v) {
      return double(rest) * (equal ? 1.0 : weights[v]) / (equal ? double(open) : total);
    };
    // A view whose quota reaches its size is capped at N_v; the others share what is
    // left in a new round, because their quotas grow.
    bool capped = false;
    for (Index v = 0; v < V; ++v)
      if (state[v] == kOpen && quota(v) + kSplitTol >= double(layout.view_size(v))) {
        state[v] = kCapped;
        counts[v] = layout.view_size(v);
        capped = true;
      }
    if (capped) {
      for (Index v = 0; v < V; ++v)
        if (state[v] == kCapped) rest -= counts[v], state[v] = kFinal;
      continue;
    }
    // Largest remainder: floors first, then one extra each to the largest remainders
    // (remainders within 1e-9 count as equal: the smaller view wins).
    Index given = 0;
    for (Index v = 0; v < V; ++v)
      if (state[v] == kOpen) {
        counts[v] = Index(std::floor(quota(v) + kSplitTol));
        given += counts[v];
      }
    for (Index extra = rest - given; extra > 0; --extra) {
      Index best = -1;
      double best_r = 0.0;
      for (Index v = 0; v < V; ++v) {
        if (state[v] != kOpen || counts[v] >= layout.view_size(v)) continue;
        const double r = quota(v) - double(counts[v]);
        if (best < 0 || r > best_r + kSplitTol) best = v, best_r = r;
      }
      if (best < 0) {  // unreachable by arithmetic; keeps the sum exact regardless
        for (Index v = 0; v < V && best < 0; ++v)
          if (counts[v] < layout.view_size(v)) best = v;
      }
      BFA_ASSERT(best >= 0);
      ++counts[best];
      if (state[best] == kOpen) state[best] = kExtra;
    }
    break;
  }
}

void check_split_inputs(const ViewLayout& layout, Index budget, const double* weights, Index n) {
  BFA_CHECK(n == layout.num_views(), "split_budget got ", n,
            " weights but the layout has V=", layout.num_views(), " views");
  BFA_CHECK(budget >= 0 && budget <= layout.num_tokens(), "split_budget: budget=", budget,
            " is outside [0, N=", layout.num_tokens(), "]");
  for (Index v = 0; v < n; ++v)
    BFA_CHECK(std::isfinite(weights[v]) && weights[v] >= 0.0, "split_budget: weight[", v,
              "]=", weights[v], " must be finite and >= 0");
}

class ViewBudgetStrategy final : public Strategy {
 public:
  ViewBudgetStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("view_budget", layout, options, OutputKind::indices, false,
                 StrategyNeeds{false, true, false, false}),
        weights_(std::size_t(layout.num_views())),
        counts_(std::size_t(layout.num_views())),
        state_(std::size_t(layout.num_views())) {
    set_output_size(budget());
    set_reports(false, true);
  }

 private:
  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    const ViewLayout& L = layout();
    Index replaced = 0;
    for (Index v = 0; v < L.num_views(); ++v) {
      double x = double(in.inter[v]);
      if (BFA_UNLIKELY(!std::isfinite(x))) {
        if (options().selection.strict) fail_nonfinite(L, "S_inter", v, x, false);
        x = 0.0;
        ++replaced;
      }
      out.inter[std::size_t(v)] = float(x);
      // A sigmoid never gives a negative score; a caller's negative one weighs nothing.
      weights_[std::size_t(v)] = std::max(x, 0.0);
    }
    out.replaced_nonfinite = replaced;
    split_budget_into(L, budget(), weights_.data(), counts_.data(), state_.data());
    out.kept.clear();
    for (Index v = 0; v < L.num_views(); ++v) {
      const Index n = L.view_size(v), k = counts_[std::size_t(v)];
      // Centred uniform stride in raster order: sample j sits at ⌊(2j+1)·N_v / (2k)⌋.
      for (Index j = 0; j < k; ++j) out.kept.push_back(L.offset(v) + (2 * j + 1) * n / (2 * k));
    }
    finish_indices(L, out);
  }

  std::vector<double> weights_;
  std::vector<Index> counts_, state_;
};

// ------------------------------------------------------------------------------------
// adaptive_ratio: each step drops ⌊f·#{score < θ}⌋ of its lowest-ranked tokens

class AdaptiveRatioStrategy final : public Strategy {
 public:
  AdaptiveRatioStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("adaptive_ratio", layout, options, OutputKind::indices, true,
                 StrategyNeeds{true, true, false, false}),
        scores_(layout, options.selection.saw, options.selection.strict),
        order_(std::size_t(layout.num_tokens())),
        key_(std::size_t(layout.num_tokens())) {
    BFA_CHECK(std::isfinite(options.adaptive_threshold),
              "adaptive_threshold=", options.adaptive_threshold, " must be finite");
    BFA_CHECK(options.adaptive_factor >= 0.0 && options.adaptive_factor < 1.0,
              "adaptive_factor=", options.adaptive_factor, " is outside [0, 1)");
    set_output_size(layout.num_tokens());
    set_reports(true, true);
  }

 private:
  Index drop_count(Index below) const noexcept {
    return Index(std::floor(options().adaptive_factor * double(below) + 1e-9));
  }

  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    out.replaced_nonfinite = scores_.run(in.intra.data, in.inter.data, out);
    const ViewLayout& L = layout();
    const double theta = options().adaptive_threshold;
    const double* refined = scores_.refined();
    // Local step, per view, on Ŝ.
    Index m = 0;
    for (Index v = 0; v < L.num_views(); ++v) {
      const Index off = L.offset(v), n = L.view_size(v);
      Index below = 0;
      Index* first = order_.data() + m;
      for (Index i = 0; i < n; ++i) {
        const double k = detail::rank_key(refined[off + i]);
        key_[std::size_t(off + i)] = k;
        first[i] = off + i;
        below += k < theta;
      }
      const Index keep = n - drop_count(below);
      top_k(first, n, keep, key_.data());
      m += keep;
    }
    // Global step over the survivors, on F = S_inter·Ŝ.
    Index below = 0;
    for (Index j = 0; j < m; ++j) {
      const Index g = order_[std::size_t(j)];
      const double k = detail::rank_key(scores_.inter()[L.view_of(g)] * refined[g]);
      key_[std::size_t(g)] = k;
      below += k < theta;
    }
    const Index keep = m - drop_count(below);
    top_k(order_.data(), m, keep, key_.data());
    out.kept.assign(order_.begin(), order_.begin() + keep);
    finish_indices(L, out);
  }

  ScoreStage scores_;
  std::vector<Index> order_;
  std::vector<double> key_;
};

// ------------------------------------------------------------------------------------
// pool: adaptive average pooling of every grid

class PoolStrategy final : public Strategy {
 public:
  PoolStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("pool", layout, options, OutputKind::pooled_rows, false,
                 StrategyNeeds{false, false, true, false}),
        grids_(pool_target_grids(layout, budget())),
        acc_(std::size_t(std::max<Index>(options.token_dim, 0))) {
    Index p = 0;
    for (const Grid& g : grids_) p += g.size();
    set_output_size(p);
  }

 private:
  void shape(StrategyResult& out, Index d) const override {
    Strategy::shape(out, d);
    out.pooled_grids = grids_;
  }

  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    const ViewLayout& L = layout();
    const Index d = in.tokens.cols();
    if (Index(acc_.size()) != d) acc_.resize(std::size_t(d));  // only when D is new
    Index row = 0;
    for (Index v = 0; v < L.num_views(); ++v) {
      const Grid g = grids_[std::size_t(v)];
      const TokenMap<float> view(in.tokens.row(L.offset(v)), L.view_size(v), d,
                                 in.tokens.row_stride());
      adaptive_avg_pool(view, L.grid(v), g, out.pooled.middleRows(row, g.size()), acc_.data());
      out.kept_per_view[std::size_t(v)] = g.size();
      row += g.size();
    }
  }

  std::vector<Grid> grids_;
  std::vector<double> acc_;
};

// ------------------------------------------------------------------------------------
// dart: duplication-aware selection by pivot similarity (docs/strategies.md, embedding level)

class DartStrategy final : public Strategy {
 public:
  DartStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("dart", layout, options, OutputKind::indices, false,
                 StrategyNeeds{false, false, true, false}),
        l1_(std::size_t(layout.num_tokens())),
        l2_(std::size_t(layout.num_tokens())),
        key_(std::size_t(layout.num_tokens())),
        order_(std::size_t(layout.num_tokens())),
        taken_(std::size_t(layout.num_tokens())) {
    BFA_CHECK(options.dart_pivots >= 1, "dart_pivots=", options.dart_pivots, " must be >= 1");
    set_output_size(budget());
  }

 private:
  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    const Index N = layout().num_tokens(), D = in.tokens.cols(), K = budget();
    const Index p = std::min(options().dart_pivots, K);
    for (Index g = 0; g < N; ++g) {
      const float* x = in.tokens.row(g);
      double a = 0.0, s = 0.0;
      for (Index c = 0; c < D; ++c) a += std::abs(double(x[c])), s += double(x[c]) * double(x[c]);
      l1_[std::size_t(g)] = a;
      l2_[std::size_t(g)] = std::sqrt(s);
      key_[std::size_t(g)] = detail::rank_key(a);
      taken_[std::size_t(g)] = 0;
    }
    // Pivots: the p largest L1 norms, in ranking order (largest first, ties to the
    // smaller index).
    std::iota(order_.begin(), order_.end(), Index(0));
    top_k(order_.data(), N, p, key_.data());
    const double* key = key_.data();
    std::sort(order_.begin(), order_.begin() + p,
              [key](Index a, Index b) { return key[a] > key[b] || (key[a] == key[b] && a < b); });
    out.kept.assign(order_.begin(), order_.begin() + p);
    for (Index i = 0; i < p; ++i) taken_[std::size_t(out.kept[std::size_t(i)])] = 1;
    const Index quota = (K - p + p - 1) / p;  // ⌈(K − p)/p⌉
    for (Index i = 0; i < p && Index(out.kept.size()) < K; ++i) {
      const Index pivot = out.kept[std::size_t(i)];
      const Index take = std::min(quota, K - Index(out.kept.size()));
      if (take <= 0) continue;
      const float* a = in.tokens.row(pivot);
      Index n = 0;
      for (Index g = 0; g < N; ++g) {
        if (taken_[std::size_t(g)]) continue;
        const float* b = in.tokens.row(g);
        double dot = 0.0;
        for (Index c = 0; c < D; ++c) dot += double(a[c]) * double(b[c]);
        const double cosine = dot / std::max(l2_[std::size_t(pivot)] * l2_[std::size_t(g)], 1e-8);
        // Lowest similarity first; a NaN similarity counts as the highest.
        key_[std::size_t(g)] = std::isnan(cosine) ? kNegInf : -cosine;
        order_[std::size_t(n++)] = g;
      }
      top_k(order_.data(), n, take, key_.data());
      for (Index j = 0; j < take; ++j) {
        const Index g = order_[std::size_t(j)];
        taken_[std::size_t(g)] = 1;
        out.kept.push_back(g);
      }
    }
    finish_indices(layout(), out);
  }

  std::vector<double> l1_, l2_, key_;
  std::vector<Index> order_;
  std::vector<unsigned char> taken_;
};

// ------------------------------------------------------------------------------------
// topk_external: the K largest caller-given scores

class TopkExternalStrategy final : public Strategy {
 public:
  TopkExternalStrategy(const ViewLayout& layout, const StrategyOptions& options)
      : Strategy("topk_external", layout, options, OutputKind::indices, false,
                 StrategyNeeds{false, false, false, true}),
        order_(std::size_t(layout.num_tokens())),
        key_(std::size_t(layout.num_tokens())) {
    set_output_size(budget());
  }

 private:
  void do_run(const StrategyInputs& in, StrategyResult& out) override {
    const Index N = layout().num_tokens();
    Index replaced = 0;
    for (Index g = 0; g < N; ++g) {
      const double x = double(in.external[g]);
      if (BFA_UNLIKELY(std::isnan(x))) {
        if (options().selection.strict) fail_nonfinite(layout(), "external score", g, x, true);
        ++replaced;
      }
      key_[std::size_t(g)] = detail::rank_key(x);  // NaN ranks below every number
    }
    out.replaced_nonfinite = replaced;
    std::iota(order_.begin(), order_.end(), Index(0));
    top_k(order_.data(), N, budget(), key_.data());
    out.kept.assign(order_.begin(), order_.begin() + budget());
    finish_indices(layout(), out);
  }

  std::vector<Index> order_;
  std::vector<double> key_;
};

struct Entry {
  const char* name;
  const char* label;
};
// The paper's ablation table, top to bottom, then the main table's DART, then FastV-style.
constexpr Entry kCatalog[] = {
    {"no_inter", "w/o Inter-IP"},
    {"view_budget", "w/o Intra-IP (BFA)"},
    {"flat", "w/o Hierarchical"},
    {"no_saw", "w/o Adaptive Weight"},
    {"pool", "Adaptive Pooling"},
    {"random", "Random Drop"},
    {"adaptive_ratio", "Adaptive Ratio Drop"},
    {"bfapp", "Our BFA++"},
    {"dart", "DART"},
    {"topk_external", "External top-k (FastV)"},
};

[[noreturn]] void fail_unknown(std::string_view name) {
  std::string valid;
  for (const Entry& e : kCatalog) {
    if (!valid.empty()) valid += ", ";
    valid += e.name;
  }
  detail::fail<InvalidArgument>(
      detail::concat("strategy '", name, "' is unknown (valid: ", valid, ")"));
}

}  // namespace

// ------------------------------------------------------------------------------------
// Public entry points

const char* to_string(OutputKind kind) noexcept {
  return kind == OutputKind::indices ? "indices" : "pooled_rows";
}

Strategy::Strategy(std::string name, const ViewLayout& layout, const StrategyOptions& options,
                   OutputKind kind, bool adaptive, StrategyNeeds needs)
    : name_(std::move(name)),
      layout_(layout),
      options_(options),
      kind_(kind),
      adaptive_(adaptive),
      needs_(needs) {
  BFA_CHECK(layout.num_views() >= 1, "strategy '", name_, "' got a layout with V=0 views");
  BFA_CHECK(options.token_dim >= 0, "token_dim=", options.token_dim, " must be >= 0");
  // HierarchicalSelector owns the α/β validation and K (docs/semantics.md, "Selection").
  budget_ =
      HierarchicalSelector(layout, options.selection.alpha, options.selection.beta).output_size();
}

Strategy::~Strategy() = default;

void Strategy::shape(StrategyResult& out, Index d) const {
  const std::size_t N = std::size_t(layout_.num_tokens()), V = std::size_t(layout_.num_views());
  out.kind = kind_;
  out.adaptive_size = adaptive_;
  out.replaced_nonfinite = 0;
  if (kind_ == OutputKind::indices) {
    if (out.kept.capacity() < std::size_t(output_size_))
      out.kept.reserve(std::size_t(output_size_));
    if (out.pooled.size() != 0) out.pooled.resize(0, 0);
    out.pooled_grids.clear();
  } else {
    out.kept.clear();
    if (d > 0 && (out.pooled.rows() != output_size_ || out.pooled.cols() != d))
      out.pooled.resize(output_size_, d);
  }
  out.kept_per_view.resize(V);
  out.intra.resize(reports_intra_ ? N : 0);
  out.refined.resize(reports_intra_ ? N : 0);
  out.inter.resize(reports_inter_ ? V : 0);
}

StrategyResult Strategy::make_result() const {
  StrategyResult r;
  shape(r, options_.token_dim);
  return r;
}

void Strategy::run(const StrategyInputs& in, StrategyResult& out) {
  const Index N = layout_.num_tokens(), V = layout_.num_views();
  if (needs_.intra) {
    BFA_CHECK(in.intra.size == N, "strategy '", name_, "': S_intra has ", in.intra.size,
              " scores but the layout has N=", N, " tokens");
    BFA_CHECK(in.intra.data != nullptr, "strategy '", name_, "': S_intra is a null pointer");
  }
  if (needs_.inter) {
    BFA_CHECK(in.inter.size == V, "strategy '", name_, "': S_inter has ", in.inter.size,
              " scores but the layout has V=", V, " views");
    BFA_CHECK(in.inter.data != nullptr, "strategy '", name_, "': S_inter is a null pointer");
  }
  if (needs_.external) {
    BFA_CHECK(in.external.size == N, "strategy '", name_, "': the external scores have ",
              in.external.size, " entries but the layout has N=", N, " tokens");
    BFA_CHECK(in.external.data != nullptr, "strategy '", name_,
              "': the external scores are a null pointer");
  }
  Index d = options_.token_dim;
  if (needs_.tokens) {
    BFA_CHECK(!in.tokens.empty(), "strategy '", name_, "' needs the token rows, none given");
    BFA_CHECK(in.tokens.rows() == N, "strategy '", name_, "': tokens have ", in.tokens.rows(),
              " rows but the layout has N=", N);
    BFA_CHECK(in.tokens.cols() >= 1, "strategy '", name_, "': tokens have D=", in.tokens.cols(),
              " but D must be >= 1");
    BFA_CHECK(options_.token_dim == 0 || in.tokens.cols() == options_.token_dim, "strategy '",
              name_, "': tokens have D=", in.tokens.cols(), " but token_dim=", options_.token_dim,
              " was configured");
    d = in.tokens.cols();
  }
  shape(out, d);
  do_run(in, out);
}

StrategyResult Strategy::run(const StrategyInputs& in) {
  StrategyResult r = make_result();
  run(in, r);
  return r;
}

std::vector<std::string> strategy_names() {
  std::vector<std::string> names;
  for (const Entry& e : kCatalog) names.emplace_back(e.name);
  return names;
}

std::string paper_label(std::string_view name) {
  for (const Entry& e : kCatalog)
    if (name == e.name) return e.label;
  fail_unknown(name);
}

std::unique_ptr<Strategy> make_strategy(std::string_view name, const ViewLayout& layout,
                                        const StrategyOptions& options) {
  if (name == "bfapp")
    return std::make_unique<HierarchicalStrategy>("bfapp", layout, options, true, true);
  if (name == "no_saw")
    return std::make_unique<HierarchicalStrategy>("no_saw", layout, options, false, true);
  if (name == "no_inter")
    return std::make_unique<HierarchicalStrategy>("no_inter", layout, options, true, false);
  if (name == "flat") return std::make_unique<FlatStrategy>(layout, options);
  if (name == "random") return std::make_unique<RandomStrategy>(layout, options);
  if (name == "view_budget") return std::make_unique<ViewBudgetStrategy>(layout, options);
  if (name == "adaptive_ratio") return std::make_unique<AdaptiveRatioStrategy>(layout, options);
  if (name == "pool") return std::make_unique<PoolStrategy>(layout, options);
  if (name == "dart") return std::make_unique<DartStrategy>(layout, options);
  if (name == "topk_external") return std::make_unique<TopkExternalStrategy>(layout, options);
  fail_unknown(name);
}

std::vector<Index> split_budget(const ViewLayout& layout, Index budget,
                                const std::vector<double>& weights) {
  check_split_inputs(layout, budget, weights.data(), Index(weights.size()));
  std::vector<Index> counts(std::size_t(layout.num_views())), state(counts.size());
  split_budget_into(layout, budget, weights.data(), counts.data(), state.data());
  return counts;
}

std::vector<Grid> pool_target_grids(const ViewLayout& layout, Index budget) {
  const Index V = layout.num_views();
  BFA_CHECK(budget >= V, "pool needs a budget of at least one row per view, but K=", budget,
            " < V=", V);
  Index T = 1;
  for (const Grid& g : layout.grids()) T = std::max({T, g.rows, g.cols});
  auto ceil_div = [](Index a, Index b) { return (a + b - 1) / b; };
  auto total = [&](Index a, Index b) {
    Index p = 0;
    for (const Grid& g : layout.grids()) p += ceil_div(a * g.rows, T) * ceil_div(b * g.cols, T);
    return p;
  };
  // Steps (a, b), |a − b| ≤ 1, scan a then b ascending; keep the first largest total ≤ K.
  // (1, 1) gives V ≤ K, so a candidate always exists.
  Index best_a = 1, best_b = 1, best = total(1, 1);
  for (Index a = 1; a <= T; ++a)
    for (Index b = std::max<Index>(1, a - 1); b <= std::min(T, a + 1); ++b) {
      const Index p = total(a, b);
      if (p <= budget && p > best) best = p, best_a = a, best_b = b;
    }
  std::vector<Grid> grids;
  grids.reserve(std::size_t(V));
  for (const Grid& g : layout.grids())
    grids.push_back(Grid{ceil_div(best_a * g.rows, T), ceil_div(best_b * g.cols, T)});
  return grids;
}

void adaptive_avg_pool(const TokenMap<float>& tokens, Grid in, Grid out_grid, RowRef<float> out,
                       double* acc) noexcept {
  const Index D = tokens.cols();
  for (Index i = 0; i < out_grid.rows; ++i) {
    const Index r0 = i * in.rows / out_grid.rows;
    const Index r1 = ((i + 1) * in.rows + out_grid.rows - 1) / out_grid.rows;
    for (Index j = 0; j < out_grid.cols; ++j) {
      const Index c0 = j * in.cols / out_grid.cols;
      const Index c1 = ((j + 1) * in.cols + out_grid.cols - 1) / out_grid.cols;
      std::fill(acc, acc + D, 0.0);
      for (Index r = r0; r < r1; ++r)
        for (Index c = c0; c < c1; ++c) {
          const float* x = tokens.row(r * in.cols + c);
          for (Index k = 0; k < D; ++k) acc[k] += double(x[k]);
        }
      const double count = double((r1 - r0) * (c1 - c0));
      float* y = out.row(i * out_grid.cols + j).data();
      for (Index k = 0; k < D; ++k) y[k] = float(acc[k] / count);
    }
  }
}

}  // namespace bfa
