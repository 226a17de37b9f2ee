// Tests of train.hpp: the BCE losses, the gradients (against central finite differences),
// Adam (against hand-worked steps), and fit on a small learnable task.
#include "bfa/train.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <random>
#include <string>
#include <tuple>
#include <vector>

namespace {

using bfa::Activation;
using bfa::AuxGradients;
using bfa::AuxLossWeights;
using bfa::Dataset;
using bfa::Example;
using bfa::Grid;
using bfa::Heads;
using bfa::Index;
using bfa::RowMatrixXd;
using bfa::ViewLayout;
using Eigen::VectorXd;

// A seeded source of test data whose draws do not depend on the standard library.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : g_(seed) {}
  double uniform() { return double(g_() >> 11) * 0x1.0p-53; }  // [0, 1)
  double symmetric(double bound) { return (2.0 * uniform() - 1.0) * bound; }
  double normal() {  // Box–Muller
    const double u1 = 1.0 - uniform();
    const double u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  }
  RowMatrixXd matrix(Index rows, Index cols, double bound) {
    RowMatrixXd m(rows, cols);
    for (Index i = 0; i < m.size(); ++i) m.data()[i] = symmetric(bound);
    return m;
  }

 private:
  std::mt19937_64 g_;
};

template <class Scalar>
bool same_weights(const Heads<Scalar>& a, const Heads<Scalar>& b) {
  for (auto [x, y] : {std::pair{&a.intra, &b.intra}, std::pair{&a.inter, &b.inter}}) {
    if (x->depth() != y->depth()) return false;
    for (Index k = 0; k < x->depth(); ++k)
      if (x->layer(k).weight != y->layer(k).weight || x->layer(k).bias != y->layer(k).bias)
        return false;
  }
  return true;
}

// ------------------------------------------------------------------------------------
// BCE
// ------------------------------------------------------------------------------------

TEST(Bce, HandWorkedValues) {
  const double log2 = std::log(2.0);
  // z = 0: σ = 1/2, so the loss is log 2 whatever the target.
  EXPECT_DOUBLE_EQ(bfa::bce_with_logits(0.0, 0.0), log2);
  EXPECT_DOUBLE_EQ(bfa::bce_with_logits(0.0, 1.0), log2);
  EXPECT_DOUBLE_EQ(bfa::bce_with_logits(0.0, 0.3), log2);
  // Soft target: 2 − 2·0.3 + log(1 + e^{−2}) = 1.4 + 0.126928011042972…
  EXPECT_NEAR(bfa::bce_with_logits(2.0, 0.3), 1.5269280110429724, 1e-15);
  // Agrees with the textbook form −y log σ − (1 − y) log(1 − σ) where that is accurate.
  for (double z : {-3.0, -0.5, 0.7, 4.0})
    for (double y : {0.0, 0.25, 1.0}) {
      const double s = 1.0 / (1.0 + std::exp(-z));
      EXPECT_NEAR(bfa::bce_with_logits(z, y), -y * std::log(s) - (1 - y) * std::log(1 - s), 1e-13)
          << "z=" << z << " y=" << y;
    }
}

TEST(Bce, LargeLogitsDoNotOverflow) {
  EXPECT_EQ(bfa::bce_with_logits(1000.0, 1.0), 0.0);
  EXPECT_EQ(bfa::bce_with_logits(-1000.0, 0.0), 0.0);
  EXPECT_EQ(bfa::bce_with_logits(1000.0, 0.0), 1000.0);
  EXPECT_EQ(bfa::bce_with_logits(-1000.0, 1.0), 1000.0);
  EXPECT_EQ(bfa::bce_with_logits(100.0f, 0.0f), 100.0f);           // e^{100} overflows float
  EXPECT_NEAR(bfa::bce_with_logits(-1000.0, 0.25), 250.0, 1e-12);  // −y·log σ(z) = 0.25·1000
  EXPECT_TRUE(std::isfinite(bfa::bce_with_logits(-1e30f, 1.0f)));
}

TEST(Bce, GradientIsSigmoidMinusTarget) {
  EXPECT_DOUBLE_EQ(bfa::bce_with_logits_grad(0.0, 0.0), 0.5);
  EXPECT_DOUBLE_EQ(bfa::bce_with_logits_grad(0.0, 0.3), 0.2);
  EXPECT_EQ(bfa::bce_with_logits_grad(1000.0, 1.0), 0.0);
  EXPECT_EQ(bfa::bce_with_logits_grad(-1000.0, 1.0), -1.0);
  // A soft target is the minimiser: the gradient vanishes at z = logit(y).
  EXPECT_NEAR(bfa::bce_with_logits_grad(std::log(0.3 / 0.7), 0.3), 0.0, 1e-15);
  const double h = 1e-6;
  for (double z : {-5.0, -1.0, 0.3, 2.5})
    for (double y : {0.0, 0.6, 1.0}) {
      const double fd = (bfa::bce_with_logits(z + h, y) - bfa::bce_with_logits(z - h, y)) / (2 * h);
      EXPECT_NEAR(bfa::bce_with_logits_grad(z, y), fd, 1e-9) << "z=" << z << " y=" << y;
    }
}

TEST(ActivationDerivative, MatchesFiniteDifferences) {
  const double h = 1e-6;
  for (Activation a :
       {Activation::relu, Activation::gelu, Activation::gelu_tanh, Activation::silu}) {
    for (double x : {-3.1, -1.2, -0.4, 0.35, 0.9, 2.7}) {
      const double fd = (bfa::activate(a, x + h) - bfa::activate(a, x - h)) / (2 * h);
      EXPECT_NEAR(bfa::activation_derivative(a, x), fd, 1e-9) << bfa::to_string(a) << " at " << x;
    }
  }
  EXPECT_EQ(bfa::activation_derivative(Activation::relu, 0.0), 0.0);
  EXPECT_DOUBLE_EQ(bfa::activation_derivative(Activation::gelu, 0.0), 0.5);
}

// ------------------------------------------------------------------------------------
// Losses of one observation
// ------------------------------------------------------------------------------------

TEST(AuxLoss, SumsTokensAndAveragesViews) {
  // Zero-weight single-layer heads give logits = bias, so every term is known.
  const ViewLayout layout{{1, 2}, {1, 3}};  // N = 5, V = 2
  Heads<double> heads = Heads<double>::random(3, 2, 3, {}, {}, Activation::relu, 1);
  heads.intra.layer(0).weight.setZero();
  heads.intra.layer(0).bias << 0.0;
  heads.inter.layer(0).weight.setZero();
  heads.inter.layer(0).bias << 2.0, -1.0;
  const RowMatrixXd tokens = Rng(2).matrix(5, 3, 1.0);
  VectorXd yi(5), ye(2);
  yi << 1, 0, 1, 0.5, 0;
  ye << 1, 0;
  const bfa::AuxLoss loss = bfa::aux_loss(heads, layout, tokens, RowMatrixXd(), yi, ye);
  EXPECT_NEAR(loss.intra, 5 * std::log(2.0), 1e-14);
  const double inter = 0.5 * (bfa::bce_with_logits(2.0, 1.0) + bfa::bce_with_logits(-1.0, 0.0));
  EXPECT_NEAR(loss.inter, inter, 1e-14);
  EXPECT_NEAR(loss.total, 0.1 * inter + 0.1 * 5 * std::log(2.0), 1e-14);
  const bfa::AuxLoss weighted =
      bfa::aux_loss(heads, layout, tokens, RowMatrixXd(), yi, ye, AuxLossWeights{1.0, 0.5});
  EXPECT_NEAR(weighted.total, inter + 0.5 * 5 * std::log(2.0), 1e-14);
}

TEST(AuxLoss, RejectsMismatchedInputsNamingBothValues) {
  const ViewLayout layout{{2, 3}, {2, 2}};  // N = 10, V = 2
  const Heads<double> heads = Heads<double>::random(4, 2, 4, {5}, {5}, Activation::gelu, 3);
  const RowMatrixXd tokens = Rng(4).matrix(10, 4, 1.0);
  const VectorXd yi = VectorXd::Zero(10), ye = VectorXd::Ones(2);
  const auto message = [&](auto&& call) {
    try {
      call();
    } catch (const bfa::InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  EXPECT_EQ(
      message([&] { bfa::aux_loss(heads, layout, tokens.topRows(9), RowMatrixXd(), yi, ye); }),
      "the observation has 9 token rows but the layout has N=10");
  EXPECT_EQ(message([&] { bfa::aux_loss(heads, layout, tokens, RowMatrixXd(), yi.head(9), ye); }),
            "the observation has 9 intra labels but the layout has N=10");
  EXPECT_EQ(
      message([&] { bfa::aux_loss(heads, layout, tokens.leftCols(3), RowMatrixXd(), yi, ye); }),
      "the observation has tokens with D=3 but the intra head expects 4");
  VectorXd bad = yi;
  bad[7] = 1.5;
  EXPECT_EQ(message([&] { bfa::aux_loss(heads, layout, tokens, RowMatrixXd(), bad, ye); }),
            "the observation has intra label 7 = 1.5 but labels must lie in [0, 1]");
  const RowMatrixXd cls = Rng(5).matrix(2, 6, 1.0);  // D_c = 6, but the head reads 2·4
  EXPECT_EQ(message([&] { bfa::aux_loss(heads, layout, tokens, cls, yi, ye); }),
            "V*D_c=2*6=12 but the inter head expects 8 inputs");
  EXPECT_EQ(message([&] {
              bfa::aux_loss(heads, layout, tokens, RowMatrixXd(), yi, ye, AuxLossWeights{-1, 0});
            }),
            "lambda_inter=-1 must be finite and >= 0");
}

TEST(MlpTape, ForwardMatchesInferencePath) {
  const bfa::Mlp<double> mlp = bfa::Mlp<double>::random({6, 7, 5, 2}, Activation::silu, 9);
  const RowMatrixXd x = Rng(10).matrix(11, 6, 2.0);
  bfa::MlpTape<double> tape;
  bfa::mlp_forward(mlp, x, tape);
  EXPECT_LT((tape.output - mlp.forward(x)).cwiseAbs().maxCoeff(), 1e-13);
  ASSERT_EQ(tape.pre.size(), 2u);
  EXPECT_EQ(tape.pre[1].cols(), 5);
}

// ------------------------------------------------------------------------------------
// Gradients against central finite differences (double precision)
// ------------------------------------------------------------------------------------

using GradCase = std::tuple<Activation, int /*depth*/, bool /*cls*/>;

class GradientCheck : public ::testing::TestWithParam<GradCase> {
 protected:
  static constexpr Index kD = 5;
  static constexpr Index kDc = 4;
  static constexpr double kStep = 1e-5;
  static constexpr double kRelTol = 1e-6;

  void SetUp() override {
    const auto [act, depth, with_cls] = GetParam();
    act_ = act;
    with_cls_ = with_cls;
    layout_ = ViewLayout{{2, 3}, {2, 2}, {1, 3}};  // V = 3, N = 13, grids differ
    std::vector<Index> intra_hidden, inter_hidden;
    const std::vector<Index> widths{6, 4, 7, 5};  // hidden widths 4–7
    for (int k = 0; k + 1 < depth; ++k) {
      intra_hidden.push_back(widths[std::size_t(k)]);
      inter_hidden.push_back(widths[std::size_t(k + 2)]);
    }
    const std::uint64_t seed = 100 + std::uint64_t(act) * 10 + std::uint64_t(depth);
    const Index dc = with_cls_ ? kDc : kD;
    heads_ = Heads<double>::random(kD, 3, dc, intra_hidden, inter_hidden, act, seed);
    // Larger weights than torch's default push pre-activations across the curved part
    // of every activation, so a wrong derivative shows.
    for (auto* mlp : {&heads_.intra, &heads_.inter})
      for (Index k = 0; k < mlp->depth(); ++k) {
        mlp->layer(k).weight *= 2.0;
        mlp->layer(k).bias *= 2.0;
      }
    Rng rng(seed + 1);
    tokens_ = rng.matrix(13, kD, 1.5);
    if (with_cls_) cls_ = rng.matrix(3, kDc, 1.5);
    yi_.resize(13);
    for (Index i = 0; i < 13; ++i) yi_[i] = i % 3 == 0 ? 1.0 : (i % 3 == 1 ? 0.0 : 0.25);
    ye_.resize(3);
    ye_ << 1.0, 0.0, 0.7;
  }

  double loss() const {
    return bfa::aux_loss(heads_, layout_, tokens_, cls_, yi_, ye_, weights_).total;
  }

  // Central difference of the loss in the entry `*x`, which is restored afterwards.
  double central_difference(double* x) {
    const double saved = *x;
    *x = saved + kStep;
    const double up = loss();
    *x = saved - kStep;
    const double down = loss();
    *x = saved;
    return (up - down) / (2 * kStep);
  }

  // Compares an analytic gradient with finite differences over every entry of `values`.
  ::testing::AssertionResult check_block(double* values, const double* analytic, Index size,
                                         const std::string& what) {
    for (Index i = 0; i < size; ++i) {
      const double fd = central_difference(values + i);
      const double an = analytic[i];
      // Relative, with a floor for entries near 0 where the difference's rounding
      // (about 1e-16 / kStep) dominates.
      const double tol = kRelTol * std::max(std::abs(an), 1e-3);
      max_error_ = std::max(max_error_, std::abs(fd - an) / std::max(std::abs(an), 1e-3));
      if (!(std::abs(fd - an) <= tol))
        return ::testing::AssertionFailure()
               << what << "[" << i << "]: analytic " << an << " vs finite difference " << fd;
    }
    return ::testing::AssertionSuccess();
  }

  void record_max_error() {
    char text[32];
    std::snprintf(text, sizeof text, "%.3g", max_error_);
    RecordProperty("max_relative_error", text);
  }

  Activation act_ = Activation::gelu;
  bool with_cls_ = false;
  ViewLayout layout_;
  Heads<double> heads_;
  RowMatrixXd tokens_, cls_;
  VectorXd yi_, ye_;
  AuxLossWeights weights_{0.3, 0.7};  // unequal, so a swapped λ shows
  double max_error_ = 0.0;
};

TEST_P(GradientCheck, HeadParameters) {
  AuxGradients<double> g;
  bfa::aux_loss(heads_, layout_, tokens_, cls_, yi_, ye_, weights_, &g);
  for (auto [mlp, grad, name] : {std::tuple{&heads_.intra, &g.heads.intra, "intra"},
                                 std::tuple{&heads_.inter, &g.heads.inter, "inter"}}) {
    ASSERT_EQ(Index(grad->size()), mlp->depth());
    for (Index k = 0; k < mlp->depth(); ++k) {
      bfa::Linear<double>& p = mlp->layer(k);
      const bfa::Linear<double>& q = (*grad)[std::size_t(k)];
      ASSERT_EQ(q.weight.rows(), p.weight.rows());
      ASSERT_EQ(q.weight.cols(), p.weight.cols());
      ASSERT_EQ(q.bias.size(), p.bias.size());
      const std::string layer = std::string(name) + "." + std::to_string(k);
      EXPECT_TRUE(
          check_block(p.weight.data(), q.weight.data(), p.weight.size(), layer + ".weight"));
      EXPECT_TRUE(check_block(p.bias.data(), q.bias.data(), p.bias.size(), layer + ".bias"));
    }
  }
  record_max_error();
}

TEST_P(GradientCheck, TokensAndSummaries) {
  AuxGradients<double> g;
  bfa::aux_loss(heads_, layout_, tokens_, cls_, yi_, ye_, weights_, &g);
  ASSERT_EQ(g.tokens_total.rows(), 13);
  ASSERT_EQ(g.tokens_total.cols(), kD);
  // Perturbing a token row moves the intra logit and, with mean summaries, its view's
  // summary too: the finite difference sees the total derivative.
  EXPECT_TRUE(check_block(tokens_.data(), g.tokens_total.data(), tokens_.size(), "tokens_total"));
  ASSERT_EQ(g.summaries.rows(), 3);
  if (with_cls_) {
    ASSERT_EQ(g.summaries.cols(), kDc);
    EXPECT_TRUE(check_block(cls_.data(), g.summaries.data(), cls_.size(), "summaries"));
    EXPECT_EQ(g.tokens_total, g.tokens);
  } else {
    // The direct and summary parts are the derivatives with the means held as inputs:
    // the same loss with the means passed as CLS rows has exactly these gradients.
    RowMatrixXd means(3, kD);
    bfa::mean_summaries(layout_, tokens_.data(), kD, kD, means.data());
    cls_ = means;
    AuxGradients<double> held;
    bfa::aux_loss(heads_, layout_, tokens_, cls_, yi_, ye_, weights_, &held);
    EXPECT_LT((held.tokens - g.tokens).cwiseAbs().maxCoeff(), 1e-14);
    EXPECT_LT((held.summaries - g.summaries).cwiseAbs().maxCoeff(), 1e-14);
    EXPECT_TRUE(check_block(cls_.data(), g.summaries.data(), cls_.size(), "summaries (held)"));
    cls_ = RowMatrixXd();
    for (Index v = 0; v < 3; ++v)
      for (Index n = 0; n < layout_.view_size(v); ++n) {
        const Index r = layout_.offset(v) + n;
        const double nv = double(layout_.view_size(v));
        EXPECT_LT((g.tokens_total.row(r) - g.tokens.row(r) - g.summaries.row(v) / nv)
                      .cwiseAbs()
                      .maxCoeff(),
                  1e-15);
      }
  }
  record_max_error();
}

INSTANTIATE_TEST_SUITE_P(AllActivationsDepths, GradientCheck,
                         ::testing::Combine(::testing::Values(Activation::relu, Activation::gelu,
                                                              Activation::gelu_tanh,
                                                              Activation::silu),
                                            ::testing::Values(1, 2, 3), ::testing::Bool()),
                         [](const ::testing::TestParamInfo<GradCase>& info) {
                           return std::string(bfa::to_string(std::get<0>(info.param))) + "_depth" +
                                  std::to_string(std::get<1>(info.param)) +
                                  (std::get<2>(info.param) ? "_cls" : "_mean");
                         });

TEST(GradientCheckFloat, AgreesWithDouble) {
  const ViewLayout layout{{3, 3}, {2, 4}};
  const Heads<double> hd = Heads<double>::random(6, 2, 6, {8}, {8}, Activation::gelu, 21);
  Heads<float> hf;
  hf.intra = bfa::Mlp<float>(
      {{hd.intra.layer(0).weight.cast<float>(), hd.intra.layer(0).bias.cast<float>()},
       {hd.intra.layer(1).weight.cast<float>(), hd.intra.layer(1).bias.cast<float>()}},
      Activation::gelu);
  hf.inter = bfa::Mlp<float>(
      {{hd.inter.layer(0).weight.cast<float>(), hd.inter.layer(0).bias.cast<float>()},
       {hd.inter.layer(1).weight.cast<float>(), hd.inter.layer(1).bias.cast<float>()}},
      Activation::gelu);
  const RowMatrixXd td = Rng(22).matrix(17, 6, 1.0);
  VectorXd yi = VectorXd::Zero(17), ye(2);
  yi.head(5).setOnes();
  ye << 1, 0;
  AuxGradients<double> gd;
  AuxGradients<float> gf;
  const double ld = bfa::aux_loss(hd, layout, td, RowMatrixXd(), yi, ye, {}, &gd).total;
  const double lf = bfa::aux_loss(hf, layout, td.cast<float>(), bfa::RowMatrixXf(),
                                  yi.cast<float>(), ye.cast<float>(), {}, &gf)
                        .total;
  EXPECT_NEAR(lf, ld, 1e-5);
  EXPECT_LT((gf.tokens_total.cast<double>() - gd.tokens_total).cwiseAbs().maxCoeff(), 1e-5);
  EXPECT_LT(
      (gf.heads.intra[0].weight.cast<double>() - gd.heads.intra[0].weight).cwiseAbs().maxCoeff(),
      1e-5);
}

// ------------------------------------------------------------------------------------
// Adam
// ------------------------------------------------------------------------------------

TEST(Adam, FirstTwoStepsByHand) {
  // θ0 = 1, lr = 0.1, gradients 2 then −1.
  // t=1: m = 0.2, v = 0.004; m̂ = 2, v̂ = 4; θ1 = 1 − 0.1·2/(2 + 1e-8) = 0.9000000005.
  // t=2: m = 0.18 − 0.1 = 0.08, v = 0.003996 + 0.001 = 0.004996;
  //      m̂ = 0.08/0.19, v̂ = 0.004996/0.001999; θ2 = θ1 − 0.1·m̂/(√v̂ + 1e-8)
  //        = 0.9000000005 − 0.0266337037975… = 0.8733662967024…
  bfa::AdamOptions o;
  o.learning_rate = 0.1;
  bfa::Adam<double> adam(o);
  VectorXd theta(1), g(1);
  theta << 1.0;
  g << 2.0;
  adam.step(theta, g);
  EXPECT_NEAR(theta[0], 0.9000000005, 1e-15);
  g << -1.0;
  adam.step(theta, g);
  EXPECT_NEAR(theta[0], 0.8733662967024315, 1e-14);
  EXPECT_EQ(adam.steps(), 2);
}

TEST(Adam, WeightDecayBothForms) {
  bfa::AdamOptions o;
  o.learning_rate = 0.1;
  o.weight_decay = 0.5;
  VectorXd g(1);
  {
    // L2 (torch.optim.Adam): g ← g + 0.5·θ. t=1: g = 2.5, θ1 = 1 − 0.1·2.5/(2.5 + 1e-8).
    // t=2: g = −1 + 0.5·θ1 = −0.5499999998; m = 0.225 − 0.055 = 0.17,
    //      v = 0.999·0.00625 + 0.001·0.3025 = 0.00654625 → θ2 = 0.85055693122822…
    bfa::Adam<double> adam(o);
    VectorXd theta = VectorXd::Ones(1);
    g << 2.0;
    adam.step(theta, g);
    EXPECT_NEAR(theta[0], 0.9000000004, 1e-15);
    g << -1.0;
    adam.step(theta, g);
    EXPECT_NEAR(theta[0], 0.8505569312282295, 1e-14);
  }
  {
    // Decoupled (torch.optim.AdamW): θ ← θ − 0.1·0.5·θ, then the plain Adam step.
    o.decoupled_weight_decay = true;
    bfa::Adam<double> adam(o);
    VectorXd theta = VectorXd::Ones(1);
    g << 2.0;
    adam.step(theta, g);
    EXPECT_NEAR(theta[0], 0.95 - 0.0999999995, 1e-15);
    g << -1.0;
    adam.step(theta, g);
    EXPECT_NEAR(theta[0], 0.7808662966774315, 1e-14);
  }
}

TEST(Adam, StepsEveryHeadParameterAndRefusesOtherShapes) {
  Heads<double> heads = Heads<double>::random(4, 2, 4, {3}, {5}, Activation::relu, 31);
  const Heads<double> before = heads;
  bfa::HeadsGradient<double> g = bfa::HeadsGradient<double>::zeros_like(heads);
  for (auto* part : {&g.intra, &g.inter})
    for (auto& l : *part) {
      l.weight.setConstant(1.0);
      l.bias.setConstant(-1.0);
    }
  bfa::AdamOptions o;
  o.learning_rate = 0.01;
  bfa::Adam<double> adam(o);
  adam.step(heads, g);
  // First step of Adam moves every parameter by lr·sign(g) (up to eps).
  for (auto [a, b] :
       {std::pair{&heads.intra, &before.intra}, std::pair{&heads.inter, &before.inter}})
    for (Index k = 0; k < a->depth(); ++k) {
      EXPECT_NEAR((a->layer(k).weight - b->layer(k).weight).maxCoeff(), -0.01, 1e-9);
      EXPECT_NEAR((a->layer(k).weight - b->layer(k).weight).minCoeff(), -0.01, 1e-9);
      EXPECT_NEAR((a->layer(k).bias - b->layer(k).bias).minCoeff(), 0.01, 1e-9);
    }
  const Heads<double> after_one = heads;
  g.inter.pop_back();
  EXPECT_THROW(adam.step(heads, g), bfa::InvalidArgument);
  EXPECT_TRUE(same_weights(heads, after_one));  // nothing changed
  EXPECT_EQ(adam.steps(), 1);
}

// ------------------------------------------------------------------------------------
// fit on a synthetic learnable task
// ------------------------------------------------------------------------------------

// D = 16, three 4×4 views. Tokens are Gaussian noise (σ = 0.5); a relevant token adds a
// fixed signature direction (length 2.5, 5σ). View 0 (the "head camera") always holds a 2×2
// relevant patch; views 1 and 2 hold one with probability 1/2, and a view's label is 1
// exactly when it holds one (so the mean summary carries the view label).
Dataset<double> make_task(std::uint64_t seed, Index count, bool with_cls) {
  constexpr Index kD = 16;
  Dataset<double> data;
  data.layout = ViewLayout::uniform(3, 4, 4);
  Rng sig(12345);  // the signature is shared by every data set
  VectorXd u(kD);
  for (Index i = 0; i < kD; ++i) u[i] = sig.normal();
  u *= 2.5 / u.norm();
  Rng rng(seed);
  for (Index e = 0; e < count; ++e) {
    Example<double> ex;
    ex.tokens.resize(48, kD);
    for (Index i = 0; i < ex.tokens.size(); ++i) ex.tokens.data()[i] = 0.5 * rng.normal();
    ex.intra_labels = VectorXd::Zero(48);
    ex.inter_labels = VectorXd::Zero(3);
    for (Index v = 0; v < 3; ++v) {
      if (v > 0 && rng.uniform() < 0.5) continue;
      ex.inter_labels[v] = 1.0;
      const Index r0 = Index(rng.uniform() * 3), c0 = Index(rng.uniform() * 3);
      for (Index r = r0; r < r0 + 2; ++r)
        for (Index c = c0; c < c0 + 2; ++c) {
          const Index g = data.layout.global(v, r, c);
          ex.tokens.row(g) += u.transpose();
          ex.intra_labels[g] = 1.0;
        }
    }
    if (with_cls) {
      ex.cls.resize(3, kD);
      bfa::mean_summaries(data.layout, ex.tokens.data(), kD, kD, ex.cls.data());
    }
    data.examples.push_back(std::move(ex));
  }
  return data;
}

bfa::TrainOptions task_options() {
  bfa::TrainOptions o;
  o.epochs = 25;
  o.batch_size = 8;
  o.learning_rate = 1e-2;
  o.seed = 7;
  return o;
}

TEST(Fit, LearnsTheSyntheticTask) {
  const Dataset<double> train = make_task(1, 64, false);
  const Dataset<double> heldout = make_task(2, 32, false);
  Heads<double> heads = Heads<double>::random(16, 3, 16, {8}, {8}, Activation::gelu, 5);
  const bfa::EvalMetrics start = bfa::evaluate(heads, heldout);
  std::vector<Index> seen;
  const auto history = bfa::fit(heads, train, task_options(), &heldout,
                                [&](const bfa::EpochReport& r) { seen.push_back(r.epoch); });
  ASSERT_EQ(history.size(), 25u);
  ASSERT_EQ(seen.size(), 25u);
  EXPECT_EQ(seen.front(), 1);
  EXPECT_EQ(seen.back(), 25);
  EXPECT_EQ(history.back().steps, 25 * 8);
  char text[160];
  std::snprintf(
      text, sizeof text,
      "train L_aux %.4f -> %.4f; held-out recall %.3f precision %.3f top-k %.3f views %.3f",
      history.front().train_loss, history.back().train_loss, history.back().heldout->token_recall,
      history.back().heldout->token_precision, history.back().heldout->topk_recall,
      history.back().heldout->view_accuracy);
  RecordProperty("curve", text);
  // Measured (double, Debug and Release alike): L_aux 3.149 -> 0.070; held-out recall
  // 0.971, precision 0.983, top-k 0.992, views 0.990. The loss falls tenfold at least,
  // and the held-out set is learnt.
  EXPECT_LT(history.back().train_loss, history.front().train_loss / 10);
  const bfa::EvalMetrics& end = *history.back().heldout;
  EXPECT_GE(end.token_recall, 0.9);
  EXPECT_GE(end.token_precision, 0.9);
  EXPECT_GE(end.topk_recall, 0.95);
  EXPECT_GE(end.view_accuracy, 0.9);
  EXPECT_LT(end.intra_loss, start.intra_loss / 5);
  // The random start is far from it, so the thresholds above mean something.
  EXPECT_LT(start.topk_recall, 0.6);
  // Evaluation after fit agrees with the last report.
  EXPECT_DOUBLE_EQ(bfa::evaluate(heads, heldout).intra_loss, end.intra_loss);
}

TEST(Fit, LearnsWithClsRowsInFloat) {
  const Dataset<double> td = make_task(3, 48, true);
  Dataset<float> train;
  train.layout = td.layout;
  for (const auto& e : td.examples)
    train.examples.push_back({e.tokens.cast<float>(), e.cls.cast<float>(),
                              e.intra_labels.cast<float>(), e.inter_labels.cast<float>()});
  Heads<float> heads = Heads<float>::random(16, 3, 16, {8}, {8}, Activation::silu, 6);
  bfa::TrainOptions o = task_options();
  o.epochs = 15;
  const auto history = bfa::fit(heads, train, o);
  EXPECT_LT(history.back().train_loss, history.front().train_loss / 3);
  EXPECT_FALSE(history.back().heldout.has_value());
  EXPECT_GE(bfa::evaluate(heads, train).topk_recall, 0.9);
}

TEST(Fit, DeterministicPerSeed) {
  const Dataset<double> train = make_task(4, 24, false);
  const Heads<double> start = Heads<double>::random(16, 3, 16, {6}, {6}, Activation::relu, 8);
  bfa::TrainOptions o = task_options();
  o.epochs = 3;
  o.batch_size = 5;  // a ragged last batch
  Heads<double> a = start, b = start, c = start;
  const auto ha = bfa::fit(a, train, o);
  const auto hb = bfa::fit(b, train, o);
  o.seed = 8;
  bfa::fit(c, train, o);
  EXPECT_TRUE(same_weights(a, b));
  ASSERT_EQ(ha.size(), hb.size());
  for (std::size_t i = 0; i < ha.size(); ++i) EXPECT_EQ(ha[i].train_loss, hb[i].train_loss);
  EXPECT_FALSE(same_weights(a, c));
  EXPECT_FALSE(same_weights(a, start));
  // Without shuffling the seed plays no part.
  o.shuffle = false;
  Heads<double> d = start, e = start;
  bfa::fit(d, train, o);
  o.seed = 7;
  bfa::fit(e, train, o);
  EXPECT_TRUE(same_weights(d, e));
}

TEST(Fit, ValidatesBeforeTraining) {
  Dataset<double> train = make_task(5, 4, false);
  Heads<double> heads = Heads<double>::random(16, 3, 16, {6}, {6}, Activation::gelu, 9);
  const Heads<double> start = heads;
  const auto message = [&](const Dataset<double>& data, const bfa::TrainOptions& o) {
    try {
      Heads<double> h = heads;
      bfa::fit(h, data, o);
    } catch (const bfa::InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  const bfa::TrainOptions o = task_options();
  Dataset<double> bad = train;
  bad.examples[3].tokens.conservativeResize(47, 16);
  EXPECT_EQ(message(bad, o), "example 3 has 47 token rows but the layout has N=48");
  bad = train;
  bad.examples[1].inter_labels.resize(2);
  EXPECT_EQ(message(bad, o), "example 1 has 2 inter labels but the layout has V=3");
  bad = train;
  bad.examples[2].cls = RowMatrixXd::Zero(3, 16);
  EXPECT_EQ(message(bad, o),
            "example 2 has 3 CLS rows but example 0 has 0 (every example has CLS rows, or none "
            "has)");
  bad = train;
  bad.examples[0].tokens(5, 5) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(message(bad, o), "example 0 has a non-finite token value");
  bad.examples.clear();
  EXPECT_EQ(message(bad, o), "the data set has no example");
  bfa::TrainOptions zero_batch = o;
  zero_batch.batch_size = 0;
  EXPECT_EQ(message(train, zero_batch), "batch_size=0 must be >= 1");
  bfa::TrainOptions bad_lr = o;
  bad_lr.learning_rate = -1;
  EXPECT_EQ(message(train, bad_lr), "learning_rate=-1 must be finite and > 0");
  // A held-out set that does not fit the heads is refused before any step.
  Dataset<double> other = make_task(6, 2, false);
  other.examples[1].tokens.conservativeResize(48, 15);
  EXPECT_THROW(bfa::fit(heads, train, o, &other), bfa::InvalidArgument);
  EXPECT_TRUE(same_weights(heads, start));
}

// Early stopping, by hand: with min_delta far above any loss only epoch 1 improves, so
// patience 2 stops after epoch 3 (epochs 2 and 3 did not improve), and keep_best puts
// back the weights after epoch 1: those of a one-epoch fit from the same start.
TEST(Fit, EarlyStoppingByHand) {
  const Dataset<double> train = make_task(11, 24, false);
  const Dataset<double> heldout = make_task(12, 8, false);
  const Heads<double> start = Heads<double>::random(16, 3, 16, {6}, {6}, Activation::gelu, 3);
  bfa::TrainOptions o = task_options();
  o.epochs = 10;
  o.patience = 2;
  o.min_delta = 1e9;
  Heads<double> stopped = start;
  std::vector<Index> seen;
  const auto h = bfa::fit(stopped, train, o, &heldout,
                          [&](const bfa::EpochReport& r) { seen.push_back(r.epoch); });
  ASSERT_EQ(h.size(), 3u);
  EXPECT_EQ(seen, (std::vector<Index>{1, 2, 3}));
  for (const auto& r : h) EXPECT_EQ(r.best_epoch, 1);
  EXPECT_EQ(h[0].epochs_without_improvement, 0);
  EXPECT_EQ(h[1].epochs_without_improvement, 1);
  EXPECT_EQ(h[2].epochs_without_improvement, 2);
  // Without keep_best the heads are the third epoch's: as a plain 3-epoch fit.
  bfa::TrainOptions plain = task_options();
  plain.epochs = 3;
  Heads<double> three = start;
  bfa::fit(three, train, plain, &heldout);
  EXPECT_TRUE(same_weights(stopped, three));
  // keep_best: the first epoch's weights.
  o.keep_best = true;
  Heads<double> best = start;
  ASSERT_EQ(bfa::fit(best, train, o, &heldout).size(), 3u);
  plain.epochs = 1;
  Heads<double> one = start;
  bfa::fit(one, train, plain, &heldout);
  EXPECT_TRUE(same_weights(best, one));
  EXPECT_FALSE(same_weights(best, three));
}

// Against an oracle on the reports of a full run: the best epoch is the earliest argmin
// of the held-out loss so far, the stale count the epochs since, and patience P stops at
// the first epoch that is P epochs past its best; the weights are those of a plain fit of
// that many epochs, and keep_best gives those of a plain fit of best_epoch epochs.
TEST(Fit, EarlyStoppingFollowsTheHeldOutLoss) {
  // Six training examples and a wide head: it overfits, so the held-out loss turns up.
  const Dataset<double> train = make_task(13, 6, false);
  const Dataset<double> heldout = make_task(14, 16, false);
  const Heads<double> start = Heads<double>::random(16, 3, 16, {32}, {16}, Activation::gelu, 4);
  bfa::TrainOptions o = task_options();
  o.epochs = 30;
  o.batch_size = 2;
  o.learning_rate = 5e-2;
  Heads<double> full = start;
  const auto all = bfa::fit(full, train, o, &heldout);
  ASSERT_EQ(all.size(), 30u);
  std::string curve;
  for (const auto& r : all) curve += std::to_string(r.heldout->aux_loss).substr(0, 6) + " ";
  RecordProperty("heldout_curve", curve);
  Index best = 0;
  double best_loss = 0;
  for (const auto& r : all) {
    if (best == 0 || r.heldout->aux_loss < best_loss)
      best = r.epoch, best_loss = r.heldout->aux_loss;
    EXPECT_EQ(r.best_epoch, best) << "epoch " << r.epoch;
    EXPECT_EQ(r.epochs_without_improvement, r.epoch - best) << "epoch " << r.epoch;
  }
  for (const Index patience : {1, 2, 3}) {
    Index stop = o.epochs;
    for (const auto& r : all)
      if (r.epochs_without_improvement >= patience) {
        stop = r.epoch;
        break;
      }
    // The case is exercised: training stops before the end, past its best epoch.
    EXPECT_LT(stop, o.epochs) << "patience " << patience << ", held-out losses " << curve;
    EXPECT_LT(all[std::size_t(stop - 1)].best_epoch, stop);
    bfa::TrainOptions p = o;
    p.patience = patience;
    Heads<double> h = start;
    const auto hist = bfa::fit(h, train, p, &heldout);
    ASSERT_EQ(Index(hist.size()), stop) << "patience " << patience;
    bfa::TrainOptions plain = o;
    plain.epochs = stop;
    Heads<double> ref = start;
    bfa::fit(ref, train, plain, &heldout);
    EXPECT_TRUE(same_weights(h, ref)) << "patience " << patience;
    p.keep_best = true;
    Heads<double> kb = start;
    bfa::fit(kb, train, p, &heldout);
    plain.epochs = all[std::size_t(stop - 1)].best_epoch;
    Heads<double> ref_best = start;
    bfa::fit(ref_best, train, plain, &heldout);
    EXPECT_TRUE(same_weights(kb, ref_best)) << "patience " << patience;
  }
  RecordProperty("best_epoch", std::to_string(best));
}

TEST(Fit, EarlyStoppingOptionsAreChecked) {
  const Dataset<double> train = make_task(15, 4, false);
  Heads<double> heads = Heads<double>::random(16, 3, 16, {6}, {6}, Activation::gelu, 9);
  const Heads<double> start = heads;
  const auto message = [&](const bfa::TrainOptions& o) {
    try {
      bfa::fit(heads, train, o);
    } catch (const bfa::InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  bfa::TrainOptions o = task_options();
  o.patience = -1;
  EXPECT_EQ(message(o), "patience=-1 must be >= 0 (0: no early stopping)");
  o.patience = 0;
  o.min_delta = -0.5;
  EXPECT_EQ(message(o), "min_delta=-0.5 must be a finite number >= 0");
  o.min_delta = 0;
  o.patience = 3;
  EXPECT_EQ(message(o),
            "patience=3 and keep_best=false judge epochs by the held-out loss, but no held-out "
            "set was given");
  o.patience = 0;
  o.keep_best = true;
  EXPECT_NE(message(o).find("no held-out set was given"), std::string::npos);
  EXPECT_TRUE(same_weights(heads, start));
}

TEST(Evaluate, CountsByHand) {
  // One layer with zero weights: the intra logit is the bias for every token, so the
  // scores are all equal and the top-k tie rule picks the smallest indices.
  Dataset<double> data;
  data.layout = ViewLayout{{1, 4}, {1, 2}};  // N = 6, V = 2
  Example<double> e;
  e.tokens = Rng(40).matrix(6, 3, 1.0);
  e.intra_labels.resize(6);
  e.intra_labels << 0, 1, 1, 0, 0, 0.75;  // 3 relevant (0.75 counts)
  e.inter_labels.resize(2);
  e.inter_labels << 1, 0;
  data.examples.push_back(e);
  Heads<double> heads = Heads<double>::random(3, 2, 3, {}, {}, Activation::relu, 41);
  heads.intra.layer(0).weight.setZero();
  heads.intra.layer(0).bias << 0.5;  // every token predicted relevant
  heads.inter.layer(0).weight.setZero();
  heads.inter.layer(0).bias << 1.0, 1.0;  // both views predicted relevant
  const bfa::EvalMetrics m = bfa::evaluate(heads, data);
  EXPECT_EQ(m.examples, 1);
  EXPECT_DOUBLE_EQ(m.token_recall, 1.0);
  EXPECT_DOUBLE_EQ(m.token_precision, 0.5);
  EXPECT_DOUBLE_EQ(m.topk_recall, 2.0 / 3.0);  // top-3 by index: 0, 1, 2 → two relevant
  EXPECT_DOUBLE_EQ(m.view_accuracy, 0.5);
  double intra = 0;
  for (Index i = 0; i < 6; ++i) intra += bfa::bce_with_logits(0.5, e.intra_labels[i]);
  EXPECT_NEAR(m.intra_loss, intra, 1e-14);
  heads.intra.layer(0).bias << -0.5;  // nothing predicted relevant
  const bfa::EvalMetrics none = bfa::evaluate(heads, data);
  EXPECT_DOUBLE_EQ(none.token_recall, 0.0);
  EXPECT_DOUBLE_EQ(none.token_precision, 1.0);  // 0/0: no false positive was possible
}

}  // namespace
