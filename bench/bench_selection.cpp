// Selection from scores alone (what a runtime with its own accelerator calls), and its
// two parts: SAW + normalisation, and the hierarchical top-k.
#include "bench_common.hpp"

namespace bfa::bench {
namespace {

// scores -> kept: non-finite check, SAW (float pass, then double where the bound leaves a
// decision open), normalisation, local + global top-k.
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
  state.counters["K"] = double(selector.output_size());
  state.counters["recomputed"] = double(selector.recomputed());  // summed in double
}

// SAW (Eq. 3) + minmax normalisation of every view, in double.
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

// The local + global top-k alone, on refined scores.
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

// The machine's own jitter at a call length: a chain of dependent multiply-adds (no
// memory traffic, no branches, nothing the code could make vary) of about `us`
// microseconds. Its p99/p50 is what timer interrupts and the machine's other tenants add
// to any call that long; read a benchmark's p99/p50 next to the spin of its length.
void spin(benchmark::State& state, double us) {
  const Index steps = Index(us * 750.0);  // ~4 cycles per step at ~3 GHz
  double x = 1.0;
  CallTimer(state).run([&] {
    for (Index i = 0; i < steps; ++i) x = x * 0.999999 + 1e-6;
    benchmark::DoNotOptimize(x);
  });
}

const bool registered = [] {
  for (double us : {5.0, 10.0, 50.0, 100.0})
    add("spin/" + std::to_string(int(us)) + "us", [us](benchmark::State& st) { spin(st, us); });
  for (const Shape& s : vla_shapes()) {
    add("selection/" + s.name, [s](benchmark::State& st) { selection(st, s); });
    add("saw/" + s.name, [s](benchmark::State& st) { saw(st, s); });
    add("rank/" + s.name, [s](benchmark::State& st) { rank(st, s); });
  }
  return true;
}();

}  // namespace
}  // namespace bfa::bench
