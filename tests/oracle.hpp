#pragma once
// Naive reference implementations of docs/semantics.md (heads, SAW, selection), written
// for clarity, not speed: every fast kernel of the library is checked against these on
// random inputs.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <random>
#include <vector>

#include "bfa/layout.hpp"
#include "bfa/mlp.hpp"

namespace bfa::oracle {

/// Eq. 3 as written: the double sum, in double precision.
inline std::vector<double> saw(const ViewLayout& layout, const std::vector<double>& s, double eps) {
  std::vector<double> r(s.size(), 0.0);
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Grid g = layout.grid(v);
    for (Index n = 0; n < g.size(); ++n)
      for (Index i = 0; i < g.size(); ++i) {
        const double dr = double(n / g.cols - i / g.cols), dc = double(n % g.cols - i % g.cols);
        r[std::size_t(layout.offset(v) + n)] +=
            s[std::size_t(layout.offset(v) + i)] / (std::sqrt(dr * dr + dc * dc) + eps);
      }
  }
  return r;
}

inline void normalize_view(std::vector<double>& r, std::size_t off, std::size_t n,
                           const char* mode) {
  double mn = r[off], mx = r[off];
  for (std::size_t i = off; i < off + n; ++i) mn = std::min(mn, r[i]), mx = std::max(mx, r[i]);
  for (std::size_t i = off; i < off + n; ++i) {
    if (std::string(mode) == "minmax") r[i] = mx > mn ? (r[i] - mn) / (mx - mn) : 1.0;
    if (std::string(mode) == "max") r[i] = mx > 0 ? r[i] / mx : 1.0;
  }
}

struct Result {
  std::vector<Index> kept;
  std::vector<Index> kept_per_view;
  std::vector<double> refined;
  Index replaced = 0;
};

/// SAW and the selection with full stable sorts: indices start ascending, and a stable sort by
/// value descending leaves equal values in ascending index order (the tie rule).
inline Result select(const ViewLayout& layout, std::vector<double> intra, std::vector<double> inter,
                     const std::vector<double>& alpha, double beta, bool saw_on = true,
                     double eps = 0.01, const char* norm = "minmax") {
  Result res;
  for (double& x : intra)
    if (!std::isfinite(x)) x = 0, ++res.replaced;
  for (double& x : inter)
    if (!std::isfinite(x)) x = 0, ++res.replaced;
  std::vector<double> r = saw_on ? saw(layout, intra, eps) : intra;
  for (Index v = 0; v < layout.num_views(); ++v)
    normalize_view(r, std::size_t(layout.offset(v)), std::size_t(layout.view_size(v)), norm);
  res.refined = r;
  std::vector<Index> survivors;
  for (Index v = 0; v < layout.num_views(); ++v) {
    const Index n = layout.view_size(v);
    const double a = alpha.size() == 1 ? alpha[0] : alpha[std::size_t(v)];
    const Index keep = n - Index(std::floor(a * double(n) + 1e-9));
    std::vector<Index> idx(static_cast<std::size_t>(n));
    std::iota(idx.begin(), idx.end(), layout.offset(v));
    std::stable_sort(idx.begin(), idx.end(),
                     [&](Index x, Index y) { return r[std::size_t(x)] > r[std::size_t(y)]; });
    survivors.insert(survivors.end(), idx.begin(), idx.begin() + keep);
  }
  std::sort(survivors.begin(), survivors.end());
  const Index m = Index(survivors.size());
  const Index k = m - Index(std::floor(beta * double(m) + 1e-9));
  auto f = [&](Index g) { return inter[std::size_t(layout.view_of(g))] * r[std::size_t(g)]; };
  std::stable_sort(survivors.begin(), survivors.end(),
                   [&](Index x, Index y) { return f(x) > f(y); });
  res.kept.assign(survivors.begin(), survivors.begin() + k);
  std::sort(res.kept.begin(), res.kept.end());
  res.kept_per_view.assign(std::size_t(layout.num_views()), 0);
  for (Index g : res.kept) ++res.kept_per_view[std::size_t(layout.view_of(g))];
  return res;
}

/// How many of the ascending indices `a` are not in the ascending indices `b` (the kept
/// tokens of one selection that another does not keep).
inline Index kept_differing(const std::vector<Index>& a, const std::vector<Index>& b) {
  Index same = 0;
  for (std::size_t i = 0, j = 0; i < a.size() && j < b.size();) {
    if (a[i] == b[j]) {
      ++same, ++i, ++j;
    } else if (a[i] < b[j]) {
      ++i;
    } else {
      ++j;
    }
  }
  return Index(a.size()) - same;
}

/// MLP forward with explicit loops, in double.
template <class Scalar>
std::vector<double> mlp(const Mlp<Scalar>& m, const std::vector<double>& x) {
  std::vector<double> h = x;
  for (Index k = 0; k < m.depth(); ++k) {
    const auto& l = m.layer(k);
    std::vector<double> y(std::size_t(l.out_features()));
    for (Index o = 0; o < l.out_features(); ++o) {
      double acc = double(l.bias[o]);
      for (Index i = 0; i < l.in_features(); ++i) acc += double(l.weight(o, i)) * h[std::size_t(i)];
      y[std::size_t(o)] = k + 1 < m.depth() ? activate(m.activation(), acc) : acc;
    }
    h = std::move(y);
  }
  return h;
}

/// Uniform doubles in [lo, hi) from a seeded engine (identical on every platform).
inline std::vector<double> uniform(std::mt19937_64& rng, std::size_t n, double lo = 0.0,
                                   double hi = 1.0) {
  std::vector<double> v(n);
  for (double& x : v) x = lo + (hi - lo) * (double(rng() >> 11) * 0x1.0p-53);
  return v;
}

}  // namespace bfa::oracle
