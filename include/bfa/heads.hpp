#pragma once
/// @file heads.hpp
/// The two importance heads of BFA++ (SPEC §2) and the per-view summary vectors.
///
/// Intra-IP f_intra: R^D -> 1 logit per token row; S_intra = σ(f_intra(t)).
/// Inter-IP f_inter: R^{V·D_c} -> V logits on [c_0, ..., c_{V-1}]; S_inter = σ(·) per view.
/// c_v is the view's CLS row when the encoder has one, else the mean of its tokens (D_c = D).

#include <algorithm>
#include <cstdint>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/mlp.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// Intra-IP and Inter-IP, as trained next to the policy.
template <class Scalar>
struct Heads {
  Mlp<Scalar> intra;  ///< R^D -> R^1
  Mlp<Scalar> inter;  ///< R^{V·D_c} -> R^V

  /// D, the token width the intra head reads.
  Index token_dim() const noexcept { return intra.in_features(); }
  /// V, the inter head's output count.
  Index num_views() const noexcept { return inter.out_features(); }
  /// D_c = inter input width / V.
  Index summary_dim() const noexcept {
    return num_views() == 0 ? 0 : inter.in_features() / num_views();
  }

  /// Checks the heads' own shapes: intra ends in 1 output; inter's input width is a
  /// multiple of its output count V.
  /// @throws InvalidArgument naming the quantity and both values.
  void validate() const {
    BFA_CHECK(intra.depth() >= 1, "the intra head has no layer");
    BFA_CHECK(inter.depth() >= 1, "the inter head has no layer");
    BFA_CHECK(intra.out_features() == 1, "the intra head has ", intra.out_features(),
              " outputs but must have 1");
    BFA_CHECK(inter.in_features() % inter.out_features() == 0, "the inter head has ",
              inter.in_features(),
              " inputs, which is not a multiple of its V=", inter.out_features(), " outputs");
  }

  /// Checks the heads against the data they will see.
  /// @param layout       the views (V)
  /// @param token_dim    D of the token rows
  /// @param summary_dim  D_c of the CLS rows, or 0 when summaries are token means (D_c = D)
  void validate_for(const ViewLayout& layout, Index token_dim, Index summary_dim = 0) const {
    validate();
    BFA_CHECK(token_dim == intra.in_features(), "tokens have D=", token_dim,
              " but the intra head expects ", intra.in_features());
    BFA_CHECK(inter.out_features() == layout.num_views(), "the inter head has ",
              inter.out_features(), " outputs but the layout has V=", layout.num_views(), " views");
    const Index dc = summary_dim == 0 ? token_dim : summary_dim;
    BFA_CHECK(layout.num_views() * dc == inter.in_features(), "V*D_c=", layout.num_views(), "*", dc,
              "=", layout.num_views() * dc, " but the inter head expects ", inter.in_features(),
              " inputs");
  }

  bool all_finite() const noexcept { return intra.all_finite() && inter.all_finite(); }

  /// Seeded heads of the paper's form: intra D -> hidden... -> 1,
  /// inter V·D_c -> hidden... -> V (torch.nn.Linear default initialisation).
  static Heads random(Index token_dim, Index views, Index summary_dim,
                      const std::vector<Index>& intra_hidden,
                      const std::vector<Index>& inter_hidden, Activation activation,
                      std::uint64_t seed) {
    std::vector<Index> wi{token_dim};
    wi.insert(wi.end(), intra_hidden.begin(), intra_hidden.end());
    wi.push_back(1);
    std::vector<Index> we{views * summary_dim};
    we.insert(we.end(), inter_hidden.begin(), inter_hidden.end());
    we.push_back(views);
    return Heads{Mlp<Scalar>::random(wi, activation, seed),
                 Mlp<Scalar>::random(we, activation, seed ^ 0x9e3779b97f4a7c15ULL)};
  }
};

// Eigen's packet types carry alignment attributes that GCC drops (harmlessly) when they
// are template arguments; Eigen's own headers are system headers and stay quiet.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"
#endif
/// c_v = mean of view v's token rows, for every view (SPEC §1).
/// @param[in]  tokens   N x D, view-major raster order, any row stride
/// @param[out] summary  V x D, row-major dense (caller memory)
/// Accumulates in Scalar in row order; allocation-free.
///
/// Every column is summed from 0 over the view's rows in ascending order and then divided
/// by the row count, as `c.setZero(); for (row) c += row; c /= n;` does; the loop is only
/// blocked so that the partial sums of 8 packets of columns stay in registers across a
/// chunk of rows (instead of a load and a store of c per row and packet), which makes the
/// pass as fast as the memory stream it is. Same bits as the plain loop.
template <class Scalar>
void mean_summaries(const ViewLayout& layout, const Scalar* tokens, Index row_stride, Index dim,
                    Scalar* summary) noexcept {
  using Packet = typename Eigen::internal::packet_traits<Scalar>::type;
  constexpr Index P = Eigen::internal::packet_traits<Scalar>::size;
  constexpr Index kRows = 16;  // rows per chunk: 16 rows of 1152 floats are 72 KB
  using Eigen::internal::padd;
  using Eigen::internal::ploadu;
  using Eigen::internal::pstoreu;
  for (Index v = 0; v < layout.num_views(); ++v) {
    Scalar* c = summary + v * dim;
    std::fill(c, c + dim, Scalar(0));
    const Index n = layout.view_size(v);
    const Scalar* base = tokens + layout.offset(v) * row_stride;
    for (Index i0 = 0; i0 < n; i0 += kRows) {
      const Index i1 = std::min(n, i0 + kRows);
      Index d = 0;
      for (; d + 8 * P <= dim; d += 8 * P) {
        Packet a0 = ploadu<Packet>(c + d), a1 = ploadu<Packet>(c + d + P),
               a2 = ploadu<Packet>(c + d + 2 * P), a3 = ploadu<Packet>(c + d + 3 * P),
               a4 = ploadu<Packet>(c + d + 4 * P), a5 = ploadu<Packet>(c + d + 5 * P),
               a6 = ploadu<Packet>(c + d + 6 * P), a7 = ploadu<Packet>(c + d + 7 * P);
        for (Index i = i0; i < i1; ++i) {
          const Scalar* r = base + i * row_stride + d;
          a0 = padd(a0, ploadu<Packet>(r));
          a1 = padd(a1, ploadu<Packet>(r + P));
          a2 = padd(a2, ploadu<Packet>(r + 2 * P));
          a3 = padd(a3, ploadu<Packet>(r + 3 * P));
          a4 = padd(a4, ploadu<Packet>(r + 4 * P));
          a5 = padd(a5, ploadu<Packet>(r + 5 * P));
          a6 = padd(a6, ploadu<Packet>(r + 6 * P));
          a7 = padd(a7, ploadu<Packet>(r + 7 * P));
        }
        pstoreu(c + d, a0);
        pstoreu(c + d + P, a1);
        pstoreu(c + d + 2 * P, a2);
        pstoreu(c + d + 3 * P, a3);
        pstoreu(c + d + 4 * P, a4);
        pstoreu(c + d + 5 * P, a5);
        pstoreu(c + d + 6 * P, a6);
        pstoreu(c + d + 7 * P, a7);
      }
      for (; d + P <= dim; d += P) {
        Packet a = ploadu<Packet>(c + d);
        for (Index i = i0; i < i1; ++i) a = padd(a, ploadu<Packet>(base + i * row_stride + d));
        pstoreu(c + d, a);
      }
      for (; d < dim; ++d) {
        Scalar a = c[d];
        for (Index i = i0; i < i1; ++i) a += base[i * row_stride + d];
        c[d] = a;
      }
    }
    Eigen::Map<VectorX<Scalar>> cm(c, dim);
    cm /= Scalar(n);
  }
}
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

extern template struct Heads<float>;
extern template struct Heads<double>;

}  // namespace bfa
