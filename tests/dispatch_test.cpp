// The run-time kernel sets (include/bfa/detail/dispatch.hpp): every set this machine runs
// gives the baseline set's bits for the double SAW, the exact recomputation and the row
// sums, the same k-th largest, a float pass within its bound, and the same kept indices.
// The rest of the suite runs once per set as well (ctest's baseline.* and avx2.* copies,
// BFA_ISA set; the plain run takes the best set).
#include "bfa/detail/dispatch.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>
#include <vector>

#include "bfa/heads.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "isa_environment.hpp"
#include "oracle.hpp"

namespace bfa {
namespace {

std::vector<Isa> supported() {
  std::vector<Isa> out;
  for (Isa isa : {Isa::baseline, Isa::avx2, Isa::avx512})
    if (isa_supported(isa)) out.push_back(isa);
  return out;
}

// Restores the set the environment chose when a test ends.
struct ForcedIsa {
  Isa before = active_isa();
  explicit ForcedIsa(Isa isa) { set_isa(isa); }
  ~ForcedIsa() { set_isa(before); }
};

struct PathResult {
  std::vector<double> r;       // apply with normalisation none
  std::vector<double> exact;   // exact_weights of every token
  std::vector<float> rf;       // weigh_float
  std::vector<float> sums_f;   // add_rows in float
  std::vector<double> sums_d;  // and double
  std::vector<Index> kept;     // Selector<float> on the same scores
};

PathResult run_path(Isa isa, const ViewLayout& layout, const std::vector<double>& s,
                    const RowMatrixXf& rows) {
  ForcedIsa forced(isa);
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
  const std::vector<ViewLayout> layouts = {ViewLayout::uniform(3, 16, 16),
                                           ViewLayout::uniform(3, 27, 27),
                                           ViewLayout({{5, 7}, {27, 27}, {1, 13}, {5, 7}})};
  for (const ViewLayout& layout : layouts) {
    const auto s = oracle::uniform(rng, std::size_t(layout.num_tokens()));
    const RowMatrixXf rows = RowMatrixXf::Random(203, 1152 + 13);
    const PathResult want = run_path(Isa::baseline, layout, s, rows);
    const SpatialWeighting saw(layout, {true, 0.01, Normalization::none});
    for (Isa isa : supported()) {
      SCOPED_TRACE(to_string(isa));
      const PathResult got = run_path(isa, layout, s, rows);
      for (std::size_t i = 0; i < s.size(); ++i) {
        ASSERT_EQ(got.r[i], want.r[i]) << "token " << i;  // bit for bit (== on finite values)
        ASSERT_EQ(got.exact[i], want.r[s.size() - 1 - i]) << "token " << s.size() - 1 - i;
      }
      ASSERT_EQ(got.exact, want.exact);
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

TEST(Dispatch, KthLargestIsTheSameOnEverySet) {
  std::mt19937_64 rng(7);
  for (Isa isa : supported()) {
    SCOPED_TRACE(to_string(isa));
    ForcedIsa forced(isa);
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
    ForcedIsa forced(Isa::baseline);
    detail::kernels().gelu_float(want.data(), Index(want.size()));
  }
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double d = double(x[i]);
    ASSERT_NEAR(double(want[i]), 0.5 * d * (1.0 + std::erf(d * M_SQRT1_2)),
                2e-6 * (1.0 + std::abs(d)))
        << "x " << x[i];
  }
  for (Isa isa : supported()) {
    SCOPED_TRACE(to_string(isa));
    ForcedIsa forced(isa);
    for (std::size_t n : {std::size_t(1), std::size_t(15), std::size_t(16), x.size()}) {
      std::vector<float> got(x.begin(), x.begin() + std::ptrdiff_t(n));
      detail::kernels().gelu_float(got.data(), Index(n));
      for (std::size_t i = 0; i < n; ++i) ASSERT_EQ(got[i], want[i]) << "n " << n << " i " << i;
    }
  }
}

TEST(Dispatch, TheForcedSetIsTheActiveOneAndUnknownSetsAreRefused) {
  for (Isa isa : supported()) {
    ForcedIsa forced(isa);
    EXPECT_EQ(active_isa(), isa);
    EXPECT_EQ(detail::kernels().isa, isa);
  }
  EXPECT_TRUE(isa_supported(Isa::baseline));
  if (!isa_supported(Isa::avx512)) {
    EXPECT_THROW(set_isa(Isa::avx512), InvalidArgument);
  }
  EXPECT_STREQ(to_string(Isa::avx2), "avx2");
  const char* env = std::getenv("BFA_ISA");
  if (env == nullptr || *env == '\0') {  // empty: unset, as the library reads it
    EXPECT_EQ(active_isa(), detected_isa());
  } else {
    EXPECT_STREQ(to_string(active_isa()), env);
  }
}

}  // namespace
}  // namespace bfa
