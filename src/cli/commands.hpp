#pragma once
// The subcommands of `bfa`. Each `add_*` registers one on the root app; its callback runs
// the command and writes its result to stdout. Errors are thrown and turned into one
// line on stderr by main (exit 2 for usage, 1 otherwise).

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bfa/selection.hpp"

namespace bfa::cli {

/// A command-line usage error (bad option value): exit status 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The options `select` and `prune` share (SPEC §10).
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

/// Prints `j` as one JSON document on stdout.
void print_json(const nlohmann::json& j);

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

}  // namespace bfa::cli
