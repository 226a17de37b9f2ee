#pragma once
/// @file train.hpp
/// Training support for the two importance heads (docs/training.md): the BCE auxiliary losses of
/// BFA++ post-training, their gradients with respect to every head parameter and to the
/// encoder outputs (token rows and summary vectors), Adam, and fitting the heads on
/// frozen features.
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
#include <cstdint>
#include <functional>
#include <limits>
#include <numeric>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/layout.hpp"
#include "bfa/limits.hpp"
#include "bfa/mlp.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

namespace detail {
/// Wraps a parameter type so that it takes no part in template argument deduction: the
/// free functions below deduce Scalar from the heads alone and convert everything else
/// (an Eigen matrix to a Ref, say) as a non-template function would.
template <class T>
struct nondeduced {
  using type = T;
};
template <class T>
using nondeduced_t = typename nondeduced<T>::type;
}  // namespace detail

// ------------------------------------------------------------------------------------
// Losses and elementwise derivatives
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

/// Derivative of the activation at pre-activation x:
/// - relu: 1 for x > 0, else 0 (0 at the kink, as torch does);
/// - gelu: Φ(x) + x·φ(x), φ the standard normal density;
/// - gelu_tanh: with u = k(x + 0.044715x³), k = √(2/π):
///   ½(1 + tanh u) + ½x(1 − tanh²u)·k(1 + 3·0.044715x²);
/// - silu: σ(x)(1 + x(1 − σ(x))).
template <class S>
S activation_derivative(Activation a, S x) noexcept {
  switch (a) {
    case Activation::relu:
      return x > S(0) ? S(1) : S(0);
    case Activation::gelu: {
      const S cdf = S(0.5) * (S(1) + std::erf(x * S(M_SQRT1_2)));
      const S pdf = S(0.3989422804014327) * std::exp(S(-0.5) * x * x);  // 1/sqrt(2 pi)
      return cdf + x * pdf;
    }
    case Activation::gelu_tanh: {
      const S k = S(0.7978845608028654);  // sqrt(2/pi)
      const S c = S(0.044715);
      const S t = std::tanh(k * (x + c * x * x * x));
      return S(0.5) * (S(1) + t) + S(0.5) * x * (S(1) - t * t) * k * (S(1) + S(3) * c * x * x);
    }
    case Activation::silu: {
      const S s = sigmoid(x);
      return s * (S(1) + x * (S(1) - s));
    }
  }
  return S(1);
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
// Forward with a tape, backward through an Mlp
// ------------------------------------------------------------------------------------

/// Gradient of a scalar loss with respect to an Mlp's parameters: one Linear per layer,
/// same shapes ([out, in] weight, [out] bias).
template <class Scalar>
using MlpGradient = std::vector<Linear<Scalar>>;

/// What `mlp_backward` needs from a forward pass over `rows` input rows.
template <class Scalar>
struct MlpTape {
  RowMatrixX<Scalar> input;              ///< rows × in, a copy of the forward's input
  std::vector<RowMatrixX<Scalar>> pre;   ///< hidden layer k's pre-activation, rows × out_k
  std::vector<RowMatrixX<Scalar>> post;  ///< act(pre[k]), rows × out_k (next layer's input)
  RowMatrixX<Scalar> output;             ///< logits, rows × out_{L−1}
};

namespace detail {
/// The forward pass on `tape.input` (already filled), recording every layer.
template <class Scalar>
void run_forward(const Mlp<Scalar>& mlp, MlpTape<Scalar>& tape) {
  const std::size_t depth = mlp.layers().size();
  tape.pre.resize(depth - 1);
  tape.post.resize(depth - 1);
  const RowMatrixX<Scalar>* in = &tape.input;
  for (std::size_t k = 0; k < depth; ++k) {
    const Linear<Scalar>& l = mlp.layers()[k];
    RowMatrixX<Scalar>& z = k + 1 == depth ? tape.output : tape.pre[k];
    z.noalias() = *in * l.weight.transpose();
    z.rowwise() += l.bias.transpose();
    if (k + 1 < depth) {
      tape.post[k] = z;
      auto a = tape.post[k].array();
      activate_inplace(mlp.activation(), a);
      in = &tape.post[k];
    }
  }
}
}  // namespace detail

/// Forward pass that keeps what the backward pass needs.
/// @param[in]  x     rows × in_features, row-major, any row stride (copied into the tape)
/// @param[out] tape  resized as needed; `tape.output` holds the rows × out_features logits
/// @throws InvalidArgument when x's width differs from the Mlp's input width.
/// Matches `Mlp::forward` to rounding (both are Eigen GEMMs, blocked differently).
template <class Scalar>
void mlp_forward(const Mlp<Scalar>& mlp, const detail::nondeduced_t<ConstRowRef<Scalar>>& x,
                 MlpTape<Scalar>& tape) {
  BFA_CHECK(mlp.depth() >= 1, "the MLP has no layer");
  BFA_CHECK(x.cols() == mlp.in_features(), "input has ", x.cols(), " columns but the MLP expects ",
            mlp.in_features());
  tape.input = x;
  detail::run_forward(mlp, tape);
}

/// Backward pass: given G = ∂L/∂output (rows × out), the chain rule layer by layer from
/// the last, with A_{−1} = input, A_k = act(Z_k), Δ_{L−1} = G:
///
///     ∂L/∂W_k = Δ_kᵀ · A_{k−1}        ∂L/∂b_k = Σ_rows Δ_k
///     Δ_{k−1} = (Δ_k · W_k) ⊙ act′(Z_{k−1})      ∂L/∂input = Δ_0 · W_0
///
/// @param[in]  tape      from `mlp_forward` with the same Mlp
/// @param[in]  d_output  rows × out_features, ∂L/∂logits
/// @param[out] grad      overwritten, one Linear per layer (resized as needed)
/// @param[out] d_input   when not null, overwritten with ∂L/∂input (rows × in_features);
///                       null skips the first layer's input GEMM
/// @throws InvalidArgument when the tape or d_output do not fit the Mlp.
template <class Scalar>
void mlp_backward(const Mlp<Scalar>& mlp, const MlpTape<Scalar>& tape,
                  const detail::nondeduced_t<ConstRowRef<Scalar>>& d_output,
                  MlpGradient<Scalar>& grad, RowMatrixX<Scalar>* d_input = nullptr) {
  const std::size_t depth = mlp.layers().size();
  BFA_CHECK(depth >= 1, "the MLP has no layer");
  BFA_CHECK(tape.pre.size() + 1 == depth && tape.post.size() + 1 == depth, "the tape records ",
            tape.post.size() + 1, " layers but the MLP has ", depth);
  BFA_CHECK(tape.input.cols() == mlp.in_features(), "the tape's input has ", tape.input.cols(),
            " columns but the MLP expects ", mlp.in_features());
  BFA_CHECK(d_output.rows() == tape.input.rows() && d_output.cols() == mlp.out_features(),
            "d_output is ", d_output.rows(), " x ", d_output.cols(), " but should be ",
            tape.input.rows(), " x ", mlp.out_features());
  grad.resize(depth);
  RowMatrixX<Scalar> delta = d_output;
  RowMatrixX<Scalar> next;
  for (std::size_t k = depth; k-- > 0;) {
    const Linear<Scalar>& l = mlp.layers()[k];
    const RowMatrixX<Scalar>& a_prev = k == 0 ? tape.input : tape.post[k - 1];
    grad[k].weight.noalias() = delta.transpose() * a_prev;
    grad[k].bias = delta.colwise().sum().transpose();
    if (k > 0) {
      next.noalias() = delta * l.weight;
      const Activation act = mlp.activation();
      next.array() *= tape.pre[k - 1].array().unaryExpr(
          [act](Scalar z) { return activation_derivative(act, z); });
      delta.swap(next);
    } else if (d_input != nullptr) {
      d_input->noalias() = delta * l.weight;
    }
  }
}

/// Gradient with respect to both heads, mirroring `Heads<Scalar>` layer for layer.
template <class Scalar>
struct HeadsGradient {
  MlpGradient<Scalar> intra;
  MlpGradient<Scalar> inter;

  /// Zeros of the heads' shapes.
  static HeadsGradient zeros_like(const Heads<Scalar>& heads) {
    HeadsGradient g;
    for (const auto& l : heads.intra.layers())
      g.intra.push_back({RowMatrixX<Scalar>::Zero(l.weight.rows(), l.weight.cols()),
                         VectorX<Scalar>::Zero(l.bias.size())});
    for (const auto& l : heads.inter.layers())
      g.inter.push_back({RowMatrixX<Scalar>::Zero(l.weight.rows(), l.weight.cols()),
                         VectorX<Scalar>::Zero(l.bias.size())});
    return g;
  }

  /// Σ of every squared entry (for gradient-norm logging and clipping by the caller).
  double squared_norm() const noexcept {
    double s = 0.0;
    for (const auto* part : {&intra, &inter})
      for (const auto& l : *part)
        s += double(l.weight.squaredNorm()) + double(l.bias.squaredNorm());
    return s;
  }
};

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
// Adam
// ------------------------------------------------------------------------------------

/// Adam's hyper-parameters (Kingma & Ba; PyTorch's defaults).
struct AdamOptions {
  double learning_rate = 1e-3;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double eps = 1e-8;
  /// 0 = off. Applied to every parameter, biases included, as torch.optim does.
  double weight_decay = 0.0;
  /// false: L2 as torch.optim.Adam (g ← g + wd·θ, before the moments);
  /// true: decoupled as torch.optim.AdamW (θ ← θ − lr·wd·θ, outside the moments).
  bool decoupled_weight_decay = false;

  /// @throws InvalidArgument when a value is out of its range.
  void validate() const {
    BFA_CHECK(std::isfinite(learning_rate) && learning_rate > 0.0, "learning_rate=", learning_rate,
              " must be finite and > 0");
    BFA_CHECK(beta1 >= 0.0 && beta1 < 1.0, "beta1=", beta1, " must lie in [0, 1)");
    BFA_CHECK(beta2 >= 0.0 && beta2 < 1.0, "beta2=", beta2, " must lie in [0, 1)");
    BFA_CHECK(std::isfinite(eps) && eps > 0.0, "eps=", eps, " must be finite and > 0");
    BFA_CHECK(std::isfinite(weight_decay) && weight_decay >= 0.0, "weight_decay=", weight_decay,
              " must be finite and >= 0");
  }
};

/// Bias-corrected Adam. At step t, for each parameter θ with gradient g:
///
///     m ← β1·m + (1 − β1)·g          v ← β2·v + (1 − β2)·g²
///     θ ← θ − (lr / (1 − β1^t)) · m / (√v / √(1 − β2^t) + eps)
///
/// (PyTorch's arrangement of the same formula). The moments are created, zero, on the
/// first step, one block per parameter array; later steps must pass the same blocks.
/// @note Thread safety: a stateful object; one optimizer per thread.
template <class Scalar>
class Adam {
 public:
  explicit Adam(AdamOptions options = {}) : options_(options) { options_.validate(); }

  const AdamOptions& options() const noexcept { return options_; }
  /// Steps taken so far (t).
  std::int64_t steps() const noexcept { return t_; }
  /// Forgets the moments and the step count.
  void reset() noexcept {
    t_ = 0;
    m_.clear();
    v_.clear();
  }

  /// One update of every weight and bias of both heads (blocks: intra layer 0 weight,
  /// bias, layer 1 …, then the inter layers).
  /// @throws InvalidArgument, before changing anything, when the gradient's layers do not
  ///         match the heads' or the heads' shapes changed since the first step.
  void step(Heads<Scalar>& heads, const HeadsGradient<Scalar>& grad) {
    check_part(heads.intra, grad.intra, "intra");
    check_part(heads.inter, grad.inter, "inter");
    blocks_.clear();
    add_part(heads.intra, grad.intra);
    add_part(heads.inter, grad.inter);
    apply();
  }

  /// One update of a flat parameter vector (a single block).
  /// @throws InvalidArgument, before changing anything, when the sizes differ from each
  ///         other or from the first step's.
  void step(Eigen::Ref<VectorX<Scalar>> params, const Eigen::Ref<const VectorX<Scalar>>& grad) {
    BFA_CHECK(params.size() == grad.size(), "Adam got ", params.size(), " parameters but ",
              grad.size(), " gradient entries");
    blocks_.clear();
    blocks_.push_back({params.data(), grad.data(), params.size()});
    apply();
  }

 private:
  struct Block {
    Scalar* param;
    const Scalar* grad;
    Index size;
  };

  static void check_part(const Mlp<Scalar>& mlp, const MlpGradient<Scalar>& g, const char* name) {
    BFA_CHECK(Index(g.size()) == mlp.depth(), "the ", name, " gradient has ", g.size(),
              " layers but the ", name, " head has ", mlp.depth());
    for (Index k = 0; k < mlp.depth(); ++k) {
      const Linear<Scalar>& p = mlp.layer(k);
      const Linear<Scalar>& q = g[std::size_t(k)];
      BFA_CHECK(q.weight.rows() == p.weight.rows() && q.weight.cols() == p.weight.cols() &&
                    q.bias.size() == p.bias.size(),
                "the ", name, " gradient's layer ", k, " is [", q.weight.rows(), ", ",
                q.weight.cols(), "] + [", q.bias.size(), "] but the head's is [", p.weight.rows(),
                ", ", p.weight.cols(), "] + [", p.bias.size(), "]");
    }
  }

  void add_part(Mlp<Scalar>& mlp, const MlpGradient<Scalar>& g) {
    for (Index k = 0; k < mlp.depth(); ++k) {
      Linear<Scalar>& p = mlp.layer(k);
      const Linear<Scalar>& q = g[std::size_t(k)];
      blocks_.push_back({p.weight.data(), q.weight.data(), p.weight.size()});
      blocks_.push_back({p.bias.data(), q.bias.data(), p.bias.size()});
    }
  }

  /// Checks `blocks_` against the moments, then takes step t + 1 on every block.
  void apply() {
    if (t_ > 0) {
      BFA_CHECK(blocks_.size() == m_.size(), "Adam was set up for ", m_.size(),
                " parameter blocks but this step has ", blocks_.size());
      for (std::size_t b = 0; b < blocks_.size(); ++b)
        BFA_CHECK(m_[b].size() == blocks_[b].size, "Adam's parameter block ", b, " had ",
                  m_[b].size(), " values at the first step but has ", blocks_[b].size, " now");
    } else {
      m_.clear();
      v_.clear();
      for (const Block& blk : blocks_) {
        m_.push_back(VectorX<Scalar>::Zero(blk.size));
        v_.push_back(VectorX<Scalar>::Zero(blk.size));
      }
    }
    ++t_;
    const double t = double(t_);
    const Scalar step_size = Scalar(options_.learning_rate / (1.0 - std::pow(options_.beta1, t)));
    const Scalar sqrt_bc2 = Scalar(std::sqrt(1.0 - std::pow(options_.beta2, t)));
    const Scalar b1 = Scalar(options_.beta1), b2 = Scalar(options_.beta2);
    const Scalar eps = Scalar(options_.eps), wd = Scalar(options_.weight_decay);
    const Scalar lr = Scalar(options_.learning_rate);
    const bool l2 = wd != Scalar(0) && !options_.decoupled_weight_decay;
    const bool decoupled = wd != Scalar(0) && options_.decoupled_weight_decay;
    for (std::size_t b = 0; b < blocks_.size(); ++b) {
      Scalar* p = blocks_[b].param;
      const Scalar* g = blocks_[b].grad;
      Scalar* m = m_[b].data();
      Scalar* v = v_[b].data();
      for (Index i = 0; i < blocks_[b].size; ++i) {
        const Scalar gi = l2 ? g[i] + wd * p[i] : g[i];
        if (decoupled) p[i] -= lr * wd * p[i];
        m[i] = b1 * m[i] + (Scalar(1) - b1) * gi;
        v[i] = b2 * v[i] + (Scalar(1) - b2) * gi * gi;
        p[i] -= step_size * m[i] / (std::sqrt(v[i]) / sqrt_bc2 + eps);
      }
    }
  }

  AdamOptions options_;
  std::int64_t t_ = 0;
  std::vector<VectorX<Scalar>> m_, v_;
  std::vector<Block> blocks_;  // this step's (parameter, gradient) arrays, reused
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

extern template class Adam<float>;
extern template class Adam<double>;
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
