#pragma once
/// @file options.hpp
/// policy_step's command line: the command, the policy and its directories, and what to
/// measure.

#include <string>
#include <vector>

#include "bfa/selection.hpp"

namespace policy_step {

/// How the step runs: `full` (no pruning, N tokens), `pruned` (bfa::Pruner runs the heads),
/// `scores` (the module's own heads run in TorchScript, only the scores go to
/// bfa::Selector, then the kept rows are gathered).
enum class Mode { full, pruned, scores };
const char* mode_name(Mode m);

struct Args {
  std::string cmd, policy = "pi0", dir, dir2, dump, out, png;
  std::string malloc = "keep";  ///< keep: freed memory stays in the heap (see main)
  bool bf16 = false;
  bool rdt_reference = true;  ///< RDT: also time the K/V-per-denoising-step backbone
  std::vector<int> threads{1};
  std::vector<double> betas{bfa::kDefaultBeta};
  std::vector<Mode> modes{Mode::full, Mode::pruned, Mode::scores};
  int reps = 3;
  int warmup = 1;
};

/// The options of `policy_step CMD [options]` (see policy_step.cpp).
/// @throws std::invalid_argument on an unknown option, a missing value, or a value out of
///         its set.
Args parse(int argc, char** argv);

}  // namespace policy_step
