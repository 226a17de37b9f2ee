// The quality benchmark behind `bfa demo`: computed, not fixed, and BFA++ ahead of the
// baselines it must beat at equal K.
#include "bfa/quality.hpp"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

namespace bfa {
namespace {

const QualityRow& row(const QualityReport& r, const std::string& name) {
  for (const QualityRow& x : r.rows)
    if (x.strategy == name) return x;
  throw std::runtime_error("no row " + name);
}

// The demo's embedded default, run once: ctest runs every TEST in a process of its own, so
// the checks on it share one TEST (one training run in the suite, not three).
const QualityReport& demo_report() {
  static const QualityReport r = [] {
    QualityOptions o;
    o.timing_repeats = 1;
    return run_quality(o);
  }();
  return r;
}

void bfapp_beats_random_and_flat_on_relevant_recall_at_equal_k() {
  const QualityReport& r = demo_report();
  EXPECT_EQ(r.budget, 295);
  EXPECT_DOUBLE_EQ(r.annotation_agreement, 1.0);  // annotate() reproduces the ground truth
  ASSERT_EQ(r.rows.size(), 10u);
  EXPECT_EQ(r.rows.front().strategy, "no_inter");  // the paper's ablation order
  const QualityRow &bfapp = row(r, "bfapp"), &flat = row(r, "flat"), &random = row(r, "random");
  EXPECT_EQ(bfapp.mean_k, 295);
  EXPECT_EQ(flat.mean_k, 295);
  EXPECT_EQ(random.mean_k, 295);
  // Measured with seed 1: bfapp 0.754, flat 0.709, random 0.389 (bfa demo; seeds 2-5 in
  // docs/strategies.md).
  EXPECT_GT(bfapp.recall, flat.recall + 0.01);
  EXPECT_GT(bfapp.recall, random.recall + 0.2);
  EXPECT_TRUE(row(r, "adaptive_ratio").adaptive);
  EXPECT_TRUE(row(r, "pool").pooled);
  EXPECT_LE(row(r, "pool").mean_k, 295);
  // Training made progress and the report serialises.
  EXPECT_LT(r.epochs.back().train_loss, r.epochs.front().train_loss);
  const auto j = nlohmann::json::parse(quality_json(r));
  EXPECT_EQ(j["rows"].size(), 10u);
  EXPECT_NE(quality_markdown(r).find("| Our BFA++ | `bfapp` |"), std::string::npos);
}

// The Inter-IP must tell the two wrist cameras apart (issue 15): each wrist's view
// decisions agree with its labels on at least 95 % of the held-out frames, and its S_inter
// is high while its own arm interacts and low while only the other arm does. Measured at
// seed 1: view accuracy 1.000 / 0.972 / 0.967 (seeds 2-5: wrists 0.956-0.983); gaps
// 0.721 (left wrist, 0.921 against 0.200) and 0.882 (right, 0.976 against 0.094). Each
// earlier state fails here: the scene with fixed fingers and 8 epochs gave 0.944 / 0.944
// (left gap 0.171), and 16 epochs on that scene 0.917 / 0.928 at seed 2; the carried
// object at table depth with 135 training steps gave 0.750 / 0.850 (left gap -0.227).
void inter_ip_separates_the_wrist_cameras() {
  const QualityReport& r = demo_report();
  ASSERT_EQ(r.view_accuracy.size(), 3u);
  ASSERT_EQ(r.wrists.size(), 2u);
  EXPECT_GE(r.view_accuracy[0], 0.99);  // the head camera always matters
  for (std::size_t a = 0; a < 2; ++a) {
    SCOPED_TRACE("wrist of arm " + std::to_string(a));
    const WristSeparation& w = r.wrists[a];
    EXPECT_GE(r.view_accuracy[1 + a], 0.95);
    ASSERT_GT(w.own_frames, 0);
    ASSERT_GT(w.other_only_frames, 0);
    EXPECT_GT(w.own, 0.85);
    EXPECT_GT(w.gap, 0.5);  // own − other_only
  }
  // The Intra-IP ranks as well as the scene's tokens allow one token at a time: within
  // 0.02 of the ranking by the scene's own directions (measured: 0.652 against 0.651).
  EXPECT_GT(r.intra_topk_oracle, 0.5);
  EXPECT_LT(r.intra_topk_oracle, 1.0);
  EXPECT_GT(r.heads_heldout.topk_recall, r.intra_topk_oracle - 0.02);
  // The heads' table reports every camera and the intra head's ranking.
  const std::string md = heads_markdown(r);
  EXPECT_NE(md.find("top-k recall"), std::string::npos);
  EXPECT_NE(md.find("scene's own gripper and target directions"), std::string::npos);
  const auto j = nlohmann::json::parse(quality_json(r));
  EXPECT_EQ(j["wrists"].size(), 2u);
  EXPECT_EQ(j["heads_heldout"]["topk_recall_projection_oracle"].get<double>(),
            r.intra_topk_oracle);
}

// What BFA++ is for: the task-relevant tokens of the cameras that matter in each frame.
// Measured at seed 1 (bfa demo): bfapp 0.940, no_inter 0.887, flat 0.955, random 0.384
// (seeds 2-5: bfapp 0.917-0.936, no_inter 0.864-0.878, flat 0.934-0.955). `flat` leads
// here; see docs/strategies.md for why.
void bfapp_keeps_the_relevant_tokens_of_the_cameras_that_matter() {
  const QualityReport& r = demo_report();
  const QualityRow &bfapp = row(r, "bfapp"), &no_inter = row(r, "no_inter"),
                   &random = row(r, "random");
  EXPECT_GT(bfapp.focused_recall, no_inter.focused_recall + 0.03);
  EXPECT_GT(bfapp.focused_recall, random.focused_recall + 0.3);
  EXPECT_GT(bfapp.camera_share, no_inter.camera_share + 0.1);
  for (const QualityRow& x : r.rows) {
    EXPECT_GE(x.focused_recall, 0.0) << x.strategy;
    EXPECT_LE(x.focused_recall, 1.0) << x.strategy;
  }
}

TEST(Quality, TheDemoDefault) {
  {
    SCOPED_TRACE("BFA++ beats random and flat on relevant recall at equal K");
    bfapp_beats_random_and_flat_on_relevant_recall_at_equal_k();
  }
  {
    SCOPED_TRACE("the Inter-IP separates the wrist cameras");
    inter_ip_separates_the_wrist_cameras();
  }
  {
    SCOPED_TRACE("BFA++ keeps the relevant tokens of the cameras that matter");
    bfapp_keeps_the_relevant_tokens_of_the_cameras_that_matter();
  }
}

TEST(Quality, AnotherSeedGivesOtherNumbers) {
  QualityOptions o;
  o.train_episodes = 2;
  o.heldout_episodes = 1;
  o.scene.num_frames = 16;
  o.train.epochs = 2;
  o.timing_repeats = 1;
  o.strategies = {"bfapp", "random"};
  const QualityReport a = run_quality(o);
  const QualityReport b = run_quality(o);
  o.seed = 2;
  const QualityReport c = run_quality(o);
  EXPECT_EQ(a.rows[0].recall, b.rows[0].recall);  // deterministic
  EXPECT_NE(a.rows[0].recall, c.rows[0].recall);
  EXPECT_NE(a.epochs.back().train_loss, c.epochs.back().train_loss);
}

}  // namespace
}  // namespace bfa
