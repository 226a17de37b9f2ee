// Selection from scores alone (what a runtime with its own accelerator calls), and its
// two parts: SAW + normalisation, and the hierarchical top-k.
#include "bench_parts.hpp"

namespace bfa::bench {
namespace {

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
