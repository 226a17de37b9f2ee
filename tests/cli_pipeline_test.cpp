// Runs `bfa annotate`, `bfa train` and `bfa viz` as a user would: the labels agree with
// annotate(), training on synthetic features learns the task and writes heads `bfa prune`
// loads, annotate -> train -> prune keeps the task-relevant tokens, the pictures are the
// library's pictures, and errors are one line with exit 2 for usage and 1 otherwise.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <random>
#include <set>

#include "bfa/annotate.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/train.hpp"
// Where the pictures are built (BFA_VIZ); without them, cli_test checks what bfa viz says.
#if BFA_TEST_VIZ
#include "bfa/viz.hpp"
#endif
#include "cli_util.hpp"

namespace bfa {
namespace {

// Deterministic numbers with a mapping of our own (the standard distributions' mappings
// differ between standard libraries).
struct Rng {
  std::mt19937_64 g;
  explicit Rng(std::uint64_t seed) : g(seed) {}
  double uniform() { return double(g() >> 11) * 0x1p-53; }
  double normal() {
    const double u = 1.0 - uniform(), v = uniform();
    return std::sqrt(-2.0 * std::log(u)) * std::cos(6.283185307179586 * v);
  }
};

std::string read_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  f << text;
}

// Runs a command that must succeed and parses its stdout (one JSON line).
nlohmann::json run_json(const std::string& args, CliRun* run = nullptr) {
  const CliRun r = bfa_cli(args);
  if (run) *run = r;
  EXPECT_EQ(r.status, 0) << "bfa " << args << "\n" << r.err;
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
  try {
    return nlohmann::json::parse(r.out);
  } catch (const std::exception&) {
    ADD_FAILURE() << "not JSON: " << r.out;
    return nlohmann::json::object();
  }
}

void expect_one_line_error(const CliRun& r, int status, const std::string& needle = "") {
  EXPECT_EQ(r.status, status) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
  ASSERT_FALSE(r.err.empty());
  EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << r.err;
  if (!needle.empty()) {
    EXPECT_NE(r.err.find(needle), std::string::npos) << r.err;
  }
}

std::string grids_text(const ViewLayout& layout) {
  std::string s;
  for (Index v = 0; v < layout.num_views(); ++v)
    s += (v ? "," : "") + std::to_string(layout.grid(v).rows) + "x" +
         std::to_string(layout.grid(v).cols);
  return s;
}

// Reads a labels file with the plain safetensors reader: the format as documented.
std::map<Index, EpisodeLabels> read_labels(const std::string& path) {
  const io::SafetensorsFile f = io::SafetensorsFile::load(path);
  std::map<Index, EpisodeLabels> out;
  for (const io::TensorInfo& t : f.tensors()) {
    if (t.name.rfind("patch.", 0) != 0) continue;
    const Index e = std::stol(t.name.substr(6));
    out[e].episode = e;
    out[e].patch = f.matrix<float>(t.name);
    out[e].view = f.matrix<float>("view." + std::to_string(e));
  }
  return out;
}

// Writes a labels file by hand (patch.{e}, view.{e}, metadata grids).
void write_labels(const std::string& path, const ViewLayout& layout,
                  const std::vector<EpisodeLabels>& episodes) {
  io::SafetensorsWriter w;
  w.set_metadata("grids", grids_text(layout));
  for (const EpisodeLabels& e : episodes) {
    w.add_matrix("patch." + std::to_string(e.episode), e.patch.data(),
                 {e.patch.rows(), e.patch.cols()});
    w.add_matrix("view." + std::to_string(e.episode), e.view.data(),
                 {e.view.rows(), e.view.cols()});
  }
  w.write(path);
}

// Signature tokens, as tests/train_test.cpp's synthetic task: Gaussian noise (σ = 0.5) on
// every channel plus a fixed direction of length 2.5 (5σ) on the tokens labelled relevant,
// so a relevant token is recognisable and a view's mean carries its label.
struct Features {
  std::map<Index, RowMatrixX<float>> tokens;  // episode -> F·N x D
  std::map<Index, RowMatrixX<float>> cls;     // episode -> F·V x D_c (optional)
};

Features make_features(const ViewLayout& layout, const std::vector<EpisodeLabels>& episodes,
                       Index d, std::uint64_t seed, Index cls_dim = 0) {
  Rng sig(12345);
  VectorX<float> u(d);
  for (Index i = 0; i < d; ++i) u[i] = float(sig.normal());
  u *= 2.5f / u.norm();
  Rng rng(seed);
  const Index n = layout.num_tokens(), v = layout.num_views();
  Features out;
  for (const EpisodeLabels& e : episodes) {
    RowMatrixX<float> t(e.num_frames() * n, d);
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(0.5 * rng.normal());
    for (Index f = 0; f < e.num_frames(); ++f)
      for (Index g = 0; g < n; ++g)
        if (e.patch(f, g) >= 0.5f) t.row(f * n + g) += u.transpose();
    if (cls_dim > 0) {
      RowMatrixX<float> c(e.num_frames() * v, cls_dim);
      RowMatrixX<float> mean(v, d);
      for (Index f = 0; f < e.num_frames(); ++f) {
        mean_summaries(layout, t.row(f * n).data(), d, d, mean.data());
        c.middleRows(f * v, v) = mean.leftCols(cls_dim);
      }
      out.cls[e.episode] = std::move(c);
    }
    out.tokens[e.episode] = std::move(t);
  }
  return out;
}

void write_features(const std::string& path, const ViewLayout& layout, const Features& f,
                    io::Dtype dtype = io::Dtype::F32) {
  io::SafetensorsWriter w;
  w.set_metadata("grids", grids_text(layout));
  const Index n = layout.num_tokens(), v = layout.num_views();
  for (const auto& [e, t] : f.tokens)
    w.add_matrix("tokens." + std::to_string(e), t.data(), {t.rows() / n, n, t.cols()}, dtype);
  for (const auto& [e, c] : f.cls)
    w.add_matrix("cls." + std::to_string(e), c.data(), {c.rows() / v, v, c.cols()}, dtype);
  w.write(path);
}

// The synthetic task of tests/train_test.cpp as episodes: three 4x4 views; view 0 always
// holds a 2x2 relevant patch, views 1 and 2 with probability 1/2, and a view is labelled 1
// exactly when it holds one.
std::vector<EpisodeLabels> make_task_labels(const ViewLayout& layout, Index episodes, Index frames,
                                            std::uint64_t seed) {
  Rng rng(seed);
  std::vector<EpisodeLabels> out;
  for (Index e = 0; e < episodes; ++e) {
    EpisodeLabels l;
    l.episode = e;
    l.patch = RowMatrixX<float>::Zero(frames, layout.num_tokens());
    l.view = RowMatrixX<float>::Zero(frames, layout.num_views());
    for (Index f = 0; f < frames; ++f)
      for (Index v = 0; v < layout.num_views(); ++v) {
        if (v > 0 && rng.uniform() < 0.5) continue;
        l.view(f, v) = 1;
        const Index r0 = Index(rng.uniform() * 3), c0 = Index(rng.uniform() * 3);
        for (Index r = r0; r < r0 + 2; ++r)
          for (Index c = c0; c < c0 + 2; ++c) l.patch(f, layout.global(v, r, c)) = 1;
      }
    out.push_back(std::move(l));
  }
  return out;
}

// ---------------------------------------------------------------------------------------
// annotate

const char* kBoxes =
    "# episode frame view kind x0 y0 x1 y1\n"
    "0 0 0 object     10 10 30 30\n"
    "0 0 0 gripper:0  25 25 40 40   # overlaps the object: arm 0 interacts\n"
    "0 1 0 object     10 10 30 30\n"
    "0 1 0 gripper:0  25 25 40 40\n"
    "0 2 0 object     10 10 30 30\n"
    "0 2 0 gripper:1  29 29 45 45\n"
    "0 3 1 target     0 0 20 20\n"
    "0 3 2 target     40 30 70 60   # leaves the camera image\n"
    "0 4 0 gripper:1  50 0 64 10\n"
    "0 5 1 target     31.5 12 32.5 13\n"
    "2 6 2 target     0 0 64 48\n"
    "2 9 0 target     0 0 0 0       # empty: episode 2 is 10 frames long\n";

const char* kPhases =
    "# episode arm phase first_frame last_frame\n"
    "0 0 approaching        0 1\n"
    "0 0 starting-operation 2 3\n"
    "0 1 moving_with_object 3 5\n"
    "2 1 starting-operation 4 8\n";

void expect_same_labels(const std::vector<EpisodeLabels>& want,
                        const std::map<Index, EpisodeLabels>& got) {
  ASSERT_EQ(got.size(), want.size());
  for (const EpisodeLabels& w : want) {
    ASSERT_TRUE(got.count(w.episode)) << "episode " << w.episode;
    const EpisodeLabels& g = got.at(w.episode);
    ASSERT_EQ(g.patch.rows(), w.patch.rows()) << "episode " << w.episode;
    ASSERT_EQ(g.patch.cols(), w.patch.cols());
    EXPECT_TRUE(g.patch == w.patch) << "episode " << w.episode;
    EXPECT_TRUE(g.view == w.view) << "episode " << w.episode << "\n" << g.view << "\n" << w.view;
  }
}

TEST(CliAnnotate, LabelsAgreeWithTheLibrary) {
  const std::string boxes = tmp("pipe_ann_boxes.txt"), phases = tmp("pipe_ann_phases.txt");
  const std::string out = tmp("pipe_ann_labels.safetensors");
  write_text(boxes, kBoxes);
  write_text(phases, kPhases);
  const BoxTable table = parse_boxes(kBoxes, boxes);
  const PhaseTable phase_table = parse_phase_intervals(kPhases, phases);

  // Camera pixels through openpi's resize-with-pad (64x48 into 56x56), phases for views.
  AnnotationConfig config;
  for (int v = 0; v < 3; ++v)
    config.views.push_back({Grid{4, 4}, PatchSize{14, 14}, ImageResize::with_pad(64, 48, 56, 56)});
  config.roles = CameraRoles::paper_default();
  nlohmann::json j = run_json("annotate --boxes " + boxes + " --phases " + phases +
                              " --grid 4x4 --patch 14 --camera 64x48 --output " + out);
  const std::vector<EpisodeLabels> want = annotate(table, config, &phase_table);
  expect_same_labels(want, read_labels(out));
  double positive = 0;
  for (const auto& e : want) positive += e.patch.sum();
  EXPECT_GT(positive, 10);  // the boxes do label something
  EXPECT_EQ(j.at("episodes"), 2);
  EXPECT_EQ(j.at("frames"), 6 + 10);
  EXPECT_EQ(j.at("views"), 3);
  EXPECT_EQ(j.at("tokens"), 48);
  EXPECT_EQ(j.at("view_labels"), "phases");
  EXPECT_DOUBLE_EQ(j.at("positive_patch_fraction").get<double>(), positive / (16.0 * 48));
  EXPECT_EQ(io::SafetensorsFile::load(out).metadata().at("grids"), "4x4,4x4,4x4");

  // Views from gripper/object overlap, smoothed; plain resize; patch labels from targets
  // only.
  config.min_interaction_run = 2;
  config.label_objects = config.label_grippers = false;
  for (auto& g : config.views) g.resize = ImageResize::plain(64, 48, 56, 56);
  j = run_json("annotate --boxes " + boxes +
               " --grid 4x4 --patch 14x14 --camera 64x48 --resize plain --min-run 2"
               " --patch-kinds target --output " +
               out);
  expect_same_labels(annotate(table, config), read_labels(out));
  EXPECT_EQ(j.at("view_labels"), "boxes");

  // One grid per view, boxes in encoder pixels, the roles moved around.
  AnnotationConfig mixed;
  mixed.views = {{Grid{4, 4}, PatchSize{14, 14}, ImageResize()},
                 {Grid{2, 3}, PatchSize{14, 14}, ImageResize()},
                 {Grid{3, 3}, PatchSize{14, 14}, ImageResize()}};
  mixed.roles = CameraRoles{3, 2, {0, 1}};
  j = run_json("annotate --boxes " + boxes + " --phases " + phases +
               " --grid 4x4,2x3,3x3 --head 2 --wrist 0,1 --output " + out);
  expect_same_labels(annotate(table, mixed, &phase_table), read_labels(out));
  EXPECT_EQ(j.at("tokens"), 16 + 6 + 9);
  EXPECT_EQ(io::SafetensorsFile::load(out).metadata().at("grids"), "4x4,2x3,3x3");
}

// ---------------------------------------------------------------------------------------
// train

TEST(CliTrain, LearnsTheSyntheticTaskAndWritesHeadsThatLoad) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  const std::vector<EpisodeLabels> labels = make_task_labels(layout, 8, 12, 1);
  const Features features = make_features(layout, labels, 16, 2);
  const std::string lp = tmp("pipe_train_labels.safetensors");
  const std::string fp = tmp("pipe_train_features.safetensors");
  const std::string hp = tmp("pipe_train_heads.safetensors");
  write_labels(lp, layout, labels);
  write_features(fp, layout, features);

  CliRun run;
  const nlohmann::json j =
      run_json("train --features " + fp + " --labels " + lp + " --output " + hp +
                   " --heldout-fraction 0.25 --hidden 8 --inter-hidden 8 --epochs 25 --batch 8"
                   " --lr 1e-2 --seed 7",
               &run);
  // One progress line per epoch on stderr, after a line saying what is trained on.
  EXPECT_EQ(std::count(run.err.begin(), run.err.end(), '\n'), 26) << run.err;
  EXPECT_NE(run.err.find("epoch 25/25"), std::string::npos) << run.err;
  // 2 of 8 episodes, spread out: the 4th and the 8th.
  EXPECT_EQ(j.at("heldout_episodes"), nlohmann::json({3, 7}));
  EXPECT_EQ(j.at("train_episodes"), nlohmann::json({0, 1, 2, 4, 5, 6}));
  EXPECT_EQ(j.at("steps"), 25 * 9);  // 72 frames in batches of 8
  const nlohmann::json& h = j.at("heldout");
  EXPECT_EQ(h.at("examples"), 24);
  RecordProperty("heldout", h.dump());
  // Measured: recall 0.985, precision 0.995, top-k 0.990, views 0.972 (train_test.cpp's
  // library run of the same task, on other draws, reaches 0.971 / 0.983 / 0.992 / 0.990).
  EXPECT_GE(h.at("token_recall").get<double>(), 0.9);
  EXPECT_GE(h.at("token_precision").get<double>(), 0.9);
  EXPECT_GE(h.at("topk_recall").get<double>(), 0.95);
  EXPECT_GE(h.at("view_accuracy").get<double>(), 0.9);
  EXPECT_LT(j.at("train_loss").get<double>(), 0.5);

  // The heads file loads, fits the data, and scores the held-out set as reported.
  io::HeadsExpectation expect;
  expect.token_dim = 16;
  expect.num_views = 3;
  expect.summary_dim = 16;
  const Heads<float> heads = io::load_heads<float>(hp, expect);
  EXPECT_EQ(heads.intra.depth(), 2);
  EXPECT_EQ(heads.intra.activation(), Activation::gelu);
  EXPECT_EQ(io::SafetensorsFile::load(hp).metadata().at("grids"), "4x4,4x4,4x4");
  Dataset<float> test;
  test.layout = layout;
  for (const Index e : {3, 7})
    for (Index f = 0; f < 12; ++f)
      test.examples.push_back({features.tokens.at(e).middleRows(f * 48, 48),
                               {},
                               labels[std::size_t(e)].patch.row(f).transpose(),
                               labels[std::size_t(e)].view.row(f).transpose()});
  const EvalMetrics m = evaluate(heads, test);
  EXPECT_NEAR(m.token_recall, h.at("token_recall").get<double>(), 1e-12);
  EXPECT_NEAR(m.view_accuracy, h.at("view_accuracy").get<double>(), 1e-12);
  EXPECT_NEAR(m.intra_loss, h.at("intra_loss").get<double>(), 1e-4);

  // `bfa prune` reads them.
  const std::string tp = tmp("pipe_train_tokens.safetensors");
  const RowMatrixX<float> obs = features.tokens.at(3).topRows(48);
  io::save_tokens(tp, layout, obs);
  const CliRun p = bfa_cli("prune --weights " + hp + " --tokens " + tp);
  ASSERT_EQ(p.status, 0) << p.err;
  EXPECT_EQ(nlohmann::json::parse(p.out).at("K"), 19);
}

TEST(CliTrain, ReadsHalfPrecisionFeaturesWithClsRowsAndExplicitHeldOutEpisodes) {
  const ViewLayout layout{{4, 4}, {3, 4}, {4, 3}};
  const std::vector<EpisodeLabels> base = make_task_labels(ViewLayout::uniform(3, 4, 4), 5, 10, 3);
  // Re-cut the 4x4 task onto the mixed grids: keep each label's (row, col) where it exists.
  std::vector<EpisodeLabels> labels;
  for (const EpisodeLabels& b : base) {
    EpisodeLabels l{b.episode, RowMatrixX<float>::Zero(10, layout.num_tokens()), b.view};
    for (Index f = 0; f < 10; ++f)
      for (Index v = 0; v < 3; ++v)
        for (Index r = 0; r < layout.grid(v).rows; ++r)
          for (Index c = 0; c < layout.grid(v).cols; ++c)
            l.patch(f, layout.global(v, r, c)) = b.patch(f, v * 16 + r * 4 + c);
    labels.push_back(std::move(l));
  }
  const Features features = make_features(layout, labels, 16, 4, /*cls_dim=*/8);
  const std::string lp = tmp("pipe_half_labels.safetensors");
  const std::string fp = tmp("pipe_half_features.safetensors");
  const std::string hp = tmp("pipe_half_heads.safetensors");
  write_labels(lp, layout, labels);
  write_features(fp, layout, features, io::Dtype::BF16);
  const nlohmann::json j =
      run_json("train --quiet --features " + fp + " --labels " + lp + " --output " + hp +
               " --heldout-episodes 1 --hidden 8 --inter-hidden none"
               " --activation relu --epochs 30 --batch 8 --lr 1e-2");
  EXPECT_EQ(j.at("heldout_episodes"), nlohmann::json({1}));
  EXPECT_EQ(j.at("heldout").at("examples"), 10);
  RecordProperty("heldout", j.at("heldout").dump());
  // Measured: recall 0.943, precision 0.988, top-k 0.977, views 0.767 on 10 held-out
  // frames (a linear inter head on 8 of the 16 mean channels, in BF16).
  EXPECT_GE(j.at("heldout").at("topk_recall").get<double>(), 0.85);
  EXPECT_GE(j.at("train").at("token_recall").get<double>(), 0.85);
  io::HeadsExpectation expect;
  expect.token_dim = 16;
  expect.num_views = 3;
  expect.summary_dim = 8;
  const Heads<float> heads = io::load_heads<float>(hp, expect);
  EXPECT_EQ(heads.inter.depth(), 1);  // --inter-hidden none: one Linear
  EXPECT_EQ(heads.intra.activation(), Activation::relu);
}

// ---------------------------------------------------------------------------------------
// annotate -> train -> prune

TEST(CliPipeline, AnnotateTrainPruneKeepsTheTaskRelevantTokens) {
  // Six recorded episodes of 16 frames, 112x84 cameras into 56x56 encoder inputs (4x4
  // patches of 14 px). The head camera sees the object in every frame; the wrist camera of
  // arm a sees its target only while arm a works (starting-operation, moving-with-object).
  constexpr Index kEpisodes = 6, kFrames = 16;
  Rng rng(21);
  std::string boxes = "# episode frame view kind x0 y0 x1 y1\n", phases;
  for (Index e = 0; e < kEpisodes; ++e) {
    const double ox = 5 + 70 * rng.uniform(), oy = 5 + 45 * rng.uniform();
    for (Index f = 0; f < kFrames; ++f)
      boxes += std::to_string(e) + " " + std::to_string(f) + " 0 object " + std::to_string(ox) +
               " " + std::to_string(oy) + " " + std::to_string(ox + 30) + " " +
               std::to_string(oy + 30) + "\n";
    for (Index arm = 0; arm < 2; ++arm) {
      const Index start = 2 + Index(rng.uniform() * 5), grasp = start + 2,
                  end = grasp + 2 + Index(rng.uniform() * 4);
      const double tx = 10 + 70 * rng.uniform(), ty = 10 + 45 * rng.uniform();
      for (Index f = start; f <= end; ++f)
        boxes += std::to_string(e) + " " + std::to_string(f) + " " + std::to_string(1 + arm) +
                 " target " + std::to_string(tx) + " " + std::to_string(ty) + " " +
                 std::to_string(tx + 24) + " " + std::to_string(ty + 24) + "\n";
      const std::string head = std::to_string(e) + " " + std::to_string(arm) + " ";
      phases += head + "approaching 0 " + std::to_string(start - 1) + "\n";
      phases +=
          head + "starting-operation " + std::to_string(start) + " " + std::to_string(grasp) + "\n";
      phases += head + "moving-with-object " + std::to_string(grasp + 1) + " " +
                std::to_string(end) + "\n";
      phases +=
          head + "retracting " + std::to_string(end + 1) + " " + std::to_string(kFrames - 1) + "\n";
    }
  }
  const std::string bp = tmp("pipe_e2e_boxes.txt"), pp = tmp("pipe_e2e_phases.txt");
  const std::string lp = tmp("pipe_e2e_labels.safetensors");
  const std::string fp = tmp("pipe_e2e_features.safetensors");
  const std::string hp = tmp("pipe_e2e_heads.safetensors");
  write_text(bp, boxes);
  write_text(pp, phases);

  nlohmann::json j = run_json("annotate --boxes " + bp + " --phases " + pp +
                              " --grid 4x4 --patch 14 --camera 112x84 --output " + lp);
  EXPECT_EQ(j.at("frames"), kEpisodes * kFrames);

  // The "encoder": signature tokens on what the labels mark (a runtime would dump its
  // encoder's output here).
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  std::vector<EpisodeLabels> labels;
  for (auto& [e, l] : read_labels(lp)) labels.push_back(std::move(l));
  ASSERT_EQ(labels.size(), std::size_t(kEpisodes));
  const Features features = make_features(layout, labels, 16, 22);
  write_features(fp, layout, features);

  j = run_json("train --quiet --features " + fp + " --labels " + lp + " --output " + hp +
               " --heldout-fraction 0.34 --hidden 16 --inter-hidden 16 --epochs 30 --batch 8"
               " --lr 1e-2 --seed 3");
  ASSERT_EQ(j.at("heldout_episodes"), nlohmann::json({2, 5}));

  // Prune every held-out frame from the command line and count the relevant tokens kept.
  struct Count {
    Index relevant = 0, kept_relevant = 0, kept = 0, frames = 0;
    double share() const { return double(kept_relevant) / double(relevant); }
  };
  const auto prune_heldout = [&](const std::string& heads) {
    Count c;
    for (const Index e : {2, 5}) {
      const EpisodeLabels& l = labels[std::size_t(e)];
      for (Index f = 0; f < kFrames; ++f) {
        const std::string tp = tmp("pipe_e2e_tokens.safetensors");
        const RowMatrixX<float> obs = features.tokens.at(e).middleRows(f * 48, 48);
        io::save_tokens(tp, layout, obs);
        const CliRun r = bfa_cli("prune --weights " + heads + " --tokens " + tp);
        EXPECT_EQ(r.status, 0) << r.err;
        if (r.status != 0) return c;
        const auto k = nlohmann::json::parse(r.out).at("kept").get<std::vector<Index>>();
        for (Index g = 0; g < 48; ++g) c.relevant += l.patch(f, g) > 0.5f;
        for (const Index g : k) c.kept_relevant += l.patch(f, g) > 0.5f;
        c.kept += Index(k.size());
        ++c.frames;
      }
    }
    return c;
  };
  const Count trained = prune_heldout(hp);
  // The same heads before any step (--epochs 0), for comparison.
  const std::string hp0 = tmp("pipe_e2e_heads0.safetensors");
  run_json("train --quiet --features " + fp + " --labels " + lp + " --output " + hp0 +
           " --heldout-fraction 0.34 --hidden 16 --inter-hidden 16 --epochs 0 --seed 3");
  const Count untrained = prune_heldout(hp0);
  RecordProperty("kept_relevant", std::to_string(trained.kept_relevant) + " of " +
                                      std::to_string(trained.relevant) + " in " +
                                      std::to_string(trained.frames) + " frames; untrained " +
                                      std::to_string(untrained.kept_relevant));
  // Measured: all 236 relevant tokens of the 32 held-out frames kept (share 1.000), with
  // K = 19 of N = 48 tokens (40 %) kept and 15 % of the tokens relevant; the untrained
  // heads keep 95 (0.403), what keeping 40 % of the tokens at random would.
  ASSERT_EQ(trained.frames, 32);
  EXPECT_EQ(trained.kept, 19 * trained.frames);
  EXPECT_GT(trained.relevant, 5 * trained.frames);
  EXPECT_GE(trained.share(), 0.9) << trained.kept_relevant << " of " << trained.relevant;
  EXPECT_LT(untrained.share(), 0.6) << untrained.kept_relevant << " of " << untrained.relevant;
}

// ---------------------------------------------------------------------------------------
// viz
#if BFA_TEST_VIZ

class CliViz : public ::testing::Test {
 protected:
  void SetUp() override {
    Heads<float> h = Heads<float>::random(8, 3, 8, {6}, {5}, Activation::gelu, 11);
    io::save_heads(heads_path, h);
    heads = io::load_heads<float>(heads_path);  // what the command reads, F32-rounded
    Rng rng(5);
    tokens.resize(layout.num_tokens(), 8);
    for (Index i = 0; i < tokens.size(); ++i) tokens.data()[i] = float(rng.normal());
    io::save_tokens(tokens_path, layout, tokens);
  }

  BasicSelection<float> select(const SelectionOptions& o = {}) {
    PrunerOptions po;
    po.selection = o;
    Pruner<float> p(heads, layout, po);
    return p.select(token_map(tokens));
  }

  static void expect_same_picture(const std::string& path, const viz::Image& want) {
    const viz::Image got = viz::read_png(path);
    ASSERT_EQ(got.width, want.width) << path;
    ASSERT_EQ(got.height, want.height) << path;
    EXPECT_TRUE(got.rgb == want.rgb) << path;
  }

  const ViewLayout layout{{4, 4}, {3, 5}, {2, 2}};
  const std::string heads_path = tmp("pipe_viz_heads.safetensors");
  const std::string tokens_path = tmp("pipe_viz_tokens.safetensors");
  Heads<float> heads;
  RowMatrixX<float> tokens;
};

TEST_F(CliViz, HeatmapIsTheLibrarysPictureOfTheLayout) {
  const std::string out = tmp("pipe_viz_heat.png");
  nlohmann::json j = run_json("viz heatmap --weights " + heads_path + " --tokens " + tokens_path +
                              " --output " + out);
  viz::HeatmapOptions h;
  h.title = "S_intra";
  std::vector<viz::Rect> rects;
  const viz::Image want = viz::render_heatmap(layout, select().intra, {}, h, &rects);
  expect_same_picture(out, want);
  EXPECT_EQ(j.at("output"), out);
  EXPECT_EQ(j.at("width"), want.width);
  EXPECT_EQ(j.at("height"), want.height);
  // Each view is its grid at 16 px a patch, side by side.
  ASSERT_EQ(rects.size(), 3u);
  for (Index v = 0; v < 3; ++v) {
    EXPECT_EQ(rects[std::size_t(v)].width, 16 * layout.grid(v).cols);
    EXPECT_EQ(rects[std::size_t(v)].height, 16 * layout.grid(v).rows);
  }
  EXPECT_GT(want.width, 16 * (4 + 5 + 2));

  // Refined scores, another cell size, names and selection options.
  j = run_json(
      "viz heatmap --refined --cell 8 --view-names head,left,right --beta 0.25 "
      "--alpha 0.1 --weights " +
      heads_path + " --tokens " + tokens_path + " --output " + out);
  SelectionOptions o;
  o.alpha = {0.1};
  o.beta = 0.25;
  h.cell = 8;
  h.title = "refined S";
  h.view_names = {"head", "left", "right"};
  expect_same_picture(out, viz::render_heatmap(layout, select(o).refined, {}, h));
}

TEST_F(CliViz, OverlayAndSelectDrawTheKeptTokens) {
  // A camera image for view 1 only, drawn under its patches.
  const std::string cam = tmp("pipe_viz_cam.png");
  viz::Image image(50, 30, viz::Rgb{30, 160, 90});
  viz::fill_rect(image, viz::Rect{10, 5, 20, 10}, viz::Rgb{240, 20, 20});
  viz::write_png(cam, image);
  const std::string out = tmp("pipe_viz_overlay.png");
  nlohmann::json j = run_json("viz overlay --weights " + heads_path + " --tokens " + tokens_path +
                              " --image 1=" + cam + " --output " + out);
  const BasicSelection<float> s = select();
  viz::OverlayOptions o;
  o.title = "kept tokens";
  std::vector<viz::Image> images(3);
  images[1] = image;
  // Placed as annotate's default resize (pad, 14-px patches) put it: 50 x 30 into the
  // 70 x 42 input of the 3 x 5 grid keeps its aspect, so it fills the grid.
  o.placements.resize(3);
  o.placements[1] = viz::placement_for(ResizeMode::with_pad, 50, 30, layout.grid(1), {14, 14});
  expect_same_picture(out, viz::render_kept_overlay(layout, s.kept, images, o));
  EXPECT_EQ(j.at("K"), s.kept.size());
  EXPECT_EQ(j.at("format"), "png");

  // --resize plain and another patch size; SVG by extension or by --format.
  j = run_json("viz overlay --weights " + heads_path + " --tokens " + tokens_path +
               " --image 1=" + cam + " --resize plain --patch 16x8 --output " + out);
  o.placements[1] = viz::ImagePlacement{};
  expect_same_picture(out, viz::render_kept_overlay(layout, s.kept, images, o));
  j = run_json("viz overlay --weights " + heads_path + " --tokens " + tokens_path + " --image 1=" +
               cam + " --resize pad --patch 10x30 --output " + tmp("pipe_viz_overlay.svg"));
  EXPECT_EQ(j.at("format"), "svg");
  EXPECT_EQ(read_text(tmp("pipe_viz_overlay.svg")).rfind("<?xml", 0), 0u);
  {
    // Cairo 1.16's PDF backend loses ~100 KB of its own blocks per document in which a
    // recording with image patterns is replayed (the same figure as SVG or PNG loses
    // nothing): leak detection is off for this one child under AddressSanitizer, and
    // stays on for every other command.
    const char* asan = std::getenv("ASAN_OPTIONS");
    const std::string saved = asan ? asan : "";
    setenv("ASAN_OPTIONS", (saved + (saved.empty() ? "" : ":") + "detect_leaks=0").c_str(), 1);
    j = run_json("viz overlay --weights " + heads_path + " --tokens " + tokens_path +
                 " --format pdf --output " + tmp("pipe_viz_overlay.figure"));
    if (asan)
      setenv("ASAN_OPTIONS", saved.c_str(), 1);
    else
      unsetenv("ASAN_OPTIONS");
  }
  EXPECT_EQ(j.at("format"), "pdf");
  EXPECT_EQ(read_text(tmp("pipe_viz_overlay.figure")).rfind("%PDF-", 0), 0u);

  // From a scores file: the heatmap of S_intra above the overlay.
  const std::string scores = tmp("pipe_viz_scores.safetensors");
  io::save_scores(scores, layout, s.intra.data(), s.inter.data());
  j = run_json("viz select --scores " + scores + " --cell 10 --output " + out);
  Selector<float> selector(layout, SelectionOptions{});
  const BasicSelection<float> t = selector.select(s.intra.data(), s.inter.data());
  viz::HeatmapOptions h;
  h.cell = 10;
  h.title = "S_intra";
  viz::OverlayOptions o2;
  o2.cell = 10;
  std::vector<viz::Rect> top, bottom;
  const viz::Figure both = viz::stack_figures(
      {viz::heatmap_figure(layout, t.intra.data(), t.intra.size(), {}, h, &top),
       viz::kept_overlay_figure(layout, t.kept.data(), t.kept.size(), {}, o2, &bottom)},
      16);
  expect_same_picture(out, both.rasterise());
  for (std::size_t v = 0; v < 3; ++v) EXPECT_EQ(top[v].x, bottom[v].x) << "view " << v;
  EXPECT_EQ(j.at("K"), t.kept.size());
}

TEST_F(CliViz, TimelinePlotsInterScoresOfAnEpisodeWithPhaseBands) {
  // A features file of two episodes (9 and 12 frames) with mean summaries.
  const std::string fp = tmp("pipe_viz_features.safetensors");
  Rng rng(8);
  Features f;
  for (const auto& [e, frames] : {std::pair<Index, Index>{4, 9}, {7, 12}}) {
    RowMatrixX<float> t(frames * layout.num_tokens(), 8);
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(rng.normal());
    f.tokens[e] = t;
  }
  write_features(fp, layout, f);
  const std::string pp = tmp("pipe_viz_phases.txt");
  write_text(pp,
             "7 0 approaching 0 3\n7 0 starting-operation 4 6\n7 0 idle 7 11\n"
             "7 1 moving-with-object 5 20   # past the recorded frames: cut at 11\n"
             "4 0 retracting 0 8\n");
  const std::string out = tmp("pipe_viz_timeline.png");
  nlohmann::json j = run_json("viz timeline --weights " + heads_path + " --features " + fp +
                              " --episode 7 --phases " + pp + " --output " + out);
  EXPECT_EQ(j.at("frames"), 12);
  const auto inter = j.at("inter").get<std::vector<std::vector<float>>>();
  ASSERT_EQ(inter.size(), 12u);
  std::vector<float> flat;
  for (Index i = 0; i < 12; ++i) {
    // S_inter of each frame is what the pruner computes for that observation.
    const RowMatrixX<float> obs =
        f.tokens.at(7).middleRows(i * layout.num_tokens(), layout.num_tokens());
    Pruner<float> p(heads, layout);
    const BasicSelection<float>& s = p.select(token_map(obs));
    ASSERT_EQ(inter[std::size_t(i)].size(), 3u);
    for (Index v = 0; v < 3; ++v)
      EXPECT_NEAR(inter[std::size_t(i)][std::size_t(v)], s.inter[std::size_t(v)], 1e-6);
    flat.insert(flat.end(), inter[std::size_t(i)].begin(), inter[std::size_t(i)].end());
  }
  viz::TimelineOptions t;  // by default the bands of arm 0, the first arm with any
  t.title = "Inter-view scores, episode 7";
  t.phases = {{0, 3, "approaching", "arm 0"}, {4, 6, "starting-operation", "arm 0"}};
  expect_same_picture(out, viz::render_inter_timeline(flat, 3, t));

  // Both arms: a lane of bands each, named after the arm; the interval past the end stops
  // at the last frame.
  j = run_json("viz timeline --weights " + heads_path + " --features " + fp +
               " --episode 7 --phases " + pp + " --arm 0,1 --plot-size 320x120 --title T" +
               " --output " + out);
  t.title = "T";
  t.plot_width = 320;
  t.plot_height = 120;
  t.phases = {{0, 3, "approaching", "arm 0"},
              {4, 6, "starting-operation", "arm 0"},
              {5, 11, "moving-with-object", "arm 1"}};
  expect_same_picture(out, viz::render_inter_timeline(flat, 3, t));
  const viz::Figure fig = viz::inter_timeline_figure(flat.data(), 12, 3, t);
  for (const char* text : {"arm 0", "arm 1", "approaching", "moving-with-object"}) {
    bool found = false;
    for (const viz::TextBox& b : fig.text_boxes()) found |= b.text == text;
    EXPECT_TRUE(found) << text;
  }
}

#endif  // BFA_TEST_VIZ

// ---------------------------------------------------------------------------------------
// errors

TEST(CliPipelineErrors, AreOneLineWithExitTwoForUsageAndOneOtherwise) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  std::vector<EpisodeLabels> labels = make_task_labels(layout, 2, 5, 9);
  const std::string lp = tmp("pipe_err_labels.safetensors");
  const std::string fp = tmp("pipe_err_features.safetensors");
  write_labels(lp, layout, labels);
  Features f = make_features(layout, labels, 8, 1);
  f.tokens[1] = f.tokens[1].topRows(4 * 48).eval();  // episode 1: 4 frames, labels have 5
  write_features(fp, layout, f);
  const std::string args = " --labels " + lp + " --output " + tmp("pipe_err_heads.safetensors");
  expect_one_line_error(bfa_cli("train --features " + fp + args), 1,
                        "episode 1 has 4 frames in " + fp + " but 5 in " + lp);

  write_features(fp, ViewLayout::uniform(2, 4, 6), make_features(layout, labels, 8, 1));
  expect_one_line_error(
      bfa_cli("train --features " + fp + args), 1,
      fp + " has grids 4x6,4x6 (N=48, V=2) but " + lp + " has grids 4x4,4x4,4x4 (N=48, V=3)");
  Features extra = make_features(layout, labels, 8, 1);
  extra.tokens[5] = extra.tokens[0];
  write_features(fp, layout, extra);
  expect_one_line_error(bfa_cli("train --features " + fp + args), 1,
                        "episode 5 is in " + fp + " but not in " + lp);
  // A labels file is not a features file.
  expect_one_line_error(bfa_cli("train --features " + lp + args), 1,
                        "has no episode (no tensor tokens.{e}");
  expect_one_line_error(
      bfa_cli("train --features " + fp + args + " --heldout-fraction 0.5 --heldout-episodes 0"), 2,
      "excludes");
  expect_one_line_error(bfa_cli("train --features " + fp + args + " --hidden 8,x"), 2,
                        "--hidden '8,x': 'x' is not an integer >= 1");

  const std::string bp = tmp("pipe_err_boxes.txt");
  write_text(bp, kBoxes);
  const std::string out = " --output " + tmp("pipe_err_out.safetensors");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --grid 16by16" + out), 2,
                        "--grid '16by16': '16by16' is not a grid HxW");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --grid 4x4,4x4" + out), 2,
                        "--wrist gives arm 1 view 2 but there are V=2 views");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --views 3 --grid 4x4,4x4" + out), 2,
                        "--grid has 2 entries but there are V=3 views");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --grid 4x4 --resize plain" + out), 2,
                        "--resize requires --camera");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --grid 4x4 --head 1" + out), 2,
                        "arm 0 has wrist camera view 1, which is also the head camera");
  expect_one_line_error(bfa_cli("annotate --boxes /nonexistent/boxes.txt --grid 4x4" + out), 1);
  write_text(bp, "0 0 5 target 0 0 1 1\n");
  expect_one_line_error(bfa_cli("annotate --boxes " + bp + " --grid 4x4" + out), 1, bp + ":1");

#if BFA_TEST_VIZ
  expect_one_line_error(bfa_cli("viz"), 2);
  expect_one_line_error(bfa_cli("viz heatmap --weights w --output o.png"), 2,
                        "give --tokens, or --features with --episode and --frame");
  expect_one_line_error(bfa_cli("viz heatmap --weights w --tokens t --features f --output o.png"),
                        2, "excludes");
#endif
}

// Issue 16: train refuses an output it cannot write, or that is one of its inputs, before
// the epochs; a learning rate that makes training diverge writes nothing and exits 1;
// annotate refuses to write over its box file; a non-UTF-8 output name still gives JSON.
TEST(CliPipelineErrors, OutputsAreCheckedBeforeTheWorkAndDivergedHeadsAreNotWritten) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  std::vector<EpisodeLabels> labels = make_task_labels(layout, 2, 5, 9);
  const std::string lp = tmp("pipe_out_labels.safetensors");
  const std::string fp = tmp("pipe_out_features.safetensors");
  write_labels(lp, layout, labels);
  write_features(fp, layout, make_features(layout, labels, 8, 1));
  const auto bytes_of = [](const std::string& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  };
  const std::string features_before = bytes_of(fp);
  CliRun r = bfa_cli("train --features " + fp + " --labels " + lp + " --output " + fp);
  expect_one_line_error(r, 1, "is the same file as the input '" + fp + "'");
  EXPECT_EQ(bytes_of(fp), features_before);
  r = bfa_cli("train --features " + fp + " --labels " + lp +
              " --output /nonexistent-dir/heads.safetensors");
  expect_one_line_error(r, 1, "directory '/nonexistent-dir'");

  const std::string heads = tmp("pipe_out_heads.safetensors");
  std::remove(heads.c_str());
  r = bfa_cli("train --quiet --epochs 3 --lr 1e308 --heldout-fraction 0 --features " + fp +
              " --labels " + lp + " --output " + heads);
  expect_one_line_error(r, 1, "training diverged");
  EXPECT_FALSE(std::filesystem::exists(heads));

  const std::string bp = tmp("pipe_out_boxes.txt");
  write_text(bp, "0 0 0 target 0 0 20 20\n");
  const std::string boxes_before = bytes_of(bp);
  r = bfa_cli("annotate --boxes " + bp + " --grid 4x4 --output " + bp);
  expect_one_line_error(r, 1, "is the same file as the input");
  EXPECT_EQ(bytes_of(bp), boxes_before);
  // A file name that is not UTF-8 (byte 0xff): written, and reported in valid JSON.
  const std::string odd = tmp("pipe_out_labels_") + "\xff.safetensors";
  r = bfa_cli("annotate --boxes " + bp + " --grid 4x4 --output \"$(printf '" +
              tmp("pipe_out_labels_") + "\\377.safetensors')\"");
  EXPECT_EQ(r.status, 0) << r.err;
  EXPECT_TRUE(nlohmann::json::accept(r.out)) << r.out;
  EXPECT_TRUE(std::filesystem::exists(odd));
  std::remove(odd.c_str());
}

// ---------------------------------------------------------------------------------------
// eval (docs/cli.md "Scoring a selection against your labels")

// Two views of 1x2 (N = 4, V = 2), one episode of two frames, worked by hand:
//   frame 0: patch labels y = [1 0 | 1 1], view labels w = [1 0]
//   frame 1: patch labels y = [0 1 | 0 0], view labels w = [1 1]
struct HandLabels {
  ViewLayout layout{{1, 2}, {1, 2}};
  std::string path = tmp("eval_hand_labels.safetensors");
  HandLabels() {
    EpisodeLabels e;
    e.episode = 4;
    e.patch = RowMatrixX<float>(2, 4);
    e.patch << 1, 0, 1, 1, 0, 1, 0, 0;
    e.view = RowMatrixX<float>(2, 2);
    e.view << 1, 0, 1, 1;
    write_labels(path, layout, {e});
  }
};

void write_kept(const std::string& path, const std::vector<std::int64_t>& kept,
                const std::string& grids = "", io::Dtype dtype = io::Dtype::I64) {
  io::SafetensorsWriter w;
  if (dtype == io::Dtype::I64) {
    w.add_indices("kept", kept.data(), {std::int64_t(kept.size())});
  } else {
    const std::vector<double> d(kept.begin(), kept.end());
    w.add_matrix("kept", d.data(), {std::int64_t(d.size())}, dtype);
  }
  if (!grids.empty()) w.set_metadata("grids", grids);
  w.write(path);
}

TEST(CliEval, ScoresAKeptFileByHand) {
  const HandLabels h;
  // Frame 0 keeps {0, 2}: recall (1 + 1) / 3; camera share (w0 + w1) / 2 = 1/2; focused
  // recall y0·w0 + y2·w1 = 1 over Σ y·w = 1 (only token 0 is relevant in a camera that
  // matters) = 1.
  const std::string csv = tmp("eval_hand_kept.csv");
  write_text(csv, "index,view,row,col,score\n0,0,0,0,0.9\n2,1,0,0,\n");
  nlohmann::json j = run_json("eval --labels " + h.path + " --kept " + csv + " --frame 0");
  EXPECT_DOUBLE_EQ(j.at("recall").get<double>(), 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(j.at("camera_share").get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(j.at("focused_recall").get<double>(), 1.0);
  EXPECT_EQ(j.at("K").get<double>(), 2.0);
  EXPECT_EQ(j.at("frames"), 1);
  EXPECT_EQ(j.at("episode"), 4);
  EXPECT_EQ(j.at("relevant").get<double>(), 3.0);
  EXPECT_EQ(j.at("focused").get<double>(), 1.0);
  // The same selection as an I64 file, and as an F64 file of older prune --output.
  const std::string i64 = tmp("eval_hand_kept.safetensors");
  write_kept(i64, {0, 2}, "1x2,1x2");
  EXPECT_EQ(run_json("eval --labels " + h.path + " --kept " + i64 + " --frame 0").at("recall"),
            j.at("recall"));
  const std::string f64 = tmp("eval_hand_kept_f64.safetensors");
  write_kept(f64, {0, 2}, "", io::Dtype::F64);
  EXPECT_EQ(run_json("eval --labels " + h.path + " --kept " + f64 + " --frame 0 --episode 4")
                .at("focused_recall"),
            j.at("focused_recall"));
  // Frame 1 keeps {3}: nothing relevant kept (recall 0 of 1), the camera matters (share
  // 1), focused recall 0 of y1·w0 = 1.
  write_kept(i64, {3});
  j = run_json("eval --labels " + h.path + " --kept " + i64 + " --frame 1");
  EXPECT_DOUBLE_EQ(j.at("recall").get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(j.at("camera_share").get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(j.at("focused_recall").get<double>(), 0.0);
  // Text: a few lines for people.
  const CliRun t =
      bfa_cli("eval --labels " + h.path + " --kept " + csv + " --frame 0 --format text");
  ASSERT_EQ(t.status, 0) << t.err;
  EXPECT_EQ(std::count(t.out.begin(), t.out.end(), '\n'), 5) << t.out;
  EXPECT_NE(t.out.find("recall          0.6667  (2.0 of 3.0 task-relevant tokens kept)"),
            std::string::npos)
      << t.out;
  EXPECT_NE(t.out.find("camera share    0.5000"), std::string::npos) << t.out;
  EXPECT_NE(t.out.find("focused recall  1.0000"), std::string::npos) << t.out;
}

TEST(CliEval, RefusesBadInputNamingTheOptionOrTheFile) {
  const HandLabels h;
  const std::string kept = tmp("eval_bad_kept.safetensors");
  write_kept(kept, {0, 2});
  const std::string base = "eval --labels " + h.path + " --kept " + kept;
  // Usage errors (exit 2) name the option and the value.
  expect_one_line_error(bfa_cli(base), 2, "--frame is needed: episode 4");
  expect_one_line_error(bfa_cli(base + " --frame 2"), 2, "--frame 2 is not a frame of episode 4");
  expect_one_line_error(bfa_cli(base + " --frame 0 --episode 3"), 2,
                        "--episode 3: " + h.path + " has no episode 3");
  expect_one_line_error(bfa_cli(base + " --frame -1"), 2, "--frame");
  expect_one_line_error(bfa_cli(base + " --frame 0 --strategy flat"), 2, "--strategy configures");
  expect_one_line_error(bfa_cli(base + " --frame 0 --format yaml"), 2, "yaml");
  expect_one_line_error(bfa_cli("eval --labels " + h.path), 2, "needs --kept FILE");
  expect_one_line_error(bfa_cli("eval --labels " + h.path + " --features " + kept), 2, "--weights");
  expect_one_line_error(bfa_cli(base + " --frame 0 --features " + kept), 2, "--features");
  // The file is at fault (exit 1): named, with the value.
  write_kept(kept, {0, 4});
  expect_one_line_error(bfa_cli(base + " --frame 0"), 1,
                        kept + ": kept index 4 (entry 1) is outside [0, N) with N=4");
  write_kept(kept, {2, 2});
  expect_one_line_error(bfa_cli(base + " --frame 0"), 1, "kept index 2 appears twice");
  write_kept(kept, {0}, "2x2");
  expect_one_line_error(bfa_cli(base + " --frame 0"), 1,
                        "was written for grids 2x2 but " + h.path + " has grids 1x2,1x2");
  const std::string csv = tmp("eval_bad_kept.csv");
  write_text(csv, "index,view,row,col,score\n2,0,0,2,\n");
  expect_one_line_error(bfa_cli("eval --labels " + h.path + " --kept " + csv + " --frame 0"), 1,
                        "index 2 is view 1 row 0 col 0");
  write_text(csv, "g,v\n1,0\n");
  expect_one_line_error(bfa_cli("eval --labels " + h.path + " --kept " + csv + " --frame 0"), 1,
                        "starts with the header 'index,view,row,col,score'");
  write_text(csv, "index,view,row,col,score\n1,0,zero,1\n");
  expect_one_line_error(bfa_cli("eval --labels " + h.path + " --kept " + csv + " --frame 0"), 1,
                        "line 2 '1,0,zero,1' is not index,view,row,col,score");
}

// A strategy over every labelled frame: the heads score the features, the strategy keeps,
// and the metrics equal sums taken here over the kept indices of the library's pruner.
TEST(CliEval, ScoresAStrategyOnEveryLabelledFrame) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  const std::vector<EpisodeLabels> labels = make_task_labels(layout, 4, 6, 21);
  const Features features = make_features(layout, labels, 16, 22);
  const std::string lp = tmp("eval_strat_labels.safetensors");
  const std::string fp = tmp("eval_strat_features.safetensors");
  const std::string hp = tmp("eval_strat_heads.safetensors");
  write_labels(lp, layout, labels);
  write_features(fp, layout, features);
  io::save_heads(hp, Heads<float>::random(16, 3, 16, {8}, {8}, Activation::gelu, 3));
  const nlohmann::json j = run_json("eval --labels " + lp + " --features " + fp + " --weights " +
                                    hp + " --episodes 1,3 --beta 0.5");
  EXPECT_EQ(j.at("episodes"), nlohmann::json({1, 3}));
  EXPECT_EQ(j.at("frames"), 12);
  EXPECT_EQ(j.at("strategy"), "bfapp");
  // The oracle: the library's pruner, the sums by hand.
  PrunerOptions o;
  o.selection.beta = 0.5;
  Pruner<float> pruner(io::load_heads<float>(hp), layout, o);
  double rel = 0, rel_kept = 0, kept = 0, kept_w = 0, foc = 0, foc_kept = 0;
  for (const Index e : {1, 3})
    for (Index f = 0; f < 6; ++f) {
      const RowMatrixX<float> obs = features.tokens.at(e).middleRows(f * 48, 48);
      const auto& s = pruner.select(token_map(obs));
      const EpisodeLabels& l = labels[std::size_t(e)];
      for (Index g = 0; g < 48; ++g) {
        rel += l.patch(f, g);
        foc += l.patch(f, g) * l.view(f, layout.view_of(g));
      }
      for (const Index g : s.kept) {
        rel_kept += l.patch(f, g);
        foc_kept += l.patch(f, g) * l.view(f, layout.view_of(g));
        kept_w += l.view(f, layout.view_of(g));
        kept += 1;
      }
    }
  EXPECT_DOUBLE_EQ(j.at("recall").get<double>(), rel_kept / rel);
  EXPECT_DOUBLE_EQ(j.at("camera_share").get<double>(), kept_w / kept);
  EXPECT_DOUBLE_EQ(j.at("focused_recall").get<double>(), foc_kept / foc);
  EXPECT_DOUBLE_EQ(j.at("K").get<double>(), kept / 12);
  // Another strategy, and one that cannot run on features.
  const nlohmann::json r = run_json("eval --labels " + lp + " --features " + fp + " --weights " +
                                    hp + " --strategy random --seed 4");
  EXPECT_EQ(r.at("frames"), 24);
  EXPECT_EQ(r.at("strategy"), "random");
  expect_one_line_error(bfa_cli("eval --labels " + lp + " --features " + fp + " --weights " + hp +
                                " --strategy topk_external"),
                        2, "--strategy topk_external ranks external scores");
  expect_one_line_error(
      bfa_cli("eval --labels " + lp + " --features " + fp + " --weights " + hp + " --episodes 9"),
      2, "--episodes names episode 9");
  expect_one_line_error(
      bfa_cli("eval --labels " + lp + " --features " + fp + " --weights " + hp + " --beta 2"), 2,
      "--beta 2 is outside [0, 1)");
}

// ---------------------------------------------------------------------------------------
// train: progress times, early stopping (docs/cli.md "Training progress and early stopping")

TEST(CliTrain, EarlyStoppingKeepsTheBestEpochOnlyWhenAsked) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  const std::vector<EpisodeLabels> labels = make_task_labels(layout, 4, 6, 31);
  const std::string lp = tmp("stop_labels.safetensors");
  const std::string fp = tmp("stop_features.safetensors");
  write_labels(lp, layout, labels);
  write_features(fp, layout, make_features(layout, labels, 8, 32));
  const std::string common = "train --features " + fp + " --labels " + lp +
                             " --hidden 4 --inter-hidden 4 --batch 8 --lr 1e-2 --seed 3";
  const auto bytes_of = [](const std::string& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  };
  // Without the flags: every epoch, no new JSON keys; the progress lines carry the times.
  const std::string h4 = tmp("stop_h4.safetensors");
  CliRun run;
  nlohmann::json j = run_json(common + " --epochs 4 --output " + h4, &run);
  EXPECT_FALSE(j.contains("best_epoch"));
  EXPECT_FALSE(j.contains("stopped_early"));
  EXPECT_EQ(std::count(run.err.begin(), run.err.end(), '\n'), 5) << run.err;
  EXPECT_NE(run.err.find("epoch 1/4"), std::string::npos) << run.err;
  EXPECT_NE(run.err.find(" left\n"), std::string::npos) << run.err;
  EXPECT_NE(run.err.find("epoch 4/4"), std::string::npos) << run.err;

  // min-delta above any loss: only epoch 1 improves; patience 2 stops after epoch 3.
  const std::string stop = tmp("stop_patience.safetensors");
  j = run_json(common + " --epochs 10 --patience 2 --min-delta 1e9 --output " + stop, &run);
  EXPECT_EQ(j.at("epochs_run"), 3);
  EXPECT_EQ(j.at("stopped_early"), true);
  EXPECT_EQ(j.at("best_epoch"), 1);
  EXPECT_EQ(j.at("weights_from_epoch"), 3);
  EXPECT_EQ(j.at("epochs"), 10);
  EXPECT_NE(run.err.find("stopped after epoch 3"), std::string::npos) << run.err;
  EXPECT_EQ(run.err.find("epoch 4/10"), std::string::npos) << run.err;
  // ... the weights are those of a plain 3-epoch run; with --keep-best of a 1-epoch run.
  const std::string h3 = tmp("stop_h3.safetensors"), h1 = tmp("stop_h1.safetensors");
  run_json(common + " --epochs 3 --output " + h3);
  run_json(common + " --epochs 1 --output " + h1);
  EXPECT_EQ(bytes_of(stop), bytes_of(h3));
  const std::string best = tmp("stop_best.safetensors");
  const nlohmann::json jb =
      run_json(common + " --epochs 10 --patience 2 --min-delta 1e9 --keep-best --output " + best);
  EXPECT_EQ(jb.at("weights_from_epoch"), 1);
  EXPECT_EQ(bytes_of(best), bytes_of(h1));
  const nlohmann::json j1 = run_json(common + " --epochs 1 --output " + h1);
  EXPECT_EQ(jb.at("heldout"), j1.at("heldout"));  // the scores of the weights written
  // --keep-best alone runs every epoch.
  const nlohmann::json jk = run_json(common + " --epochs 4 --keep-best --output " + best);
  EXPECT_EQ(jk.at("epochs_run"), 4);
  EXPECT_EQ(jk.at("stopped_early"), false);

  // Bad values: exit 2, naming the option and the value.
  expect_one_line_error(bfa_cli(common + " --patience -1 --output " + best), 2, "--patience");
  expect_one_line_error(bfa_cli(common + " --patience -1 --output " + best), 2, "-1");
  expect_one_line_error(bfa_cli(common + " --min-delta -0.5 --output " + best), 2, "--min-delta");
  expect_one_line_error(bfa_cli(common + " --min-delta nan --output " + best), 2, "nan");
  expect_one_line_error(
      bfa_cli(common + " --patience 2 --heldout-fraction 0 --output " + best), 2,
      "--patience 2 judges epochs by the held-out loss, but no episode is held out");
  expect_one_line_error(bfa_cli(common + " --keep-best --heldout-fraction 0 --output " + best), 2,
                        "--keep-best judges epochs");
}

TEST(CliPipelineHelp, ListsTheNewCommands) {
  CliRun r = bfa_cli("--help");
  EXPECT_EQ(r.status, 0);
  for (const char* c : {"annotate", "train", "viz", "eval"})
    EXPECT_NE(r.out.find(c), std::string::npos) << c;
#if BFA_TEST_VIZ
  r = bfa_cli("viz --help");
  EXPECT_EQ(r.status, 0);
  for (const char* c : {"heatmap", "overlay", "select", "timeline"})
    EXPECT_NE(r.out.find(c), std::string::npos) << c;
#endif
  r = bfa_cli("train --help");
  EXPECT_NE(r.out.find("--heldout-fraction"), std::string::npos);
}

}  // namespace
}  // namespace bfa
