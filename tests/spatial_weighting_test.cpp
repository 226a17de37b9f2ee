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

TEST(SpatialWeighting, SumsInRasterOrderBitForBit) {
  // docs/semantics.md: R[n] is summed from 0 over the sources in ascending raster order.
  // The blocked kernel must give those bits exactly (and so the exact ties of symmetric
  // inputs), at grids wider than one packet row and with a partial last packet. The
  // reference multiplies by the same precomputed 1/(d + eps) and fuses the multiply-add
  // exactly when the library's vector code does (EIGEN_VECTORIZE_FMA).
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 40; ++trial) {
    const Grid g{1 + Index(rng() % 40), 1 + Index(rng() % 40)};
    const ViewLayout layout{g};
    const double eps = trial % 3 ? 0.01 : 0.37;
    auto s = oracle::uniform(rng, std::size_t(g.size()));
    if (trial % 4 == 1)
      for (double& x : s) x = double(rng() % 3) / 2.0;  // many equal scores
    const auto got = refine(layout, s, {true, eps, Normalization::none});
    for (Index n = 0; n < g.size(); ++n) {
      double acc = 0.0;
      for (Index i = 0; i < g.size(); ++i) {
        const double dr = double(n / g.cols - i / g.cols), dc = double(n % g.cols - i % g.cols);
        const double k = 1.0 / (std::sqrt(dr * dr + dc * dc) + eps);
#ifdef EIGEN_VECTORIZE_FMA
        acc = std::fma(s[std::size_t(i)], k, acc);
#else
        acc = acc + s[std::size_t(i)] * k;
#endif
      }
      ASSERT_EQ(got[std::size_t(n)], acc) << "grid " << g.rows << "x" << g.cols << " n " << n;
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
