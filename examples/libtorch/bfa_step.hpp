#pragma once
/// @file bfa_step.hpp
/// bfa's part of the step, on LibTorch's tensors: the per-β configuration (`Pruning`:
/// the pruner, the selector and the K-row tensors the backbone reads, allocated once),
/// and the two ways a step reaches the K kept rows. Every tensor the backbone sees has
/// the same shape step after step.
///
///   prune:             bfa::Pruner reads the encoder's tokens in place and runs the heads;
///   select_and_gather: the heads ran elsewhere (TorchScript), bfa::Selector turns their
///                      scores into the kept indices, then the kept rows are gathered.
///
/// Both write the kept tokens into `Pruning::tokens` and, as the policy needs, pi0's
/// position ids of the kept tokens (`positions`) or RDT's position embeddings of the kept
/// rows (`pos_embed`, a bfa::SideArray of `image_pos`). The tensors are host (CPU)
/// tensors, float32 or bfloat16, read through bfa::TokenMap views without a copy.

#include <torch/script.h>

#include <memory>

#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"

namespace policy_step {

using bfa::Index;

/// What bfa needs per configuration (β): the pruner, the selector of the scores mode,
/// and the K-row tensors the backbone reads, allocated once.
struct Pruning {
  double beta;
  std::unique_ptr<bfa::Pruner<float>> pruner;
  std::unique_ptr<bfa::Selector<float>> selector;
  bfa::BasicSelection<float> selection;
  torch::Tensor tokens;     // K x 1152, the encoder's dtype
  torch::Tensor positions;  // pi0: K + L position ids (int64); undefined for RDT
  torch::Tensor pos_embed;  // RDT: K x 2048 position embeddings (module dtype); undefined for pi0
  Index k = 0;
};

/// The pruned step's bfa part: Pruner::prune on `tokens` (N x 1152, f32 or bf16), the K
/// kept rows into p.tokens; RDT: the kept rows of `image_pos` (N x 2048) into
/// p.pos_embed; pi0: the kept indices into p.positions. No allocation.
void prune(const torch::Tensor& tokens, const torch::Tensor& image_pos, Pruning& p);

/// The scores step's bfa part: Selector::select on the heads' scores (`intra`: N float32,
/// `inter`: V float32, contiguous), then the kept rows of `tokens` (and RDT's
/// `image_pos`) gathered into p's tensors as `prune` writes them. No allocation.
void select_and_gather(const torch::Tensor& tokens, const torch::Tensor& intra,
                       const torch::Tensor& inter, const torch::Tensor& image_pos, Pruning& p);

}  // namespace policy_step
