#pragma once
/// @file quality.hpp
/// The quality benchmark: the paper's comparison, on seeded synthetic scenes.
///
/// Makes training and held-out episodes (synthetic.hpp), labels them from their boxes and
/// arm phases (annotate.hpp), fits both heads on the training frames (train.hpp), then
/// runs every strategy (strategies.hpp) on every held-out frame at the same budget and
/// reports, row by row in the order of the paper's ablation table:
///  - recall: the share of task-relevant tokens (patch label 1) that are kept;
///  - camera share: the share of kept tokens that come from a camera that matters in that
///    frame (view label 1: the head camera, and a wrist camera while its arm interacts);
///  - focused recall: the share of task-relevant tokens of the cameras that matter in that
///    frame (patch label 1 and view label 1) that are kept — what BFA++ is for;
///  - K (the mean output size where a strategy's size is adaptive) and time per call.
/// `bfa demo` prints this table; docs/strategies.md defines the metrics for `pool`.

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "bfa/heads.hpp"
#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"
#include "bfa/strategies.hpp"
#include "bfa/synthetic.hpp"
#include "bfa/train.hpp"

namespace bfa {

/// The counts behind the benchmark's metrics, summed over frames: what `run_quality`
/// scores every strategy with and what `bfa eval` scores a user's selection with, against
/// a frame's patch labels y_g (N values) and view labels w_v (V values), 0/1 or soft in
/// [0, 1]. With v(g) the view of token g, over all frames added:
///  - recall()         = Σ_kept y_g / Σ_all y_g (1 when no token is relevant);
///  - camera_share()   = Σ_kept w_v(g) / #kept (0 when nothing is kept);
///  - focused_recall() = Σ_kept y_g·w_v(g) / Σ_all y_g·w_v(g) (1 when that sum is 0);
///  - mean_k()         = output rows per frame.
/// Pooled rows (strategy `pool`) are credited per cell: a cell adds the share of its
/// tokens that are relevant, so only full resolution earns full credit (docs/strategies.md).
struct SelectionCounts {
  double relevant = 0, relevant_kept = 0, kept = 0, kept_important = 0, outputs = 0;
  double focused = 0, focused_kept = 0;  ///< relevant tokens of the cameras that matter
  Index frames = 0;

  /// Adds one frame's kept token indices (global, docs/semantics.md).
  /// @throws InvalidArgument when an index is outside [0, N).
  void add_kept(const ViewLayout& layout, const std::vector<Index>& kept, const float* patch_labels,
                const float* view_labels);
  /// Adds one frame's strategy output: its kept indices, or its pooled rows.
  void add(const ViewLayout& layout, const StrategyResult& result, const float* patch_labels,
           const float* view_labels);

  double recall() const noexcept { return relevant > 0 ? relevant_kept / relevant : 1.0; }
  double camera_share() const noexcept { return kept > 0 ? kept_important / kept : 0.0; }
  double focused_recall() const noexcept { return focused > 0 ? focused_kept / focused : 1.0; }
  double mean_k() const noexcept { return frames > 0 ? outputs / double(frames) : 0.0; }
};

/// Knobs of the benchmark (defaults: the demo's embedded configuration).
struct QualityOptions {
  SceneOptions scene;          ///< pi0 geometry by default (3 views of 16x16), D = 64
  Index train_episodes = 10;   ///< episodes the heads are fitted on
  Index heldout_episodes = 3;  ///< episodes every strategy is scored on
  std::uint64_t seed = 1;      ///< episodes, heads' initialisation, `random`
  Index intra_hidden = 64;     ///< Intra-IP: D -> intra_hidden -> 1
  Index inter_hidden = 32;     ///< Inter-IP: V·D -> inter_hidden -> V
  Activation activation = Activation::gelu;
  TrainOptions train = default_train();
  SelectionOptions selection;  ///< α, β, SAW: paper defaults
  /// The trained heads' GEMM arithmetic on the held-out frames (training is fp32).
  HeadPrecision head_precision = HeadPrecision::fp32;
  bool force_head_precision = false;  ///< PrunerOptions::force_head_precision
  /// PrunerOptions::rescore_fraction (the cut tokens re-scored in fp32)
  double rescore_fraction = PrunerOptions{}.rescore_fraction;
  std::vector<std::string> strategies;  ///< empty: strategy_names()
  Index timing_repeats = 3;             ///< calls per held-out frame timed for each strategy

  static TrainOptions default_train() {
    TrainOptions t;
    // 16 epochs of batch 8 at lr 1e-2 over 10 episodes (600 frames): 1200 Adam steps. With
    // the earlier 6 epochs of batch 16 at 3e-3 over 6 episodes (135 steps) the Inter-IP had
    // not learnt to read each wrist's own summary and followed the other arm; at 8 epochs
    // (600 steps) it still leant on the other wrist where the two arms' phases overlap in
    // the training episodes (issue 15, docs/strategies.md).
    t.epochs = 16;
    t.batch_size = 8;
    t.learning_rate = 1e-2;
    return t;
  }
};

/// One row of the table.
struct QualityRow {
  std::string strategy;     ///< make_strategy name
  std::string label;        ///< the paper's row label
  double recall = 0;        ///< kept relevant tokens / relevant tokens, over held-out frames
  double camera_share = 0;  ///< kept tokens from cameras that matter / kept tokens
  /// Kept tokens with patch label 1 in a view with view label 1 / tokens with both labels 1,
  /// over held-out frames (pooled rows: credit as for `recall`, docs/strategies.md).
  double focused_recall = 0;
  double mean_k = 0;      ///< mean output size (K unless adaptive)
  bool adaptive = false;  ///< the output size depends on the scores
  bool pooled = false;    ///< outputs are pooled rows, not input tokens
  double p50_us = 0;      ///< median time of one strategy call (scores given)
  double p99_us = 0;
};

/// How far the Inter-IP tells a wrist camera's phases apart, on the held-out frames: the
/// mean S_inter of arm a's wrist camera over the frames where arm a interacts (`own`),
/// and over the frames where arm a does not interact but another arm does
/// (`other_only`; with one arm: every frame where it does not interact). `gap` =
/// own − other_only (0 where either set of frames is empty).
struct WristSeparation {
  double own = 0;
  double other_only = 0;
  double gap = 0;
  Index own_frames = 0;
  Index other_only_frames = 0;
};

/// Everything the benchmark produced, for printing and pictures.
struct QualityReport {
  QualityOptions options;
  std::vector<Episode> train, heldout;
  double annotation_agreement = 0;  ///< share of patch labels where annotate() = ground truth
  std::vector<EpochReport> epochs;  ///< training progress
  EvalMetrics heads_heldout;        ///< the trained heads on the held-out frames
  /// Top-k recall (as EvalMetrics::topk_recall) of a ranking that knows the scene: each
  /// held-out token scored by the larger of its projections on the scene's gripper and
  /// target directions (SceneSignatures). A reference for the Intra-IP, which sees one
  /// token at a time and must learn those directions: what the tokens allow a per-token
  /// ranking, the noise and the patches a box only grazes included.
  double intra_topk_oracle = 0;
  /// Per camera: share of held-out frames where S_inter ≥ 0.5 agrees with view label ≥ 0.5.
  std::vector<double> view_accuracy;
  std::vector<WristSeparation> wrists;  ///< one per arm (camera 1 + a)
  Heads<float> heads;
  Index budget = 0;         ///< K of the configuration
  double heads_p50_us = 0;  ///< one Pruner::select call (heads + SAW + selection)
  std::vector<QualityRow> rows;
};

/// Progress lines ("episodes: ...", "train: epoch 3/6 ...") go to `progress` when given.
QualityReport run_quality(const QualityOptions& options,
                          const std::function<void(const std::string&)>& progress = {});

/// The table as GitHub-flavoured Markdown.
std::string quality_markdown(const QualityReport& report);

/// The heads' held-out quality as Markdown: per camera the view accuracy and each wrist's
/// S_inter separation (WristSeparation), then the Intra-IP's top-k recall.
std::string heads_markdown(const QualityReport& report);

/// The table and its context as one JSON document.
std::string quality_json(const QualityReport& report);

}  // namespace bfa
