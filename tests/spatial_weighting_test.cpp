#include "bfa/spatial_weighting.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "oracle.hpp"

namespace bfa {
namespace {

std::vector<double> refine(const ViewLayout& layout, const std::vector<double>& s, SawOptions o) {
  std::vector<double> out(s.size());
  SpatialWeighting(layout, o).apply(s.data(), out.data());
  return out;
}

TEST(SpatialWeighting, HandWorkedThreeByOneGrid) {
  // 3 rows x 1 column, S = (0.5, 1, 0), eps = 0.01:
  // R0 = 0.5/0.01 + 1/1.01 + 0/2.01          = 50.990099009901
  // R1 = 0.5/1.01 + 1/0.01 + 0/1.01          = 100.495049504950
  // R2 = 0.5/2.01 + 1/1.01 + 0/0.01          =   1.238855228806
  const ViewLayout layout{{3, 1}};
  const std::vector<double> s{0.5, 1.0, 0.0};
  const auto r = refine(layout, s, {true, 0.01, Normalization::none});
  EXPECT_NEAR(r[0], 50.99009900990099, 1e-12);
  EXPECT_NEAR(r[1], 100.4950495049505, 1e-12);
  EXPECT_NEAR(r[2], 1.2388552288064627, 1e-12);
  // minmax: (R - R2)/(R1 - R2) = (0.501240694789, 1, 0)
  const auto m = refine(layout, s, {});
  EXPECT_NEAR(m[0], 0.5012406947890817, 1e-12);
  EXPECT_DOUBLE_EQ(m[1], 1.0);
  EXPECT_DOUBLE_EQ(m[2], 0.0);
}

TEST(SpatialWeighting, HandWorkedTwoByTwoGrid) {
  // 2x2, S = (1, 0, 0, 0.5) at (0,0) (0,1) (1,0) (1,1), eps = 0.01, diagonal sqrt(2):
  // R0 = 1/0.01 + 0.5/(sqrt2 + 0.01)  = 100.351070944140
  // R1 = R2 = 1/1.01 + 0.5/1.01       =   1.485148514851
  // R3 = 1/(sqrt2 + 0.01) + 0.5/0.01  =  50.702141888281
  const ViewLayout layout{{2, 2}};
  const std::vector<double> s{1, 0, 0, 0.5};
  const auto r = refine(layout, s, {true, 0.01, Normalization::none});
  EXPECT_NEAR(r[0], 100.35107094414047, 1e-12);
  EXPECT_NEAR(r[1], 1.4851485148514851, 1e-12);
  EXPECT_EQ(r[1], r[2]);  // the same terms in the same order: an exact tie
  EXPECT_NEAR(r[3], 50.70214188828096, 1e-12);
  const auto mx = refine(layout, s, {true, 0.01, Normalization::max});
  EXPECT_DOUBLE_EQ(mx[0], 1.0);
  EXPECT_NEAR(mx[1], 0.01479952830476697, 1e-14);
  EXPECT_NEAR(mx[3], 0.5052476412185363, 1e-14);
  const auto mm = refine(layout, s, {});
  EXPECT_DOUBLE_EQ(mm[1], 0.0);
  EXPECT_NEAR(mm[3], 0.4978155482100571, 1e-14);
}

TEST(SpatialWeighting, MatchesDoubleSumOnRandomGrids) {
  std::mt19937_64 rng(11);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<Grid> grids;
    const Index V = 1 + Index(rng() % 3);
    for (Index v = 0; v < V; ++v) grids.push_back({1 + Index(rng() % 9), 1 + Index(rng() % 9)});
    const ViewLayout layout(grids);
    const double eps = trial % 2 ? 0.01 : 0.37;
    const auto s = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    const auto want = oracle::saw(layout, s, eps);
    const auto got = refine(layout, s, {true, eps, Normalization::none});
    for (std::size_t i = 0; i < s.size(); ++i)
      EXPECT_NEAR(got[i], want[i], 1e-12 * std::abs(want[i])) << "trial " << trial << " i " << i;
  }
}

// R[n] of one view as docs/semantics.md defines it: summed from 0 over the sources in
// ascending raster order, with the same precomputed 1/(d + eps), each product rounded and
// then added (never fused, on every instruction set).
double raster_sum(Grid g, const double* s, Index n, double eps) {
  double acc = 0.0;
  for (Index i = 0; i < g.size(); ++i) {
    const double dr = double(n / g.cols - i / g.cols), dc = double(n % g.cols - i % g.cols);
    const double k = 1.0 / (std::sqrt(dr * dr + dc * dc) + eps);
    volatile double p = s[i] * k;  // volatile: never contracted into an fma
    acc = acc + p;
  }
  return acc;
}

TEST(SpatialWeighting, SumsInRasterOrderBitForBit) {
  // The tiled kernel must give the raster-order bits exactly (and so the exact ties of
  // symmetric inputs): one view, at grids narrower and wider than a packet and with
  // partial tiles at the right and bottom edges.
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 40; ++trial) {
    const Grid g{1 + Index(rng() % 40), 1 + Index(rng() % 40)};
    const ViewLayout layout{g};
    const double eps = trial % 3 ? 0.01 : 0.37;
    auto s = oracle::uniform(rng, std::size_t(g.size()));
    if (trial % 4 == 1)
      for (double& x : s) x = double(rng() % 3) / 2.0;  // many equal scores
    const auto got = refine(layout, s, {true, eps, Normalization::none});
    for (Index n = 0; n < g.size(); ++n)
      ASSERT_EQ(got[std::size_t(n)], raster_sum(g, s.data(), n, eps))
          << "grid " << g.rows << "x" << g.cols << " n " << n;
  }
}

TEST(SpatialWeighting, ViewsSharingAGridKeepTheirOwnBits) {
  // Views on the same grid are weighed in one pass (up to 6 at a time, so 7 and 8 views
  // take two passes); each view's R must still be its own raster-order sum, and views on
  // other grids in between must not disturb the grouping.
  std::mt19937_64 rng(17);
  const Grid pool[] = {{16, 16}, {27, 27}, {5, 9}, {1, 7}, {12, 3}};
  for (int trial = 0; trial < 24; ++trial) {
    std::vector<Grid> grids;
    const Index V = 1 + Index(rng() % 8);
    for (Index v = 0; v < V; ++v) grids.push_back(pool[rng() % (trial % 3 == 0 ? 1 : 5)]);
    const ViewLayout layout(grids);
    auto s = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    if (trial % 4 == 1)
      for (double& x : s) x = double(rng() % 3) / 2.0;
    const auto got = refine(layout, s, {true, 0.01, Normalization::none});
    for (Index v = 0; v < V; ++v) {
      const Index off = layout.offset(v);
      for (Index n = 0; n < layout.view_size(v); ++n)
        ASSERT_EQ(got[std::size_t(off + n)],
                  raster_sum(grids[std::size_t(v)], s.data() + off, n, 0.01))
            << "trial " << trial << " view " << v << " of " << V << " n " << n;
    }
    // weigh() on one view gives the same bits as the grouped pass.
    const SpatialWeighting op(layout, {true, 0.01, Normalization::none});
    std::vector<double> one(std::size_t(layout.view_size(V - 1)));
    op.weigh(V - 1, s.data() + layout.offset(V - 1), one.data());
    for (std::size_t n = 0; n < one.size(); ++n)
      ASSERT_EQ(one[n], got[std::size_t(layout.offset(V - 1)) + n]);
  }
}

TEST(SpatialWeighting, ExactWeightsGiveTheBitsOfApply) {
  // exact_weights recomputes single tokens (Selector<float> uses it on the tokens whose
  // rank the float pass leaves open): the bits must be those of the tiled double kernel,
  // for 1 to 40 tokens at once (chains of 8, 4, 2 and 1), repeats included.
  std::mt19937_64 rng(23);
  for (int trial = 0; trial < 30; ++trial) {
    const Grid g{1 + Index(rng() % 30), 1 + Index(rng() % 30)};
    const ViewLayout layout({g, g, {3, 4}});
    auto s = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    if (trial % 3 == 1)
      for (double& x : s) x = double(rng() % 3) / 2.0 - 0.25;
    const auto want = refine(layout, s, {true, 0.01, Normalization::none});
    const SpatialWeighting op(layout, {true, 0.01, Normalization::none});
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Index n = layout.view_size(v), count = 1 + Index(rng() % 19);
      std::vector<Index> targets(static_cast<std::size_t>(count));
      for (Index& t : targets) t = Index(rng() % std::uint64_t(n));
      for (Index& t : targets) t += layout.offset(v);
      std::vector<double> got(targets.size());
      op.exact_weights(s.data(), targets.data(), count, got.data());
      for (Index j = 0; j < count; ++j)
        ASSERT_EQ(got[std::size_t(j)], want[std::size_t(targets[std::size_t(j)])])
            << "trial " << trial << " view " << v << " target " << targets[std::size_t(j)];
    }
    // Tokens of all views in one batch, in any order (chains across views of one grid).
    std::vector<Index> all(static_cast<std::size_t>(1 + rng() % 40));
    for (Index& t : all) t = Index(rng() % std::uint64_t(layout.num_tokens()));
    std::vector<double> got(all.size());
    op.exact_weights(s.data(), all.data(), Index(all.size()), got.data());
    for (std::size_t j = 0; j < all.size(); ++j) {
      ASSERT_EQ(got[j], want[std::size_t(all[j])]) << "trial " << trial << " token " << all[j];
    }
  }
}

TEST(SpatialWeighting, FloatPassStaysWithinItsBound) {
  // weigh_float against the double R: within float_error_bound for every target, over
  // scores in (0, 1), signed scores, huge and subnormal magnitudes, and a grid with one
  // large score among zeros (the largest share of one term).
  std::mt19937_64 rng(29);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int trial = 0; trial < 40; ++trial) {
    const Grid g{1 + Index(rng() % 36), 1 + Index(rng() % 36)};
    const ViewLayout layout({g, g});
    const double scale = trial % 5 == 3 ? 1e30 : trial % 5 == 4 ? 1e-41 : 1.0;
    std::vector<float> sf(std::size_t(layout.num_tokens()));
    for (std::size_t i = 0; i < sf.size(); ++i) {
      double x = unit(rng);
      if (trial % 5 == 1) x = 2.0 * x - 1.0;
      if (trial % 5 == 2) x = i == sf.size() / 3 ? 1.0 : 0.0;
      sf[i] = float(x * scale);
    }
    const std::vector<double> sd(sf.begin(), sf.end());
    const SpatialWeighting op(layout, {true, 0.01, Normalization::none});
    std::vector<double> rd(sd.size());
    op.apply(sd.data(), rd.data());
    std::vector<float> rf(sf.size());
    op.weigh_float(sf.data(), rf.data());
    for (Index v = 0; v < 2; ++v) {
      const Index off = layout.offset(v), n = layout.view_size(v);
      double max_abs = 0.0;
      for (Index i = 0; i < n; ++i) max_abs = std::max(max_abs, std::abs(sd[std::size_t(off + i)]));
      const double bound = op.float_error_bound(v, max_abs);
      for (Index i = 0; i < n; ++i) {
        const std::size_t g_i = std::size_t(off + i);
        ASSERT_LE(std::abs(double(rf[g_i]) - rd[g_i]), bound)
            << "trial " << trial << " grid " << g.rows << "x" << g.cols << " n " << i;
      }
    }
  }
}

TEST(SpatialWeighting, NormalisationsOfConstantAndZeroViews) {
  const ViewLayout layout{{2, 2}};
  const std::vector<double> zeros(4, 0.0);
  for (Normalization n : {Normalization::minmax, Normalization::max}) {
    const auto r = refine(layout, zeros, {true, 0.01, n});
    for (double x : r) EXPECT_EQ(x, 1.0) << to_string(n);
  }
  const auto none =
      refine(layout, std::vector<double>(4, 0.25), {false, 0.01, Normalization::none});
  for (double x : none) EXPECT_EQ(x, 0.25);
  const auto off = refine(layout, {0.1, 0.4, 0.2, 0.3}, {false, 0.01, Normalization::minmax});
  EXPECT_NEAR(off[0], 0.0, 1e-15);
  EXPECT_NEAR(off[1], 1.0, 1e-15);
  EXPECT_NEAR(off[2], 1.0 / 3.0, 1e-15);
}

TEST(SpatialWeighting, RejectsNonPositiveEpsilon) {
  const ViewLayout layout{{2, 2}};
  for (double eps : {0.0, -0.5, std::nan("")}) {
    try {
      SpatialWeighting(layout, {true, eps, Normalization::minmax});
      FAIL() << eps;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("SAW eps="), std::string::npos);
    }
  }
  EXPECT_EQ(parse_normalization("max"), Normalization::max);
  EXPECT_THROW(parse_normalization("l2"), InvalidArgument);
}

}  // namespace
}  // namespace bfa
