#pragma once
// Counts heap allocations made by the calling code, for the tests that prove a hot path
// allocation-free. Include it in exactly ONE translation unit of a test executable: it
// defines the C allocator entry points of that executable.
//
// In a plain build the C allocator is interposed (the executable's malloc family wins
// over libc's, and operator new goes through malloc); under AddressSanitizer, which owns
// malloc, its allocation hooks are used instead.

#include <atomic>
#include <cstddef>
#include <cstdlib>  // libc declares these noexcept (__THROW); the definitions below match
#include <utility>

#if defined(__SANITIZE_ADDRESS__)
#define BFA_COUNT_WITH_ASAN_HOOKS 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define BFA_COUNT_WITH_ASAN_HOOKS 1
#endif
#endif

namespace bfa::testing {
inline std::atomic<long> g_allocations{0};
inline std::atomic<bool> g_counting{false};
inline void note_allocation() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
}

/// Heap allocations made (on any thread) while f() runs.
template <class F>
long allocations_in(F&& f) {
  g_allocations = 0;
  g_counting = true;
  std::forward<F>(f)();
  g_counting = false;
  return g_allocations.load();
}
}  // namespace bfa::testing

#ifdef BFA_COUNT_WITH_ASAN_HOOKS
// Declared here rather than through <sanitizer/allocator_interface.h>, which GCC does
// not ship; both GCC's and clang's AddressSanitizer runtimes define it.
extern "C" int __sanitizer_install_malloc_and_free_hooks(void (*malloc_hook)(const volatile void*,
                                                                             std::size_t),
                                                         void (*free_hook)(const volatile void*));
namespace bfa::testing {
inline void on_malloc(const volatile void*, std::size_t) {
  note_allocation();
}
inline void on_free(const volatile void*) {}
inline const int g_hooks = __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free);
}  // namespace bfa::testing
#else
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void* malloc(std::size_t n) noexcept {
  bfa::testing::note_allocation();
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) noexcept {
  bfa::testing::note_allocation();
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) noexcept {
  bfa::testing::note_allocation();
  return __libc_realloc(p, n);
}
void* memalign(std::size_t a, std::size_t n) noexcept {
  bfa::testing::note_allocation();
  return __libc_memalign(a, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) noexcept {
  bfa::testing::note_allocation();
  return __libc_memalign(a, n);
}
int posix_memalign(void** p, std::size_t a, std::size_t n) noexcept {
  bfa::testing::note_allocation();
  *p = __libc_memalign(a, n);
  return *p ? 0 : 12;  // ENOMEM
}
}
#endif
