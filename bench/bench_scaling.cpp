// Cost growth: every part of a prune over grid side 8..64 (3 views) and D 512..2048, so
// that the share of each part can be read off at every size. SAW, the top-k and the whole
// selection depend on the grid only; the heads, the gather and the full prune on both.
#include "bench_parts.hpp"

namespace bfa::bench {
namespace {

Shape sweep_shape(Index side, Index dim) {
  Shape s;
  s.name = "g" + std::to_string(side) + "/d" + std::to_string(dim);
  s.views = 3;
  s.rows = s.cols = side;
  s.dim = dim;
  s.alpha = {0.3, 0.2, 0.2};
  return s;
}

void gather_kept(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  HierarchicalSelector h(layout, shape.alpha, shape.beta);
  const auto refined = random_scores<double>(N, 4);
  const auto inter = random_scores<double>(layout.num_views(), 5);
  std::vector<Index> kept(std::size_t(h.output_size())), per_view(std::size_t(layout.num_views()));
  h.select(refined.data(), inter.data(), kept.data(), per_view.data());
  const Index K = h.output_size();
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf out(K, D);
  CallTimer(state).run([&] {
    gather_rows(token_map(x), kept.data(), K, mutable_token_map(out));
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * K);
}

const bool registered = [] {
  const Index sides[] = {8, 16, 32, 64};
  const Index dims[] = {512, 1152, 2048};
  for (Index g : sides) {
    const Shape s = sweep_shape(g, 0);
    const std::string grid = "g" + std::to_string(g);
    add("scale/saw/" + grid, [s](benchmark::State& st) { saw(st, s); });
    add("scale/rank/" + grid, [s](benchmark::State& st) { rank(st, s); });
    add("scale/selection/" + grid, [s](benchmark::State& st) { selection(st, s); });
  }
  for (Index g : sides)
    for (Index d : dims) {
      const Shape s = sweep_shape(g, d);
      add("scale/floor/" + s.name, [s](benchmark::State& st) { floor_gemm(st, s); });
      add("scale/heads/" + s.name, [s](benchmark::State& st) { heads(st, s); });
      add("scale/gather/" + s.name, [s](benchmark::State& st) { gather_kept(st, s); });
      add("scale/prune/" + s.name, [s](benchmark::State& st) { prune(st, s); });
    }
  return true;
}();

}  // namespace
}  // namespace bfa::bench
