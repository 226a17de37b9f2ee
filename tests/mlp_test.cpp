#include "bfa/mlp.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <random>

#include "bfa/heads.hpp"
#include "oracle.hpp"

namespace bfa {
namespace {

constexpr Activation kAll[] = {Activation::relu, Activation::gelu, Activation::gelu_tanh,
                               Activation::silu};

template <class Scalar>
class MlpTyped : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(MlpTyped, Scalars);

TYPED_TEST(MlpTyped, MatchesExplicitLoopsForEveryActivationAndDepth) {
  using S = TypeParam;
  const double tol = std::is_same_v<S, float> ? 2e-4 : 1e-11;
  std::mt19937_64 rng(7);
  for (Activation act : kAll) {
    for (const std::vector<Index>& widths :
         {std::vector<Index>{9, 1}, {9, 13, 1}, {9, 13, 6, 3}, {37, 70, 5}}) {
      const Mlp<S> m = Mlp<S>::random(widths, act, rng());
      const Index rows = 23;
      RowMatrixX<S> x(rows, widths.front());
      for (Index i = 0; i < x.size(); ++i) x.data()[i] = S(oracle::uniform(rng, 1, -2, 2)[0]);
      const RowMatrixX<S> y = m.forward(x);
      ASSERT_EQ(y.rows(), rows);
      ASSERT_EQ(y.cols(), widths.back());
      for (Index r = 0; r < rows; ++r) {
        std::vector<double> xr(std::size_t(x.cols()));
        for (Index c = 0; c < x.cols(); ++c) xr[std::size_t(c)] = double(x(r, c));
        const std::vector<double> want = oracle::mlp(m, xr);
        for (Index o = 0; o < y.cols(); ++o)
          EXPECT_NEAR(double(y(r, o)), want[std::size_t(o)],
                      tol * (1 + std::abs(want[std::size_t(o)])))
              << to_string(act) << " depth " << m.depth() << " row " << r;
      }
    }
  }
}

TYPED_TEST(MlpTyped, ReadsStridedInputsWithoutCopy) {
  using S = TypeParam;
  const Mlp<S> m = Mlp<S>::random({4, 5, 2}, Activation::silu, 3);
  RowMatrixX<S> wide = RowMatrixX<S>::Random(6, 10);
  const RowMatrixX<S> dense = wide.leftCols(4);
  auto ws = m.make_workspace(6);
  RowMatrixX<S> a(6, 2), b(6, 2);
  m.forward(wide.data(), 10, 6, a.data(), 2, ws);
  m.forward(dense, b, ws);
  EXPECT_EQ(a, b);  // same kernel, same blocking: bitwise equal
}

TEST(Activation, HandWorkedValues) {
  EXPECT_DOUBLE_EQ(activate(Activation::relu, -3.0), 0.0);
  EXPECT_DOUBLE_EQ(activate(Activation::relu, 2.5), 2.5);
  // GELU(1) = Φ(1) = 0.841344746...; tanh form 0.841191990...; SiLU(1) = 1/(1+e^-1).
  EXPECT_NEAR(activate(Activation::gelu, 1.0), 0.8413447460685429, 1e-15);
  EXPECT_NEAR(activate(Activation::gelu_tanh, 1.0), 0.8411919906082768, 1e-15);
  EXPECT_NEAR(activate(Activation::silu, 1.0), 0.7310585786300049, 1e-15);
  EXPECT_NEAR(sigmoid(-800.0), 0.0, 1e-300);
  EXPECT_DOUBLE_EQ(sigmoid(800.0), 1.0);
  EXPECT_DOUBLE_EQ(sigmoid(0.0), 0.5);
  EXPECT_EQ(parse_activation("gelu-tanh"), Activation::gelu_tanh);
  try {
    parse_activation("tanh");
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("'tanh' is unknown"), std::string::npos);
  }
}

TEST(Mlp, RejectsBrokenChains) {
  std::vector<Linear<float>> layers(2);
  layers[0].weight = RowMatrixXf::Zero(8, 4);
  layers[0].bias = VectorX<float>::Zero(8);
  layers[1].weight = RowMatrixXf::Zero(1, 7);
  layers[1].bias = VectorX<float>::Zero(1);
  try {
    Mlp<float>(layers, Activation::gelu);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_STREQ(e.what(), "layer 0 has 8 outputs but layer 1 expects 7 inputs");
  }
  layers[1].weight = RowMatrixXf::Zero(1, 8);
  layers[1].bias = VectorX<float>::Zero(2);
  EXPECT_THROW(Mlp<float>(layers, Activation::gelu), InvalidArgument);
  EXPECT_THROW(Mlp<float>({}, Activation::gelu), InvalidArgument);
}

TEST(Heads, ValidateNamesEveryMismatch) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  auto h = Heads<float>::random(16, 3, 16, {8}, {8}, Activation::gelu, 1);
  EXPECT_NO_THROW(h.validate_for(layout, 16));
  auto expect = [&](const Heads<float>& heads, Index d, Index dc, const char* text) {
    try {
      heads.validate_for(layout, d, dc);
      ADD_FAILURE() << "no exception for " << text;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  };
  expect(h, 12, 0, "tokens have D=12 but the intra head expects 16");
  expect(h, 16, 8, "V*D_c=3*8=24 but the inter head expects 48 inputs");
  expect(Heads<float>::random(16, 2, 24, {8}, {8}, Activation::gelu, 1), 16, 0,
         "the inter head has 2 outputs but the layout has V=3 views");
  auto bad = Heads<float>{Mlp<float>::random({16, 2}, Activation::gelu, 1), h.inter};
  expect(bad, 16, 0, "the intra head has 2 outputs but must have 1");
}

TEST(Heads, MeanSummariesAveragePerView) {
  const ViewLayout layout{{1, 2}, {1, 1}};
  RowMatrixXd t(3, 2);
  t << 1, 2, 3, 6, 5, 7;
  RowMatrixXd c(2, 2);
  mean_summaries(layout, t.data(), 2, 2, c.data());
  EXPECT_DOUBLE_EQ(c(0, 0), 2.0);
  EXPECT_DOUBLE_EQ(c(0, 1), 4.0);
  EXPECT_DOUBLE_EQ(c(1, 0), 5.0);
  EXPECT_DOUBLE_EQ(c(1, 1), 7.0);
}

// The blocked loop of mean_summaries (chunks of rows, columns in registers) must give the
// bits of the plain one: each column summed from 0 over the view's rows in order, then
// divided by the count. Widths around the packet and block sizes, views of 1..40 rows
// (chunk edges), a row stride wider than D.
TYPED_TEST(MlpTyped, MeanSummariesAreBitIdenticalToThePlainRowOrderLoop) {
  using S = TypeParam;
  const ViewLayout layout{{1, 1}, {3, 5}, {4, 4}, {5, 8}, {2, 9}};
  const Index N = layout.num_tokens(), V = layout.num_views();
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-3.0, 3.0);
  for (Index dim : {1, 3, 7, 8, 16, 17, 64, 127, 128, 129, 200, 1152}) {
    const Index stride = dim + 5;
    RowMatrixX<S> t(N, stride);
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = S(u(rng));
    RowMatrixX<S> got(V, dim), want(V, dim);
    mean_summaries(layout, t.data(), stride, dim, got.data());
    // The same means built from ranges that cut views anywhere (as Heads::score's chunks
    // do): the same bits.
    RowMatrixX<S> split(V, dim);
    const MeanSummaries<S> means{layout, dim, split.data()};
    means.start();
    for (Index r0 = 0, step = 1; r0 < N; r0 += step, step = step % 7 + 2)
      means.add(t.row(r0).data(), stride, r0, std::min(N, r0 + step));
    means.finish();
    ASSERT_EQ(0, std::memcmp(got.data(), split.data(), sizeof(S) * std::size_t(got.size())))
        << "dim=" << dim << ", summed in ranges";
    for (Index v = 0; v < V; ++v) {
      for (Index d = 0; d < dim; ++d) {
        S acc = S(0);
        for (Index i = 0; i < layout.view_size(v); ++i) acc += t(layout.offset(v) + i, d);
        want(v, d) = acc / S(layout.view_size(v));
      }
    }
    ASSERT_EQ(0, std::memcmp(got.data(), want.data(), sizeof(S) * std::size_t(got.size())))
        << "dim=" << dim;
  }
}

}  // namespace
}  // namespace bfa
