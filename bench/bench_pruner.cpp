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

// The head precisions side by side: each iteration times one prune in fp32, bf16, int8
// (as a user gets them: each falls back to fp32 where this CPU runs it slower,
// precision.hpp) and forced bf16 (the emulation: operands rounded, then the fp32 GEMM; on
// CPUs with AVX-512 BF16 the vdpbf16ps kernel, as unforced bf16), in that order, on the same
// tokens, so all see the same machine state. Reports the p50 (thread CPU time) of each and
// `fp32/bf16`, `fp32/int8`, `fp32/bf16_forced`: the medians of the per-iteration speed-ups over
// fp32. The label says what bf16 and int8 ran.
void prune_precisions(benchmark::State& state, const Shape& shape) {
  const ViewLayout layout = shape.layout();
  const Index N = layout.num_tokens(), D = shape.dim;
  constexpr int kModes = 5;
  const HeadPrecision modes[kModes] = {HeadPrecision::fp32, HeadPrecision::bf16,
                                       HeadPrecision::int8, HeadPrecision::bf16,
                                       HeadPrecision::int8};
  // int8_r0: int8 without the fp32 re-scoring of the cut tokens (rescore_fraction 0)
  const char* names[kModes] = {"fp32", "bf16", "int8", "bf16_forced", "int8_r0"};
  std::vector<Pruner<float>> pruners;
  for (int i = 0; i < kModes; ++i) {
    PrunerOptions o{shape.selection(), 1, 1};
    o.head_precision = modes[i];
    o.force_head_precision = i == 3;
    if (i == 4) o.rescore_fraction = 0.0;
    pruners.emplace_back(shape.heads(), layout, o);
  }
  state.SetLabel(std::string("bf16 runs ") + to_string(pruners[1].head_precision()) +
                 ", int8 runs " + to_string(pruners[2].head_precision()));
  const RowMatrixXf& x = cached_tokens(N, D);
  RowMatrixXf out(pruners[0].output_size(), D);
  std::vector<double> t[kModes], r[kModes];
  const auto n = std::size_t(std::min<benchmark::IterationCount>(state.max_iterations, 1 << 20));
  for (int i = 0; i < kModes; ++i) t[i].reserve(n), r[i].reserve(n);
  for (auto& p : pruners) p.prune(token_map(x), mutable_token_map(out));  // warm, untimed
  for (auto _ : state) {
    double dt[kModes], sum = 0;
    for (int i = 0; i < kModes; ++i) {
      const double t0 = thread_seconds();
      const Selection& s = pruners[std::size_t(i)].prune(token_map(x), mutable_token_map(out));
      benchmark::DoNotOptimize(&s);
      benchmark::ClobberMemory();
      dt[i] = thread_seconds() - t0;
      sum += dt[i];
    }
    state.SetIterationTime(sum);
    if (t[0].size() < t[0].capacity())
      for (int i = 0; i < kModes; ++i) t[i].push_back(dt[i]), r[i].push_back(dt[0] / dt[i]);
  }
  const auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  if (t[0].empty()) return;
  for (int i = 0; i < kModes; ++i) {
    state.counters[std::string(names[i]) + "_cpu_p50_us"] = median(t[i]) * 1e6;
    if (i > 0) state.counters[std::string("fp32/") + names[i]] = median(r[i]);
  }
  state.counters["K"] = double(pruners[0].output_size());
  state.counters["rescore_fraction"] = pruners[2].options().rescore_fraction;
}

// What the fp32 re-scoring of the cut tokens costs (PrunerOptions::rescore_fraction): int8
// prunes (forced, so that it runs on every kernel set) with fraction 0 and `fraction`,
// timed in pairs as prune_precisions does. `r0/r` is the median of the per-pair ratios:
// below 1 by the share the re-scoring adds.
void prune_rescore(benchmark::State& state, const Shape& shape, double fraction) {
  const ViewLayout layout = shape.layout();
  std::vector<Pruner<float>> pruners;
  for (double f : {0.0, fraction}) {
    PrunerOptions o{shape.selection(), 1, 1};
    o.head_precision = HeadPrecision::int8;
    o.force_head_precision = true;
    o.rescore_fraction = f;
    pruners.emplace_back(shape.heads(), layout, o);
  }
  const RowMatrixXf& x = cached_tokens(layout.num_tokens(), shape.dim);
  RowMatrixXf out(pruners[0].output_size(), shape.dim);
  std::vector<double> t[2], ratio;
  const auto n = std::size_t(std::min<benchmark::IterationCount>(state.max_iterations, 1 << 20));
  t[0].reserve(n), t[1].reserve(n), ratio.reserve(n);
  for (auto& p : pruners) p.prune(token_map(x), mutable_token_map(out));  // warm, untimed
  for (auto _ : state) {
    double dt[2];
    for (int i = 0; i < 2; ++i) {
      const double t0 = thread_seconds();
      const Selection& s = pruners[std::size_t(i)].prune(token_map(x), mutable_token_map(out));
      benchmark::DoNotOptimize(&s);
      benchmark::ClobberMemory();
      dt[i] = thread_seconds() - t0;
    }
    state.SetIterationTime(dt[0] + dt[1]);
    if (t[0].size() < t[0].capacity())
      t[0].push_back(dt[0]), t[1].push_back(dt[1]), ratio.push_back(dt[0] / dt[1]);
  }
  const auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  if (ratio.empty()) return;
  state.counters["r0_cpu_p50_us"] = median(t[0]) * 1e6;
  state.counters["r_cpu_p50_us"] = median(t[1]) * 1e6;
  state.counters["r0/r"] = median(ratio);
}

// One precision on its own (CallTimer's counters, as prune/<shape>), with the default
// rescore_fraction or with `rescore` (prune_<precision>_r0: 0, the reduced precision alone).
void prune_in(benchmark::State& state, const Shape& shape, HeadPrecision p,
              double rescore = PrunerOptions{}.rescore_fraction) {
  const ViewLayout layout = shape.layout();
  PrunerOptions o{shape.selection(), 1, 1};
  o.head_precision = p;
  o.force_head_precision = true;  // the precision's own arithmetic, even where it is slower
  o.rescore_fraction = rescore;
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
    for (const char* f : {"0", "0.0025", "0.005", "0.01", "0.02"})  // 0: the pairing alone
      add("prune_rescore/" + s.name + "/fraction:" + f,
          [s, f](benchmark::State& st) { prune_rescore(st, s, std::atof(f)); });
    for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8}) {
      add("prune_" + std::string(to_string(p)) + "/" + s.name,
          [s, p](benchmark::State& st) { prune_in(st, s, p); });
      add("prune_" + std::string(to_string(p)) + "_r0/" + s.name,
          [s, p](benchmark::State& st) { prune_in(st, s, p, 0.0); });
    }
  }
  for (const Shape& s : vla_shapes())
    for (Index t : {1, 2})
      add("batch32/" + s.name + "/threads:" + std::to_string(t),
          [s, t](benchmark::State& st) { batch(st, s, 32, t); });
  return true;
}();

}  // namespace
}  // namespace bfa::bench
