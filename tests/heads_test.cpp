// Heads::score, which bfa_native_tests builds again for this machine's instruction set:
// the register blocks of the GEMM there (FMA, 16 lanes) are what the chunking must keep.
#include "bfa/heads.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

namespace bfa {
namespace {

// Heads::score runs on chunks of detail::kHeadChunkRows rows (the means summed chunk by
// chunk, the intra head on each chunk). Its scores must be those of one pass over all
// rows, bit for bit: the intra head over the whole matrix, the inter head on
// mean_summaries, each through the same sigmoid.
template <class S, class T>
void expect_scores_of_one_pass(const ViewLayout& layout, Index D, Activation act,
                               std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  const Index N = layout.num_tokens(), V = layout.num_views();
  ASSERT_GT(N, 2 * detail::kHeadChunkRows) << "the shape must span several chunks";
  ASSERT_NE(N % detail::kHeadChunkRows, 0) << "and end in a partial one";
  const auto heads = Heads<S>::random(D, V, D, {24}, {8}, act, seed);
  RowMatrixX<T> t(N, D);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = T(S(u(rng)));
  const RowMatrixX<S> x = t.template cast<S>();

  const VectorX<S> logits = heads.intra.forward(x).col(0);  // dense, as score's own
  const VectorX<S> want_intra = logits.array().logistic();
  RowMatrixX<S> means(V, D);
  mean_summaries(layout, x.data(), D, D, means.data());
  const RowMatrixX<S> inter_in = Eigen::Map<const RowMatrixX<S>>(means.data(), 1, means.size());
  const VectorX<S> inter_logits = heads.inter.forward(inter_in).row(0).transpose();
  const VectorX<S> want_inter = inter_logits.array().logistic();

  auto ws = heads.make_workspace(layout);
  heads.score(layout, t.data(), D, static_cast<const T*>(nullptr), 0, ws);
  ASSERT_EQ(ws.intra().size(), N);
#ifdef BFA_WITH_BLAS
  // OpenBLAS's kernels may round a row differently with the number of rows of the call
  // (seen with its Haswell kernel and with its threads): a few ulps, not bits.
  const double tol = 8 * double(std::numeric_limits<S>::epsilon());
  for (Index i = 0; i < N; ++i)
    ASSERT_NEAR(ws.intra()[i], want_intra[i], tol * (1 + std::abs(want_intra[i]))) << "row " << i;
  for (Index v = 0; v < V; ++v)
    ASSERT_NEAR(ws.inter()[v], want_inter[v], tol * (1 + std::abs(want_inter[v]))) << "view " << v;
#else
  for (Index i = 0; i < N; ++i) ASSERT_EQ(ws.intra()[i], want_intra[i]) << "row " << i;
  for (Index v = 0; v < V; ++v) ASSERT_EQ(ws.inter()[v], want_inter[v]) << "view " << v;
#endif
}

TEST(Heads, ScoresAreThoseOfOnePassOverAllRows) {
  // RDT's 6 images at SigLIP's width (4374 rows, views straddling chunk borders; D wide
  // enough for the GEMM to split its depth into blocks), and uneven grids.
  expect_scores_of_one_pass<float, float>(ViewLayout::uniform(6, 27, 27), 1152, Activation::gelu,
                                          1);
  expect_scores_of_one_pass<double, double>(ViewLayout{{40, 41}, {3, 7}, {30, 33}}, 700,
                                            Activation::relu, 2);
  expect_scores_of_one_pass<float, Eigen::half>(ViewLayout::uniform(3, 27, 27), 40,
                                                Activation::silu, 3);
}

// CLS rows instead of means: the inter head reads them as given, and D_c may differ from D.
TEST(Heads, ScoresWithClsRowsUseThemAsTheSummaries) {
  const ViewLayout layout{{3, 4}, {2, 2}};
  const Index N = layout.num_tokens(), D = 6, Dc = 4;
  const auto heads = Heads<double>::random(D, 2, Dc, {5}, {3}, Activation::gelu, 9);
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  RowMatrixXd t(N, D), cls(2, Dc);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = u(rng);
  for (Index i = 0; i < cls.size(); ++i) cls.data()[i] = u(rng);
  auto ws = heads.make_workspace(layout);
  heads.score(layout, t.data(), D, cls.data(), Dc, ws);
  const RowMatrixXd in = Eigen::Map<const RowMatrixXd>(cls.data(), 1, cls.size());
  const VectorX<double> z = heads.inter.forward(in).row(0).transpose();
  for (Index v = 0; v < 2; ++v) EXPECT_DOUBLE_EQ(ws.inter()[v], sigmoid(z[v]));
  const VectorX<double> zi = heads.intra.forward(t).col(0);
  for (Index i = 0; i < N; ++i) EXPECT_NEAR(ws.intra()[i], sigmoid(zi[i]), 1e-15);
}

}  // namespace
}  // namespace bfa
