// Integration in a few dozen lines: a runtime's encoder output (3 cameras x 16x16 SigLIP
// patches, D = 1152, as pi0 sees them) goes in, a fixed-size pruned buffer comes out.
//
//   bfa_example_prune_pi0 [calls]
//
// The heads here are seeded random ones (load trained ones with bfa/io/weights.hpp); the
// point is the shape of the integration and the time per call.
#include <bfa/bfa.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

int main(int argc, char** argv) {
  const int calls = argc > 1 ? std::max(1, std::atoi(argv[1])) : 50;
  const bfa::Index D = 1152;
  const bfa::ViewLayout layout = bfa::ViewLayout::uniform(3, 16, 16);  // head, left, right

  // Configure once: validates the heads against the layout, allocates all scratch.
  bfa::PrunerOptions options;  // paper defaults: alpha (0.3, 0.2, 0.2), beta 0.5, SAW on
  bfa::Pruner<float> pruner(
      bfa::Heads<float>::random(D, 3, D, {256}, {64}, bfa::Activation::gelu, 2026), layout,
      options);

  // The runtime owns both buffers; bfa reads and writes them in place.
  std::vector<float> encoder_out(std::size_t(layout.num_tokens() * D));
  for (std::size_t i = 0; i < encoder_out.size(); ++i)
    encoder_out[i] = float((i * 2654435761u) % 1000) / 500.0f - 1.0f;
  std::vector<float> llm_in(std::size_t(pruner.output_size() * D));

  const bfa::TokenMap<float> tokens(encoder_out.data(), layout.num_tokens(), D);
  const bfa::MutableTokenMap<float> pruned(llm_in.data(), pruner.output_size(), D);

  std::vector<double> ms;
  const bfa::Selection* s = nullptr;
  for (int i = 0; i < calls; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    s = &pruner.prune(tokens, pruned);  // per control step: no allocation
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  std::printf("N=%ld tokens -> K=%ld kept, kept_per_view = [%ld, %ld, %ld]\n",
              long(layout.num_tokens()), long(s->size()), long(s->kept_per_view[0]),
              long(s->kept_per_view[1]), long(s->kept_per_view[2]));
  std::printf("time per call: p50 %.3f ms, p99 %.3f ms over %d calls (1 thread)\n",
              ms[ms.size() / 2], ms[std::min(ms.size() - 1, ms.size() * 99 / 100)], calls);
  return 0;
}
