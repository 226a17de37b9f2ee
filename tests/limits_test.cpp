// Size limits (bfa/limits.hpp, docs/semantics.md "Size limits"): every count and product
// formed from a caller's sizes is checked before use; an absurd size is refused with
// InvalidArgument naming the quantity, never an overflow (UBSan), std::length_error,
// std::bad_alloc or hours of work.

#include "bfa/limits.hpp"

#include <gtest/gtest.h>

#include <functional>
#include <string>

#include "bfa/detail/checked.hpp"
#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "bfa/train.hpp"

namespace bfa {
namespace {

constexpr Index kHuge = Index(1) << 62;

// The message of the InvalidArgument `f` throws ("" and a failure when it throws
// anything else or nothing).
std::string refusal(const std::function<void()>& f) {
  try {
    f();
  } catch (const InvalidArgument& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "threw another exception: " << e.what();
    return "";
  }
  ADD_FAILURE() << "accepted";
  return "";
}

#define EXPECT_REFUSED(expr, needle)                                                \
  do {                                                                              \
    const std::string message_ = refusal([&] { (void)(expr); });                    \
    EXPECT_NE(message_.find(needle), std::string::npos) << "message: " << message_; \
  } while (0)

TEST(CheckedArithmetic, RefusesOverflowAndLimitsNamingTheQuantity) {
  EXPECT_EQ(detail::checked_mul(3, 4, "x"), 12);
  EXPECT_EQ(detail::checked_add(3, 4, "x"), 7);
  EXPECT_EQ(detail::checked_mul(0, kHuge, "x"), 0);
  EXPECT_REFUSED(detail::checked_mul(kHuge, 8, "the widgets"), "the widgets");
  EXPECT_REFUSED(detail::checked_mul(kHuge, 8, "the widgets"), "overflows");
  EXPECT_REFUSED(detail::checked_add(detail::kIndexMax, 1, "the sum"), "overflows");
  EXPECT_REFUSED(detail::checked_mul(10, 10, "area", 99, "kArea"),
                 "area = 10 x 10 = 100 exceeds kArea = 99");
  EXPECT_REFUSED(detail::checked_add(-1, 1, "n"), "negative");
  EXPECT_EQ(detail::checked_mul(9, 11, "area", 99, "kArea"), 99);
}

TEST(SizeLimits, TokenMapRefusesNullDataAndUnaddressableSpans) {
  // Before: rows·cols overflowed to 0 and the null pointer was accepted.
  EXPECT_REFUSED(TokenMap<float>(nullptr, kHuge, 8), "null pointer");
  EXPECT_REFUSED(TokenMap<float>(nullptr, 1, 1), "null pointer");
  EXPECT_NO_THROW(TokenMap<float>(nullptr, 0, 8));
  float x = 0;
  EXPECT_REFUSED(TokenMap<float>(&x, kHuge, 8), "spans more bytes");
  const double y = 0;
  EXPECT_REFUSED(TokenMap<double>(&y, 3, 2, kHuge), "spans more bytes");
  EXPECT_REFUSED(MutableTokenMap<float>(&x, Index(1) << 40, Index(1) << 40), "spans more bytes");
  EXPECT_NO_THROW(TokenMap<float>(&x, 1, 1));
}

TEST(SizeLimits, LayoutRefusesHugeGridsViewsAndTokenCounts) {
  // Before: H·W and the running offsets overflowed (UBSan), or the vector of views threw
  // std::length_error.
  EXPECT_REFUSED(ViewLayout({Grid{Index(1) << 31, Index(1) << 31}}), "kMaxGridSide");
  EXPECT_REFUSED(ViewLayout({Grid{kHuge, kHuge}, Grid{kHuge, kHuge}}), "kMaxGridSide");
  EXPECT_REFUSED(ViewLayout::uniform(Index(1) << 40, 1, 1), "kMaxViews");
  EXPECT_REFUSED(ViewLayout::uniform(kMaxViews + 1, 1, 1), "kMaxViews");
  EXPECT_REFUSED(ViewLayout::uniform(8, 1024, 1024), "kMaxTokens");
  EXPECT_REFUSED(ViewLayout({Grid{kMaxGridSide, kMaxGridSide}}), "kMaxTokens");
  EXPECT_EQ(ViewLayout::uniform(4, 1024, 1024).num_tokens(), kMaxTokens);
  EXPECT_EQ(ViewLayout({Grid{1, kMaxGridSide}}).num_tokens(), kMaxGridSide);
}

TEST(SizeLimits, SawRefusesViewsWhoseCostIsUnbounded) {
  // Before: a one-view 1000x1000 layout spent minutes in the constructor (N_v² work).
  EXPECT_REFUSED(SpatialWeighting(ViewLayout::uniform(1, 1000, 1000), SawOptions{}),
                 "kMaxSawViewTokens");
  EXPECT_REFUSED(Selector<float>(ViewLayout::uniform(1, 1000, 1000), SelectionOptions{}),
                 "turn SAW off");
  // SAW off: a view that large is linear work, and allowed.
  SelectionOptions off;
  off.saw.enabled = false;
  Selector<float> s(ViewLayout::uniform(1, 300, 300), off);
  std::vector<float> intra(90000);
  for (std::size_t i = 0; i < intra.size(); ++i) intra[i] = float(i % 977) / 977.0f;
  const float inter = 1.0f;
  EXPECT_EQ(s.select(intra.data(), &inter).size(), s.output_size());
  // At the limit SAW is built (a 1 x 16384 strip: its table is small).
  EXPECT_NO_THROW(SpatialWeighting(ViewLayout({Grid{1, kMaxSawViewTokens}}), SawOptions{}));
  EXPECT_REFUSED(SpatialWeighting(ViewLayout({Grid{1, kMaxSawViewTokens + 1}}), SawOptions{}),
                 "kMaxSawViewTokens");
}

TEST(SizeLimits, PrunerRefusesHugeBatchesThreadsAndScratch) {
  const ViewLayout layout = ViewLayout::uniform(3, 4, 4);
  const auto heads = Heads<float>::random(8, 3, 8, {4}, {4}, Activation::gelu, 1);
  PrunerOptions o;
  o.max_batch = Index(1) << 40;  // before: std::length_error from reserve
  EXPECT_REFUSED(Pruner<float>(heads, layout, o), "kMaxBatch");
  o.max_batch = 4;
  o.threads = Index(1) << 20;  // before: a million threads started
  EXPECT_REFUSED(Pruner<float>(heads, layout, o), "kMaxThreads");
  // Within both limits, but the batch's selections would need 2^42 bytes.
  SelectionOptions off;
  off.saw.enabled = false;
  PrunerOptions big;
  big.selection = off;
  big.max_batch = kMaxBatch;
  EXPECT_REFUSED(Pruner<float>(Heads<float>::random(8, 1, 8, {4}, {4}, Activation::gelu, 1),
                               ViewLayout::uniform(1, 2048, 2048), big),
                 "kMaxScratchBytes");
}

TEST(SizeLimits, MlpRefusesHugeWidthsAndWorkspaces) {
  // Before: demo --dim 1000000000 asked Eigen for 10^9 x hidden weights.
  EXPECT_REFUSED(Mlp<float>::random({1000000000, 4, 1}, Activation::gelu, 1), "kMaxFeatures");
  EXPECT_REFUSED(Heads<float>::random(1000000000, 3, 8, {4}, {4}, Activation::gelu, 1),
                 "kMaxFeatures");
  EXPECT_REFUSED(Mlp<float>::random({kMaxFeatures, kMaxFeatures}, Activation::gelu, 1),
                 "kMaxScratchBytes");
  const auto mlp = Mlp<float>::random({8, 4, 1}, Activation::gelu, 1);
  EXPECT_REFUSED(mlp.make_workspace(Index(1) << 40), "kMaxScratchBytes");
  EXPECT_REFUSED(mlp.make_workspace(kHuge), "MLP workspace");
}

TEST(SizeLimits, TrainingRefusesAbsurdEpochCounts) {
  TrainOptions t;
  t.epochs = Index(1) << 40;  // before: std::length_error reserving the history
  EXPECT_REFUSED(t.validate(), "kMaxEpochs");
}

}  // namespace
}  // namespace bfa
