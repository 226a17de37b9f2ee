#pragma once
/// @file detail/kth_largest.hpp
/// The k-th largest of n doubles by quickselect with a vector three-way partition: the
/// keys greater than the pivot and the keys less than it are compressed into two other
/// buffers, 8 at a time (AVX-512) or 4 at a time (AVX2), chosen at run time
/// (src/kernels/), the equal ones only counted; std::nth_element finishes small ranges and
/// is the whole method on the baseline set.

#include <algorithm>
#include <functional>
#include <utility>

#include "bfa/detail/dispatch.hpp"
#include "bfa/tensor.hpp"

namespace bfa::detail {

/// Slack each buffer of `kth_largest` needs past its n keys (one packet's overhang).
inline constexpr Index kKthSlack = 8;

/// The k-th largest (1 <= k <= n) of a[0..n), none NaN. Overwrites a; b and c are
/// scratch. All three hold n + kKthSlack doubles. Allocation-free; O(n) expected, and
/// never worse than std::nth_element's guarantee (it takes over after too many rounds).
/// `k_set` is the kernel set whose partition rounds run (kernels(): the active one).
inline double kth_largest(const Kernels& k_set, double* a, Index n, Index k, double* b,
                          double* c) noexcept {
  // Rounds before a bad run of pivots hands over to nth_element.
  Index rounds = 2 * 64;
  for (Index m = n; m > 1; m >>= 1) rounds -= 2;
  rounds = std::max<Index>(rounds - 2 * 64 + 8, 8);
  double result;
  if (n > 64 && k_set.kth_rounds(&a, &b, &c, &n, &k, rounds, &result)) return result;
  std::nth_element(a, a + (k - 1), a + n, std::greater<double>());
  return a[k - 1];
}

/// The k-th largest (1 <= k <= n) of key[0..n), none NaN, leaving key as it is: the first
/// partition round reads key and writes into b and c, and `spare` then takes key's place
/// among the three buffers (no copy of the keys where a round runs). b, c and spare hold
/// n + kKthSlack doubles. Allocation-free; the result of `kth_largest` on a copy.
inline double kth_largest_of(const Kernels& k_set, const double* key, Index n, Index k,
                             double* spare, double* b, double* c) noexcept {
  Index rounds = 2 * 64;
  for (Index m = n; m > 1; m >>= 1) rounds -= 2;
  rounds = std::max<Index>(rounds - 2 * 64 + 8, 8);
  double result;
  // The rounds only read a; they write b and c and swap the three pointers.
  double* a = const_cast<double*>(key);
  if (n > 64) {
    if (k_set.kth_rounds(&a, &b, &c, &n, &k, 1, &result)) return result;
    if (b == key) b = spare;
    if (c == key) c = spare;
    if (a != key && n > 64 && k_set.kth_rounds(&a, &b, &c, &n, &k, rounds - 1, &result))
      return result;
  }
  if (a == key) {  // no round ran (n <= 64 or a set without them): select on a copy
    std::copy(key, key + n, spare);
    a = spare;
  }
  std::nth_element(a, a + (k - 1), a + n, std::greater<double>());
  return a[k - 1];
}

/// `kth_largest` on the active kernel set.
inline double kth_largest(double* a, Index n, Index k, double* b, double* c) {
  return kth_largest(kernels(), a, n, k, b, c);
}

}  // namespace bfa::detail
