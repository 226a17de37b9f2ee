// Strategies of docs/strategies.md: each one against a naive oracle written here (full stable
// sorts, explicit loops, exact integer arithmetic where the rule allows), hand-worked cases,
// properties shared by all, determinism of `random`, and allocation-free runs.
//
// Allocation counting: tests/alloc_counter.hpp.

#include "bfa/strategies.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "oracle.hpp"

#include "alloc_counter.hpp"

namespace bfa {
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

using testing::allocations_in;

std::vector<float> to_float(const std::vector<double>& x) {
  return std::vector<float>(x.begin(), x.end());
}
// The oracle sees exactly what the strategy sees: the float inputs, widened.
std::vector<double> widen(const std::vector<float>& x) {
  return std::vector<double>(x.begin(), x.end());
}

ViewLayout random_layout(std::mt19937_64& rng, Index max_views = 4, Index max_side = 7) {
  std::vector<Grid> grids;
  const Index V = 1 + Index(rng() % std::uint64_t(max_views));
  for (Index v = 0; v < V; ++v)
    grids.push_back(
        {1 + Index(rng() % std::uint64_t(max_side)), 1 + Index(rng() % std::uint64_t(max_side))});
  return ViewLayout(grids);
}

Index budget_of(const ViewLayout& layout, const SelectionOptions& o) {
  return HierarchicalSelector(layout, o.alpha, o.beta).output_size();
}

std::vector<Index> count_per_view(const ViewLayout& layout, const std::vector<Index>& kept) {
  std::vector<Index> c(std::size_t(layout.num_views()), 0);
  for (Index g : kept) ++c[std::size_t(layout.view_of(g))];
  return c;
}

void expect_well_formed(const ViewLayout& layout, const StrategyResult& r, Index k) {
  ASSERT_EQ(r.kind, OutputKind::indices);
  ASSERT_EQ(Index(r.kept.size()), k);
  EXPECT_EQ(r.size(), k);
  for (std::size_t i = 0; i < r.kept.size(); ++i) {
    EXPECT_GE(r.kept[i], 0);
    EXPECT_LT(r.kept[i], layout.num_tokens());
    if (i > 0) {
      EXPECT_LT(r.kept[i - 1], r.kept[i]);  // ascending, hence unique
    }
  }
  EXPECT_EQ(r.kept_per_view, count_per_view(layout, r.kept));
}

// ------------------------------------------------------------------------------------
// Oracles

/// NaN ranks below every number, as the library's ranking (docs/semantics.md, "Selection") does.
double key_of(double x) {
  return std::isnan(x) ? -kInf : x;
}

/// `idx` stably sorted by value descending: equal values stay in ascending index order.
std::vector<Index> stable_desc(std::vector<Index> idx, const std::vector<double>& value) {
  std::stable_sort(idx.begin(), idx.end(), [&](Index a, Index b) {
    return key_of(value[std::size_t(a)]) > key_of(value[std::size_t(b)]);
  });
  return idx;
}

std::vector<Index> iota_n(Index n, Index first = 0) {
  std::vector<Index> v(static_cast<std::size_t>(n));
  std::iota(v.begin(), v.end(), first);
  return v;
}

/// Non-finite scores replaced (docs/semantics.md, "Non-finite numbers"), then Ŝ. The ranking
/// oracles take Ŝ from the library's SAW kernel (itself checked against Eq. 3's double loop in
/// spatial_weighting_test.cpp): Ŝ values that are equal in exact arithmetic (mirror positions) can
/// differ in the last bit between two summation orders, and these tests are about the ranking
/// rules, not about SAW's rounding. `saw_matches_eq3` below ties the two together within a
/// tolerance.
std::vector<double> refined_oracle(const ViewLayout& layout, std::vector<double> intra,
                                   const SawOptions& saw) {
  for (double& x : intra)
    if (!std::isfinite(x)) x = 0;
  std::vector<double> r(intra.size());
  SpatialWeighting(layout, saw).apply(intra.data(), r.data());
  return r;
}

/// Eq. 3 by the double loop and the normalisation, for tolerance checks.
std::vector<double> refined_eq3(const ViewLayout& layout, const std::vector<double>& intra,
                                const SawOptions& saw) {
  std::vector<double> r = saw.enabled ? oracle::saw(layout, intra, saw.eps) : intra;
  for (Index v = 0; v < layout.num_views(); ++v)
    oracle::normalize_view(r, std::size_t(layout.offset(v)), std::size_t(layout.view_size(v)),
                           to_string(saw.normalization));
  return r;
}

::testing::AssertionResult saw_matches_eq3(const ViewLayout& layout,
                                           const std::vector<double>& intra, const SawOptions& saw,
                                           const std::vector<float>& refined) {
  const std::vector<double> want = refined_eq3(layout, intra, saw);
  if (refined.size() != want.size()) return ::testing::AssertionFailure() << "sizes differ";
  for (std::size_t g = 0; g < want.size(); ++g)
    if (std::abs(double(refined[g]) - want[g]) > 1e-5 * std::max(1.0, std::abs(want[g])))
      return ::testing::AssertionFailure()
             << "refined[" << g << "] = " << refined[g] << " but Eq. 3 gives " << want[g];
  return ::testing::AssertionSuccess();
}

/// The hierarchical selection (docs/semantics.md, "Selection"), full stable sorts on given Ŝ.
std::vector<Index> hierarchical_oracle(const ViewLayout& layout, const std::vector<double>& r,
                                       const std::vector<double>& inter,
                                       const std::vector<double>& alpha, double beta) {
  std::vector<Index> survivors;
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Index n = layout.view_size(v);
    const double a = alpha.size() == 1 ? alpha[0] : alpha[std::size_t(v)];
    const Index keep = n - Index(std::floor(a * double(n) + 1e-9));
    const std::vector<Index> s = stable_desc(iota_n(n, layout.offset(v)), r);
    survivors.insert(survivors.end(), s.begin(), s.begin() + keep);
  }
  std::sort(survivors.begin(), survivors.end());
  const Index m = Index(survivors.size());
  const Index k = m - Index(std::floor(beta * double(m) + 1e-9));
  std::vector<double> f(r.size());
  for (Index g : survivors)
    f[std::size_t(g)] = inter[std::size_t(layout.view_of(g))] * r[std::size_t(g)];
  std::vector<Index> s = stable_desc(survivors, f);
  s.resize(std::size_t(k));
  std::sort(s.begin(), s.end());
  return s;
}

std::vector<Index> flat_oracle(const ViewLayout& layout, const std::vector<double>& intra,
                               const std::vector<double>& inter, const SawOptions& saw, Index k) {
  const std::vector<double> r = refined_oracle(layout, intra, saw);
  std::vector<double> f(r.size());
  for (Index g = 0; g < layout.num_tokens(); ++g)
    f[std::size_t(g)] = inter[std::size_t(layout.view_of(g))] * r[std::size_t(g)];
  std::vector<Index> s = stable_desc(iota_n(layout.num_tokens()), f);
  s.resize(std::size_t(k));
  std::sort(s.begin(), s.end());
  return s;
}

std::vector<Index> adaptive_oracle(const ViewLayout& layout, const std::vector<double>& intra,
                                   const std::vector<double>& inter, const SawOptions& saw,
                                   double theta, double factor) {
  const std::vector<double> r = refined_oracle(layout, intra, saw);
  std::vector<Index> survivors;
  for (Index v = 0; v < layout.num_views(); ++v) {
    const std::vector<Index> idx = iota_n(layout.view_size(v), layout.offset(v));
    Index below = 0;
    for (Index g : idx) below += key_of(r[std::size_t(g)]) < theta;
    const Index drop = Index(std::floor(factor * double(below) + 1e-9));
    const std::vector<Index> s = stable_desc(idx, r);
    survivors.insert(survivors.end(), s.begin(), s.end() - drop);
  }
  std::sort(survivors.begin(), survivors.end());
  std::vector<double> f(r.size());
  Index below = 0;
  for (Index g : survivors) {
    f[std::size_t(g)] = inter[std::size_t(layout.view_of(g))] * r[std::size_t(g)];
    below += key_of(f[std::size_t(g)]) < theta;
  }
  const Index drop = Index(std::floor(factor * double(below) + 1e-9));
  std::vector<Index> s = stable_desc(survivors, f);
  s.resize(s.size() - std::size_t(drop));
  std::sort(s.begin(), s.end());
  return s;
}

/// view_budget's split in exact integer arithmetic, for integer weights w (the quota of
/// view v is R·w_v / W, a rational).
std::vector<Index> split_oracle(const ViewLayout& layout, Index budget,
                                const std::vector<long long>& w) {
  const std::size_t V = std::size_t(layout.num_views());
  std::vector<Index> counts(V, 0);
  std::vector<bool> open(V, true);
  long long rest = budget;
  for (;;) {
    long long total = 0, n_open = 0;
    for (std::size_t v = 0; v < V; ++v)
      if (open[v]) total += w[v], ++n_open;
    if (n_open == 0) break;
    auto weight = [&](std::size_t v) { return total > 0 ? w[v] : 1LL; };
    const long long denom = total > 0 ? total : n_open;
    std::vector<std::size_t> capped;
    for (std::size_t v = 0; v < V; ++v)
      if (open[v] && rest * weight(v) >= layout.view_size(Index(v)) * denom) capped.push_back(v);
    if (!capped.empty()) {
      for (std::size_t v : capped) {
        open[v] = false;
        counts[v] = layout.view_size(Index(v));
        rest -= counts[v];
      }
      continue;
    }
    long long given = 0;
    std::vector<std::size_t> order;
    for (std::size_t v = 0; v < V; ++v)
      if (open[v]) {
        counts[v] = Index(rest * weight(v) / denom);
        given += counts[v];
        order.push_back(v);
      }
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
      return rest * weight(a) % denom > rest * weight(b) % denom;
    });
    for (long long e = 0; e < rest - given; ++e) ++counts[order[std::size_t(e)]];
    break;
  }
  return counts;
}

/// torch.nn.AdaptiveAvgPool2d windows, written with floating floor/ceil.
RowMatrixXf pool_oracle(const RowMatrixXf& tokens, const ViewLayout& layout,
                        const std::vector<Grid>& grids) {
  Index total = 0;
  for (const Grid& g : grids) total += g.size();
  RowMatrixXf out(total, tokens.cols());
  Index row = 0;
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Grid in = layout.grid(v), g = grids[std::size_t(v)];
    for (Index i = 0; i < g.rows; ++i)
      for (Index j = 0; j < g.cols; ++j, ++row) {
        const Index r0 = Index(std::floor(double(i * in.rows) / double(g.rows)));
        const Index r1 = Index(std::ceil(double((i + 1) * in.rows) / double(g.rows)));
        const Index c0 = Index(std::floor(double(j * in.cols) / double(g.cols)));
        const Index c1 = Index(std::ceil(double((j + 1) * in.cols) / double(g.cols)));
        for (Index d = 0; d < tokens.cols(); ++d) {
          double s = 0;
          for (Index r = r0; r < r1; ++r)
            for (Index c = c0; c < c1; ++c) s += tokens(layout.global(v, r, c), d);
          out(row, d) = float(s / double((r1 - r0) * (c1 - c0)));
        }
      }
  }
  return out;
}

/// DART (docs/strategies.md) as written, with full stable sorts.
std::vector<Index> dart_oracle(const RowMatrixXf& t, Index k, Index pivots) {
  const Index N = t.rows(), p = std::min(pivots, k);
  std::vector<double> l1(static_cast<std::size_t>(N)), l2(static_cast<std::size_t>(N));
  for (Index g = 0; g < N; ++g) {
    double a = 0, s = 0;
    for (Index d = 0; d < t.cols(); ++d) {
      a += std::abs(double(t(g, d)));
      s += double(t(g, d)) * double(t(g, d));
    }
    l1[std::size_t(g)] = a;
    l2[std::size_t(g)] = std::sqrt(s);
  }
  const std::vector<Index> by_norm = stable_desc(iota_n(N), l1);
  std::vector<Index> kept(by_norm.begin(), by_norm.begin() + p);
  std::set<Index> taken(kept.begin(), kept.end());
  const Index quota = (k - p) / p + ((k - p) % p != 0);
  for (Index i = 0; i < p; ++i) {
    if (Index(kept.size()) == k) break;
    const Index pivot = kept[std::size_t(i)];
    const Index take = std::min(quota, k - Index(kept.size()));
    std::vector<Index> cand;
    std::vector<double> cosine(static_cast<std::size_t>(N));
    for (Index g = 0; g < N; ++g) {
      if (taken.count(g)) continue;
      cand.push_back(g);
      double dot = 0;
      for (Index d = 0; d < t.cols(); ++d) dot += double(t(pivot, d)) * double(t(g, d));
      const double c = dot / std::max(l2[std::size_t(pivot)] * l2[std::size_t(g)], 1e-8);
      cosine[std::size_t(g)] = std::isnan(c) ? kInf : c;
    }
    std::stable_sort(cand.begin(), cand.end(), [&](Index a, Index b) {
      return cosine[std::size_t(a)] < cosine[std::size_t(b)];
    });
    for (Index j = 0; j < take; ++j) {
      kept.push_back(cand[std::size_t(j)]);
      taken.insert(cand[std::size_t(j)]);
    }
  }
  std::sort(kept.begin(), kept.end());
  return kept;
}

std::vector<Index> topk_oracle(const std::vector<double>& scores, Index k) {
  std::vector<Index> s = stable_desc(iota_n(Index(scores.size())), scores);
  s.resize(std::size_t(k));
  std::sort(s.begin(), s.end());
  return s;
}

/// The documented rule of `random`, written out: call `call` (0-based) of an object seeded
/// with `seed` is the first K steps of a Fisher–Yates shuffle of 0..N-1, each swap partner
/// i + (r mod (N − i)) with r the first engine output ≥ 2^64 mod (N − i).
std::vector<Index> random_oracle(Index n, Index k, std::uint64_t seed, int call) {
  std::mt19937_64 engine(seed);
  std::vector<Index> perm;
  for (int c = 0; c <= call; ++c) {
    perm = iota_n(n);
    for (Index i = 0; i < k; ++i) {
      const std::uint64_t bound = std::uint64_t(n - i);
      std::uint64_t r = engine();
      while (r < (std::uint64_t(0) - bound) % bound) r = engine();
      std::swap(perm[std::size_t(i)], perm[std::size_t(i + Index(r % bound))]);
    }
  }
  perm.resize(std::size_t(k));
  std::sort(perm.begin(), perm.end());
  return perm;
}

RowMatrixXf random_tokens(std::mt19937_64& rng, Index n, Index d, bool duplicates) {
  RowMatrixXf t(n, d);
  for (Index g = 0; g < n; ++g)
    for (Index c = 0; c < d; ++c) t(g, c) = float(oracle::uniform(rng, 1, -1.0, 1.0)[0]);
  if (duplicates && n > 2)
    for (Index g = 1; g < n; g += 3) t.row(g) = t.row(g - 1);  // equal norms and cosines
  return t;
}

StrategyInputs scores_in(const std::vector<float>& intra, const std::vector<float>& inter) {
  StrategyInputs in;
  in.intra = intra;
  in.inter = inter;
  return in;
}

// ------------------------------------------------------------------------------------
// Catalogue, budget, properties shared by all strategies

TEST(StrategyCatalog, NamesFollowTheAblationTableAndUnknownNamesListThem) {
  const std::vector<std::string> want = {"no_inter", "view_budget",  "flat",           "no_saw",
                                         "pool",     "random",       "adaptive_ratio", "bfapp",
                                         "dart",     "topk_external"};
  EXPECT_EQ(strategy_names(), want);
  EXPECT_EQ(paper_label("flat"), "w/o Hierarchical");
  EXPECT_EQ(paper_label("bfapp"), "Our BFA++");
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  for (const std::string& n : want) EXPECT_EQ(make_strategy(n, layout)->name(), n);
  try {
    make_strategy("fastv", layout);
    FAIL() << "no exception";
  } catch (const InvalidArgument& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("'fastv'"), std::string::npos) << m;
    for (const std::string& n : want) EXPECT_NE(m.find(n), std::string::npos) << m;
  }
  EXPECT_THROW(paper_label("nope"), InvalidArgument);
}

TEST(StrategyCatalog, EveryStrategyGetsTheBudgetOfSpec4) {
  StrategyOptions o;
  o.token_dim = 8;
  for (auto [layout, k] : {std::pair{ViewLayout::uniform(3, 16, 16), Index(295)},
                           std::pair{ViewLayout::uniform(3, 27, 27), Index(840)}}) {
    for (const std::string& n : strategy_names()) {
      const auto s = make_strategy(n, layout, o);
      EXPECT_EQ(s->budget(), k) << n;
      if (n == "adaptive_ratio") {
        EXPECT_TRUE(s->adaptive_size());
        EXPECT_EQ(s->output_size(), layout.num_tokens());
      } else if (n == "pool") {
        EXPECT_EQ(s->output_kind(), OutputKind::pooled_rows);
        EXPECT_LE(s->output_size(), k);
      } else {
        EXPECT_FALSE(s->adaptive_size()) << n;
        EXPECT_EQ(s->output_kind(), OutputKind::indices) << n;
        EXPECT_EQ(s->output_size(), k) << n;
      }
    }
  }
}

TEST(Strategies, EveryIndexStrategyKeepsExactlyKUniqueAscendingInRangeIndices) {
  std::mt19937_64 rng(77);
  for (int trial = 0; trial < 60; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, std::size_t(layout.num_views()), 0.0, 0.8);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.8)[0];
    o.seed = rng();
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    const Index N = layout.num_tokens(), V = layout.num_views();
    const auto intra = to_float(oracle::uniform(rng, std::size_t(N)));
    const auto inter = to_float(oracle::uniform(rng, std::size_t(V)));
    const auto external = to_float(oracle::uniform(rng, std::size_t(N), -3, 3));
    const RowMatrixXf tokens = random_tokens(rng, N, 5, trial % 2 == 0);
    StrategyInputs in = scores_in(intra, inter);
    in.external = external;
    in.tokens = token_map(tokens);
    for (const std::string& n : strategy_names()) {
      if (n == "pool" && k < V) {
        EXPECT_THROW(make_strategy(n, layout, o), InvalidArgument);
        continue;
      }
      const auto s = make_strategy(n, layout, o);
      const StrategyResult r = s->run(in);
      if (n == "pool") {
        EXPECT_EQ(r.kind, OutputKind::pooled_rows);
        EXPECT_TRUE(r.kept.empty());
        EXPECT_EQ(r.pooled.rows(), s->output_size());
        EXPECT_LE(r.pooled.rows(), k);
        EXPECT_EQ(std::accumulate(r.kept_per_view.begin(), r.kept_per_view.end(), Index(0)),
                  r.pooled.rows());
      } else if (n == "adaptive_ratio") {
        EXPECT_TRUE(r.adaptive_size);
        ASSERT_GE(r.size(), 1);
        expect_well_formed(layout, r, r.size());
      } else {
        EXPECT_FALSE(r.adaptive_size);
        expect_well_formed(layout, r, k);
      }
    }
  }
}

// ------------------------------------------------------------------------------------
// bfapp, no_saw, no_inter

TEST(HierarchicalStrategies, AgreeWithTheSelectionOracle) {
  std::mt19937_64 rng(2026);
  for (int trial = 0; trial < 150; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, std::size_t(layout.num_views()), 0.0, 0.9);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.9)[0];
    o.selection.saw.normalization = Normalization(trial % 3);
    auto intra_d = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    if (trial % 2)
      for (double& x : intra_d) x = std::floor(x * 4) / 4;  // ties
    const auto intra = to_float(intra_d);
    const auto inter = to_float(oracle::uniform(rng, std::size_t(layout.num_views())));
    try {
      budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    const SawOptions& saw = o.selection.saw;
    const std::vector<double> ones(std::size_t(layout.num_views()), 1.0);
    struct Case {
      const char* name;
      bool saw_on;
      std::vector<double> inter;
    };
    for (const Case& c : {Case{"bfapp", true, widen(inter)}, Case{"no_saw", false, widen(inter)},
                          Case{"no_inter", true, ones}}) {
      SawOptions used = saw;
      used.enabled = c.saw_on;
      const auto want = hierarchical_oracle(layout, refined_oracle(layout, widen(intra), used),
                                            c.inter, o.selection.alpha, o.selection.beta);
      const StrategyResult got = make_strategy(c.name, layout, o)->run(scores_in(intra, inter));
      EXPECT_EQ(got.kept, want) << c.name << " trial " << trial;
      EXPECT_EQ(got.kept_per_view, count_per_view(layout, want)) << c.name << " trial " << trial;
      EXPECT_TRUE(saw_matches_eq3(layout, widen(intra), used, got.refined)) << c.name;
    }
  }
}

TEST(HierarchicalStrategies, NoInterNeedsAndReportsNoViewScores) {
  const ViewLayout layout{{2, 2}, {2, 2}};
  const auto s = make_strategy("no_inter", layout);
  EXPECT_FALSE(s->needs().inter);
  StrategyInputs in;
  const std::vector<float> intra = {0.1f, 0.9f, 0.3f, 0.2f, 0.8f, 0.7f, 0.4f, 0.6f};
  in.intra = intra;
  const StrategyResult r = s->run(in);  // no S_inter given
  EXPECT_EQ(r.inter, (std::vector<float>{1.0f, 1.0f}));
  EXPECT_EQ(r.intra, intra);
  EXPECT_EQ(Index(r.refined.size()), layout.num_tokens());
}

// ------------------------------------------------------------------------------------
// flat

TEST(FlatStrategy, AgreesWithAFullSortOfAllTokens) {
  std::mt19937_64 rng(31);
  for (int trial = 0; trial < 150; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, 1, 0.0, 0.9);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.9)[0];
    o.selection.saw.enabled = trial % 4 != 0;
    o.selection.saw.normalization = Normalization(trial % 3);
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    auto intra_d = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    auto inter_d = oracle::uniform(rng, std::size_t(layout.num_views()));
    if (trial % 2)
      for (double& x : intra_d) x = std::floor(x * 4) / 4;
    if (trial % 3 == 1)
      for (double& x : inter_d) x = 0.5;  // ties across views
    const auto intra = to_float(intra_d), inter = to_float(inter_d);
    const StrategyResult got = make_strategy("flat", layout, o)->run(scores_in(intra, inter));
    expect_well_formed(layout, got, k);
    EXPECT_EQ(got.kept, flat_oracle(layout, widen(intra), widen(inter), o.selection.saw, k))
        << "trial " << trial;
    EXPECT_TRUE(saw_matches_eq3(layout, widen(intra), o.selection.saw, got.refined));
  }
}

TEST(FlatStrategy, DiffersFromBfappWhereTheLocalStageMatters) {
  // View 0's minmax Ŝ is (0, 1/3, 2/3, 1) and view 1's the same, F1 = 0.9·Ŝ.
  // bfapp, α = (0.75, 0): view 0 keeps only token 3, view 1 all; M = 5, β = 0.4 → K = 3:
  // F = 1 (3), .9 (7), .6 (6). flat ranks all 8: 1 (3), .9 (7), .667 (2).
  const ViewLayout layout{{1, 4}, {1, 4}};
  StrategyOptions o;
  o.selection.alpha = {0.75, 0.0};
  o.selection.beta = 0.4;
  o.selection.saw.enabled = false;
  const std::vector<float> intra = {0.1f, 0.2f, 0.3f, 0.4f, 0.1f, 0.2f, 0.3f, 0.4f};
  const std::vector<float> inter = {1.0f, 0.9f};
  EXPECT_EQ(make_strategy("bfapp", layout, o)->run(scores_in(intra, inter)).kept,
            (std::vector<Index>{3, 6, 7}));
  const StrategyResult flat = make_strategy("flat", layout, o)->run(scores_in(intra, inter));
  EXPECT_EQ(flat.kept, (std::vector<Index>{2, 3, 7}));
  EXPECT_EQ(flat.kept_per_view, (std::vector<Index>{2, 1}));
}

TEST(FlatStrategy, ReplacesNonFiniteScoresOrThrowsWhenStrict) {
  const ViewLayout layout{{1, 4}};
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;
  o.selection.saw.enabled = false;
  const std::vector<float> intra = {float(kNan), 0.5f, float(kInf), 0.9f};
  const std::vector<float> inter = {float(kNan)};
  const StrategyResult r = make_strategy("flat", layout, o)->run(scores_in(intra, inter));
  EXPECT_EQ(r.replaced_nonfinite, 3);
  EXPECT_EQ(r.intra, (std::vector<float>{0.0f, 0.5f, 0.0f, 0.9f}));
  // S_inter = 0 makes every F = 0: the two smallest indices win.
  EXPECT_EQ(r.kept, (std::vector<Index>{0, 1}));
  o.selection.strict = true;
  EXPECT_THROW(make_strategy("flat", layout, o)->run(scores_in(intra, inter)), NonFiniteError);
}

// ------------------------------------------------------------------------------------
// random

TEST(RandomStrategy, SameSeedSameIndicesOtherSeedOtherIndices) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  StrategyOptions o;
  o.seed = 42;
  const auto a = make_strategy("random", layout, o), b = make_strategy("random", layout, o);
  const StrategyResult a0 = a->run({}), b0 = b->run({});
  EXPECT_EQ(a0.kept, b0.kept);
  expect_well_formed(layout, a0, 295);
  const StrategyResult a1 = a->run({});  // the engine advances: a fresh draw per call
  EXPECT_NE(a1.kept, a0.kept);
  EXPECT_EQ(b->run({}).kept, a1.kept);
  o.seed = 43;
  EXPECT_NE(make_strategy("random", layout, o)->run({}).kept, a0.kept);
}

TEST(RandomStrategy, FollowsTheWrittenRuleOnEveryPlatform) {
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 30; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = {0.1};
    o.selection.beta = 0.3;
    o.seed = rng();
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    const auto s = make_strategy("random", layout, o);
    for (int call = 0; call < 3; ++call)
      EXPECT_EQ(s->run({}).kept, random_oracle(layout.num_tokens(), k, o.seed, call));
  }
  // Pinned: std::mt19937_64 is specified to the bit and the mapping is integer-only, so
  // this holds with every standard library.
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;
  o.seed = 2602;
  EXPECT_EQ(make_strategy("random", ViewLayout(std::vector<Grid>{{2, 5}}), o)->run({}).kept,
            random_oracle(10, 5, 2602, 0));
  EXPECT_EQ(random_oracle(10, 5, 2602, 0), (std::vector<Index>{0, 1, 3, 4, 7}));
}

TEST(RandomStrategy, IsUniform) {
  // 20 tokens, K = 10: each token is kept with probability 1/2; over 20000 draws a count
  // is 10000 ± 71 (one standard deviation); 6σ bounds it.
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;
  o.seed = 9;
  const auto s = make_strategy("random", ViewLayout{{4, 5}}, o);
  std::vector<long> count(20, 0);
  StrategyResult r = s->make_result();
  for (int t = 0; t < 20000; ++t) {
    s->run({}, r);
    for (Index g : r.kept) ++count[std::size_t(g)];
  }
  for (long c : count) EXPECT_NEAR(double(c), 10000.0, 6 * 71.0);
}

// ------------------------------------------------------------------------------------
// view_budget

TEST(ViewBudget, SplitsByLargestRemainderWithCapsAndTiesToTheSmallerView) {
  const ViewLayout three = ViewLayout::uniform(3, 4, 4);  // N_v = 16
  // 10·(1/3) each: floors 3, 3, 3, one extra, equal remainders → view 0.
  EXPECT_EQ(split_budget(three, 10, {1, 1, 1}), (std::vector<Index>{4, 3, 3}));
  // Exact shares.
  EXPECT_EQ(split_budget(three, 8, {0.5, 0.25, 0.25}), (std::vector<Index>{4, 2, 2}));
  // 24·(0.6, 0.3, 0.1) = 14.4, 7.2, 2.4: remainders .4 and .4 tie (to rounding) → view 0.
  EXPECT_EQ(split_budget(three, 24, {0.6, 0.3, 0.1}), (std::vector<Index>{15, 7, 2}));
  // 24·0.9 = 21.6 ≥ 16: view 0 is capped, the 8 left split evenly.
  EXPECT_EQ(split_budget(three, 24, {0.9, 0.05, 0.05}), (std::vector<Index>{16, 4, 4}));
  // Caps cascade: 32 over (8, 1, 1) caps view 0 at 16; 16 over (1, 1) then caps view 2
  // at 4, and view 1 takes the 12 left.
  EXPECT_EQ(split_budget(ViewLayout{{4, 4}, {3, 4}, {1, 4}}, 32, {8, 1, 1}),
            (std::vector<Index>{16, 12, 4}));
  // All weights 0: equal shares; a zero weight among others gets nothing.
  EXPECT_EQ(split_budget(three, 7, {0, 0, 0}), (std::vector<Index>{3, 2, 2}));
  EXPECT_EQ(split_budget(three, 7, {1, 0, 1}), (std::vector<Index>{4, 0, 3}));
  EXPECT_EQ(split_budget(three, 48, {0.2, 0.3, 0.5}), (std::vector<Index>{16, 16, 16}));
  EXPECT_EQ(split_budget(three, 0, {0.2, 0.3, 0.5}), (std::vector<Index>{0, 0, 0}));
  EXPECT_THROW(split_budget(three, 49, {1, 1, 1}), InvalidArgument);
  EXPECT_THROW(split_budget(three, 4, {1, -1, 1}), InvalidArgument);
  EXPECT_THROW(split_budget(three, 4, {1, 1}), InvalidArgument);
}

TEST(ViewBudget, SplitAgreesWithExactArithmetic) {
  std::mt19937_64 rng(8);
  for (int trial = 0; trial < 400; ++trial) {
    const ViewLayout layout = random_layout(rng, 5, 6);
    const Index budget = Index(rng() % std::uint64_t(layout.num_tokens() + 1));
    std::vector<long long> w;
    std::vector<double> wd;
    for (Index v = 0; v < layout.num_views(); ++v) {
      w.push_back(trial % 5 == 0 ? 0 : (long long)(rng() % 9));  // many equal weights
      wd.push_back(double(w.back()) / 8.0);
    }
    const std::vector<Index> got = split_budget(layout, budget, wd);
    EXPECT_EQ(got, split_oracle(layout, budget, w)) << "trial " << trial;
    EXPECT_EQ(std::accumulate(got.begin(), got.end(), Index(0)), budget);
  }
}

TEST(ViewBudget, TakesACentredUniformStrideInEachView) {
  // 3 views of 4x4, α = 0, β = 0.5: K = 24. S_inter = (0.5, 0.25, 0.25): 12, 6, 6.
  // Sample j of k in a view of 16 sits at ⌊(2j+1)·16/(2k)⌋.
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;
  const auto s = make_strategy("view_budget", layout, o);
  EXPECT_TRUE(s->needs().inter);
  EXPECT_FALSE(s->needs().intra);
  StrategyInputs in;
  const std::vector<float> inter = {0.5f, 0.25f, 0.25f};
  in.inter = inter;
  const StrategyResult r = s->run(in);
  std::vector<Index> want;
  for (Index j = 0; j < 12; ++j) want.push_back((2 * j + 1) * 16 / 24);
  for (Index v = 1; v < 3; ++v)
    for (Index j = 0; j < 6; ++j) want.push_back(16 * v + (2 * j + 1) * 16 / 12);
  EXPECT_EQ(r.kept, want);
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{12, 6, 6}));
  EXPECT_EQ(r.inter, inter);
  EXPECT_TRUE(r.intra.empty());
  // S_inter = (0, NaN → 0, 1): view 2 is capped at 16; the 8 left go to two views of
  // weight 0, which then share equally.
  const std::vector<float> skew = {0.0f, float(kNan), 1.0f};
  in.inter = skew;
  const StrategyResult q = s->run(in);
  EXPECT_EQ(q.replaced_nonfinite, 1);
  EXPECT_EQ(q.kept_per_view, (std::vector<Index>{4, 4, 16}));
  // K = 48 − 39 = 9, equal weights: 3 per view, at local 2, 8, 13.
  o.selection.beta = 0.8125;
  const std::vector<float> equal = {0.7f, 0.7f, 0.7f};
  in.inter = equal;
  EXPECT_EQ(make_strategy("view_budget", layout, o)->run(in).kept,
            (std::vector<Index>{2, 8, 13, 18, 24, 29, 34, 40, 45}));
}

TEST(ViewBudget, AgreesWithTheOracleOnRandomCases) {
  std::mt19937_64 rng(12);
  for (int trial = 0; trial < 150; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, 1, 0.0, 0.7);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.7)[0];
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    std::vector<long long> w;
    std::vector<float> inter;
    for (Index v = 0; v < layout.num_views(); ++v) {
      w.push_back((long long)(rng() % 9));
      inter.push_back(float(w.back()) / 8.0f);
    }
    StrategyInputs in;
    in.inter = inter;
    const StrategyResult r = make_strategy("view_budget", layout, o)->run(in);
    expect_well_formed(layout, r, k);
    const std::vector<Index> counts = split_oracle(layout, k, w);
    std::vector<Index> want;
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Index n = layout.view_size(v), kv = counts[std::size_t(v)];
      for (Index j = 0; j < kv; ++j) want.push_back(layout.offset(v) + (2 * j + 1) * n / (2 * kv));
    }
    EXPECT_EQ(r.kept, want) << "trial " << trial;
  }
}

// ------------------------------------------------------------------------------------
// adaptive_ratio

TEST(AdaptiveRatio, DropsEightyPercentOfTheLowScoresAtEachStep) {
  // SAW off, minmax. View 0: Ŝ = (0, .125, .25, 1, .875, .375): 4 below 0.5 → drop
  // ⌊3.2⌋ = 3 (tokens 0, 1, 2). View 1 is constant → Ŝ = 1, nothing below.
  // Global over 3, 4, 5, 6..10 with S_inter (0.6, 0.3): F = .6, .525, .225, .3 × 5;
  // 6 below 0.5 → drop ⌊4.8⌋ = 4: token 5 (.225), then of the tied .3 the larger indices
  // 10, 9, 8. Kept: 3, 4, 6, 7.
  const ViewLayout layout{{1, 6}, {1, 5}};
  StrategyOptions o;
  o.selection.saw.enabled = false;
  const auto s = make_strategy("adaptive_ratio", layout, o);
  const std::vector<float> intra = {0.1f, 0.2f, 0.3f, 0.9f, 0.8f, 0.4f,
                                    0.5f, 0.5f, 0.5f, 0.5f, 0.5f};
  const std::vector<float> inter = {0.6f, 0.3f};
  const StrategyResult r = s->run(scores_in(intra, inter));
  EXPECT_TRUE(r.adaptive_size);
  EXPECT_EQ(r.kept, (std::vector<Index>{3, 4, 6, 7}));
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{2, 2}));
  // Everything important: nothing is dropped, K = N.
  const std::vector<float> high(11, 0.9f), ones = {1.0f, 1.0f};
  EXPECT_EQ(s->run(scores_in(high, ones)).size(), 11);
}

TEST(AdaptiveRatio, AgreesWithTheOracleOnRandomCases) {
  std::mt19937_64 rng(99);
  for (int trial = 0; trial < 150; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.saw.enabled = trial % 3 != 0;
    o.selection.saw.normalization = trial % 5 == 0 ? Normalization::max : Normalization::minmax;
    o.adaptive_threshold = trial % 4 == 0 ? 0.3 : 0.5;
    o.adaptive_factor = trial % 7 == 0 ? 0.5 : 0.8;
    auto intra_d = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    auto inter_d = oracle::uniform(rng, std::size_t(layout.num_views()));
    if (trial % 2)
      for (double& x : intra_d) x = std::floor(x * 4) / 4;
    if (trial % 3 == 1)
      for (double& x : inter_d) x = 1.0;
    const auto intra = to_float(intra_d), inter = to_float(inter_d);
    const StrategyResult r =
        make_strategy("adaptive_ratio", layout, o)->run(scores_in(intra, inter));
    const auto want = adaptive_oracle(layout, widen(intra), widen(inter), o.selection.saw,
                                      o.adaptive_threshold, o.adaptive_factor);
    expect_well_formed(layout, r, Index(want.size()));
    EXPECT_EQ(r.kept, want) << "trial " << trial;
    EXPECT_TRUE(saw_matches_eq3(layout, widen(intra), o.selection.saw, r.refined));
  }
}

TEST(AdaptiveRatio, RefusesBadKnobs) {
  const ViewLayout layout{{2, 2}};
  StrategyOptions o;
  o.adaptive_factor = 1.0;
  EXPECT_THROW(make_strategy("adaptive_ratio", layout, o), InvalidArgument);
  o.adaptive_factor = -0.1;
  EXPECT_THROW(make_strategy("adaptive_ratio", layout, o), InvalidArgument);
  o.adaptive_factor = 0.8;
  o.adaptive_threshold = kNan;
  EXPECT_THROW(make_strategy("adaptive_ratio", layout, o), InvalidArgument);
}

// ------------------------------------------------------------------------------------
// pool

RowMatrixXf ramp_tokens(Index n) {
  RowMatrixXf t(n, 2);
  for (Index g = 0; g < n; ++g) t(g, 0) = float(g), t(g, 1) = float(2 * g);
  return t;
}

TEST(PoolStrategy, AveragesA4x4GridTo2x2And3x3) {
  const ViewLayout layout{{4, 4}};
  const RowMatrixXf t = ramp_tokens(16);
  StrategyInputs in;
  in.tokens = token_map(t);
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.75;  // K = 16 − 12 = 4 → 2x2
  StrategyResult r = make_strategy("pool", layout, o)->run(in);
  EXPECT_EQ(r.kind, OutputKind::pooled_rows);
  ASSERT_EQ(r.pooled_grids.size(), 1u);
  EXPECT_EQ(r.pooled_grids[0], (Grid{2, 2}));
  RowMatrixXf want(4, 2);
  want << 2.5f, 5.0f, 4.5f, 9.0f, 10.5f, 21.0f, 12.5f, 25.0f;
  EXPECT_EQ(r.pooled, want);
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{4}));
  // K = 9 → 3x3 with overlapping windows [0,2), [1,3), [2,4) per axis.
  o.selection.beta = 0.4375;
  r = make_strategy("pool", layout, o)->run(in);
  EXPECT_EQ(r.pooled_grids[0], (Grid{3, 3}));
  ASSERT_EQ(r.pooled.rows(), 9);
  EXPECT_EQ(r.pooled(0, 0), 2.5f);   // 0, 1, 4, 5
  EXPECT_EQ(r.pooled(1, 0), 3.5f);   // 1, 2, 5, 6
  EXPECT_EQ(r.pooled(4, 0), 7.5f);   // 5, 6, 9, 10
  EXPECT_EQ(r.pooled(8, 0), 12.5f);  // 10, 11, 14, 15
  EXPECT_EQ(r.pooled(8, 1), 25.0f);
}

TEST(PoolStrategy, ChoosesTheLargestAspectPreservingTargetWithinTheBudget) {
  // pi0: K = 295, three 16x16 views. 10x10 each would be 300 > 295; (9, 10) gives 270,
  // found before (10, 9).
  const std::vector<Grid> pi0 = pool_target_grids(ViewLayout::uniform(3, 16, 16), 295);
  EXPECT_EQ(pi0, std::vector<Grid>(3, Grid{9, 10}));
  // RDT: K = 840 over 27x27 views: 16x17 = 272 each, 816 ≤ 840 < 3·17·17.
  EXPECT_EQ(pool_target_grids(ViewLayout::uniform(3, 27, 27), 840),
            std::vector<Grid>(3, Grid{16, 17}));
  EXPECT_EQ(pool_target_grids(ViewLayout{Grid{4, 4}}, 16), (std::vector<Grid>{Grid{4, 4}}));
  EXPECT_EQ(pool_target_grids(ViewLayout::uniform(3, 4, 4), 3), std::vector<Grid>(3, Grid{1, 1}));
  EXPECT_THROW(pool_target_grids(ViewLayout::uniform(3, 4, 4), 2), InvalidArgument);
  // Against the family searched by brute force: (a, b) with |a − b| ≤ 1, first largest.
  std::mt19937_64 rng(4);
  for (int trial = 0; trial < 200; ++trial) {
    const ViewLayout layout = random_layout(rng, 4, 9);
    const Index k = layout.num_views() +
                    Index(rng() % std::uint64_t(layout.num_tokens() - layout.num_views() + 1));
    Index T = 1;
    for (const Grid& g : layout.grids()) T = std::max({T, g.rows, g.cols});
    Index best = -1;
    std::vector<Grid> want;
    for (Index a = 1; a <= T; ++a)
      for (Index b = 1; b <= T; ++b) {
        if (std::abs(a - b) > 1) continue;
        std::vector<Grid> gs;
        Index p = 0;
        for (const Grid& g : layout.grids()) {
          gs.push_back({Index(std::ceil(double(a * g.rows) / double(T))),
                        Index(std::ceil(double(b * g.cols) / double(T)))});
          p += gs.back().size();
        }
        if (p <= k && p > best) best = p, want = gs;
      }
    EXPECT_EQ(pool_target_grids(layout, k), want) << "trial " << trial;
  }
}

TEST(PoolStrategy, AgreesWithTheAdaptiveAvgPoolOracle) {
  std::mt19937_64 rng(17);
  for (int trial = 0; trial < 60; ++trial) {
    const ViewLayout layout = random_layout(rng, 3, 9);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, 1, 0.0, 0.6);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.8)[0];
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    if (k < layout.num_views()) continue;
    // A strided buffer: the pool reads rows through the stride, no copy.
    const Index D = 3, stride = 5;
    std::vector<float> buffer(std::size_t(layout.num_tokens() * stride), -100.0f);
    RowMatrixXf dense(layout.num_tokens(), D);
    for (Index g = 0; g < layout.num_tokens(); ++g)
      for (Index d = 0; d < D; ++d)
        buffer[std::size_t(g * stride + d)] = dense(g, d) =
            float(oracle::uniform(rng, 1, -2.0, 2.0)[0]);
    StrategyInputs in;
    in.tokens = TokenMap<float>(buffer.data(), layout.num_tokens(), D, stride);
    const StrategyResult r = make_strategy("pool", layout, o)->run(in);
    const RowMatrixXf want = pool_oracle(dense, layout, pool_target_grids(layout, k));
    ASSERT_EQ(r.pooled.rows(), want.rows());
    ASSERT_EQ(r.pooled.cols(), D);
    EXPECT_LE((r.pooled - want).cwiseAbs().maxCoeff(), 1e-6f) << "trial " << trial;
  }
}

// ------------------------------------------------------------------------------------
// dart

RowMatrixXf six_tokens() {
  RowMatrixXf t(6, 2);
  t << 1, 0,  // L1 1
      0, 2,   // L1 2
      3, 0,   // L1 3
      1, 1,   // L1 2
      -1, 0,  // L1 1
      0, -1;  // L1 1
  return t;
}

TEST(DartStrategy, HandWorkedSixTokens) {
  const ViewLayout layout{{2, 3}};
  const RowMatrixXf t = six_tokens();
  StrategyInputs in;
  in.tokens = token_map(t);
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.dart_pivots = 2;
  // K = 4. Pivots: token 2 (L1 3), then 1 (L1 2, ties with 3 → smaller index). Quota
  // ⌈2/2⌉ = 1. Pivot 2 = (3,0): cosines 0:1, 3:.707, 4:-1, 5:0 → takes 4. Pivot 1 = (0,2):
  // cosines 0:0, 3:.707, 5:-1 → takes 5.
  o.selection.beta = 1.0 / 3.0;
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{1, 2, 4, 5}));
  // K = 5: quota ⌈3/2⌉ = 2: pivot 2 takes 4 (-1) and 5 (0); pivot 1 takes the one left
  // of its quota of 2 that fits: 0 (cos 0) before 3 (.707).
  o.selection.beta = 1.0 / 6.0;
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{0, 1, 2, 4, 5}));
  // One pivot, K = 3: pivot 2 takes 4 (-1), then 1 and 5 tie at cosine 0 → 1.
  o.dart_pivots = 1;
  o.selection.beta = 0.5;
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{1, 2, 4}));
  // More pivots than K: the K largest norms only.
  o.dart_pivots = 10;
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{1, 2, 3}));
  o.dart_pivots = 0;
  EXPECT_THROW(make_strategy("dart", layout, o), InvalidArgument);
}

TEST(DartStrategy, ZeroRowsUseTheGuardedDenominator) {
  // A zero row has cosine 0 with everything (0 / max(0, 1e-8)), not NaN.
  const ViewLayout layout{{1, 4}};
  RowMatrixXf t(4, 2);
  t << 0, 0, 2, 0, 1, 0, -1, 0.5;
  StrategyInputs in;
  in.tokens = token_map(t);
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;  // K = 2
  o.dart_pivots = 1;
  // Pivot 1 (L1 2); cosines 0:0, 2:1, 3:-.894 → 3.
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{1, 3}));
  o.selection.beta = 0.25;  // K = 3: then 0 (cosine 0)
  EXPECT_EQ(make_strategy("dart", layout, o)->run(in).kept, (std::vector<Index>{0, 1, 3}));
}

TEST(DartStrategy, AgreesWithTheOracleOnRandomCases) {
  std::mt19937_64 rng(23);
  for (int trial = 0; trial < 100; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, 1, 0.0, 0.6);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.8)[0];
    o.dart_pivots = 1 + Index(rng() % 6);
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    const RowMatrixXf t = random_tokens(rng, layout.num_tokens(), 1 + Index(rng() % 6), true);
    StrategyInputs in;
    in.tokens = token_map(t);
    const StrategyResult r = make_strategy("dart", layout, o)->run(in);
    expect_well_formed(layout, r, k);
    EXPECT_EQ(r.kept, dart_oracle(t, k, o.dart_pivots)) << "trial " << trial;
  }
}

// ------------------------------------------------------------------------------------
// topk_external

TEST(TopkExternal, KeepsTheLargestTiesToTheSmallerIndexNanLast) {
  const ViewLayout layout{{1, 6}};
  StrategyOptions o;
  o.selection.alpha = {0.0};
  o.selection.beta = 0.5;  // K = 3
  const auto s = make_strategy("topk_external", layout, o);
  const std::vector<float> scores = {0.5f, float(kNan), 0.5f, 0.9f, 0.5f, float(-kInf)};
  StrategyInputs in;
  in.external = scores;
  const StrategyResult r = s->run(in);
  EXPECT_EQ(r.kept, (std::vector<Index>{0, 2, 3}));
  EXPECT_EQ(r.replaced_nonfinite, 1);
  o.selection.beta = 0.0;  // K = 6: the NaN comes last but is kept
  EXPECT_EQ(make_strategy("topk_external", layout, o)->run(in).size(), 6);
  o.selection.strict = true;
  EXPECT_THROW(make_strategy("topk_external", layout, o)->run(in), NonFiniteError);
}

TEST(TopkExternal, AgreesWithAFullSort) {
  std::mt19937_64 rng(61);
  for (int trial = 0; trial < 100; ++trial) {
    const ViewLayout layout = random_layout(rng);
    StrategyOptions o;
    o.selection.alpha = oracle::uniform(rng, 1, 0.0, 0.9);
    o.selection.beta = oracle::uniform(rng, 1, 0.0, 0.9)[0];
    Index k = 0;
    try {
      k = budget_of(layout, o.selection);
    } catch (const InvalidArgument&) {
      continue;
    }
    auto x = oracle::uniform(rng, std::size_t(layout.num_tokens()), -5, 5);
    for (double& v : x) v = std::floor(v);  // ties
    const auto scores = to_float(x);
    StrategyInputs in;
    in.external = scores;
    const StrategyResult r = make_strategy("topk_external", layout, o)->run(in);
    expect_well_formed(layout, r, k);
    EXPECT_EQ(r.kept, topk_oracle(widen(scores), k)) << "trial " << trial;
  }
}

// ------------------------------------------------------------------------------------
// Input validation and allocation

TEST(Strategies, RefuseMissingOrMisSizedInputsNamingBothSizes) {
  const ViewLayout layout = ViewLayout::uniform(2, 2, 3);  // N = 12, V = 2
  auto message = [](auto&& f) {
    try {
      f();
    } catch (const InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  const std::vector<float> eleven(11, 0.5f), two(2, 0.5f), twelve(12, 0.5f), three(3, 0.5f);
  EXPECT_NE(message([&] {
              make_strategy("flat", layout)->run(scores_in(eleven, two));
            }).find("S_intra has 11 scores but the layout has N=12"),
            std::string::npos);
  EXPECT_NE(message([&] {
              make_strategy("bfapp", layout)->run(scores_in(twelve, three));
            }).find("S_inter has 3 scores but the layout has V=2"),
            std::string::npos);
  StrategyInputs in;
  in.external = eleven;
  EXPECT_NE(message([&] {
              make_strategy("topk_external", layout)->run(in);
            }).find("11 entries but the layout has N=12"),
            std::string::npos);
  EXPECT_NE(message([&] { make_strategy("dart", layout)->run({}); }).find("needs the token rows"),
            std::string::npos);
  const RowMatrixXf t = RowMatrixXf::Zero(12, 4), short_t = RowMatrixXf::Zero(10, 4);
  in.tokens = token_map(short_t);
  EXPECT_NE(message([&] {
              make_strategy("pool", layout)->run(in);
            }).find("tokens have 10 rows but the layout has N=12"),
            std::string::npos);
  StrategyOptions o;
  o.token_dim = 8;
  in.tokens = token_map(t);
  EXPECT_NE(message([&] {
              make_strategy("dart", layout, o)->run(in);
            }).find("tokens have D=4 but token_dim=8"),
            std::string::npos);
  o.token_dim = -1;
  EXPECT_THROW(make_strategy("flat", layout, o), InvalidArgument);
  o = {};
  o.selection.beta = 1.0;
  EXPECT_THROW(make_strategy("random", layout, o), InvalidArgument);
  o.selection.beta = 0.5;
  o.selection.saw.eps = 0.0;
  EXPECT_THROW(make_strategy("flat", layout, o), InvalidArgument);
}

TEST(Strategies, RunDoesNotAllocateAfterMakeResult) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);  // pi0
  const Index N = layout.num_tokens(), D = 64;
  std::mt19937_64 rng(3);
  const auto intra = to_float(oracle::uniform(rng, std::size_t(N)));
  const auto inter = to_float(oracle::uniform(rng, 3));
  const auto external = to_float(oracle::uniform(rng, std::size_t(N)));
  const RowMatrixXf tokens = random_tokens(rng, N, D, false);
  StrategyInputs in = scores_in(intra, inter);
  in.external = external;
  in.tokens = token_map(tokens);
  StrategyOptions o;
  o.token_dim = D;
  for (const std::string& n : strategy_names()) {
    const auto s = make_strategy(n, layout, o);
    StrategyResult r = s->make_result();
    EXPECT_EQ(allocations_in([&] { s->run(in, r); }), 0) << n;
    EXPECT_EQ(allocations_in([&] { s->run(in, r); }), 0) << n;
    EXPECT_GE(r.size(), 1) << n;
  }
  // Without token_dim, pool sizes its scratch and output on its first run only; dart
  // needs nothing of size D.
  o.token_dim = 0;
  const auto pool = make_strategy("pool", layout, o);
  StrategyResult pooled = pool->make_result();
  EXPECT_EQ(pooled.pooled.rows(), 0);
  pool->run(in, pooled);
  EXPECT_EQ(pooled.pooled.rows(), 270);
  EXPECT_EQ(allocations_in([&] { pool->run(in, pooled); }), 0);
  const auto dart = make_strategy("dart", layout, o);
  StrategyResult kept = dart->make_result();
  EXPECT_EQ(allocations_in([&] { dart->run(in, kept); }), 0);
}

}  // namespace
}  // namespace bfa
