// Runs the `bfa` executable as a user would and checks SPEC §10: JSON on stdout, exit 0;
// one line on stderr and exit 2 for usage errors, 1 for everything else.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <random>

#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "cli_util.hpp"
#include "oracle.hpp"

namespace bfa {
namespace {

std::string fixture(const std::string& name) {
  return std::string(BFA_TEST_DATA_DIR) + "/torch/" + name;
}

TEST(Cli, PruneKeepsWhatThePyTorchReferenceKeeps) {
  for (const char* act : {"gelu", "relu"}) {
    const CliRun r =
        bfa_cli("prune --weights " + fixture(std::string("heads_") + act + ".safetensors") +
                " --tokens " + fixture(std::string("tokens_") + act + ".safetensors"));
    ASSERT_EQ(r.status, 0) << r.err;
    const auto j = nlohmann::json::parse(r.out);
    const RowMatrixXd kept =
        io::SafetensorsFile::load(fixture(std::string("expected_") + act + ".safetensors"))
            .matrix<double>("kept");
    ASSERT_EQ(j["K"].get<Index>(), kept.rows());
    for (Index i = 0; i < kept.rows(); ++i)
      EXPECT_EQ(j["kept"][std::size_t(i)].get<Index>(), Index(kept(i, 0)));
    EXPECT_EQ(j["refined"].size(), 3u);
    EXPECT_EQ(j["intra"][1].size(), 15u);
    EXPECT_EQ(j["replaced_nonfinite"].get<int>(), 0);
  }
}

TEST(Cli, SelectAgreesWithTheOracleIncludingTiesWithoutSaw) {
  std::mt19937_64 rng(99);
  for (int trial = 0; trial < 6; ++trial) {
    const ViewLayout layout{{3, 4}, {2, 5}, {4, 4}};
    auto intra = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    for (double& x : intra) x = std::floor(x * 3) / 3;  // many ties
    const auto inter = oracle::uniform(rng, 3);
    std::vector<float> fi(intra.begin(), intra.end()), fe(inter.begin(), inter.end());
    const std::string path = tmp("scores.safetensors");
    io::save_scores(path, layout, fi.data(), fe.data());
    const bool saw = trial % 2;
    const CliRun r =
        bfa_cli("select --scores " + path + " --alpha 0.25 --beta 0.4" + (saw ? "" : " --no-saw"));
    ASSERT_EQ(r.status, 0) << r.err;
    const auto j = nlohmann::json::parse(r.out);
    const std::vector<double> di(fi.begin(), fi.end()), de(fe.begin(), fe.end());
    const auto want = oracle::select(layout, di, de, {0.25}, 0.4, saw);
    EXPECT_EQ(j["kept"].get<std::vector<Index>>(), want.kept) << "trial " << trial;
    EXPECT_EQ(j["kept_per_view"].get<std::vector<Index>>(), want.kept_per_view);
  }
}

TEST(Cli, ErrorsAreOneLineWithExitTwoForUsageAndOneOtherwise) {
  auto one_line = [](const CliRun& r) {
    EXPECT_TRUE(r.out.empty()) << r.out;
    ASSERT_FALSE(r.err.empty());
    EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << r.err;
  };
  CliRun r = bfa_cli("");
  EXPECT_EQ(r.status, 2);
  one_line(r);
  r = bfa_cli("select");
  EXPECT_EQ(r.status, 2);
  one_line(r);
  r = bfa_cli("select --scores x --norm l2");
  EXPECT_EQ(r.status, 2);
  one_line(r);
  r = bfa_cli("select --scores " + fixture("heads_gelu.safetensors") + " --alpha 0.1,zz");
  EXPECT_EQ(r.status, 2);
  one_line(r);
  r = bfa_cli("select --scores /nonexistent/file.safetensors");
  EXPECT_EQ(r.status, 1);
  one_line(r);
  r = bfa_cli("select --scores " + fixture("heads_gelu.safetensors"));  // not a score file
  EXPECT_EQ(r.status, 1);
  one_line(r);
  EXPECT_NE(r.err.find("has no tensor 'intra.0'"), std::string::npos) << r.err;
  r = bfa_cli("prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
              fixture("tokens_relu.safetensors"));  // relu tokens carry CLS of D_c = 8
  EXPECT_EQ(r.status, 1);
  one_line(r);
  r = bfa_cli("prune --beta 1 --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
              fixture("tokens_gelu.safetensors"));
  EXPECT_EQ(r.status, 1);
  one_line(r);
  EXPECT_NE(r.err.find("beta=1 is outside [0, 1)"), std::string::npos) << r.err;
}

TEST(Cli, StrategiesRunByName) {
  const std::string heads = fixture("heads_gelu.safetensors"),
                    tokens = fixture("tokens_gelu.safetensors");
  CliRun r = bfa_cli("prune --strategy flat --weights " + heads + " --tokens " + tokens);
  ASSERT_EQ(r.status, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["strategy"], "flat");
  EXPECT_EQ(j["K"].get<int>(), 17);  // the same budget as bfapp
  r = bfa_cli("prune --strategy pool --weights " + heads + " --tokens " + tokens);
  ASSERT_EQ(r.status, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["output"], "pooled_rows");
  EXPECT_TRUE(j["kept"].empty());
  EXPECT_LE(j["K"].get<int>(), 17);
  r = bfa_cli("prune --strategy adaptive_ratio --weights " + heads + " --tokens " + tokens);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_TRUE(nlohmann::json::parse(r.out)["adaptive"].get<bool>());
  // Selection from scores alone cannot run a strategy that reads tokens: a usage error.
  const ViewLayout layout{{2, 2}};
  const std::vector<float> intra{0.1f, 0.9f, 0.4f, 0.6f}, inter{1.0f};
  io::save_scores(tmp("s4.safetensors"), layout, intra.data(), inter.data());
  r = bfa_cli("select --strategy dart --scores " + tmp("s4.safetensors"));
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("reads token rows"), std::string::npos) << r.err;
  r = bfa_cli("select --strategy nope --scores " + tmp("s4.safetensors"));
  EXPECT_EQ(r.status, 2);
}

TEST(Cli, HelpAndInspect) {
  CliRun r = bfa_cli("--help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("select"), std::string::npos);
  r = bfa_cli("prune --help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("--weights"), std::string::npos);
  r = bfa_cli("inspect " + fixture("heads_relu.safetensors"));
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("intra.2.weight  F32   [1, 24]"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("activation = relu"), std::string::npos);
  r = bfa_cli("inspect --json " + fixture("tokens_relu.safetensors"));
  EXPECT_EQ(r.status, 0);
  EXPECT_EQ(nlohmann::json::parse(r.out)["tensors"][0]["dtype"], "BF16");
}

}  // namespace
}  // namespace bfa
