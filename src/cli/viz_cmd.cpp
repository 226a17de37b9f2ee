// bfa viz heatmap / overlay / select / timeline: the pictures of the paper's Fig. 6 from
// the command line, drawn by bfa::viz. In a build without the pictures (BFA_VIZ), `bfa viz`
// is there and says so (the end of this file).
#include "commands.hpp"
#if BFA_WITH_VIZ
#include <algorithm>
#include <cmath>
#include <memory>
#include <set>

#include "bfa/annotate.hpp"
#include "bfa/io/file.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/viz.hpp"
#include "commands.hpp"
#include "episode_files.hpp"

namespace bfa::cli {
namespace {

// What every picture command shares.
struct PictureArgs {
  std::string output, title, view_names, format;
  std::vector<std::string> images;  // "v=path"
  int cell = 16;
  // How the encoder resized the camera images (as for bfa annotate), so that an --image
  // lands on the patches the way the encoder saw it.
  std::string resize = "pad", patch = "14";
  bool title_given = false;
};

// One observation to score: a tokens file, or one frame of a features file.
struct ObservationArgs {
  std::string weights, tokens, features;
  Index episode = -1, frame = -1;
  SelectionArgs selection;
  bool refined = false;
};

struct Observation {
  ViewLayout layout;
  RowMatrixX<float> tokens;  // N x D
  RowMatrixX<float> cls;     // V x D_c, or empty
};

void add_picture_options(CLI::App& cmd, PictureArgs& p, bool images) {
  cmd.add_option("--output", p.output,
                 "picture file to write: .png, .svg or .pdf (the format follows the extension "
                 "unless --format is given)")
      ->required();
  cmd.add_option("--format", p.format, "png, svg or pdf (default: from --output's extension)")
      ->check(CLI::IsMember({"png", "svg", "pdf"}));
  cmd.add_option("--title", p.title, "title above the picture (default: what it shows)");
  cmd.add_option("--view-names", p.view_names,
                 "one name per view, comma-separated (default: view 0, view 1, ...)");
  if (!images) return;
  cmd.add_option("--cell", p.cell, "pixels per patch side")
      ->check(CLI::Range(1, 512))
      ->capture_default_str();
  cmd.add_option("--image", p.images,
                 "camera image of a view under its patches, as V=FILE.png (repeat for more "
                 "views); it is placed on the view's grid as the encoder's resize put it "
                 "(--resize, --patch)");
  cmd.add_option("--resize", p.resize,
                 "how the encoder resized the --image camera images, as for bfa annotate: pad "
                 "(keep the aspect ratio, centre, pad: openpi's resize_with_pad) or plain "
                 "(stretch)")
      ->check(CLI::IsMember({"pad", "plain"}))
      ->capture_default_str();
  cmd.add_option("--patch", p.patch,
                 "patch size in encoder pixels, PW or PWxPH, as for bfa annotate (places a "
                 "padded --image)")
      ->capture_default_str();
}

void add_observation_options(CLI::App& cmd, ObservationArgs& o) {
  cmd.add_option("--weights", o.weights, "heads file (safetensors), e.g. from bfa train")
      ->required();
  CLI::Option* tokens =
      cmd.add_option("--tokens", o.tokens, "tokens file of one observation (as for bfa prune)");
  CLI::Option* features =
      cmd.add_option("--features", o.features,
                     "features file (as for bfa train); pick a frame with --episode "
                     "and --frame");
  CLI::Option* episode = cmd.add_option("--episode", o.episode, "episode number in --features")
                             ->check(CLI::NonNegativeNumber);
  CLI::Option* frame =
      cmd.add_option("--frame", o.frame, "frame of that episode")->check(CLI::NonNegativeNumber);
  tokens->excludes(features);
  features->needs(episode)->needs(frame);
  episode->needs(features);
  frame->needs(features);
  add_selection_options(cmd, o.selection);
}

// The views' names, checked against V here so that the error is a usage error.
std::vector<std::string> view_names(const PictureArgs& p, Index views) {
  if (p.view_names.empty()) return {};
  std::vector<std::string> names = split_commas(p.view_names);
  if (Index(names.size()) != views)
    throw UsageError("--view-names has " + std::to_string(names.size()) +
                     " names but the input has V=" + std::to_string(views) + " views");
  return names;
}

// Where each --image lies on its view's grid: the encoder's resize (--resize, --patch) of
// an image of that size, the same map annotate's boxes went through.
std::vector<viz::ImagePlacement> placements(const PictureArgs& p, const ViewLayout& layout,
                                            const std::vector<viz::Image>& images) {
  if (images.empty()) return {};
  PatchSize patch;
  if (!parse_pair(p.patch, patch.width, patch.height, true) || patch.width < 1 || patch.height < 1)
    throw UsageError("--patch '" + p.patch +
                     "' is not a patch size PW or PWxPH in encoder pixels (e.g. 14 or 14x14)");
  const ResizeMode mode = p.resize == "plain" ? ResizeMode::plain : ResizeMode::with_pad;
  std::vector<viz::ImagePlacement> out(images.size());
  for (std::size_t v = 0; v < images.size(); ++v)
    if (!images[v].empty()) {
      try {
        out[v] = viz::placement_for(mode, images[v].width, images[v].height, layout.grid(Index(v)),
                                    patch);
      } catch (const InvalidArgument& e) {
        throw UsageError("--image of view " + std::to_string(v) + " with --resize " + p.resize +
                         ": " + e.what());
      }
    }
  return out;
}

std::vector<viz::Image> camera_images(const PictureArgs& p, Index views) {
  if (p.images.empty()) return {};
  std::vector<viz::Image> out(static_cast<std::size_t>(views));
  std::set<Index> seen;
  for (const std::string& item : p.images) {
    const std::size_t eq = item.find('=');
    std::size_t used = 0;
    long v = -1;
    try {
      v = std::stol(item.substr(0, eq), &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (eq == std::string::npos || eq == 0 || used != eq || eq + 1 == item.size())
      throw UsageError("--image '" + item + "' is not V=FILE.png (e.g. 0=head.png)");
    if (v < 0 || v >= views)
      throw UsageError("--image '" + item + "' names view " + std::to_string(v) +
                       " but the input has views 0.." + std::to_string(views - 1));
    if (!seen.insert(v).second)
      throw UsageError("--image gives view " + std::to_string(v) + " twice");
    out[std::size_t(v)] = viz::read_png(item.substr(eq + 1));
  }
  return out;
}

// Before any work: --output can be written and is none of the inputs (the --image files
// included).
void check_output(const PictureArgs& p, std::vector<std::string> inputs) {
  if (p.format.empty()) {
    try {
      viz::file_format_of(p.output);
    } catch (const InvalidArgument&) {
      throw UsageError("--output '" + p.output +
                       "' does not end in .png, .svg or .pdf: give --format png|svg|pdf");
    }
  }
  for (const std::string& item : p.images)
    if (const std::size_t eq = item.find('='); eq != std::string::npos)
      inputs.push_back(item.substr(eq + 1));
  io::check_output_path(p.output, inputs);
}

void check_strategy(const SelectionArgs& s) {
  // The pictures show the BFA++ scores (S_intra, refined S, S_inter), which the baseline
  // strategies do not have.
  if (s.strategy != "bfapp")
    throw UsageError("bfa viz draws the bfapp strategy only (got --strategy " + s.strategy + ")");
}

Observation load_observation(const ObservationArgs& o) {
  Observation obs;
  if (!o.tokens.empty()) {
    io::TokenFile<float> t = io::load_tokens<float>(o.tokens);
    obs.layout = t.layout;
    obs.tokens = std::move(t.tokens);
    obs.cls = std::move(t.cls);
    return obs;
  }
  if (o.features.empty())
    throw UsageError("give --tokens, or --features with --episode and --frame");
  const FeaturesFile f = FeaturesFile::open(o.features);
  BFA_CHECK(f.has_episode(o.episode), o.features, " has no episode ", o.episode);
  const Index frames = f.frames(o.episode);
  BFA_CHECK(o.frame < frames, "--frame ", o.frame, " is outside episode ", o.episode, " of ",
            o.features, ", which has frames 0..", frames - 1);
  const Index n = f.layout().num_tokens(), v = f.layout().num_views();
  obs.layout = f.layout();
  obs.tokens = f.tokens(o.episode).middleRows(o.frame * n, n);
  if (f.cls_dim() > 0) obs.cls = f.cls(o.episode).middleRows(o.frame * v, v);
  return obs;
}

// Runs the heads and the selection on one observation.
BasicSelection<float> score(const ObservationArgs& o, const Observation& obs) {
  check_strategy(o.selection);
  io::HeadsExpectation expect;
  expect.token_dim = obs.tokens.cols();
  expect.num_views = obs.layout.num_views();
  if (obs.cls.size() > 0) expect.summary_dim = obs.cls.cols();
  PrunerOptions po;
  po.selection = to_options(o.selection, obs.layout.num_views());
  Pruner<float> pruner(io::load_heads<float>(o.weights, expect), obs.layout, po);
  return obs.cls.size() > 0 ? pruner.select(token_map(obs.tokens), token_map(obs.cls))
                            : pruner.select(token_map(obs.tokens));
}

viz::Figure heatmap(const ViewLayout& layout, const BasicSelection<float>& s, bool refined,
                    const SelectionArgs& sel, const PictureArgs& p,
                    const std::vector<viz::Image>& images) {
  viz::HeatmapOptions h;
  h.cell = p.cell;
  h.title = p.title_given ? p.title : (refined ? "refined S" : "S_intra");
  h.view_names = view_names(p, layout.num_views());
  // Without normalisation the refined scores are raw SAW sums, not in [0, 1].
  h.range = refined && sel.norm == "none" ? viz::ValueRange::data : viz::ValueRange::unit;
  h.placements = placements(p, layout, images);
  const std::vector<float>& values = refined ? s.refined : s.intra;
  return viz::heatmap_figure(layout, values.data(), values.size(), images, h);
}

viz::Figure overlay(const ViewLayout& layout, const BasicSelection<float>& s, const PictureArgs& p,
                    const std::vector<viz::Image>& images, bool with_title) {
  viz::OverlayOptions o;
  o.cell = p.cell;
  if (with_title) o.title = p.title_given ? p.title : "kept tokens";
  o.view_names = view_names(p, layout.num_views());
  o.placements = placements(p, layout, images);
  return viz::kept_overlay_figure(layout, s.kept.data(), s.kept.size(), images, o);
}

void write(const viz::Figure& figure, const PictureArgs& p, nlohmann::json extra = {}) {
  const viz::FileFormat format =
      p.format.empty() ? viz::file_format_of(p.output) : viz::parse_file_format(p.format);
  figure.write(p.output, format);
  nlohmann::json j = {{"output", p.output},
                      {"format", viz::file_format_name(format)},
                      {"width", figure.width()},
                      {"height", figure.height()}};
  if (extra.is_object())
    for (auto it = extra.begin(); it != extra.end(); ++it) j[it.key()] = it.value();
  print_json(j);
}

// S_inter of every frame of one episode: F x V, row-major.
std::vector<float> inter_scores(const FeaturesFile& f, Index episode, const std::string& weights) {
  const ViewLayout& layout = f.layout();
  const Index frames = f.frames(episode);
  const Index n = layout.num_tokens(), v = layout.num_views(), d = f.token_dim();
  const Index dc = f.cls_dim() > 0 ? f.cls_dim() : d;
  io::HeadsExpectation expect;
  expect.token_dim = d;
  expect.num_views = v;
  expect.summary_dim = dc;
  const Heads<float> heads = io::load_heads<float>(weights, expect);
  // Row f is frame f's inter-head input [c_0, …, c_{V−1}].
  RowMatrixX<float> summaries(frames, v * dc);
  if (f.cls_dim() > 0) {
    const RowMatrixX<float> cls = f.cls(episode);  // F·V x D_c, the same bytes as F x V·D_c
    summaries = Eigen::Map<const RowMatrixX<float>>(cls.data(), frames, v * dc);
  } else {
    const RowMatrixX<float> tokens = f.tokens(episode);
    for (Index i = 0; i < frames; ++i)
      mean_summaries(layout, tokens.row(i * n).data(), d, d, summaries.row(i).data());
  }
  const RowMatrixX<float> logits = heads.inter.forward(summaries);
  std::vector<float> out(static_cast<std::size_t>(frames * v));
  for (Index i = 0; i < frames * v; ++i) out[std::size_t(i)] = sigmoid(logits.data()[i]);
  return out;
}

}  // namespace

void add_viz(CLI::App& root) {
  CLI::App* viz = root.add_subcommand(
      "viz",
      "Draw pictures (PNG, SVG or PDF) of the scores and of what is kept: heatmap (S_intra or "
      "refined S per "
      "view), overlay (the kept tokens), select (both, from a scores file), timeline (S_inter of "
      "each camera over an episode). Prints the written file and its size as JSON.");
  viz->require_subcommand(1);

  {
    auto o = std::make_shared<ObservationArgs>();
    auto p = std::make_shared<PictureArgs>();
    CLI::App* cmd = viz->add_subcommand(
        "heatmap",
        "Score one observation with trained heads and draw S_intra per view (or, with "
        "--refined, the refined scores after spatial weighting and normalisation).");
    add_observation_options(*cmd, *o);
    add_picture_options(*cmd, *p, true);
    cmd->add_flag("--refined", o->refined, "draw the refined scores instead of S_intra");
    cmd->callback([o, p, cmd] {
      p->title_given = cmd->count("--title") > 0;
      check_output(*p, {o->weights, o->tokens, o->features});
      const Observation obs = load_observation(*o);
      const BasicSelection<float> s = score(*o, obs);
      const auto images = camera_images(*p, obs.layout.num_views());
      write(heatmap(obs.layout, s, o->refined, o->selection, *p, images), *p);
    });
  }
  {
    auto o = std::make_shared<ObservationArgs>();
    auto p = std::make_shared<PictureArgs>();
    CLI::App* cmd = viz->add_subcommand(
        "overlay",
        "Prune one observation with trained heads and draw which tokens are kept: pruned "
        "patches dimmed, kept regions outlined, over the camera images when given.");
    add_observation_options(*cmd, *o);
    add_picture_options(*cmd, *p, true);
    cmd->callback([o, p, cmd] {
      p->title_given = cmd->count("--title") > 0;
      check_output(*p, {o->weights, o->tokens, o->features});
      const Observation obs = load_observation(*o);
      const BasicSelection<float> s = score(*o, obs);
      const auto images = camera_images(*p, obs.layout.num_views());
      write(overlay(obs.layout, s, *p, images, true), *p, {{"K", s.kept.size()}});
    });
  }
  {
    auto scores = std::make_shared<std::string>();
    auto sel = std::make_shared<SelectionArgs>();
    auto refined = std::make_shared<bool>(false);
    auto p = std::make_shared<PictureArgs>();
    CLI::App* cmd = viz->add_subcommand(
        "select",
        "Select from a scores file (intra.{v} [H_v, W_v], inter [V], as for bfa select) and "
        "draw the heatmap above the kept-token overlay.");
    cmd->add_option("--scores", *scores, "scores file (safetensors)")->required();
    add_selection_options(*cmd, *sel);
    add_picture_options(*cmd, *p, true);
    cmd->add_flag("--refined", *refined, "draw the refined scores instead of S_intra");
    cmd->callback([scores, sel, refined, p, cmd] {
      p->title_given = cmd->count("--title") > 0;
      check_strategy(*sel);
      check_output(*p, {*scores});
      const io::ScoreFile<float> f = io::load_scores<float>(*scores);
      check_saw_limit(f.layout, *scores, !sel->no_saw);
      Selector<float> selector(f.layout, to_options(*sel, f.layout.num_views()));
      const BasicSelection<float> s = selector.select(f.intra.data(), f.inter.data());
      const auto images = camera_images(*p, f.layout.num_views());
      // Both figures put the views in the same columns: stacked, they line up.
      const viz::Figure top = heatmap(f.layout, s, *refined, *sel, *p, images);
      const viz::Figure bottom = overlay(f.layout, s, *p, images, false);
      write(viz::stack_figures({top, bottom}, 16), *p, {{"K", s.kept.size()}});
    });
  }
  {
    auto weights = std::make_shared<std::string>();
    auto features = std::make_shared<std::string>();
    auto phases = std::make_shared<std::string>();
    auto arms = std::make_shared<std::string>();
    auto plot = std::make_shared<std::string>("640x240");
    auto episode = std::make_shared<Index>(0);
    auto p = std::make_shared<PictureArgs>();
    CLI::App* cmd = viz->add_subcommand(
        "timeline",
        "Run the inter head on every frame of one episode of a features file and plot S_inter of "
        "each camera over the frames, with the arms' phases as bands.");
    cmd->add_option("--weights", *weights, "heads file (safetensors)")->required();
    cmd->add_option("--features", *features, "features file (as for bfa train)")->required();
    cmd->add_option("--episode", *episode, "episode number")
        ->required()
        ->check(CLI::NonNegativeNumber);
    cmd->add_option("--phases", *phases,
                    "phase file (as for bfa annotate): its non-idle intervals of the episode are "
                    "drawn as bands");
    cmd->add_option("--arm", *arms,
                    "arms whose phases are drawn, comma-separated (default: the lowest-numbered "
                    "arm with a non-idle interval in the episode); each arm's bands are labelled "
                    "in a row of their own, named after the arm");
    cmd->add_option("--plot-size", *plot, "plot area in pixels, WxH (each >= 32)")
        ->capture_default_str();
    add_picture_options(*cmd, *p, false);
    cmd->callback([=] {
      Index pw = 0, ph = 0;
      if (!parse_pair(*plot, pw, ph) || pw < 32 || ph < 32 || pw > 16384 || ph > 16384)
        throw UsageError("--plot-size '" + *plot + "' is not WxH with sides in [32, 16384]");
      const std::vector<Index> arm_list = parse_index_list(*arms, "--arm", 0);
      check_output(*p, {*weights, *features, *phases});
      const FeaturesFile f = FeaturesFile::open(*features);
      BFA_CHECK(f.has_episode(*episode), *features, " has no episode ", *episode);
      const Index frames = f.frames(*episode), views = f.layout().num_views();
      const std::vector<float> inter = inter_scores(f, *episode, *weights);

      viz::TimelineOptions t;
      t.title = cmd->count("--title") ? p->title
                                      : "Inter-view scores, episode " + std::to_string(*episode);
      t.camera_names = view_names(*p, views);
      t.plot_width = int(pw);
      t.plot_height = int(ph);
      if (!phases->empty()) {
        std::vector<PhaseInterval> intervals;
        for (const PhaseInterval& i : load_phase_intervals(*phases).intervals())
          if (i.episode == *episode && i.phase != Phase::idle && i.first < frames)
            intervals.push_back(i);
        // Default: one arm's bands (intervals() is sorted by arm, so this is the first one).
        std::set<Index> shown(arm_list.begin(), arm_list.end());
        if (shown.empty() && !intervals.empty()) shown.insert(intervals.front().arm);
        intervals.erase(std::remove_if(intervals.begin(), intervals.end(),
                                       [&](const PhaseInterval& i) { return !shown.count(i.arm); }),
                        intervals.end());
        for (const PhaseInterval& i : intervals)
          // Frames past the features' end are not plotted; the band stops with the plot.
          t.phases.push_back({i.first, std::min(i.last, frames - 1), phase_name(i.phase),
                              "arm " + std::to_string(i.arm)});
      }
      nlohmann::json scores = nlohmann::json::array();
      for (Index i = 0; i < frames; ++i)
        scores.push_back(
            std::vector<float>(inter.begin() + i * views, inter.begin() + (i + 1) * views));
      write(viz::inter_timeline_figure(inter.data(), frames, views, t), *p,
            {{"episode", *episode}, {"frames", frames}, {"inter", scores}});
    });
  }
}

}  // namespace bfa::cli

#else  // BFA_WITH_VIZ

namespace bfa::cli {

void add_viz(CLI::App& root) {
  CLI::App* viz = root.add_subcommand(
      "viz", std::string("Draw pictures of the scores and of what is kept: not in this build (") +
                 kNoPictures + ").");
  // Whatever follows (a picture command and its options) is taken, and refused as a whole.
  viz->allow_extras();
  viz->callback([] { throw std::runtime_error(std::string("viz: ") + kNoPictures); });
}

}  // namespace bfa::cli

#endif  // BFA_WITH_VIZ
