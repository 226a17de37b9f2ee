// bfa: the command-line face of the library (docs/cli.md).
#include <csignal>
#include <iostream>
#include <string>
#include <vector>

#include "../io/messages.hpp"
#include "bfa/error.hpp"
#include "bfa/version.hpp"
#include "commands.hpp"

namespace {

// Errors are one bounded line: control characters (from file names, option values or
// file contents) escaped as \xNN, and a message longer than this cut with its length.
constexpr std::size_t kMaxErrorBytes = 2000;

std::string one_line(const std::string& s) {
  return bfa::io::messages::shown(s, kMaxErrorBytes);
}

// Where a usage error is explained: the help of the command given (`bfa select --help`,
// `bfa viz overlay --help`), which lists its options; `bfa --help` before any command.
std::string help_hint(const CLI::App& app) {
  std::string name = "bfa";
  const CLI::App* a = &app;
  for (std::vector<CLI::App*> subs = a->get_subcommands(); !subs.empty();
       subs = a->get_subcommands()) {
    a = subs.front();
    name += " " + a->get_name();
  }
  return " (see " + name + " --help)";
}

// `bfa nope`, `bfa --nope`, `bfa viz nope`, `bfa select --nope`: CLI11 checks that a
// command and the required options were given before it reports the word it did not
// know, so its "A subcommand is required" or "--scores is required" is replaced by the
// unknown word (and, where a command belongs, the commands at that level).
std::string parse_message(const CLI::App& app, const CLI::ParseError& e) {
  const CLI::App* a = &app;
  for (std::vector<CLI::App*> subs = a->get_subcommands(); !subs.empty();
       subs = a->get_subcommands())
    a = subs.front();
  const std::vector<std::string> extra = a->remaining();
  if (extra.empty() || extra.front().empty() ||
      dynamic_cast<const CLI::RequiredError*>(&e) == nullptr)
    return e.what();
  if (extra.front()[0] == '-') return "unknown option '" + extra.front() + "'";
  if (a->get_require_subcommand_min() == 0) return "unexpected argument '" + extra.front() + "'";
  std::string names;
  for (const CLI::App* sub : a->get_subcommands({}))
    names += (names.empty() ? "" : ", ") + sub->get_name();
  return "unknown command '" + extra.front() + "' (the commands: " + names + ")";
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "bfa " BFA_VERSION_STRING
      " - BFA++ hierarchical visual token pruning for multi-view robot policies.\n"
      "Scores tokens with the trained Intra-IP/Inter-IP heads, smooths them spatially and keeps "
      "a fixed number K per observation. Every command prints JSON (or a table, or with "
      "--format text a summary) on stdout; "
      "errors are one line on stderr (exit 2 for usage, 1 otherwise).",
      "bfa"};
  app.require_subcommand(1);
  app.set_version_flag("--version", BFA_VERSION_STRING);
  bfa::cli::add_select(app);
  bfa::cli::add_prune(app);
  bfa::cli::add_inspect(app);
  bfa::cli::add_annotate(app);
  bfa::cli::add_train(app);
  bfa::cli::add_viz(app);
  bfa::cli::add_demo(app);
  bfa::cli::add_eval(app);
  // Every numeric option of every command: an empty, non-numeric, non-finite or
  // out-of-range value is a usage error (exit 2), never a silent 0 or a clamp.
  bfa::cli::check_numeric_options(app);
  // A write beyond RLIMIT_FSIZE then fails with EFBIG (reported, the previous file kept)
  // instead of killing the process half-way.
  std::signal(SIGXFSZ, SIG_IGN);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help, --version
    std::cerr << "bfa: " << one_line(parse_message(app, e)) << help_hint(app) << "\n";
    return 2;
  } catch (const bfa::cli::UsageError& e) {
    std::cerr << "bfa: " << one_line(e.what()) << help_hint(app) << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "bfa: " << one_line(e.what()) << "\n";
    return 1;
  }
  return 0;
}
