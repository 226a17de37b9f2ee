#pragma once
/// @file adam.hpp
/// Adam (and AdamW) for the two importance heads, or for any flat parameter vector, as
/// torch.optim computes it (docs/training.md).

#include <cmath>
#include <cstdint>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/mlp.hpp"
#include "bfa/mlp_backward.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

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

extern template class Adam<float>;
extern template class Adam<double>;

}  // namespace bfa
