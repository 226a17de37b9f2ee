// Prunes one small observation through the installed (or added) library and checks the
// output size: proves headers, the compiled part and the dependencies all resolve. The
// consumer tests also build it with other instruction-set flags than the library's
// (tests/CMakeLists.txt), so it reads Eigen objects the library allocated with its own
// vector code: the sums below load the library's vectors with this program's alignment.
#include <bfa/bfa.hpp>
#include <cstdio>

int main() {
  const bfa::ViewLayout layout = bfa::ViewLayout::uniform(3, 4, 4);
  const auto heads = bfa::Heads<float>::random(8, 3, 8, {16}, {8}, bfa::Activation::gelu, 1);
  bfa::Pruner<float> pruner(heads, layout);
  const bfa::RowMatrixXf tokens = bfa::RowMatrixXf::Random(48, 8);
  bfa::RowMatrixXf out(pruner.output_size(), 8);
  const auto& s = pruner.prune(bfa::token_map(tokens), bfa::mutable_token_map(out));
  // Vectors allocated inside the library, summed by this program's own vector code.
  auto ws = heads.make_workspace(layout);
  heads.score(layout, tokens.data(), tokens.cols(), static_cast<const float*>(nullptr), 0, ws);
  const float intra = ws.intra().sum(), inter = ws.inter().sum();
  std::printf("bfa %s (kernels: %s): K=%ld, sum S_intra %.4f, sum S_inter %.4f\n", bfa::version(),
              bfa::to_string(bfa::active_isa()), static_cast<long>(s.size()), intra, inter);
  const bool scores_ok = intra > 0.0f && intra < 48.0f && inter > 0.0f && inter < 3.0f;
  return s.size() == 19 && scores_ok ? 0 : 1;  // (12 + 13 + 13) survivors, half of them kept
}
