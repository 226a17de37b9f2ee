// The accuracy cost of the reduced-precision heads (docs/performance.md,
// "Reduced-precision heads"): on seeded observations at the VLA shapes, how many of the
// K kept tokens differ from the fp32 prune's and how far the scores move; then the demo's
// held-out recall (quality.hpp) with its trained heads in each precision. Each precision
// is forced (PrunerOptions::force_head_precision): its own arithmetic, not the fp32 a
// CPU without fast instructions for it falls back to.
//
//   bfa_precision_accuracy [observations (default 20)] [--no-demo]
//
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

void kept_tokens(int observations) {
  std::printf(
      "| shape | K | precision | kept tokens differing from fp32, mean [max] | S_intra "
      "max abs error | S_intra mean abs error | refined score max abs error | S_inter max "
      "abs error |\n|---|---:|---|---:|---:|---:|---:|---:|\n");
  for (const Shape& shape : vla_shapes()) {
    const ViewLayout layout = shape.layout();
    const Index N = layout.num_tokens();
    const auto heads = shape.heads();
    std::vector<Pruner<float>> pruners;
    for (HeadPrecision p : {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8}) {
      PrunerOptions o{shape.selection(), 1, 1};
      o.head_precision = p;
      o.force_head_precision = true;  // the precision's own answers, not the fallback
      pruners.emplace_back(heads, layout, o);
    }
    Stats st[3];
    for (int obs = 0; obs < observations; ++obs) {
      const RowMatrixXf x = random_tokens(N, shape.dim, 1000 + std::uint64_t(obs));
      const Selection ref = pruners[0].select(token_map(x));
      for (int p = 1; p < 3; ++p) {
        const Selection& s = pruners[std::size_t(p)].select(token_map(x));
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
    for (int p = 1; p < 3; ++p)
      std::printf("| %s | %ld | %s | %.2f [%.0f] | %.2e | %.2e | %.2e | %.2e |\n",
                  shape.name.c_str(), long(pruners[0].output_size()),
                  to_string(p == 1 ? HeadPrecision::bf16 : HeadPrecision::int8),
                  st[p].diff_sum / observations, st[p].diff_max, st[p].intra_max,
                  st[p].intra_sum / double(st[p].scores), st[p].refined_max, st[p].inter_max);
    std::fflush(stdout);
  }
}

void demo_recall() {
  std::printf(
      "\n| demo (held-out frames) | BFA++ recall | focused recall | camera share | recall "
      "- fp32 |\n|---|---:|---:|---:|---:|\n");
  double ref = 0;
  for (HeadPrecision p : {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8}) {
    QualityOptions o;
    o.strategies = {"bfapp"};
    o.timing_repeats = 1;
    o.head_precision = p;
    o.force_head_precision = true;
    const QualityReport r = run_quality(o);
    const QualityRow& row = r.rows.front();
    if (p == HeadPrecision::fp32) ref = row.recall;
    std::printf("| %s | %.4f | %.4f | %.4f | %+.4f |\n", to_string(p), row.recall,
                row.focused_recall, row.camera_share, row.recall - ref);
    std::fflush(stdout);
  }
}

}  // namespace
}  // namespace bfa::bench

int main(int argc, char** argv) {
  int observations = 20;
  bool demo = true;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--no-demo") == 0) {
      demo = false;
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
      "runs %s here)\n\n",
      bfa::to_string(bfa::active_isa()), observations,
      bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::bf16)),
      bfa::to_string(bfa::running_head_precision(bfa::HeadPrecision::int8)));
  bfa::bench::kept_tokens(observations);
  if (demo) bfa::bench::demo_recall();
  return 0;
}
