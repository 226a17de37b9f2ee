#pragma once
// The per-episode files that `bfa annotate` writes and `bfa train` / `bfa viz timeline`
// read (docs/file-formats.md, "Episode files"):
//
//   labels    patch.{e} [F, N] and view.{e} [F, V], F32 0/1      metadata grids (required)
//   features  tokens.{e} [F, N, D], optional cls.{e} [F, V, D_c]  metadata grids (required)
//
// e is the episode number (the box and phase files' first column), F its frame count,
// N = Σ H_v·W_v and V the number of grids in `grids` ("16x16,16x16,16x16"). Token row
// (f, g) is frame f's token g in the global view-major raster order (docs/semantics.md,
// "Geometry and inputs").

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "bfa/annotate.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/layout.hpp"
#include "bfa/tensor.hpp"

namespace bfa::cli {

/// Parses "AxB" (two integers >= 1) or, when `allow_single`, "A" (B = A). Returns false
/// and leaves a and b untouched when the text is anything else.
bool parse_pair(const std::string& text, Index& a, Index& b, bool allow_single = false);

/// Parses a comma-separated list of "HxW" grids. Returns false, with `error` saying which
/// item is wrong, when the text is not such a list.
bool parse_grids(const std::string& text, std::vector<Grid>& grids, std::string& error);

/// A comma-separated list of integers >= min_value (an empty text gives none); an item
/// "-" becomes `dash` when that is given. @throws UsageError naming `option` and the item.
std::vector<Index> parse_index_list(const std::string& text, const char* option, Index min_value,
                                    std::optional<Index> dash = std::nullopt);

/// "16x16,16x16,16x16".
std::string format_grids(const ViewLayout& layout);

/// Splits "a,b,c" at commas (an empty text gives one empty item).
std::vector<std::string> split_commas(const std::string& text);

/// Episode labels with their layout, as `annotate` makes them.
struct LabelsFile {
  std::string name;                     ///< the path, for messages
  ViewLayout layout;                    ///< from the metadata key `grids`
  std::vector<EpisodeLabels> episodes;  ///< ascending episode numbers
};

/// Writes `patch.{e}`, `view.{e}` (F32) for every episode and the metadata `grids`
/// plus `extra` (informational keys).
/// @throws InvalidArgument when an episode's matrices do not fit the layout; IoError when
///         the file cannot be written.
void save_labels(const std::string& path, const ViewLayout& layout,
                 const std::vector<EpisodeLabels>& episodes,
                 const std::map<std::string, std::string>& extra = {});

/// Reads a labels file and checks it: `grids` present and valid, every `patch.{e}` has a
/// `view.{e}` and the other way round, shapes [F, N] and [F, V] with the same F >= 1,
/// values in [0, 1]. @throws FormatError naming the file; IoError when it cannot be read.
LabelsFile load_labels(const std::string& path);

/// A features file: validated on opening (every tensor's shape against `grids`), read
/// one episode at a time so that a tool which needs one episode does not convert all.
/// @note Thread safety: immutable after `open`; concurrent reads are safe.
class FeaturesFile {
 public:
  /// Maps and validates the file.
  /// @throws FormatError naming the file and the tensor: `grids` missing or invalid; a
  ///         `tokens.{e}` not [F, N, D] with F, D >= 1; episodes whose D differ; a
  ///         `cls.{e}` without `tokens.{e}` or not [F, V, D_c]; cls on some episodes only;
  ///         no episode at all. IoError when the file cannot be read.
  static FeaturesFile open(const std::string& path);

  const std::string& name() const noexcept { return file_.name(); }
  const ViewLayout& layout() const noexcept { return layout_; }
  Index token_dim() const noexcept { return token_dim_; }
  /// D_c of the CLS rows, or 0 when the file has none (summaries are token means).
  Index cls_dim() const noexcept { return cls_dim_; }
  /// Episode numbers, ascending.
  const std::vector<Index>& episodes() const noexcept { return episodes_; }
  bool has_episode(Index e) const { return frames_.count(e) != 0; }
  /// F of episode e. @throws InvalidArgument when the file has no such episode.
  Index frames(Index e) const;
  /// Episode e's tokens as F·N x D: rows f·N … f·N + N − 1 are frame f.
  RowMatrixX<float> tokens(Index e) const;
  /// Episode e's CLS rows as F·V x D_c (0 x 0 when the file has none).
  RowMatrixX<float> cls(Index e) const;

 private:
  explicit FeaturesFile(io::SafetensorsFile file) : file_(std::move(file)) {}
  io::SafetensorsFile file_;
  ViewLayout layout_;
  Index token_dim_ = 0;
  Index cls_dim_ = 0;
  std::vector<Index> episodes_;
  std::map<Index, Index> frames_;
};

/// Checks that features and labels describe the same data: the same grids, the same
/// episodes and the same frame count per episode.
/// @throws InvalidArgument naming both files and both values, e.g. "episode 3 has 120
///         frames in features.safetensors but 118 in labels.safetensors".
void check_agreement(const FeaturesFile& features, const LabelsFile& labels);

}  // namespace bfa::cli
