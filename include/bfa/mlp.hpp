#pragma once
/// @file mlp.hpp
/// `Mlp<Scalar>`: the affine chain both importance heads are made of (docs/semantics.md).
///
/// L >= 1 layers y = W x + b with W stored [out, in] as torch.nn.Linear stores it, one
/// activation between consecutive layers and none after the last. The forward pass runs
/// over all token rows at once, one GEMM per layer, into caller memory, with every
/// intermediate buffer in a `Workspace` sized once.

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <random>
#include <string>
#include <string_view>
#include <type_traits>
#include <unsupported/Eigen/SpecialFunctions>
#include <vector>

#include "bfa/detail/checked.hpp"
#include "bfa/detail/dispatch.hpp"
#include "bfa/detail/gemm.hpp"
#include "bfa/error.hpp"
#include "bfa/limits.hpp"
#include "bfa/precision.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// The activation between consecutive layers.
enum class Activation {
  relu,       ///< max(x, 0)
  gelu,       ///< x·Φ(x), the exact erf form (torch.nn.GELU())
  gelu_tanh,  ///< tanh approximation (torch.nn.GELU(approximate="tanh"))
  silu,       ///< x·σ(x)
};

inline const char* to_string(Activation a) noexcept {
  switch (a) {
    case Activation::relu:
      return "relu";
    case Activation::gelu:
      return "gelu";
    case Activation::gelu_tanh:
      return "gelu_tanh";
    case Activation::silu:
      return "silu";
  }
  return "?";
}

/// Parses "relu", "gelu", "gelu_tanh" (or "gelu-tanh") and "silu".
/// @throws InvalidArgument naming the value and the accepted ones.
inline Activation parse_activation(std::string_view name) {
  if (name == "relu") return Activation::relu;
  if (name == "gelu") return Activation::gelu;
  if (name == "gelu_tanh" || name == "gelu-tanh") return Activation::gelu_tanh;
  if (name == "silu") return Activation::silu;
  detail::fail<InvalidArgument>(
      detail::concat("activation '", name, "' is unknown (relu, gelu, gelu_tanh, silu are)"));
}

/// Applies `a` elementwise, in place, to an assignable Eigen array expression.
template <class Derived>
void activate_inplace(Activation a, Eigen::ArrayBase<Derived>& x) noexcept {
  using S = typename Derived::Scalar;
  switch (a) {
    case Activation::relu:
      x = x.max(S(0));
      break;
    case Activation::gelu:
      x = S(0.5) * x * (S(1) + (x * S(M_SQRT1_2)).erf());
      break;
    case Activation::gelu_tanh: {
      const S k = S(0.7978845608028654);  // sqrt(2/pi)
      x = S(0.5) * x * (S(1) + (k * (x + S(0.044715) * x.cube())).tanh());
      break;
    }
    case Activation::silu:
      x = x * x.logistic();
      break;
  }
}

/// Scalar form of `activate_inplace`, for oracles, gradients and tests.
template <class S>
S activate(Activation a, S x) noexcept {
  switch (a) {
    case Activation::relu:
      return x > S(0) ? x : S(0);
    case Activation::gelu:
      return S(0.5) * x * (S(1) + std::erf(x * S(M_SQRT1_2)));
    case Activation::gelu_tanh:
      return S(0.5) * x * (S(1) + std::tanh(S(0.7978845608028654) * (x + S(0.044715) * x * x * x)));
    case Activation::silu:
      return x / (S(1) + std::exp(-x));
  }
  return x;
}

/// Numerically stable logistic sigmoid.
template <class S>
S sigmoid(S z) noexcept {
  if (z >= S(0)) return S(1) / (S(1) + std::exp(-z));
  const S e = std::exp(z);
  return e / (S(1) + e);
}

/// One affine layer, y = W x + b.
template <class Scalar>
struct Linear {
  RowMatrixX<Scalar> weight;  ///< [out, in]
  VectorX<Scalar> bias;       ///< [out]
  Index in_features() const noexcept { return weight.cols(); }
  Index out_features() const noexcept { return weight.rows(); }
};

/// A multilayer perceptron: Linear, act, Linear, act, ..., Linear.
/// @note Thread safety: const methods may run concurrently, each with its own Workspace.
template <class Scalar>
class Mlp {
  static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>,
                "Mlp computes in float or double");

 public:
  /// Scratch for `forward` over up to `max_rows` rows; see `make_workspace`.
  class Workspace {
   public:
    Workspace() = default;
    Index max_rows() const noexcept { return max_rows_; }
    /// The GEMMs' arithmetic (make_workspace's `precision`).
    HeadPrecision precision() const noexcept { return precision_; }

   private:
    friend class Mlp;
    Index max_rows_ = 0;
    HeadPrecision precision_ = HeadPrecision::fp32;
    RowMatrixX<Scalar> ping_, pong_;  // hidden activations, [max_rows, max hidden width]
    std::vector<detail::LayerGemm<Scalar>> gemms_;
  };

  Mlp() = default;

  /// @throws InvalidArgument when there is no layer, a bias length differs from its
  ///         layer's output count, or layer k's out differs from layer k+1's in.
  Mlp(std::vector<Linear<Scalar>> layers, Activation activation)
      : layers_(std::move(layers)), activation_(activation) {
    BFA_CHECK(!layers_.empty(), "an MLP needs at least one layer (got 0)");
    for (std::size_t k = 0; k < layers_.size(); ++k) {
      const Linear<Scalar>& l = layers_[k];
      BFA_CHECK(l.weight.rows() >= 1 && l.weight.cols() >= 1, "layer ", k, " has weight shape [",
                l.weight.rows(), ", ", l.weight.cols(), "]; both must be >= 1");
      BFA_CHECK(l.weight.rows() <= kMaxFeatures && l.weight.cols() <= kMaxFeatures, "layer ", k,
                " has weight shape [", l.weight.rows(), ", ", l.weight.cols(),
                "] but a width may be at most kMaxFeatures = ", kMaxFeatures);
      BFA_CHECK(l.bias.size() == l.weight.rows(), "layer ", k, " has ", l.weight.rows(),
                " outputs but its bias has ", l.bias.size(), " entries");
      if (k + 1 < layers_.size()) {
        BFA_CHECK(layers_[k + 1].weight.cols() == l.weight.rows(), "layer ", k, " has ",
                  l.weight.rows(), " outputs but layer ", k + 1, " expects ",
                  layers_[k + 1].weight.cols(), " inputs");
      }
    }
  }

  /// A seeded MLP with torch.nn.Linear's default initialisation (weights and biases
  /// uniform in ±1/sqrt(in)), `widths` = {in, hidden..., out}. For tests, benchmarks and
  /// the demo; the same seed gives the same weights on every platform.
  static Mlp random(const std::vector<Index>& widths, Activation activation, std::uint64_t seed) {
    BFA_CHECK(widths.size() >= 2, "an MLP needs at least 2 widths {in, out} (got ", widths.size(),
              ")");
    std::mt19937_64 rng(seed);
    auto uniform = [&rng](double bound) {
      // 53 random bits to [0, 1): the same on every standard library.
      const double u = static_cast<double>(rng() >> 11) * 0x1.0p-53;
      return (2.0 * u - 1.0) * bound;
    };
    std::vector<Linear<Scalar>> layers;
    for (std::size_t k = 0; k + 1 < widths.size(); ++k) {
      BFA_CHECK(widths[k] >= 1 && widths[k + 1] >= 1, "MLP width ", k, " or ", k + 1, " is < 1 (",
                widths[k], ", ", widths[k + 1], ")");
      BFA_CHECK(widths[k] <= kMaxFeatures && widths[k + 1] <= kMaxFeatures, "MLP width ", k, " or ",
                k + 1, " (", widths[k], ", ", widths[k + 1],
                ") is above kMaxFeatures = ", kMaxFeatures);
      detail::checked_mul(detail::checked_mul(widths[k + 1], widths[k], "an MLP layer's weights"),
                          Index(sizeof(Scalar)), "an MLP layer's weights in bytes",
                          kMaxScratchBytes, "kMaxScratchBytes");
      Linear<Scalar> l;
      l.weight.resize(widths[k + 1], widths[k]);
      l.bias.resize(widths[k + 1]);
      const double bound = 1.0 / std::sqrt(static_cast<double>(widths[k]));
      for (Index i = 0; i < l.weight.size(); ++i) l.weight.data()[i] = Scalar(uniform(bound));
      for (Index i = 0; i < l.bias.size(); ++i) l.bias[i] = Scalar(uniform(bound));
      layers.push_back(std::move(l));
    }
    return Mlp(std::move(layers), activation);
  }

  Index depth() const noexcept { return static_cast<Index>(layers_.size()); }
  Index in_features() const noexcept { return layers_.empty() ? 0 : layers_.front().in_features(); }
  Index out_features() const noexcept {
    return layers_.empty() ? 0 : layers_.back().out_features();
  }
  Activation activation() const noexcept { return activation_; }
  const Linear<Scalar>& layer(Index k) const noexcept { return layers_[std::size_t(k)]; }
  Linear<Scalar>& layer(Index k) noexcept { return layers_[std::size_t(k)]; }
  const std::vector<Linear<Scalar>>& layers() const noexcept { return layers_; }
  /// Widest hidden layer (0 for a single layer).
  Index max_hidden_width() const noexcept {
    Index w = 0;
    for (std::size_t k = 0; k + 1 < layers_.size(); ++k) w = std::max(w, layers_[k].out_features());
    return w;
  }
  /// True when every weight and bias is finite.
  bool all_finite() const noexcept {
    for (const auto& l : layers_)
      if (!l.weight.allFinite() || !l.bias.allFinite()) return false;
    return true;
  }

  /// Allocates the scratch for forward passes over up to `max_rows` rows.
  /// @param precision  the GEMMs' arithmetic (precision.hpp); bf16 and int8 need float
  ///                   and keep a converted copy of the weights in the workspace, so a
  ///                   workspace made before the weights change keeps the old ones
  /// @throws InvalidArgument for bf16/int8 in an Mlp<double>
  Workspace make_workspace(Index max_rows, HeadPrecision precision = HeadPrecision::fp32) const {
    BFA_CHECK(max_rows >= 0, "max_rows=", max_rows, " must be >= 0");
    BFA_CHECK((precision == HeadPrecision::fp32 || std::is_same_v<Scalar, float>),
              "head precision ", to_string(precision),
              " needs float heads, but these compute in double");
    Workspace ws;
    ws.max_rows_ = max_rows;
    ws.precision_ = precision;
    const Index h = max_hidden_width();
    detail::checked_mul(detail::checked_mul(max_rows, std::max(h, in_features()),
                                            "an MLP workspace (rows x width)"),
                        Index(sizeof(Scalar)), "an MLP workspace in bytes", kMaxScratchBytes,
                        "kMaxScratchBytes");
    ws.ping_.resize(max_rows, h);
    ws.pong_.resize(max_rows, h);
    ws.gemms_.resize(layers_.size());
    for (std::size_t k = 0; k < layers_.size(); ++k)
      ws.gemms_[k].reserve(max_rows, layers_[k].out_features(), layers_[k].in_features(), precision,
                           layers_[k].weight.data());
    return ws;
  }

  /// Logits of every row: y = f(x).
  /// @param[in]  x   rows x in_features, row-major, any row stride (not copied)
  /// @param[out] y   rows x out_features, row-major, any row stride
  /// @param[in,out] ws  from make_workspace(m) with m >= rows; not shared between threads
  /// Allocation-free.
  ///
  /// A last layer with one output (the intra head's) is fused with the activation before
  /// it: each block of hidden rows is activated and dotted with the last weight row while
  /// it is in L1, instead of a second pass over the whole hidden matrix and a GEMM with a
  /// one-column result.
  void forward(const Scalar* x, Index x_stride, Index rows, Scalar* y, Index y_stride,
               Workspace& ws) const noexcept {
    BFA_ASSERT(rows <= ws.max_rows_);
    const Scalar* in = x;
    Index in_stride = x_stride;
    for (std::size_t k = 0; k < layers_.size(); ++k) {
      const Linear<Scalar>& l = layers_[k];
      const bool last = k + 1 == layers_.size();
      RowMatrixX<Scalar>& buf = (k % 2 == 0) ? ws.ping_ : ws.pong_;
      Scalar* out = last ? y : buf.data();
      const Index out_stride = last ? y_stride : buf.cols();
      RowMap<Scalar> o(out, rows, l.out_features(), Eigen::OuterStride<>(out_stride));
      // The GEMM accumulates onto the bias, with either backend: a BLAS GEMM with
      // beta = 0 would zero y first (OpenBLAS does, in a pass of its own), so writing the
      // bias costs that pass and saves adding it later.
      o.rowwise() = l.bias.transpose();
      ws.gemms_[k].run(in, in_stride, rows, l.weight.data(), out, out_stride);
      if (!last && k + 2 == layers_.size() && layers_[k + 1].out_features() == 1) {
        activate_and_dot(o, layers_[k + 1], y, y_stride);
        return;
      }
      if (!last) activate_hidden(o);
      in = out;
      in_stride = out_stride;
    }
  }

  /// Convenience overload on Eigen views (no copy for row-major inputs).
  void forward(const ConstRowRef<Scalar>& x, RowRef<Scalar> y, Workspace& ws) const {
    BFA_CHECK(x.cols() == in_features(), "input has ", x.cols(), " columns but the MLP expects ",
              in_features());
    BFA_CHECK(y.rows() == x.rows() && y.cols() == out_features(), "output is ", y.rows(), " x ",
              y.cols(), " but should be ", x.rows(), " x ", out_features());
    BFA_CHECK(x.rows() <= ws.max_rows(), "input has ", x.rows(), " rows but the workspace holds ",
              ws.max_rows());
    forward(x.data(), x.outerStride(), x.rows(), y.data(), y.outerStride(), ws);
  }

  /// Allocating convenience: returns rows x out_features logits.
  RowMatrixX<Scalar> forward(const ConstRowRef<Scalar>& x) const {
    Workspace ws = make_workspace(x.rows());
    RowMatrixX<Scalar> y(x.rows(), out_features());
    forward(x, y, ws);
    return y;
  }

 private:
  // The activation in place on rows of a hidden layer: GELU in float on the kernel set
  // chosen at run time (detail::Kernels::gelu_float, the same bits on every set), the
  // others through Eigen (activate_inplace).
  template <class Rows>
  void activate_hidden(Rows& h) const noexcept {
    if constexpr (std::is_same_v<Scalar, float>) {
      if (activation_ == Activation::gelu) {
        const auto gelu = detail::kernels().gelu_float;
        if (h.outerStride() == h.cols()) {
          gelu(h.data(), h.rows() * h.cols());
        } else {
          for (Index i = 0; i < h.rows(); ++i) gelu(h.data() + i * h.outerStride(), h.cols());
        }
        return;
      }
    }
    auto a = h.array();
    activate_inplace(activation_, a);
  }

  // y[i] = b + w · act(h[i]) for every row i of h: the last layer, with one output.
  void activate_and_dot(RowMap<Scalar>& h, const Linear<Scalar>& l, Scalar* y,
                        Index y_stride) const noexcept {
    constexpr Index kBlock = 16;  // 16 rows of a 256-wide hidden layer: 16 KB
    const auto w = l.weight.row(0);
    const Scalar b = l.bias[0];
    for (Index r0 = 0; r0 < h.rows(); r0 += kBlock) {
      auto block = h.middleRows(r0, std::min(kBlock, h.rows() - r0));
      activate_hidden(block);
      for (Index i = 0; i < block.rows(); ++i) y[(r0 + i) * y_stride] = b + block.row(i).dot(w);
    }
  }

  std::vector<Linear<Scalar>> layers_;
  Activation activation_ = Activation::gelu;
};

extern template class Mlp<float>;
extern template class Mlp<double>;

}  // namespace bfa
