#pragma once
/// @file timing.hpp
/// What a step costs and how policy_step reports it: wall and process CPU time per
/// component, medians over many steps, the step at full depth composed from two depths,
/// the Markdown rows of `bench`, and the prune-ratio curve of `sweep`.

#include <chrono>
#include <ctime>
#include <ostream>
#include <string>
#include <vector>

#include "options.hpp"

namespace policy_step {

using Clock = std::chrono::steady_clock;

inline double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

/// CPU time of the whole process (every thread), ms.
inline double cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return 1e3 * double(ts.tv_sec) + 1e-6 * double(ts.tv_nsec);
}

/// Wall and process CPU time since start(), ms. On a shared machine the CPU time of a
/// 1-thread step counts only the time it ran, so it moves far less with the load.
struct Lap {
  Clock::time_point wall0;
  double cpu0 = 0;
  void start() {
    wall0 = Clock::now();
    cpu0 = cpu_ms();
  }
  double wall() const { return ms_since(wall0); }
  double cpu() const { return cpu_ms() - cpu0; }
};

/// Component times of one step, ms.
struct Times {
  double encode = 0;    ///< the vision encoder (RDT: 3 new images; the previous frame is cached)
  double heads = 0;     ///< scores mode: the TorchScript heads
  double bfa = 0;       ///< bfa's part: Pruner::prune, or Selector::select + gathers
  double backbone = 0;  ///< pi0: the prefix (K/V cache); RDT: adaptors + the condition's K/V
  double act = 0;       ///< pi0: 10 flow steps of the expert; RDT: 5 denoising steps
  double adapt = 0;     ///< RDT: the adaptors alone (part of `backbone`)
  double act_reference = 0;  ///< RDT: 5 denoising steps projecting the K/V in each one
  long allocations = 0;      ///< heap allocations inside bfa's part
  double total() const { return encode + heads + bfa + backbone + act; }
  /// RDT as its published inference code runs the backbone (K/V projected in every
  /// denoising step); the encoder, heads and bfa are the same work as in total().
  double total_reference() const { return encode + heads + bfa + adapt + act_reference; }
};

double median(std::vector<double> v);

/// Median component times of many steps.
struct Summary {
  std::vector<double> encode, heads, bfa, backbone, act, adapt, act_reference, total;
  std::vector<double> total_reference;  ///< RDT: the step under the reference schedule
  long max_allocations = 0;
  void add(const Times& t);
  Times med() const;
};

/// t(full depth) = t(d1) + (L − d1) · (t(d2) − t(d1)) / (d2 − d1), per component.
Times compose(const Times& t1, const Times& t2, const std::vector<long>& d1,
              const std::vector<long>& d2, const std::vector<long>& full);

/// The layer counts (encoder, backbone, expert) of the full-size policy.
std::vector<long> full_depth(const std::string& policy);

/// "27/18/18".
std::string depth_name(const std::vector<long>& d);

/// `x` with `prec` digits after the point.
std::string fmt(double x, int prec = 1);

/// The rows of one policy/depth/thread count: one per mode run (times[i] of modes[i],
/// modes[0] is full); with `reference`, RDT's K/V-per-denoising-step rows as well (the
/// backbone column is then the adaptors alone, the actions column the 5 steps that
/// project the K/V again).
void row(std::ostream& o, const std::string& what, int threads, const std::string& depth,
         const std::vector<Mode>& modes, const std::vector<Times>& times, bool reference);

/// The paper's prune-ratio curve: step time (composed at full depth from two depths)
/// and the quality benchmark's recall for each β, as a PNG at `path`.
void draw_curve(const std::string& path, const std::string& title, const std::vector<double>& betas,
                const std::vector<double>& ms, const std::vector<double>& recall, double full_ms);

}  // namespace policy_step
