#pragma once
/// @file detail/in_use.hpp
/// One call at a time per object, checked: an atomic flag per object, taken with one
/// compare-exchange at the entry of every call that uses the object's scratch and given
/// back on exit (also by an exception). A second caller meanwhile gets
/// bfa::ConcurrentUse instead of sharing the scratch: never a silently wrong result,
/// never a hang. Costs one uncontended atomic per call.

#include <atomic>

#include "bfa/error.hpp"

namespace bfa::detail {

/// The in-use flag of one object. Copying or moving an object makes a new object, not in
/// use: the flag is not copied.
class UseFlag {
 public:
  UseFlag() = default;
  UseFlag(const UseFlag&) noexcept {}
  UseFlag& operator=(const UseFlag&) noexcept { return *this; }

  /// True when the flag was free and is now taken by the caller.
  bool try_acquire() noexcept {
    bool expected = false;
    // acquire: a caller sees everything the previous holder wrote before releasing.
    return busy_.compare_exchange_strong(expected, true, std::memory_order_acquire,
                                         std::memory_order_relaxed);
  }
  void release() noexcept { busy_.store(false, std::memory_order_release); }
  /// True while a call holds the flag (a snapshot, for diagnostics).
  bool in_use() const noexcept { return busy_.load(std::memory_order_relaxed); }

 private:
  std::atomic<bool> busy_{false};
};

[[noreturn]] __attribute__((cold, noinline)) inline void fail_concurrent(const char* call,
                                                                         const char* object) {
  throw ConcurrentUse(concat(call, ": another call on this ", object,
                             " is still running (one call at a time per ", object,
                             "; give each thread its own)"));
}

/// Holds `flag` for the scope, or throws ConcurrentUse naming `call` and `object`
/// (e.g. "Pruner::prune", "Pruner") when another call holds it.
class UseGuard {
 public:
  UseGuard(UseFlag& flag, const char* call, const char* object) : flag_(flag) {
    if (BFA_UNLIKELY(!flag.try_acquire())) fail_concurrent(call, object);
  }
  UseGuard(const UseGuard&) = delete;
  UseGuard& operator=(const UseGuard&) = delete;
  ~UseGuard() { flag_.release(); }

 private:
  UseFlag& flag_;
};

/// Tag of the overloads that skip the check, for an owner that holds its own guard
/// around the call (a Selector around its HierarchicalSelector, a Pruner around its
/// Selectors): one atomic per call, whatever the nesting.
struct Unguarded {
  explicit Unguarded() = default;
};
inline constexpr Unguarded kUnguarded{};

}  // namespace bfa::detail
