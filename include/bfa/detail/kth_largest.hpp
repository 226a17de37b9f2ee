#pragma once
/// @file detail/kth_largest.hpp
/// The k-th largest of n doubles by quickselect with a vector three-way partition: the
/// keys greater than the pivot and the keys less than it are compressed into two other
/// buffers, 8 at a time (AVX-512), the equal ones only counted. About 0.3 ns per key and
/// round on the machines bfa is measured on, against ~3 ns for std::nth_element, which
/// finishes small ranges and is the whole method without AVX-512.

#include <algorithm>
#include <functional>
#include <utility>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "bfa/tensor.hpp"

namespace bfa::detail {

/// Slack each buffer of `kth_largest` needs past its n keys (one packet's overhang).
inline constexpr Index kKthSlack = 8;

/// The k-th largest (1 <= k <= n) of a[0..n), none NaN. Overwrites a; b and c are
/// scratch. All three hold n + kKthSlack doubles. Allocation-free; O(n) expected, and
/// never worse than std::nth_element's guarantee (it takes over after too many rounds).
inline double kth_largest(double* a, Index n, Index k, double* b, double* c) noexcept {
#if defined(__AVX512F__)
  // Rounds before a bad run of pivots hands over to nth_element.
  Index rounds = 2 * 64;
  for (Index m = n; m > 1; m >>= 1) rounds -= 2;
  rounds = std::max<Index>(rounds - 2 * 64 + 8, 8);
  while (n > 64 && rounds-- > 0) {
    // Median of three spread samples.
    double x = a[n / 4], y = a[n / 2], z = a[n - 1 - n / 4];
    if (x > y) std::swap(x, y);
    if (y > z) std::swap(y, z);
    if (x > y) std::swap(x, y);
    const double pivot = y;
    const __m512d p = _mm512_set1_pd(pivot);
    Index ng = 0, nl = 0, i = 0;
    for (; i + 8 <= n; i += 8) {
      const __m512d v = _mm512_loadu_pd(a + i);
      const __mmask8 gt = _mm512_cmp_pd_mask(v, p, _CMP_GT_OQ);
      const __mmask8 lt = _mm512_cmp_pd_mask(v, p, _CMP_LT_OQ);
      // Compress in a register and store all 8 lanes: the overhang is overwritten by the
      // next store or lies in the slack (a compressing store to memory is slow on some
      // cores).
      _mm512_storeu_pd(b + ng, _mm512_maskz_compress_pd(gt, v));
      _mm512_storeu_pd(c + nl, _mm512_maskz_compress_pd(lt, v));
      ng += Index(__builtin_popcount(unsigned(gt)));
      nl += Index(__builtin_popcount(unsigned(lt)));
    }
    for (; i < n; ++i) {
      const double v = a[i];
      b[ng] = v;
      ng += Index(v > pivot);
      c[nl] = v;
      nl += Index(v < pivot);
    }
    if (k <= ng) {  // in the greater part: continue there, the other two are scratch
      std::swap(a, b);
      n = ng;
    } else if (k <= n - nl) {  // among the keys equal to the pivot
      return pivot;
    } else {
      k -= n - nl;
      std::swap(a, c);
      n = nl;
    }
  }
#else
  (void)b;
  (void)c;
#endif
  std::nth_element(a, a + (k - 1), a + n, std::greater<double>());
  return a[k - 1];
}

}  // namespace bfa::detail
