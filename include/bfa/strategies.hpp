#pragma once
/// @file strategies.hpp
/// The ablation and baseline strategies (docs/strategies.md) behind one interface and one result
/// type, selectable by name, so that they can be compared row by row as in the paper's
/// ablation table (Table "Ablation on components and method of BFA++ with π0").
///
/// | name            | paper row                 | output                        |
/// |-----------------|---------------------------|-------------------------------|
/// | `no_inter`      | w/o Inter-IP              | K indices                     |
/// | `view_budget`   | w/o Intra-IP (BFA)        | K indices                     |
/// | `flat`          | w/o Hierarchical          | K indices                     |
/// | `no_saw`        | w/o Adaptive Weight       | K indices                     |
/// | `pool`          | Adaptive Pooling          | P ≤ K pooled rows             |
/// | `random`        | Random Drop               | K indices                     |
/// | `adaptive_ratio`| Adaptive Ratio Drop       | 1 … N indices (adaptive)      |
/// | `bfapp`         | Our BFA++                 | K indices                     |
/// | `dart`          | DART (main comparison)    | K indices                     |
/// | `topk_external` | FastV-style external      | K indices                     |
///
/// K is the BFA++ budget (docs/semantics.md), a function of (N_v, α, β) only, the same for every
/// strategy. The exact rule of each strategy, every tie, and its allocation behaviour are
/// written out in docs/strategies.md.
///
/// Usage:
///
///     auto s = bfa::make_strategy("flat", layout, options);
///     bfa::StrategyResult r = s->make_result();      // allocates once
///     bfa::StrategyInputs in;
///     in.intra = intra_scores;                        // N floats
///     in.inter = inter_scores;                        // V floats
///     s->run(in, r);                                  // r.kept: K ascending indices

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/layout.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// What a strategy writes: global token indices (`kept`), or new rows (`pooled`).
enum class OutputKind : std::uint8_t {
  indices,     ///< `kept` holds ascending global indices into the input tokens
  pooled_rows  ///< `pooled` holds rows that are not input rows (averages of them)
};

/// "indices" or "pooled_rows".
const char* to_string(OutputKind kind) noexcept;

/// A read-only view of `size` floats in caller memory (no copy, no ownership).
/// Converts implicitly from std::vector<float> and VectorX<float>; the source must
/// outlive the call the span is passed to.
struct ScoreSpan {
  const float* data = nullptr;
  Index size = 0;

  ScoreSpan() = default;
  ScoreSpan(const float* d, Index n) noexcept : data(d), size(n) {}
  ScoreSpan(const std::vector<float>& v) noexcept  // NOLINT: implicit on purpose
      : data(v.data()), size(Index(v.size())) {}
  ScoreSpan(const VectorX<float>& v) noexcept  // NOLINT: implicit on purpose
      : data(v.data()), size(v.size()) {}

  bool empty() const noexcept { return size == 0; }
  float operator[](Index i) const noexcept { return data[i]; }
};

/// Everything a strategy may read. Each strategy reads only what `Strategy::needs()`
/// names; the others may stay empty. All orders are view-major raster (docs/semantics.md).
struct StrategyInputs {
  ScoreSpan intra;         ///< N scores S_intra (sigmoid outputs of the intra head)
  ScoreSpan inter;         ///< V scores S_inter
  TokenMap<float> tokens;  ///< N x D token rows, any row stride (dart, pool)
  ScoreSpan external;      ///< N caller scores, larger = more important (topk_external)
};

/// Which fields of StrategyInputs a strategy reads.
struct StrategyNeeds {
  bool intra = false;
  bool inter = false;
  bool tokens = false;
  bool external = false;
};

/// Configuration shared by all strategies.
struct StrategyOptions {
  /// α, β (they fix the budget K for every strategy), SAW (for the strategies that
  /// refine S_intra) and `strict` (non-finite scores throw NonFiniteError instead of
  /// being replaced).
  SelectionOptions selection;
  /// `random`: seed of its std::mt19937_64 (seeded once, at construction).
  std::uint64_t seed = 0;
  /// `dart`: number of pivots p ≥ 1 (used: min(p, K)).
  Index dart_pivots = 4;
  /// `adaptive_ratio`: scores below this count as unimportant (finite).
  double adaptive_threshold = 0.5;
  /// `adaptive_ratio`: fraction of the unimportant tokens dropped per step, in [0, 1).
  double adaptive_factor = 0.8;
  /// D of the tokens `dart` and `pool` will see. When > 0, `run` checks it and `pool`
  /// sizes its scratch and its pooled output at construction; 0 takes D from the first
  /// run (where `pool` then allocates once).
  Index token_dim = 0;
};

/// The result of one strategy run. Indices strategies fill `kept` and `kept_per_view`;
/// `pool` fills `pooled`, `pooled_grids` and `kept_per_view` (rows per view) and leaves
/// `kept` empty. The score vectors are filled by the strategies that use them and empty
/// otherwise.
struct StrategyResult {
  OutputKind kind = OutputKind::indices;
  /// True when the number of outputs depends on the scores (`adaptive_ratio`).
  bool adaptive_size = false;
  /// Ascending global indices; kept.size() is the number kept (K, or the adaptive count).
  std::vector<Index> kept;
  /// V counts: indices kept per view, or pooled rows per view; sums to size().
  std::vector<Index> kept_per_view;
  /// P x D pooled rows, view after view, each view's cells in raster order.
  RowMatrixX<float> pooled;
  /// V target grids of `pool` (h_v x w_v, with P = Σ h_v·w_v).
  std::vector<Grid> pooled_grids;
  std::vector<float> intra;    ///< N scores S_intra after non-finite replacement
  std::vector<float> refined;  ///< N scores Ŝ (SAW + normalisation)
  std::vector<float> inter;    ///< V scores S_inter as used (all 1 for `no_inter`)
  /// Non-finite input scores replaced (by 0 for S_intra / S_inter; NaN external scores
  /// rank last and are counted here too).
  Index replaced_nonfinite = 0;

  /// Number of outputs: kept.size() for indices, pooled.rows() for pooled rows.
  Index size() const noexcept {
    return kind == OutputKind::indices ? Index(kept.size()) : pooled.rows();
  }
};

/// One token-reduction strategy for a fixed layout and configuration.
///
/// Construction validates the configuration and allocates all scratch; `run` validates
/// the inputs it needs (sizes name the quantity and both values) and then, given a
/// result from make_result() (or from an earlier run with the same D), does not
/// allocate. docs/strategies.md states the exceptions per strategy.
/// @note Thread safety: `run` uses the object's scratch (and `random` advances its
///       engine): one call at a time per object; use one object per thread.
class Strategy {
 public:
  virtual ~Strategy();
  Strategy(const Strategy&) = delete;
  Strategy& operator=(const Strategy&) = delete;

  /// The name make_strategy knows it by.
  std::string_view name() const noexcept { return name_; }
  const ViewLayout& layout() const noexcept { return layout_; }
  const StrategyOptions& options() const noexcept { return options_; }
  OutputKind output_kind() const noexcept { return kind_; }
  /// True when the output count depends on the scores.
  bool adaptive_size() const noexcept { return adaptive_; }
  /// K of docs/semantics.md (from N_v, α, β), the budget every strategy is given.
  Index budget() const noexcept { return budget_; }
  /// Outputs every run writes: K for the index strategies, P ≤ K for `pool`, and an
  /// upper bound (N) for `adaptive_ratio`.
  Index output_size() const noexcept { return output_size_; }
  /// The inputs `run` reads.
  const StrategyNeeds& needs() const noexcept { return needs_; }

  /// A result sized for this strategy, so that `run` does not allocate.
  StrategyResult make_result() const;

  /// Runs the strategy.
  /// @param[in]  in   the fields named by needs(), sized N (scores, token rows) or V
  /// @param[out] out  overwritten; resized when it was not made by make_result()
  /// @throws InvalidArgument when a needed input is missing or mis-sized (the message
  ///         names it and both sizes); NonFiniteError with options().selection.strict
  ///         and a non-finite score.
  void run(const StrategyInputs& in, StrategyResult& out);

  /// Allocating convenience.
  StrategyResult run(const StrategyInputs& in);

 protected:
  Strategy(std::string name, const ViewLayout& layout, const StrategyOptions& options,
           OutputKind kind, bool adaptive, StrategyNeeds needs);

  /// Sets the output size (the constructor of a derived class knows it).
  void set_output_size(Index n) noexcept { output_size_ = n; }
  /// Which score vectors the result carries.
  void set_reports(bool intra_and_refined, bool inter) noexcept {
    reports_intra_ = intra_and_refined;
    reports_inter_ = inter;
  }
  /// Sizes `out` for a run with token width d (no allocation when already sized).
  virtual void shape(StrategyResult& out, Index d) const;
  /// The strategy itself, on validated inputs and a shaped result.
  virtual void do_run(const StrategyInputs& in, StrategyResult& out) = 0;

 private:
  std::string name_;
  ViewLayout layout_;
  StrategyOptions options_;
  OutputKind kind_;
  bool adaptive_;
  StrategyNeeds needs_;
  Index budget_ = 0;
  Index output_size_ = 0;
  bool reports_intra_ = false;
  bool reports_inter_ = false;
};

/// The strategy names, in the order of the paper's ablation table (BFA++ last among
/// those), then `dart` (the paper's main comparison) and `topk_external`:
/// no_inter, view_budget, flat, no_saw, pool, random, adaptive_ratio, bfapp, dart,
/// topk_external.
std::vector<std::string> strategy_names();

/// The paper's row label of a strategy ("w/o Inter-IP", …, "Our BFA++", "DART",
/// "External top-k (FastV)").
/// @throws InvalidArgument for an unknown name (the message lists the valid ones).
std::string paper_label(std::string_view name);

/// Builds the strategy `name` for `layout`.
/// @throws InvalidArgument for an unknown name (the message lists the valid names), or
///         a configuration the strategy refuses: α/β out of range or K = 0 (all), ε ≤ 0
///         (those with SAW), dart_pivots < 1, adaptive_factor outside [0, 1) or a
///         non-finite adaptive_threshold, K < V for `pool`, token_dim < 0.
std::unique_ptr<Strategy> make_strategy(std::string_view name, const ViewLayout& layout,
                                        const StrategyOptions& options = {});

/// view_budget's split of `budget` tokens over the views in proportion to `weights`
/// (largest remainder, each view capped at N_v with the overflow redistributed; rule in
/// docs/strategies.md).
/// @param weights  V finite weights ≥ 0 (all 0: equal shares)
/// @return V counts, each in [0, N_v], summing to budget
/// @throws InvalidArgument when budget is outside [0, N] or a weight is negative or
///         not finite or their number is not V.
std::vector<Index> split_budget(const ViewLayout& layout, Index budget,
                                const std::vector<double>& weights);

/// pool's target grids: per view h_v x w_v with Σ h_v·w_v as large as possible but ≤
/// budget, within the aspect-preserving family of docs/strategies.md.
/// @throws InvalidArgument when budget < V (not every view can keep one pooled row).
std::vector<Grid> pool_target_grids(const ViewLayout& layout, Index budget);

/// Adaptive average pooling of one H x W grid of rows to h x w cells (the rule of
/// torch.nn.AdaptiveAvgPool2d): cell (i, j) averages input rows ⌊iH/h⌋ … ⌈(i+1)H/h⌉−1
/// and columns ⌊jW/w⌋ … ⌈(j+1)W/w⌉−1, summed in double in raster order.
/// @param[in]  tokens  H·W x D rows of one view, raster order
/// @param[out] out     h·w x D, raster order over the cells
/// @param      acc     D doubles of scratch
/// @note Allocation-free; preconditions (1 ≤ h ≤ H, 1 ≤ w ≤ W, shapes) are the caller's.
void adaptive_avg_pool(const TokenMap<float>& tokens, Grid in, Grid out_grid, RowRef<float> out,
                       double* acc) noexcept;

}  // namespace bfa
