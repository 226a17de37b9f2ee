#pragma once
// The subcommands of `bfa`. Each `add_*` registers one on the root app; its callback runs
// the command and writes its result to stdout. Errors are thrown and turned into one
// line on stderr by main (exit 2 for usage, 1 otherwise).

#include <CLI/CLI.hpp>
#include <array>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bfa/limits.hpp"
#include "bfa/selection.hpp"
#include "no_pictures.hpp"

namespace bfa::io {
class SafetensorsWriter;
}

namespace bfa::cli {

/// A command-line usage error (bad option value): exit status 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The options `select` and `prune` share (docs/cli.md).
struct SelectionArgs {
  std::string alpha;  // "a" or "a0,a1,…"; empty: paper default for V
  double beta = kDefaultBeta;
  double eps = 0.01;
  std::string norm = "minmax";
  bool no_saw = false;
  std::string strategy = "bfapp";
  bool strict = false;
  std::uint64_t seed = 0;  // for the `random` strategy
};

void add_selection_options(CLI::App& cmd, SelectionArgs& a);
/// Parses the shared options into library options for V views.
SelectionOptions to_options(const SelectionArgs& a, Index views);
/// "0.3,0.2" -> {0.3, 0.2}; throws UsageError naming the option.
std::vector<double> parse_list(const std::string& text, const char* option);

/// Adds to every option of `app` and of its subcommands, by the option's type: FLOAT
/// options must be a finite number (not empty, not nan/inf, no overflow to inf); INT
/// options a decimal integer that fits; UINT options (seeds) a decimal integer in
/// [0, 2^64 - 1] without a sign. A violation is a CLI::ValidationError (exit 2).
void check_numeric_options(CLI::App& app);

/// Upper bounds on the work one CLI call may be asked to do (docs/reliability.md). A
/// value beyond one is a usage error (exit 2) naming the option and the limit. Inputs
/// read from files are bounded by the library's own limits (bfa/limits.hpp) and by the
/// per-view SAW limit below (exit 1: the file, not the command line, is at fault).
namespace limits {
inline constexpr Index kDemoTokenDim = 4096;   ///< demo --dim
inline constexpr Index kDemoFrames = 10'000;   ///< demo --frames
inline constexpr Index kDemoEpisodes = 1'000;  ///< demo --train-episodes, --heldout-episodes
inline constexpr Index kEpochs = 100'000;      ///< demo/train --epochs
inline constexpr Index kHiddenWidth = 65'536;  ///< train --hidden, --inter-hidden (each)
inline constexpr Index kBatch = 65'536;        ///< train --batch
/// demo: (train + held-out episodes) x frames x N x D, the token values it generates.
inline constexpr double kDemoTokenValues = double(Index(1) << 28);
/// select/prune/viz with SAW on: tokens of one view (128 x 128); SAW costs N_v^2. The
/// library's own bound, checked here before any file is read further.
inline constexpr Index kSawViewTokens = bfa::kMaxSawViewTokens;
}  // namespace limits

/// Throws bfa::InvalidArgument (exit 1) when a view of `layout` (read from `file`) has
/// more than limits::kSawViewTokens tokens and SAW is on.
void check_saw_limit(const ViewLayout& layout, const std::string& file, bool saw_enabled);

/// Prints `j` as one JSON document on stdout. Strings that are not UTF-8 (a file name
/// in another encoding) are printed with U+FFFD in place of the bad bytes, never an
/// exception after the work is done.
void print_json(const nlohmann::json& j);

// ---------------------------------------------------------------------------------------
// Output formats and kept-indices files (selection_output.cpp; docs/cli.md "Output formats
// and files", docs/file-formats.md "Kept indices").

/// Adds `--format json|text` (default json) to a command.
void add_format_option(CLI::App& cmd, std::string& format);

/// What the text summary of a selection shows.
struct SelectionSummary {
  std::string strategy = "bfapp";
  Index size = 0;  ///< K: kept tokens, or pooled rows
  bool adaptive = false, pooled = false;
  std::vector<Index> kept, kept_per_view;
  std::vector<double> inter;  ///< S_inter per view (empty: the strategy has none)
  std::vector<Grid> pooled_grids;
  Index replaced_nonfinite = 0;
};

/// A few lines for people: K, kept and S_inter per view, the kept indices as runs.
std::string summary_text(const ViewLayout& layout, const SelectionSummary& s);

/// Sorted indices as runs "0-3,7,9-12", at most `max_runs` of them, then ",... (+n runs)";
/// "none" when empty.
std::string index_runs(const std::vector<Index>& indices, std::size_t max_runs = 24);

/// True when `path` ends in ".csv" (any case): kept indices go to a CSV file.
bool is_csv_path(const std::string& path);

/// The CSV form: header `index,view,row,col,score`, one line per kept token in kept
/// order; `score` is scores[index] (shortest round-trip text) or empty when `scores` is
/// shorter than N.
std::string kept_csv(const ViewLayout& layout, const std::vector<Index>& kept,
                     const std::vector<double>& scores);

/// A selection as `--output` writes it.
struct KeptOutput {
  std::vector<Index> kept, kept_per_view;
  std::vector<double> scores;  ///< per token (N), for the CSV's score column; may be empty
  std::string written_by;      ///< metadata `written_by` ("bfa select")
};

/// Writes `k` to `path`: CSV when is_csv_path(path), else safetensors with `kept` [K] and
/// `kept_per_view` [V] (I64) and metadata `grids`, `written_by`, added to `writer` when
/// given (prune's `pruned` rows) or to a writer of its own.
void write_kept_file(const std::string& path, const ViewLayout& layout, const KeptOutput& k,
                     io::SafetensorsWriter* writer = nullptr);

/// A kept-indices file read back: safetensors `kept` (I64, or integral F64/F32 of older
/// files) with the metadata `grids` when present, or the CSV.
struct KeptFile {
  std::string name;
  std::vector<Index> kept;
  std::string grids;                                ///< "" when the file does not say
  std::vector<std::array<Index, 3>> csv_positions;  ///< CSV: view, row, col of each entry
};
KeptFile read_kept_file(const std::string& path);

/// Checks the kept indices against `layout` (from `layout_source`): the grids agree when
/// the file names them, every index lies in [0, N) and appears once, and a CSV's view,
/// row and col columns are the index's. @throws FormatError / InvalidArgument (exit 1).
void check_kept(const KeptFile& k, const ViewLayout& layout, const std::string& layout_source);

void add_select(CLI::App& root);
void add_prune(CLI::App& root);
void add_inspect(CLI::App& root);
/// `bfa annotate`: box and phase files -> labels file (annotate_train.cpp).
void add_annotate(CLI::App& root);
/// `bfa train`: features + labels -> heads file (annotate_train.cpp).
void add_train(CLI::App& root);
/// `bfa viz heatmap|overlay|select|timeline`: PNG pictures (viz_cmd.cpp).
void add_viz(CLI::App& root);
void add_demo(CLI::App& root);
/// `bfa eval`: a selection or a strategy scored against a labels file (eval.cpp).
void add_eval(CLI::App& root);

}  // namespace bfa::cli
