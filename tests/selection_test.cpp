#include "bfa/selection.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <numeric>
#include <random>
#include <set>

#include "oracle.hpp"

namespace bfa {
namespace {

Selection run(const ViewLayout& layout, const std::vector<double>& intra,
              const std::vector<double>& inter, SelectionOptions o) {
  std::vector<float> fi(intra.begin(), intra.end()), fe(inter.begin(), inter.end());
  Selector<float> s(layout, o);
  return s.select(fi.data(), fe.data());
}

void expect_well_formed(const ViewLayout& layout, const Selection& s, Index k) {
  ASSERT_EQ(Index(s.kept.size()), k);
  for (std::size_t i = 0; i < s.kept.size(); ++i) {
    EXPECT_GE(s.kept[i], 0);
    EXPECT_LT(s.kept[i], layout.num_tokens());
    if (i > 0) {
      EXPECT_LT(s.kept[i - 1], s.kept[i]);  // ascending, hence unique
    }
  }
  Index total = 0;
  for (Index v = 0; v < layout.num_views(); ++v) total += s.kept_per_view[std::size_t(v)];
  EXPECT_EQ(total, k);
}

TEST(Selector, AgreesWithFullStableSortOnRandomCases) {
  std::mt19937_64 rng(2026);
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<Grid> grids;
    const Index V = 1 + Index(rng() % 4);
    for (Index v = 0; v < V; ++v) grids.push_back({1 + Index(rng() % 7), 1 + Index(rng() % 7)});
    const ViewLayout layout(grids);
    SelectionOptions o;
    o.alpha = oracle::uniform(rng, std::size_t(V), 0.0, 0.9);
    o.beta = oracle::uniform(rng, 1, 0.0, 0.9)[0];
    o.saw.enabled = trial % 3 != 0;
    o.saw.normalization = Normalization(trial % 3);
    // Quantised scores make ties frequent, at both stages.
    auto intra = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    auto inter = oracle::uniform(rng, std::size_t(V));
    if (trial % 2)
      for (double& x : intra) x = std::floor(x * 4) / 4;
    if (trial % 4 == 1)
      for (double& x : inter) x = 0.5;
    Index k = 0;
    try {
      k = Selector<float>(layout, o).output_size();
    } catch (const InvalidArgument&) {
      continue;  // K = 0 for this draw
    }
    const auto want = oracle::select(layout, intra, inter, o.alpha, o.beta, o.saw.enabled,
                                     o.saw.eps, to_string(o.saw.normalization));
    const Selection got = run(layout, intra, inter, o);
    expect_well_formed(layout, got, k);
    EXPECT_EQ(got.kept, want.kept) << "trial " << trial;
    EXPECT_EQ(got.kept_per_view, want.kept_per_view) << "trial " << trial;
  }
}

TEST(Selector, FloatSelectorReturnsTheDoubleSelectionBitForBit) {
  // Selector<float> sums SAW in float and recomputes in double only where the float error
  // bound leaves a decision open (docs/semantics.md); on the same (float) scores it must
  // return exactly what Selector<double> returns, on scores built to stress that: exact
  // ties at mirror positions, constant and one-hot views, values a few ulps apart,
  // signed, huge and tiny scores, every normalisation.
  std::mt19937_64 rng(77);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  Index fast_calls = 0, trials_run = 0;
  for (int trial = 0; trial < 400; ++trial) {
    std::vector<Grid> grids;
    const Index V = 1 + Index(rng() % 6);
    const Grid shared{1 + Index(rng() % 28), 1 + Index(rng() % 28)};
    for (Index v = 0; v < V; ++v)
      grids.push_back(rng() % 3 ? shared : Grid{1 + Index(rng() % 20), 1 + Index(rng() % 20)});
    const ViewLayout layout(grids);
    SelectionOptions o;
    o.alpha = oracle::uniform(rng, std::size_t(V), 0.0, 0.9);
    o.beta = trial % 7 == 0 ? 0.0 : unit(rng) * 0.9;
    o.saw.normalization = Normalization(trial % 3);
    o.saw.eps = trial % 5 == 0 ? 0.5 : 0.01;
    const int kind = trial % 10;
    std::vector<float> intra(static_cast<std::size_t>(layout.num_tokens()));
    for (Index v = 0; v < V; ++v) {
      const Grid g = layout.grid(v);
      const double base = unit(rng);
      for (Index n = 0; n < g.size(); ++n) {
        const Index r = n / g.cols, c = n % g.cols;
        // Mirror-symmetric patterns: the exact R of (r, c) and (H-1-r, W-1-c) are equal.
        const Index rr = std::min(r, g.rows - 1 - r), cc = std::min(c, g.cols - 1 - c);
        double x = unit(rng);
        switch (kind) {
          case 1:
            x = double(rng() % 4) / 4.0;
            break;  // heavy ties
          case 2:
            x = 0.25 + 0.125 * double((rr * 7 + cc * 3) % 4);
            break;  // symmetric
          case 3:
            x = base;
            break;  // constant view
          case 4:
            x = n == g.size() / 2 ? 1.0 : 0.0;
            break;  // one hot
          case 5:
            x = 0.5 + 1e-7 * unit(rng);
            break;  // near-constant
          case 6:
            x = 2.0 * x - 1.0;
            break;  // signed
          case 7:
            x *= 1e25;
            break;  // huge
          case 8:
            x *= 1e-30;
            break;  // tiny
          default:
            break;
        }
        intra[std::size_t(layout.offset(v) + n)] = float(x);
      }
    }
    std::vector<float> inter(static_cast<std::size_t>(V));
    for (float& x : inter) x = kind == 9 ? 0.5f : float(unit(rng));
    std::unique_ptr<Selector<float>> fs;
    try {
      fs = std::make_unique<Selector<float>>(layout, o);
    } catch (const InvalidArgument&) {
      continue;  // K = 0 for this draw
    }
    ++trials_run;
    Selector<double> ds(layout, o);
    const std::vector<double> intra_d(intra.begin(), intra.end()),
        inter_d(inter.begin(), inter.end());
    const BasicSelection<double> want = ds.select(intra_d.data(), inter_d.data());
    const Selection got = fs->select(intra.data(), inter.data());
    ASSERT_EQ(got.kept, want.kept) << "trial " << trial << " kind " << kind;
    ASSERT_EQ(got.kept_per_view, want.kept_per_view) << "trial " << trial;
    if (fs->recomputed() < layout.num_tokens()) ++fast_calls;
    // Ŝ of the float pass: within the bound of the exact one (loosely: 1e-3 of the range).
    for (std::size_t g = 0; g < intra.size(); ++g) {
      const double scale = o.saw.normalization == Normalization::none
                               ? std::max(1.0, std::abs(want.refined[g]))
                               : 1.0;
      ASSERT_NEAR(double(got.refined[g]), want.refined[g], 1e-3 * scale)
          << "trial " << trial << " g " << g;
    }
  }
  EXPECT_GT(trials_run, 300);
  // The float pass must really run (not fall back to double) on most draws.
  EXPECT_GT(fast_calls, trials_run / 2);
}

TEST(Selector, FloatPassRecomputesFewTokensAtVlaShapes) {
  // At pi0 and RDT shapes with scores spread over (0, 1), the float bound leaves only a
  // handful of decisions open (often none: then not even the extremes are summed).
  std::mt19937_64 rng(81);
  for (const auto& [views, side] : {std::pair<Index, Index>{3, 16}, {3, 27}, {6, 27}}) {
    const ViewLayout layout = ViewLayout::uniform(views, side, side);
    Selector<float> s(layout, SelectionOptions{});
    const auto d = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    const std::vector<float> intra(d.begin(), d.end());
    const std::vector<float> inter{0.9f, 0.4f, 0.6f, 0.7f, 0.3f, 0.5f};
    const Selection r = s.select(intra.data(), inter.data());
    EXPECT_LT(s.recomputed(), layout.num_tokens() / 20) << views << " x " << side;
    Selector<double> ds(layout, SelectionOptions{});
    const std::vector<double> inter_d(inter.begin(), inter.begin() + views);
    EXPECT_EQ(r.kept, ds.select(d.data(), inter_d.data()).kept);
  }
}

TEST(KthLargest, MatchesASortOnTiesInfinitiesAndSignedZeros) {
  // detail::kth_largest (vector quickselect, std::nth_element below 65 keys or without
  // AVX-512) against a full sort, for every k of small sizes and sampled k of large ones.
  std::mt19937_64 rng(91);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const double inf = std::numeric_limits<double>::infinity();
  for (int trial = 0; trial < 300; ++trial) {
    const Index n = trial < 100 ? 1 + trial : 1 + Index(rng() % 3000);
    std::vector<double> keys(static_cast<std::size_t>(n));
    const int kind = trial % 6;
    for (double& x : keys) {
      x = unit(rng);
      if (kind == 1) x = double(rng() % 5);                              // heavy ties
      if (kind == 2) x = 0.5;                                            // all equal
      if (kind == 3) x = rng() % 4 == 0 ? (rng() % 2 ? inf : -inf) : x;  // infinities
      if (kind == 4) x = rng() % 2 ? 0.0 : -0.0;                         // signed zeros
      if (kind == 5) x = 1.0 + double(rng() % 3) * 1e-16;                // ulps apart
    }
    std::vector<double> sorted = keys;
    std::sort(sorted.begin(), sorted.end(), std::greater<double>());
    std::vector<double> a(keys.size() + 8), b(a.size()), c(a.size());
    std::vector<double> kept(keys.size() + 8);  // kth_largest_of reads it and leaves it
    std::copy(keys.begin(), keys.end(), kept.begin());
    for (Index k = 1; k <= n; k += (n < 200 ? 1 : 1 + Index(rng() % 97))) {
      std::copy(keys.begin(), keys.end(), a.begin());
      const double got = detail::kth_largest(a.data(), n, k, b.data(), c.data());
      ASSERT_EQ(got, sorted[std::size_t(k - 1)]) << "trial " << trial << " n " << n << " k " << k;
      const double of = detail::kth_largest_of(detail::kernels(), kept.data(), n, k, a.data(),
                                               b.data(), c.data());
      ASSERT_EQ(of, sorted[std::size_t(k - 1)]) << "trial " << trial << " n " << n << " k " << k;
      ASSERT_TRUE(std::equal(keys.begin(), keys.end(), kept.begin())) << "trial " << trial;
    }
  }
}

TEST(Selector, CountsFollowTheFormulaAndNotTheScores) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);  // pi0
  SelectionOptions o;                                        // paper defaults
  Selector<float> s(layout, o);
  // keep = 256 - floor(0.3*256) = 180, 256 - floor(0.2*256) = 205 twice; M = 590; K = 295.
  EXPECT_EQ(s.hierarchy().local_keep(0), 180);
  EXPECT_EQ(s.hierarchy().local_keep(1), 205);
  EXPECT_EQ(s.hierarchy().survivors(), 590);
  EXPECT_EQ(s.output_size(), 295);
  std::mt19937_64 rng(5);
  for (int t = 0; t < 5; ++t) {
    const auto r = run(layout, oracle::uniform(rng, 768), oracle::uniform(rng, 3), o);
    expect_well_formed(layout, r, 295);
  }
  // RDT: 729 per view: 729 - 218 = 511, 729 - 145 = 584 twice; M = 1679, K = 1679 - 839 = 840.
  EXPECT_EQ(Selector<float>(ViewLayout::uniform(3, 27, 27), o).output_size(), 840);
  // 1e-9 guards exact products: 0.3 * 10 = 3 drops 3, not 2.
  EXPECT_EQ(HierarchicalSelector(ViewLayout{{2, 5}}, {0.3}, 0.0).local_keep(0), 7);
}

TEST(Selector, TiesGoToTheSmallerIndexAtBothStages) {
  // Local stage: all scores equal in a 2x3 view, alpha = 0.5 keeps the first 3.
  const ViewLayout one{{2, 3}};
  SelectionOptions o;
  o.alpha = {0.5};
  o.beta = 0.0;
  o.saw.enabled = false;
  auto r = run(one, std::vector<double>(6, 0.7), {1.0}, o);
  EXPECT_EQ(r.kept, (std::vector<Index>{0, 1, 2}));
  // Global stage: two identical views with the same S_inter: the earlier view wins.
  const ViewLayout two{{1, 2}, {1, 2}};
  o.alpha = {0.0};
  o.beta = 0.5;
  r = run(two, {0.2, 0.9, 0.2, 0.9}, {0.6, 0.6}, o);
  // minmax per view: (0, 1, 0, 1); F = (0, .6, 0, .6); K = 2 -> 1 and 3.
  EXPECT_EQ(r.kept, (std::vector<Index>{1, 3}));
  o.beta = 0.75;  // K = 1: tie between 1 and 3 -> 1
  r = run(two, {0.2, 0.9, 0.2, 0.9}, {0.6, 0.6}, o);
  EXPECT_EQ(r.kept, (std::vector<Index>{1}));
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{1, 0}));
  // SAW ties: the 2x2 hand case has R1 == R2 exactly; keeping 3 of 4 keeps 0, 3 and 1.
  o.alpha = {0.25};
  o.beta = 0.0;
  o.saw.enabled = true;
  r = run(ViewLayout{{2, 2}}, {1, 0, 0, 0.5}, {1.0}, o);
  EXPECT_EQ(r.kept, (std::vector<Index>{0, 1, 3}));
}

TEST(Selector, AlphaZeroOneAndBetaZero) {
  const ViewLayout layout{{2, 2}, {3, 3}};
  std::mt19937_64 rng(9);
  const auto intra = oracle::uniform(rng, 13);
  SelectionOptions o;
  o.alpha = {0.0};
  o.beta = 0.0;
  auto r = run(layout, intra, {0.3, 0.8}, o);  // keep everything
  EXPECT_EQ(r.size(), 13);
  for (Index g = 0; g < 13; ++g) EXPECT_EQ(r.kept[std::size_t(g)], g);
  o.alpha = {1.0, 0.0};  // view 0 vanishes at the local stage
  r = run(layout, intra, {0.3, 0.8}, o);
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{0, 9}));
  o.alpha = {1.0};
  EXPECT_THROW(Selector<float>(layout, o), InvalidArgument);  // K = 0
}

TEST(Selector, AWholeViewMayVanishAtTheGlobalStage) {
  const ViewLayout layout{{2, 2}, {2, 2}};
  SelectionOptions o;
  o.alpha = {0.0, 0.25};
  o.beta = 0.58;  // M = 4 + 3 = 7, drop floor(4.06) = 4, K = 3
  o.saw.enabled = false;
  // Ŝ of view 1 = (0, .5, 1, .25); its survivors have F = .45, .9, .225 > 0.1 >= view 0's F.
  const auto r = run(layout, {0.1, 0.5, 0.9, 0.3, 0.1, 0.5, 0.9, 0.3}, {0.1, 0.9}, o);
  EXPECT_EQ(r.kept, (std::vector<Index>{5, 6, 7}));
  EXPECT_EQ(r.kept_per_view, (std::vector<Index>{0, 3}));
}

TEST(Selector, SingleViewAndDifferentGrids) {
  std::mt19937_64 rng(3);
  for (const ViewLayout& layout : {ViewLayout{{16, 16}}, ViewLayout{{16, 16}, {8, 12}, {27, 27}},
                                   ViewLayout{{1, 1}, {5, 1}}}) {
    const auto intra = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    const auto inter = oracle::uniform(rng, std::size_t(layout.num_views()));
    SelectionOptions o;
    o.alpha = {0.2};
    const auto want = oracle::select(layout, intra, inter, {0.2}, 0.5);
    const auto got = run(layout, intra, inter, o);
    EXPECT_EQ(got.kept, want.kept);
  }
}

TEST(Selector, ReplacesNonFiniteScoresOrThrowsWhenStrict) {
  const ViewLayout layout{{2, 2}, {2, 2}};
  const double nan = std::nan(""), inf = INFINITY;
  const std::vector<double> intra{0.5, nan, 0.25, inf, 0.9, -inf, 0.1, 0.3};
  const std::vector<double> inter{nan, 0.7};
  SelectionOptions o;
  o.alpha = {0.0};
  o.beta = 0.25;
  const auto r = run(layout, intra, inter, o);
  EXPECT_EQ(r.replaced_nonfinite, 4);
  EXPECT_EQ(r.intra[1], 0.0f);
  EXPECT_EQ(r.inter[0], 0.0f);
  const auto want = oracle::select(layout, intra, inter, {0.0}, 0.25);
  EXPECT_EQ(r.kept, want.kept);
  expect_well_formed(layout, r, 6);
  o.strict = true;
  try {
    run(layout, intra, inter, o);
    FAIL();
  } catch (const NonFiniteError& e) {
    EXPECT_NE(std::string(e.what()).find("S_intra[1] (view 0, row 0, col 1) is nan"),
              std::string::npos)
        << e.what();
  }
}

TEST(Selector, RejectsBadConfigurationNamingTheValues) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  auto expect = [&](SelectionOptions o, const char* text) {
    try {
      Selector<float>(layout, o);
      ADD_FAILURE() << "no exception for " << text;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  };
  SelectionOptions o;
  o.alpha = {0.1, 0.2};
  expect(o, "alpha has 2 values but the layout has V=3 views");
  o.alpha = {0.1, 1.5, 0.2};
  expect(o, "alpha[1]=1.5 is outside [0, 1]");
  o.alpha = {};
  o.beta = 1.0;
  expect(o, "beta=1 is outside [0, 1)");
  o.beta = -0.1;
  expect(o, "beta=-0.1 is outside [0, 1)");
  o.beta = 0.5;
  o.saw.eps = 0.0;
  expect(o, "SAW eps=0 but must be finite and > 0");
  o.saw.eps = 0.01;
  o.alpha = {1.0};
  expect(o, "keeps K=0 tokens");
}

// ---- HierarchicalSelector::select against a naive oracle ---------------------------------

struct Picked {
  std::vector<Index> kept, per_view;
};

// The selection (docs/semantics.md) by full stable sorts on the raw scores, with the
// ranking of detail::rank_key: NaN ranks as −inf, −0.0 equals +0.0 (double comparison),
// ties go to the smaller index.
Picked naive_select(const ViewLayout& layout, const std::vector<double>& refined,
                    const std::vector<double>& inter, const HierarchicalSelector& h) {
  const auto key = [](double x) { return std::isnan(x) ? -INFINITY : x; };
  std::vector<Index> survivors;
  for (Index v = 0; v < layout.num_views(); ++v) {
    std::vector<Index> idx(std::size_t(layout.view_size(v)));
    std::iota(idx.begin(), idx.end(), layout.offset(v));
    std::stable_sort(idx.begin(), idx.end(), [&](Index a, Index b) {
      return key(refined[std::size_t(a)]) > key(refined[std::size_t(b)]);
    });
    survivors.insert(survivors.end(), idx.begin(), idx.begin() + h.local_keep(v));
  }
  std::sort(survivors.begin(), survivors.end());
  const auto f = [&](Index g) {
    return key(inter[std::size_t(layout.view_of(g))] * refined[std::size_t(g)]);
  };
  std::stable_sort(survivors.begin(), survivors.end(),
                   [&](Index a, Index b) { return f(a) > f(b); });
  Picked p;
  p.kept.assign(survivors.begin(), survivors.begin() + h.output_size());
  std::sort(p.kept.begin(), p.kept.end());
  p.per_view.assign(std::size_t(layout.num_views()), 0);
  for (Index g : p.kept) ++p.per_view[std::size_t(layout.view_of(g))];
  return p;
}

Picked fast_select(HierarchicalSelector& h, const std::vector<double>& refined,
                   const std::vector<double>& inter) {
  Picked p;
  p.kept.assign(std::size_t(h.output_size()), -1);
  p.per_view.assign(std::size_t(h.layout().num_views()), -1);
  h.select(refined.data(), inter.data(), p.kept.data(), p.per_view.data());
  return p;
}

// Scores of one of several kinds, each aimed at a path of the radix selection.
std::vector<double> draw_scores(std::mt19937_64& rng, std::size_t n, int kind) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double nan = std::nan(""), inf = INFINITY;
  const std::vector<double> specials{nan,
                                     -nan,
                                     inf,
                                     -inf,
                                     0.0,
                                     -0.0,
                                     1.0,
                                     -1.0,
                                     0.5,
                                     std::numeric_limits<double>::denorm_min(),
                                     -std::numeric_limits<double>::denorm_min(),
                                     std::numeric_limits<double>::max(),
                                     -std::numeric_limits<double>::max()};
  std::vector<double> x(n);
  const double few[] = {0.25, 0.5, 0.75, 1.0};
  const double base = u(rng);
  for (double& y : x) {
    switch (kind) {
      case 0:
        y = u(rng);
        break;  // spread: linear buckets
      case 1:
        y = few[rng() % 4];
        break;  // heavy ties
      case 2:
        y = base;
        break;  // all equal
      case 3:
        y = specials[rng() % specials.size()];
        break;  // NaN, ±0, ±inf, ...
      case 4:
        y = u(rng) < 0.9 ? specials[rng() % specials.size()] : u(rng) - 0.5;
        break;
      case 5:
        y = std::nextafter(base, 2.0) * (1 + 1e-16 * double(rng() % 5));
        break;  // ulps
      case 6:
        y = (u(rng) - 0.5) * 1e308 * 3.0;
        break;  // range overflows
      case 7:
        y = rng() % 2 ? 0.0 : -0.0;
        break;  // signed zeros only
      case 8:
        y = u(rng) < 0.5 ? 0.0 : (u(rng) < 0.5 ? 1.0 : u(rng) * 1e-3);
        break;  // clumps
      default:
        y = std::ldexp(u(rng), int(rng() % 200) - 100) * (rng() % 2 ? 1 : -1);  // wide
    }
  }
  return x;
}

TEST(HierarchicalSelector, AgreesWithANaiveStableSortOnRandomAndSpecialScores) {
  std::mt19937_64 rng(77);
  int compared = 0;
  for (int trial = 0; trial < 1500; ++trial) {
    std::vector<Grid> grids;
    const Index V = 1 + Index(rng() % 6);
    // Views up to 40x40, so both the nth_element path (<= 32 keys) and the histogram
    // rounds run; views of different sizes.
    const Index big = trial % 2 ? 40 : 8;
    for (Index v = 0; v < V; ++v)
      grids.push_back(
          {1 + Index(rng() % std::uint64_t(big)), 1 + Index(rng() % std::uint64_t(big))});
    const ViewLayout layout(grids);
    std::vector<double> alpha(static_cast<std::size_t>(V));
    for (double& a : alpha) {
      const auto r = rng() % 8;
      a = r == 0 ? 0.0 : r == 1 ? 1.0 : double(rng() % 1000) / 1000.0;  // keep n / keep 0
    }
    const double beta = rng() % 5 == 0 ? 0.0 : double(rng() % 950) / 1000.0;
    std::unique_ptr<HierarchicalSelector> h;
    try {
      h = std::make_unique<HierarchicalSelector>(layout, alpha, beta);
    } catch (const InvalidArgument&) {
      continue;  // K = 0
    }
    const int kind = trial % 10;
    auto refined = draw_scores(rng, std::size_t(layout.num_tokens()), kind);
    auto inter = draw_scores(rng, std::size_t(V), trial % 3 == 0 ? kind : 0);
    if (trial % 7 == 0) inter.assign(std::size_t(V), 0.5);  // F ties across views
    const Picked want = naive_select(layout, refined, inter, *h);
    const Picked got = fast_select(*h, refined, inter);
    ASSERT_EQ(got.kept, want.kept) << "trial " << trial << " kind " << kind;
    ASSERT_EQ(got.per_view, want.per_view) << "trial " << trial << " kind " << kind;
    // A second call on the same object (scratch reuse) gives the same answer.
    ASSERT_EQ(fast_select(*h, refined, inter).kept, want.kept) << "trial " << trial;
    ++compared;
  }
  EXPECT_GT(compared, 1000);
}

TEST(HierarchicalSelector, SignedZerosAndNaNTieByIndex) {
  // Small (nth_element) and large (histogram) views: -0.0 == +0.0, NaN == -inf.
  for (Index cols : {3, 64}) {
    const ViewLayout layout{{1, cols}};
    std::vector<double> zeros(static_cast<std::size_t>(cols)), low(zeros.size());
    for (Index i = 0; i < cols; ++i) {
      zeros[std::size_t(i)] = i % 2 ? 0.0 : -0.0;
      low[std::size_t(i)] = i % 2 ? -INFINITY : std::nan("");
    }
    HierarchicalSelector h(layout, {0.5}, 0.0);  // keeps the first ceil(cols/2)
    std::vector<Index> want(std::size_t(h.output_size()));
    std::iota(want.begin(), want.end(), 0);
    EXPECT_EQ(fast_select(h, zeros, {1.0}).kept, want) << cols;
    EXPECT_EQ(fast_select(h, low, {1.0}).kept, want) << cols;
    // A NaN ranks below every number, -inf included only by index.
    low[std::size_t(cols - 1)] = -1e300;
    const auto got = fast_select(h, low, {1.0});
    EXPECT_EQ(got.kept.back(), cols - 1) << cols;
    EXPECT_EQ(got.kept.size(), want.size());
  }
}

}  // namespace
}  // namespace bfa
