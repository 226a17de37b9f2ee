#pragma once
// The benchmark bodies shared by the VLA shapes (bench_selection, bench_heads,
// bench_pruner) and the cost-growth sweep (bench_scaling): one definition each, so both
// tables time the same thing.
#include "bench_common.hpp"

namespace bfa::bench {

// scores -> kept: non-finite check, SAW (float pass, then double where the bound leaves a
// decision open), normalisation, local + global top-k.
inline void selection(benchmark::State& state, const Shape& shape) {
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
  state.counters["K"] = double(selector.output_size());
  state.counters["recomputed"] = double(selector.recomputed());  // summed in double
}

// SAW (Eq. 3) + minmax normalisation of every view, in double.
inline void saw(benchmark::State& state, const Shape& shape) {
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

// The local + global top-k alone, on refined scores.
inline void rank(benchmark::State& state, const Shape& shape) {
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

// Intra head on every token + sigmoid, per-view mean summaries, inter head + sigmoid
// (Heads::score): what Pruner::prune computes before SAW.
inline void heads(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  const Heads<float> h = shape.heads();
  const RowMatrixXf& x = cached_tokens(N, D);
  auto ws = h.make_workspace(layout);
  CallTimer(state).run([&] {
    h.score(layout, x.data(), D, static_cast<const float*>(nullptr), 0, ws);
    benchmark::DoNotOptimize(ws.intra().data());
    benchmark::DoNotOptimize(ws.inter().data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * N);
}

// The floor: y[N, hidden] = x[N, D] · W[hidden, D]ᵀ, nothing else: the product of the
// intra head's first layer computed from scratch, as the backend does it (`assign`: BLAS
// with beta = 0; Eigen zeroes y, its kernel only accumulates). A prune cannot go under it.
inline void floor_gemm(benchmark::State& state, const Shape& shape) {
  const Index N = shape.tokens(), D = shape.dim, H = shape.intra_hidden;
  const Heads<float> h = shape.heads();
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf y = RowMatrixXf::Zero(N, H);
  detail::LayerGemm<float> gemm;
  gemm.reserve(N, H, D);
  const float* w = h.intra.layer(0).weight.data();
  CallTimer(state).run([&] {
    gemm.assign(x.data(), D, N, w, y.data(), H);
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * N);
  state.counters["GFLOP/s"] = benchmark::Counter(
      double(state.iterations()) * 2.0 * double(N) * double(D) * double(H) * 1e-9,
      benchmark::Counter::kIsRate);
}

// heads + SAW + selection + gather of the kept token rows.
inline void prune(benchmark::State& state, const Shape& shape) {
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
  state.counters["K"] = double(pruner.output_size());
}

}  // namespace bfa::bench
