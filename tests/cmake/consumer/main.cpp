// Prunes one small observation through the installed (or added) library and checks the
// output size: proves headers, the compiled part and the dependencies all resolve.
#include <bfa/bfa.hpp>
#include <cstdio>

int main() {
  const bfa::ViewLayout layout = bfa::ViewLayout::uniform(3, 4, 4);
  bfa::Pruner<float> pruner(bfa::Heads<float>::random(8, 3, 8, {16}, {8}, bfa::Activation::gelu, 1),
                            layout);
  const bfa::RowMatrixXf tokens = bfa::RowMatrixXf::Random(48, 8);
  bfa::RowMatrixXf out(pruner.output_size(), 8);
  const auto& s = pruner.prune(bfa::token_map(tokens), bfa::mutable_token_map(out));
  std::printf("bfa %s: K=%ld\n", bfa::version(), static_cast<long>(s.size()));
  return s.size() == 19 ? 0 : 1;  // (12 + 13 + 13) survivors, half of them kept
}
