// libFuzzer harness for the text parsers of `bfa annotate` (docs/annotation.md): box
// files (parse_boxes) and phase files (parse_phase_intervals). Any text gives a
// bfa::FormatError or a table that keeps the parser's promises: boxes with finite,
// ordered coordinates and frames within kMaxFrame; phase intervals that do not overlap
// and that survive format -> parse unchanged.
//
// Built with libFuzzer + ASan + UBSan by scripts/fuzz.sh, and replayed by the ctest
// fuzz.replay.text through replay_main.cpp.

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "bfa/annotate.hpp"

namespace {

#define FUZZ_REQUIRE(cond)                                                                  \
  do {                                                                                      \
    if (!(cond)) {                                                                          \
      std::fprintf(stderr, "fuzz_text: invariant failed: %s (line %d)\n", #cond, __LINE__); \
      std::abort();                                                                         \
    }                                                                                       \
  } while (0)

void check_boxes(const std::string& text) {
  bfa::BoxTable t;
  try {
    t = bfa::parse_boxes(text, "fuzz");
  } catch (const bfa::FormatError&) {
    return;
  }
  for (const auto& b : t.boxes) {
    FUZZ_REQUIRE(b.episode >= 0 && b.view >= 0);
    FUZZ_REQUIRE(b.frame >= 0 && b.frame <= bfa::kMaxFrame);
    FUZZ_REQUIRE(std::isfinite(b.box.x0) && std::isfinite(b.box.y0));
    FUZZ_REQUIRE(std::isfinite(b.box.x1) && std::isfinite(b.box.y1));
    FUZZ_REQUIRE(b.box.x0 <= b.box.x1 && b.box.y0 <= b.box.y1);
    FUZZ_REQUIRE(b.kind != bfa::BoxKind::gripper || b.arm >= 0);
    FUZZ_REQUIRE(b.line >= 1);
  }
}

void check_phases(const std::string& text) {
  bfa::PhaseTable t;
  try {
    t = bfa::parse_phase_intervals(text, "fuzz");
  } catch (const bfa::FormatError&) {
    return;
  }
  const auto ivs = t.intervals();
  for (const auto& iv : ivs) {
    FUZZ_REQUIRE(iv.first <= iv.last && iv.last <= bfa::kMaxFrame);
    FUZZ_REQUIRE(t.phase(iv.episode, iv.arm, iv.first) == iv.phase);
    FUZZ_REQUIRE(t.phase(iv.episode, iv.arm, iv.last) == iv.phase);
  }
  const bfa::PhaseTable back = bfa::parse_phase_intervals(bfa::format_phase_intervals(t), "back");
  FUZZ_REQUIRE(back == t);
  FUZZ_REQUIRE(back.intervals() == ivs);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  // Any exception other than FormatError escapes and aborts: a finding.
  check_boxes(text);
  check_phases(text);
  return 0;
}
