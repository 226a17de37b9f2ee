// A driver that lets a libFuzzer harness run without libFuzzer (any compiler, e.g. the
// g++ builds of the dev and asan presets): it feeds every file of the given corpus
// directories to LLVMFuzzerTestOneInput, then a bounded number of deterministic random
// mutations of them (bit flips, byte overwrites with interesting values, insertions,
// deletions, splices of two inputs). A crash, sanitizer report or failed invariant fails
// the test; a clean run prints the counts.
//
//   fuzz_replay_X [--mutations N] [--seed S] DIR_OR_FILE...

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size);

namespace {

using Bytes = std::vector<std::uint8_t>;

Bytes read_all(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

void run_one(const Bytes& b) {
  // A copy of exactly b.size() bytes, so ASan sees reads past the end.
  auto* buf = static_cast<std::uint8_t*>(std::malloc(b.empty() ? 1 : b.size()));
  if (!b.empty()) std::memcpy(buf, b.data(), b.size());
  LLVMFuzzerTestOneInput(buf, b.size());
  std::free(buf);
}

Bytes mutate(const std::vector<Bytes>& corpus, std::mt19937_64& rng) {
  Bytes b = corpus[rng() % corpus.size()];
  static constexpr std::uint8_t kInteresting[] = {0,    1,   0x7f, 0x80, 0xff, '0',  '9', ' ',
                                                  '\n', '#', ',',  ':',  '"',  '{',  '}', '[',
                                                  ']',  '-', 'e',  '.',  'x',  0xc0, 0xed};
  const int steps = 1 + static_cast<int>(rng() % 4);
  for (int s = 0; s < steps; ++s) {
    const std::size_t at = b.empty() ? 0 : rng() % b.size();
    switch (rng() % 6) {
      case 0:
        if (!b.empty()) b[at] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
        break;
      case 1:
        if (!b.empty()) b[at] = kInteresting[rng() % sizeof(kInteresting)];
        break;
      case 2:
        b.insert(b.begin() + static_cast<std::ptrdiff_t>(at),
                 kInteresting[rng() % sizeof(kInteresting)]);
        break;
      case 3:
        if (!b.empty()) {
          const std::size_t n = std::min<std::size_t>(b.size() - at, 1 + rng() % 16);
          b.erase(b.begin() + static_cast<std::ptrdiff_t>(at),
                  b.begin() + static_cast<std::ptrdiff_t>(at + n));
        }
        break;
      case 4: {  // splice: a piece of another input
        const Bytes& o = corpus[rng() % corpus.size()];
        if (!o.empty()) {
          const std::size_t from = rng() % o.size();
          const std::size_t n = std::min<std::size_t>(o.size() - from, 1 + rng() % 64);
          b.insert(b.begin() + static_cast<std::ptrdiff_t>(at), o.begin() + from,
                   o.begin() + from + n);
        }
        break;
      }
      default:  // a digit run, to reach the integer and number paths
        if (!b.empty()) b[at] = static_cast<std::uint8_t>('0' + rng() % 10);
        break;
    }
  }
  if (b.size() > 65536) b.resize(65536);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  long mutations = 2000;
  std::uint64_t seed = 1;
  std::vector<Bytes> corpus;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--mutations" && i + 1 < argc) {
      mutations = std::strtol(argv[++i], nullptr, 10);
    } else if (arg == "--seed" && i + 1 < argc) {
      seed = std::strtoull(argv[++i], nullptr, 10);
    } else if (std::filesystem::is_directory(arg)) {
      std::vector<std::filesystem::path> files;
      for (const auto& e : std::filesystem::directory_iterator(arg))
        if (e.is_regular_file()) files.push_back(e.path());
      std::sort(files.begin(), files.end());  // same order, same mutations, every run
      for (const auto& p : files) corpus.push_back(read_all(p));
    } else {
      corpus.push_back(read_all(arg));
    }
  }
  if (corpus.empty()) {
    std::fprintf(stderr, "replay: no corpus input\n");
    return 2;
  }
  for (const Bytes& b : corpus) run_one(b);
  std::mt19937_64 rng(seed);
  for (long i = 0; i < mutations; ++i) run_one(mutate(corpus, rng));
  std::printf("replay: %zu corpus inputs and %ld mutations, no finding\n", corpus.size(),
              mutations);
  return 0;
}
