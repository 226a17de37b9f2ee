#pragma once
/// @file io/tokens.hpp
/// Token dumps and score files (docs/file-formats.md), the inputs of `bfa prune` and `bfa select`.
///
/// Tokens: `tokens.{v}` [H_v, W_v, D] for v = 0 … V−1 (the grid is the tensor's shape),
/// optional `cls` [V, D_c]. Scores: `intra.{v}` [H_v, W_v] sigmoid scores, `inter` [V].

#include <string>

#include "bfa/io/safetensors.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa::io {

/// One observation's encoder output.
template <class Scalar>
struct TokenFile {
  ViewLayout layout;
  RowMatrixX<Scalar> tokens;  ///< N x D, views stacked, raster order
  RowMatrixX<Scalar> cls;     ///< V x D_c, or 0 x 0 when the file has no `cls`
};

/// Scores for selection alone.
template <class Scalar>
struct ScoreFile {
  ViewLayout layout;
  std::vector<Scalar> intra;  ///< N, views stacked, raster order
  std::vector<Scalar> inter;  ///< V
};

/// Reads `tokens.0 … tokens.{V-1}` (consecutive from 0; all with the same D) and `cls`.
/// @throws FormatError naming the file, the tensor and the expected shape.
template <class Scalar>
TokenFile<Scalar> load_tokens(const SafetensorsFile& file);
template <class Scalar>
TokenFile<Scalar> load_tokens(const std::string& path);

/// Reads `intra.0 … intra.{V-1}` and `inter` [V].
template <class Scalar>
ScoreFile<Scalar> load_scores(const SafetensorsFile& file);
template <class Scalar>
ScoreFile<Scalar> load_scores(const std::string& path);

/// Writers for the same layouts (tests, the demo, debugging dumps).
template <class Scalar>
void save_tokens(const std::string& path, const ViewLayout& layout,
                 const RowMatrixX<Scalar>& tokens, const RowMatrixX<Scalar>* cls = nullptr,
                 Dtype stored = Dtype::F32);
template <class Scalar>
void save_scores(const std::string& path, const ViewLayout& layout, const Scalar* intra,
                 const Scalar* inter, Dtype stored = Dtype::F32);

}  // namespace bfa::io
