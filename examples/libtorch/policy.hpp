#pragma once
/// @file policy.hpp
/// A pi0- or RDT-shaped TorchScript policy (make_policies.py writes them) and its control
/// step, the way a C++ runtime runs it on LibTorch with bfa between the vision encoder
/// and the backbone:
///
///   images --encode--> tokens (N x 1152, f32 or bf16, LibTorch's memory)
///          --bfa (bfa_step.hpp)--> K tokens + their position ids (pi0) or position
///            embeddings (RDT) --backbone--> actions

#include <torch/script.h>

#include <string>
#include <vector>

#include "bfa/layout.hpp"
#include "bfa_step.hpp"
#include "options.hpp"
#include "timing.hpp"

namespace policy_step {

/// One policy loaded from DIR (DIR/<policy>.pt and DIR/<policy>_heads.safetensors) with
/// seeded inputs (images, language, state, noise) that every step reuses.
class Policy {
 public:
  /// @throws std::invalid_argument (bfa::InvalidArgument) when `policy` is neither pi0
  ///         nor rdt; whatever torch::jit::load throws for a missing or bad module.
  Policy(std::string policy, const std::string& dir, bool bf16);

  /// RDT: the runtime's cache holds the previous frame's tokens (encoded at the last
  /// step); this primes it with the encoding of `previous_images_`.
  void reset_history();

  const std::string& policy() const { return policy_; }
  const std::vector<long>& depths() const { return depths_; }
  Index num_tokens() const { return n_; }
  torch::ScalarType token_dtype() const { return bf16_ ? torch::kBFloat16 : module_dtype(); }
  torch::ScalarType module_dtype() const;

  /// Configures bfa for one β: heads from the file, K from (N_v, α, β), K-row tensors.
  Pruning make_pruning(double beta) const;

  /// One control step; returns the actions.
  torch::Tensor step(Mode mode, Pruning& p, Times& t);

  /// RDT: also run the backbone the way the published inference code does (the
  /// condition's K/V projected in every denoising step), timed as `act_reference`.
  bool kv_per_step = false;
  torch::Tensor last_actions_reference;
  /// The process CPU time of each component of the last step (the fields of Times).
  Times last_cpu;

  // For the check: what the step saw.
  torch::Tensor last_tokens;
  torch::Tensor images() const { return images_; }
  torch::Tensor lang() const { return lang_; }
  torch::Tensor state() const { return state_; }
  torch::Tensor noise() const { return noise_; }

 private:
  torch::Tensor encode_raw(const torch::Tensor& images);

  // pi0: the encoder output is the token matrix. RDT: the runtime keeps the previous
  // frame's tokens (encoded one step ago) and appends the current frame's.
  torch::Tensor encode_step();

  std::string policy_;
  bool bf16_;
  torch::jit::script::Module module_;
  std::string heads_path_;
  std::vector<long> depths_;
  Index views_ = 0, grid_ = 0, n_ = 0;
  bfa::ViewLayout layout_;
  torch::Tensor images_, previous_images_, lang_, state_, noise_;
  torch::Tensor full_positions_, suffix_positions_, image_pos_, buffer_;
};

}  // namespace policy_step
