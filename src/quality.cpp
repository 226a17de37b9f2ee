#include "bfa/quality.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numeric>
#include <sstream>

#include "bfa/annotate.hpp"
#include "bfa/pruner.hpp"
#include "bfa/strategies.hpp"

namespace bfa {
namespace {

using Clock = std::chrono::steady_clock;

double micros(Clock::duration d) {
  return std::chrono::duration<double, std::micro>(d).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(q * double(v.size())))];
}

// The episode's boxes as an annotation tool would have written them: target and gripper
// boxes label patches; the target also counts as an object for interaction detection.
BoxTable box_table(const Episode& e, Index episode) {
  BoxTable t;
  t.source = "synthetic episode " + std::to_string(e.seed);
  for (Index f = 0; f < e.num_frames(); ++f)
    for (Index v = 0; v < e.num_views(); ++v) {
      const ViewBoxes& b = e.frames[std::size_t(f)].boxes[std::size_t(v)];
      for (std::size_t a = 0; a < b.grippers.size(); ++a)
        if (!b.grippers[a].empty())
          t.boxes.push_back({episode, f, v, BoxKind::gripper, Index(a), b.grippers[a], 0});
      for (const Box& x : b.targets)
        if (!x.empty()) t.boxes.push_back({episode, f, v, BoxKind::target, -1, x, 0});
    }
  return t;
}

// The arm phases as manual phase intervals.
PhaseTable phase_table(const Episode& e, Index episode) {
  PhaseTable t;
  for (Index a = 0; a < e.num_arms(); ++a) {
    Index first = 0;
    for (Index f = 1; f <= e.num_frames(); ++f) {
      const Phase p = e.frames[std::size_t(first)].phases[std::size_t(a)];
      if (f == e.num_frames() || e.frames[std::size_t(f)].phases[std::size_t(a)] != p) {
        t.add({episode, a, p, first, f - 1});
        first = f;
      }
    }
  }
  return t;
}

// Labels every frame of `e` through annotate() and returns the share of patch labels that
// agree with the generator's ground truth.
double annotate_episode(const Episode& e, std::vector<Example<float>>& out) {
  AnnotationConfig config;
  for (Index v = 0; v < e.num_views(); ++v) config.views.push_back({e.layout.grid(v), e.patch, {}});
  config.roles = e.roles;
  config.label_objects = false;
  const PhaseTable phases = phase_table(e, 0);
  const std::vector<EpisodeLabels> labels = annotate(box_table(e, 0), config, &phases);
  const EpisodeLabels& l = labels.front();
  double agree = 0, total = 0;
  for (Index f = 0; f < e.num_frames(); ++f) {
    const Frame& fr = e.frames[std::size_t(f)];
    Example<float> x;
    x.tokens = fr.tokens;
    x.intra_labels = l.patch.row(f).transpose();
    x.inter_labels = l.view.row(f).transpose();
    for (Index n = 0; n < x.intra_labels.size(); ++n, ++total)
      agree += x.intra_labels[n] == fr.patch_labels[std::size_t(n)];
    out.push_back(std::move(x));
  }
  return total > 0 ? agree / total : 1.0;
}

// Rows of the pooled cells of one view: the AdaptiveAvgPool2d cell bounds.
Index cell_begin(Index i, Index in, Index out) {
  return (i * in) / out;
}
Index cell_end(Index i, Index in, Index out) {
  return ((i + 1) * in + out - 1) / out;
}

// Relevant tokens, and those of the views that matter in this frame: Σ_g y_g·w_v(g).
void count_relevant(const ViewLayout& layout, const float* patch, const float* view,
                    SelectionCounts& c) {
  for (Index g = 0; g < layout.num_tokens(); ++g) {
    const double y = patch[g];
    c.relevant += y;
    c.focused += y * view[layout.view_of(g)];
  }
}

}  // namespace

void SelectionCounts::add_kept(const ViewLayout& layout, const std::vector<Index>& kept_indices,
                               const float* patch, const float* view) {
  const Index n = layout.num_tokens();
  for (const Index g : kept_indices)
    BFA_CHECK(g >= 0 && g < n, "kept index ", g, " is outside [0, N) with N=", n);
  count_relevant(layout, patch, view, *this);
  for (const Index g : kept_indices) {
    const double y = patch[g];
    const double w = view[layout.view_of(g)];
    relevant_kept += y;
    focused_kept += y * w;
    kept_important += w;
  }
  kept += double(kept_indices.size());
  outputs += double(kept_indices.size());
  ++frames;
}

// For pooled rows a relevant token counts in proportion to the share of its cell it
// fills: full credit only at full resolution (docs/strategies.md).
void SelectionCounts::add(const ViewLayout& layout, const StrategyResult& r, const float* patch,
                          const float* view) {
  if (r.kind != OutputKind::pooled_rows) {
    add_kept(layout, r.kept, patch, view);
    return;
  }
  BFA_CHECK(Index(r.pooled_grids.size()) == layout.num_views(), "pooled output has ",
            r.pooled_grids.size(), " grids but the layout has V=", layout.num_views(), " views");
  count_relevant(layout, patch, view, *this);
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Grid in = layout.grid(v), out = r.pooled_grids[std::size_t(v)];
    for (Index i = 0; i < out.rows; ++i)
      for (Index j = 0; j < out.cols; ++j) {
        double rel = 0, size = 0;
        for (Index y = cell_begin(i, in.rows, out.rows); y < cell_end(i, in.rows, out.rows); ++y)
          for (Index x = cell_begin(j, in.cols, out.cols); x < cell_end(j, in.cols, out.cols);
               ++x) {
            rel += patch[layout.global(v, y, x)];
            size += 1;
          }
        relevant_kept += rel / size;
        focused_kept += rel / size * view[v];
        kept_important += view[v];
        kept += 1;
      }
  }
  outputs += double(r.pooled.rows());
  ++frames;
}

namespace {

// Top-k recall of the projection ranking (QualityReport::intra_topk_oracle), pooled over
// the frames as in evaluate(): per frame k = #relevant, ties to the smaller index.
double projection_topk_recall(const std::vector<Episode>& episodes) {
  double hits = 0, relevant = 0;
  std::vector<double> z;
  std::vector<Index> order;
  for (const Episode& e : episodes) {
    const Index n = e.layout.num_tokens();
    const VectorX<float>& g = e.signatures.gripper;
    const VectorX<float>& t = e.signatures.target;
    z.resize(std::size_t(n));
    order.resize(std::size_t(n));
    for (const Frame& fr : e.frames) {
      Index k = 0;
      for (Index i = 0; i < n; ++i) {
        const auto row = fr.tokens.row(i);
        z[std::size_t(i)] =
            std::max(double(row.dot(g.transpose())), double(row.dot(t.transpose())));
        k += fr.patch_labels[std::size_t(i)] >= 0.5f;
      }
      std::iota(order.begin(), order.end(), Index(0));
      std::partial_sort(order.begin(), order.begin() + k, order.end(), [&z](Index a, Index b) {
        return z[std::size_t(a)] > z[std::size_t(b)] ||
               (z[std::size_t(a)] == z[std::size_t(b)] && a < b);
      });
      for (Index i = 0; i < k; ++i)
        hits += fr.patch_labels[std::size_t(order[std::size_t(i)])] >= 0.5f;
      relevant += double(k);
    }
  }
  return relevant > 0 ? hits / relevant : 1.0;
}

}  // namespace

QualityReport run_quality(const QualityOptions& o,
                          const std::function<void(const std::string&)>& progress) {
  auto say = [&](const std::string& s) {
    if (progress) progress(s);
  };
  BFA_CHECK(o.train_episodes >= 1, "train_episodes=", o.train_episodes, " must be >= 1");
  BFA_CHECK(o.heldout_episodes >= 1, "heldout_episodes=", o.heldout_episodes, " must be >= 1");
  BFA_CHECK(o.timing_repeats >= 1, "timing_repeats=", o.timing_repeats, " must be >= 1");
  QualityReport rep;
  rep.options = o;

  // 1. Episodes: distinct seeds for training and held-out.
  for (Index i = 0; i < o.train_episodes; ++i)
    rep.train.push_back(make_episode(o.scene, o.seed * 7919 + std::uint64_t(i)));
  for (Index i = 0; i < o.heldout_episodes; ++i)
    rep.heldout.push_back(make_episode(o.scene, o.seed * 7919 + 1000003 + std::uint64_t(i)));
  const ViewLayout layout = rep.train.front().layout;
  const Index V = layout.num_views(), D = o.scene.token_dim;
  say("episodes: " + std::to_string(o.train_episodes) + " training + " +
      std::to_string(o.heldout_episodes) + " held-out, " +
      std::to_string(rep.train.front().num_frames()) + " frames each, V=" + std::to_string(V) +
      " views, N=" + std::to_string(layout.num_tokens()) + ", D=" + std::to_string(D));

  // 2. Labels from boxes and phases.
  Dataset<float> train{layout, {}}, held{layout, {}};
  double agree = 0;
  for (const Episode& e : rep.train) agree += annotate_episode(e, train.examples);
  for (const Episode& e : rep.heldout) agree += annotate_episode(e, held.examples);
  rep.annotation_agreement = agree / double(rep.train.size() + rep.heldout.size());
  {
    std::ostringstream s;
    s << "annotate: " << train.size() + held.size() << " frames labelled from boxes and phases, "
      << 100.0 * rep.annotation_agreement << "% of patch labels equal the scene's ground truth";
    say(s.str());
  }

  // 3. Fit both heads on the training frames.
  rep.heads =
      Heads<float>::random(D, V, D, {o.intra_hidden}, {o.inter_hidden}, o.activation, o.seed);
  TrainOptions topt = o.train;
  topt.seed = o.seed;
  rep.epochs = fit(rep.heads, train, topt, &held, [&](const EpochReport& r) {
    std::ostringstream s;
    s.precision(4);
    s << "train: epoch " << r.epoch << "/" << topt.epochs << " loss " << r.train_loss;
    if (r.heldout)
      s << ", held-out top-k recall " << r.heldout->topk_recall << ", view accuracy "
        << r.heldout->view_accuracy;
    say(s.str());
  });
  rep.heads_heldout = evaluate(rep.heads, held, topt.loss_weights());
  rep.intra_topk_oracle = projection_topk_recall(rep.heldout);

  // 4. Scores of every held-out frame, as the pruner computes them.
  PrunerOptions popt;
  popt.selection = o.selection;
  popt.head_precision = o.head_precision;
  popt.force_head_precision = o.force_head_precision;
  popt.rescore_fraction = o.rescore_fraction;
  Pruner<float> pruner(rep.heads, layout, popt);
  rep.budget = pruner.output_size();
  std::vector<Selection> scores;
  std::vector<const Frame*> frames;
  std::vector<double> head_times;
  for (const Episode& e : rep.heldout)
    for (const Frame& f : e.frames) {
      const auto t0 = Clock::now();
      scores.push_back(pruner.select(token_map(f.tokens)));
      head_times.push_back(micros(Clock::now() - t0));
      frames.push_back(&f);
    }
  rep.heads_p50_us = percentile(head_times, 0.5);

  // 4b. The Inter-IP camera by camera: accuracy against the view labels, and each wrist's
  // S_inter while its arm interacts against while only another arm does.
  rep.view_accuracy.assign(std::size_t(V), 0.0);
  for (std::size_t i = 0; i < frames.size(); ++i)
    for (Index v = 0; v < V; ++v)
      rep.view_accuracy[std::size_t(v)] += (scores[i].inter[std::size_t(v)] >= 0.5f) ==
                                           (frames[i]->view_labels[std::size_t(v)] >= 0.5f);
  for (double& x : rep.view_accuracy) x /= double(frames.size());
  const Index arms = rep.heldout.front().num_arms();
  for (Index a = 0; a < arms; ++a) {
    const std::size_t cam = std::size_t(rep.heldout.front().roles.wrist[std::size_t(a)]);
    WristSeparation w;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const std::vector<Phase>& ph = frames[i]->phases;
      bool others = arms == 1;  // one arm: its idle frames are the comparison
      for (Index b = 0; b < arms; ++b)
        if (b != a) others = others || interacts(ph[std::size_t(b)]);
      const double s = scores[i].inter[cam];
      if (interacts(ph[std::size_t(a)])) {
        w.own += s;
        ++w.own_frames;
      } else if (others) {
        w.other_only += s;
        ++w.other_only_frames;
      }
    }
    if (w.own_frames > 0) w.own /= double(w.own_frames);
    if (w.other_only_frames > 0) w.other_only /= double(w.other_only_frames);
    if (w.own_frames > 0 && w.other_only_frames > 0) w.gap = w.own - w.other_only;
    rep.wrists.push_back(w);
  }
  say("prune: scored " + std::to_string(frames.size()) + " held-out frames, K=" +
      std::to_string(rep.budget) + " of N=" + std::to_string(layout.num_tokens()));

  // 5. Every strategy on every held-out frame, same budget.
  StrategyOptions sopt;
  sopt.selection = o.selection;
  sopt.seed = o.seed;
  sopt.token_dim = D;
  const std::vector<std::string> names = o.strategies.empty() ? strategy_names() : o.strategies;
  for (const std::string& name : names) {
    auto s = make_strategy(name, layout, sopt);
    StrategyResult r = s->make_result();
    SelectionCounts c;
    std::vector<double> times;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const Frame& f = *frames[i];
      // External scores for topk_external: the tokens' L2 norms, a stand-in for the
      // attention scores a runtime would pass.
      std::vector<float> norms(std::size_t(layout.num_tokens()));
      for (Index g = 0; g < layout.num_tokens(); ++g)
        norms[std::size_t(g)] = f.tokens.row(g).norm();
      StrategyInputs in;
      in.intra = scores[i].intra;
      in.inter = scores[i].inter;
      in.tokens = token_map(f.tokens);
      in.external = norms;
      for (Index t = 0; t < o.timing_repeats; ++t) {
        const auto t0 = Clock::now();
        s->run(in, r);
        times.push_back(micros(Clock::now() - t0));
      }
      c.add(layout, r, f.patch_labels.data(), f.view_labels.data());
    }
    QualityRow row;
    row.strategy = name;
    row.label = paper_label(name);
    row.recall = c.recall();
    row.camera_share = c.camera_share();
    row.focused_recall = c.focused_recall();
    row.mean_k = c.mean_k();
    row.adaptive = s->adaptive_size();
    row.pooled = s->output_kind() == OutputKind::pooled_rows;
    row.p50_us = percentile(times, 0.5);
    row.p99_us = percentile(times, 0.99);
    rep.rows.push_back(row);
  }
  say("strategies: " + std::to_string(rep.rows.size()) + " compared on the held-out frames");
  return rep;
}

std::string quality_markdown(const QualityReport& r) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s << "| strategy | name | task-relevant recall | kept from cameras that matter | relevant "
       "recall in cameras that matter | K | time per call (us, p50) |\n"
    << "|---|---|---:|---:|---:|---:|---:|\n";
  for (const QualityRow& row : r.rows) {
    s.precision(3);
    s << "| " << row.label << " | `" << row.strategy << "` | " << row.recall << " | "
      << row.camera_share << " | " << row.focused_recall << " | ";
    s.precision(row.adaptive ? 1 : 0);
    s << row.mean_k << (row.adaptive ? " (adaptive)" : "") << (row.pooled ? " pooled" : "")
      << " | ";
    s.precision(1);
    s << row.p50_us << " |\n";
  }
  return s.str();
}

std::string heads_markdown(const QualityReport& r) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(3);
  s << "| camera | view accuracy | mean S_inter, its arm interacting | mean S_inter, only the "
       "other arm interacting | gap |\n"
    << "|---|---:|---:|---:|---:|\n";
  for (std::size_t v = 0; v < r.view_accuracy.size(); ++v) {
    s << "| "
      << (v == 0 ? std::string("0 (head)")
                 : std::to_string(v) + " (wrist of arm " + std::to_string(v - 1) + ")")
      << " | " << r.view_accuracy[v] << " | ";
    if (v == 0 || v > r.wrists.size()) {
      s << "- | - | - |\n";
      continue;
    }
    const WristSeparation& w = r.wrists[v - 1];
    s << w.own << " (" << w.own_frames << " frames) | " << w.other_only << " ("
      << w.other_only_frames << " frames) | " << w.gap << " |\n";
  }
  s << "\nIntra-IP on the held-out frames: top-k recall " << r.heads_heldout.topk_recall
    << ", token recall " << r.heads_heldout.token_recall << ", precision "
    << r.heads_heldout.token_precision << " (threshold 0.5). A ranking by the scene's own "
    << "gripper and target directions reaches top-k recall " << r.intra_topk_oracle
    << " on the same frames.\n";
  return s.str();
}

std::string quality_json(const QualityReport& r) {
  nlohmann::json j;
  j["seed"] = r.options.seed;
  j["views"] = r.train.front().num_views();
  j["tokens"] = r.train.front().layout.num_tokens();
  j["token_dim"] = r.options.scene.token_dim;
  j["K"] = r.budget;
  j["train_episodes"] = r.train.size();
  j["heldout_episodes"] = r.heldout.size();
  j["annotation_agreement"] = r.annotation_agreement;
  j["heads_heldout"] = {{"token_recall", r.heads_heldout.token_recall},
                        {"token_precision", r.heads_heldout.token_precision},
                        {"topk_recall", r.heads_heldout.topk_recall},
                        {"view_accuracy", r.heads_heldout.view_accuracy},
                        {"aux_loss", r.heads_heldout.aux_loss},
                        {"view_accuracy_per_camera", r.view_accuracy},
                        {"topk_recall_projection_oracle", r.intra_topk_oracle}};
  j["wrists"] = nlohmann::json::array();
  for (const WristSeparation& w : r.wrists)
    j["wrists"].push_back({{"own", w.own},
                           {"other_only", w.other_only},
                           {"gap", w.gap},
                           {"own_frames", w.own_frames},
                           {"other_only_frames", w.other_only_frames}});
  j["heads_select_p50_us"] = r.heads_p50_us;
  j["epochs"] = nlohmann::json::array();
  for (const EpochReport& e : r.epochs)
    j["epochs"].push_back({{"epoch", e.epoch}, {"train_loss", e.train_loss}});
  j["rows"] = nlohmann::json::array();
  for (const QualityRow& row : r.rows)
    j["rows"].push_back({{"strategy", row.strategy},
                         {"label", row.label},
                         {"recall", row.recall},
                         {"camera_share", row.camera_share},
                         {"focused_recall", row.focused_recall},
                         {"K", row.mean_k},
                         {"adaptive", row.adaptive},
                         {"pooled", row.pooled},
                         {"p50_us", row.p50_us},
                         {"p99_us", row.p99_us}});
  return j.dump(2);
}

}  // namespace bfa
