#include "bfa/selection.hpp"

#include <gtest/gtest.h>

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

}  // namespace
}  // namespace bfa
