// Proves that Pruner::prune and Pruner::prune_batch do not touch the heap after
// configuration, at the pi0 shape (3 views x 16x16, D = 1152, hidden 256), where Eigen's
// own product would allocate its packing buffers.
//
// Counting: in a plain build the C allocator is interposed (this executable's malloc
// family wins over libc's); under AddressSanitizer, which owns malloc, its allocation
// hooks are used instead.

#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <vector>

#include "bfa/pruner.hpp"

#if defined(__SANITIZE_ADDRESS__)
#define BFA_COUNT_WITH_ASAN_HOOKS 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define BFA_COUNT_WITH_ASAN_HOOKS 1
#endif
#endif

namespace {
std::atomic<long> g_allocations{0};
std::atomic<bool> g_counting{false};
inline void note() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
}
}  // namespace

#ifdef BFA_COUNT_WITH_ASAN_HOOKS
// Declared here rather than through <sanitizer/allocator_interface.h>, which GCC does
// not ship; both GCC's and clang's AddressSanitizer runtimes define it.
extern "C" int __sanitizer_install_malloc_and_free_hooks(
    void (*malloc_hook)(const volatile void*, std::size_t), void (*free_hook)(const volatile void*));
namespace {
void on_malloc(const volatile void*, std::size_t) {
  note();
}
void on_free(const volatile void*) {}
const int g_hooks = __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free);
}  // namespace
#else
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void* malloc(std::size_t n) {
  note();
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) {
  note();
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) {
  note();
  return __libc_realloc(p, n);
}
void* memalign(std::size_t a, std::size_t n) {
  note();
  return __libc_memalign(a, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) {
  note();
  return __libc_memalign(a, n);
}
int posix_memalign(void** p, std::size_t a, std::size_t n) {
  note();
  *p = __libc_memalign(a, n);
  return *p ? 0 : 12;  // ENOMEM
}
}
#endif

namespace bfa {
namespace {

template <class F>
long allocations_in(F&& f) {
  g_allocations = 0;
  g_counting = true;
  f();
  g_counting = false;
  return g_allocations.load();
}

TEST(Allocations, CounterSeesAPlantedAllocation) {
  // The proof below is only as good as the counter: a planted allocation must show.
  const long n = allocations_in([] {
    std::vector<float> planted(1000);
    static volatile float* sink;
    sink = planted.data();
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

TEST(Allocations, EigenProductWouldAllocateAtThisShape) {
  // Why detail::LayerGemm exists: the plain expression allocates here.
  RowMatrixXf x = RowMatrixXf::Random(768, 1152), w = RowMatrixXf::Random(256, 1152), y(768, 256);
  EXPECT_GE(allocations_in([&] { y.noalias() = x * w.transpose(); }), 1);
}

}  // namespace
}  // namespace bfa
