#pragma once
/// @file pruner.hpp
/// `Pruner<Scalar>`: BFA++ end to end. Configure once (validates everything, allocates all
/// scratch), then `prune()` per control step: heads → SAW → hierarchical selection →
/// gather of the kept rows (and of any aligned side arrays) into caller buffers of K rows.
/// `prune()` does not allocate.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <initializer_list>
#include <memory>
#include <type_traits>
#include <vector>

#include "bfa/detail/checked.hpp"
#include "bfa/detail/in_use.hpp"
#include "bfa/detail/thread_pool.hpp"
#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/layout.hpp"
#include "bfa/limits.hpp"
#include "bfa/mlp.hpp"
#include "bfa/precision.hpp"
#include "bfa/selection.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

namespace detail {
/// Rows ahead of the copy whose cache lines a gather asks for: the kept rows are scattered,
/// so the hardware prefetcher cannot guess the next one (15-20% off the gather, measured
/// at the VLA shapes; streaming stores did not help).
inline constexpr Index kGatherAhead = 2;
/// Asks for every cache line of `bytes` bytes at `p` (a hint: never faults).
inline void prefetch_row(const void* p, std::size_t bytes) noexcept {
#if defined(__GNUC__) || defined(__clang__)
  const char* c = static_cast<const char*>(p);
  for (std::size_t o = 0; o < bytes; o += 64) __builtin_prefetch(c + o, 0, 3);
#else
  (void)p;
  (void)bytes;
#endif
}
}  // namespace detail

/// An array with one row per token (N rows, or B·N for a batch), e.g. RDT's position
/// embeddings, whose kept rows are gathered together with the tokens. Any element type:
/// rows are copied as bytes.
class SideArray {
 public:
  template <class T>
  SideArray(TokenMap<T> in, MutableTokenMap<T> out)
      : src_(reinterpret_cast<const unsigned char*>(in.data())),
        dst_(reinterpret_cast<unsigned char*>(out.data())),
        src_rows_(in.rows()),
        dst_rows_(out.rows()),
        src_cols_(in.cols()),
        dst_cols_(out.cols()),
        src_stride_(in.row_stride() * Index(sizeof(T))),
        dst_stride_(out.row_stride() * Index(sizeof(T))),
        row_bytes_(in.cols() * Index(sizeof(T))) {}

  Index input_rows() const noexcept { return src_rows_; }
  Index output_rows() const noexcept { return dst_rows_; }

 private:
  template <class S>
  friend class Pruner;
  friend void gather(const SideArray&, const Index*, Index, Index, Index) noexcept;
  const unsigned char* src_;
  unsigned char* dst_;
  Index src_rows_, dst_rows_, src_cols_, dst_cols_, src_stride_, dst_stride_, row_bytes_;
};

/// A non-owning list of side arrays (from a braced list or a std::vector).
class SideArrays {
 public:
  SideArrays() = default;
  // The list's array lives until the end of the full expression of the call it is
  // passed to, which is as long as a SideArrays parameter is used.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Winit-list-lifetime"
#endif
  SideArrays(std::initializer_list<SideArray> list) : data_(list.begin()), size_(list.size()) {}
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
  SideArrays(const std::vector<SideArray>& v) : data_(v.data()), size_(v.size()) {}
  const SideArray* begin() const noexcept {
    return data_;
  }
  const SideArray* end() const noexcept {
    return data_ + size_;
  }
  std::size_t size() const noexcept {
    return size_;
  }

 private:
  const SideArray* data_ = nullptr;
  std::size_t size_ = 0;
};

/// Copies rows `kept[0..k)` + `src_base` of a side array to output rows `dst_base..+k`.
inline void gather(const SideArray& a, const Index* kept, Index k, Index src_base,
                   Index dst_base) noexcept {
  for (Index i = 0; i < k; ++i) {
    if (i + detail::kGatherAhead < k)
      detail::prefetch_row(a.src_ + (src_base + kept[i + detail::kGatherAhead]) * a.src_stride_,
                           std::size_t(a.row_bytes_));
    std::memcpy(a.dst_ + (dst_base + i) * a.dst_stride_,
                a.src_ + (src_base + kept[i]) * a.src_stride_, std::size_t(a.row_bytes_));
  }
}

/// Copies rows `kept[0..k)` of `in` to rows 0..k of `out` (the pruned token matrix).
template <class T>
void gather_rows(TokenMap<T> in, const Index* kept, Index k, MutableTokenMap<T> out) {
  BFA_CHECK(out.rows() == k && out.cols() == in.cols(), "output is ", out.rows(), " x ", out.cols(),
            " but the pruned matrix is ", k, " x ", in.cols());
  for (Index i = 0; i < k; ++i) {
    BFA_CHECK(kept[i] >= 0 && kept[i] < in.rows(), "kept index ", kept[i], " is outside [0, ",
              in.rows(), ")");
    if (i + detail::kGatherAhead < k && kept[i + detail::kGatherAhead] >= 0 &&
        kept[i + detail::kGatherAhead] < in.rows())
      detail::prefetch_row(in.row(kept[i + detail::kGatherAhead]),
                           std::size_t(in.cols()) * sizeof(T));
    std::memcpy(out.row(i), in.row(kept[i]), std::size_t(in.cols()) * sizeof(T));
  }
}

namespace detail {
/// The tokens whose S_intra decides the cut of one selection, for
/// PrunerOptions::rescore_fraction (f): among the M local survivors, the r = ⌈f·M⌉ on
/// each side of the global cut (ranks K − r .. K + r − 1 by F = S_inter·Ŝ), and in every
/// view the tokens of the largest and the smallest Ŝ (whose R set the view's
/// normalisation, which scales every F of the view). Where the global stage keeps every
/// survivor (K = M), the local cuts decide instead: in each view v the ⌈f·N_v⌉ tokens on
/// each side of keep_v (by Ŝ). Ranks order by (key desc, index asc), as the selection
/// does, so the list depends on the selection alone. Allocation-free after construction.
class CutTokens {
 public:
  CutTokens() = default;
  CutTokens(const HierarchicalSelector& h, double fraction)
      : fraction_(fraction),
        keyed_(std::size_t(h.layout().num_tokens())),
        survivors_(std::size_t(h.layout().num_tokens())),
        list_(std::size_t(capacity(h, fraction))) {}

  /// ⌈f·n⌉ ranks, at most n: the radius of a cut among n keys.
  static Index radius(double fraction, Index n) noexcept {
    return std::min(n, Index(std::ceil(fraction * double(n))));
  }
  /// The most tokens `collect` lists before duplicates are merged (0 for f = 0).
  static Index capacity(const HierarchicalSelector& h, double fraction) noexcept {
    if (!(fraction > 0.0)) return 0;
    const ViewLayout& L = h.layout();
    if (h.output_size() < h.survivors())
      return 2 * L.num_views() + 2 * radius(fraction, h.survivors());
    Index c = 0;
    for (Index v = 0; v < L.num_views(); ++v) c += 2 + 2 * radius(fraction, L.view_size(v));
    return c;
  }

  /// Lists the cut tokens of selection `s` (made by `h`), ascending and distinct, and
  /// returns how many (at most min(N, capacity)).
  template <class Scalar>
  Index collect(const HierarchicalSelector& h, const BasicSelection<Scalar>& s) noexcept {
    const ViewLayout& L = h.layout();
    const Index k = h.output_size();
    const bool global = k < h.survivors();
    Index c = 0, m = 0;
    for (Index v = 0; v < L.num_views(); ++v) {
      const Index off = L.offset(v), n = L.view_size(v), keep = h.local_keep(v);
      Keyed* b = keyed_.data();
      for (Index i = 0; i < n; ++i)
        b[i] = {rank_key(double(s.refined[std::size_t(off + i)])), off + i};
      Index best = 0, worst = 0;
      for (Index i = 1; i < n; ++i) {
        if (ranks_before(b[i], b[best])) best = i;
        if (ranks_before(b[worst], b[i])) worst = i;
      }
      list_[std::size_t(c++)] = b[best].index;
      list_[std::size_t(c++)] = b[worst].index;
      if (keep == 0 || keep == n) {
        if (keep == n) m = append_survivors(b, n, double(s.inter[std::size_t(v)]), s, m);
        continue;
      }
      const Index r = global ? 0 : radius(fraction_, n);
      const Index lo = std::max<Index>(0, keep - r), hi = std::min(n, keep + r);
      partition(b, n, lo, keep, hi);  // ranks [0, keep) are the survivors
      for (Index i = lo; i < hi; ++i) list_[std::size_t(c++)] = b[i].index;
      m = append_survivors(b, keep, double(s.inter[std::size_t(v)]), s, m);
    }
    if (global) {
      Keyed* b = survivors_.data();
      const Index r = radius(fraction_, m);
      const Index lo = std::max<Index>(0, k - r), hi = std::min(m, k + r);
      partition(b, m, lo, lo, hi);
      for (Index i = lo; i < hi; ++i) list_[std::size_t(c++)] = b[i].index;
    }
    std::sort(list_.begin(), list_.begin() + c);
    return Index(std::unique(list_.begin(), list_.begin() + c) - list_.begin());
  }

  const Index* data() const noexcept { return list_.data(); }

 private:
  struct Keyed {
    double key;
    Index index;
  };
  static bool ranks_before(const Keyed& a, const Keyed& b) noexcept {
    return a.key > b.key || (a.key == b.key && a.index < b.index);
  }
  // Reorders b[0..n) so that positions [0, lo), [lo, cut), [cut, hi) and [hi, n) hold
  // the entries of those ranks (lo <= cut <= hi <= n), each group in some order.
  static void partition(Keyed* b, Index n, Index lo, Index cut, Index hi) noexcept {
    if (lo > 0) std::nth_element(b, b + lo, b + n, ranks_before);
    if (hi < n) std::nth_element(b + lo, b + hi, b + n, ranks_before);
    if (cut > lo && cut < hi) std::nth_element(b + lo, b + cut, b + hi, ranks_before);
  }
  // Appends the survivors b[0..count) of a view with S_inter = inter, keyed by F.
  template <class Scalar>
  Index append_survivors(const Keyed* b, Index count, double inter, const BasicSelection<Scalar>& s,
                         Index m) noexcept {
    for (Index i = 0; i < count; ++i)
      survivors_[std::size_t(m++)] = {rank_key(inter * double(s.refined[std::size_t(b[i].index)])),
                                      b[i].index};
    return m;
  }

  double fraction_ = 0.0;
  std::vector<Keyed> keyed_, survivors_;
  std::vector<Index> list_;
};
}  // namespace detail

/// Configuration of a Pruner. Paper defaults everywhere.
struct PrunerOptions {
  SelectionOptions selection;  ///< α, β, SAW, strict
  Index max_batch = 1;         ///< largest batch `prune_batch` will be given, in [1, kMaxBatch]
  Index threads = 1;  ///< team size for `prune_batch` (1: the caller only), [1, kMaxThreads]
  /// The heads' GEMM arithmetic asked for (precision.hpp): fp32 (default), or opt-in
  /// bf16 / int8, which need Pruner<float>. Reduced precision may change a few kept tokens
  /// (docs/performance.md, "Reduced-precision heads"). It is asked for speed: on a CPU
  /// that runs it slower than fp32 (bf16 without AVX-512 BF16, int8 on the baseline
  /// kernel set and on AArch64 without the dot product) the heads run in fp32 instead, so
  /// its answers depend on the CPU;
  /// Pruner::head_precision() says what runs.
  HeadPrecision head_precision = HeadPrecision::fp32;
  /// Run head_precision's arithmetic even where it is slower than fp32 (bf16 emulated by
  /// rounding the operands, int8 in plain integer code): the same answers on every CPU,
  /// for measuring what the precision costs. Off by default.
  bool force_head_precision = false;
  /// With a reduced precision that runs (head_precision() != fp32), the few scores that
  /// decide the cut are taken in fp32. The heads score in the reduced precision and the
  /// selection runs; then the tokens nearest the global cut (⌈f·M⌉ on each side by F,
  /// of the M local survivors) and the tokens of each view's largest and smallest Ŝ
  /// (whose R set its normalisation) are re-scored with the fp32 intra head (the heads'
  /// own weights; detail::CutTokens lists them), and SAW and the selection run once more
  /// on the scores with those substituted; the inter head stays in the reduced
  /// precision. A token's own S_intra dominates its R (weight 1/ε), so a reduced-precision
  /// flip is a token near the cut, and the ranks an error moves it by grow with M: hence
  /// a fraction. The default re-scores 1-1.6% of the tokens at pi0 and RDT (at most
  /// 2V + 2⌈f·M⌉ per observation, workspace sized at configuration), chosen by rank with
  /// ties by index: the same on every thread count. docs/performance.md,
  /// "Reduced-precision heads", has what each f buys and costs. 0: the reduced precision
  /// alone, bit for bit. No effect where the heads run in fp32. In [0, 1].
  double rescore_fraction = 0.005;
};

/// BFA++ token pruning with the two trained heads.
///
/// @tparam Scalar  arithmetic type, float or double. Token buffers may be float, double,
///                 Eigen::half or Eigen::bfloat16; other than Scalar they are converted
///                 row by row into a buffer sized at configuration.
/// @note Thread safety: `select`, `prune` and `prune_batch` use the object's scratch: one
///       call at a time per Pruner. A call made while another is running on the same
///       Pruner throws ConcurrentUse (and leaves the running call alone). Use one Pruner
///       per thread, or `prune_batch` with threads > 1. The selection a call returns is
///       the Pruner's: read it before the next call, from the thread that made it.
template <class Scalar>
class Pruner {
  static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>);

 public:
  /// Validates the heads against the layout and options and allocates every buffer.
  /// @param heads   Intra-IP (D → 1) and Inter-IP (V·D_c → V); D_c = D means summaries
  ///                may be token means, otherwise CLS rows must be passed
  /// @throws InvalidArgument naming the quantity and both values, also for a size beyond
  ///         its limit (bfa/limits.hpp): max_batch, threads, the batch's scratch.
  Pruner(Heads<Scalar> heads, const ViewLayout& layout, PrunerOptions options = {})
      : heads_(std::move(heads)), layout_(layout), options_(std::move(options)) {
    heads_.validate();
    BFA_CHECK(heads_.inter.out_features() == layout.num_views(), "the inter head has ",
              heads_.inter.out_features(), " outputs but the layout has V=", layout.num_views(),
              " views");
    BFA_CHECK(heads_.all_finite(), "the heads hold a non-finite weight or bias");
    BFA_CHECK(options_.max_batch >= 1, "max_batch=", options_.max_batch, " must be >= 1");
    BFA_CHECK(options_.threads >= 1, "threads=", options_.threads, " must be >= 1");
    detail::check_limit(options_.max_batch, kMaxBatch, "max_batch", "kMaxBatch");
    detail::check_limit(options_.threads, kMaxThreads, "threads", "kMaxThreads");
    BFA_CHECK(options_.rescore_fraction >= 0.0 && options_.rescore_fraction <= 1.0,
              "rescore_fraction=", options_.rescore_fraction, " is outside [0, 1]");
    BFA_CHECK((options_.head_precision == HeadPrecision::fp32 || std::is_same_v<Scalar, float>),
              "head_precision=", to_string(options_.head_precision),
              " needs Pruner<float>, but this Pruner computes in double");
    // One selection per batch item: N intra and Ŝ scores, K indices, V counts and scores.
    {
      const Index N = layout.num_tokens(), V = layout.num_views();
      const Index item = N * Index(2 * sizeof(Scalar) + sizeof(Index)) +
                         V * Index(2 * sizeof(Index) + sizeof(Scalar));
      detail::checked_mul(options_.max_batch, item,
                          "the batch's selections in bytes (max_batch x bytes per observation)",
                          kMaxScratchBytes, "kMaxScratchBytes");
    }
    d_ = heads_.token_dim();
    dc_ = heads_.summary_dim();
    const Selector<Scalar> selector(layout_, options_.selection);
    k_ = selector.output_size();
    const Index team = std::min(options_.threads, options_.max_batch);
    contexts_.reserve(std::size_t(team));
    for (Index t = 0; t < team; ++t) contexts_.push_back(make_context(selector));
    results_.reserve(std::size_t(options_.max_batch));
    for (Index b = 0; b < options_.max_batch; ++b) results_.push_back(selector.make_result());
    if (team > 1) pool_ = std::make_unique<detail::ThreadPool>(team);
  }

  Pruner(Pruner&&) noexcept = default;
  Pruner& operator=(Pruner&&) noexcept = default;

  /// K, the number of rows every prune writes.
  Index output_size() const noexcept { return k_; }
  /// N, the number of token rows every observation must have.
  Index input_size() const noexcept { return layout_.num_tokens(); }
  /// D.
  Index token_dim() const noexcept { return d_; }
  /// D_c.
  Index summary_dim() const noexcept { return dc_; }
  /// True when observations may come without CLS rows (D_c = D: token means are used).
  bool accepts_mean_summaries() const noexcept { return dc_ == d_; }
  const ViewLayout& layout() const noexcept { return layout_; }
  const Heads<Scalar>& heads() const noexcept { return heads_; }
  const PrunerOptions& options() const noexcept { return options_; }
  /// The arithmetic the heads run: options().head_precision, or fp32 where this CPU runs
  /// that slower and force_head_precision is off (running_head_precision, chosen at
  /// configuration with the kernel set active then).
  HeadPrecision head_precision() const noexcept { return contexts_.front().scores.precision(); }
  const HierarchicalSelector& hierarchy() const noexcept {
    return contexts_.front().selector.hierarchy();
  }

  /// Scores and selects one observation without writing tokens.
  /// @param tokens  N x D, view-major raster order, any row stride (not copied)
  /// @param cls     V x D_c CLS rows, or empty to use the per-view token means
  template <class T>
  const BasicSelection<Scalar>& select(TokenMap<T> tokens, TokenMap<T> cls = {}) {
    const detail::UseGuard guard(busy_, "Pruner::select", "Pruner");
    check_inputs(tokens, cls, 1);
    run_one(contexts_.front(), tokens.data(), tokens.row_stride(), cls.data(), cls.row_stride(),
            results_.front());
    return results_.front();
  }

  /// Prunes one observation: writes the K kept token rows to `out` (and the same rows of
  /// each side array), in ascending index order. Allocation-free.
  /// @param tokens  N x D, any row stride
  /// @param out     K x D, any row stride
  /// @param sides   arrays of N rows each, with outputs of K rows
  /// @param cls     V x D_c, or empty for token means
  /// @return the selection (valid until the next call)
  template <class T>
  const BasicSelection<Scalar>& prune(TokenMap<T> tokens, MutableTokenMap<T> out,
                                      SideArrays sides = {}, TokenMap<T> cls = {}) {
    const detail::UseGuard guard(busy_, "Pruner::prune", "Pruner");
    check_inputs(tokens, cls, 1);
    check_outputs(out, sides, 1);
    BasicSelection<Scalar>& r = results_.front();
    run_one(contexts_.front(), tokens.data(), tokens.row_stride(), cls.data(), cls.row_stride(), r);
    write_item(tokens, out, sides, r, 0);
    return r;
  }

  /// Prunes B observations stacked in one buffer: tokens B·N x D (observation b at rows
  /// b·N..), out B·K x D, side arrays B·N → B·K rows, cls B·V x D_c or empty. Runs on
  /// options().threads threads; results are identical to B single calls.
  template <class T>
  void prune_batch(Index batch, TokenMap<T> tokens, MutableTokenMap<T> out, SideArrays sides = {},
                   TokenMap<T> cls = {}) {
    const detail::UseGuard guard(busy_, "Pruner::prune_batch", "Pruner");
    BFA_CHECK(batch >= 1 && batch <= options_.max_batch, "batch=", batch,
              " is outside [1, max_batch=", options_.max_batch, "]");
    check_inputs(tokens, cls, batch);
    check_outputs(out, sides, batch);
    BatchTask<T> task{this, batch, tokens, out, sides, cls};
    if (pool_) {
      pool_->run(&BatchTask<T>::run, &task);
    } else {
      BatchTask<T>::run(&task, 0);
    }
  }

  /// The selection of batch item b after `prune_batch` (item 0 after `prune`).
  const BasicSelection<Scalar>& selection(Index b = 0) const {
    BFA_CHECK(b >= 0 && b < Index(results_.size()), "batch item ", b, " is outside [0, ",
              results_.size(), ")");
    return results_[std::size_t(b)];
  }

 private:
  struct Context {
    typename Heads<Scalar>::Workspace scores;
    Selector<Scalar> selector;
    detail::CutTokens cuts;  // sized only where the heads re-score (rescore_fraction)
  };

  template <class T>
  struct BatchTask {
    Pruner* self;
    Index batch;
    TokenMap<T> tokens;
    MutableTokenMap<T> out;
    SideArrays sides;
    TokenMap<T> cls;

    static void run(void* p, Index member) {
      auto& t = *static_cast<BatchTask*>(p);
      Pruner& s = *t.self;
      const Index team = Index(s.contexts_.size());
      const Index lo = t.batch * member / team, hi = t.batch * (member + 1) / team;
      const Index N = s.layout_.num_tokens(), V = s.layout_.num_views();
      for (Index b = lo; b < hi; ++b) {
        BasicSelection<Scalar>& r = s.results_[std::size_t(b)];
        s.run_one(s.contexts_[std::size_t(member)], t.tokens.row(b * N), t.tokens.row_stride(),
                  t.cls.empty() ? nullptr : t.cls.row(b * V), t.cls.row_stride(), r);
        s.write_item(t.tokens, t.out, t.sides, r, b);
      }
    }
  };

  Context make_context(const Selector<Scalar>& selector) const {
    const HeadPrecision p =
        running_head_precision(options_.head_precision, options_.force_head_precision);
    const double f = p == HeadPrecision::fp32 ? 0.0 : options_.rescore_fraction;
    const HierarchicalSelector& h = selector.hierarchy();
    return Context{heads_.make_workspace(layout_, p, detail::CutTokens::capacity(h, f)), selector,
                   f > 0.0 ? detail::CutTokens(h, f) : detail::CutTokens()};
  }

  template <class T>
  void check_inputs(const TokenMap<T>& tokens, const TokenMap<T>& cls, Index batch) const {
    const Index N = layout_.num_tokens(), V = layout_.num_views();
    BFA_CHECK(tokens.cols() == d_, "tokens have D=", tokens.cols(), " but the intra head expects ",
              d_);
    BFA_CHECK(tokens.rows() == batch * N, "tokens have ", tokens.rows(), " rows but ", batch,
              " observation(s) of the layout need ", batch * N, " (N=", N, ")");
    if (cls.empty()) {
      BFA_CHECK(accepts_mean_summaries(), "no CLS rows given, but the inter head expects D_c=", dc_,
                " (V*D_c=", heads_.inter.in_features(), ") and token means have D=", d_);
    } else {
      BFA_CHECK(cls.cols() == dc_, "CLS rows have D_c=", cls.cols(), " but the inter head expects ",
                dc_, " (", heads_.inter.in_features(), " inputs / V=", V, ")");
      BFA_CHECK(cls.rows() == batch * V, "CLS has ", cls.rows(), " rows but ", batch,
                " observation(s) of V=", V, " views need ", batch * V);
    }
  }

  template <class T>
  void check_outputs(const MutableTokenMap<T>& out, SideArrays sides, Index batch) const {
    const Index N = layout_.num_tokens();
    BFA_CHECK(out.cols() == d_, "output has ", out.cols(), " columns but tokens have D=", d_);
    BFA_CHECK(out.rows() == batch * k_, "output has ", out.rows(), " rows but ", batch,
              " observation(s) keep ", batch * k_, " (K=", k_, ")");
    Index i = 0;
    for (const SideArray& a : sides) {
      BFA_CHECK(a.src_rows_ == batch * N, "side array ", i, " has ", a.src_rows_,
                " rows but the tokens have ", batch * N);
      BFA_CHECK(a.dst_rows_ == batch * k_, "side array ", i, " output has ", a.dst_rows_,
                " rows but must have ", batch * k_, " (K=", k_, ")");
      BFA_CHECK(a.dst_cols_ == a.src_cols_, "side array ", i, " output has ", a.dst_cols_,
                " columns but its input has ", a.src_cols_);
      ++i;
    }
  }

  // Heads → scores → selection for one observation; with a reduced precision and a
  // rescore fraction, the cut tokens re-scored in fp32 and the selection once more.
  // Allocation-free.
  template <class T>
  void run_one(Context& c, const T* tokens, Index stride, const T* cls, Index cls_stride,
               BasicSelection<Scalar>& result) {
    heads_.score(layout_, tokens, stride, cls, cls_stride, c.scores);
    c.selector.select(detail::kUnguarded, c.scores.intra().data(), c.scores.inter().data(), result);
    if (c.scores.rescore_rows() == 0) return;
    const Index count = c.cuts.collect(c.selector.hierarchy(), result);
    heads_.rescore_intra(tokens, stride, c.cuts.data(), count, c.scores);
    c.selector.select(detail::kUnguarded, c.scores.intra().data(), c.scores.inter().data(), result);
  }

  template <class T>
  void write_item(const TokenMap<T>& tokens, const MutableTokenMap<T>& out, SideArrays sides,
                  const BasicSelection<Scalar>& r, Index b) const noexcept {
    const Index N = layout_.num_tokens();
    const std::size_t row_bytes = std::size_t(d_) * sizeof(T);
    for (Index i = 0; i < k_; ++i) {
      if (i + detail::kGatherAhead < k_)
        detail::prefetch_row(tokens.row(b * N + r.kept[std::size_t(i + detail::kGatherAhead)]),
                             row_bytes);
      std::memcpy(out.row(b * k_ + i), tokens.row(b * N + r.kept[std::size_t(i)]), row_bytes);
    }
    for (const SideArray& a : sides) gather(a, r.kept.data(), k_, b * N, b * k_);
  }

  Heads<Scalar> heads_;
  ViewLayout layout_;
  PrunerOptions options_;
  Index d_ = 0, dc_ = 0, k_ = 0;
  std::vector<Context> contexts_;
  std::vector<BasicSelection<Scalar>> results_;
  std::unique_ptr<detail::ThreadPool> pool_;
  detail::UseFlag busy_;  // held by the running select/prune/prune_batch
};

extern template class Pruner<float>;
extern template class Pruner<double>;

}  // namespace bfa
