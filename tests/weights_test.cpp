#include "bfa/io/weights.hpp"

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>

#include "bfa/io/tokens.hpp"
#include "bfa/pruner.hpp"

namespace bfa {
namespace {

std::string tmp(const std::string& name) {
  const char* dir = std::getenv("BFA_TEST_TMP");
  std::filesystem::path p = dir ? dir : ::testing::TempDir();
  std::filesystem::create_directories(p);
  return (p / name).string();
}

std::string fixture(const std::string& name) {
  return std::string(BFA_TEST_DATA_DIR) + "/torch/" + name;
}

void expect_format_error(const io::SafetensorsWriter& w, const char* text,
                         const io::HeadsExpectation& e = {}) {
  try {
    io::load_heads<float>(io::SafetensorsFile::from_memory(w.to_bytes(), "h.safetensors"), e);
    ADD_FAILURE() << "no exception for " << text;
  } catch (const FormatError& err) {
    EXPECT_NE(std::string(err.what()).find(text), std::string::npos) << err.what();
  }
}

TEST(Weights, RoundTripKeepsEveryValueAndTheActivation) {
  for (io::Dtype dt : {io::Dtype::F32, io::Dtype::F64}) {
    const auto h = Heads<double>::random(9, 3, 9, {7, 5}, {4}, Activation::silu, 12);
    const std::string path = tmp("heads_roundtrip.safetensors");
    io::save_heads(path, h, dt);
    const auto back = io::load_heads<double>(path);
    EXPECT_EQ(back.intra.activation(), Activation::silu);
    ASSERT_EQ(back.intra.depth(), 3);
    ASSERT_EQ(back.inter.depth(), 2);
    for (Index k = 0; k < 3; ++k) {
      const double tol = dt == io::Dtype::F32 ? 1e-7 : 0.0;
      EXPECT_LE((back.intra.layer(k).weight - h.intra.layer(k).weight).cwiseAbs().maxCoeff(), tol);
      EXPECT_LE((back.intra.layer(k).bias - h.intra.layer(k).bias).cwiseAbs().maxCoeff(), tol);
    }
  }
  // Sequential indices: Linear layers at 0, 2, 4.
  io::SafetensorsWriter w;
  io::add_heads(w, Heads<float>::random(4, 2, 4, {3}, {}, Activation::gelu, 1), io::Dtype::F32);
  const auto f = io::SafetensorsFile::from_memory(w.to_bytes());
  EXPECT_NE(f.find("intra.2.weight"), nullptr);
  EXPECT_NE(f.find("inter.0.bias"), nullptr);
  EXPECT_EQ(f.metadata().at("activation"), "gelu");
}

TEST(Weights, ChecksTheChainAndNamesTensorAndShape) {
  const float z[64] = {};
  {
    io::SafetensorsWriter w;  // intra.2 reads 5 but intra.0 gives 4
    w.add_matrix("intra.0.weight", z, {4, 3});
    w.add_matrix("intra.0.bias", z, {4});
    w.add_matrix("intra.2.weight", z, {1, 5});
    w.add_matrix("inter.0.weight", z, {2, 6});
    expect_format_error(w,
                        "h.safetensors: tensor 'intra.2.weight' has shape [1, 5] but "
                        "intra.0.weight has 4 outputs, so it must be [1, 4]");
  }
  {
    io::SafetensorsWriter w;  // intra ends in 2 outputs
    w.add_matrix("intra.0.weight", z, {2, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    expect_format_error(w,
                        "tensor 'intra.0.weight' has 2 outputs but the intra head must end in 1");
  }
  {
    io::SafetensorsWriter w;  // inter ends in 2 outputs but V = 3 expected
    w.add_matrix("intra.0.weight", z, {1, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    io::HeadsExpectation e;
    e.num_views = 3;
    expect_format_error(
        w, "tensor 'inter.0.weight' has 2 outputs but the inter head must end in V=3", e);
  }
  {
    io::SafetensorsWriter w;  // bias of the wrong length
    w.add_matrix("intra.0.weight", z, {1, 3});
    w.add_matrix("intra.0.bias", z, {2});
    w.add_matrix("inter.0.weight", z, {2, 6});
    expect_format_error(w, "tensor 'intra.0.bias' has shape [2] but must be [1]");
  }
  {
    io::SafetensorsWriter w;  // a malformed name under the prefix
    w.add_matrix("intra.first.weight", z, {1, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    expect_format_error(w, "tensor 'intra.first.weight' is not of the form intra.{k}.weight");
  }
  {
    io::SafetensorsWriter w;  // NaN weights are refused at load
    float bad[3] = {0, std::nanf(""), 0};
    w.add_matrix("intra.0.weight", bad, {1, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    expect_format_error(w, "tensor 'intra.0.weight' holds a NaN or Inf");
  }
  {
    io::SafetensorsWriter w;  // unknown activation
    w.add_matrix("intra.0.weight", z, {1, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    w.set_metadata("activation", "tanh");
    expect_format_error(w, "metadata activation: activation 'tanh' is unknown");
  }
  {
    io::SafetensorsWriter w;  // no inter head at all
    w.add_matrix("intra.0.weight", z, {1, 3});
    expect_format_error(w, "has no inter.{k}.weight tensor");
  }
  {
    io::SafetensorsWriter w;  // D expectation
    w.add_matrix("intra.0.weight", z, {1, 3});
    w.add_matrix("inter.0.weight", z, {2, 6});
    io::HeadsExpectation e;
    e.token_dim = 4;
    expect_format_error(w, "the intra head reads D=3 but the tokens have D=4", e);
  }
}

TEST(Weights, OtherTensorsOfAStateDictAreIgnoredAndMissingBiasIsZero) {
  const float w3[3] = {1, 2, 3}, w6[12] = {1};
  io::SafetensorsWriter w;
  w.add_matrix("policy.layer.weight", w6, {12});
  w.add_matrix("intra.0.weight", w3, {1, 3});
  w.add_matrix("inter.0.weight", w6, {2, 6});
  const auto h = io::load_heads<float>(io::SafetensorsFile::from_memory(w.to_bytes()));
  EXPECT_EQ(h.intra.layer(0).bias.size(), 1);
  EXPECT_EQ(h.intra.layer(0).bias[0], 0.0f);
  EXPECT_EQ(h.num_views(), 2);
  EXPECT_EQ(h.summary_dim(), 3);
}

TEST(Tokens, RoundTripAndShapeErrors) {
  const ViewLayout layout{{2, 3}, {1, 4}};
  const RowMatrixXf t = RowMatrixXf::Random(10, 5), cls = RowMatrixXf::Random(2, 7);
  io::save_tokens(tmp("tok.safetensors"), layout, t, &cls);
  const auto back = io::load_tokens<float>(tmp("tok.safetensors"));
  EXPECT_TRUE(back.layout == layout);
  EXPECT_EQ(back.tokens, t);
  EXPECT_EQ(back.cls, cls);
  const std::vector<float> intra(10, 0.5f), inter{0.2f, 0.8f};
  io::save_scores(tmp("sc.safetensors"), layout, intra.data(), inter.data());
  const auto s = io::load_scores<float>(tmp("sc.safetensors"));
  EXPECT_EQ(s.intra, intra);
  EXPECT_EQ(s.inter, inter);
  io::SafetensorsWriter w;
  w.add_matrix("tokens.0", t.data(), {2, 3, 5});
  w.add_matrix("tokens.1", t.data(), {1, 4, 4});
  try {
    io::load_tokens<float>(io::SafetensorsFile::from_memory(w.to_bytes(), "t.safetensors"));
    FAIL();
  } catch (const FormatError& e) {
    EXPECT_STREQ(e.what(), "t.safetensors: tensor 'tokens.1' has D=4 but tokens.0 has D=5");
  }
}

// Heads built and run in PyTorch (tests/data/torch/make_fixtures.py): bfa loads them and
// must score within 1e-5 of torch's forward and keep the same tokens.
TEST(TorchInterop, ScoresAndKeptIndicesMatchPyTorch) {
  for (const char* act : {"gelu", "gelu_tanh", "relu", "silu"}) {
    SCOPED_TRACE(act);
    const auto tok = io::load_tokens<float>(fixture(std::string("tokens_") + act + ".safetensors"));
    const auto expected =
        io::SafetensorsFile::load(fixture(std::string("expected_") + act + ".safetensors"));
    const RowMatrixXd want_intra = expected.matrix<double>("intra");
    const RowMatrixXd want_inter = expected.matrix<double>("inter");
    const RowMatrixXd want_kept = expected.matrix<double>("kept");
    const std::string heads_path = fixture(std::string("heads_") + act + ".safetensors");
    EXPECT_EQ(io::load_heads<float>(heads_path).intra.activation(), parse_activation(act));
    // float pipeline: scores within 1e-5.
    Pruner<float> pf(io::load_heads<float>(heads_path), tok.layout);
    const Selection& sf = tok.cls.size() ? pf.select(token_map(tok.tokens), token_map(tok.cls))
                                         : pf.select(token_map(tok.tokens));
    ASSERT_EQ(Index(sf.intra.size()), want_intra.rows());
    for (Index i = 0; i < want_intra.rows(); ++i)
      EXPECT_NEAR(sf.intra[std::size_t(i)], want_intra(i, 0), 1e-5);
    for (Index v = 0; v < 3; ++v) EXPECT_NEAR(sf.inter[std::size_t(v)], want_inter(v, 0), 1e-5);
    // double pipeline (what the CLI runs): the same kept indices.
    const auto tokd =
        io::load_tokens<double>(fixture(std::string("tokens_") + act + ".safetensors"));
    Pruner<double> pd(io::load_heads<double>(heads_path), tokd.layout);
    const auto& sd = tokd.cls.size() ? pd.select(token_map(tokd.tokens), token_map(tokd.cls))
                                     : pd.select(token_map(tokd.tokens));
    std::vector<Index> want;
    for (Index i = 0; i < want_kept.rows(); ++i) want.push_back(Index(want_kept(i, 0)));
    EXPECT_EQ(sd.kept, want);
    EXPECT_EQ(sf.kept, want);
  }
}

}  // namespace
}  // namespace bfa
