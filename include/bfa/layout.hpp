#pragma once
/// @file layout.hpp
/// `ViewLayout`: V views, each a grid of H_v x W_v patches, stacked view after view
/// (docs/semantics.md): token n of view v sits at (r, c) with n = r*W_v + c, and its global
/// index is g = off_v + n.

#include <cstddef>
#include <initializer_list>
#include <vector>

#include "bfa/detail/checked.hpp"
#include "bfa/error.hpp"
#include "bfa/limits.hpp"
#include "bfa/tensor.hpp"

namespace bfa {

/// The patch grid of one view.
struct Grid {
  Index rows = 0;  ///< H_v
  Index cols = 0;  ///< W_v
  Index size() const noexcept { return rows * cols; }
  friend bool operator==(const Grid& a, const Grid& b) noexcept {
    return a.rows == b.rows && a.cols == b.cols;
  }
  friend bool operator!=(const Grid& a, const Grid& b) noexcept { return !(a == b); }
};

/// Where a global token index lives.
struct TokenPosition {
  Index view = 0;
  Index row = 0;
  Index col = 0;
  Index local = 0;  ///< n = row*W_v + col
};

/// V grids and their offsets in the stacked token matrix.
/// @note Thread safety: immutable after construction.
class ViewLayout {
 public:
  ViewLayout() = default;

  /// @throws InvalidArgument when there is no view, a grid side is < 1, or a size is
  ///         beyond its limit: V > kMaxViews, a side > kMaxGridSide, N > kMaxTokens.
  explicit ViewLayout(std::vector<Grid> grids) : grids_(std::move(grids)) {
    BFA_CHECK(!grids_.empty(), "a layout needs at least one view (V=0)");
    detail::check_limit(Index(grids_.size()), kMaxViews, "the layout's views V", "kMaxViews");
    offsets_.reserve(grids_.size() + 1);
    offsets_.push_back(0);
    for (std::size_t v = 0; v < grids_.size(); ++v) {
      const Grid& g = grids_[v];
      BFA_CHECK(g.rows >= 1 && g.cols >= 1, "view ", v, " has grid ", g.rows, "x", g.cols,
                " but both sides must be >= 1");
      BFA_CHECK(g.rows <= kMaxGridSide && g.cols <= kMaxGridSide, "view ", v, " has grid ", g.rows,
                "x", g.cols, " but a side may be at most kMaxGridSide = ", kMaxGridSide);
      // Both sides <= 2^16: N_v = H·W fits; the running sum is checked.
      offsets_.push_back(detail::checked_add(
          offsets_.back(), g.size(), "N (the tokens of all views)", kMaxTokens, "kMaxTokens"));
    }
  }
  ViewLayout(std::initializer_list<Grid> grids) : ViewLayout(std::vector<Grid>(grids)) {}

  /// V identical grids of H x W (pi0: uniform(3, 16, 16); RDT: uniform(3, 27, 27)).
  static ViewLayout uniform(Index views, Index rows, Index cols) {
    BFA_CHECK(views >= 1, "a layout needs at least one view (V=", views, ")");
    detail::check_limit(views, kMaxViews, "the layout's views V", "kMaxViews");
    return ViewLayout(std::vector<Grid>(static_cast<std::size_t>(views), Grid{rows, cols}));
  }

  Index num_views() const noexcept { return static_cast<Index>(grids_.size()); }
  /// N = sum of N_v.
  Index num_tokens() const noexcept { return offsets_.empty() ? 0 : offsets_.back(); }
  const Grid& grid(Index v) const noexcept { return grids_[static_cast<std::size_t>(v)]; }
  const std::vector<Grid>& grids() const noexcept { return grids_; }
  /// N_v.
  Index view_size(Index v) const noexcept { return grid(v).size(); }
  /// off_v = N_0 + ... + N_{v-1}.
  Index offset(Index v) const noexcept { return offsets_[static_cast<std::size_t>(v)]; }
  bool uniform_grids() const noexcept {
    for (const Grid& g : grids_)
      if (g != grids_.front()) return false;
    return true;
  }

  /// Global index of (view, row, col).
  Index global(Index v, Index r, Index c) const noexcept {
    return offset(v) + r * grid(v).cols + c;
  }

  /// The view that holds global index g (0 <= g < N).
  Index view_of(Index g) const noexcept {
    Index v = 0;
    while (v + 1 < num_views() && g >= offset(v + 1)) ++v;
    return v;
  }

  /// (view, row, col) of global index g.
  /// @throws InvalidArgument when g is outside [0, N).
  TokenPosition locate(Index g) const {
    BFA_CHECK(g >= 0 && g < num_tokens(), "token index ", g, " is outside [0, N=", num_tokens(),
              ")");
    TokenPosition p;
    p.view = view_of(g);
    p.local = g - offset(p.view);
    p.row = p.local / grid(p.view).cols;
    p.col = p.local % grid(p.view).cols;
    return p;
  }

  friend bool operator==(const ViewLayout& a, const ViewLayout& b) noexcept {
    return a.grids_ == b.grids_;
  }

 private:
  std::vector<Grid> grids_;
  std::vector<Index> offsets_;
};

}  // namespace bfa
