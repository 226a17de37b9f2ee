#pragma once
/// @file mlp_backward.hpp
/// The backward pass of an `Mlp` (mlp.hpp) and of both heads: a forward pass that records
/// what the chain rule needs (`MlpTape`), `mlp_backward` from ∂L/∂logits to every weight,
/// bias and (optionally) the input rows, the activations' derivatives, and the gradient
/// types that mirror `Mlp` and `Heads` layer for layer. Any scalar loss of the logits can
/// be differentiated with them; aux_loss.hpp uses them for BFA++'s auxiliary loss.
/// docs/training.md has the derivations.

#include <cmath>
#include <cstddef>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/heads.hpp"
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
// Elementwise derivatives
// ------------------------------------------------------------------------------------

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

}  // namespace bfa
