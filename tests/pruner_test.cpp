#include "bfa/pruner.hpp"

#include <gtest/gtest.h>

#include <random>

#include "oracle.hpp"

namespace bfa {
namespace {

template <class S>
RowMatrixX<S> random_tokens(std::mt19937_64& rng, Index rows, Index cols) {
  RowMatrixX<S> t(rows, cols);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = S(oracle::uniform(rng, 1, -1.5, 1.5)[0]);
  return t;
}

// Heads, SAW and selection (docs/semantics.md) from scratch: explicit-loop heads, mean or CLS
// summaries, oracle selection.
oracle::Result reference(const Heads<double>& h, const ViewLayout& layout, const RowMatrixXd& t,
                         const RowMatrixXd* cls, const SelectionOptions& o) {
  std::vector<double> intra(std::size_t(t.rows()));
  for (Index r = 0; r < t.rows(); ++r) {
    std::vector<double> x(t.row(r).data(), t.row(r).data() + t.cols());
    intra[std::size_t(r)] = sigmoid(oracle::mlp(h.intra, x)[0]);
  }
  std::vector<double> summary;
  for (Index v = 0; v < layout.num_views(); ++v) {
    if (cls) {
      for (Index c = 0; c < cls->cols(); ++c) summary.push_back((*cls)(v, c));
    } else {
      for (Index c = 0; c < t.cols(); ++c) {
        double acc = 0;
        for (Index i = 0; i < layout.view_size(v); ++i) acc += t(layout.offset(v) + i, c);
        summary.push_back(acc / double(layout.view_size(v)));
      }
    }
  }
  std::vector<double> inter = oracle::mlp(h.inter, summary);
  for (double& x : inter) x = sigmoid(x);
  std::vector<double> alpha = o.alpha.empty() ? default_alpha(layout.num_views()) : o.alpha;
  return oracle::select(layout, intra, inter, alpha, o.beta, o.saw.enabled, o.saw.eps,
                        to_string(o.saw.normalization));
}

TEST(Pruner, AgreesWithAReferenceImplementationEndToEnd) {
  std::mt19937_64 rng(42);
  for (int trial = 0; trial < 12; ++trial) {
    const ViewLayout layout =
        trial % 2 ? ViewLayout{{4, 4}, {3, 5}, {2, 6}} : ViewLayout::uniform(3, 5, 5);
    const Index D = 6 + trial;
    const bool with_cls = trial % 3 == 0;
    const Index dc = with_cls ? 4 : D;
    const auto act = Activation(trial % 4);
    const auto heads = Heads<double>::random(
        D, 3, dc, {7}, trial % 2 ? std::vector<Index>{5, 4} : std::vector<Index>{}, act, rng());
    PrunerOptions o;
    o.selection.saw.enabled = trial % 5 != 4;
    Pruner<double> pruner(heads, layout, o);
    const RowMatrixXd t = random_tokens<double>(rng, layout.num_tokens(), D);
    const RowMatrixXd cls = random_tokens<double>(rng, 3, dc);
    const auto want = reference(heads, layout, t, with_cls ? &cls : nullptr, o.selection);
    const auto& got =
        with_cls ? pruner.select(token_map(t), token_map(cls)) : pruner.select(token_map(t));
    EXPECT_EQ(got.kept, want.kept) << "trial " << trial;
    EXPECT_EQ(got.kept_per_view, want.kept_per_view);
    for (std::size_t i = 0; i < want.refined.size(); ++i)
      ASSERT_NEAR(got.refined[i], want.refined[i], 1e-9);
  }
}

TEST(Pruner, WritesTheKeptRowsAndSideArraysInAscendingOrder) {
  std::mt19937_64 rng(1);
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  Pruner<float> pruner(Heads<float>::random(8, 3, 8, {16}, {16}, Activation::gelu, 5), layout);
  const Index K = pruner.output_size();
  // Tokens in a wider buffer (row stride 11), position embeddings as doubles.
  RowMatrixXf buffer = random_tokens<float>(rng, 48, 11);
  TokenMap<float> tokens(buffer.data(), 48, 8, 11);
  RowMatrixXd pos = random_tokens<double>(rng, 48, 3);
  RowMatrixXf out(K, 8);
  RowMatrixXd pos_out(K, 3);
  const auto& sel = pruner.prune(tokens, mutable_token_map(out),
                                 {SideArray(token_map(pos), mutable_token_map(pos_out))});
  ASSERT_EQ(Index(sel.kept.size()), K);
  for (Index i = 0; i < K; ++i) {
    EXPECT_EQ(out.row(i), buffer.row(sel.kept[std::size_t(i)]).leftCols(8)) << i;
    EXPECT_EQ(pos_out.row(i), pos.row(sel.kept[std::size_t(i)])) << i;
  }
  // gather_rows alone gives the same matrix.
  RowMatrixXf again(K, 8);
  gather_rows(tokens, sel.kept.data(), K, mutable_token_map(again));
  EXPECT_EQ(again, out);
}

TEST(Pruner, HalfAndBfloat16TokensMatchFloatOfTheSameValues) {
  std::mt19937_64 rng(8);
  const ViewLayout layout{{4, 4}, {2, 8}};
  const auto heads = Heads<float>::random(10, 2, 10, {12}, {6}, Activation::silu, 2);
  Pruner<float> pruner(heads, layout);
  const RowMatrixXf t = random_tokens<float>(rng, 32, 10);
  const RowMatrixX<Eigen::half> th = t.cast<Eigen::half>();
  const RowMatrixX<Eigen::bfloat16> tb = t.cast<Eigen::bfloat16>();
  const Selection from_half = pruner.select(token_map(th));
  EXPECT_EQ(from_half.kept, pruner.select(token_map(RowMatrixXf(th.cast<float>()))).kept);
  const Selection from_bf16 = pruner.select(token_map(tb));
  EXPECT_EQ(from_bf16.intra, pruner.select(token_map(RowMatrixXf(tb.cast<float>()))).intra);
  RowMatrixX<Eigen::half> out(pruner.output_size(), 10);
  const auto& s = pruner.prune(token_map(th), mutable_token_map(out));
  for (Index i = 0; i < out.rows(); ++i)
    EXPECT_EQ(out.row(i).cast<float>(), th.row(s.kept[std::size_t(i)]).cast<float>());
}

TEST(Pruner, BatchMatchesSingleCallsOnEveryThreadCount) {
  std::mt19937_64 rng(77);
  const ViewLayout layout{{5, 5}, {4, 6}, {3, 3}};
  const auto heads = Heads<float>::random(12, 3, 12, {20}, {9}, Activation::gelu_tanh, 4);
  const Index B = 7, N = layout.num_tokens();
  const RowMatrixXf t = random_tokens<float>(rng, B * N, 12);
  const RowMatrixXd side = random_tokens<double>(rng, B * N, 2);
  Pruner<float> single(heads, layout);
  const Index K = single.output_size();
  RowMatrixXf want(B * K, 12);
  std::vector<Selection> want_sel;
  for (Index b = 0; b < B; ++b) {
    TokenMap<float> item(t.row(b * N).data(), N, 12);
    RowMatrixXf o(K, 12);
    want_sel.push_back(single.prune(item, mutable_token_map(o)));
    want.middleRows(b * K, K) = o;
  }
  for (Index threads : {1, 2, 3, 8}) {
    PrunerOptions opt;
    opt.max_batch = B;
    opt.threads = threads;
    Pruner<float> batch(heads, layout, opt);
    RowMatrixXf got(B * K, 12);
    RowMatrixXd side_out(B * K, 2);
    batch.prune_batch(B, token_map(t), mutable_token_map(got),
                      {SideArray(token_map(side), mutable_token_map(side_out))});
    EXPECT_EQ(got, want) << threads << " threads";
    for (Index b = 0; b < B; ++b) {
      EXPECT_EQ(batch.selection(b).kept, want_sel[std::size_t(b)].kept);
      EXPECT_EQ(batch.selection(b).refined, want_sel[std::size_t(b)].refined);
      for (Index i = 0; i < K; ++i)
        EXPECT_EQ(side_out.row(b * K + i),
                  side.row(b * N + batch.selection(b).kept[std::size_t(i)]));
    }
  }
}

TEST(Pruner, NonFiniteTokensAreReplacedOrRefusedWhenStrict) {
  std::mt19937_64 rng(3);
  const ViewLayout layout = ViewLayout::uniform(2, 3, 3);
  const auto heads = Heads<float>::random(5, 2, 5, {6}, {6}, Activation::relu, 9);
  RowMatrixXf t = random_tokens<float>(rng, 18, 5);
  t(4, 2) = std::nanf("");
  PrunerOptions o;
  o.selection.alpha = {0.0};
  Pruner<float> lenient(heads, layout, o);
  const auto& s = lenient.select(token_map(t));
  // Token 4's S_intra is NaN; so is view 0's mean summary, and the inter head's first
  // dense layer spreads it to both S_inter: 1 + 2 replaced.
  EXPECT_EQ(s.replaced_nonfinite, 3);
  EXPECT_EQ(s.inter[0], 0.0f);
  EXPECT_EQ(s.inter[1], 0.0f);
  EXPECT_EQ(s.intra[4], 0.0f);
  EXPECT_EQ(Index(s.kept.size()), lenient.output_size());
  o.selection.strict = true;
  Pruner<float> strict(heads, layout, o);
  EXPECT_THROW(strict.select(token_map(t)), NonFiniteError);
}

TEST(Pruner, RejectsMismatchedShapesNamingBothValues) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  auto expect = [](auto&& f, const char* text) {
    try {
      f();
      ADD_FAILURE() << "no exception for " << text;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  };
  const auto heads = Heads<float>::random(8, 3, 8, {4}, {4}, Activation::gelu, 1);
  Pruner<float> p(heads, layout);
  const RowMatrixXf t = RowMatrixXf::Zero(48, 8), narrow = RowMatrixXf::Zero(48, 7),
                    short_t = RowMatrixXf::Zero(47, 8);
  RowMatrixXf out(p.output_size(), 8), bad_out(p.output_size() + 1, 8);
  expect([&] { p.select(token_map(narrow)); }, "tokens have D=7 but the intra head expects 8");
  expect([&] { p.select(token_map(short_t)); }, "tokens have 47 rows but 1 observation(s)");
  expect([&] { p.prune(token_map(t), mutable_token_map(bad_out)); },
         "output has 20 rows but 1 observation(s) keep 19 (K=19)");
  const RowMatrixXf cls = RowMatrixXf::Zero(2, 8);
  expect([&] { p.select(token_map(t), token_map(cls)); }, "CLS has 2 rows");
  RowMatrixXd side = RowMatrixXd::Zero(40, 2), side_out(p.output_size(), 2);
  expect(
      [&] {
        p.prune(token_map(t), mutable_token_map(out),
                {SideArray(token_map(side), mutable_token_map(side_out))});
      },
      "side array 0 has 40 rows but the tokens have 48");
  const auto cls_heads = Heads<float>::random(8, 3, 5, {4}, {4}, Activation::gelu, 1);
  Pruner<float> needs_cls(cls_heads, layout);
  expect([&] { needs_cls.select(token_map(t)); },
         "no CLS rows given, but the inter head expects D_c=5");
  expect(
      [&] { Pruner<float>(Heads<float>::random(8, 2, 8, {4}, {4}, Activation::gelu, 1), layout); },
      "the inter head has 2 outputs but the layout has V=3 views");
  auto nan_heads = heads;
  nan_heads.intra.layer(0).weight(0, 0) = std::nanf("");
  expect([&] { Pruner<float>(nan_heads, layout); }, "non-finite weight");
  PrunerOptions o;
  o.max_batch = 2;
  Pruner<float> two(heads, layout, o);
  RowMatrixXf t3 = RowMatrixXf::Zero(144, 8), out3(3 * p.output_size(), 8);
  expect([&] { two.prune_batch(3, token_map(t3), mutable_token_map(out3)); },
         "batch=3 is outside [1, max_batch=2]");
  // gather_rows looks ahead (prefetch) but still checks each index when it copies it.
  const Index bad_kept[] = {0, 1, 99};
  RowMatrixXf three(3, 8);
  expect([&] { gather_rows(token_map(t), bad_kept, 3, mutable_token_map(three)); },
         "kept index 99 is outside [0, 48)");
}

}  // namespace
}  // namespace bfa
