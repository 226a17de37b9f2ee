#pragma once
// Runs the `bfa` executable (BFA_CLI_PATH) as a user would, for the command-line tests:
// stdout and stderr captured apart, and the exit status.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

namespace bfa {

struct CliRun {
  int status = -1;
  std::string out, err;
};

/// A path in the test's scratch directory (BFA_TEST_TMP when set).
inline std::string tmp(const std::string& name) {
  const char* dir = std::getenv("BFA_TEST_TMP");
  std::filesystem::path p = dir ? dir : ::testing::TempDir();
  std::filesystem::create_directories(p);
  return (p / name).string();
}

/// Runs `bfa ARGS` through the shell and waits for it.
inline CliRun bfa_cli(const std::string& args) {
  // One stderr file per process: ctest runs the test executables side by side.
  const std::string err_path = tmp("cli_stderr_" + std::to_string(::getpid()) + ".txt");
  const std::string cmd = std::string(BFA_CLI_PATH) + " " + args + " 2>" + err_path;
  CliRun r;
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  std::size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  std::ifstream e(err_path);
  std::stringstream ss;
  ss << e.rdbuf();
  r.err = ss.str();
  return r;
}

}  // namespace bfa
