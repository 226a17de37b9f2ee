#pragma once
/// @file fit.hpp
/// Fitting both heads on frozen encoder features (docs/training.md): the data set of
/// labelled observations, held-out evaluation, and `fit`, minibatch Adam on the
/// auxiliary loss of aux_loss.hpp with seeded shuffling and optional early stopping.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <numeric>
#include <optional>
#include <random>
#include <utility>
#include <vector>

#include "bfa/adam.hpp"
#include "bfa/aux_loss.hpp"
#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/layout.hpp"
#include "bfa/limits.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

// ------------------------------------------------------------------------------------
// Data sets
// ------------------------------------------------------------------------------------

/// One observation of frozen encoder features with its labels.
template <class Scalar>
struct Example {
  RowMatrixX<Scalar> tokens;     ///< N × D, view-major raster order (docs/semantics.md)
  RowMatrixX<Scalar> cls;        ///< V × D_c CLS rows, or empty: summaries are token means
  VectorX<Scalar> intra_labels;  ///< N targets in [0, 1]
  VectorX<Scalar> inter_labels;  ///< V targets in [0, 1]
};

/// Observations that share one layout. Either every example has CLS rows or none has.
template <class Scalar>
struct Dataset {
  ViewLayout layout;
  std::vector<Example<Scalar>> examples;

  Index size() const noexcept { return static_cast<Index>(examples.size()); }
  /// True when the examples carry CLS rows (false: mean summaries); meaningful when the
  /// data set is not empty.
  bool has_cls() const noexcept { return !examples.empty() && examples.front().cls.rows() > 0; }

  /// Checks every example against the layout and the heads, and that their token values
  /// are finite.
  /// @throws InvalidArgument naming the example and the quantity, e.g. "example 3 has 767
  ///         token rows but the layout has N=768".
  void validate(const Heads<Scalar>& heads) const {
    BFA_CHECK(!examples.empty(), "the data set has no example");
    BFA_CHECK(layout.num_views() >= 1, "the data set's layout has no view");
    const Index cls_rows = examples.front().cls.rows();
    for (std::size_t i = 0; i < examples.size(); ++i) {
      const Example<Scalar>& e = examples[i];
      detail::check_observation<Scalar>(heads, layout, "example", Index(i), e.tokens, e.cls,
                                        e.intra_labels, e.inter_labels);
      BFA_CHECK(e.cls.rows() == cls_rows, "example ", i, " has ", e.cls.rows(),
                " CLS rows but example 0 has ", cls_rows,
                " (every example has CLS rows, or none has)");
      BFA_CHECK(e.tokens.allFinite(), "example ", i, " has a non-finite token value");
      BFA_CHECK(e.cls.allFinite(), "example ", i, " has a non-finite CLS value");
    }
  }
};

// ------------------------------------------------------------------------------------
// Evaluation
// ------------------------------------------------------------------------------------

/// Held-out quality of the heads. Labels count as relevant when ≥ 0.5 (soft labels are
/// binarised for the ratios); a token or view is predicted relevant when its sigmoid
/// score is ≥ 0.5 (logit ≥ 0). Ratios are pooled over all examples; a ratio whose
/// denominator is 0 is 1 (no mistake of that kind was possible).
struct EvalMetrics {
  Index examples = 0;
  double intra_loss = 0.0;       ///< mean over examples of L_intra (a sum over tokens)
  double inter_loss = 0.0;       ///< mean over examples of L_inter
  double aux_loss = 0.0;         ///< λ1·inter_loss + λ2·intra_loss
  double token_recall = 0.0;     ///< TP / (TP + FN) over tokens
  double token_precision = 0.0;  ///< TP / (TP + FP) over tokens
  /// Per example, take its k = #relevant tokens with the largest intra logits (ties: the
  /// smaller index, docs/semantics.md) and count the relevant ones; Σ hits / Σ k. Threshold-free:
  /// it asks whether the ranking the pruner uses puts the relevant tokens first.
  double topk_recall = 0.0;
  double view_accuracy = 0.0;  ///< fraction of (example, view) pairs with the right side of 0.5
};

/// Metrics of `heads` on `data` (see EvalMetrics).
/// @throws InvalidArgument as `Dataset::validate`, or for bad weights.
template <class Scalar>
EvalMetrics evaluate(const Heads<Scalar>& heads, const Dataset<Scalar>& data,
                     const AuxLossWeights& weights = {}) {
  weights.validate();
  data.validate(heads);
  const ViewLayout& layout = data.layout;
  const Index n = layout.num_tokens();
  const Index v = layout.num_views();
  const Index d = heads.token_dim();
  const Index dc = data.has_cls() ? data.examples.front().cls.cols() : d;
  detail::AuxBatch<Scalar> batch;
  batch.resize(1, n, d, v, dc);
  EvalMetrics out;
  out.examples = data.size();
  double li = 0.0, le = 0.0;
  std::int64_t tp = 0, fp = 0, fn = 0, hits = 0, relevant = 0, views_right = 0;
  std::vector<Index> order(static_cast<std::size_t>(n));
  for (const Example<Scalar>& e : data.examples) {
    batch.load(layout, 0, e.tokens, e.cls, e.intra_labels, e.inter_labels);
    const AuxLoss loss = detail::forward_batch(heads, batch, weights);
    li += loss.intra;
    le += loss.inter;
    const auto z = batch.intra.output.col(0);
    Index k = 0;
    for (Index i = 0; i < n; ++i) {
      const bool truth = e.intra_labels[i] >= Scalar(0.5);
      const bool pred = z[i] >= Scalar(0);
      tp += truth && pred;
      fp += !truth && pred;
      fn += truth && !pred;
      k += truth;
    }
    std::iota(order.begin(), order.end(), Index(0));
    std::partial_sort(order.begin(), order.begin() + k, order.end(),
                      [&z](Index a, Index b) { return z[a] > z[b] || (z[a] == z[b] && a < b); });
    for (Index i = 0; i < k; ++i) hits += e.intra_labels[order[std::size_t(i)]] >= Scalar(0.5);
    relevant += k;
    for (Index j = 0; j < v; ++j)
      views_right += (batch.inter.output(0, j) >= Scalar(0)) == (e.inter_labels[j] >= Scalar(0.5));
  }
  const auto ratio = [](std::int64_t num, std::int64_t den) {
    return den == 0 ? 1.0 : double(num) / double(den);
  };
  out.intra_loss = li / double(out.examples);
  out.inter_loss = le / double(out.examples);
  out.aux_loss = weights.lambda_inter * out.inter_loss + weights.lambda_intra * out.intra_loss;
  out.token_recall = ratio(tp, tp + fn);
  out.token_precision = ratio(tp, tp + fp);
  out.topk_recall = ratio(hits, relevant);
  out.view_accuracy = ratio(views_right, std::int64_t(out.examples) * v);
  return out;
}

// ------------------------------------------------------------------------------------
// Fitting on frozen features
// ------------------------------------------------------------------------------------

/// Settings of `fit`.
struct TrainOptions {
  Index epochs = 10;
  Index batch_size = 16;  ///< observations per minibatch; the last one may be smaller
  double learning_rate = 1e-3;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double eps = 1e-8;
  double weight_decay = 0.0;  ///< 0 = off; see AdamOptions
  bool decoupled_weight_decay = false;
  double lambda_inter = 0.1;  ///< λ1
  double lambda_intra = 0.1;  ///< λ2
  std::uint64_t seed = 0;     ///< shuffling seed
  bool shuffle = true;        ///< false: every epoch visits the examples in order
  /// Early stopping on the held-out L_aux (needs a held-out set; 0 = off): an epoch
  /// *improves* when its held-out aux_loss is below the best so far minus `min_delta`
  /// (the first epoch always does); training stops after `patience` epochs in a row
  /// that do not improve. The best epoch is the last one that improved.
  Index patience = 0;
  double min_delta = 0.0;  ///< ≥ 0; the improvement an epoch must beat the best by
  /// When training ends (all epochs, or stopped early), put back the weights of the best
  /// epoch (needs a held-out set). false: the heads are those of the last epoch.
  bool keep_best = false;

  /// Whether fit needs a held-out set for these options.
  bool needs_heldout() const noexcept { return patience > 0 || keep_best; }

  AdamOptions adam() const {
    AdamOptions a;
    a.learning_rate = learning_rate;
    a.beta1 = beta1;
    a.beta2 = beta2;
    a.eps = eps;
    a.weight_decay = weight_decay;
    a.decoupled_weight_decay = decoupled_weight_decay;
    return a;
  }
  AuxLossWeights loss_weights() const { return AuxLossWeights{lambda_inter, lambda_intra}; }

  /// @throws InvalidArgument when a value is out of its range.
  void validate() const {
    BFA_CHECK(epochs >= 0, "epochs=", epochs, " must be >= 0");
    detail::check_limit(epochs, kMaxEpochs, "epochs", "kMaxEpochs");
    BFA_CHECK(batch_size >= 1, "batch_size=", batch_size, " must be >= 1");
    BFA_CHECK(patience >= 0, "patience=", patience, " must be >= 0 (0: no early stopping)");
    BFA_CHECK(std::isfinite(min_delta) && min_delta >= 0.0, "min_delta=", min_delta,
              " must be a finite number >= 0");
    adam().validate();
    loss_weights().validate();
  }
};

/// What `fit` reports after each epoch.
struct EpochReport {
  Index epoch = 0;                     ///< 1 … epochs
  std::int64_t steps = 0;              ///< Adam steps taken so far
  double train_loss = 0.0;             ///< mean L_aux per observation over the epoch's minibatches
  std::optional<EvalMetrics> heldout;  ///< after the epoch, when a held-out set was given
  /// The best epoch so far by the held-out aux_loss (TrainOptions::patience's rule: the
  /// last epoch that improved); 0 without a held-out set.
  Index best_epoch = 0;
  /// Epochs in a row, up to this one, that did not improve (0: this one improved).
  Index epochs_without_improvement = 0;
};

/// Called after each epoch (progress lines, early stopping by the caller's own flag).
using EpochCallback = std::function<void(const EpochReport&)>;

namespace detail {
/// Uniform integer in [0, bound), bound ≥ 1, by rejection: unbiased, and the same draws on
/// every standard library (std::uniform_int_distribution's mapping is unspecified).
inline std::uint64_t uniform_below(std::mt19937_64& rng, std::uint64_t bound) noexcept {
  const std::uint64_t threshold = (std::uint64_t(0) - bound) % bound;  // 2^64 mod bound
  for (;;) {
    const std::uint64_t r = rng();
    if (r >= threshold) return r % bound;
  }
}

/// Fisher–Yates shuffle with `uniform_below`.
inline void shuffle(std::vector<Index>& order, std::mt19937_64& rng) noexcept {
  for (std::size_t i = order.size(); i > 1; --i) {
    const std::size_t j = std::size_t(uniform_below(rng, i));
    std::swap(order[i - 1], order[j]);
  }
}
}  // namespace detail

/// Trains both heads on frozen features with minibatch Adam on (1/B) Σ_b L_aux(b).
///
/// Each epoch visits every example once, in an order drawn from a std::mt19937_64 seeded
/// once with `options.seed` (a fresh Fisher–Yates permutation per epoch); consecutive
/// runs of `batch_size` examples form the minibatches, one Adam step each. The result is a
/// pure function of (heads, data, options): the same inputs give bitwise identical weights.
///
/// @param[in,out] heads    the starting heads (e.g. Heads<Scalar>::random), updated in place
/// @param[in]     train    training examples
/// @param[in]     options  epochs, batch size, Adam, λ1, λ2, seed
/// @param[in]     heldout  when not null, evaluated after every epoch
/// @param[in]     on_epoch when set, called after every epoch
/// @return one report per epoch run: fewer than options.epochs when early stopping
///         (options.patience) ended training; with options.keep_best the heads are then
///         those of the report's best_epoch
/// @throws InvalidArgument (before any update) when the options, the data or the held-out
///         data do not fit the heads, or when patience or keep_best is set without a
///         held-out set.
template <class Scalar>
std::vector<EpochReport> fit(Heads<Scalar>& heads, const Dataset<Scalar>& train,
                             const TrainOptions& options, const Dataset<Scalar>* heldout = nullptr,
                             const EpochCallback& on_epoch = {}) {
  options.validate();
  train.validate(heads);
  if (heldout != nullptr) heldout->validate(heads);
  BFA_CHECK(heldout != nullptr || !options.needs_heldout(), "patience=", options.patience,
            " and keep_best=", options.keep_best ? "true" : "false",
            " judge epochs by the held-out loss, but no held-out set was given");
  const AuxLossWeights weights = options.loss_weights();
  const ViewLayout& layout = train.layout;
  const Index n = layout.num_tokens();
  const Index v = layout.num_views();
  const Index d = heads.token_dim();
  const Index dc = train.has_cls() ? train.examples.front().cls.cols() : d;
  const Index count = train.size();

  Adam<Scalar> adam(options.adam());
  std::mt19937_64 rng(options.seed);
  std::vector<Index> order(static_cast<std::size_t>(count));
  detail::AuxBatch<Scalar> batch;
  HeadsGradient<Scalar> grad;
  std::vector<EpochReport> history;
  history.reserve(static_cast<std::size_t>(options.epochs));
  double best_loss = 0.0;
  Index best_epoch = 0, stale = 0;
  std::optional<Heads<Scalar>> best_heads;
  for (Index epoch = 1; epoch <= options.epochs; ++epoch) {
    std::iota(order.begin(), order.end(), Index(0));
    if (options.shuffle) detail::shuffle(order, rng);
    double loss_sum = 0.0;
    for (Index start = 0; start < count; start += options.batch_size) {
      const Index b = std::min(options.batch_size, count - start);
      batch.resize(b, n, d, v, dc);
      for (Index i = 0; i < b; ++i) {
        const Example<Scalar>& e = train.examples[std::size_t(order[std::size_t(start + i)])];
        batch.load(layout, i, e.tokens, e.cls, e.intra_labels, e.inter_labels);
      }
      loss_sum += detail::forward_batch(heads, batch, weights).total * double(b);
      detail::backward_batch<Scalar>(heads, batch, weights, grad, nullptr, nullptr);
      adam.step(heads, grad);
    }
    EpochReport report;
    report.epoch = epoch;
    report.steps = adam.steps();
    report.train_loss = loss_sum / double(count);
    if (heldout != nullptr) {
      report.heldout = evaluate(heads, *heldout, weights);
      const double loss = report.heldout->aux_loss;
      // A NaN loss never improves (the comparison is false).
      if (best_epoch == 0 ? !std::isnan(loss) : loss < best_loss - options.min_delta) {
        best_loss = loss;
        best_epoch = epoch;
        stale = 0;
        if (options.keep_best) best_heads = heads;
      } else {
        ++stale;
      }
      report.best_epoch = best_epoch;
      report.epochs_without_improvement = stale;
    }
    history.push_back(report);
    if (on_epoch) on_epoch(history.back());
    if (options.patience > 0 && stale >= options.patience) break;
  }
  if (options.keep_best && best_heads) heads = std::move(*best_heads);
  return history;
}

extern template EvalMetrics evaluate<float>(const Heads<float>&, const Dataset<float>&,
                                            const AuxLossWeights&);
extern template EvalMetrics evaluate<double>(const Heads<double>&, const Dataset<double>&,
                                             const AuxLossWeights&);
extern template std::vector<EpochReport> fit<float>(Heads<float>&, const Dataset<float>&,
                                                    const TrainOptions&, const Dataset<float>*,
                                                    const EpochCallback&);
extern template std::vector<EpochReport> fit<double>(Heads<double>&, const Dataset<double>&,
                                                     const TrainOptions&, const Dataset<double>*,
                                                     const EpochCallback&);

}  // namespace bfa
