#pragma once
// Shared setup of the benchmarks: the VLA shapes, seeded inputs, and per-call timing.
//
// Every benchmark here times each call on its own (steady_clock around one call, manual
// time for Google Benchmark) so that it can report the median and the 99th percentile
// per call as counters `p50_us` and `p99_us`, next to Google Benchmark's mean.

#include <benchmark/benchmark.h>

#include <sys/resource.h>
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <ctime>
#include <random>
#include <string>
#include <vector>

#include "bfa/bfa.hpp"

namespace bfa::bench {

/// One benchmark shape: V views of H x W patches, token width D, the paper's budget.
struct Shape {
  std::string name;
  Index views = 3;
  Index rows = 16;
  Index cols = 16;
  Index dim = 1152;
  std::vector<double> alpha;
  double beta = 0.5;
  Index intra_hidden = 256;
  Index inter_hidden = 64;

  ViewLayout layout() const { return ViewLayout::uniform(views, rows, cols); }
  Index tokens() const { return views * rows * cols; }
  SelectionOptions selection() const {
    SelectionOptions o;
    o.alpha = alpha;
    o.beta = beta;
    return o;
  }
  Heads<float> heads(std::uint64_t seed = 7) const {
    return Heads<float>::random(dim, views, dim, {intra_hidden}, {inter_hidden}, Activation::gelu,
                                seed);
  }
};

/// pi0: 3 cameras x 16x16 SigLIP patches; RDT: 3 x 27x27, and 3 cameras x 2 frames.
inline const std::vector<Shape>& vla_shapes() {
  static const std::vector<Shape> shapes{
      {"pi0", 3, 16, 16, 1152, {0.3, 0.2, 0.2}},
      {"rdt3", 3, 27, 27, 1152, {0.3, 0.2, 0.2}},
      {"rdt6", 6, 27, 27, 1152, {0.3, 0.2, 0.2, 0.3, 0.2, 0.2}},
  };
  return shapes;
}

/// Seeded token rows in [-1, 1): the same on every run.
inline RowMatrixXf random_tokens(Index rows, Index cols, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  RowMatrixXf m(rows, cols);
  for (Index i = 0; i < m.size(); ++i) m.data()[i] = u(rng);
  return m;
}

/// Seeded scores in (0, 1), as sigmoid outputs are.
template <class S>
std::vector<S> random_scores(Index n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.001, 0.999);
  std::vector<S> v(static_cast<std::size_t>(n));
  for (S& x : v) x = S(u(rng));
  return v;
}

/// Thread CPU time in seconds: what a call costs when the machine is shared (wall time
/// also counts the time other processes held the core).
inline double thread_seconds() {
  timespec t;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return double(t.tv_sec) + double(t.tv_nsec) * 1e-9;
}

/// Context switches of the calling thread so far (voluntary and not).
inline long thread_switches() {
  rusage u{};
  getrusage(RUSAGE_THREAD, &u);
  return u.ru_nvcsw + u.ru_nivcsw;
}

/// Per-call samples: times `fn` once per benchmark iteration, in wall time (given to
/// Google Benchmark as manual time) and in thread CPU time, less the cost of reading the
/// clocks, and reports p50/p99 of each: `p50_us`, `p99_us` (wall), `cpu_p50_us`,
/// `cpu_p99_us`, and `p99/p50` of the CPU time.
///
/// Each tail has its own bias on a shared virtual machine. Wall time counts the time
/// other processes held the core. The thread CPU clock is read by a system call, and
/// interrupts held back while the kernel ran are delivered as it returns, inside the CPU
/// window but outside the wall one. So a third measure: the wall time of the calls during
/// which the thread was never switched out (its context-switch count, read outside both
/// windows, did not move): `own_p50_us`, `own_p99_us`, `own_p99/p50`, with `switched`,
/// the fraction of calls left out. That is the call as a control loop on its own core
/// sees it, interrupts included.
class CallTimer {
 public:
  explicit CallTimer(benchmark::State& state) : state_(state) {
    const auto n = static_cast<std::size_t>(std::min<benchmark::IterationCount>(
        state.max_iterations, benchmark::IterationCount(1) << 22));
    wall_.reserve(n);
    cpu_.reserve(n);
    own_.reserve(n);
    calibrate();
  }

  /// One untimed call first (page faults of fresh scratch, cold caches), then one timed
  /// call per iteration: the steady state of a control loop.
  template <class F>
  void run(F&& fn) {
    fn();
    std::size_t calls = 0;
    for (auto _ : state_) {
      const long s0 = thread_switches();
      const double c0 = thread_seconds();
      const auto t0 = std::chrono::steady_clock::now();
      fn();
      const auto t1 = std::chrono::steady_clock::now();
      const double c1 = thread_seconds();
      const long s1 = thread_switches();
      const double wall =
          std::max(std::chrono::duration<double>(t1 - t0).count() - wall_cost_, 0.0);
      state_.SetIterationTime(wall);
      if (wall_.size() < wall_.capacity()) {
        ++calls;
        wall_.push_back(wall);
        cpu_.push_back(std::max(c1 - c0 - cpu_cost_, 0.0));
        if (s1 == s0) own_.push_back(wall);
      }
    }
    report(calls);
  }

 private:
  void calibrate() {
    wall_cost_ = cpu_cost_ = 1.0;
    for (int i = 0; i < 200; ++i) {
      const auto t0 = std::chrono::steady_clock::now();
      const auto t1 = std::chrono::steady_clock::now();
      wall_cost_ = std::min(wall_cost_, std::chrono::duration<double>(t1 - t0).count());
      const double c0 = thread_seconds();
      const double c1 = thread_seconds();
      cpu_cost_ = std::min(cpu_cost_, c1 - c0);
    }
  }

  static double at(std::vector<double>& v, double q) {
    const std::size_t i = static_cast<std::size_t>(q * double(v.size() - 1) + 0.5);
    std::nth_element(v.begin(), v.begin() + std::ptrdiff_t(i), v.end());
    return v[i];
  }

  void report(std::size_t calls) {
    if (wall_.empty()) return;
    const double p50 = at(wall_, 0.50), p99 = at(wall_, 0.99);
    const double c50 = at(cpu_, 0.50), c99 = at(cpu_, 0.99);
    state_.counters["p50_us"] = p50 * 1e6;
    state_.counters["p99_us"] = p99 * 1e6;
    state_.counters["cpu_p50_us"] = c50 * 1e6;
    state_.counters["cpu_p99_us"] = c99 * 1e6;
    state_.counters["p99/p50"] = c50 > 0 ? c99 / c50 : 0.0;
    state_.counters["switched"] = 1.0 - double(own_.size()) / double(calls);
    if (own_.empty()) return;
    const double o50 = at(own_, 0.50), o99 = at(own_, 0.99);
    state_.counters["own_p50_us"] = o50 * 1e6;
    state_.counters["own_p99_us"] = o99 * 1e6;
    state_.counters["own_p99/p50"] = o50 > 0 ? o99 / o50 : 0.0;
  }

  benchmark::State& state_;
  std::vector<double> wall_, cpu_, own_;
  double wall_cost_ = 0, cpu_cost_ = 0;
};

/// Registers `fn(state)` under `name`, with manual (per-call) time in microseconds.
template <class F>
benchmark::internal::Benchmark* add(const std::string& name, F&& fn) {
  return benchmark::RegisterBenchmark(name.c_str(), std::forward<F>(fn))
      ->UseManualTime()
      ->Unit(benchmark::kMicrosecond);
}

}  // namespace bfa::bench

namespace bfa::bench {

/// The token matrix of the last shape asked for, kept between the runs Google Benchmark
/// makes of one benchmark (setup of a 100 MB input is slower than the call it feeds).
inline const RowMatrixXf& cached_tokens(Index rows, Index cols, std::uint64_t seed = 42) {
  static RowMatrixXf m;
  static Index r = -1, c = -1;
  static std::uint64_t s = 0;
  if (r != rows || c != cols || s != seed) {
    m.resize(0, 0);
    m = random_tokens(rows, cols, seed);
    r = rows, c = cols, s = seed;
  }
  return m;
}

}  // namespace bfa::bench
