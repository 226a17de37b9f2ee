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

TEST(Quality, BfappBeatsRandomAndFlatOnRelevantRecallAtEqualK) {
  QualityOptions o;  // the demo's embedded default
  o.timing_repeats = 1;
  const QualityReport r = run_quality(o);
  EXPECT_EQ(r.budget, 295);
  EXPECT_DOUBLE_EQ(r.annotation_agreement, 1.0);  // annotate() reproduces the ground truth
  ASSERT_EQ(r.rows.size(), 10u);
  EXPECT_EQ(r.rows.front().strategy, "no_inter");  // the paper's ablation order
  const QualityRow &bfapp = row(r, "bfapp"), &flat = row(r, "flat"), &random = row(r, "random");
  EXPECT_EQ(bfapp.mean_k, 295);
  EXPECT_EQ(flat.mean_k, 295);
  EXPECT_EQ(random.mean_k, 295);
  // Measured with seed 1 (and seeds 2-5): bfapp 0.78-0.81, flat 0.74-0.78, random 0.38-0.39.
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
