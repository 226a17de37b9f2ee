#pragma once
/// @file aux_loss.hpp
/// The BCE auxiliary losses of BFA++ post-training and their gradients with respect to
/// every head parameter and to the encoder outputs (token rows and summary vectors).
///
/// The paper's losses (Sec. "Integration with VLA Post-Training"), with logits z and
/// targets y in [0, 1]:
///
///     BCE(z, y) = max(z, 0) − z·y + log(1 + e^{−|z|})
///     L_intra   = Σ_v Σ_n BCE(z_intra[v,n], y_intra[v,n])      (a sum over all N tokens)
///     L_inter   = (1/V) Σ_v BCE(z_inter[v], y_inter[v])
///     L_aux     = λ1·L_inter + λ2·L_intra                      (λ1 = λ2 = 0.1)
///
/// A batch of B observations has loss (1/B) Σ_b L_aux(b). Everything here is a pure
/// function of its arguments (the tapes carry what a backward pass needs; no global state).
/// docs/training.md has the derivations and the choices made where the paper is silent.

#include <algorithm>
#include <cmath>

#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/layout.hpp"
#include "bfa/mlp.hpp"
#include "bfa/mlp_backward.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

// ------------------------------------------------------------------------------------
// Losses
// ------------------------------------------------------------------------------------

/// Binary cross-entropy of logit z against target y in [0, 1] (soft targets allowed):
/// BCE(z, y) = max(z, 0) − z·y + log1p(e^{−|z|}). Finite for every finite z (no
/// overflow at z = ±1000); equals −y·log σ(z) − (1 − y)·log(1 − σ(z)).
template <class S>
S bce_with_logits(S z, S y) noexcept {
  return std::max(z, S(0)) - z * y + std::log1p(std::exp(-std::abs(z)));
}

/// dBCE/dz = σ(z) − y.
template <class S>
S bce_with_logits_grad(S z, S y) noexcept {
  return sigmoid(z) - y;
}

/// λ1 and λ2 of L_aux = λ1·L_inter + λ2·L_intra (paper default 0.1 each).
struct AuxLossWeights {
  double lambda_inter = 0.1;  ///< λ1
  double lambda_intra = 0.1;  ///< λ2

  /// @throws InvalidArgument when a weight is negative or not finite.
  void validate() const {
    BFA_CHECK(std::isfinite(lambda_inter) && lambda_inter >= 0.0, "lambda_inter=", lambda_inter,
              " must be finite and >= 0");
    BFA_CHECK(std::isfinite(lambda_intra) && lambda_intra >= 0.0, "lambda_intra=", lambda_intra,
              " must be finite and >= 0");
  }
};

/// Loss values, accumulated in double whatever the head's Scalar. For a batch each field
/// is the mean over its observations.
struct AuxLoss {
  double intra = 0.0;  ///< L_intra (sum over the observation's tokens)
  double inter = 0.0;  ///< L_inter (mean over its views)
  double total = 0.0;  ///< L_aux = λ1·inter + λ2·intra
};

// ------------------------------------------------------------------------------------
// L_aux and its gradients
// ------------------------------------------------------------------------------------

/// Everything `aux_loss` differentiates, for one observation.
///
/// With CLS rows the summaries are inputs of their own: backpropagate `tokens_total`
/// (= `tokens`) into the token rows and `summaries` into the CLS rows. With mean
/// summaries c_v = (1/N_v) Σ_{n∈v} t_n, every token of view v also feeds c_v, and
///
///     tokens_total[g] = tokens[g] + summaries[v] / N_v      (g a token of view v)
///
/// is the whole derivative; backpropagate it alone.
template <class Scalar>
struct AuxGradients {
  HeadsGradient<Scalar> heads;      ///< ∂L_aux/∂ every weight and bias
  RowMatrixX<Scalar> tokens;        ///< N × D, ∂L_aux/∂tokens through the intra head only
  RowMatrixX<Scalar> summaries;     ///< V × D_c, ∂L_aux/∂c_v (through the inter head)
  RowMatrixX<Scalar> tokens_total;  ///< N × D, total ∂L_aux/∂tokens (see above)
};

namespace detail {

/// B observations of one layout stacked so that each head runs one GEMM per layer.
template <class Scalar>
struct AuxBatch {
  Index count = 0;                  ///< B
  Index tokens_per_obs = 0;         ///< N
  Index views = 0;                  ///< V
  Index summary_dim = 0;            ///< D_c
  MlpTape<Scalar> intra;            ///< input (B·N) × D
  MlpTape<Scalar> inter;            ///< input B × (V·D_c): row b is [c_0, …, c_{V−1}]
  VectorX<Scalar> intra_labels;     ///< B·N
  RowMatrixX<Scalar> inter_labels;  ///< B × V
  RowMatrixX<Scalar> d_intra;       ///< (B·N) × 1 scratch for ∂L/∂z_intra
  RowMatrixX<Scalar> d_inter;       ///< B × V scratch for ∂L/∂z_inter

  void resize(Index b, Index n, Index d, Index v, Index dc) {
    count = b;
    tokens_per_obs = n;
    views = v;
    summary_dim = dc;
    intra.input.resize(b * n, d);
    inter.input.resize(b, v * dc);
    intra_labels.resize(b * n);
    inter_labels.resize(b, v);
  }

  /// Copies one observation into slot `slot`; `cls` with 0 rows means mean summaries.
  void load(const ViewLayout& layout, Index slot, const ConstRowRef<Scalar>& tokens,
            const ConstRowRef<Scalar>& cls, const Eigen::Ref<const VectorX<Scalar>>& y_intra,
            const Eigen::Ref<const VectorX<Scalar>>& y_inter) {
    const Index n = tokens_per_obs;
    const Index d = intra.input.cols();
    intra.input.middleRows(slot * n, n) = tokens;
    if (cls.rows() == 0) {
      mean_summaries(layout, intra.input.data() + slot * n * d, d, d,
                     inter.input.data() + slot * inter.input.cols());
    } else {
      for (Index v = 0; v < views; ++v)
        inter.input.row(slot).segment(v * summary_dim, summary_dim) = cls.row(v);
    }
    intra_labels.segment(slot * n, n) = y_intra;
    inter_labels.row(slot) = y_inter.transpose();
  }
};

/// Runs both heads over the batch; returns the per-observation mean of the losses.
template <class Scalar>
AuxLoss forward_batch(const Heads<Scalar>& heads, AuxBatch<Scalar>& b, const AuxLossWeights& w) {
  run_forward(heads.intra, b.intra);
  run_forward(heads.inter, b.inter);
  double li = 0.0;
  for (Index i = 0; i < b.intra_labels.size(); ++i)
    li += bce_with_logits(double(b.intra.output(i, 0)), double(b.intra_labels[i]));
  double le = 0.0;
  for (Index r = 0; r < b.count; ++r)
    for (Index v = 0; v < b.views; ++v)
      le += bce_with_logits(double(b.inter.output(r, v)), double(b.inter_labels(r, v)));
  AuxLoss loss;
  loss.intra = li / double(b.count);
  loss.inter = le / double(b.count * b.views);
  loss.total = w.lambda_inter * loss.inter + w.lambda_intra * loss.intra;
  return loss;
}

/// Gradient of the batch loss (1/B) Σ_b L_aux(b), after `forward_batch` on the same batch:
/// ∂/∂z_intra = (λ2/B)(σ(z) − y), ∂/∂z_inter = (λ1/(B·V))(σ(z) − y), then each head's
/// backward. The optional outputs are ∂/∂(stacked token rows) and ∂/∂(inter input rows).
template <class Scalar>
void backward_batch(const Heads<Scalar>& heads, AuxBatch<Scalar>& b, const AuxLossWeights& w,
                    HeadsGradient<Scalar>& grad, RowMatrixX<Scalar>* d_tokens,
                    RowMatrixX<Scalar>* d_summaries) {
  const Scalar si = Scalar(w.lambda_intra / double(b.count));
  const Scalar se = Scalar(w.lambda_inter / double(b.count * b.views));
  b.d_intra.resize(b.intra.output.rows(), 1);
  for (Index i = 0; i < b.d_intra.rows(); ++i)
    b.d_intra(i, 0) = si * bce_with_logits_grad(b.intra.output(i, 0), b.intra_labels[i]);
  b.d_inter.resize(b.count, b.views);
  for (Index r = 0; r < b.count; ++r)
    for (Index v = 0; v < b.views; ++v)
      b.d_inter(r, v) = se * bce_with_logits_grad(b.inter.output(r, v), b.inter_labels(r, v));
  mlp_backward(heads.intra, b.intra, b.d_intra, grad.intra, d_tokens);
  mlp_backward(heads.inter, b.inter, b.d_inter, grad.inter, d_summaries);
}

/// Checks one observation against the layout and the heads; `what` names it in messages
/// ("example 3", "the observation").
template <class Scalar>
void check_observation(const Heads<Scalar>& heads, const ViewLayout& layout, const char* what,
                       Index index, const ConstRowRef<Scalar>& tokens,
                       const ConstRowRef<Scalar>& cls,
                       const Eigen::Ref<const VectorX<Scalar>>& y_intra,
                       const Eigen::Ref<const VectorX<Scalar>>& y_inter) {
  const auto name = [&] { return index < 0 ? concat(what) : concat(what, " ", index); };
  const Index n = layout.num_tokens();
  const Index v = layout.num_views();
  BFA_CHECK(tokens.rows() == n, name(), " has ", tokens.rows(),
            " token rows but the layout has N=", n);
  BFA_CHECK(tokens.cols() == heads.token_dim(), name(), " has tokens with D=", tokens.cols(),
            " but the intra head expects ", heads.token_dim());
  BFA_CHECK(cls.rows() == 0 || cls.rows() == v, name(), " has ", cls.rows(),
            " CLS rows but the layout has V=", v, " (give V rows, or none for mean summaries)");
  BFA_CHECK(cls.rows() == 0 || cls.cols() >= 1, name(), " has CLS rows of width ", cls.cols(),
            " but D_c must be >= 1");
  heads.validate_for(layout, tokens.cols(), cls.rows() == 0 ? 0 : cls.cols());
  BFA_CHECK(y_intra.size() == n, name(), " has ", y_intra.size(),
            " intra labels but the layout has N=", n);
  BFA_CHECK(y_inter.size() == v, name(), " has ", y_inter.size(),
            " inter labels but the layout has V=", v);
  for (Index i = 0; i < n; ++i)
    BFA_CHECK(y_intra[i] >= Scalar(0) && y_intra[i] <= Scalar(1), name(), " has intra label ", i,
              " = ", y_intra[i], " but labels must lie in [0, 1]");
  for (Index i = 0; i < v; ++i)
    BFA_CHECK(y_inter[i] >= Scalar(0) && y_inter[i] <= Scalar(1), name(), " has inter label ", i,
              " = ", y_inter[i], " but labels must lie in [0, 1]");
}

}  // namespace detail

/// L_aux of one observation and, when `gradients` is not null, all its derivatives.
///
/// @param[in] heads         intra (D → 1) and inter (V·D_c → V) heads
/// @param[in] layout        the V grids; N = layout.num_tokens()
/// @param[in] tokens        N × D, view-major raster order, any row stride
/// @param[in] cls           V × D_c CLS rows, or an empty matrix (0 rows): the summaries
///                          are then the per-view token means (D_c = D)
/// @param[in] intra_labels  N targets in [0, 1] (0/1 or soft)
/// @param[in] inter_labels  V targets in [0, 1]
/// @param[in] weights       λ1, λ2
/// @param[out] gradients    when not null, overwritten (see AuxGradients)
/// @throws InvalidArgument naming the quantity and both values on any shape mismatch or a
///         label outside [0, 1].
/// @note Thread safety: reads only its arguments; concurrent calls are safe.
template <class Scalar>
AuxLoss aux_loss(const Heads<Scalar>& heads, const ViewLayout& layout,
                 const detail::nondeduced_t<ConstRowRef<Scalar>>& tokens,
                 const detail::nondeduced_t<ConstRowRef<Scalar>>& cls,
                 const detail::nondeduced_t<Eigen::Ref<const VectorX<Scalar>>>& intra_labels,
                 const detail::nondeduced_t<Eigen::Ref<const VectorX<Scalar>>>& inter_labels,
                 const AuxLossWeights& weights = {}, AuxGradients<Scalar>* gradients = nullptr) {
  weights.validate();
  detail::check_observation(heads, layout, "the observation", -1, tokens, cls, intra_labels,
                            inter_labels);
  const Index v = layout.num_views();
  const Index dc = cls.rows() == 0 ? tokens.cols() : cls.cols();
  detail::AuxBatch<Scalar> batch;
  batch.resize(1, layout.num_tokens(), tokens.cols(), v, dc);
  batch.load(layout, 0, tokens, cls, intra_labels, inter_labels);
  const AuxLoss loss = detail::forward_batch(heads, batch, weights);
  if (gradients != nullptr) {
    RowMatrixX<Scalar> d_inter_input;  // 1 × (V·D_c), [∂c_0, …, ∂c_{V−1}]
    detail::backward_batch(heads, batch, weights, gradients->heads, &gradients->tokens,
                           &d_inter_input);
    gradients->summaries = Eigen::Map<const RowMatrixX<Scalar>>(d_inter_input.data(), v, dc);
    gradients->tokens_total = gradients->tokens;
    if (cls.rows() == 0) {
      for (Index k = 0; k < v; ++k) {
        const Index nv = layout.view_size(k);
        gradients->tokens_total.middleRows(layout.offset(k), nv).rowwise() +=
            gradients->summaries.row(k) / Scalar(nv);
      }
    }
  }
  return loss;
}

extern template AuxLoss aux_loss<float>(const Heads<float>&, const ViewLayout&,
                                        const ConstRowRef<float>&, const ConstRowRef<float>&,
                                        const Eigen::Ref<const VectorX<float>>&,
                                        const Eigen::Ref<const VectorX<float>>&,
                                        const AuxLossWeights&, AuxGradients<float>*);
extern template AuxLoss aux_loss<double>(const Heads<double>&, const ViewLayout&,
                                         const ConstRowRef<double>&, const ConstRowRef<double>&,
                                         const Eigen::Ref<const VectorX<double>>&,
                                         const Eigen::Ref<const VectorX<double>>&,
                                         const AuxLossWeights&, AuxGradients<double>*);

}  // namespace bfa
