/// @file bfa_step.cpp
/// bfa on LibTorch's memory (bfa_step.hpp): the tokens are read in place (at::BFloat16
/// and Eigen::bfloat16 are the same 16 bits), the K kept rows land in p.tokens.

#include "bfa_step.hpp"

#include <cstdint>
#include <vector>

namespace policy_step {
namespace {

template <class T>
bfa::TokenMap<T> view_of(const torch::Tensor& t) {
  return bfa::TokenMap<T>(reinterpret_cast<const T*>(t.data_ptr()), t.size(0), t.size(1),
                          t.stride(0));
}
template <class T>
bfa::MutableTokenMap<T> mutable_view_of(torch::Tensor& t) {
  return bfa::MutableTokenMap<T>(reinterpret_cast<T*>(t.data_ptr()), t.size(0), t.size(1),
                                 t.stride(0));
}

// RDT's position embeddings (the module's dtype, bf16 or f32) as the side array of the
// kept rows.
bfa::SideArray position_embeddings(const torch::Tensor& image_pos, torch::Tensor& pos_embed) {
  if (image_pos.scalar_type() == torch::kBFloat16)
    return bfa::SideArray(view_of<Eigen::bfloat16>(image_pos),
                          mutable_view_of<Eigen::bfloat16>(pos_embed));
  return bfa::SideArray(view_of<float>(image_pos), mutable_view_of<float>(pos_embed));
}

template <class T>
void prune_as(const torch::Tensor& tokens, const torch::Tensor& image_pos, Pruning& p) {
  if (!p.pos_embed.defined()) {  // pi0
    p.pruner->prune(view_of<T>(tokens), mutable_view_of<T>(p.tokens));
  } else {
    p.pruner->prune(view_of<T>(tokens), mutable_view_of<T>(p.tokens),
                    {position_embeddings(image_pos, p.pos_embed)});
  }
}

// pi0's position ids of the kept image tokens are their original indices (language
// tokens keep theirs, N + j, written once).
void write_positions(Pruning& p, const std::vector<Index>& kept) {
  if (!p.positions.defined()) return;  // RDT
  std::int64_t* pos = p.positions.data_ptr<std::int64_t>();
  for (Index i = 0; i < p.k; ++i) pos[i] = kept[std::size_t(i)];
}

template <class T>
void gather_as(const torch::Tensor& tokens, const torch::Tensor& image_pos, Pruning& p) {
  const std::vector<Index>& kept = p.selection.kept;
  bfa::gather_rows(view_of<T>(tokens), kept.data(), p.k, mutable_view_of<T>(p.tokens));
  if (p.pos_embed.defined())  // RDT
    bfa::gather(position_embeddings(image_pos, p.pos_embed), kept.data(), p.k, 0, 0);
}

}  // namespace

void prune(const torch::Tensor& tokens, const torch::Tensor& image_pos, Pruning& p) {
  if (tokens.scalar_type() == torch::kBFloat16) {
    prune_as<Eigen::bfloat16>(tokens, image_pos, p);
  } else {
    prune_as<float>(tokens, image_pos, p);
  }
  write_positions(p, p.pruner->selection().kept);
}

void select_and_gather(const torch::Tensor& tokens, const torch::Tensor& intra,
                       const torch::Tensor& inter, const torch::Tensor& image_pos, Pruning& p) {
  p.selector->select(intra.data_ptr<float>(), inter.data_ptr<float>(), p.selection);
  if (tokens.scalar_type() == torch::kBFloat16) {
    gather_as<Eigen::bfloat16>(tokens, image_pos, p);
  } else {
    gather_as<float>(tokens, image_pos, p);
  }
  write_positions(p, p.selection.kept);
}

}  // namespace policy_step
