// bfa select / bfa prune / bfa inspect.
#include <cstdio>
#include <iostream>
#include <memory>

#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "commands.hpp"

namespace bfa::cli {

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
    if (item.empty() || used != item.size())
      throw UsageError(std::string(option) + " '" + text + "': '" + item + "' is not a number");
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
  cmd.add_option("--strategy", a.strategy, "selection strategy")
      ->check(CLI::IsMember({"bfapp"}))
      ->capture_default_str();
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
  }
  o.beta = a.beta;
  o.saw.enabled = !a.no_saw;
  o.saw.eps = a.eps;
  o.saw.normalization = parse_normalization(a.norm);
  o.strict = a.strict;
  return o;
}

void print_json(const nlohmann::json& j) {
  std::cout << j.dump() << "\n";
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

}  // namespace

void add_select(CLI::App& root) {
  auto args = std::make_shared<SelectionArgs>();
  auto scores = std::make_shared<std::string>();
  CLI::App* cmd = root.add_subcommand(
      "select",
      "Select tokens from precomputed scores (intra.{v} [H_v, W_v] sigmoid scores and inter [V] "
      "in a safetensors file) and print the selection as JSON.");
  cmd->add_option("--scores", *scores, "scores file (safetensors)")->required();
  add_selection_options(*cmd, *args);
  cmd->callback([args, scores] {
    const io::ScoreFile<double> f = io::load_scores<double>(*scores);
    Selector<double> selector(f.layout, to_options(*args, f.layout.num_views()));
    const BasicSelection<double> s = selector.select(f.intra.data(), f.inter.data());
    print_json(selection_json(f.layout, s));
  });
}

void add_prune(CLI::App& root) {
  auto args = std::make_shared<SelectionArgs>();
  auto weights = std::make_shared<std::string>();
  auto tokens = std::make_shared<std::string>();
  auto output = std::make_shared<std::string>();
  CLI::App* cmd = root.add_subcommand(
      "prune",
      "Score one observation's tokens (tokens.{v} [H_v, W_v, D], optional cls [V, D_c]) with "
      "trained heads (intra.{k}.weight/bias, inter.{k}.weight/bias) and print what is kept as "
      "JSON.");
  cmd->add_option("--weights", *weights, "heads file (safetensors, PyTorch state_dict names)")
      ->required();
  cmd->add_option("--tokens", *tokens, "tokens file (safetensors)")->required();
  cmd->add_option("--output", *output,
                  "also write the pruned tokens (pruned [K, D]) and kept indices to this "
                  "safetensors file");
  add_selection_options(*cmd, *args);
  cmd->callback([args, weights, tokens, output] {
    const io::TokenFile<double> t = io::load_tokens<double>(*tokens);
    io::HeadsExpectation expect;
    expect.token_dim = t.tokens.cols();
    expect.num_views = t.layout.num_views();
    if (t.cls.size() > 0) expect.summary_dim = t.cls.cols();
    Heads<double> heads = io::load_heads<double>(*weights, expect);
    PrunerOptions o;
    o.selection = to_options(*args, t.layout.num_views());
    Pruner<double> pruner(std::move(heads), t.layout, o);
    RowMatrixXd pruned(pruner.output_size(), t.tokens.cols());
    const BasicSelection<double>& s =
        t.cls.size() > 0
            ? pruner.prune(token_map(t.tokens), mutable_token_map(pruned), {}, token_map(t.cls))
            : pruner.prune(token_map(t.tokens), mutable_token_map(pruned));
    nlohmann::json j = selection_json(t.layout, s);
    j["intra"] = per_view(t.layout, s.intra);
    if (!output->empty()) {
      io::SafetensorsWriter w;
      w.add_matrix("pruned", pruned.data(), {pruned.rows(), pruned.cols()});
      std::vector<double> kept(s.kept.begin(), s.kept.end());
      w.add_matrix("kept", kept.data(), {Index(kept.size())}, io::Dtype::F64);
      w.write(*output);
    }
    print_json(j);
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
    std::size_t width = 4;
    for (const io::TensorInfo& t : f.tensors()) width = std::max(width, t.name.size());
    std::cout << f.name() << ": " << f.tensors().size() << " tensors\n";
    for (const auto& [k, v] : f.metadata()) std::cout << "  metadata " << k << " = " << v << "\n";
    for (const io::TensorInfo& t : f.tensors()) {
      std::string shape = "[";
      for (std::size_t i = 0; i < t.shape.size(); ++i)
        shape += (i ? ", " : "") + std::to_string(t.shape[i]);
      shape += "]";
      std::printf("  %-*s  %-4s  %s\n", int(width), t.name.c_str(), io::dtype_name(t.dtype),
                  shape.c_str());
    }
  });
}

}  // namespace bfa::cli
