// libFuzzer harness for the safetensors reader (docs/file-formats.md): any bytes either give a
// bfa::FormatError or a file whose every tensor can be read in full, through every
// accessor, without leaving the buffer. Built with ASan + UBSan by scripts/fuzz.sh.
//
// Beyond "no crash", it checks the invariants the reader promises, so a file accepted
// by mistake is a finding too: offsets inside the data section, sizes matching shapes,
// tensors tiling the data in order, and a writer round trip that reproduces the table.

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "bfa/io/safetensors.hpp"

namespace {

#define FUZZ_REQUIRE(cond)                                                                         \
  do {                                                                                             \
    if (!(cond)) {                                                                                 \
      std::fprintf(stderr, "fuzz_safetensors: invariant failed: %s (line %d)\n", #cond, __LINE__); \
      std::abort();                                                                                \
    }                                                                                              \
  } while (0)

void check_file(const bfa::io::SafetensorsFile& f, std::size_t file_size) {
  std::size_t cursor = 0;
  for (const auto& t : f.tensors()) {
    FUZZ_REQUIRE(t.begin == cursor);
    FUZZ_REQUIRE(t.begin <= t.end && t.end <= file_size);
    FUZZ_REQUIRE(t.numel() >= 0);
    FUZZ_REQUIRE(t.end - t.begin ==
                 static_cast<std::size_t>(t.numel()) * bfa::io::dtype_size(t.dtype));
    FUZZ_REQUIRE(f.find(t.name) != nullptr);
    cursor = t.end;

    const auto v = f.view(t.name);
    FUZZ_REQUIRE(v.numel() == t.numel() && v.shape() == t.shape && v.dtype() == t.dtype);
    double sum = 0;
    for (std::int64_t i = 0; i < v.numel(); ++i) sum += v.at(i);
    std::vector<float> flat(static_cast<std::size_t>(v.numel()));
    v.copy_to(flat.data());
    const auto mf = f.matrix<float>(t.name);
    const auto md = f.matrix<double>(t.name);
    FUZZ_REQUIRE(mf.size() == v.numel() && md.size() == v.numel());
    for (std::int64_t i = 0; i < v.numel(); ++i) {
      // Same bits through every path (NaN compares unequal, so compare NaN-ness).
      const double a = v.at(i);
      const double b = md.data()[i];
      FUZZ_REQUIRE(a == b || (a != a && b != b));
    }
    (void)sum;
  }
}

/// Rewrites an accepted file with the writer and reads it back: the table must survive.
void check_round_trip(const bfa::io::SafetensorsFile& f) {
  bfa::io::SafetensorsWriter w;
  for (const auto& [k, v] : f.metadata()) w.set_metadata(k, v);
  for (const auto& t : f.tensors()) w.add(t.name, t.dtype, t.shape, f.view(t.name).data());
  const auto back = bfa::io::SafetensorsFile::from_memory(w.to_bytes(), "round-trip");
  FUZZ_REQUIRE(back.metadata() == f.metadata());
  FUZZ_REQUIRE(back.tensors().size() == f.tensors().size());
  for (std::size_t i = 0; i < f.tensors().size(); ++i) {
    const auto& a = f.tensors()[i];
    const auto& b = back.tensors()[i];
    FUZZ_REQUIRE(a.name == b.name && a.dtype == b.dtype && a.shape == b.shape);
    FUZZ_REQUIRE(a.begin == b.begin && a.end == b.end);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<std::uint8_t> bytes(data, data + size);
  try {
    const auto f = bfa::io::SafetensorsFile::from_memory(std::move(bytes), "fuzz");
    check_file(f, size);
    check_round_trip(f);
  } catch (const bfa::FormatError&) {
    // Refused: the expected outcome for almost every input. Any other exception escapes
    // and aborts, which libFuzzer reports as a finding.
  }
  return 0;
}
