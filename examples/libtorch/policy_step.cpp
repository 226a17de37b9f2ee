/// @file policy_step.cpp
/// One control step of a pi0- or RDT-shaped policy the way a C++ runtime runs it on
/// LibTorch, with bfa between the vision encoder and the backbone.
///
///   images --encode--> tokens (N x 1152, f32 or bf16, LibTorch's memory)
///          --bfa::Pruner (reads that memory in place, writes K rows into a tensor
///            allocated once)--> K tokens + their position ids (pi0) or position
///            embeddings (RDT, a SideArray) --backbone--> actions
///
/// Three modes: `full` (no pruning, N tokens), `pruned` (bfa::Pruner runs the heads),
/// `scores` (the module's own heads run in TorchScript, only the scores go to
/// bfa::Selector, then the kept rows are gathered). Every tensor the backbone sees has
/// the same shape step after step.
///
///   policy_step check --policy pi0|rdt --dir DIR [--bf16] --dump OUT.safetensors
///   policy_step bench --policy P --dir DIR [--dir2 DIR2] [--threads 1,2] [--reps R]
///                     [--warmup W] [--modes full,pruned,scores] [--rdt-reference 0|1]
///                     [--bf16] [--betas 0.5] [--out FILE.md]
///   (every command: [--malloc keep|default], see keep_freed_memory)
///   policy_step sweep --policy P --dir DIR --dir2 DIR2 --betas 0,0.1,...
///                     [--threads 2] [--reps R] [--png FILE] [--out FILE.md]
///
/// `bench` reports every component's wall and process CPU time (medians) and the full /
/// pruned ratio of every round; with two directories (the same policy at two depths) it
/// also composes the step at full depth from the per-layer costs (difference of the two
/// depths).
///
/// The parts: options.hpp (the command line), policy.hpp (the TorchScript policy and
/// its step), bfa_step.hpp (bfa on LibTorch's tensors), timing.hpp (times, medians and
/// the reports). This file holds the three commands and main.

#include <ATen/Parallel.h>
#include <malloc.h>
#include <torch/script.h>

#include <algorithm>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "bfa/io/safetensors.hpp"
#include "bfa/quality.hpp"
#include "bfa_step.hpp"
#include "options.hpp"
#include "policy.hpp"
#include "timing.hpp"

namespace policy_step {
namespace {

/// What a runtime does about its allocator before the first step. LibTorch's CPU
/// allocator is plain malloc/free; glibc serves a block above its mmap threshold (at
/// most 32 MiB, however it adapts) with a fresh mapping and unmaps it on free, so every
/// step faults in such temporaries page by page again: the full RDT step's [N, 4096]
/// K/V projections and attention scores are 36-72 MiB, the pruned step's stay below
/// the threshold. Serving every block from the heap (M_MMAP_MAX = 0) and never
/// returning freed memory to the system (M_TRIM_THRESHOLD) lets each step reuse the
/// last one's pages, as a caching allocator would. `--malloc default` leaves glibc's
/// settings (the measurement of the previous version).
void keep_freed_memory() {
  if (mallopt(M_MMAP_MAX, 0) != 1 ||
      mallopt(M_TRIM_THRESHOLD, std::numeric_limits<int>::max()) != 1)
    throw std::runtime_error("mallopt refused M_MMAP_MAX / M_TRIM_THRESHOLD");
}

// ------------------------------------------------------------------------------ check
void add_tensor(bfa::io::SafetensorsWriter& w, const std::string& name, const torch::Tensor& t) {
  torch::Tensor f = t.to(torch::kDouble).contiguous();
  std::vector<std::int64_t> shape(t.sizes().begin(), t.sizes().end());
  if (t.scalar_type() == torch::kFloat || t.scalar_type() == torch::kBFloat16) {
    torch::Tensor g = t.to(torch::kFloat).contiguous();
    w.add_matrix(name, g.data_ptr<float>(), shape, bfa::io::Dtype::F32);
  } else {
    w.add_matrix(name, f.data_ptr<double>(), shape, bfa::io::Dtype::F64);
  }
}

void add_indices(bfa::io::SafetensorsWriter& w, const std::string& name,
                 const std::vector<Index>& v) {
  std::vector<double> d(v.begin(), v.end());
  w.add_matrix(name, d.data(), {std::int64_t(d.size())}, bfa::io::Dtype::F64);
}

// Zeros what a step writes into p (the kept token rows, RDT's kept position embeddings,
// pi0's position ids of the kept tokens), so that a step that leaves one unwritten cannot
// pass on what the step before it wrote.
void clear_outputs(Pruning& p) {
  p.tokens.zero_();
  if (p.pos_embed.defined()) p.pos_embed.zero_();
  if (p.positions.defined()) p.positions.narrow(0, 0, p.k).zero_();
}

int run_check(const Args& a) {
  at::set_num_threads(a.threads.front());
  Policy policy(a.policy, a.dir, a.bf16);
  policy.kv_per_step = a.policy == "rdt";
  Pruning p = policy.make_pruning(a.betas.front());
  bfa::io::SafetensorsWriter w;
  Times t;
  torch::Tensor previous;
  torch::Tensor actions = policy.step(Mode::pruned, p, t);
  const torch::Tensor actions_reference = policy.last_actions_reference;
  if (a.policy == "rdt") previous = policy.last_tokens.narrow(0, 0, policy.num_tokens() / 2);
  const torch::Tensor tokens = policy.last_tokens.clone();
  const std::vector<Index> kept = p.pruner->selection().kept;
  std::cout << a.policy << ": pruned step K=" << p.k << " of N=" << policy.num_tokens()
            << ", bfa allocations " << t.allocations << "\n";
  if (a.policy == "rdt") add_tensor(w, "previous", previous);
  Times ts;
  policy.reset_history();  // every mode sees the same two frames
  clear_outputs(p);        // the scores step must write every kept row itself
  torch::Tensor actions_scores = policy.step(Mode::scores, p, ts);
  Times tf;
  policy.reset_history();
  torch::Tensor actions_full = policy.step(Mode::full, p, tf);
  if (t.allocations > 0 || ts.allocations > 0) {
    std::cerr << "bfa allocated in the step: " << t.allocations << " / " << ts.allocations << "\n";
    return 1;
  }
  add_tensor(w, "images", policy.images());
  add_tensor(w, "lang", policy.lang());
  add_tensor(w, "state", policy.state());
  add_tensor(w, "noise", policy.noise());
  add_tensor(w, "tokens", tokens);
  add_tensor(w, "tokens_bf16", torch::tensor({a.bf16 ? 1.0 : 0.0}, torch::kDouble));
  add_tensor(w, "beta", torch::tensor({p.beta}, torch::kDouble));
  add_indices(w, "kept", kept);
  add_indices(w, "kept_scores", p.selection.kept);
  add_tensor(w, "actions", actions);
  add_tensor(w, "actions_scores", actions_scores);
  add_tensor(w, "actions_full", actions_full);
  if (a.policy == "rdt") add_tensor(w, "actions_reference", actions_reference);
  w.write(a.dump);
  std::cout << "wrote " << a.dump << "\n";
  return 0;
}

// ------------------------------------------------------------------------------ bench
int run_bench(const Args& a) {
  std::vector<std::unique_ptr<Policy>> policies;
  policies.push_back(std::make_unique<Policy>(a.policy, a.dir, a.bf16));
  if (!a.dir2.empty()) policies.push_back(std::make_unique<Policy>(a.policy, a.dir2, a.bf16));
  std::vector<Pruning> prunings;
  const bool reference = a.policy == "rdt" && a.rdt_reference;
  for (auto& pol : policies) {
    prunings.push_back(pol->make_pruning(a.betas.front()));
    pol->kv_per_step = reference;
  }
  const std::vector<Mode>& modes = a.modes;
  // summaries[policy][threads][mode]
  std::map<std::tuple<std::size_t, int, int>, Summary> sums, cpu_sums;
  for (int rep = -a.warmup; rep < a.reps; ++rep) {  // rep < 0: warm-up, not recorded
    for (int th : a.threads) {
      at::set_num_threads(th);
      for (std::size_t i = 0; i < policies.size(); ++i) {
        for (Mode m : modes) {
          Times t;
          policies[i]->step(m, prunings[i], t);
          const Times& c = policies[i]->last_cpu;
          if (rep >= 0) {
            sums[{i, th, int(m)}].add(t);
            cpu_sums[{i, th, int(m)}].add(c);
          }
          std::cerr << "rep " << rep << " threads " << th << " depth "
                    << depth_name(policies[i]->depths()) << " " << mode_name(m) << ": "
                    << fmt(t.total()) << " ms (encode " << fmt(t.encode, 0) << ", backbone "
                    << fmt(t.backbone, 0) << ", act " << fmt(t.act, 0) << ", bfa " << fmt(t.bfa, 2)
                    << " ms, " << t.allocations << " allocations";
          if (reference)
            std::cerr << "; K/V per denoising step: " << fmt(t.total_reference()) << " ms, act "
                      << fmt(t.act_reference, 0);
          // CPU time against wall time: the share of the cores this step got.
          std::cerr << "; CPU " << fmt(c.total() + (reference ? c.act_reference : 0), 0)
                    << " ms)\n";
        }
      }
    }
  }
  std::ostringstream o;
  const Index k = prunings.front().k, n = policies.front()->num_tokens();
  o << "\n"
    << a.policy << ": N=" << n << " image tokens, K=" << k << " kept (beta "
    << prunings.front().beta << "), encoder output " << (a.bf16 ? "bf16" : "module dtype")
    << ", medians of " << a.reps << " interleaved steps after " << a.warmup
    << " warm-up round(s) (ms), malloc " << a.malloc
    << "; composed rows: per-layer cost = "
       "difference of the two depths, the encoder's median pooled over the modes\n\n";
  o << "| policy | threads | depth enc/backbone/expert | mode | encode | heads (TorchScript) | "
       "bfa | backbone prefix/condition | actions | step | full/this | bfa share |\n";
  o << "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  long allocs = 0;
  for (int th : a.threads) {
    std::vector<std::vector<Times>> meds, meds_cpu;
    for (std::size_t i = 0; i < policies.size(); ++i) {
      std::vector<Times> t;
      for (Mode m : modes) {
        t.push_back(sums[{i, th, int(m)}].med());
        allocs = std::max(allocs, t.back().allocations);
      }
      row(o, a.policy + " measured", th, depth_name(policies[i]->depths()), modes, t, reference);
      std::vector<Times> tc;
      for (Mode m : modes) tc.push_back(cpu_sums[{i, th, int(m)}].med());
      row(o, a.policy + " measured, CPU time", th, depth_name(policies[i]->depths()), modes, tc,
          reference);
      // The encoder does the same work in every mode: the composition uses the median
      // of all its samples, so that its noise (multiplied by the layer count) does not
      // masquerade as a difference between the modes.
      std::vector<double> enc, enc_cpu;
      for (Mode m : modes) {
        const auto& e = sums[{i, th, int(m)}].encode;
        enc.insert(enc.end(), e.begin(), e.end());
        const auto& ec = cpu_sums[{i, th, int(m)}].encode;
        enc_cpu.insert(enc_cpu.end(), ec.begin(), ec.end());
      }
      for (Times& x : t) x.encode = median(enc);
      for (Times& x : tc) x.encode = median(enc_cpu);
      meds.push_back(t);
      meds_cpu.push_back(tc);
    }
    if (policies.size() == 2) {
      const auto& d1 = policies[0]->depths();
      const auto& d2 = policies[1]->depths();
      const auto full = full_depth(a.policy);
      std::vector<Times> c, cc;
      for (std::size_t m = 0; m < modes.size(); ++m) {
        c.push_back(compose(meds[0][m], meds[1][m], d1, d2, full));
        cc.push_back(compose(meds_cpu[0][m], meds_cpu[1][m], d1, d2, full));
      }
      row(o, a.policy + " **composed**", th, depth_name(full) + " (composed)", modes, c, reference);
      row(o, a.policy + " **composed**, CPU time", th, depth_name(full) + " (composed)", modes, cc,
          reference);
    }
  }
  // Each round ran full, pruned, ... one after the other, so the ratio within a round
  // compares steps that met the same machine; its median over rounds is the number to read
  // on a machine whose load drifts between rounds.
  const auto pruned = std::find(modes.begin(), modes.end(), Mode::pruned);
  auto per_round = [&](std::map<std::tuple<std::size_t, int, int>, Summary>& by, const char* what) {
    if (pruned == modes.end()) return;
    o << "\nfull / pruned per round, " << what
      << " (each round: the modes one after the other)\n\n";
    o << "| threads | depth | round | full | pruned | full/pruned |"
      << (reference ? " full, K/V per denoising step | pruned, K/V per denoising step | "
                      "full/pruned, K/V per denoising step |"
                    : "")
      << "\n|---|---|---|---:|---:|---:|" << (reference ? "---:|---:|---:|" : "") << "\n";
    for (int th : a.threads) {
      for (std::size_t i = 0; i < policies.size(); ++i) {
        const Summary& f = by[{i, th, int(Mode::full)}];
        const Summary& q = by[{i, th, int(*pruned)}];
        std::vector<double> ratio, ratio_reference;
        for (std::size_t r = 0; r < f.total.size(); ++r) {
          ratio.push_back(f.total[r] / q.total[r]);
          ratio_reference.push_back(f.total_reference[r] / q.total_reference[r]);
          o << "| " << th << " | " << depth_name(policies[i]->depths()) << " | " << r << " | "
            << fmt(f.total[r]) << " | " << fmt(q.total[r]) << " | " << fmt(ratio.back(), 3)
            << "x |";
          if (reference)
            o << " " << fmt(f.total_reference[r]) << " | " << fmt(q.total_reference[r]) << " | "
              << fmt(ratio_reference.back(), 3) << "x |";
          o << "\n";
        }
        o << "| " << th << " | " << depth_name(policies[i]->depths()) << " | **median** | | | **"
          << fmt(median(ratio), 3) << "x** |";
        if (reference) o << " | | **" << fmt(median(ratio_reference), 3) << "x** |";
        o << "\n";
      }
    }
  };
  per_round(sums, "wall time (ms)");
  per_round(cpu_sums, "process CPU time (ms; with 1 thread, the time the step ran)");
  o << "\nheap allocations inside bfa's part of a step (max over steps): " << allocs << "\n";
  std::cout << o.str();
  if (!a.out.empty()) std::ofstream(a.out, std::ios::app) << o.str();
  return 0;
}

// ------------------------------------------------------------------------------ sweep
int run_sweep(const Args& a) {
  BFA_CHECK(!a.dir2.empty(), "sweep needs --dir2 (a second depth to compose from)");
  Policy p1(a.policy, a.dir, a.bf16), p2(a.policy, a.dir2, a.bf16);
  std::vector<Pruning> r1, r2;
  for (double b : a.betas) {
    r1.push_back(p1.make_pruning(b));
    r2.push_back(p2.make_pruning(b));
  }
  at::set_num_threads(a.threads.front());
  std::vector<Summary> s1(a.betas.size()), s2(a.betas.size());
  Summary f1, f2;
  for (int rep = -a.warmup; rep < a.reps; ++rep) {
    for (std::size_t i = 0; i < a.betas.size(); ++i) {
      Times t;
      p1.step(Mode::pruned, r1[i], t);
      if (rep >= 0) s1[i].add(t);
      p2.step(Mode::pruned, r2[i], t);
      if (rep >= 0) s2[i].add(t);
      std::cerr << "rep " << rep << " beta " << a.betas[i] << " K=" << r1[i].k << "\n";
    }
    Times t;
    p1.step(Mode::full, r1[0], t);
    if (rep >= 0) f1.add(t);
    p2.step(Mode::full, r2[0], t);
    if (rep >= 0) f2.add(t);
  }
  const auto full = full_depth(a.policy);
  // The encoder's work is the same at every beta: one median over all its samples.
  auto pooled = [](const std::vector<Summary>& s, const Summary& f) {
    std::vector<double> e = f.encode;
    for (const Summary& x : s) e.insert(e.end(), x.encode.begin(), x.encode.end());
    return median(e);
  };
  const double e1 = pooled(s1, f1), e2 = pooled(s2, f2);
  auto composed = [&](Times t1, Times t2) {
    t1.encode = e1;
    t2.encode = e2;
    return compose(t1, t2, p1.depths(), p2.depths(), full);
  };
  const double full_ms = composed(f1.med(), f2.med()).total();
  std::vector<double> ms, recall;
  std::ostringstream o;
  o << "\n"
    << a.policy << " prune-ratio curve, " << a.threads.front() << " thread(s), " << a.reps
    << " round(s), step composed at full depth " << depth_name(full)
    << " (the encoder's median pooled over all steps)"
    << "; recall: the quality benchmark (bfa::run_quality, strategy bfapp) at the same beta\n\n";
  o << "| beta | K | step ms (composed) | speedup vs full | bfa ms | recall | camera share |\n";
  o << "|---|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < a.betas.size(); ++i) {
    const Times c = composed(s1[i].med(), s2[i].med());
    bfa::QualityOptions q;
    q.selection.beta = a.betas[i];
    q.strategies = {"bfapp"};
    const bfa::QualityReport rep = bfa::run_quality(q);
    ms.push_back(c.total());
    recall.push_back(rep.rows.front().recall);
    o << "| " << fmt(a.betas[i], 1) << " | " << r1[i].k << " | " << fmt(c.total(), 0) << " | "
      << fmt(full_ms / c.total(), 2) << "x | " << fmt(c.bfa, 2) << " | "
      << fmt(rep.rows.front().recall, 3) << " | " << fmt(rep.rows.front().camera_share, 3)
      << " |\n";
  }
  o << "\nfull (unpruned) step, composed: " << fmt(full_ms, 0) << " ms\n";
  std::cout << o.str();
  if (!a.out.empty()) std::ofstream(a.out, std::ios::app) << o.str();
  if (!a.png.empty()) {
    draw_curve(a.png, a.policy + ": step time and recall vs the global drop ratio beta", a.betas,
               ms, recall, full_ms);
    std::cout << "wrote " << a.png << "\n";
  }
  return 0;
}

}  // namespace
}  // namespace policy_step

int main(int argc, char** argv) {
  try {
    const policy_step::Args a = policy_step::parse(argc, argv);
    if (a.malloc == "keep") policy_step::keep_freed_memory();
    // Plain interpretation of the graphs, as the Python reference runs them: no
    // profiling runs, no re-specialisation when K differs from N.
    torch::jit::setGraphExecutorOptimize(false);
    if (a.cmd == "check") return policy_step::run_check(a);
    if (a.cmd == "bench") return policy_step::run_bench(a);
    if (a.cmd == "sweep") return policy_step::run_sweep(a);
    std::cerr << "unknown command " << a.cmd << " (check, bench or sweep)\n";
    return 2;
  } catch (const std::invalid_argument& e) {
    std::cerr << "policy_step: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "policy_step: " << e.what() << "\n";
    return 1;
  }
}
