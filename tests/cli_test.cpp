// Runs the `bfa` executable as a user would and checks docs/cli.md: JSON on stdout, exit 0;
// one line on stderr and exit 2 for usage errors, 1 for everything else.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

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

TEST(Cli, PruneInReducedHeadPrecision) {
  // --precision bf16 / int8: the float pruner with reduced-precision head GEMMs; the
  // fixture's kept tokens stay within the documented bound of the fp32 (double) prune's,
  // and an unknown precision is a usage error.
  const std::string args = " --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
                           fixture("tokens_gelu.safetensors");
  const CliRun ref = bfa_cli("prune" + args);
  ASSERT_EQ(ref.status, 0) << ref.err;
  const auto want = nlohmann::json::parse(ref.out)["kept"].get<std::vector<Index>>();
  EXPECT_FALSE(nlohmann::json::parse(ref.out).contains("head_precision"));
  // Without --force-precision a precision this CPU runs slower than fp32 falls back
  // (head_precision_run says so; the child sees this process's BFA_ISA).
  for (const char* p : {"bf16", "int8"})
    for (const char* force : {"", " --force-precision"}) {
      const CliRun r = bfa_cli(std::string("prune --precision ") + p + force + args);
      ASSERT_EQ(r.status, 0) << r.err;
      const auto j = nlohmann::json::parse(r.out);
      EXPECT_EQ(j["head_precision"].get<std::string>(), p);
      const HeadPrecision runs = running_head_precision(parse_head_precision(p), *force != '\0');
      EXPECT_EQ(j["head_precision_run"].get<std::string>(), to_string(runs)) << p << force;
      const auto got = j["kept"].get<std::vector<Index>>();
      ASSERT_EQ(got.size(), want.size());
      std::size_t same = 0;
      for (Index g : got) same += std::count(want.begin(), want.end(), g);
      EXPECT_GE(same + 3, want.size()) << p << force;
    }
  const CliRun bad = bfa_cli("prune --precision fp16" + args);
  EXPECT_EQ(bad.status, 2);
  EXPECT_NE(bad.err.find("fp16"), std::string::npos) << bad.err;
  // --rescore-fraction (PrunerOptions::rescore_fraction): reported where the reduced
  // precision runs; a value outside [0, 1] is a usage error, also for fp32.
  for (const char* f : {"0", "0.25"}) {
    const CliRun r = bfa_cli(
        std::string("prune --precision int8 --force-precision --rescore-fraction ") + f + args);
    ASSERT_EQ(r.status, 0) << r.err;
    EXPECT_EQ(nlohmann::json::parse(r.out)["rescore_fraction"].get<double>(), std::atof(f));
  }
  for (const char* p : {"int8", "fp32"}) {
    const CliRun r =
        bfa_cli(std::string("prune --precision ") + p + " --rescore-fraction 1.5" + args);
    EXPECT_EQ(r.status, 2) << p << r.err;
    EXPECT_NE(r.err.find("--rescore-fraction"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("1.5"), std::string::npos) << r.err;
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
  EXPECT_EQ(r.status, 2);  // an out-of-range option value is a usage error (issue 16)
  one_line(r);
  EXPECT_NE(r.err.find("--beta 1 is outside [0, 1)"), std::string::npos) << r.err;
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

// A usage error points at the help of the command given, and that help explains it: the
// strategies that need token rows or external scores are listed with where they run.
TEST(Cli, UsageErrorsPointAtTheHelpThatExplainsThem) {
  const ViewLayout layout{{2, 2}};
  const std::vector<float> intra{0.1f, 0.9f, 0.4f, 0.6f}, inter{1.0f};
  const std::string scores = tmp("hint_scores.safetensors");
  io::save_scores(scores, layout, intra.data(), inter.data());
  for (const char* s : {"dart", "pool"}) {
    const CliRun r = bfa_cli(std::string("select --strategy ") + s + " --scores " + scores);
    EXPECT_EQ(r.status, 2);
    EXPECT_NE(r.err.find("reads token rows: run it with bfa prune"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("(see bfa select --help)\n"), std::string::npos) << r.err;
  }
  CliRun r = bfa_cli("select --strategy topk_external --scores " + scores);
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("external.{v}"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("(see bfa select --help)"), std::string::npos) << r.err;
  r = bfa_cli("prune --strategy topk_external --weights " + fixture("heads_gelu.safetensors") +
              " --tokens " + fixture("tokens_gelu.safetensors"));
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("(see bfa prune --help)"), std::string::npos) << r.err;
  for (const char* cmd : {"select", "prune"}) {
    r = bfa_cli(std::string(cmd) + " --help");
    EXPECT_EQ(r.status, 0);
    EXPECT_NE(r.out.find("pool (pooled rows) and dart read the token rows, so bfa prune runs them"),
              std::string::npos)
        << r.out;
    EXPECT_NE(r.out.find("topk_external ranks your own per-token scores, given as external.{v}"),
              std::string::npos)
        << r.out;
  }
  // Before any command, and in a nested one.
  r = bfa_cli("--no-such-option");
  EXPECT_NE(r.err.find("unknown option '--no-such-option' (see bfa --help)"), std::string::npos)
      << r.err;
  // An unknown command is named, with the commands there are (not "a subcommand is
  // required", which the parser would say first).
  r = bfa_cli("nope");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("unknown command 'nope' (the commands: select, prune, inspect"),
            std::string::npos)
      << r.err;
#if BFA_TEST_VIZ
  r = bfa_cli("viz nope");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("unknown command 'nope' (the commands: "), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("overlay"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("(see bfa viz --help)"), std::string::npos) << r.err;
#endif
  r = bfa_cli("select --nope");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("unknown option '--nope' (see bfa select --help)"), std::string::npos)
      << r.err;
  r = bfa_cli("select nope");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("unexpected argument 'nope' (see bfa select --help)"), std::string::npos)
      << r.err;
  r = bfa_cli("");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("A subcommand is required"), std::string::npos) << r.err;
#if BFA_TEST_VIZ
  r = bfa_cli("viz overlay --output x.png");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("(see bfa viz overlay --help)"), std::string::npos) << r.err;
#endif
}

#if !BFA_TEST_VIZ
// A build without the pictures (BFA_VIZ): every picture command, well formed or not, is
// refused with one line that says why (exit 1: nothing was wrong with the command), and
// the other commands and the demo run (the demo says it drew nothing).
TEST(Cli, PictureCommandsSayThisBuildHasNoPictures) {
  for (const char* args : {"viz", "viz overlay --output x.png", "viz nope",
                           "viz heatmap --weights w --tokens t --output o.png"}) {
    const CliRun r = bfa_cli(args);
    EXPECT_EQ(r.status, 1) << "bfa " << args << "\n" << r.err;
    EXPECT_TRUE(r.out.empty()) << r.out;
    EXPECT_NE(r.err.find("bfa: viz: this bfa was built without the pictures"), std::string::npos)
        << r.err;
    EXPECT_NE(r.err.find("libpng"), std::string::npos) << r.err;
    EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << r.err;
  }
  EXPECT_NE(bfa_cli("--help").out.find("viz"), std::string::npos);
  const std::string out = tmp("cli_demo_no_pictures");
  std::filesystem::remove_all(out);
  const CliRun demo = bfa_cli(
      "demo --frames 8 --train-episodes 1 --heldout-episodes 1 --epochs 0 "
      "--dim 8 --output " +
      out);
  EXPECT_EQ(demo.status, 0) << demo.err;
  EXPECT_NE(demo.out.find("pictures: not drawn: this bfa was built without the pictures"),
            std::string::npos)
      << demo.out;
  EXPECT_TRUE(std::filesystem::exists(out + "/quality.md"));
  EXPECT_FALSE(std::filesystem::exists(out + "/summary.png"));
}
#endif

// Text or random bytes given where a safetensors file belongs are named as such, with the
// path, by every command that reads one.
TEST(Cli, TextAndRandomBytesAreNotSafetensorsFiles) {
  const std::string text = tmp("boxes_not_st.txt");
  std::ofstream(text) << "# episode frame view kind x0 y0 x1 y1\n0 12 0 object 1 2 3 4\n";
  const std::string noise = tmp("noise_not_st.bin");
  {
    std::ofstream f(noise, std::ios::binary);
    std::mt19937_64 rng(5);
    for (int i = 0; i < 4096; ++i) f.put(char(i == 8 ? 'x' : (i == 7 ? 0x40 : rng() & 0xff)));
  }
  for (const std::string& path : {text, noise}) {
    for (const std::string& args :
         {"inspect " + path, "select --scores " + path,
          "prune --weights " + path + " --tokens " + fixture("tokens_gelu.safetensors"),
          "prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " + path}) {
      const CliRun r = bfa_cli(args);
      EXPECT_EQ(r.status, 1) << args;
      EXPECT_NE(r.err.find(path + ": not a safetensors file"), std::string::npos) << args << "\n"
                                                                                  << r.err;
      EXPECT_EQ(r.err.find("max_header_bytes"), std::string::npos) << r.err;
    }
  }
}

// Boxes beyond the image they are given in are cut off; annotate says so on stderr, and
// without --camera it names the likely cause.
TEST(Cli, AnnotateWarnsAboutBoxesBeyondTheImage) {
  const std::string boxes = tmp("warn_boxes.txt"), out = tmp("warn_labels.safetensors");
  std::ofstream(boxes) << "0 0 0 object 100 60 150 110\n0 0 0 target 10 10 40 40\n"
                          "0 1 1 target 0 0 20 20\n";
  const std::string base = "annotate --boxes " + boxes + " --grid 8x8 --patch 14 --wrist '' " +
                           "--views 2 --output " + out;
  CliRun r = bfa_cli(base);  // 160x120 camera boxes read as 112x112 encoder pixels
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_NO_THROW(nlohmann::json::parse(r.out));
  EXPECT_EQ(
      r.err,
      "bfa annotate: warning: 1 of 2 boxes of view 0 reach beyond its 112x112 encoder input "
      "(--grid x --patch; boxes reach x1=150, y1=110): without --camera the boxes are taken "
      "in encoder pixels and cut off at its edge; boxes in camera pixels need --camera WxH\n");
  r = bfa_cli(base + " --camera 160x120");
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.err, "");
  r = bfa_cli(base + " --camera 140x100");
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.err,
            "bfa annotate: warning: 1 of 2 boxes of view 0 reach beyond its 140x100 camera image "
            "(--camera; boxes reach x1=150, y1=110); their parts outside it label nothing\n");
  // The warning changes nothing in the labels: the boxes are cut as before.
  const io::SafetensorsFile f = io::SafetensorsFile::load(out);
  EXPECT_TRUE(f.find("patch.0"));
}

// Issue 16: every numeric option refuses an empty, non-numeric, non-finite or
// out-of-range value with exit 2 (before: '' read as 0, a huge seed clamped to 2^64-1,
// nan accepted, --beta 1 exit 1), and the work a call may ask for is bounded.
TEST(Cli, NumericOptionsRefuseEmptyNonFiniteAndOutOfRangeValuesWithExitTwo) {
  const std::string prune = "prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
                            fixture("tokens_gelu.safetensors");
  const std::string train = "train --features f --labels l --output o";
  const std::string demo = "demo --output " + tmp("demo_limits");
  const std::vector<std::string> bad = {
    prune + " --beta ''",
    prune + " --eps ''",
    prune + " --beta nan",
    prune + " --eps inf",
    prune + " --eps -0.5",
    prune + " --eps 0",
    prune + " --beta 1e999",
    prune + " --beta 0.5x",
    prune + " --beta ' 0.5'",
    prune + " --alpha 0.1,nan",
    prune + " --alpha 1.5",
    prune + " --alpha ''",
    prune + " --seed 18446744073709551616",
    prune + " --seed -1",
    prune + " --seed ''",
    prune + " --seed 1.5",
    prune + " --precision int8 --rescore-fraction nan",
    prune + " --precision int8 --rescore-fraction -0.1",
    train + " --heldout-fraction nan",
    train + " --heldout-fraction ''",
    train + " --lr ''",
    train + " --lr inf",
    train + " --lr -1",
    train + " --epochs ''",
    train + " --epochs 99999999999999999999",
    train + " --epochs 100001",
    train + " --batch 100000",
    train + " --seed 99999999999999999999",
    train + " --hidden 100000",
    demo + " --dim ''",
    demo + " --dim 1000000000",
    demo + " --noise nan",
    demo + " --frames 3",
    demo + " --frames 1000000",
    demo + " --epochs -1",
    demo + " --train-episodes 1000 --frames 10000",
    "annotate --boxes b --grid 4x4 --output o --views ''",
#if BFA_TEST_VIZ
    "viz heatmap --weights w --tokens t --output o.png --cell ''",
#endif
  };
  for (const std::string& args : bad) {
    const CliRun r = bfa_cli(args);
    EXPECT_EQ(r.status, 2) << "bfa " << args << "\n" << r.err << r.out;
    EXPECT_TRUE(r.out.empty()) << "bfa " << args << "\n" << r.out;
    EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << r.err;
  }
  EXPECT_NE(bfa_cli(demo + " --dim 1000000000").err.find("--dim 1000000000 exceeds the limit"),
            std::string::npos);
  // The largest seed is fine.
  const CliRun ok = bfa_cli(prune + " --strategy random --seed 18446744073709551615");
  EXPECT_EQ(ok.status, 0) << ok.err;
}

TEST(Cli, PruneRefusesAnOutputThatIsAnInputBeforeAnyWork) {
  const std::string tokens = tmp("cli_same_tokens.safetensors");
  std::filesystem::copy_file(fixture("tokens_gelu.safetensors"), tokens,
                             std::filesystem::copy_options::overwrite_existing);
  const auto size_before = std::filesystem::file_size(tokens);
  const CliRun r = bfa_cli("prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
                           tokens + " --output " + tokens);
  EXPECT_EQ(r.status, 1) << r.err;
  EXPECT_NE(r.err.find("is the same file as the input"), std::string::npos) << r.err;
  EXPECT_EQ(std::filesystem::file_size(tokens), size_before);
  EXPECT_NO_THROW(io::load_tokens<float>(tokens));
}

// --- output formats and files (docs/cli.md "Output formats and files") ------------------

// The kept indices as runs "a-b", as the text summary lists them (the oracle).
std::string runs_of(const std::vector<Index>& kept) {
  std::string out;
  for (std::size_t i = 0; i < kept.size();) {
    std::size_t j = i;
    while (j + 1 < kept.size() && kept[j + 1] == kept[j] + 1) ++j;
    out += (out.empty() ? "" : ",") + std::to_string(kept[i]);
    if (j > i) out += "-" + std::to_string(kept[j]);
    i = j + 1;
  }
  return out;
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

TEST(CliOutput, JsonIsTheDefaultAndTextIsAShortSummary) {
  const std::string prune = "prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
                            fixture("tokens_gelu.safetensors");
  const CliRun plain = bfa_cli(prune);
  const CliRun json = bfa_cli(prune + " --format json");
  ASSERT_EQ(plain.status, 0) << plain.err;
  EXPECT_EQ(json.out, plain.out);  // byte for byte
  const auto j = nlohmann::json::parse(plain.out);
  const CliRun text = bfa_cli(prune + " --format text");
  ASSERT_EQ(text.status, 0) << text.err;
  EXPECT_TRUE(text.err.empty()) << text.err;
  const auto lines = lines_of(text.out);
  const std::size_t views = j["kept_per_view"].size();
  ASSERT_EQ(lines.size(), views + 4) << text.out;
  EXPECT_LT(text.out.size(), plain.out.size() / 4);
  EXPECT_EQ(lines[0].rfind("K=" + std::to_string(j["K"].get<int>()) + " of N=", 0), 0u) << lines[0];
  EXPECT_NE(lines[0].find("strategy bfapp"), std::string::npos);
  for (std::size_t v = 0; v < views; ++v) {
    std::istringstream row(lines[2 + v]);
    Index view = -1, kept = -1;
    std::string grid;
    double inter = -1;
    row >> view >> grid >> kept >> inter;
    EXPECT_EQ(view, Index(v));
    EXPECT_EQ(kept, j["kept_per_view"][v].get<Index>()) << lines[2 + v];
    EXPECT_NEAR(inter, j["inter"][v].get<double>(), 5e-5) << lines[2 + v];
  }
  EXPECT_EQ(lines[2 + views], "kept: " + runs_of(j["kept"].get<std::vector<Index>>()));
  EXPECT_EQ(lines[3 + views], "non-finite scores replaced by 0: 0");
  // A strategy: the same summary, with its name.
  const CliRun flat = bfa_cli(prune + " --strategy flat --format text");
  ASSERT_EQ(flat.status, 0) << flat.err;
  EXPECT_NE(flat.out.find("strategy flat"), std::string::npos) << flat.out;
  // A bad value: exit 2, naming the option and the value.
  const CliRun bad = bfa_cli(prune + " --format xml");
  EXPECT_EQ(bad.status, 2);
  EXPECT_TRUE(bad.out.empty());
  EXPECT_NE(bad.err.find("--format"), std::string::npos) << bad.err;
  EXPECT_NE(bad.err.find("xml"), std::string::npos) << bad.err;
}

TEST(CliOutput, SelectAndPruneWriteKeptIndicesAsI64OrCsv) {
  std::mt19937_64 rng(5);
  const ViewLayout layout{{3, 4}, {2, 5}, {4, 4}};
  const auto intra = oracle::uniform(rng, std::size_t(layout.num_tokens()));
  const auto inter = oracle::uniform(rng, 3);
  std::vector<float> fi(intra.begin(), intra.end()), fe(inter.begin(), inter.end());
  const std::string scores = tmp("out_scores.safetensors");
  io::save_scores(scores, layout, fi.data(), fe.data());
  const std::string select = "select --scores " + scores + " --beta 0.4";
  const CliRun plain = bfa_cli(select);
  ASSERT_EQ(plain.status, 0) << plain.err;
  const auto j = nlohmann::json::parse(plain.out);
  const auto kept = j["kept"].get<std::vector<Index>>();
  ASSERT_FALSE(kept.empty());

  // Safetensors: kept and kept_per_view as I64; stdout as without --output.
  const std::string st = tmp("out_kept.safetensors");
  CliRun r = bfa_cli(select + " --output " + st);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.out, plain.out);
  {
    const io::SafetensorsFile f = io::SafetensorsFile::load(st);
    EXPECT_EQ(f.at("kept").dtype, io::Dtype::I64);
    EXPECT_EQ(f.at("kept_per_view").dtype, io::Dtype::I64);
    const std::vector<std::int64_t> k = f.indices("kept");
    EXPECT_EQ(std::vector<Index>(k.begin(), k.end()), kept);
    const std::vector<std::int64_t> pv = f.indices("kept_per_view");
    EXPECT_EQ(std::vector<Index>(pv.begin(), pv.end()),
              j["kept_per_view"].get<std::vector<Index>>());
    EXPECT_EQ(f.metadata().at("grids"), "3x4,2x5,4x4");
    EXPECT_EQ(f.metadata().at("written_by"), "bfa select");
  }

  // CSV: one line per kept token; view/row/col are the index's; score is Ŝ exactly.
  const std::string csv = tmp("out_kept.CSV");
  r = bfa_cli(select + " --output " + csv);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.out, plain.out);
  {
    std::ifstream in(csv);
    std::stringstream ss;
    ss << in.rdbuf();
    const auto lines = lines_of(ss.str());
    ASSERT_EQ(lines.size(), kept.size() + 1);
    EXPECT_EQ(lines[0], "index,view,row,col,score");
    for (std::size_t i = 0; i < kept.size(); ++i) {
      Index g = 0, v = 0, row = 0, col = 0;
      char c1, c2, c3, c4;
      std::istringstream l(lines[i + 1]);
      l >> g >> c1 >> v >> c2 >> row >> c3 >> col >> c4;
      std::string score;
      std::getline(l, score);
      EXPECT_EQ(g, kept[i]);
      EXPECT_EQ(v, layout.view_of(g));
      EXPECT_EQ(layout.global(v, row, col), g) << lines[i + 1];
      EXPECT_EQ(std::strtod(score.c_str(), nullptr),
                j["refined"][std::size_t(v)][std::size_t(g - layout.offset(v))].get<double>())
          << lines[i + 1];
    }
  }

  // prune --output: pruned rows and kept (I64, no longer F64); .csv: the indices only.
  const std::string prune = "prune --weights " + fixture("heads_gelu.safetensors") + " --tokens " +
                            fixture("tokens_gelu.safetensors");
  const std::string pt = tmp("out_pruned.safetensors"), pc = tmp("out_pruned.csv");
  r = bfa_cli(prune + " --output " + pt);
  ASSERT_EQ(r.status, 0) << r.err;
  const auto pj = nlohmann::json::parse(r.out);
  {
    const io::SafetensorsFile f = io::SafetensorsFile::load(pt);
    EXPECT_EQ(f.at("kept").dtype, io::Dtype::I64);
    const std::vector<std::int64_t> k = f.indices("kept");
    EXPECT_EQ(std::vector<Index>(k.begin(), k.end()), pj["kept"].get<std::vector<Index>>());
    EXPECT_EQ(f.at("pruned").shape[0], pj["K"].get<std::int64_t>());
    EXPECT_EQ(f.metadata().at("written_by"), "bfa prune");
  }
  r = bfa_cli(prune + " --output " + pc + " --format text");
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_NE(r.out.find("wrote " + pc), std::string::npos) << r.out;
  {
    std::ifstream in(pc);
    std::string header;
    std::getline(in, header);
    EXPECT_EQ(header, "index,view,row,col,score");
    Index n = 0;
    for (std::string l; std::getline(in, l);) ++n;
    EXPECT_EQ(n, pj["K"].get<Index>());
  }
  // A strategy's selection goes to the file too.
  r = bfa_cli("select --scores " + scores + " --strategy flat --output " + st);
  ASSERT_EQ(r.status, 0) << r.err;
  const auto fk = io::SafetensorsFile::load(st).indices("kept");
  EXPECT_EQ(std::vector<Index>(fk.begin(), fk.end()),
            nlohmann::json::parse(r.out)["kept"].get<std::vector<Index>>());

  // Bad --output values: checked before any work, named in the message (exit 1: the
  // file system, not the command line, is at fault).
  r = bfa_cli(select + " --output " + scores);
  EXPECT_EQ(r.status, 1);
  EXPECT_TRUE(r.out.empty());
  EXPECT_NE(r.err.find("--output"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("is the same file as the input"), std::string::npos) << r.err;
  r = bfa_cli(select + " --output /nonexistent-dir/k.csv");
  EXPECT_EQ(r.status, 1);
  EXPECT_TRUE(r.out.empty());
  EXPECT_NE(r.err.find("/nonexistent-dir/k.csv"), std::string::npos) << r.err;
  r = bfa_cli(select + " --output");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--output"), std::string::npos) << r.err;
}

// Text from a file is printed escaped and shortened by inspect, and error messages are
// bounded whatever the size of what they echo.
TEST(Cli, InspectEscapesAndShortensTextFromTheFileAndErrorsAreBounded) {
  io::SafetensorsWriter w;
  const float one = 1.0f;
  w.add_matrix("evil\x1b[31mred\r\nname", &one, {1});
  w.set_metadata("long", std::string(100000, 'x'));
  w.set_metadata("bell", "a\x07z");
  const std::string path = tmp("cli_inspect_evil.safetensors");
  w.write(path);
  const CliRun r = bfa_cli("inspect " + path);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.out.find('\x1b'), std::string::npos);
  EXPECT_EQ(r.out.find('\r'), std::string::npos);
  EXPECT_EQ(r.out.find('\x07'), std::string::npos);
  EXPECT_NE(r.out.find("evil\\x1b[31mred\\x0d\\x0aname"), std::string::npos) << r.out;
  EXPECT_LT(r.out.size(), 2000u);
  EXPECT_NE(r.out.find("(100000 bytes)"), std::string::npos);
  // --json keeps everything, escaped by JSON.
  const CliRun j = bfa_cli("inspect --json " + path);
  ASSERT_EQ(j.status, 0) << j.err;
  EXPECT_EQ(nlohmann::json::parse(j.out)["metadata"]["long"].get<std::string>().size(), 100000u);
  // A 30 KB option value gives a bounded error line.
  const CliRun e = bfa_cli("prune --weights w --tokens t --alpha " + std::string(30000, '7') + "z");
  EXPECT_EQ(e.status, 2);
  EXPECT_LT(e.err.size(), 2200u) << e.err.size();
  EXPECT_EQ(e.err.find('\n'), e.err.size() - 1);
}

// A scores file with a 200 x 200 view: the CLI refuses it with SAW on (its cost grows
// as N_v^2) and runs it with --no-saw.
TEST(Cli, SelectBoundsTheSpatialWeightingWork) {
  const ViewLayout layout{{200, 200}};
  std::vector<float> intra(std::size_t(layout.num_tokens()), 0.5f), inter{0.5f};
  const std::string path = tmp("cli_huge_scores.safetensors");
  io::save_scores(path, layout, intra.data(), inter.data());
  const CliRun r = bfa_cli("select --scores " + path);
  EXPECT_EQ(r.status, 1);
  EXPECT_NE(r.err.find("at most 16384 tokens per view"), std::string::npos) << r.err;
  EXPECT_EQ(bfa_cli("select --no-saw --scores " + path).status, 0);
}

// bfa demo checks where it writes before the work: an unwritable quality.md is an error
// (before: exit 0, "wrote" printed, nothing written).
TEST(Cli, DemoRefusesAnUnwritableOutputBeforeTheWork) {
  const std::string out = tmp("cli_demo_unwritable");
  std::filesystem::create_directories(out + "/quality.md");  // a directory in its place
  const CliRun r = bfa_cli(
      "demo --frames 8 --train-episodes 1 --heldout-episodes 1 --epochs 0 "
      "--dim 8 --output " +
      out);
  EXPECT_EQ(r.status, 1) << r.out;
  EXPECT_NE(r.err.find("quality.md: is a directory"), std::string::npos) << r.err;
  EXPECT_EQ(r.out.find("wrote to"), std::string::npos) << r.out;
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
