#pragma once
/// @file io/weights.hpp
/// Intra-IP and Inter-IP heads ↔ safetensors, PyTorch `state_dict` names (docs/file-formats.md):
/// `intra.{k}.weight` [out, in], `intra.{k}.bias` [out], `inter.{k}.weight`,
/// `inter.{k}.bias`, where k are the torch.nn.Sequential indices of the Linear layers
/// (Sequential(Linear, GELU, Linear) gives k = 0 and 2). `__metadata__["activation"]`
/// names the activation (default `gelu`). Heads trained next to a policy in PyTorch and
/// saved with `safetensors.torch.save_file(model.state_dict())` load with no conversion.

#include <optional>
#include <string>

#include "bfa/heads.hpp"
#include "bfa/io/safetensors.hpp"

namespace bfa::io {

/// What `load_heads` checks beyond the file's own consistency.
struct HeadsExpectation {
  Index token_dim = 0;    ///< D the intra head must read (0: not checked)
  Index num_views = 0;    ///< V the inter head must produce (0: not checked)
  Index summary_dim = 0;  ///< D_c (0: not checked)
};

/// Reads both heads from a validated file.
///
/// Layers are the Linear indices k found under each prefix, in increasing k (gaps are
/// the activation modules between them). A missing bias (Linear(bias=False)) is zeros.
/// Checked, with errors naming the tensor and the expected shape: weights are 2-D and
/// biases 1-D of the weight's out; layer k's out equals the next layer's in; intra ends
/// in 1 output; inter's input is a multiple of its V outputs; every value is finite;
/// the activation is known; names under `intra.`/`inter.` are well formed. Other tensors
/// (the rest of a policy's state_dict) are ignored.
/// @throws FormatError naming the file.
template <class Scalar>
Heads<Scalar> load_heads(const SafetensorsFile& file, const HeadsExpectation& expect = {});

/// Maps and reads `path`.
template <class Scalar>
Heads<Scalar> load_heads(const std::string& path, const HeadsExpectation& expect = {});

/// Adds the heads' tensors (Sequential indices 0, 2, 4, …) and the activation metadata.
template <class Scalar>
void add_heads(SafetensorsWriter& writer, const Heads<Scalar>& heads, Dtype stored = Dtype::F32);

/// Writes a heads file that `load_heads` (and PyTorch's load_state_dict) reads back.
template <class Scalar>
void save_heads(const std::string& path, const Heads<Scalar>& heads, Dtype stored = Dtype::F32);

}  // namespace bfa::io
