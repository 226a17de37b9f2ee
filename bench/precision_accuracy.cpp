// The accuracy cost of the reduced-precision heads (docs/performance.md,
// "Reduced-precision heads"): on seeded observations at the VLA shapes, how many of the
// K kept tokens differ from the fp32 prune's and how far the scores move; then the demo's
// held-out recall (quality.hpp) with its trained heads in each precision. Each precision
// is forced (PrunerOptions::force_head_precision): its own arithmetic, not the fp32 a
// CPU without fast instructions for it falls back to.
//
//   bfa_precision_accuracy [observations (default 20)] [--no-demo] [--rescore=0,0.005,0.01]
//
// --rescore: the PrunerOptions::rescore_fraction values to run each reduced precision
// with (default: 0 and the default); 0 is the reduced precision alone.
// Prints Markdown tables. Deterministic: the same numbers on every run and kernel set.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "bench_common.hpp"

namespace bfa::bench {
namespace {

Index differing(const std::vector<Index>& a, const std::vector<Index>& b) {
  Index same = 0;
  for (std::size_t i = 0, j = 0; i < a.size() && j < b.size();) {
    if (a[i] == b[j]) {
      ++same, ++i, ++j;
    } else if (a[i] < b[j]) {
      ++i;
    } else {
      ++j;
    }
  }
  return Index(a.size()) - same;
}

struct Stats {
  double diff_sum = 0, diff_max = 0;
  double intra_max = 0, intra_sum = 0, refined_max = 0, inter_max = 0;
  Index scores = 0;
};

void kept_tokens(int observations, const std::vector<double>& fractions) {
  std::printf(
      "| shape | K | precision | rescore fraction | kept tokens differing from fp32, mean [max] | "
      "S_intra max abs error | S_intra mean abs error | refined score max abs error | S_inter "
      "max abs error |\n|---|---:|---|---:|---:|---:|---:|---:|---:|\n");
  for (const Shape& shape : vla_shapes()) {
    const ViewLayout layout = shape.layout();
    const Index N = layout.num_tokens();
    const auto heads = shape.heads();
    struct Mode {
      HeadPrecision precision;
      double fraction;
    };
    std::vector<Mode> modes{{HeadPrecision::fp32, 0}};
    for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8})
      for (double f : fractions) modes.push_back({p, f});
    std::vector<Pruner<float>> pruners;
    for (const Mode& m : modes) {
      PrunerOptions o{shape.selection(), 1, 1};
      o.head_precision = m.precision;
      o.force_head_precision = true;  // the precision's own answers, not the fallback
      o.rescore_fraction = m.fraction;
      pruners.emplace_back(heads, layout, o);
    }
    std::vector<Stats> st(modes.size());
    for (int obs = 0; obs < observations; ++obs) {
      const RowMatrixXf x = random_tokens(N, shape.dim, 1000 + std::uint64_t(obs));
      const Selection ref = pruners[0].select(token_map(x));
      for (std::size_t p = 1; p < modes.size(); ++p) {
        const Selection& s = pruners[p].select(token_map(x));
        const double d = double(differing(ref.kept, s.kept));
        st[p].diff_sum += d;
        st[p].diff_max = std::max(st[p].diff_max, d);
        for (Index i = 0; i < N; ++i) {
          const double e = std::abs(double(s.intra[std::size_t(i)]) - ref.intra[std::size_t(i)]);
          st[p].intra_max = std::max(st[p].intra_max, e);
          st[p].intra_sum += e;
          st[p].refined_max =
              std::max(st[p].refined_max,
                       std::abs(double(s.refined[std::size_t(i)]) - ref.refined[std::size_t(i)]));
        }
        st[p].scores += N;
        for (std::size_t v = 0; v < ref.inter.size(); ++v)
          st[p].inter_max =
              std::max(st[p].inter_max, std::abs(double(s.inter[v]) - double(ref.inter[v])));
      }
    }
    for (std::size_t p = 1; p < modes.size(); ++p)
      std::printf("| %s | %ld | %s | %g | %.2f [%.0f] | %.2e | %.2e | %.2e | %.2e |\n",
                  shape.name.c_str(), long(pruners[0].output_size()), to_string(modes[p].precision),
                  modes[p].fraction, st[p].diff_sum / observations, st[p].diff_max, st[p].intra_max,
                  st[p].intra_sum / double(st[p].scores), st[p].refined_max, st[p].inter_max);
    std::fflush(stdout);
  }
}

void demo_recall(const std::vector<double>& fractions) {
  std::printf(
      "\n| demo (held-out frames) | rescore fraction | BFA++ recall | focused recall | camera "
      "share "
      "| recall - fp32 |\n|---|---:|---:|---:|---:|---:|\n");
  double ref = 0;
  for (HeadPrecision p : {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8})
    for (double f : fractions) {
      if (p == HeadPrecision::fp32 && f != fractions.front()) continue;  // no effect on fp32
      QualityOptions o;
      o.strategies = {"bfapp"};
      o.timing_repeats = 1;
      o.head_precision = p;
      o.force_head_precision = true;
      o.rescore_fraction = f;
      const QualityReport r = run_quality(o);
      const QualityRow& row = r.rows.front();
      if (p == HeadPrecision::fp32) ref = row.recall;
      char fraction[32] = "-";
      if (p != HeadPrecision::fp32) std::snprintf(fraction, sizeof fraction, "%g", f);
      std::printf("| %s | %s | %.4f | %.4f | %.4f | %+.4f |\n", to_string(p), fraction, row.recall,
                  row.focused_recall, row.camera_share, row.recall - ref);
      std::fflush(stdout);
    }
}

}  // namespace
}  // namespace bfa::bench

int main(int argc, char** argv) {
  int observations = 20;
  bool demo = true;
  std::vector<double> fractions{0.0, bfa::PrunerOptions{}.rescore_fraction};
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--no-demo") == 0) {
      demo = false;
    } else if (std::strncmp(argv[i], "--rescore=", 10) == 0) {
      fractions.clear();
      for (const char* p = argv[i] + 10; *p != '\0';) {
        char* end = nullptr;
        const double f = std::strtod(p, &end);
        if (end == p || !(f >= 0.0 && f <= 1.0)) {
          std::fprintf(stderr, "%s: each fraction must be in [0, 1]\n", argv[i]);
          return 2;
        }
        fractions.push_back(f);
        p = *end == ',' ? end + 1 : end;
      }
      if (fractions.empty()) {
        std::fprintf(stderr, "--rescore= needs at least one fraction\n");
        return 2;
      }
    } else {
      observations = std::atoi(argv[i]);
      if (observations < 1) {
        std::fprintf(stderr, "observations=%s must be >= 1\n", argv[i]);
        return 2;
      }
    }
  }
  std::printf(
      "kernel set: %s; %d seeded observations per shape (tokens uniform in [-1, 1), "
      "the benchmarks' heads); each precision forced (unforced, bf16 runs %s and int8 "
      "runs %s here); rescore: PrunerOptions::rescore_fraction (default %g)\n\n",
      bfa::to_string(bfa::active_isa()), observations,
      bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::bf16)),
      bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::int8)),
      bfa::PrunerOptions{}.rescore_fraction);
  bfa::bench::kept_tokens(observations, fractions);
  if (demo) bfa::bench::demo_recall(fractions);
  return 0;
}
