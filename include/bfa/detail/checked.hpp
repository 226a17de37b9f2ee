#pragma once
/// @file detail/checked.hpp
/// Checked arithmetic on counts from the caller: a sum or product of non-negative sizes
/// that would overflow Index, or exceed a limit (bfa/limits.hpp), throws InvalidArgument
/// naming the quantity, both operands and the limit, before anything is sized from it.

#include <limits>

#include <Eigen/Core>

#include "bfa/error.hpp"

namespace bfa {
using Index = Eigen::Index;  // as in tensor.hpp
}  // namespace bfa

namespace bfa::detail {

inline constexpr Index kIndexMax = std::numeric_limits<Index>::max();

[[noreturn]] __attribute__((cold, noinline)) inline void fail_size(const char* what, Index a,
                                                                   const char* op, Index b,
                                                                   bool overflow, Index result,
                                                                   Index limit,
                                                                   const char* limit_name) {
  if (a < 0 || b < 0)
    fail<InvalidArgument>(concat(what, " = ", a, op, b, " has a negative operand"));
  if (overflow)
    fail<InvalidArgument>(concat(what, " = ", a, op, b, " overflows a 64-bit count (limit ",
                                 limit_name, " = ", limit, ")"));
  fail<InvalidArgument>(
      concat(what, " = ", a, op, b, " = ", result, " exceeds ", limit_name, " = ", limit));
}

/// True when a·b (a + b) of counts a, b >= 0 fits in Index; then r holds it. For a check
/// whose message names more than the quantity (a view's name and shape).
inline bool mul_fits(Index a, Index b, Index& r) noexcept {
  return a >= 0 && b >= 0 && !__builtin_mul_overflow(a, b, &r);
}
inline bool add_fits(Index a, Index b, Index& r) noexcept {
  return a >= 0 && b >= 0 && !__builtin_add_overflow(a, b, &r);
}

/// a·b for counts a, b >= 0; throws InvalidArgument naming `what` when it overflows or
/// exceeds `limit` (named `limit_name` in the message).
inline Index checked_mul(Index a, Index b, const char* what, Index limit = kIndexMax,
                         const char* limit_name = "the largest 64-bit count") {
  Index r = 0;
  const bool overflow = __builtin_mul_overflow(a, b, &r);
  if (BFA_UNLIKELY(a < 0 || b < 0 || overflow || r > limit))
    fail_size(what, a, " x ", b, overflow, r, limit, limit_name);
  return r;
}

/// a + b for counts a, b >= 0, checked like checked_mul.
inline Index checked_add(Index a, Index b, const char* what, Index limit = kIndexMax,
                         const char* limit_name = "the largest 64-bit count") {
  Index r = 0;
  const bool overflow = __builtin_add_overflow(a, b, &r);
  if (BFA_UNLIKELY(a < 0 || b < 0 || overflow || r > limit))
    fail_size(what, a, " + ", b, overflow, r, limit, limit_name);
  return r;
}

/// Throws InvalidArgument when the count `value` is above `limit`.
inline void check_limit(Index value, Index limit, const char* what, const char* limit_name) {
  BFA_CHECK(value <= limit, what, " = ", value, " exceeds ", limit_name, " = ", limit);
}

}  // namespace bfa::detail
