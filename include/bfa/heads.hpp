#pragma once
/// @file heads.hpp
/// The two importance heads of BFA++ (docs/semantics.md) and the per-view summary vectors.
///
/// Intra-IP f_intra: R^D -> 1 logit per token row; S_intra = σ(f_intra(t)).
/// Inter-IP f_inter: R^{V·D_c} -> V logits on [c_0, ..., c_{V-1}]; S_inter = σ(·) per view.
/// c_v is the view's CLS row when the encoder has one, else the mean of its tokens (D_c = D).

#include <algorithm>
#include <cstdint>
#include <type_traits>
#include <vector>

#include "bfa/detail/dispatch.hpp"
#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/mlp.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

namespace detail {
/// Token rows per chunk of `Heads::score`: 1024 rows of 1152 floats are 4.7 MB of tokens
/// and 1 MB of hidden activations. A multiple of 64 (see Heads::score).
inline constexpr Index kHeadChunkRows = 1024;
}  // namespace detail

namespace detail {
/// sum[d] += rows[i, d] for i = 0..count, each column in ascending row order: the bits of
/// the plain loop `for (i) sum += row i`, and summing a range in several calls gives the
/// bits of one call. Blocked so that the partial sums of 8 packets of columns stay in
/// registers across 16 rows; the kernel set is chosen at run time (src/kernels/).
template <class Scalar>
void add_rows(const Scalar* rows, Index count, Index row_stride, Index dim, Scalar* sum) {
  if constexpr (std::is_same_v<Scalar, float>) {
    kernels().add_rows_float(rows, count, row_stride, dim, sum);
  } else {
    kernels().add_rows_double(rows, count, row_stride, dim, sum);
  }
}
}  // namespace detail

/// The per-view means (docs/semantics.md) built up from ranges of rows, so that a caller streaming
/// the tokens in chunks (Pruner, next to the intra head's GEMM) sums each chunk while it
/// is in cache. `start`, then `add` every row once, in ascending order, then `finish`:
/// the bits are those of `mean_summaries`, however the rows are split.
template <class Scalar>
struct MeanSummaries {
  const ViewLayout& layout;
  Index dim;
  Scalar* summary;  ///< V x dim, row-major dense (caller memory)

  void start() const noexcept { std::fill(summary, summary + layout.num_views() * dim, Scalar(0)); }
  /// Adds token rows [begin, end) of the stacked N x dim matrix to their views' sums;
  /// `rows` points at row `begin`.
  void add(const Scalar* rows, Index row_stride, Index begin, Index end) const noexcept {
    for (Index v = 0; v < layout.num_views(); ++v) {
      const Index lo = std::max(begin, layout.offset(v));
      const Index hi = std::min(end, layout.offset(v) + layout.view_size(v));
      if (lo < hi)
        detail::add_rows(rows + (lo - begin) * row_stride, hi - lo, row_stride, dim,
                         summary + v * dim);
    }
  }
  void finish() const noexcept {
    for (Index v = 0; v < layout.num_views(); ++v) {
      Eigen::Map<VectorX<Scalar>> c(summary + v * dim, dim);
      c /= Scalar(layout.view_size(v));
    }
  }
};

/// c_v = mean of view v's token rows, for every view (docs/semantics.md).
/// @param[in]  tokens   N x D, view-major raster order, any row stride
/// @param[out] summary  V x D, row-major dense (caller memory)
/// Accumulates in Scalar in row order; allocation-free: every column is summed from 0 over
/// the view's rows in ascending order and then divided by the row count, as
/// `c.setZero(); for (row) c += row; c /= n;` does (see detail::add_rows).
template <class Scalar>
void mean_summaries(const ViewLayout& layout, const Scalar* tokens, Index row_stride, Index dim,
                    Scalar* summary) noexcept {
  const MeanSummaries<Scalar> means{layout, dim, summary};
  means.start();
  means.add(tokens, row_stride, 0, layout.num_tokens());
  means.finish();
}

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

  /// Scratch and results of `score` for one layout; see make_workspace.
  class Workspace {
   public:
    Workspace() = default;
    /// S_intra of every token row (N), from the last `score`.
    const VectorX<Scalar>& intra() const noexcept { return intra_; }
    /// S_inter of every view (V), from the last `score`.
    const VectorX<Scalar>& inter() const noexcept { return inter_; }
    /// The heads' GEMM arithmetic (make_workspace's `precision`).
    HeadPrecision precision() const noexcept { return intra_ws_.precision(); }
    /// The most token rows one `rescore_intra` takes (make_workspace's `rescore_rows`; 0
    /// where the precision is fp32, which has nothing to re-score).
    Index rescore_rows() const noexcept { return rescore_x_.rows(); }

   private:
    friend struct Heads;
    typename Mlp<Scalar>::Workspace intra_ws_, inter_ws_;
    typename Mlp<Scalar>::Workspace rescore_ws_;  // the intra head in fp32, rescore_rows rows
    RowMatrixX<Scalar> rescore_x_;                // the re-scored token rows, as Scalar
    VectorX<Scalar> rescore_y_;                   // their logits, then S_intra
    RowMatrixX<Scalar> converted_;   // one chunk of rows x D, for token types other than Scalar
    RowMatrixX<Scalar> summary_;     // V x D_c, read as one row of V·D_c
    VectorX<Scalar> intra_, inter_;  // the logits, then their sigmoid in place
  };

  /// Allocates the scratch for scoring observations of `layout`.
  /// @param precision  the arithmetic of both heads' GEMMs (precision.hpp; bf16 and int8
  ///                   need Scalar = float and hold converted weights in the workspace)
  /// @param rescore_rows  with a reduced `precision`: room for `rescore_intra` to re-score
  ///                   that many token rows with the fp32 intra head (the Mlp's own
  ///                   weights); 0 (default): none. Ignored for fp32.
  Workspace make_workspace(const ViewLayout& layout, HeadPrecision precision = HeadPrecision::fp32,
                           Index rescore_rows = 0) const {
    const Index N = layout.num_tokens(), V = layout.num_views();
    const Index chunk = std::min(N, detail::kHeadChunkRows);
    BFA_CHECK(rescore_rows >= 0, "rescore_rows=", rescore_rows, " must be >= 0");
    if (precision == HeadPrecision::fp32) rescore_rows = 0;
    rescore_rows = std::min(rescore_rows, N);
    Workspace ws;
    ws.intra_ws_ = intra.make_workspace(chunk, precision);
    ws.inter_ws_ = inter.make_workspace(1, precision);
    if (rescore_rows > 0) {
      ws.rescore_ws_ = intra.make_workspace(rescore_rows, HeadPrecision::fp32);
      ws.rescore_x_.resize(rescore_rows, token_dim());
      ws.rescore_y_.resize(rescore_rows);
    }
    ws.converted_.resize(chunk, token_dim());
    ws.summary_.resize(V, summary_dim());
    ws.intra_.resize(N);
    ws.inter_.resize(V);
    return ws;
  }

  /// Scores one observation (docs/semantics.md): S_intra = σ(f_intra) of every token row into
  /// ws.intra(), S_inter = σ(f_inter([c_0, ..., c_{V-1}])) into ws.inter(). Allocation-free.
  /// @param tokens  N x D of `layout`, view-major raster order, any row stride; float,
  ///                double, Eigen::half or Eigen::bfloat16 (converted chunk by chunk)
  /// @param cls     V x D_c CLS rows, or null to use the per-view token means (D_c = D)
  /// @param ws      from make_workspace(layout)
  /// The shapes are the caller's to check (validate_for; Pruner does).
  ///
  /// The intra head and the token means read the same N x D tokens, which at RDT's shapes
  /// (20 MB) do not stay in cache from one pass to the next. So both run on chunks of
  /// detail::kHeadChunkRows rows: each chunk is summed into the means, then goes through
  /// the intra head while it is in cache (one stream of the tokens from memory instead of
  /// two, and the chunk's hidden activations stay in cache for the activation and the
  /// last layer). The scores are those of one pass over all rows, bit for bit: chunks are
  /// a multiple of 64 rows, so the GEMM groups rows into its register blocks as one call
  /// does, and the means are summed in row order across chunks (MeanSummaries).
  template <class T>
  void score(const ViewLayout& layout, const T* tokens, Index stride, const T* cls,
             Index cls_stride, Workspace& ws) const noexcept;

  /// Replaces ws.intra()[rows[j]] by S_intra of token row rows[j] under the fp32 intra
  /// head, for j < count (count <= ws.rescore_rows()): after a reduced-precision `score`,
  /// the scores that decide a cut, in the reference arithmetic (PrunerOptions::
  /// rescore_fraction). The rows are gathered (converted to Scalar) into the workspace
  /// and run through the fp32 head as one block; the values agree with `score`'s fp32
  /// ones to rounding (a GEMM's register blocks differ with the row count), not bit for
  /// bit. Allocation-free.
  template <class T>
  void rescore_intra(const T* tokens, Index stride, const Index* rows, Index count,
                     Workspace& ws) const noexcept {
    BFA_ASSERT(count >= 0 && count <= ws.rescore_rows());
    if (count == 0) return;
    const Index D = token_dim();
    for (Index j = 0; j < count; ++j)
      ws.rescore_x_.row(j) =
          Eigen::Map<const Eigen::Matrix<T, 1, Eigen::Dynamic>>(tokens + rows[j] * stride, D)
              .template cast<Scalar>();
    intra.forward(ws.rescore_x_.data(), D, count, ws.rescore_y_.data(), 1, ws.rescore_ws_);
    ws.rescore_y_.head(count) = ws.rescore_y_.head(count).array().logistic();
    for (Index j = 0; j < count; ++j) ws.intra_[rows[j]] = ws.rescore_y_[j];
  }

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

template <class Scalar>
template <class T>
void Heads<Scalar>::score(const ViewLayout& layout, const T* tokens, Index stride, const T* cls,
                          Index cls_stride, Workspace& ws) const noexcept {
  const Index N = layout.num_tokens(), V = layout.num_views(), D = token_dim();
  BFA_ASSERT(ws.intra_.size() == N && ws.inter_.size() == V);
  const MeanSummaries<Scalar> means{layout, D, ws.summary_.data()};
  if (cls != nullptr) {
    ws.summary_ = ConstRowMap<T>(cls, V, summary_dim(), Eigen::OuterStride<>(cls_stride))
                      .template cast<Scalar>();
  } else {
    BFA_ASSERT(summary_dim() == D);
    means.start();
  }
  for (Index r0 = 0; r0 < N; r0 += detail::kHeadChunkRows) {
    const Index rows = std::min(detail::kHeadChunkRows, N - r0);
    const Scalar* x = nullptr;  // row r0 of the tokens, as Scalar
    Index x_stride = 0;
    if constexpr (std::is_same_v<T, Scalar>) {
      x = tokens + r0 * stride;
      x_stride = stride;
    } else {
      ws.converted_.topRows(rows) =
          ConstRowMap<T>(tokens + r0 * stride, rows, D, Eigen::OuterStride<>(stride))
              .template cast<Scalar>();
      x = ws.converted_.data();
      x_stride = D;
    }
    if (cls == nullptr) means.add(x, x_stride, r0, r0 + rows);
    intra.forward(x, x_stride, rows, ws.intra_.data() + r0, 1, ws.intra_ws_);
  }
  ws.intra_ = ws.intra_.array().logistic();
  if (cls == nullptr) means.finish();
  inter.forward(ws.summary_.data(), ws.summary_.size(), 1, ws.inter_.data(), V, ws.inter_ws_);
  ws.inter_ = ws.inter_.array().logistic();
}

extern template struct Heads<float>;
extern template struct Heads<double>;

}  // namespace bfa
