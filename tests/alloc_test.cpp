// Proves that Pruner::prune and Pruner::prune_batch do not touch the heap after
// configuration, at the pi0 shape (3 views x 16x16, D = 1152, hidden 256), where Eigen's
// own product would allocate its packing buffers.
//
// Counting: tests/alloc_counter.hpp. ctest runs it once per kernel set (BFA_ISA) and
// the GEMM is the build's backend (OpenBLAS by default when found, else Eigen's kernel).

#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <vector>

#include "alloc_counter.hpp"
#include "bfa/detail/quant.hpp"
#include "bfa/pruner.hpp"
#include "isa_environment.hpp"

namespace bfa {
namespace {

using testing::allocations_in;

float* volatile planted_sink = nullptr;  // keeps the planted allocation observable

TEST(Allocations, CounterSeesAPlantedAllocation) {
  // The proof below is only as good as the counter: a planted allocation must show.
  const long n = allocations_in([] {
    std::vector<float> planted(1000);
    planted_sink = planted.data();
  });
  EXPECT_GE(n, 1);
}

TEST(Allocations, PruneDoesNotAllocateAfterConfiguration) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  const Index D = 1152;
  Pruner<float> pruner(Heads<float>::random(D, 3, D, {256}, {64}, Activation::gelu, 1), layout);
  RowMatrixXf tokens = RowMatrixXf::Random(layout.num_tokens(), D);
  RowMatrixXf out(pruner.output_size(), D);
  RowMatrixXd pos = RowMatrixXd::Random(layout.num_tokens(), 4), pos_out(pruner.output_size(), 4);
  RowMatrixX<Eigen::bfloat16> bf = tokens.cast<Eigen::bfloat16>();
  RowMatrixX<Eigen::bfloat16> bf_out(pruner.output_size(), D);
  EXPECT_EQ(allocations_in([&] {
              for (int i = 0; i < 3; ++i)
                pruner.prune(token_map(tokens), mutable_token_map(out),
                             {SideArray(token_map(pos), mutable_token_map(pos_out))});
            }),
            0);
  EXPECT_EQ(allocations_in([&] { pruner.prune(token_map(bf), mutable_token_map(bf_out)); }), 0);
}

TEST(Allocations, ReducedPrecisionPruneDoesNotAllocate) {
  // bf16 and int8 heads (their converted weights and scratch are made at configuration),
  // single observations and a batch on two threads, float and bfloat16 tokens. A smaller
  // grid than above (the baseline set's int8 code is plain integer code), D as at pi0.
  const ViewLayout layout = ViewLayout::uniform(3, 8, 8);
  const Index D = 1152, B = 2;
  const auto heads = Heads<float>::random(D, 3, D, {256}, {64}, Activation::gelu, 3);
  RowMatrixXf tokens = RowMatrixXf::Random(B * layout.num_tokens(), D);
  RowMatrixX<Eigen::bfloat16> bf = tokens.topRows(layout.num_tokens()).cast<Eigen::bfloat16>();
  // rescore_fraction 0.25: the cut tokens re-scored by the fp32 head (its rows' scratch
  // sized at configuration) and a second selection; 0: the reduced precision alone.
  for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8})
    for (double rescore : {0.0, 0.25}) {
      PrunerOptions o;
      o.max_batch = B;
      o.threads = 2;
      o.head_precision = p;
      o.force_head_precision = true;  // the reduced arithmetic on every set
      o.rescore_fraction = rescore;
      Pruner<float> pruner(heads, layout, o);
      ASSERT_EQ(pruner.head_precision(), p);
      RowMatrixXf out(B * pruner.output_size(), D);
      RowMatrixX<Eigen::bfloat16> bf_out(pruner.output_size(), D);
      pruner.prune_batch(B, token_map(tokens), mutable_token_map(out));  // workers are up
      const TokenMap<float> one(tokens.data(), layout.num_tokens(), D, D);
      const MutableTokenMap<float> one_out(out.data(), pruner.output_size(), D, D);
      EXPECT_EQ(allocations_in([&] {
                  for (int i = 0; i < 3; ++i) pruner.prune(one, one_out);
                }),
                0)
          << to_string(p) << " rescore " << rescore;
      EXPECT_EQ(allocations_in([&] { pruner.prune(token_map(bf), mutable_token_map(bf_out)); }), 0)
          << to_string(p) << " rescore " << rescore;
      EXPECT_EQ(
          allocations_in([&] { pruner.prune_batch(B, token_map(tokens), mutable_token_map(out)); }),
          0)
          << to_string(p) << " rescore " << rescore;
    }
}

#if BFA_TEST_AVX512EMU
// The AVX-512 VNNI int8 and BF16 kernels, emulated (the avx512xemu set,
// isa_environment.hpp): their packed weights and the bf16 activations' scratch are made at
// configuration, their partial sums live on the stack. (Where the CPU has the
// instructions, the test above runs its own kernels on the AVX-512 set.)
TEST(Allocations, ExtensionKernelsDoNotAllocate) {
  if (!isa_supported(Isa::avx2)) GTEST_SKIP() << "the emulated kernels need AVX2";
  const std::vector<testing::KernelSet> sets = testing::emulated_kernel_sets();
  const auto set = std::find_if(sets.begin(), sets.end(), [](const testing::KernelSet& k) {
    return std::strcmp(k.name, "avx512xemu") == 0;
  });
  ASSERT_NE(set, sets.end());
  const testing::ForcedSet forced(*set);
  ASSERT_NE(detail::quant_kernels().gemm_bf16, nullptr);
  const ViewLayout layout = ViewLayout::uniform(2, 6, 6);
  const Index D = 136, B = 2;
  const auto heads = Heads<float>::random(D, 2, D, {70}, {20}, Activation::gelu, 5);
  RowMatrixXf tokens = RowMatrixXf::Random(B * layout.num_tokens(), D);
  for (HeadPrecision p : {HeadPrecision::bf16, HeadPrecision::int8}) {
    PrunerOptions o;
    o.max_batch = B;
    o.threads = 2;
    o.head_precision = p;
    o.force_head_precision = p == HeadPrecision::int8;  // bf16 runs unforced here
    Pruner<float> pruner(heads, layout, o);
    ASSERT_EQ(pruner.head_precision(), p);
    RowMatrixXf out(B * pruner.output_size(), D);
    pruner.prune_batch(B, token_map(tokens), mutable_token_map(out));  // workers are up
    const TokenMap<float> one(tokens.data(), layout.num_tokens(), D, D);
    const MutableTokenMap<float> one_out(out.data(), pruner.output_size(), D, D);
    EXPECT_EQ(allocations_in([&] { pruner.prune(one, one_out); }), 0) << to_string(p);
    EXPECT_EQ(
        allocations_in([&] { pruner.prune_batch(B, token_map(tokens), mutable_token_map(out)); }),
        0)
        << to_string(p);
  }
}
#endif

TEST(Allocations, BatchOnTwoThreadsDoesNotAllocate) {
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  const Index D = 256, B = 4;
  PrunerOptions o;
  o.max_batch = B;
  o.threads = 2;
  Pruner<float> pruner(Heads<float>::random(D, 3, D, {256}, {64}, Activation::gelu, 2), layout, o);
  RowMatrixXf tokens = RowMatrixXf::Random(B * layout.num_tokens(), D);
  RowMatrixXf out(B * pruner.output_size(), D);
  pruner.prune_batch(B, token_map(tokens), mutable_token_map(out));  // workers are up
  EXPECT_EQ(
      allocations_in([&] { pruner.prune_batch(B, token_map(tokens), mutable_token_map(out)); }), 0);
}

TEST(Allocations, GuardedSelectFromScoresDoesNotAllocate) {
  // Selector::select takes and gives back its in-use flag on every call: no heap.
  const ViewLayout layout = ViewLayout::uniform(3, 16, 16);
  Selector<float> selector(layout, SelectionOptions{});
  std::vector<float> intra(std::size_t(layout.num_tokens()), 0.25f), inter = {0.5f, 0.7f, 0.9f};
  for (std::size_t i = 0; i < intra.size(); ++i) intra[i] = float(i % 37) / 37.0f;
  Selection out = selector.make_result();
  selector.select(intra.data(), inter.data(), out);
  EXPECT_EQ(allocations_in([&] {
              for (int i = 0; i < 3; ++i) selector.select(intra.data(), inter.data(), out);
            }),
            0);
}

TEST(Allocations, EigenProductWouldAllocateAtThisShape) {
  // Why detail::LayerGemm exists: the plain expression allocates here.
  RowMatrixXf x = RowMatrixXf::Random(768, 1152), w = RowMatrixXf::Random(256, 1152), y(768, 256);
  EXPECT_GE(allocations_in([&] { y.noalias() = x * w.transpose(); }), 1);
}

}  // namespace
}  // namespace bfa
