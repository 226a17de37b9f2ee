// bfa select / bfa prune / bfa inspect.
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <limits>
#include <memory>

#include "../io/messages.hpp"
#include "bfa/io/file.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/strategies.hpp"
#include "commands.hpp"

namespace bfa::cli {

namespace {

using io::messages::shown;

// The numeric checks of check_numeric_options, on an option's text.
std::string check_float(const std::string& text) {
  if (text.empty()) return "an empty value is not a number";
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (end != text.c_str() + text.size() || std::isspace(static_cast<unsigned char>(text[0])))
    return "'" + shown(text) + "' is not a number";
  if (!std::isfinite(v)) return "'" + shown(text) + "' is not a finite number";
  return {};
}

template <class Int>
std::string check_integer(const std::string& text) {
  if (text.empty()) return "an empty value is not an integer";
  const char* first = text.data();
  const char* last = text.data() + text.size();
  if (std::is_unsigned_v<Int> && (text[0] == '-' || text[0] == '+'))
    return "'" + shown(text) + "' must be an integer >= 0 without a sign";
  Int v = 0;
  const auto [ptr, ec] = std::from_chars(first, last, v);
  if (ec == std::errc::result_out_of_range)
    return "'" + shown(text) + "' is out of range (" +
           std::to_string(std::numeric_limits<Int>::min()) + " .. " +
           std::to_string(std::numeric_limits<Int>::max()) + ")";
  if (ec != std::errc() || ptr != last) return "'" + shown(text) + "' is not a decimal integer";
  return {};
}

void add_numeric_checks(CLI::App& app) {
  for (CLI::Option* o : app.get_options()) {
    if (o->get_expected_max() == 0) continue;  // a flag
    // "FLOAT", or "FLOAT:<validator descriptions>" once validators are attached.
    std::string type = o->get_type_name();
    type = type.substr(0, type.find(':'));
    if (type == "FLOAT")
      o->check(CLI::Validator(check_float, ""));
    else if (type == "INT")
      o->check(CLI::Validator(check_integer<long long>, ""));
    else if (type == "UINT")
      o->check(CLI::Validator(check_integer<unsigned long long>, ""));
  }
  for (CLI::App* sub : app.get_subcommands({})) add_numeric_checks(*sub);
}

}  // namespace

void check_numeric_options(CLI::App& app) {
  add_numeric_checks(app);
}

void check_saw_limit(const ViewLayout& layout, const std::string& file, bool saw_enabled) {
  if (!saw_enabled) return;
  for (Index v = 0; v < layout.num_views(); ++v)
    BFA_CHECK(layout.view_size(v) <= limits::kSawViewTokens, shown(file, 300), ": view ", v,
              " has a ", layout.grid(v).rows, "x", layout.grid(v).cols, " grid (",
              layout.view_size(v), " tokens) but the CLI's spatial weighting takes at most ",
              limits::kSawViewTokens,
              " tokens per view (its cost grows as N_v^2; --no-saw "
              "lifts the limit)");
}

std::vector<double> parse_list(const std::string& text, const char* option) {
  std::vector<double> out;
  std::size_t pos = 0;
  while (pos <= text.size()) {
    const std::size_t comma = text.find(',', pos);
    const std::string item = text.substr(pos, comma == std::string::npos ? comma : comma - pos);
    std::size_t used = 0;
    double x = 0;
    try {
      x = std::stod(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (item.empty() || used != item.size() || std::isspace(static_cast<unsigned char>(item[0])))
      throw UsageError(std::string(option) + " '" + shown(text) + "': '" + shown(item) +
                       "' is not a number");
    if (!std::isfinite(x))
      throw UsageError(std::string(option) + " '" + shown(text) + "': '" + shown(item) +
                       "' is not a finite number");
    out.push_back(x);
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return out;
}

void add_selection_options(CLI::App& cmd, SelectionArgs& a) {
  cmd.add_option("--alpha", a.alpha,
                 "local drop ratio per view: one value for all views or one per view, "
                 "comma-separated (default 0.3,0.2,0.2 for V=3, else 0.2 each)")
      ->check(CLI::Validator(
          [](std::string& text) {
            try {
              parse_list(text, "--alpha");
            } catch (const UsageError& e) {
              return std::string(e.what());
            }
            return std::string();
          },
          "A[,A...]"));
  cmd.add_option("--beta", a.beta, "global drop ratio in [0, 1)")->capture_default_str();
  cmd.add_option("--eps", a.eps, "epsilon of the spatial weighting, > 0")->capture_default_str();
  cmd.add_option("--norm", a.norm, "normalisation of the weighted scores")
      ->check(CLI::IsMember({"minmax", "max", "none"}))
      ->capture_default_str();
  cmd.add_flag("--no-saw", a.no_saw, "turn spatial adaptive weighting off (R = S_intra)");
  cmd.add_option("--strategy", a.strategy,
                 "selection strategy (docs/strategies.md): bfapp (BFA++); the ablations and "
                 "baselines no_inter, view_budget, flat, no_saw, random (--seed) and "
                 "adaptive_ratio (a variable K) run from scores in both select and prune; "
                 "pool (pooled rows) and dart read the token rows, so bfa prune runs them; "
                 "topk_external ranks your own per-token scores, given as external.{v} "
                 "[H_v, W_v] tensors in the scores file, so bfa select runs it; bfa viz "
                 "draws bfapp only")
      ->check(CLI::IsMember(strategy_names()))
      ->capture_default_str();
  cmd.add_option("--seed", a.seed, "seed of the random strategy")->capture_default_str();
  cmd.add_flag("--strict", a.strict, "non-finite scores are an error instead of being set to 0");
}

SelectionOptions to_options(const SelectionArgs& a, Index views) {
  SelectionOptions o;
  if (!a.alpha.empty()) {
    o.alpha = parse_list(a.alpha, "--alpha");
    if (o.alpha.size() != 1 && Index(o.alpha.size()) != views)
      throw UsageError("--alpha has " + std::to_string(o.alpha.size()) +
                       " values but the input has V=" + std::to_string(views) +
                       " views (give 1 or " + std::to_string(views) + ")");
    for (const double x : o.alpha)
      if (!(x >= 0.0 && x <= 1.0))
        throw UsageError(
            detail::concat("--alpha '", shown(a.alpha), "': ", x, " is outside [0, 1]"));
  }
  // The library's ranges, checked here so that a bad option is a usage error (exit 2)
  // like every other out-of-range option value.
  if (!(a.beta >= 0.0 && a.beta < 1.0))
    throw UsageError(detail::concat("--beta ", a.beta, " is outside [0, 1)"));
  if (!(std::isfinite(a.eps) && a.eps > 0.0))
    throw UsageError(detail::concat("--eps ", a.eps, " must be > 0"));
  o.beta = a.beta;
  o.saw.enabled = !a.no_saw;
  o.saw.eps = a.eps;
  o.saw.normalization = parse_normalization(a.norm);
  o.strict = a.strict;
  return o;
}

void print_json(const nlohmann::json& j) {
  std::cout << j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) << "\n";
}

namespace {

template <class S>
nlohmann::json per_view(const ViewLayout& layout, const std::vector<S>& values) {
  nlohmann::json out = nlohmann::json::array();
  for (Index v = 0; v < layout.num_views(); ++v)
    out.push_back(std::vector<S>(values.begin() + layout.offset(v),
                                 values.begin() + layout.offset(v) + layout.view_size(v)));
  return out;
}

template <class S>
nlohmann::json selection_json(const ViewLayout& layout, const BasicSelection<S>& s) {
  nlohmann::json j;
  j["K"] = s.kept.size();
  j["kept"] = s.kept;
  j["kept_per_view"] = s.kept_per_view;
  j["inter"] = s.inter;
  j["refined"] = per_view(layout, s.refined);
  j["replaced_nonfinite"] = s.replaced_nonfinite;
  return j;
}

// A baseline or ablation strategy's result: the fields of a selection where they apply,
// plus what kind of output it is.
nlohmann::json strategy_json(const ViewLayout& layout, const std::string& name,
                             const StrategyResult& r) {
  nlohmann::json j;
  j["strategy"] = name;
  j["output"] = to_string(r.kind);
  j["adaptive"] = r.adaptive_size;
  j["K"] = r.size();
  j["kept"] = r.kept;
  j["kept_per_view"] = r.kept_per_view;
  if (r.kind == OutputKind::pooled_rows) {
    nlohmann::json grids = nlohmann::json::array();
    for (const Grid& g : r.pooled_grids) grids.push_back({g.rows, g.cols});
    j["pooled_grids"] = grids;
  }
  if (!r.inter.empty()) j["inter"] = r.inter;
  if (!r.refined.empty()) j["refined"] = per_view(layout, r.refined);
  j["replaced_nonfinite"] = r.replaced_nonfinite;
  return j;
}

// The text summary's content and the kept-indices file of a selection (--format text,
// --output).
template <class S>
SelectionSummary summary_of(const BasicSelection<S>& s) {
  SelectionSummary m;
  m.size = Index(s.kept.size());
  m.kept = s.kept;
  m.kept_per_view = s.kept_per_view;
  m.inter.assign(s.inter.begin(), s.inter.end());
  m.replaced_nonfinite = s.replaced_nonfinite;
  return m;
}

SelectionSummary summary_of(const std::string& name, const StrategyResult& r) {
  SelectionSummary m;
  m.strategy = name;
  m.size = r.size();
  m.adaptive = r.adaptive_size;
  m.pooled = r.kind == OutputKind::pooled_rows;
  m.kept = r.kept;
  m.kept_per_view = r.kept_per_view;
  m.inter.assign(r.inter.begin(), r.inter.end());
  m.pooled_grids = r.pooled_grids;
  m.replaced_nonfinite = r.replaced_nonfinite;
  return m;
}

template <class S>
KeptOutput kept_output(const std::vector<Index>& kept, const std::vector<Index>& per_view,
                       const std::vector<S>& scores, const char* by) {
  return KeptOutput{kept, per_view, std::vector<double>(scores.begin(), scores.end()), by};
}

// The output options of select and prune: --format, and where the kept indices go.
struct OutputArgs {
  std::string format = "json";
  std::string output;
};

// Prints the command's JSON document, or the text summary (plus `extra` lines).
void print_result(const OutputArgs& out, const nlohmann::json& j, const ViewLayout& layout,
                  const SelectionSummary& summary, const std::string& extra = {}) {
  if (out.format == "text") {
    std::cout << summary_text(layout, summary) << extra;
    if (!out.output.empty()) std::cout << "wrote " << shown(out.output, 300) << "\n";
    return;
  }
  print_json(j);
}

// Runs a strategy other than bfapp on scores (and tokens, where it reads them).
StrategyResult run_strategy(const SelectionArgs& a, const SelectionOptions& o,
                            const ViewLayout& layout, const std::vector<float>& intra,
                            const std::vector<float>& inter, const RowMatrixXf* tokens,
                            const std::vector<float>* external) {
  StrategyOptions so;
  so.selection = o;
  so.seed = a.seed;
  auto s = make_strategy(a.strategy, layout, so);
  if (s->needs().tokens && !tokens)
    throw UsageError("strategy '" + a.strategy +
                     "' reads token rows: run it with bfa prune, not bfa select");
  if (s->needs().external && !external)
    throw UsageError("strategy '" + a.strategy +
                     "' ranks external scores: give them as external.{v} [H_v, W_v] tensors in "
                     "the scores file of bfa select");
  StrategyInputs in;
  in.intra = intra;
  in.inter = inter;
  if (tokens) in.tokens = token_map(*tokens);
  if (external) in.external = *external;
  return s->run(in);
}

}  // namespace

void add_select(CLI::App& root) {
  auto args = std::make_shared<SelectionArgs>();
  auto scores = std::make_shared<std::string>();
  auto out = std::make_shared<OutputArgs>();
  CLI::App* cmd = root.add_subcommand(
      "select",
      "Select tokens from precomputed scores (intra.{v} [H_v, W_v] sigmoid scores and inter [V] "
      "in a safetensors file) and print the selection as JSON (or, with --format text, a "
      "summary).");
  cmd->add_option("--scores", *scores, "scores file (safetensors)")->required();
  add_selection_options(*cmd, *args);
  // --- output options (--format, --output) ---
  add_format_option(*cmd, out->format);
  cmd->add_option("--output", out->output,
                  "also write the kept indices to this file: CSV (index,view,row,col,score) "
                  "when it ends in .csv, else safetensors (kept [K], kept_per_view [V], I64)");
  // ---
  cmd->callback([args, scores, out] {
    // Before any work: the output can be written and is not an input.
    if (!out->output.empty()) io::check_output_path(out->output, {*scores});
    if (args->strategy != "bfapp") {
      const io::SafetensorsFile file = io::SafetensorsFile::load(*scores);
      const io::ScoreFile<float> f = io::load_scores<float>(file);
      check_saw_limit(f.layout, *scores, !args->no_saw);
      std::vector<float> external;
      for (Index v = 0; file.find("external." + std::to_string(v)); ++v) {
        const RowMatrixXf e = file.matrix<float>("external." + std::to_string(v));
        external.insert(external.end(), e.data(), e.data() + e.size());
      }
      if (!external.empty() && Index(external.size()) != f.layout.num_tokens())
        throw FormatError(*scores + ": external.{v} hold " + std::to_string(external.size()) +
                          " scores but intra.{v} hold N=" + std::to_string(f.layout.num_tokens()));
      const StrategyResult r =
          run_strategy(*args, to_options(*args, f.layout.num_views()), f.layout, f.intra, f.inter,
                       nullptr, external.empty() ? nullptr : &external);
      if (!out->output.empty())
        write_kept_file(out->output, f.layout,
                        kept_output(r.kept, r.kept_per_view, r.refined, "bfa select"));
      print_result(*out, strategy_json(f.layout, args->strategy, r), f.layout,
                   summary_of(args->strategy, r));
      return;
    }
    const io::ScoreFile<double> f = io::load_scores<double>(*scores);
    check_saw_limit(f.layout, *scores, !args->no_saw);
    Selector<double> selector(f.layout, to_options(*args, f.layout.num_views()));
    const BasicSelection<double> s = selector.select(f.intra.data(), f.inter.data());
    if (!out->output.empty())
      write_kept_file(out->output, f.layout,
                      kept_output(s.kept, s.kept_per_view, s.refined, "bfa select"));
    print_result(*out, selection_json(f.layout, s), f.layout, summary_of(s));
  });
}

// --- prune --precision bf16|int8 (the reduced-precision heads) ---
// The default prune computes in double; a reduced head precision needs the float Pruner
// (bfa/precision.hpp), so this path loads the heads and tokens as float and otherwise
// prints what the double path prints, plus "head_precision" (asked for) and
// "head_precision_run" (what ran: fp32 where this CPU runs the asked one slower, unless
// --force-precision; bfa/precision.hpp) and "rescore_fraction" (PrunerOptions::
// rescore_fraction; 0 where the heads ran in fp32, which re-score nothing).
void prune_reduced(const SelectionArgs& args, const std::string& weights, const std::string& tokens,
                   const OutputArgs& out, HeadPrecision precision, bool force, double rescore) {
  const io::TokenFile<float> t = io::load_tokens<float>(tokens);
  check_saw_limit(t.layout, tokens, !args.no_saw);
  io::HeadsExpectation expect;
  expect.token_dim = t.tokens.cols();
  expect.num_views = t.layout.num_views();
  if (t.cls.size() > 0) expect.summary_dim = t.cls.cols();
  PrunerOptions o;
  o.selection = to_options(args, t.layout.num_views());
  o.head_precision = precision;
  o.force_head_precision = force;
  o.rescore_fraction = rescore;
  Pruner<float> pruner(io::load_heads<float>(weights, expect), t.layout, o);
  const double rescore_run = pruner.head_precision() == HeadPrecision::fp32 ? 0.0 : rescore;
  const bool cls = t.cls.size() > 0;
  // The pruned rows (and the kept indices) go to --output: safetensors, or CSV alone.
  auto write_output = [&](const RowMatrixXf& rows, const KeptOutput& k) {
    if (out.output.empty()) return;
    io::SafetensorsWriter w;
    if (!is_csv_path(out.output)) w.add_matrix("pruned", rows.data(), {rows.rows(), rows.cols()});
    write_kept_file(out.output, t.layout, k, &w);
  };
  if (args.strategy != "bfapp") {
    const Selection& sc = cls ? pruner.select(token_map(t.tokens), token_map(t.cls))
                              : pruner.select(token_map(t.tokens));
    const std::vector<float> intra = sc.intra, inter = sc.inter;
    const StrategyResult r =
        run_strategy(args, o.selection, t.layout, intra, inter, &t.tokens, nullptr);
    nlohmann::json j = strategy_json(t.layout, args.strategy, r);
    j["intra"] = per_view(t.layout, intra);
    j["head_precision"] = to_string(precision);
    j["head_precision_run"] = to_string(pruner.head_precision());
    j["rescore_fraction"] = rescore_run;
    RowMatrixXf rows = r.pooled;
    if (r.kind == OutputKind::indices) {
      rows.resize(Index(r.kept.size()), t.tokens.cols());
      for (std::size_t i = 0; i < r.kept.size(); ++i) rows.row(Index(i)) = t.tokens.row(r.kept[i]);
    }
    write_output(rows, kept_output(r.kept, r.kept_per_view, r.refined, "bfa prune"));
    print_result(out, j, t.layout, summary_of(args.strategy, r));
    return;
  }
  RowMatrixXf rows(pruner.output_size(), t.tokens.cols());
  const Selection& s =
      cls ? pruner.prune(token_map(t.tokens), mutable_token_map(rows), {}, token_map(t.cls))
          : pruner.prune(token_map(t.tokens), mutable_token_map(rows));
  nlohmann::json j = selection_json(t.layout, s);
  j["intra"] = per_view(t.layout, s.intra);
  j["head_precision"] = to_string(precision);
  j["head_precision_run"] = to_string(pruner.head_precision());
  j["rescore_fraction"] = rescore_run;
  write_output(rows, kept_output(s.kept, s.kept_per_view, s.refined, "bfa prune"));
  print_result(out, j, t.layout, summary_of(s));
}

void add_prune(CLI::App& root) {
  auto args = std::make_shared<SelectionArgs>();
  auto weights = std::make_shared<std::string>();
  auto tokens = std::make_shared<std::string>();
  auto out = std::make_shared<OutputArgs>();
  CLI::App* cmd = root.add_subcommand(
      "prune",
      "Score one observation's tokens (tokens.{v} [H_v, W_v, D], optional cls [V, D_c]) with "
      "trained heads (intra.{k}.weight/bias, inter.{k}.weight/bias) and print what is kept as "
      "JSON (or, with --format text, a summary).");
  cmd->add_option("--weights", *weights, "heads file (safetensors, PyTorch state_dict names)")
      ->required();
  cmd->add_option("--tokens", *tokens, "tokens file (safetensors)")->required();
  add_selection_options(*cmd, *args);
  auto precision = std::make_shared<std::string>("fp32");
  cmd->add_option("--precision", *precision,
                  "the heads' GEMM arithmetic: fp32 (the default; this command then computes in "
                  "double), or bf16 / int8 (opt-in reduced precision, the rest in float; "
                  "docs/performance.md has what it costs)")
      ->check(CLI::IsMember({"fp32", "bf16", "int8"}))
      ->capture_default_str();
  auto force = std::make_shared<bool>(false);
  cmd->add_flag("--force-precision", *force,
                "run --precision's arithmetic even where this CPU runs it slower than fp32 "
                "(bf16 without bf16 instructions, int8 on the baseline kernel set), which "
                "otherwise fall back to fp32; the JSON's head_precision_run says what ran");
  auto rescore = std::make_shared<double>(PrunerOptions{}.rescore_fraction);
  cmd->add_option("--rescore-fraction", *rescore,
                  "with a reduced --precision that runs: the tokens within this fraction of "
                  "the survivors on each side of the global cut, and each view's extremes, "
                  "are re-scored by the fp32 intra head before a second selection; 0 = the "
                  "reduced precision alone; in [0, 1]; no effect on fp32")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  // --- output options (--format, --output) ---
  add_format_option(*cmd, out->format);
  cmd->add_option("--output", out->output,
                  "also write the result to this file: safetensors with the pruned tokens "
                  "(pruned [K, D]) and the kept indices (kept [K], kept_per_view [V], I64), or, "
                  "when it ends in .csv, the kept indices alone as CSV "
                  "(index,view,row,col,score)");
  // ---
  cmd->callback([args, weights, tokens, out, precision, force, rescore] {
    const std::string* output = &out->output;
    // Before any work: the output can be written and is not an input.
    if (!output->empty()) io::check_output_path(*output, {*weights, *tokens});
    if (*precision != "fp32")
      return prune_reduced(*args, *weights, *tokens, *out, parse_head_precision(*precision), *force,
                           *rescore);
    const io::TokenFile<double> t = io::load_tokens<double>(*tokens);
    check_saw_limit(t.layout, *tokens, !args->no_saw);
    io::HeadsExpectation expect;
    expect.token_dim = t.tokens.cols();
    expect.num_views = t.layout.num_views();
    if (t.cls.size() > 0) expect.summary_dim = t.cls.cols();
    Heads<double> heads = io::load_heads<double>(*weights, expect);
    PrunerOptions o;
    o.selection = to_options(*args, t.layout.num_views());
    o.rescore_fraction = *rescore;  // no effect on fp32 (its range is checked when parsed)
    Pruner<double> pruner(std::move(heads), t.layout, o);
    if (args->strategy != "bfapp") {
      // The heads' scores, then the strategy on them (and on the tokens, where it reads
      // them), in float as the strategies compute.
      const BasicSelection<double>& sc = t.cls.size() > 0
                                             ? pruner.select(token_map(t.tokens), token_map(t.cls))
                                             : pruner.select(token_map(t.tokens));
      const std::vector<float> intra(sc.intra.begin(), sc.intra.end());
      const std::vector<float> inter(sc.inter.begin(), sc.inter.end());
      const RowMatrixXf tf = t.tokens.cast<float>();
      const StrategyResult r =
          run_strategy(*args, o.selection, t.layout, intra, inter, &tf, nullptr);
      nlohmann::json j = strategy_json(t.layout, args->strategy, r);
      j["intra"] = per_view(t.layout, intra);
      if (!output->empty()) {
        RowMatrixXf rows = r.pooled;
        if (r.kind == OutputKind::indices) {
          rows.resize(Index(r.kept.size()), tf.cols());
          for (std::size_t i = 0; i < r.kept.size(); ++i) rows.row(Index(i)) = tf.row(r.kept[i]);
        }
        io::SafetensorsWriter w;
        if (!is_csv_path(*output)) w.add_matrix("pruned", rows.data(), {rows.rows(), rows.cols()});
        write_kept_file(*output, t.layout,
                        kept_output(r.kept, r.kept_per_view, r.refined, "bfa prune"), &w);
      }
      print_result(*out, j, t.layout, summary_of(args->strategy, r));
      return;
    }
    RowMatrixXd pruned(pruner.output_size(), t.tokens.cols());
    const BasicSelection<double>& s =
        t.cls.size() > 0
            ? pruner.prune(token_map(t.tokens), mutable_token_map(pruned), {}, token_map(t.cls))
            : pruner.prune(token_map(t.tokens), mutable_token_map(pruned));
    nlohmann::json j = selection_json(t.layout, s);
    j["intra"] = per_view(t.layout, s.intra);
    if (!output->empty()) {
      io::SafetensorsWriter w;
      if (!is_csv_path(*output))
        w.add_matrix("pruned", pruned.data(), {pruned.rows(), pruned.cols()});
      write_kept_file(*output, t.layout,
                      kept_output(s.kept, s.kept_per_view, s.refined, "bfa prune"), &w);
    }
    print_result(*out, j, t.layout, summary_of(s));
  });
}

void add_inspect(CLI::App& root) {
  auto file = std::make_shared<std::string>();
  auto json = std::make_shared<bool>(false);
  CLI::App* cmd = root.add_subcommand(
      "inspect",
      "Validate a safetensors file and list its tensors (name, dtype, shape) and metadata.");
  cmd->add_option("FILE", *file, "safetensors file")->required();
  cmd->add_flag("--json", *json, "print JSON instead of a table");
  cmd->callback([file, json] {
    const io::SafetensorsFile f = io::SafetensorsFile::load(*file);
    if (*json) {
      nlohmann::json j;
      j["file"] = f.name();
      j["metadata"] = f.metadata();
      j["tensors"] = nlohmann::json::array();
      for (const io::TensorInfo& t : f.tensors())
        j["tensors"].push_back({{"name", t.name},
                                {"dtype", io::dtype_name(t.dtype)},
                                {"shape", t.shape},
                                {"bytes", t.end - t.begin}});
      print_json(j);
      return;
    }
    // Text from the file is printed escaped (control characters as \xNN, so no terminal
    // escape or line break gets through) and shortened: names to 120 bytes, metadata
    // values to 200, shapes to 8 extents.
    std::size_t width = 4;
    std::vector<std::string> names;
    for (const io::TensorInfo& t : f.tensors()) {
      names.push_back(shown(t.name, 120));
      width = std::max(width, names.back().size());
    }
    std::cout << shown(f.name(), 300) << ": " << f.tensors().size() << " tensors\n";
    for (const auto& [k, v] : f.metadata())
      std::cout << "  metadata " << shown(k, 120) << " = " << shown(v, 200) << "\n";
    for (std::size_t i = 0; i < f.tensors().size(); ++i) {
      const io::TensorInfo& t = f.tensors()[i];
      std::printf("  %-*s  %-4s  %s\n", int(std::min<std::size_t>(width, 160)), names[i].c_str(),
                  io::dtype_name(t.dtype), io::messages::shape_text(t.shape).c_str());
    }
  });
}

}  // namespace bfa::cli
