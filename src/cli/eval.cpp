// bfa eval: how well a selection keeps what the user's labels call relevant. The metrics
// are the quality benchmark's (bfa::SelectionCounts, quality.hpp), computed on the
// user's own labels file instead of synthetic scenes.
#include <cstdio>
#include <iostream>
#include <memory>
#include <set>
#include <sstream>

#include "../io/messages.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/quality.hpp"
#include "bfa/strategies.hpp"
#include "commands.hpp"
#include "episode_files.hpp"

namespace bfa::cli {
namespace {

using io::messages::shown;

struct EvalArgs {
  std::string labels, kept, features, weights, episodes, format = "json";
  Index episode = -1, frame = -1;  // -1: not given
};

// The row of the labels file a kept-indices file is scored against.
const EpisodeLabels& pick_episode(const LabelsFile& labels, const EvalArgs& a) {
  if (a.episode < 0) {
    if (labels.episodes.size() != 1) {
      std::string list;
      for (const EpisodeLabels& e : labels.episodes)
        list += (list.empty() ? "" : ",") + std::to_string(e.episode);
      throw UsageError("--episode is needed: " + shown(a.labels, 300) + " holds " +
                       std::to_string(labels.episodes.size()) + " episodes (" + shown(list, 200) +
                       ")");
    }
    return labels.episodes.front();
  }
  for (const EpisodeLabels& e : labels.episodes)
    if (e.episode == a.episode) return e;
  throw UsageError("--episode " + std::to_string(a.episode) + ": " + shown(a.labels, 300) +
                   " has no episode " + std::to_string(a.episode));
}

nlohmann::json counts_json(const SelectionCounts& c) {
  return {{"frames", c.frames},
          {"K", c.mean_k()},
          {"recall", c.recall()},
          {"camera_share", c.camera_share()},
          {"focused_recall", c.focused_recall()},
          {"relevant", c.relevant},
          {"relevant_kept", c.relevant_kept},
          {"focused", c.focused},
          {"focused_kept", c.focused_kept},
          {"kept", c.kept},
          {"kept_from_cameras_that_matter", c.kept_important}};
}

std::string counts_text(const std::string& what, const SelectionCounts& c) {
  std::ostringstream o;
  char line[200];
  o << what << "\n";
  std::snprintf(line, sizeof line, "K               %.2f per frame\n", c.mean_k());
  o << line;
  std::snprintf(line, sizeof line,
                "recall          %.4f  (%.1f of %.1f task-relevant tokens kept)\n", c.recall(),
                c.relevant_kept, c.relevant);
  o << line;
  std::snprintf(line, sizeof line,
                "camera share    %.4f  (%.1f of %.0f kept tokens from cameras that matter)\n",
                c.camera_share(), c.kept_important, c.kept);
  o << line;
  std::snprintf(line, sizeof line,
                "focused recall  %.4f  (%.1f of %.1f relevant tokens of cameras that matter "
                "kept)\n",
                c.focused_recall(), c.focused_kept, c.focused);
  o << line;
  return o.str();
}

void print(const EvalArgs& a, const nlohmann::json& j, const std::string& what,
           const SelectionCounts& c) {
  if (a.format == "text")
    std::cout << counts_text(what, c);
  else
    print_json(j);
}

// One frame: a kept-indices file from `select --output` or `prune --output`.
void eval_kept(const EvalArgs& a, const LabelsFile& labels) {
  const EpisodeLabels& e = pick_episode(labels, a);
  Index frame = a.frame;
  if (frame < 0) {
    if (e.num_frames() != 1)
      throw UsageError("--frame is needed: episode " + std::to_string(e.episode) + " of " +
                       shown(a.labels, 300) + " has " + std::to_string(e.num_frames()) + " frames");
    frame = 0;
  }
  if (frame >= e.num_frames())
    throw UsageError("--frame " + std::to_string(frame) + " is not a frame of episode " +
                     std::to_string(e.episode) + ": it has " + std::to_string(e.num_frames()) +
                     " frames (0 .. " + std::to_string(e.num_frames() - 1) + ")");
  const KeptFile k = read_kept_file(a.kept);
  check_kept(k, labels.layout, a.labels);
  SelectionCounts c;
  c.add_kept(labels.layout, k.kept, e.patch.row(frame).data(), e.view.row(frame).data());
  nlohmann::json j = counts_json(c);
  j["labels"] = a.labels;
  j["kept_file"] = a.kept;
  j["episode"] = e.episode;
  j["frame"] = frame;
  print(a, j,
        "bfa eval: " + shown(a.kept, 300) + " against episode " + std::to_string(e.episode) +
            " frame " + std::to_string(frame) + " of " + shown(a.labels, 300),
        c);
}

// Every labelled frame: the heads score the features, the strategy selects, the labels
// judge.
void eval_strategy(const EvalArgs& a, const SelectionArgs& sa, const LabelsFile& labels) {
  const FeaturesFile features = FeaturesFile::open(a.features);
  check_agreement(features, labels);
  const ViewLayout& layout = labels.layout;
  check_saw_limit(layout, a.features, !sa.no_saw);
  std::set<Index> chosen;
  if (!a.episodes.empty()) {
    for (const Index e : parse_index_list(a.episodes, "--episodes", 0)) {
      if (!features.has_episode(e))
        throw UsageError("--episodes names episode " + std::to_string(e) + " but " +
                         shown(a.features, 300) + " has no such episode");
      chosen.insert(e);
    }
  }
  const SelectionOptions so = to_options(sa, layout.num_views());
  const Index d = features.token_dim();
  io::HeadsExpectation expect;
  expect.token_dim = d;
  expect.num_views = layout.num_views();
  expect.summary_dim = features.cls_dim() > 0 ? features.cls_dim() : d;
  PrunerOptions po;
  po.selection = so;
  Pruner<float> pruner(io::load_heads<float>(a.weights, expect), layout, po);
  StrategyOptions sto;
  sto.selection = so;
  sto.seed = sa.seed;
  sto.token_dim = d;
  auto strategy = make_strategy(sa.strategy, layout, sto);
  if (strategy->needs().external)
    throw UsageError("--strategy " + sa.strategy +
                     " ranks external scores, which a features file does not hold: select with "
                     "bfa select --output FILE and score that file with bfa eval --kept FILE");
  StrategyResult r = strategy->make_result();
  const Index n = layout.num_tokens(), v = layout.num_views();
  SelectionCounts c;
  std::vector<Index> used;
  RowMatrixX<float> obs(n, d), cls;
  for (const EpisodeLabels& e : labels.episodes) {
    if (!chosen.empty() && chosen.count(e.episode) == 0) continue;
    used.push_back(e.episode);
    const RowMatrixX<float> tokens = features.tokens(e.episode);
    const RowMatrixX<float> all_cls = features.cls(e.episode);
    for (Index f = 0; f < e.num_frames(); ++f) {
      obs = tokens.middleRows(f * n, n);
      const Selection* s = nullptr;
      if (all_cls.size() > 0) {
        cls = all_cls.middleRows(f * v, v);
        s = &pruner.select(token_map(obs), token_map(cls));
      } else {
        s = &pruner.select(token_map(obs));
      }
      StrategyInputs in;
      in.intra = s->intra;
      in.inter = s->inter;
      in.tokens = token_map(obs);
      strategy->run(in, r);
      c.add(layout, r, e.patch.row(f).data(), e.view.row(f).data());
    }
  }
  nlohmann::json j = counts_json(c);
  j["labels"] = a.labels;
  j["features"] = a.features;
  j["weights"] = a.weights;
  j["strategy"] = sa.strategy;
  j["episodes"] = used;
  std::string list;
  for (const Index e : used) list += (list.empty() ? "" : ",") + std::to_string(e);
  print(a, j,
        "bfa eval: strategy " + sa.strategy + " on " + std::to_string(c.frames) +
            " frames (episodes " + shown(list, 200) + ") of " + shown(a.labels, 300),
        c);
}

}  // namespace

void add_eval(CLI::App& root) {
  auto a = std::make_shared<EvalArgs>();
  auto sa = std::make_shared<SelectionArgs>();
  CLI::App* cmd = root.add_subcommand(
      "eval",
      "Score a selection against your labels file (from bfa annotate): recall (share of the "
      "task-relevant tokens kept), camera share (share of the kept tokens from cameras that "
      "matter in the frame) and focused recall (relevant tokens of those cameras kept), as "
      "bfa demo reports them. Either one frame's kept indices (--kept, a file from select or "
      "prune --output) or a strategy run over every labelled frame (--features, --weights). "
      "Prints JSON, or with --format text a summary.");
  cmd->add_option("--labels", a->labels, "labels file from bfa annotate (safetensors)")->required();
  CLI::Option* kept = cmd->add_option(
      "--kept", a->kept,
      "kept indices of one frame: select/prune --output file (safetensors or .csv)");
  cmd->add_option("--episode", a->episode,
                  "with --kept: the labels' episode of that frame (default: the only one)")
      ->check(CLI::NonNegativeNumber)
      ->needs(kept);
  cmd->add_option("--frame", a->frame,
                  "with --kept: the frame within the episode (default: 0 when it has one)")
      ->check(CLI::NonNegativeNumber)
      ->needs(kept);
  CLI::Option* features =
      cmd->add_option("--features", a->features,
                      "features file (as for bfa train): the heads score every labelled frame")
          ->excludes(kept);
  CLI::Option* weights =
      cmd->add_option("--weights", a->weights, "heads file (as for bfa prune), with --features")
          ->excludes(kept);
  features->needs(weights);
  weights->needs(features);
  cmd->add_option("--episodes", a->episodes,
                  "with --features: the episodes to score, comma-separated (default: all)")
      ->needs(features);
  add_selection_options(*cmd, *sa);
  add_format_option(*cmd, a->format);
  cmd->callback([a, sa, cmd] {
    if (a->kept.empty() && a->features.empty())
      throw UsageError(
          "bfa eval needs --kept FILE (one frame's selection) or --features FILE "
          "--weights FILE (a strategy on every labelled frame)");
    if (!a->kept.empty())
      for (const char* name :
           {"--alpha", "--beta", "--eps", "--norm", "--no-saw", "--strategy", "--seed", "--strict"})
        if (cmd->get_option(name)->count() > 0)
          throw UsageError(std::string(name) +
                           " configures a strategy run with --features/--weights; with --kept "
                           "the selection is already made");
    const LabelsFile labels = load_labels(a->labels);
    if (!a->kept.empty())
      eval_kept(*a, labels);
    else
      eval_strategy(*a, *sa, labels);
  });
}

}  // namespace bfa::cli
