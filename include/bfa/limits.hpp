#pragma once
/// @file limits.hpp
/// The largest sizes the library accepts (docs/semantics.md, "Size limits"). Every count
/// and product formed from a caller's sizes is checked against these before it is used
/// (detail/checked.hpp); beyond a limit the call throws InvalidArgument naming the
/// quantity, its value and the limit, instead of overflowing, allocating without bound or
/// working for hours. Each is far above the VLA shapes the library serves (pi0: 3 views
/// of 16x16, D = 1152; RDT: 6 views of 27x27) and low enough that the scratch they imply
/// stays addressable. A size within the limits can still fail with std::bad_alloc on a
/// machine without the memory.

#include <Eigen/Core>

namespace bfa {

using Index = Eigen::Index;  // as in tensor.hpp

/// V, the views of one layout.
inline constexpr Index kMaxViews = Index(1) << 10;  // 1024
/// H_v and W_v, each side of a view's patch grid.
inline constexpr Index kMaxGridSide = Index(1) << 16;  // 65,536
/// N = Σ N_v, the tokens of one observation.
inline constexpr Index kMaxTokens = Index(1) << 22;  // 4,194,304
/// N_v of one view with spatial adaptive weighting on. SAW sums over every pair of a
/// view's tokens, N_v² multiply-adds per call (and once at construction): 16,384 tokens
/// (e.g. a 128x128 grid) cost ~2.7·10⁸ per call, a 1000x1000 grid would cost 10¹² (an
/// hour at the limit of one core). Larger views need SAW off (SawOptions::enabled).
inline constexpr Index kMaxSawViewTokens = Index(1) << 14;  // 16,384
/// D, D_c and every width of an MLP head (the inter head's input V·D_c included).
inline constexpr Index kMaxFeatures = Index(1) << 20;  // 1,048,576
/// PrunerOptions::max_batch, the observations of one prune_batch.
inline constexpr Index kMaxBatch = Index(1) << 16;  // 65,536
/// PrunerOptions::threads, the team of prune_batch.
inline constexpr Index kMaxThreads = 256;
/// TrainOptions::epochs (the history of one entry per epoch is reserved up front).
inline constexpr Index kMaxEpochs = Index(1) << 20;  // 1,048,576
/// Bytes of one buffer the library sizes from the caller's numbers at configuration
/// (a Pruner's batch of selections, an MLP layer's weights, an MLP workspace).
inline constexpr Index kMaxScratchBytes = Index(1) << 34;  // 16 GiB

}  // namespace bfa
