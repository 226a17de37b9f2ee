// libFuzzer harness for the loaders on top of the safetensors reader (docs/file-formats.md):
// token dumps (load_tokens), score files (load_scores) and heads (load_heads). Any bytes give
// a bfa::FormatError or a value that keeps the loader's promises: the layout matches the
// tensors, the matrices have the sizes the layout implies, float and double loads agree,
// and heads written back by the writer load again with the same shapes.
//
// Built with libFuzzer + ASan + UBSan by scripts/fuzz.sh, and replayed (corpus plus a
// bounded number of mutations) by the ctest fuzz.replay.loaders through replay_main.cpp.

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <vector>

#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"

#ifdef BFA_FUZZ_OWN_INSTANTIATIONS
// The libFuzzer build compiles the readers' sources itself (for coverage) instead of
// linking the library, so it instantiates what they use (src/instantiations.cpp in the
// library). The replay build links the library and leaves this out.
template class bfa::Mlp<float>;
template class bfa::Mlp<double>;
template struct bfa::Heads<float>;
template struct bfa::Heads<double>;
#endif

namespace {

#define FUZZ_REQUIRE(cond)                                                                     \
  do {                                                                                         \
    if (!(cond)) {                                                                             \
      std::fprintf(stderr, "fuzz_loaders: invariant failed: %s (line %d)\n", #cond, __LINE__); \
      std::abort();                                                                            \
    }                                                                                          \
  } while (0)

bool same(double a, double b) {
  return a == b || (a != a && b != b);
}

void check_tokens(const bfa::io::SafetensorsFile& f) {
  std::optional<bfa::io::TokenFile<float>> tf;
  try {
    tf.emplace(bfa::io::load_tokens<float>(f));
  } catch (const bfa::FormatError&) {
    // Refused: then the double load must refuse too.
    bool refused = false;
    try {
      (void)bfa::io::load_tokens<double>(f);
    } catch (const bfa::FormatError&) {
      refused = true;
    }
    FUZZ_REQUIRE(refused);
    return;
  }
  const auto td = bfa::io::load_tokens<double>(f);
  FUZZ_REQUIRE(tf->layout == td.layout);
  FUZZ_REQUIRE(tf->tokens.rows() == tf->layout.num_tokens());
  FUZZ_REQUIRE(tf->tokens.rows() == td.tokens.rows() && tf->tokens.cols() == td.tokens.cols());
  for (bfa::Index v = 0; v < tf->layout.num_views(); ++v) {
    const auto& info = f.at("tokens." + std::to_string(v));
    FUZZ_REQUIRE(info.shape[0] == tf->layout.grid(v).rows);
    FUZZ_REQUIRE(info.shape[1] == tf->layout.grid(v).cols);
    FUZZ_REQUIRE(info.shape[2] == tf->tokens.cols());
  }
  for (bfa::Index i = 0; i < tf->tokens.size(); ++i)
    FUZZ_REQUIRE(same(tf->tokens.data()[i], static_cast<float>(td.tokens.data()[i])));
  FUZZ_REQUIRE(tf->cls.rows() == td.cls.rows() && tf->cls.cols() == td.cls.cols());
  if (tf->cls.size() > 0) FUZZ_REQUIRE(tf->cls.rows() == tf->layout.num_views());
}

void check_scores(const bfa::io::SafetensorsFile& f) {
  std::optional<bfa::io::ScoreFile<float>> sf;
  try {
    sf.emplace(bfa::io::load_scores<float>(f));
  } catch (const bfa::FormatError&) {
    return;
  }
  const auto sd = bfa::io::load_scores<double>(f);
  FUZZ_REQUIRE(sf->layout == sd.layout);
  FUZZ_REQUIRE(static_cast<bfa::Index>(sf->intra.size()) == sf->layout.num_tokens());
  FUZZ_REQUIRE(static_cast<bfa::Index>(sf->inter.size()) == sf->layout.num_views());
  FUZZ_REQUIRE(sd.intra.size() == sf->intra.size() && sd.inter.size() == sf->inter.size());
  for (std::size_t i = 0; i < sf->intra.size(); ++i)
    FUZZ_REQUIRE(same(sf->intra[i], static_cast<float>(sd.intra[i])));
}

template <class Scalar>
void check_heads_shapes(const bfa::Heads<Scalar>& h) {
  h.validate();
  FUZZ_REQUIRE(h.intra.out_features() == 1);
  FUZZ_REQUIRE(h.num_views() >= 1);
  FUZZ_REQUIRE(h.inter.in_features() % h.num_views() == 0);
  FUZZ_REQUIRE(h.all_finite());
}

void check_heads(const bfa::io::SafetensorsFile& f) {
  std::optional<bfa::Heads<double>> hd;
  try {
    hd.emplace(bfa::io::load_heads<double>(f));
  } catch (const bfa::FormatError&) {
    return;
  }
  check_heads_shapes(*hd);
  // The float load may refuse what the double load took (a value finite in double that
  // overflows float is refused as non-finite); what it takes has the same layers.
  try {
    const auto hf = bfa::io::load_heads<float>(f);
    check_heads_shapes(hf);
    FUZZ_REQUIRE(hf.intra.depth() == hd->intra.depth() && hf.inter.depth() == hd->inter.depth());
  } catch (const bfa::FormatError&) {
  }
  // Written back (F64 keeps every value) and read again: the same network.
  bfa::io::SafetensorsWriter w;
  bfa::io::add_heads(w, *hd, bfa::io::Dtype::F64);
  const auto back = bfa::io::SafetensorsFile::from_memory(w.to_bytes(), "round-trip");
  const auto again = bfa::io::load_heads<double>(back);
  FUZZ_REQUIRE(again.intra.depth() == hd->intra.depth());
  FUZZ_REQUIRE(again.inter.depth() == hd->inter.depth());
  FUZZ_REQUIRE(again.intra.activation() == hd->intra.activation());
  for (bfa::Index k = 0; k < hd->intra.depth(); ++k)
    FUZZ_REQUIRE(again.intra.layer(k).weight == hd->intra.layer(k).weight);
  for (bfa::Index k = 0; k < hd->inter.depth(); ++k)
    FUZZ_REQUIRE(again.inter.layer(k).bias == hd->inter.layer(k).bias);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::optional<bfa::io::SafetensorsFile> f;
  try {
    f.emplace(bfa::io::SafetensorsFile::from_memory(std::vector<std::uint8_t>(data, data + size),
                                                    "fuzz"));
  } catch (const bfa::FormatError&) {
    return 0;
  }
  // Any exception other than FormatError escapes and aborts: a finding.
  check_tokens(*f);
  check_scores(*f);
  check_heads(*f);
  return 0;
}
