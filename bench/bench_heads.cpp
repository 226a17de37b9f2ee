// The two importance heads at VLA shapes, and the floor every prune sits on: one bare
// GEMM of the intra head's first layer through the same backend (detail::LayerGemm).
#include "bench_common.hpp"

namespace bfa::bench {
namespace {

// Intra head on every token + sigmoid, per-view mean summaries, inter head + sigmoid:
// what Pruner::prune computes before SAW.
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

// The floor: y[N, hidden] = x[N, D] · W[hidden, D]ᵀ, nothing else: the product of the
// intra head's first layer computed from scratch, as the backend does it (`assign`: BLAS
// with beta = 0; Eigen zeroes y, its kernel only accumulates). A prune cannot go under it.
void floor_gemm(benchmark::State& state, const Shape& shape) {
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

const bool registered = [] {
  for (const Shape& s : vla_shapes()) {
    add("heads/" + s.name, [s](benchmark::State& st) { heads(st, s); });
    add("floor/" + s.name, [s](benchmark::State& st) { floor_gemm(st, s); });
  }
  return true;
}();

}  // namespace
}  // namespace bfa::bench
