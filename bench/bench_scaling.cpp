// Cost growth: every part of a prune over grid side 8..64 (3 views) and D 512..2048, so
// that the share of each part can be read off at every size. SAW, the top-k and the whole
// selection depend on the grid only; the heads, the gather and the full prune on both.
#include "bench_common.hpp"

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

void saw(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const SpatialWeighting op(layout, SawOptions{});
  const auto s = random_scores<double>(layout.num_tokens(), 3);
  std::vector<double> refined(s.size());
  CallTimer(state).run([&] {
    op.apply(s.data(), refined.data());
    benchmark::DoNotOptimize(refined.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * layout.num_tokens());
}

void rank(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  HierarchicalSelector h(layout, shape.alpha, shape.beta);
  const auto refined = random_scores<double>(layout.num_tokens(), 4);
  const auto inter = random_scores<double>(layout.num_views(), 5);
  std::vector<Index> kept(std::size_t(h.output_size())), per_view(std::size_t(layout.num_views()));
  CallTimer(state).run([&] {
    h.select(refined.data(), inter.data(), kept.data(), per_view.data());
    benchmark::DoNotOptimize(kept.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * layout.num_tokens());
}

void selection(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  Selector<float> selector(layout, shape.selection());
  const auto intra = random_scores<float>(layout.num_tokens(), 1);
  const auto inter = random_scores<float>(layout.num_views(), 2);
  Selection result = selector.make_result();
  CallTimer(state).run([&] {
    selector.select(intra.data(), inter.data(), result);
    benchmark::DoNotOptimize(result.kept.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * layout.num_tokens());
}

void heads(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), V = layout.num_views(), D = shape.dim;
  const Heads<float> h = shape.heads();
  const RowMatrixXf& x = cached_tokens(N, D);
  auto intra_ws = h.intra.make_workspace(N);
  auto inter_ws = h.inter.make_workspace(1);
  VectorX<float> logits(N), intra(N), inter(V);
  RowMatrixXf summary(V, D);
  CallTimer(state).run([&] {
    h.intra.forward(x.data(), D, N, logits.data(), 1, intra_ws);
    intra = logits.array().logistic();
    mean_summaries(layout, x.data(), D, D, summary.data());
    h.inter.forward(summary.data(), V * D, 1, inter.data(), V, inter_ws);
    inter = inter.array().logistic();
    benchmark::DoNotOptimize(intra.data());
    benchmark::DoNotOptimize(inter.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * N);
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

void prune(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  Pruner<float> pruner(shape.heads(), layout, {shape.selection(), 1, 1});
  const RowMatrixXf& x = cached_tokens(layout.num_tokens(), shape.dim);
  RowMatrixXf out(pruner.output_size(), shape.dim);
  CallTimer(state).run([&] {
    const Selection& s = pruner.prune(token_map(x), mutable_token_map(out));
    benchmark::DoNotOptimize(&s);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * layout.num_tokens());
}

void floor_gemm(benchmark::State& state, const Shape& shape) {
  const Index N = shape.tokens(), D = shape.dim, H = shape.intra_hidden;
  const Heads<float> h = shape.heads();
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf y = RowMatrixXf::Zero(N, H);
  detail::LayerGemm<float> gemm;
  gemm.reserve(N, H, D);
  CallTimer(state).run([&] {
    gemm.assign(x.data(), D, N, h.intra.layer(0).weight.data(), y.data(), H);
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * N);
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
