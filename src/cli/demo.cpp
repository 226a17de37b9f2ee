// bfa demo: the main job. Makes synthetic episodes, labels them, trains both heads, runs
// every strategy on held-out frames, prints the quality table and draws the pictures,
// with no input file.
#include <algorithm>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>

#include "bfa/io/file.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/quality.hpp"
#include "bfa/strategies.hpp"
#include "commands.hpp"
#if BFA_WITH_VIZ
#include "bfa/viz.hpp"
#endif

namespace bfa::cli {
namespace {

#if BFA_WITH_VIZ
// A stand-in camera image for a synthetic view: the table in grey, distractors blue, the
// targets orange and the grippers green, at the encoder's pixel size.
viz::Image scene_image(const Episode& e, const Frame& f, Index v) {
  const Grid g = e.layout.grid(v);
  viz::Image img(int(g.cols * e.patch.width), int(g.rows * e.patch.height), viz::Rgb{96, 96, 96});
  auto paint = [&](const Box& b, viz::Rgb c) {
    if (b.empty()) return;
    viz::fill_rect(
        img,
        viz::Rect{int(b.x0), int(b.y0), int(std::ceil(b.x1 - b.x0)), int(std::ceil(b.y1 - b.y0))},
        c);
  };
  const ViewBoxes& b = f.boxes[std::size_t(v)];
  for (const Box& x : b.distractors) paint(x, viz::Rgb{70, 110, 200});
  for (const Box& x : b.targets) paint(x, viz::Rgb{240, 150, 40});
  for (const Box& x : b.grippers) paint(x, viz::Rgb{60, 200, 90});
  return img;
}

std::vector<std::string> camera_names(Index arms) {
  std::vector<std::string> n{"head"};
  if (arms == 1) n.push_back("wrist");
  if (arms == 2) n.insert(n.end(), {"left wrist", "right wrist"});
  return n;
}

// The held-out frame with the most arms interacting, the middle one of such frames.
Index showcase_frame(const Episode& e) {
  std::vector<Index> best;
  Index most = -1;
  for (Index f = 0; f < e.num_frames(); ++f) {
    Index k = 0;
    for (Phase p : e.frames[std::size_t(f)].phases) k += interacts(p);
    if (k > most) most = k, best.clear();
    if (k == most) best.push_back(f);
  }
  return best[best.size() / 2];
}

// Bands of constant interaction: which arms interact (docs/annotation.md), one band per run of
// frames, so bands never overlap and their labels never collide.
std::vector<viz::Phase> interaction_bands(const Episode& e) {
  const auto names = camera_names(e.num_arms());
  auto state = [&](Index f) {
    std::string label;
    for (Index a = 0; a < e.num_arms(); ++a)
      if (interacts(e.frames[std::size_t(f)].phases[std::size_t(a)]))
        label += (label.empty() ? "" : " + ") +
                 names[std::size_t(1 + a)].substr(0, names[std::size_t(1 + a)].find(' '));
    return label;
  };
  std::vector<viz::Phase> bands;
  for (Index f = 0; f < e.num_frames();) {
    const std::string label = state(f);
    Index last = f;
    while (last + 1 < e.num_frames() && state(last + 1) == label) ++last;
    if (!label.empty()) bands.push_back({f, last, label});
    f = last + 1;
  }
  return bands;
}
#endif  // BFA_WITH_VIZ

// The bound on the work of one demo call (commands.hpp, docs/reliability.md).
void check_demo_limits(const QualityOptions& q) {
  const auto at_most = [](Index value, Index limit, const char* option) {
    if (value > limit)
      throw UsageError(std::string(option) + " " + std::to_string(value) +
                       " exceeds the limit of " + std::to_string(limit));
  };
  at_most(q.scene.token_dim, limits::kDemoTokenDim, "--dim");
  at_most(q.scene.num_frames, limits::kDemoFrames, "--frames");
  at_most(q.train_episodes, limits::kDemoEpisodes, "--train-episodes");
  at_most(q.heldout_episodes, limits::kDemoEpisodes, "--heldout-episodes");
  at_most(q.train.epochs, limits::kEpochs, "--epochs");
  if (q.train.epochs < 0)
    throw UsageError("--epochs " + std::to_string(q.train.epochs) + " must be >= 0");
  const double n = double(q.scene.head_grid.size()) +
                   double(q.scene.num_arms) * double(q.scene.wrist_grid.size());
  const double values = double(q.train_episodes + q.heldout_episodes) * double(q.scene.num_frames) *
                        n * double(q.scene.token_dim);
  if (values > limits::kDemoTokenValues)
    throw UsageError("the demo would generate " + std::to_string(values) +
                     " token values ((--train-episodes + --heldout-episodes) x --frames x N=" +
                     std::to_string(Index(n)) + " x --dim) but the limit is " +
                     std::to_string(limits::kDemoTokenValues) + "; lower one of them");
}

#if BFA_WITH_VIZ
// Draws the pictures of one held-out episode into `out`; returns the lines that list them.
template <class Say>
std::vector<std::string> draw_pictures(const QualityReport& rep, const QualityOptions& q,
                                       const std::filesystem::path& out, Say say) {
  const Episode& e = rep.heldout.front();
  const Index shown = showcase_frame(e);
  const Frame& f = e.frames[std::size_t(shown)];
  const auto names = camera_names(e.num_arms());
  Pruner<float> pruner(rep.heads, e.layout);
  const Selection s = pruner.select(token_map(f.tokens));
  std::vector<viz::Image> images;
  for (Index v = 0; v < e.num_views(); ++v) images.push_back(scene_image(e, f, v));
  const std::string frame_note = " (held-out frame " + std::to_string(shown) + ")";
  viz::HeatmapOptions h;
  h.view_names = names;
  h.title = "S_intra" + frame_note;
  const viz::Image intra = viz::render_heatmap(e.layout, s.intra, {}, h);
  h.title = "refined S (SAW + minmax)" + frame_note;
  const viz::Image refined = viz::render_heatmap(e.layout, s.refined, {}, h);
  viz::OverlayOptions ov;
  ov.view_names = names;
  ov.title = "BFA++ kept tokens" + frame_note + ": green gripper, orange target, blue distractors";
  const viz::Image kept = viz::render_kept_overlay(e.layout, s.kept, images, ov);
  StrategyOptions so;
  so.seed = q.seed;
  auto random = make_strategy("random", e.layout, so);
  StrategyInputs in;
  in.intra = s.intra;
  in.inter = s.inter;
  const StrategyResult rr = random->run(in);
  ov.title = "random drop, same K" + frame_note;
  const viz::Image kept_random = viz::render_kept_overlay(e.layout, rr.kept, images, ov);
  std::vector<float> inter;
  for (const Frame& fr : e.frames) {
    const Selection& x = pruner.select(token_map(fr.tokens));
    inter.insert(inter.end(), x.inter.begin(), x.inter.end());
  }
  viz::TimelineOptions tl;
  tl.title = "S_inter of each camera over held-out episode 0 (bands: arms interacting, L/R)";
  tl.camera_names = names;
  tl.phases = interaction_bands(e);
  const viz::Image timeline = viz::render_inter_timeline(inter, e.num_views(), tl);
  const std::vector<std::pair<std::string, const viz::Image*>> pictures{
      {"intra_heatmap.png", &intra},
      {"refined_heatmap.png", &refined},
      {"kept_bfapp.png", &kept},
      {"kept_random.png", &kept_random},
      {"inter_timeline.png", &timeline}};
  say("pictures: drawing " + std::to_string(pictures.size() + 1) + " PNG files");
  std::vector<viz::Image> all;
  std::vector<std::string> lines;
  for (const auto& [name, img] : pictures) {
    viz::write_png((out / name).string(), *img);
    all.push_back(*img);
    lines.push_back((out / name).string());
  }
  viz::write_png((out / "summary.png").string(), viz::stack_vertical(all, 16));
  lines.push_back((out / "summary.png").string() + "  (all of the above)");
  return lines;
}
#else
template <class Say>
std::vector<std::string> draw_pictures(const QualityReport&, const QualityOptions&,
                                       const std::filesystem::path&, Say say) {
  say("pictures: not drawn: " + std::string(kNoPictures));
  return {};
}
#endif

}  // namespace

void add_demo(CLI::App& root) {
  struct Args {
    std::string output = "bfa-demo";
    QualityOptions quality;
  };
  auto a = std::make_shared<Args>();
  CLI::App* cmd = root.add_subcommand(
      "demo",
      "Run the whole method on seeded synthetic scenes (no input files): make episodes, "
      "annotate them, train both heads, prune held-out frames with every strategy at the "
      "paper's budget, print the quality table and write pictures and tables to --output.");
  cmd->add_option("--output", a->output, "folder for pictures, tables and the trained heads")
      ->capture_default_str();
  cmd->add_option("--seed", a->quality.seed, "seed of episodes, training and `random`")
      ->capture_default_str();
  cmd->add_option("--train-episodes", a->quality.train_episodes, "episodes to train on")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--heldout-episodes", a->quality.heldout_episodes, "episodes to score on")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--frames", a->quality.scene.num_frames, "frames per episode (>= 8)")
      ->capture_default_str();
  cmd->add_option("--dim", a->quality.scene.token_dim, "token width D")->capture_default_str();
  cmd->add_option("--noise", a->quality.scene.noise, "token noise (sigma)")->capture_default_str();
  cmd->add_option("--epochs", a->quality.train.epochs, "training epochs")->capture_default_str();
  cmd->callback([a] {
    namespace fs = std::filesystem;
    const auto t0 = std::chrono::steady_clock::now();
    auto say = [&](const std::string& line) {
      const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      char stamp[32];
      std::snprintf(stamp, sizeof stamp, "[%6.2fs] ", s);
      std::cout << stamp << line << std::endl;
    };
    try {
      a->quality.scene.validate();
    } catch (const InvalidArgument& e) {
      throw UsageError(e.what());  // a bad option value, as everywhere else: exit 2
    }
    check_demo_limits(a->quality);
    fs::create_directories(a->output);
    // Before the long work: every file below can be written there.
    io::check_output_path((fs::path(a->output) / "quality.md").string(), {});
    const QualityReport rep = run_quality(a->quality, say);

    // The table, as Markdown on stdout and in files.
    const std::string md = quality_markdown(rep);
    std::cout << "\nHeld-out quality at K=" << rep.budget << " of "
              << rep.train.front().layout.num_tokens() << " tokens (alpha "
              << "paper default, beta " << a->quality.selection.beta << "):\n\n"
              << md << "\n";
    const std::string heads_md = heads_markdown(rep);
    std::cout << "Trained heads on the held-out frames (Inter-IP per camera; a wrist's S_inter "
                 "while its arm interacts against while only the other arm does):\n\n"
              << heads_md << "\n";
    const fs::path out(a->output);
    io::write_file_atomically((out / "quality.md").string(), md + "\n" + heads_md);
    io::write_file_atomically((out / "quality.json").string(), quality_json(rep) + "\n");
    io::save_heads((out / "heads.safetensors").string(), rep.heads);

    // Pictures of one held-out episode, where this bfa draws them (BFA_VIZ).
    const std::vector<std::string> pictures = draw_pictures(rep, a->quality, out, say);
    std::cout << "\nwrote to " << fs::absolute(out).string() << ":\n";
    for (const std::string& line : pictures) std::cout << "  " << line << "\n";
    std::cout << "  " << (out / "quality.md").string() << ", " << (out / "quality.json").string()
              << ", " << (out / "heads.safetensors").string() << "\n";
    say("done");
  });
}

}  // namespace bfa::cli
