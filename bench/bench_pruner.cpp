// Pruner end to end at VLA shapes: one observation per call (the control loop), the
// gather of the kept rows and of a side array, and batch 32 (offline evaluation) on one
// and two threads.
#include "bench_parts.hpp"

namespace bfa::bench {
namespace {

// The kept rows of the tokens (K x D) and of one aligned side array of the same width
// (RDT's position embeddings), from a real selection.
void gather_kept(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  Pruner<float> pruner(shape.heads(), layout, {shape.selection(), 1, 1});
  const RowMatrixXf& x = cached_tokens(N, D);
  const RowMatrixXf pos = random_tokens(N, D, 9);
  RowMatrixXf out(pruner.output_size(), D), pos_out(pruner.output_size(), D);
  const std::vector<Index> kept = pruner.select(token_map(x)).kept;
  const Index K = Index(kept.size());
  const SideArray side(token_map(pos), mutable_token_map(pos_out));
  CallTimer(state).run([&] {
    gather_rows(token_map(x), kept.data(), K, mutable_token_map(out));
    gather(side, kept.data(), K, 0, 0);
    benchmark::DoNotOptimize(out.data());
    benchmark::DoNotOptimize(pos_out.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * K);
  state.SetBytesProcessed(state.iterations() * 2 * K * D * Index(sizeof(float)));
}

// prune_batch over 32 stacked observations on `threads` threads.
void batch(benchmark::State& state, const Shape& shape, Index batch_size, Index threads) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  Pruner<float> pruner(shape.heads(), layout, {shape.selection(), batch_size, threads});
  const RowMatrixXf& x = cached_tokens(batch_size * N, D);
  RowMatrixXf out(batch_size * pruner.output_size(), D);
  pruner.prune_batch(batch_size, token_map(x), mutable_token_map(out));  // workers are up
  CallTimer(state).run([&] {
    pruner.prune_batch(batch_size, token_map(x), mutable_token_map(out));
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  });
  state.SetItemsProcessed(state.iterations() * batch_size * N);
  state.counters["obs/s"] =
      benchmark::Counter(double(state.iterations() * batch_size), benchmark::Counter::kIsRate);
}

// Full prune against its floor, measured in pairs: each iteration times one bare GEMM of
// the intra head's first layer and then one full prune, so that both see the same machine
// state. Reports the p50 of each and `prune/floor`, the median of the per-pair ratios:
// what the rest of the pipeline costs on top of the GEMM nobody can skip.
void prune_over_floor(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim, H = shape.intra_hidden;
  Pruner<float> pruner(shape.heads(), layout, {shape.selection(), 1, 1});
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf out(pruner.output_size(), D), y = RowMatrixXf::Zero(N, H);
  detail::LayerGemm<float> gemm;
  gemm.reserve(N, H, D);
  const float* w = pruner.heads().intra.layer(0).weight.data();
  std::vector<double> floor_s, prune_s, ratio;
  const auto n = std::size_t(std::min<benchmark::IterationCount>(state.max_iterations, 1 << 20));
  floor_s.reserve(n);
  prune_s.reserve(n);
  ratio.reserve(n);
  pruner.prune(token_map(x), mutable_token_map(out));  // warm, untimed
  for (auto _ : state) {
    const double t0 = thread_seconds();
    gemm.assign(x.data(), D, N, w, y.data(), H);
    benchmark::DoNotOptimize(y.data());
    benchmark::ClobberMemory();
    const double t1 = thread_seconds();
    const Selection& s = pruner.prune(token_map(x), mutable_token_map(out));
    benchmark::DoNotOptimize(&s);
    benchmark::ClobberMemory();
    const double t2 = thread_seconds();
    state.SetIterationTime(t2 - t0);
    if (floor_s.size() < floor_s.capacity()) {
      floor_s.push_back(t1 - t0);
      prune_s.push_back(t2 - t1);
      ratio.push_back((t2 - t1) / (t1 - t0));
    }
  }
  const auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  if (ratio.empty()) return;
  state.counters["floor_cpu_p50_us"] = median(floor_s) * 1e6;
  state.counters["prune_cpu_p50_us"] = median(prune_s) * 1e6;
  state.counters["prune/floor"] = median(ratio);
  state.SetItemsProcessed(state.iterations() * N);
}

// The three head precisions side by side: each iteration times one prune in fp32, bf16
// and int8 (in that order, the same tokens), so all three see the same machine state.
// Reports the p50 (thread CPU time) of each and `fp32/bf16`, `fp32/int8`: the medians of
// the per-iteration speed-ups over fp32.
void prune_precisions(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  const HeadPrecision modes[3] = {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8};
  std::vector<Pruner<float>> pruners;
  for (HeadPrecision p : modes) {
    PrunerOptions o{shape.selection(), 1, 1};
    o.head_precision = p;
    pruners.emplace_back(shape.heads(), layout, o);
  }
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf out(pruners[0].output_size(), D);
  std::vector<double> t[3], r_bf16, r_int8;
  const auto n = std::size_t(std::min<benchmark::IterationCount>(state.max_iterations, 1 << 20));
  for (auto& v : t) v.reserve(n);
  r_bf16.reserve(n);
  r_int8.reserve(n);
  for (auto& p : pruners) p.prune(token_map(x), mutable_token_map(out));  // warm, untimed
  for (auto _ : state) {
    double dt[3];
    for (int i = 0; i < 3; ++i) {
      const double t0 = thread_seconds();
      const Selection& s = pruners[std::size_t(i)].prune(token_map(x), mutable_token_map(out));
      benchmark::DoNotOptimize(&s);
      benchmark::ClobberMemory();
      dt[i] = thread_seconds() - t0;
    }
    state.SetIterationTime(dt[0] + dt[1] + dt[2]);
    if (r_int8.size() < r_int8.capacity()) {
      for (int i = 0; i < 3; ++i) t[i].push_back(dt[i]);
      r_bf16.push_back(dt[0] / dt[1]);
      r_int8.push_back(dt[0] / dt[2]);
    }
  }
  const auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  if (r_int8.empty()) return;
  state.counters["fp32_cpu_p50_us"] = median(t[0]) * 1e6;
  state.counters["bf16_cpu_p50_us"] = median(t[1]) * 1e6;
  state.counters["int8_cpu_p50_us"] = median(t[2]) * 1e6;
  state.counters["fp32/bf16"] = median(r_bf16);
  state.counters["fp32/int8"] = median(r_int8);
  state.counters["K"] = double(pruners[0].output_size());
}

// One precision on its own (CallTimer's counters, as prune/<shape>).
void prune_in(benchmark::State& state, const Shape& shape, HeadPrecision p) {
  const ViewLayout layout = shape.layout();
  PrunerOptions o{shape.selection(), 1, 1};
  o.head_precision = p;
  Pruner<float> pruner(shape.heads(), layout, o);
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

const bool registered = [] {
  for (const Shape& s : vla_shapes()) {
    add("prune/" + s.name, [s](benchmark::State& st) { prune(st, s); });
    add("gather/" + s.name, [s](benchmark::State& st) { gather_kept(st, s); });
    add("prune_over_floor/" + s.name, [s](benchmark::State& st) { prune_over_floor(st, s); });
    add("prune_precisions/" + s.name, [s](benchmark::State& st) { prune_precisions(st, s); });
    for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8})
      add("prune_" + std::string(to_string(p)) + "/" + s.name,
          [s, p](benchmark::State& st) { prune_in(st, s, p); });
  }
  for (const Shape& s : vla_shapes())
    for (Index t : {1, 2})
      add("batch32/" + s.name + "/threads:" + std::to_string(t),
          [s, t](benchmark::State& st) { batch(st, s, 32, t); });
  return true;
}();

}  // namespace
}  // namespace bfa::bench
