// The run-time kernel sets (include/bfa/detail/dispatch.hpp): every set this machine runs
// gives the baseline set's bits for the double SAW, the exact recomputation and the row
// sums, the same k-th largest, a float pass within its bound, and the same kept indices.
// The rest of the suite runs once per set as well (ctest's baseline.* and avx2.* copies,
// BFA_ISA set; the plain run takes the best set).
#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/quant.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <type_traits>
#include <vector>

#include "bfa/heads.hpp"
#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "isa_environment.hpp"
#include "oracle.hpp"

namespace bfa {
namespace {

// The tests that iterate every set themselves and cost more than a few milliseconds run
// in the plain ctest run only: the baseline.*, avx2.* and avx512emu.* copies would repeat
// them unchanged.
bool another_run_repeats_this() {
  const char* env = std::getenv("BFA_ISA");
  return (env != nullptr && *env != '\0') || testing::emulated_set_requested() != nullptr;
}
#define BFA_PLAIN_RUN_ONLY()                                                          \
  do {                                                                                \
    if (another_run_repeats_this())                                                   \
      GTEST_SKIP() << "iterates every kernel set itself: runs in the plain run only"; \
  } while (0)

using testing::ForcedSet;
using testing::KernelSet;
const KernelSet kBaseline{"baseline", Isa::baseline};

std::vector<KernelSet> supported() {
  return testing::kernel_sets();
}

std::uint64_t bits(double x) {
  std::uint64_t b;
  std::memcpy(&b, &x, sizeof b);
  return b;
}
std::uint32_t bits(float x) {
  std::uint32_t b;
  std::memcpy(&b, &x, sizeof b);
  return b;
}

struct PathResult {
  std::vector<double> r;       // apply with normalisation none
  std::vector<double> exact;   // exact_weights of every token
  std::vector<float> rf;       // weigh_float
  std::vector<float> sums_f;   // add_rows in float
  std::vector<double> sums_d;  // and double
  std::vector<Index> kept;     // Selector<float> on the same scores
};

PathResult run_path(const KernelSet& isa, const ViewLayout& layout, const std::vector<double>& s,
                    const RowMatrixXf& rows) {
  ForcedSet forced(isa);
  PathResult p;
  const Index n = layout.num_tokens();
  const SpatialWeighting saw(layout, {true, 0.01, Normalization::none});
  p.r.resize(std::size_t(n));
  saw.apply(s.data(), p.r.data());
  std::vector<Index> all(static_cast<std::size_t>(n));
  for (Index i = 0; i < n; ++i) all[std::size_t(i)] = n - 1 - i;  // any order
  p.exact.resize(std::size_t(n));
  saw.exact_weights(s.data(), all.data(), n, p.exact.data());
  std::vector<float> sf(s.begin(), s.end());
  p.rf.resize(std::size_t(n));
  saw.weigh_float(sf.data(), p.rf.data());
  p.sums_f.assign(std::size_t(rows.cols()), 0.0f);
  detail::add_rows(rows.data(), rows.rows(), rows.cols(), rows.cols(), p.sums_f.data());
  const RowMatrixXd rd = rows.cast<double>();
  p.sums_d.assign(std::size_t(rows.cols()), 0.0);
  detail::add_rows(rd.data(), rd.rows(), rd.cols(), rd.cols(), p.sums_d.data());
  std::vector<float> inter(std::size_t(layout.num_views()));
  for (std::size_t v = 0; v < inter.size(); ++v) inter[v] = 0.3f + 0.2f * float(v);
  Selector<float> sel(layout, SelectionOptions{});
  p.kept = sel.select(sf.data(), inter.data()).kept;
  return p;
}

TEST(Dispatch, EverySetGivesTheBaselineBits) {
  std::mt19937_64 rng(2024);
  const std::vector<ViewLayout> layouts = {
      ViewLayout::uniform(3, 16, 16), ViewLayout::uniform(3, 27, 27), ViewLayout::uniform(6, 9, 9),
      ViewLayout({{5, 7}, {27, 27}, {1, 13}, {5, 7}})};
  for (const ViewLayout& layout : layouts) {
    const auto s = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    const RowMatrixXf rows = RowMatrixXf::Random(203, 1152 + 13);
    const PathResult want = run_path(kBaseline, layout, s, rows);
    const SpatialWeighting saw(layout, {true, 0.01, Normalization::none});
    for (const KernelSet& isa : supported()) {
      SCOPED_TRACE(isa.name);
      const PathResult got = run_path(isa, layout, s, rows);
      for (std::size_t i = 0; i < s.size(); ++i) {
        ASSERT_EQ(got.r[i], want.r[i]) << "token " << i;  // bit for bit (== on finite values)
        ASSERT_EQ(got.exact[i], want.r[s.size() - 1 - i]) << "token " << s.size() - 1 - i;
      }
      ASSERT_EQ(got.exact, want.exact);
      {  // the views weighed together (in groups on some sets) give each view's own sums
        ForcedSet forced(isa);
        const SpatialWeighting one(layout, {true, 0.01, Normalization::none});
        for (Index v = 0; v < layout.num_views(); ++v) {
          std::vector<double> r(std::size_t(layout.view_size(v)));
          one.weigh(v, s.data() + layout.offset(v), r.data());
          for (std::size_t i = 0; i < r.size(); ++i)
            ASSERT_EQ(r[i], got.r[std::size_t(layout.offset(v)) + i]) << "view " << v;
        }
      }
      ASSERT_EQ(got.sums_f, want.sums_f);
      ASSERT_EQ(got.sums_d, want.sums_d);
      ASSERT_EQ(got.kept, want.kept);
      for (Index v = 0; v < layout.num_views(); ++v) {
        const double bound = saw.float_error_bound(v, 1.0);
        for (Index i = layout.offset(v); i < layout.offset(v) + layout.view_size(v); ++i)
          ASSERT_LE(std::abs(double(got.rf[std::size_t(i)]) - want.r[std::size_t(i)]), bound)
              << "token " << i;
      }
    }
  }
}

// The SAW sums of one set by their contracts (dispatch.hpp: Kernels::saw_double,
// saw_float), in scalar code, for bit-for-bit comparison. The kernel at offset (dr, dc)
// is SpatialWeighting's formula 1/(√(dr² + dc²) + ε), in double, rounded to float for the
// float pass.
double saw_kernel(Index dr, Index dc, double eps) {
  return 1.0 / (std::sqrt(double(dr) * double(dr) + double(dc) * double(dc)) + eps);
}
// saw_kernel at (|dr|, |dc|) for dr, dc within a grid, computed once per grid.
template <class T>
struct KernelGrid {
  Index cols;
  std::vector<T> k;
  KernelGrid(Grid g, double eps) : cols(g.cols), k(std::size_t(g.size())) {
    for (Index r = 0; r < g.rows; ++r)
      for (Index c = 0; c < g.cols; ++c) k[std::size_t(r * g.cols + c)] = T(saw_kernel(r, c, eps));
  }
  T operator()(Index dr, Index dc) const {
    return k[std::size_t((dr < 0 ? -dr : dr) * cols + (dc < 0 ? -dc : dc))];
  }
};

// The double R: raster order, each product rounded, then added (every set).
std::vector<double> double_saw_oracle(const ViewLayout& layout, const std::vector<double>& s,
                                      double eps) {
  std::vector<double> r(s.size());
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Grid g = layout.grid(v);
    const KernelGrid<double> kern(g, eps);
    const double* sv = s.data() + layout.offset(v);
    for (Index n = 0; n < g.size(); ++n) {
      double acc = 0.0;
      for (Index i = 0; i < g.size(); ++i) {
        const double p = sv[i] * kern(n / g.cols - i / g.cols, n % g.cols - i % g.cols);
        acc = acc + p;
      }
      r[std::size_t(layout.offset(v) + n)] = acc;
    }
  }
  return r;
}

// The float R as the set sums it: one-row tiles of lanes_float columns; each step
// acc + b·k fused (std::fma) on the sets with FMA, rounded twice on the baseline set. A
// grid's views go through the kernel in passes of up to 6 (SpatialWeighting); where
// tiles across x min(views of the pass, the set's group: 3 views with 16 registers, 6
// with the 32 of AVX-512 and NEON) is below 6 accumulators, raster order with row sums,
// else the paired order: row d = 0 is S[rt], rows d ≤ m = min(rt, H − 1 − rt) the pair
// S[rt − d] + S[rt + d], the rest the one row that exists; each row summed over its
// columns into a fresh sum, then added to the total, d ascending.
std::vector<float> float_saw_oracle(const ViewLayout& layout, const std::vector<float>& s,
                                    double eps, Isa isa, int lanes) {
  const bool fused = isa != Isa::baseline;
  const Index group = isa == Isa::avx512 || isa == Isa::neon ? 6 : 3;
  const auto madd = [fused](float b, float k, float acc) {
    if (fused) return std::fma(b, k, acc);
    const float p = b * k;
    return acc + p;
  };
  // Views per pass: the views of each grid in order, 6 a pass.
  std::vector<Index> pass_views(std::size_t(layout.num_views()));
  {
    std::vector<Grid> grids;
    std::vector<std::vector<Index>> members;
    for (Index v = 0; v < layout.num_views(); ++v) {
      std::size_t t = 0;
      while (t < grids.size() && grids[t] != layout.grid(v)) ++t;
      if (t == grids.size()) grids.push_back(layout.grid(v)), members.emplace_back();
      members[t].push_back(v);
    }
    for (const auto& m : members)
      for (std::size_t j = 0; j < m.size(); ++j)
        pass_views[std::size_t(m[j])] = Index(std::min<std::size_t>(m.size() - j / 6 * 6, 6));
  }
  std::vector<float> r(s.size());
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Grid g = layout.grid(v);
    const Index h = g.rows, w = g.cols, across = (w + lanes - 1) / lanes;
    const bool raster = across * std::min(pass_views[std::size_t(v)], group) < 6;
    const KernelGrid<float> kern(g, eps);
    const float* sv = s.data() + layout.offset(v);
    float* rv = r.data() + layout.offset(v);
    std::vector<float> row(static_cast<std::size_t>(w));
    for (Index rt = 0; rt < h; ++rt)
      for (Index ct = 0; ct < w; ++ct) {
        float total = 0.0f;
        if (raster) {
          for (Index rs = 0; rs < h; ++rs) {
            float acc = 0.0f;
            for (Index cs = 0; cs < w; ++cs)
              acc = madd(sv[rs * w + cs], kern(rt - rs, ct - cs), acc);
            total = total + acc;
          }
        } else {
          const Index m = std::min(rt, h - 1 - rt), rows = std::max(rt, h - 1 - rt) + 1;
          for (Index d = 0; d < rows; ++d) {
            for (Index c = 0; c < w; ++c)
              row[std::size_t(c)] = d == 0        ? sv[rt * w + c]
                                    : d <= m      ? sv[(rt - d) * w + c] + sv[(rt + d) * w + c]
                                    : rt - d >= 0 ? sv[(rt - d) * w + c]
                                                  : sv[(rt + d) * w + c];
            float acc = 0.0f;
            for (Index cs = 0; cs < w; ++cs)
              acc = madd(row[std::size_t(cs)], kern(d, ct - cs), acc);
            total = total + acc;
          }
        }
        rv[rt * w + ct] = total;
      }
  }
  return r;
}

// Every SAW path of every set against the oracles above, bit for bit, at the shapes that
// reach each branch: 1..6 views of a grid (every view group and the paired/raster guard
// of each set), grids narrower and wider than one tile and not a multiple of any tile
// (1 to 33 columns: tile edges of 4, 8 and 16 lanes), one row, one column, and mixed
// layouts with several grids. The exact recomputation too (the double bits).
TEST(Dispatch, SawSumsAreTheirOrderBitForBitAtEveryShape) {
  BFA_PLAIN_RUN_ONLY();
  std::mt19937_64 rng(4242);
  const double eps = 0.01;
  std::vector<ViewLayout> layouts;
  // Views per grid where a set's float guard or view grouping changes: 16x16 is one
  // AVX-512 tile across (raster for 1..5 views, paired for 6), two AVX2 tiles (raster
  // for 1..2); 27x27 is two AVX-512 tiles (raster for 1..2), four AVX2 tiles.
  for (Index v = 1; v <= 6; ++v) layouts.push_back(ViewLayout::uniform(v, 16, 16));
  for (Index v : {1, 2, 3, 6}) layouts.push_back(ViewLayout::uniform(v, 27, 27));
  for (Index v : {1, 4, 6}) layouts.push_back(ViewLayout::uniform(v, 9, 9));
  for (Index v : {1, 3, 5}) layouts.push_back(ViewLayout::uniform(v, 5, 17));
  for (Grid g : {Grid{1, 1}, Grid{1, 33}, Grid{13, 1}, Grid{2, 3}, Grid{8, 8}, Grid{15, 16},
                 Grid{16, 17}, Grid{11, 31}, Grid{4, 32}, Grid{7, 24}})
    layouts.push_back(ViewLayout::uniform(2, g.rows, g.cols));
  layouts.push_back(ViewLayout::uniform(7, 6, 11));  // a second pass of one view
  layouts.push_back(ViewLayout({{5, 7}, {27, 27}, {1, 13}, {5, 7}, {16, 16}, {5, 7}}));
  for (const ViewLayout& layout : layouts) {
    SCOPED_TRACE(::testing::Message() << layout.num_views() << " views, first grid "
                                      << layout.grid(0).rows << "x" << layout.grid(0).cols);
    const std::size_t n = std::size_t(layout.num_tokens());
    std::vector<float> sf(n);
    for (std::size_t i = 0; i < n; ++i)  // scores with ties and zeros, as S_intra has
      sf[i] = i % 5 == 0 ? float(rng() % 4) * 0.25f : float(rng() >> 40) * 0x1.0p-24f;
    const std::vector<double> sd(sf.begin(), sf.end());
    const std::vector<double> want_d = double_saw_oracle(layout, sd, eps);
    std::vector<Index> all(n);
    for (std::size_t i = 0; i < n; ++i) all[i] = Index(n - 1 - i);
    for (const KernelSet& isa : supported()) {
      SCOPED_TRACE(isa.name);
      ForcedSet forced(isa);
      const SpatialWeighting saw(layout, {true, eps, Normalization::none});
      std::vector<double> r(n), exact(n);
      saw.apply(sd.data(), r.data());
      saw.exact_weights(sd.data(), all.data(), Index(n), exact.data());
      for (std::size_t i = 0; i < n; ++i) {
        ASSERT_EQ(bits(r[i]), bits(want_d[i])) << "double, token " << i;
        ASSERT_EQ(bits(exact[i]), bits(want_d[n - 1 - i])) << "exact, token " << n - 1 - i;
      }
      const std::vector<float> want_f =
          float_saw_oracle(layout, sf, eps, isa.isa, detail::kernels().lanes_float);
      std::vector<float> rf(n, -1.0f);
      saw.weigh_float(sf.data(), rf.data());
      for (std::size_t i = 0; i < n; ++i)
        ASSERT_EQ(bits(rf[i]), bits(want_f[i]))
            << "float, token " << i << ": " << rf[i] << " against " << want_f[i];
    }
  }
}

// The whole selection at the deployed shapes (pi0: 3 views of 16x16; RDT: 3 and 6 views
// of 27x27) and an odd mixed layout, every set, against the naive reference
// implementation (oracle.hpp: its own double sums, minmax normalisation, full stable sorts).
TEST(Dispatch, SelectionKeepsTheSpecIndicesAtTheDeployedShapesOnEverySet) {
  BFA_PLAIN_RUN_ONLY();
  std::mt19937_64 rng(2602);
  const std::vector<ViewLayout> layouts = {
      ViewLayout::uniform(3, 16, 16), ViewLayout::uniform(3, 27, 27),
      ViewLayout::uniform(6, 27, 27), ViewLayout({{5, 7}, {9, 9}, {1, 13}, {5, 7}, {16, 17}})};
  for (const ViewLayout& layout : layouts) {
    SCOPED_TRACE(::testing::Message() << layout.num_views() << " views");
    const std::size_t n = std::size_t(layout.num_tokens());
    std::vector<float> intra(n), inter(std::size_t(layout.num_views()));
    for (float& x : intra) x = float(rng() >> 40) * 0x1.0p-24f;
    for (float& x : inter) x = 0.2f + float(rng() % 64) / 100.0f;
    const SelectionOptions o;
    const auto want = oracle::select(layout, std::vector<double>(intra.begin(), intra.end()),
                                     std::vector<double>(inter.begin(), inter.end()),
                                     default_alpha(layout.num_views()), o.beta, true, o.saw.eps,
                                     to_string(o.saw.normalization));
    for (const KernelSet& isa : supported()) {
      SCOPED_TRACE(isa.name);
      ForcedSet forced(isa);
      Selector<float> sel(layout, o);
      const Selection got = sel.select(intra.data(), inter.data());
      ASSERT_EQ(got.kept, want.kept);
      ASSERT_EQ(got.kept_per_view, want.kept_per_view);
    }
  }
}

// Pruner<float> end to end in each head precision (fp32, and bf16 and int8 forced: the
// reduced-precision kernels of each set; rdt6 in int8 only), prune and prune_batch:
// every set gives the baseline set's rows and kept indices bit for bit (the heads' GEMMs
// are the same code on every set, GELU and the int8 sums give the same bits, the
// selection the same indices).
TEST(Dispatch, PrunerGivesTheBaselineRowsOnEverySetInEveryPrecision) {
  BFA_PLAIN_RUN_ONLY();
  std::mt19937_64 rng(1402);
  const Index D = 44, B = 2;  // D: no multiple of the int8 depth step or of any lane count
  const std::vector<ViewLayout> layouts = {ViewLayout::uniform(3, 16, 16),
                                           ViewLayout::uniform(6, 27, 27),
                                           ViewLayout({{5, 7}, {9, 9}, {1, 13}})};
  for (const ViewLayout& layout : layouts) {
    const Index N = layout.num_tokens();
    const auto heads =
        Heads<float>::random(D, layout.num_views(), D, {24}, {10}, Activation::gelu, rng());
    const RowMatrixXf t = RowMatrixXf::Random(B * N, D);
    for (HeadPrecision precision :
         {HeadPrecision::fp32, HeadPrecision::bf16, HeadPrecision::int8}) {
      if (N > 2000 && precision != HeadPrecision::int8) continue;  // rdt6: int8 only
      SCOPED_TRACE(::testing::Message()
                   << layout.num_views() << " views, " << to_string(precision));
      PrunerOptions opt;
      opt.head_precision = precision;
      opt.force_head_precision = true;
      opt.max_batch = B;
      const auto run = [&](std::vector<std::vector<Index>>& kept, RowMatrixXf& single,
                           RowMatrixXf& batch) {
        Pruner<float> pruner(heads, layout, opt);
        const Index K = pruner.output_size();
        single.resize(B * K, D);
        batch.resize(B * K, D);
        kept.clear();
        for (Index b = 0; b < B; ++b) {
          RowMatrixXf o(K, D);
          kept.push_back(
              pruner.prune(TokenMap<float>(t.row(b * N).data(), N, D), mutable_token_map(o)).kept);
          single.middleRows(b * K, K) = o;
        }
        pruner.prune_batch(B, token_map(t), mutable_token_map(batch));
        for (Index b = 0; b < B; ++b) EXPECT_EQ(pruner.selection(b).kept, kept[std::size_t(b)]);
      };
      std::vector<std::vector<Index>> want_kept, got_kept;
      RowMatrixXf want_single, want_batch, got_single, got_batch;
      {
        ForcedSet forced(kBaseline);
        run(want_kept, want_single, want_batch);
      }
      ASSERT_EQ(want_single, want_batch);
      for (const KernelSet& isa : supported()) {
        SCOPED_TRACE(isa.name);
        ForcedSet forced(isa);
        run(got_kept, got_single, got_batch);
        if (precision == HeadPrecision::bf16 && detail::quant_kernels().gemm_bf16 != nullptr) {
          // The vdpbf16ps kernel sums in its own order (docs/performance.md), so its bits
          // are not the rounded-operand path's: a kept token may change at a near-tie.
          // tests/precision_test.cpp checks it against its own bound.
          ASSERT_EQ(got_kept.size(), want_kept.size());
          for (std::size_t b = 0; b < got_kept.size(); ++b) {
            ASSERT_EQ(got_kept[b].size(), want_kept[b].size());
            EXPECT_LE(oracle::kept_differing(want_kept[b], got_kept[b]), 1);
          }
          ASSERT_TRUE(got_single.rows() == want_single.rows());
          continue;
        }
        ASSERT_EQ(got_kept, want_kept);
        ASSERT_TRUE(got_single == want_single);
        ASSERT_TRUE(got_batch == want_batch);
      }
    }
  }
}

TEST(Dispatch, KthLargestIsTheSameOnEverySet) {
  std::mt19937_64 rng(7);
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    for (int trial = 0; trial < 50; ++trial) {
      const Index n = 65 + Index(rng() % 3000);
      std::vector<double> keys(static_cast<std::size_t>(n));
      for (double& x : keys) x = double(rng() % (trial % 2 ? 7 : 100000));
      std::vector<double> sorted = keys;
      std::sort(sorted.begin(), sorted.end(), std::greater<double>());
      std::vector<double> a(keys.size() + 8), b(a.size()), c(a.size());
      const Index k = 1 + Index(rng() % std::uint64_t(n));
      std::copy(keys.begin(), keys.end(), a.begin());
      ASSERT_EQ(detail::kth_largest(a.data(), n, k, b.data(), c.data()),
                sorted[std::size_t(k - 1)]);
      std::vector<double> kept(a.size());  // read in place, left as it is
      std::copy(keys.begin(), keys.end(), kept.begin());
      ASSERT_EQ(detail::kth_largest_of(detail::kernels(), kept.data(), n, k, a.data(), b.data(),
                                       c.data()),
                sorted[std::size_t(k - 1)]);
      ASSERT_TRUE(std::equal(keys.begin(), keys.end(), kept.begin()));
    }
  }
}

TEST(Dispatch, GeluIsTheSameOnEverySetAndCloseToTheDefinition) {
  // Lengths with vector bodies and scalar tails; values over the clamp of erf (|x/√2| > 4),
  // zeros and tiny ones.
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<float> wide(-12.0f, 12.0f);
  std::vector<float> x(1037);
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = i % 97 == 0 ? 0.0f : wide(rng);
  x[5] = 1e-30f;
  x[6] = -0.0f;
  std::vector<float> want = x;
  {
    ForcedSet forced(kBaseline);
    detail::kernels().gelu_float(want.data(), Index(want.size()));
  }
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double d = double(x[i]);
    ASSERT_NEAR(double(want[i]), 0.5 * d * (1.0 + std::erf(d * M_SQRT1_2)),
                2e-6 * (1.0 + std::abs(d)))
        << "x " << x[i];
  }
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    for (std::size_t n : {std::size_t(1), std::size_t(15), std::size_t(16), x.size()}) {
      std::vector<float> got(x.begin(), x.begin() + std::ptrdiff_t(n));
      detail::kernels().gelu_float(got.data(), Index(n));
      for (std::size_t i = 0; i < n; ++i) ASSERT_EQ(got[i], want[i]) << "n " << n << " i " << i;
    }
  }
}

// The selection's linear passes (dispatch.hpp), each against its plain loop: lengths with
// and without vector tails, keys with many ties, NaN and ±inf where the pass allows them;
// outputs sized exactly as the contract says (so that ASan sees any write past them).

// Keys drawn from `distinct` values (many ties when small), or continuous for 0.
std::vector<double> tied_keys(std::mt19937_64& rng, Index n, int distinct) {
  std::vector<double> k(static_cast<std::size_t>(n));
  for (double& x : k)
    x = distinct > 0 ? double(rng() % std::uint64_t(distinct)) * 0.25 - 1.0
                     : double(rng() >> 11) * 0x1.0p-53 - 0.5;
  return k;
}

const std::vector<Index> kLengths = {0, 1, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 63, 64, 65, 256, 729};

TEST(Dispatch, RankingPassesAreThePlainLoopsOnEverySet) {
  std::mt19937_64 rng(31);
  const double inf = std::numeric_limits<double>::infinity();
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    const detail::Kernels& k = detail::kernels();
    for (Index n : kLengths)
      for (int distinct : {0, 3, 9}) {
        SCOPED_TRACE(::testing::Message() << "n " << n << " distinct " << distinct);
        const std::size_t un = std::size_t(n);
        std::vector<double> r = tied_keys(rng, n, distinct);
        // rank_keys: NaN (either sign) becomes −inf, everything else (±0, ±inf) stays.
        for (std::size_t i = 0; i < un; ++i) {
          if (i % 11 == 3) r[i] = std::numeric_limits<double>::quiet_NaN();
          if (i % 13 == 5) r[i] = -std::numeric_limits<double>::quiet_NaN();
          if (i % 17 == 7) r[i] = i % 2 ? inf : -inf;
          if (i % 19 == 2) r[i] = -0.0;
        }
        std::vector<double> key(un);
        k.rank_keys(r.data(), n, key.data());
        for (std::size_t i = 0; i < un; ++i)
          ASSERT_EQ(bits(key[i]), bits(std::isnan(r[i]) ? -inf : r[i])) << "i " << i;
        // count_greater at a key (ties), between keys and past them all.
        for (double t : {n ? key[un / 2] : 0.0, 0.1, inf, -inf}) {
          Index want = 0;
          for (double x : key) want += Index(x > t);
          ASSERT_EQ(k.count_greater(key.data(), n, t), want) << "t " << t;
        }
        // gather and scaled_keys on random positions (with repeats).
        std::vector<Index> idx(un);
        for (Index& i : idx) i = Index(rng() % std::uint64_t(std::max<Index>(n, 1)));
        if (n > 0) {
          std::vector<double> got(un);
          k.gather(key.data(), idx.data(), n, got.data());
          for (std::size_t j = 0; j < un; ++j)
            ASSERT_EQ(bits(got[j]), bits(key[std::size_t(idx[j])]));
          std::vector<double> fin = tied_keys(rng, n, distinct);
          fin[0] = std::numeric_limits<double>::quiet_NaN();
          for (double scale : {0.75, -1.5}) {
            std::vector<double> want(un);
            double want_max = 0.0;
            for (std::size_t j = 0; j < un; ++j) {
              want[j] = detail::rank_key(scale * fin[std::size_t(idx[j])]);
              want_max = std::max(want_max, std::abs(want[j]));
            }
            const double got_max = k.scaled_keys(fin.data(), idx.data(), n, scale, got.data());
            ASSERT_EQ(got_max, want_max);
            for (std::size_t j = 0; j < un; ++j)
              ASSERT_EQ(bits(got[j]), bits(want[j])) << "j " << j;
          }
        }
        // split_band and take_winners on finite keys, thresholds at a key (ties).
        std::vector<double> fk = tied_keys(rng, n, distinct);
        for (int trial = 0; trial < 4 && n > 0; ++trial) {
          const double t = fk[std::size_t(rng() % un)];
          const double w = trial == 0 ? 0.0 : 0.3 * trial;
          std::vector<double> want_key = fk, got_key = fk;
          std::vector<Index> want_band, got_band(un);
          Index want_above = 0;
          for (std::size_t i = 0; i < un; ++i) {
            const double x = want_key[i];
            if (x <= t + w && x >= t - w) want_band.push_back(Index(i));
            want_key[i] = x > t + w ? inf : (x <= t + w && x >= t - w) ? x : -inf;
            want_above += Index(want_key[i] == inf);
          }
          Index got_above = -1;
          const Index nb =
              k.split_band(got_key.data(), n, t + w, t - w, got_band.data(), &got_above);
          ASSERT_EQ(nb, Index(want_band.size()));
          ASSERT_EQ(got_above, want_above);
          got_band.resize(std::size_t(nb));
          ASSERT_EQ(got_band, want_band);
          for (std::size_t i = 0; i < un; ++i) ASSERT_EQ(bits(got_key[i]), bits(want_key[i]));
          Index equal = 0;
          for (double x : fk) equal += Index(x == t);
          for (Index equal_left : {Index(0), Index(1), equal / 2, equal, equal + 3}) {
            const Index base = Index(rng() % 1000);
            std::vector<Index> want, got(un);
            Index left = equal_left;
            for (std::size_t i = 0; i < un; ++i)
              if (fk[i] > t || (fk[i] == t && left-- > 0)) want.push_back(base + Index(i));
            const Index c = k.take_winners(fk.data(), n, t, equal_left, base, got.data());
            ASSERT_EQ(c, Index(want.size())) << "equal_left " << equal_left;
            got.resize(std::size_t(c));
            ASSERT_EQ(got, want) << "equal_left " << equal_left;
          }
        }
      }
  }
}

TEST(Dispatch, RankingPassesOnHandWorkedCases) {
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    const detail::Kernels& k = detail::kernels();
    // Ties at the threshold: the first two equal keys win, after every greater one.
    const std::vector<double> key = {3, 1, 3, 2, 3, 4, 3, 0, 3};
    std::vector<Index> out(key.size());
    ASSERT_EQ(k.take_winners(key.data(), 9, 3.0, 2, 10, out.data()), 3);
    EXPECT_EQ(std::vector<Index>(out.begin(), out.begin() + 3), (std::vector<Index>{10, 12, 15}));
    ASSERT_EQ(k.take_winners(key.data(), 9, 3.0, 0, 0, out.data()), 1);
    EXPECT_EQ(out[0], 5);
    EXPECT_EQ(k.count_greater(key.data(), 9, 2.0), 6);
    // The band [1, 3]: 4 above it, 0 below it.
    std::vector<double> b = key;
    std::vector<Index> band(b.size());
    Index above = 0;
    ASSERT_EQ(k.split_band(b.data(), 9, 3.0, 1.0, band.data(), &above), 7);
    EXPECT_EQ(above, 1);
    EXPECT_EQ(std::vector<Index>(band.begin(), band.begin() + 7),
              (std::vector<Index>{0, 1, 2, 3, 4, 6, 8}));
    const double inf = std::numeric_limits<double>::infinity();
    EXPECT_EQ(b, (std::vector<double>{3, 1, 3, 2, 3, inf, 3, -inf, 3}));
    // Extremes of a float row: at or beyond either bound.
    const std::vector<float> x = {0.5f, 1.0f, -1.0f, 0.25f, 2.0f, 0.0f, -0.5f};
    std::vector<Index> ext(x.size() + 1);
    ASSERT_EQ(k.outside(x.data(), 7, 1.0, -0.5, 100, ext.data()), 4);
    EXPECT_EQ(std::vector<Index>(ext.begin(), ext.begin() + 4),
              (std::vector<Index>{101, 102, 104, 106}));
    double mn = 0, mx = 0;
    std::vector<double> r(x.size());
    k.widen_range(x.data(), 7, r.data(), &mn, &mx);
    EXPECT_EQ(mn, -1.0);
    EXPECT_EQ(mx, 2.0);
    EXPECT_EQ(k.abs_max_float(x.data(), 7), 2.0);
    std::vector<double> y = {1.0, 2.0, 4.0};
    k.shift_divide(y.data(), 3, 1.0, 2.0, true);
    EXPECT_EQ(y, (std::vector<double>{0.0, 0.5, 1.5}));
  }
}

TEST(Dispatch, ConversionPassesAreThePlainLoopsOnEverySet) {
  std::mt19937_64 rng(37);
  std::uniform_real_distribution<double> wide(-3.0, 3.0);
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    const detail::Kernels& k = detail::kernels();
    for (Index n : kLengths) {
      SCOPED_TRACE(::testing::Message() << "n " << n);
      const std::size_t un = std::size_t(n);
      // Doubles that round to float (and subnormal floats, −0), floats with ties.
      std::vector<double> d(un);
      for (std::size_t i = 0; i < un; ++i)
        d[i] = i % 7 == 1   ? 1e-42 * wide(rng)
               : i % 9 == 4 ? -0.0
                            : std::ldexp(wide(rng), int(rng() % 40) - 20);
      std::vector<float> f(un), got_f(un);
      for (std::size_t i = 0; i < un; ++i) f[i] = float(std::round(wide(rng) * 4.0) / 4.0);
      k.narrow(d.data(), n, got_f.data());
      for (std::size_t i = 0; i < un; ++i)
        ASSERT_EQ(bits(got_f[i]), bits(float(d[i]))) << "i " << i;
      std::vector<double> s(un);
      ASSERT_TRUE(k.widen_finite(f.data(), n, s.data()));
      for (std::size_t i = 0; i < un; ++i) ASSERT_EQ(bits(s[i]), bits(double(f[i])));
      for (float bad :
           {std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
            std::numeric_limits<float>::quiet_NaN()})
        for (std::size_t at : {std::size_t(0), un / 2, un - 1}) {
          if (n == 0) break;
          std::vector<float> g = f;
          g[at] = bad;
          EXPECT_FALSE(k.widen_finite(g.data(), n, s.data())) << "at " << at;
        }
      if (n == 0) continue;
      double want_abs = 0.0, want_lo = double(f[0]), want_hi = double(f[0]);
      for (float x : f) {
        want_abs = std::max(want_abs, std::abs(double(x)));
        want_lo = std::min(want_lo, double(x));
        want_hi = std::max(want_hi, double(x));
      }
      EXPECT_EQ(k.abs_max_float(f.data(), n), want_abs);
      double lo = 0, hi = 0;
      std::vector<double> r(un);
      k.widen_range(f.data(), n, r.data(), &lo, &hi);
      EXPECT_EQ(lo, want_lo);
      EXPECT_EQ(hi, want_hi);
      for (std::size_t i = 0; i < un; ++i) ASSERT_EQ(bits(r[i]), bits(double(f[i])));
      // outside: bounds at a value (ties), and the normalisations' divisions.
      const double top = double(f[rng() % un]), bottom = top - 1.0;
      std::vector<Index> want_ext, got_ext(un + 1);
      for (std::size_t i = 0; i < un; ++i)
        if (double(f[i]) >= top || double(f[i]) <= bottom) want_ext.push_back(Index(i) + 7);
      const Index c = k.outside(f.data(), n, top, bottom, 7, got_ext.data());
      got_ext.resize(std::size_t(c));
      ASSERT_EQ(got_ext, want_ext);
      for (bool subtract : {true, false}) {
        std::vector<double> got = d, want = d;
        const double mn = -0.75, range = 3.1;
        for (double& x : want) x = subtract ? (x - mn) / range : x / range;
        k.shift_divide(got.data(), n, mn, range, subtract);
        for (std::size_t i = 0; i < un; ++i) ASSERT_EQ(bits(got[i]), bits(want[i])) << "i " << i;
      }
    }
  }
}

// The whole selection on tied scores (a few distinct S_intra values, so the SAW sums and
// their normalised values tie as well), every set. Without SAW against the naive reference
// implementation (no sum, so no rounding to differ in); with SAW against Selector<double>
// on the baseline set, whose double sums are the contract's (the float pass must give
// its indices bit for bit, ties included).
TEST(Dispatch, TiedScoresKeepTheSameIndicesOnEverySet) {
  std::mt19937_64 rng(41);
  const std::vector<ViewLayout> layouts = {ViewLayout::uniform(3, 16, 16),
                                           ViewLayout({{5, 7}, {9, 9}, {1, 13}})};
  for (const ViewLayout& layout : layouts)
    for (int distinct : {1, 2, 5}) {
      SCOPED_TRACE(::testing::Message() << "distinct " << distinct);
      std::vector<float> intra(std::size_t(layout.num_tokens()));
      for (float& x : intra) x = float(rng() % std::uint64_t(distinct)) * 0.25f;
      const std::vector<float> inter = {0.5f, 0.5f, 0.25f};
      const std::vector<double> intra_d(intra.begin(), intra.end()),
          inter_d(inter.begin(), inter.end());
      SelectionOptions with_saw, without;
      without.saw.enabled = false;
      const auto want_plain = oracle::select(
          layout, intra_d, inter_d, default_alpha(layout.num_views()), without.beta, false);
      std::vector<Index> want_saw;
      {
        ForcedSet forced(kBaseline);
        Selector<double> ref(layout, with_saw);
        want_saw = ref.select(intra_d.data(), inter_d.data()).kept;
      }
      for (const KernelSet& isa : supported()) {
        SCOPED_TRACE(isa.name);
        ForcedSet forced(isa);
        Selector<float> plain(layout, without), refined(layout, with_saw);
        const Selection got = plain.select(intra.data(), inter.data());
        ASSERT_EQ(got.kept, want_plain.kept);
        ASSERT_EQ(got.kept_per_view, want_plain.kept_per_view);
        ASSERT_EQ(refined.select(intra.data(), inter.data()).kept, want_saw);
        Selector<double> ref(layout, with_saw);
        ASSERT_EQ(ref.select(intra_d.data(), inter_d.data()).kept, want_saw);
      }
    }
}

// ---- Answers recorded on x86-64, checked on every set of every architecture ----
// tests/data/recorded_answers.txt holds what the baseline set gave on x86-64 for seeded
// inputs: the kept indices of Selector<float> and Selector<double> at the deployed shapes
// (pi0: 3 views of 16x16; RDT: 3 and 6 of 27x27), a mixed layout and tied scores, and
// 64-bit hashes of the bits of the double R, of Selector<double>'s refined scores, of the
// baseline set's float pass, of GELU and of the int8 quantisation and product. Every set
// (and every int8 extension kernel) must give them again: the kernels of AArch64 the
// indices and bits of x86-64's. The inputs come from std::mt19937_64's raw output, which
// the standard fixes, through exact or correctly rounded operations only, so they are the
// same everywhere. BFA_RECORD_ANSWERS=FILE writes the file instead (after a deliberate
// change of the contract, from the baseline set on x86-64).

// FNV-1a over the values' bits, least significant byte first (the same on either byte
// order).
template <class T>
std::string hash_of(const std::vector<T>& v) {
  using U = std::conditional_t<sizeof(T) == 8, std::uint64_t,
                               std::conditional_t<sizeof(T) == 4, std::uint32_t, std::uint8_t>>;
  static_assert(sizeof(U) == sizeof(T));
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (const T& x : v) {
    U u;
    std::memcpy(&u, &x, sizeof u);
    for (std::size_t b = 0; b < sizeof u; ++b)
      h = (h ^ ((std::uint64_t(u) >> (8 * b)) & 0xff)) * 0x100000001b3ull;
  }
  std::ostringstream o;
  o << std::hex << h;
  return o.str();
}
template <class T>
std::string list_of(const std::vector<T>& v) {
  std::ostringstream o;
  for (std::size_t i = 0; i < v.size(); ++i) o << (i ? " " : "") << v[i];
  return o.str();
}
// A float in [lo, lo + width) from 24 random bits (exact: the bits are a multiple of 2^-24).
float recorded_float(std::mt19937_64& rng, float lo, float width) {
  return lo + width * (float(rng() >> 40) * 0x1.0p-24f);
}

struct RecordedCase {
  const char* name;
  ViewLayout layout;
  int distinct;  // 0: continuous scores; else that many distinct values (ties)
};

// Every recorded answer of the active set, by key (see the file's comment).
std::map<std::string, std::string> answers_of_active_set() {
  std::map<std::string, std::string> out;
  std::mt19937_64 rng(3003);
  const std::vector<RecordedCase> cases = {
      {"pi0", ViewLayout::uniform(3, 16, 16), 0},
      {"rdt3", ViewLayout::uniform(3, 27, 27), 0},
      {"rdt6", ViewLayout::uniform(6, 27, 27), 0},
      {"mixed", ViewLayout({{5, 7}, {9, 9}, {1, 13}, {5, 7}, {16, 17}}), 0},
      {"pi0_ties", ViewLayout::uniform(3, 16, 16), 3}};
  for (const RecordedCase& c : cases) {
    const std::size_t n = std::size_t(c.layout.num_tokens());
    std::vector<float> intra(n), inter(std::size_t(c.layout.num_views()));
    for (float& x : intra)
      x = c.distinct > 0 ? float(rng() % std::uint64_t(c.distinct)) * 0.25f
                         : recorded_float(rng, 0.0f, 1.0f);
    for (float& x : inter) x = 0.2f + float(rng() % 64) / 100.0f;
    const std::vector<double> intra_d(intra.begin(), intra.end()),
        inter_d(inter.begin(), inter.end());
    const std::string key(c.name);
    Selector<float> sf(c.layout, SelectionOptions{});
    out["kept." + key + ".float"] = list_of(sf.select(intra.data(), inter.data()).kept);
    Selector<double> sd(c.layout, SelectionOptions{});
    const BasicSelection<double> d = sd.select(intra_d.data(), inter_d.data());
    out["kept." + key + ".double"] = list_of(d.kept);
    out["refined." + key + ".double"] = hash_of(d.refined);
    const SpatialWeighting saw(c.layout, {true, 0.01, Normalization::none});
    std::vector<double> r(n);
    saw.apply(intra_d.data(), r.data());
    out["saw." + key + ".double"] = hash_of(r);
    std::vector<float> rf(n);
    saw.weigh_float(intra.data(), rf.data());
    out["saw." + key + ".float_baseline"] = hash_of(rf);  // compared on the baseline set only
  }
  std::vector<float> g(1031);
  for (float& x : g) x = recorded_float(rng, -8.0f, 16.0f);
  detail::kernels().gelu_float(g.data(), Index(g.size()));
  out["gelu"] = hash_of(g);
  return out;
}

// The int8 answers of one head-kernel table: the quantised activations and their scales,
// and the product (on its own packing; the packing itself is the library's, one code).
std::map<std::string, std::string> int8_answers(const detail::QuantKernels& k) {
  std::mt19937_64 rng(3004);
  const Index out = 83, in = 203, rows = 37;
  std::vector<float> w(std::size_t(out * in)), x(std::size_t(rows * in)),
      y(std::size_t(rows * out));
  for (float& v : w) v = recorded_float(rng, -1.0f, 2.0f);
  for (float& v : x) v = recorded_float(rng, -3.0f, 6.0f);
  for (float& v : y) v = recorded_float(rng, -1.0f, 2.0f);
  const Index po = (out + 15) / 16 * 16;
  std::vector<std::int8_t, Eigen::aligned_allocator<std::int8_t>> packed(
      std::size_t(detail::packed_int8_bytes(out, in)));
  std::vector<std::int32_t> comp(static_cast<std::size_t>(po));
  std::vector<float> scale(static_cast<std::size_t>(po));
  const detail::PackedInt8 p =
      detail::pack_int8(w.data(), out, in, packed.data(), comp.data(), scale.data(), k.int8_panel);
  std::vector<std::uint8_t> a(static_cast<std::size_t>(rows * p.padded_in));
  std::vector<float> as(static_cast<std::size_t>(rows));
  k.quantize_rows(x.data(), in, rows, in, p.padded_in, a.data(), as.data());
  k.gemm_int8(a.data(), rows, as.data(), p, y.data(), out);
  return {
      {"int8.quantized", hash_of(a)}, {"int8.scales", hash_of(as)}, {"int8.product", hash_of(y)}};
}

std::string recorded_answers_path() {
  return std::string(BFA_TEST_DATA_DIR) + "/recorded_answers.txt";
}

TEST(Dispatch, EverySetGivesTheAnswersRecordedOnX86) {
  BFA_PLAIN_RUN_ONLY();
  if (const char* path = std::getenv("BFA_RECORD_ANSWERS")) {
    ForcedSet forced(kBaseline);
    std::map<std::string, std::string> all = answers_of_active_set();
    for (const auto& [key, value] : int8_answers(detail::quant_kernels())) all[key] = value;
    std::ofstream f(path);
    f << "# The baseline set's answers on x86-64 for the seeded inputs of tests/dispatch_test.cpp\n"
         "# (Dispatch.EverySetGivesTheAnswersRecordedOnX86): kept indices, and FNV-1a hashes of\n"
         "# bits. Every kernel set of every architecture must give them.\n";
    for (const auto& [key, value] : all) f << key << " " << value << "\n";
    ASSERT_TRUE(f.good()) << path;
    GTEST_SKIP() << "recorded to " << path;
  }
  std::map<std::string, std::string> want;
  {
    std::ifstream f(recorded_answers_path());
    ASSERT_TRUE(f.good()) << recorded_answers_path();
    for (std::string line; std::getline(f, line);) {
      if (line.empty() || line[0] == '#') continue;
      const std::size_t sp = line.find(' ');
      want[line.substr(0, sp)] = sp == std::string::npos ? "" : line.substr(sp + 1);
    }
  }
  ASSERT_EQ(want.count("kept.rdt6.float"), 1u);
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    ForcedSet forced(isa);
    std::size_t compared = 0;
    for (const auto& [key, value] : answers_of_active_set()) {
      const bool baseline_only = key.find("float_baseline") != std::string::npos;
      if (baseline_only && isa.isa != Isa::baseline) continue;
      ASSERT_EQ(want.count(key), 1u) << key;
      EXPECT_EQ(value, want[key]) << key;
      ++compared;
    }
    std::size_t recorded = 0;  // every recorded answer is compared
    for (const auto& [key, value] : want)
      recorded += key.rfind("int8.", 0) != 0 &&
                  (isa.isa == Isa::baseline || key.find("float_baseline") == std::string::npos);
    EXPECT_EQ(compared, recorded);
    // The set's own int8 kernels, and the extension kernels laid over them where this CPU
    // has them (AVX-512 VNNI, AArch64 sdot).
    std::vector<detail::QuantKernels> tables = {detail::quant_kernels()};
    if (isa.kernels == nullptr) {
      tables.push_back(detail::plain_quant_kernels(isa.isa));
      for (const detail::QuantKernels* ext :
           {detail::vnni_int8_kernels(), detail::dotprod_int8_kernels()})
        if (ext != nullptr && ext->isa == isa.isa)
          tables.push_back(detail::extend_quant_kernels(tables.back(), *ext));
    }
    for (const detail::QuantKernels& k : tables) {
      SCOPED_TRACE(k.int8_kernel != nullptr ? k.int8_kernel : "?");
      for (const auto& [key, value] : int8_answers(k)) EXPECT_EQ(value, want[key]) << key;
    }
  }
}

TEST(Dispatch, TheForcedSetIsTheActiveOneAndUnknownSetsAreRefused) {
  const detail::Kernels* const before = &detail::kernels();
  const detail::QuantKernels* const before_quant = &detail::quant_kernels();
  for (const KernelSet& isa : supported()) {
    SCOPED_TRACE(isa.name);
    {
      ForcedSet forced(isa);
      EXPECT_EQ(active_isa(), isa.isa);
      EXPECT_EQ(detail::kernels().isa, isa.isa);
      EXPECT_EQ(detail::quant_kernels().isa, isa.isa);
      if (isa.kernels != nullptr) {  // an emulated set: its own tables, both of them
        EXPECT_EQ(&detail::kernels(), isa.kernels);
        EXPECT_EQ(&detail::quant_kernels(), isa.quant);
      } else {
        EXPECT_EQ(detail::used_quant_kernels(), nullptr);
      }
    }
    EXPECT_EQ(&detail::kernels(), before);  // and the ones before are back
    EXPECT_EQ(&detail::quant_kernels(), before_quant);
  }
  EXPECT_TRUE(isa_supported(Isa::baseline));
  if (!isa_supported(Isa::avx512)) {
    EXPECT_THROW(set_isa(Isa::avx512), InvalidArgument);
  }
  // The sets of the other architecture are refused, and every AArch64 CPU has NEON.
#if defined(__aarch64__)
  EXPECT_EQ(detected_isa(), Isa::neon);
  EXPECT_FALSE(isa_supported(Isa::avx2));
  EXPECT_THROW(set_isa(Isa::avx2), InvalidArgument);
#else
  EXPECT_FALSE(isa_supported(Isa::neon));
  EXPECT_THROW(set_isa(Isa::neon), InvalidArgument);
#endif
  EXPECT_STREQ(to_string(Isa::avx2), "avx2");
  EXPECT_STREQ(to_string(Isa::neon), "neon");
  const char* env = std::getenv("BFA_ISA");
  if (const char* emulated = testing::emulated_set_requested()) {  // the whole run emulated
    const std::vector<KernelSet> sets = testing::emulated_kernel_sets();
    const auto set = std::find_if(sets.begin(), sets.end(), [&](const KernelSet& k) {
      return std::strcmp(k.name, emulated) == 0;
    });
    ASSERT_NE(set, sets.end()) << emulated;
    EXPECT_EQ(&detail::kernels(), set->kernels);
    EXPECT_EQ(&detail::quant_kernels(), set->quant);
    EXPECT_EQ(active_isa(), Isa::avx512);
  } else if (env == nullptr || *env == '\0') {  // empty: unset, as the library reads it
    EXPECT_EQ(active_isa(), detected_isa());
  } else {
    EXPECT_STREQ(to_string(active_isa()), env);
  }
}

}  // namespace
}  // namespace bfa
