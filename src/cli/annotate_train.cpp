// bfa annotate / bfa train: from recorded boxes and phases to labels, and from frozen
// features and labels to trained heads.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <set>

#include "../io/messages.hpp"
#include "bfa/annotate.hpp"
#include "bfa/io/file.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/train.hpp"
#include "commands.hpp"
#include "episode_files.hpp"

namespace bfa::cli {
namespace {

// ---------------------------------------------------------------------------------------
// annotate

struct AnnotateArgs {
  std::string boxes, phases, output;
  std::string grid, patch = "14", camera, resize = "pad";
  Index views = 0;  // 0: from the lists and the roles
  Index head = 0;
  std::string wrist = "1,2";
  Index min_run = 1;
  std::string patch_kinds = "target,object,gripper";
};

AnnotationConfig make_config(const AnnotateArgs& a) {
  std::vector<Grid> grids;
  std::string error;
  if (!parse_grids(a.grid, grids, error)) throw UsageError("--grid '" + a.grid + "': " + error);
  PatchSize patch;
  if (!parse_pair(a.patch, patch.width, patch.height, true))
    throw UsageError("--patch '" + a.patch +
                     "' is not a patch size PW or PWxPH in encoder pixels (e.g. 14 or 14x14)");
  std::vector<std::pair<Index, Index>> cameras;
  if (!a.camera.empty())
    for (const std::string& item : split_commas(a.camera)) {
      Index w = 0, h = 0;
      if (!parse_pair(item, w, h))
        throw UsageError("--camera '" + a.camera + "': '" + item +
                         "' is not a camera image size WxH in pixels (e.g. 640x480)");
      cameras.push_back({w, h});
    }

  CameraRoles roles;
  roles.head = a.head;
  roles.wrist = parse_index_list(a.wrist, "--wrist", 0, CameraRoles::kNoView);
  Index views = a.views;
  if (views == 0) views = Index(std::max(grids.size(), cameras.size()));
  if (a.views == 0 && views == 1) {
    // One grid for every view: the roles say how many views there are.
    views = roles.head + 1;
    for (const Index w : roles.wrist) views = std::max(views, w + 1);
  }
  roles.num_views = views;
  // Checked here to name the options; the library's own check (two roles on one view)
  // follows in config.validate().
  if (roles.head >= views)
    throw UsageError("--head " + std::to_string(roles.head) + " is not a view: there are V=" +
                     std::to_string(views) + " views (see --views)");
  for (std::size_t arm = 0; arm < roles.wrist.size(); ++arm)
    if (roles.wrist[arm] >= views)
      throw UsageError("--wrist gives arm " + std::to_string(arm) + " view " +
                       std::to_string(roles.wrist[arm]) +
                       " but there are V=" + std::to_string(views) + " views (see --views)");
  const auto per_view = [views](std::size_t count, const char* option) {
    if (count != 1 && Index(count) != views)
      throw UsageError(std::string(option) + " has " + std::to_string(count) +
                       " entries but there are V=" + std::to_string(views) + " views (give 1 or " +
                       std::to_string(views) + ")");
  };
  per_view(grids.size(), "--grid");
  if (!cameras.empty()) per_view(cameras.size(), "--camera");

  AnnotationConfig config;
  config.roles = roles;
  config.min_interaction_run = a.min_run;
  config.label_targets = config.label_objects = config.label_grippers = false;
  for (const std::string& kind : split_commas(a.patch_kinds)) {
    if (kind == "target")
      config.label_targets = true;
    else if (kind == "object")
      config.label_objects = true;
    else if (kind == "gripper")
      config.label_grippers = true;
    else
      throw UsageError("--patch-kinds '" + a.patch_kinds + "': '" + kind +
                       "' is not target, object or gripper");
  }
  for (Index v = 0; v < views; ++v) {
    ViewGeometry g;
    g.grid = grids[grids.size() == 1 ? 0 : std::size_t(v)];
    g.patch = patch;
    if (!cameras.empty()) {
      const auto [w0, h0] = cameras[cameras.size() == 1 ? 0 : std::size_t(v)];
      // The encoder's input is what the grid covers: W·pw x H·ph pixels.
      const Index w = g.grid.cols * patch.width, h = g.grid.rows * patch.height;
      try {
        g.resize = a.resize == "plain" ? ImageResize::plain(w0, h0, w, h)
                                       : ImageResize::with_pad(w0, h0, w, h);
      } catch (const InvalidArgument& e) {
        throw UsageError("--camera/--resize of view " + std::to_string(v) + ": " + e.what());
      }
    }
    config.views.push_back(g);
  }
  try {
    config.validate();
  } catch (const InvalidArgument& e) {
    throw UsageError(e.what());
  }
  return config;
}

std::string roles_text(const CameraRoles& r) {
  std::string out = "head=" + std::to_string(r.head) + " wrist=";
  for (std::size_t a = 0; a < r.wrist.size(); ++a)
    out += (a ? "," : "") +
           (r.wrist[a] == CameraRoles::kNoView ? std::string("-") : std::to_string(r.wrist[a]));
  return out;
}

// Boxes that reach beyond the image they are given in are cut off at its edge without a
// word from the library; often the cause is boxes in camera pixels with no --camera. One
// warning per view on stderr (stdout stays the JSON result), and the labels as before.
void warn_boxes_outside(const BoxTable& boxes, const AnnotationConfig& config, bool camera) {
  const std::size_t V = config.views.size();
  std::vector<Index> outside(V, 0), total(V, 0);
  std::vector<double> max_x(V, 0), max_y(V, 0);
  for (const LabeledBox& b : boxes.boxes) {
    if (b.view < 0 || std::size_t(b.view) >= V || b.box.empty()) continue;
    const std::size_t v = std::size_t(b.view);
    const ViewGeometry& g = config.views[v];
    const double w = camera ? double(g.resize.src_width()) : double(g.grid.cols * g.patch.width);
    const double h = camera ? double(g.resize.src_height()) : double(g.grid.rows * g.patch.height);
    ++total[v];
    max_x[v] = std::max(max_x[v], b.box.x1);
    max_y[v] = std::max(max_y[v], b.box.y1);
    if (b.box.x0 < 0 || b.box.y0 < 0 || b.box.x1 > w || b.box.y1 > h) ++outside[v];
  }
  for (std::size_t v = 0; v < V; ++v) {
    if (outside[v] == 0) continue;
    const ViewGeometry& g = config.views[v];
    std::cerr << "bfa annotate: warning: " << outside[v] << " of " << total[v] << " boxes of view "
              << v << " reach beyond ";
    if (camera) {
      std::cerr << "its " << g.resize.src_width() << "x" << g.resize.src_height()
                << " camera image (--camera; boxes reach x1=" << max_x[v] << ", y1=" << max_y[v]
                << "); their parts outside it label nothing\n";
    } else {
      std::cerr << "its " << g.grid.cols * g.patch.width << "x" << g.grid.rows * g.patch.height
                << " encoder input (--grid x --patch; boxes reach x1=" << max_x[v]
                << ", y1=" << max_y[v]
                << "): without --camera the boxes are taken in encoder pixels and cut off at "
                   "its edge; boxes in camera pixels need --camera WxH\n";
    }
  }
}

void run_annotate(const AnnotateArgs& a) {
  const AnnotationConfig config = make_config(a);
  io::check_output_path(a.output, {a.boxes, a.phases});
  const BoxTable boxes = load_boxes(a.boxes);
  warn_boxes_outside(boxes, config, !a.camera.empty());
  std::optional<PhaseTable> phases;
  if (!a.phases.empty()) phases = load_phase_intervals(a.phases);
  const std::vector<EpisodeLabels> episodes = annotate(boxes, config, phases ? &*phases : nullptr);
  BFA_CHECK(!episodes.empty(), a.boxes, " has no box", phases ? " and " + a.phases : std::string(),
            phases ? " has no phase interval" : "", ": there is nothing to label");
  const ViewLayout layout = config.layout();

  std::map<std::string, std::string> meta{
      {"patch", std::to_string(config.views[0].patch.width) + "x" +
                    std::to_string(config.views[0].patch.height)},
      {"roles", roles_text(config.roles)},
      {"view_labels", phases ? "phases" : "boxes"}};
  if (!a.camera.empty()) {
    meta["camera"] = a.camera;
    meta["resize"] = a.resize;
  }
  save_labels(a.output, layout, episodes, meta);

  double patch_sum = 0, view_sum = 0;
  Index frames = 0;
  for (const EpisodeLabels& e : episodes) {
    patch_sum += double(e.patch.sum());
    view_sum += double(e.view.sum());
    frames += e.num_frames();
  }
  nlohmann::json j;
  j["output"] = a.output;
  j["episodes"] = episodes.size();
  j["frames"] = frames;
  j["views"] = layout.num_views();
  j["tokens"] = layout.num_tokens();
  j["grids"] = format_grids(layout);
  j["positive_patch_fraction"] = patch_sum / double(frames * layout.num_tokens());
  j["positive_view_fraction"] = view_sum / double(frames * layout.num_views());
  j["view_labels"] = phases ? "phases" : "boxes";
  print_json(j);
}

// ---------------------------------------------------------------------------------------
// train

struct TrainArgs {
  std::string features, labels, output;
  double heldout_fraction = 0.2;
  std::string heldout_episodes;
  std::string hidden = "256", inter_hidden = "64", activation = "gelu";
  Index epochs = 10, batch = 16;
  double lr = 1e-3, weight_decay = 0.0, lambda_inter = 0.1, lambda_intra = 0.1;
  std::uint64_t seed = 0;
  bool quiet = false;
  // early stopping (TrainOptions::patience, min_delta, keep_best)
  Index patience = 0;
  double min_delta = 0.0;
  bool keep_best = false;
};

// "12.3s", "4m05s", "2h07m": elapsed and remaining time on the progress lines.
std::string duration_text(double seconds) {
  char buf[32];
  if (seconds < 59.95)
    std::snprintf(buf, sizeof buf, "%.1fs", seconds);
  else if (seconds < 3600)
    std::snprintf(buf, sizeof buf, "%dm%02ds", int(seconds) / 60, int(seconds) % 60);
  else
    std::snprintf(buf, sizeof buf, "%dh%02dm", int(seconds) / 3600, int(seconds) % 3600 / 60);
  return buf;
}

std::vector<Index> parse_hidden(const std::string& text, const char* option) {
  if (text == "none") return {};
  std::vector<Index> widths = parse_index_list(text, option, 1);
  for (const Index w : widths)
    if (w > limits::kHiddenWidth)
      throw UsageError(std::string(option) + ": width " + std::to_string(w) +
                       " exceeds the limit of " + std::to_string(limits::kHiddenWidth));
  return widths;
}

// The held-out episodes: evenly spread over the sorted list, the last one always among
// them, so that a recording session in order (early episodes, late episodes) is sampled
// across its whole length rather than only at its end.
std::vector<Index> pick_heldout(const std::vector<Index>& episodes, double fraction) {
  const Index count = Index(episodes.size());
  if (fraction <= 0) return {};
  if (count < 2)
    throw UsageError("--heldout-fraction " + std::to_string(fraction) +
                     " needs at least 2 episodes but the data has " + std::to_string(count) +
                     " (use --heldout-fraction 0 to train without a held-out set)");
  const Index k = std::clamp<Index>(Index(std::llround(fraction * double(count))), 1, count - 1);
  std::vector<Index> out;
  for (Index j = 0; j < k; ++j) out.push_back(episodes[std::size_t((j + 1) * count / k - 1)]);
  return out;
}

void add_frames(Dataset<float>& data, const FeaturesFile& features, const EpisodeLabels& labels) {
  const ViewLayout& layout = features.layout();
  const Index n = layout.num_tokens(), v = layout.num_views();
  const RowMatrixX<float> tokens = features.tokens(labels.episode);
  const RowMatrixX<float> cls = features.cls(labels.episode);
  for (Index f = 0; f < labels.num_frames(); ++f) {
    Example<float> ex;
    ex.tokens = tokens.middleRows(f * n, n);
    if (cls.size() > 0) ex.cls = cls.middleRows(f * v, v);
    ex.intra_labels = labels.patch.row(f).transpose();
    ex.inter_labels = labels.view.row(f).transpose();
    data.examples.push_back(std::move(ex));
  }
}

nlohmann::json metrics_json(const EvalMetrics& m) {
  return {{"examples", m.examples},
          {"token_recall", m.token_recall},
          {"token_precision", m.token_precision},
          {"topk_recall", m.topk_recall},
          {"view_accuracy", m.view_accuracy},
          {"intra_loss", m.intra_loss},
          {"inter_loss", m.inter_loss},
          {"aux_loss", m.aux_loss}};
}

void run_train(const TrainArgs& a) {
  TrainOptions o;
  o.epochs = a.epochs;
  o.batch_size = a.batch;
  o.learning_rate = a.lr;
  o.weight_decay = a.weight_decay;
  o.lambda_inter = a.lambda_inter;
  o.lambda_intra = a.lambda_intra;
  o.seed = a.seed;
  o.patience = a.patience;
  o.min_delta = a.min_delta;
  o.keep_best = a.keep_best;
  try {
    o.validate();
  } catch (const InvalidArgument& e) {
    throw UsageError(e.what());
  }
  const std::vector<Index> hidden = parse_hidden(a.hidden, "--hidden");
  const std::vector<Index> inter_hidden = parse_hidden(a.inter_hidden, "--inter-hidden");
  const Activation activation = parse_activation(a.activation);
  // Before the epochs: the heads file can be written and is neither input.
  io::check_output_path(a.output, {a.features, a.labels});

  const FeaturesFile features = FeaturesFile::open(a.features);
  const LabelsFile labels = load_labels(a.labels);
  check_agreement(features, labels);

  std::vector<Index> heldout;
  if (!a.heldout_episodes.empty()) {
    heldout = parse_index_list(a.heldout_episodes, "--heldout-episodes", 0);
    for (const Index e : heldout)
      if (!features.has_episode(e))
        throw UsageError("--heldout-episodes names episode " + std::to_string(e) + " but " +
                         a.features + " has no such episode");
  } else {
    heldout = pick_heldout(features.episodes(), a.heldout_fraction);
  }
  const std::set<Index> held(heldout.begin(), heldout.end());
  if (held.size() == features.episodes().size())
    throw UsageError("--heldout-episodes holds out every episode; none is left to train on");
  if (held.empty() && o.needs_heldout())
    throw UsageError(std::string(a.patience > 0 ? "--patience " + std::to_string(a.patience)
                                                : std::string("--keep-best")) +
                     " judges epochs by the held-out loss, but no episode is held out "
                     "(--heldout-fraction 0); give --heldout-fraction or --heldout-episodes");

  Dataset<float> train, test;
  train.layout = test.layout = features.layout();
  std::vector<Index> train_ids, test_ids;
  for (const EpisodeLabels& l : labels.episodes) {
    const bool is_test = held.count(l.episode) != 0;
    add_frames(is_test ? test : train, features, l);
    (is_test ? test_ids : train_ids).push_back(l.episode);
  }

  const Index d = features.token_dim();
  const Index v = features.layout().num_views();
  const Index dc = features.cls_dim() > 0 ? features.cls_dim() : d;
  Heads<float> heads = Heads<float>::random(d, v, dc, hidden, inter_hidden, activation, a.seed);
  if (!a.quiet)
    std::fprintf(stderr, "bfa train: %lld training frames (%zu episodes), %lld held-out (%zu)\n",
                 static_cast<long long>(train.size()), train_ids.size(),
                 static_cast<long long>(test.size()), test_ids.size());
  const auto started = std::chrono::steady_clock::now();
  const auto progress = [&](const EpochReport& r) {
    if (a.quiet) return;
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    const double left = elapsed / double(r.epoch) * double(o.epochs - r.epoch);
    std::fprintf(stderr, "epoch %lld/%lld  steps %lld  train L_aux %.4f",
                 static_cast<long long>(r.epoch), static_cast<long long>(o.epochs),
                 static_cast<long long>(r.steps), r.train_loss);
    if (r.heldout)
      std::fprintf(stderr, "  held-out L_aux %.4f recall %.3f precision %.3f top-k %.3f views %.3f",
                   r.heldout->aux_loss, r.heldout->token_recall, r.heldout->token_precision,
                   r.heldout->topk_recall, r.heldout->view_accuracy);
    if (o.needs_heldout())
      std::fprintf(stderr, "  best %lld", static_cast<long long>(r.best_epoch));
    // With early stopping the epochs left are at most this many.
    std::fprintf(stderr, "  %s, %s%s left\n", duration_text(elapsed).c_str(),
                 o.patience > 0 && r.epoch < o.epochs ? "at most " : "",
                 duration_text(left).c_str());
    std::fflush(stderr);
  };
  const std::vector<EpochReport> history =
      fit(heads, train, o, test.examples.empty() ? nullptr : &test, progress);
  const Index best = history.empty() ? 0 : history.back().best_epoch;
  const bool stopped = Index(history.size()) < o.epochs;
  if (!a.quiet && o.needs_heldout() && !history.empty()) {
    if (stopped)
      std::fprintf(stderr,
                   "bfa train: stopped after epoch %lld: %lld epochs without held-out "
                   "improvement (--patience %lld)",
                   static_cast<long long>(history.size()), static_cast<long long>(a.patience),
                   static_cast<long long>(a.patience));
    else
      std::fprintf(stderr, "bfa train: all %lld epochs run", static_cast<long long>(o.epochs));
    std::fprintf(stderr, "; best epoch %lld (held-out L_aux %.4f)%s\n",
                 static_cast<long long>(best),
                 history[std::size_t(best > 0 ? best - 1 : 0)].heldout->aux_loss,
                 o.keep_best ? ", its weights written" : "");
  }
  // A learning rate too large for the data makes Adam diverge: refuse to write such heads
  // (prune would refuse to load them) and say what to change.
  if (!heads.all_finite())
    throw NonFiniteError("training diverged: the heads hold NaN or Inf after " +
                         std::to_string(o.epochs) + " epochs (--lr " + std::to_string(a.lr) +
                         "); nothing was written to " + io::messages::shown(a.output, 300) +
                         "; lower --lr");

  io::SafetensorsWriter w;
  io::add_heads(w, heads);
  w.set_metadata("grids", format_grids(features.layout()));
  w.set_metadata("trained_by", "bfa train");
  w.write(a.output);

  nlohmann::json j;
  j["output"] = a.output;
  j["epochs"] = o.epochs;
  j["steps"] = history.empty() ? 0 : history.back().steps;
  j["train_episodes"] = train_ids;
  j["heldout_episodes"] = test_ids;
  j["train_loss"] =
      history.empty() ? nlohmann::json(nullptr) : nlohmann::json(history.back().train_loss);
  j["train"] = metrics_json(evaluate(heads, train, o.loss_weights()));
  // With --keep-best the heads written are the best epoch's: report its held-out scores.
  const EpochReport* final_epoch =
      history.empty()
          ? nullptr
          : &history[std::size_t(o.keep_best && best > 0 ? best - 1 : Index(history.size()) - 1)];
  j["heldout"] = test.examples.empty()
                     ? nlohmann::json(nullptr)
                     : metrics_json(final_epoch ? *final_epoch->heldout
                                                : evaluate(heads, test, o.loss_weights()));
  // Only with the early-stopping flags, so that the default output stays as it was.
  if (o.needs_heldout()) {
    j["epochs_run"] = history.size();
    j["stopped_early"] = stopped;
    j["best_epoch"] = best;
    j["weights_from_epoch"] = o.keep_best ? best : Index(history.size());
  }
  print_json(j);
}

}  // namespace

void add_annotate(CLI::App& root) {
  auto a = std::make_shared<AnnotateArgs>();
  CLI::App* cmd = root.add_subcommand(
      "annotate",
      "Turn a box file (and optionally manual arm phases) into per-frame training labels: a 0/1 "
      "label per patch token (Intra-IP) and per view (Inter-IP), written as a labels "
      "safetensors file (patch.{e} [F, N], view.{e} [F, V]). Prints a JSON summary. File "
      "formats: docs/annotation.md and docs/file-formats.md.");
  cmd->add_option("--boxes", a->boxes,
                  "box file, one box per line: episode frame view kind x0 y0 x1 y1 (kind: target, "
                  "object or gripper:<arm>)")
      ->required();
  cmd->add_option("--phases", a->phases,
                  "phase file, one interval per line: episode arm phase first_frame last_frame; "
                  "with it the view labels follow the phases, without it the overlap of gripper "
                  "and object boxes in the head view");
  cmd->add_option("--grid", a->grid,
                  "patch grid of the encoder, rows x columns: HxW for every view, or one per view "
                  "comma-separated (pi0: 16x16)")
      ->required();
  cmd->add_option("--patch", a->patch, "patch size in encoder pixels, PW or PWxPH")
      ->capture_default_str();
  CLI::Option* camera = cmd->add_option(
      "--camera", a->camera,
      "camera image size WxH (one, or one per view): the boxes are in camera pixels "
      "and are mapped through the encoder's resize to the HxW grid of PW x PH "
      "patches; without it the boxes are in encoder pixels");
  cmd->add_option("--resize", a->resize,
                  "how camera images become the encoder's input: pad (keep the aspect ratio and "
                  "pad, openpi's resize_with_pad) or plain (stretch)")
      ->check(CLI::IsMember({"pad", "plain"}))
      ->needs(camera)
      ->capture_default_str();
  cmd->add_option("--views", a->views,
                  "number of views V (default: the number of --grid or --camera entries, or, "
                  "with one of each, 1 + the largest view index in --head/--wrist)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--head", a->head, "view index of the head (global) camera, labelled 1 always")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_option("--wrist", a->wrist,
                  "wrist camera view of each arm, comma-separated in arm order; '-' for an arm "
                  "without a wrist camera, '' for no arm")
      ->capture_default_str();
  cmd->add_option("--min-run", a->min_run,
                  "without --phases: shortest run of frames an arm's box-derived interaction may "
                  "have; shorter flickers are merged away (1 = off)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--patch-kinds", a->patch_kinds,
                  "which box kinds label patches, comma-separated from target, object, gripper")
      ->capture_default_str();
  cmd->add_option("--output", a->output, "labels file to write (safetensors)")->required();
  cmd->callback([a] { run_annotate(*a); });
}

void add_train(CLI::App& root) {
  auto a = std::make_shared<TrainArgs>();
  CLI::App* cmd = root.add_subcommand(
      "train",
      "Train the Intra-IP and Inter-IP heads on frozen encoder features (tokens.{e} [F, N, D], "
      "optional cls.{e} [F, V, D_c]) and labels from `bfa annotate`, with Adam on the BFA++ "
      "auxiliary losses. Writes a heads file that `bfa prune --weights` reads. One progress "
      "line per epoch goes to stderr; stdout gets one JSON line with the final scores.");
  cmd->add_option("--features", a->features, "features file (safetensors)")->required();
  cmd->add_option("--labels", a->labels, "labels file from bfa annotate (safetensors)")->required();
  cmd->add_option("--output", a->output, "heads file to write (safetensors)")->required();
  CLI::Option* frac =
      cmd->add_option("--heldout-fraction", a->heldout_fraction,
                      "share of the episodes held out for evaluation, spread evenly over the "
                      "episode numbers (0: no held-out set)")
          ->check(CLI::Range(0.0, 0.99))
          ->capture_default_str();
  cmd->add_option("--heldout-episodes", a->heldout_episodes,
                  "held-out episode numbers, comma-separated (instead of --heldout-fraction)")
      ->excludes(frac);
  cmd->add_option("--hidden", a->hidden,
                  "hidden widths of the intra head, comma-separated ('none': linear)")
      ->capture_default_str();
  cmd->add_option("--inter-hidden", a->inter_hidden,
                  "hidden widths of the inter head, comma-separated ('none': linear)")
      ->capture_default_str();
  cmd->add_option("--activation", a->activation, "activation between layers of both heads")
      ->check(CLI::IsMember({"gelu", "gelu_tanh", "relu", "silu"}))
      ->capture_default_str();
  cmd->add_option("--epochs", a->epochs, "passes over the training frames")
      ->check(CLI::Range(Index(0), limits::kEpochs))
      ->capture_default_str();
  cmd->add_option("--batch", a->batch, "frames per Adam step")
      ->check(CLI::Range(Index(1), limits::kBatch))
      ->capture_default_str();
  cmd->add_option("--lr", a->lr, "Adam learning rate")->capture_default_str();
  cmd->add_option("--weight-decay", a->weight_decay, "L2 weight decay (0: off)")
      ->capture_default_str();
  cmd->add_option("--lambda-inter", a->lambda_inter, "weight of the inter loss (lambda 1)")
      ->capture_default_str();
  cmd->add_option("--lambda-intra", a->lambda_intra, "weight of the intra loss (lambda 2)")
      ->capture_default_str();
  cmd->add_option("--seed", a->seed, "seed of the initial weights and of the shuffling")
      ->capture_default_str();
  cmd->add_flag("--quiet", a->quiet, "no progress lines on stderr");
  // --- early stopping (TrainOptions::patience, min_delta, keep_best; needs a held-out set) ---
  cmd->add_option("--patience", a->patience,
                  "stop after this many epochs in a row without a held-out L_aux below the best "
                  "so far minus --min-delta (0: run every epoch)")
      ->check(CLI::Range(Index(0), limits::kEpochs))
      ->capture_default_str();
  cmd->add_option("--min-delta", a->min_delta,
                  "how much an epoch's held-out L_aux must beat the best by to count as better")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_flag("--keep-best", a->keep_best,
                "write the weights of the best epoch (lowest held-out L_aux), not the last");
  cmd->callback([a] { run_train(*a); });
}

}  // namespace bfa::cli
