/// @file options.cpp
/// policy_step's command line (options.hpp).

#include "options.hpp"

#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace policy_step {
namespace {

std::vector<double> parse_list(const std::string& s) {
  std::vector<double> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(std::stod(item));
  return v;
}

}  // namespace

const char* mode_name(Mode m) {
  return m == Mode::full ? "full" : m == Mode::pruned ? "pruned" : "scores";
}

Args parse(int argc, char** argv) {
  Args a;
  if (argc < 2) throw std::invalid_argument("usage: policy_step check|bench|sweep [options]");
  a.cmd = argv[1];
  for (int i = 2; i < argc; ++i) {
    const std::string k = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(k + " needs a value");
      return argv[++i];
    };
    if (k == "--policy")
      a.policy = value();
    else if (k == "--dir")
      a.dir = value();
    else if (k == "--dir2")
      a.dir2 = value();
    else if (k == "--dump")
      a.dump = value();
    else if (k == "--out")
      a.out = value();
    else if (k == "--png")
      a.png = value();
    else if (k == "--bf16")
      a.bf16 = true;
    else if (k == "--reps")
      a.reps = std::stoi(value());
    else if (k == "--warmup")
      a.warmup = std::stoi(value());
    else if (k == "--malloc") {
      a.malloc = value();
      if (a.malloc != "keep" && a.malloc != "default")
        throw std::invalid_argument("--malloc is '" + a.malloc + "' but must be keep or default");
    } else if (k == "--rdt-reference")
      a.rdt_reference = value() != "0";
    else if (k == "--modes") {
      a.modes.clear();
      std::stringstream ss(value());
      std::string m;
      while (std::getline(ss, m, ',')) {
        if (m == "full")
          a.modes.push_back(Mode::full);
        else if (m == "pruned")
          a.modes.push_back(Mode::pruned);
        else if (m == "scores")
          a.modes.push_back(Mode::scores);
        else
          throw std::invalid_argument("--modes has '" + m + "' but takes full, pruned, scores");
      }
      if (a.modes.empty() || a.modes.front() != Mode::full)
        throw std::invalid_argument("--modes must start with full (the ratios' reference)");
    } else if (k == "--betas")
      a.betas = parse_list(value());
    else if (k == "--threads") {
      a.threads.clear();
      for (double t : parse_list(value())) a.threads.push_back(int(t));
    } else {
      throw std::invalid_argument("unknown option " + k);
    }
  }
  if (a.dir.empty()) throw std::invalid_argument("--dir is required");
  return a;
}

}  // namespace policy_step
