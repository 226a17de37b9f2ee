#pragma once
/// @file detail/gemm.hpp
/// Y += X · Wᵀ for one affine layer, with every buffer owned by the caller.
///
/// Eigen's `Y.noalias() = X * W.transpose()` allocates its packing buffers on each
/// call once they pass EIGEN_STACK_ALLOCATION_LIMIT, which the per-step call must not do.
/// This wrapper builds Eigen's blocking object once (`reserve`, at configuration) and then
/// drives Eigen's own GEMM kernel with it, so the arithmetic is Eigen's and the call is
/// allocation-free. With BFA_WITH_BLAS the same call goes to cblas_?gemm.

#include <Eigen/Core>
#include <memory>
#include <type_traits>

#ifdef BFA_WITH_BLAS
#include <cblas.h>
// OpenBLAS's thread count (a process-wide setting), declared weak: present in every
// OpenBLAS, absent from other CBLAS libraries.
extern "C" void openblas_set_num_threads(int) __attribute__((weak));
#endif

#include "bfa/tensor.hpp"

namespace bfa::detail {

template <class Scalar>
class LayerGemm {
  static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>);
  // Result row-major: Eigen solves it as the transposed column-major problem, and the
  // blocking type says so (its first argument is the storage order of the result).
  using Blocking =
      Eigen::internal::gemm_blocking_space<Eigen::RowMajor, Scalar, Scalar, Eigen::Dynamic,
                                           Eigen::Dynamic, Eigen::Dynamic, 1, false>;
  using Kernel =
      Eigen::internal::general_matrix_matrix_product<Index, Scalar, Eigen::RowMajor, false, Scalar,
                                                     Eigen::ColMajor, false, Eigen::RowMajor, 1>;

 public:
  LayerGemm() = default;
  LayerGemm(LayerGemm&&) noexcept = default;
  LayerGemm& operator=(LayerGemm&&) noexcept = default;

  /// Sizes the packing buffers for up to `rows` input rows of width `in` and `out`
  /// outputs. Calls with fewer rows reuse them; allocates.
  void reserve(Index rows, Index out, Index in) {
    rows_ = rows;
    out_ = out;
    in_ = in;
#ifdef BFA_WITH_BLAS
    // One thread inside each GEMM: OpenBLAS's threaded split rounds differently from its
    // single-thread kernel, and prune_batch runs its own team (docs/performance.md).
    if (openblas_set_num_threads != nullptr) openblas_set_num_threads(1);
#else
    blocking_ = std::make_unique<Blocking>(rows, out, in, 1, true);
    blocking_->allocateAll();
#endif
  }

  Index reserved_rows() const noexcept {
    return rows_;
  }

  /// y[rows, out] += x[rows, in] · w[out, in]ᵀ. `w` is row-major [out, in] with row
  /// stride `in` (torch.nn.Linear's layout); x and y are row-major with the given strides.
  void run(const Scalar* x, Index x_stride, Index rows, const Scalar* w, Scalar* y,
           Index y_stride) noexcept {
    multiply(x, x_stride, rows, w, y, y_stride, Scalar(1));
  }

  /// y[rows, out] = x[rows, in] · w[out, in]ᵀ (y is only written).
  void assign(const Scalar* x, Index x_stride, Index rows, const Scalar* w, Scalar* y,
              Index y_stride) noexcept {
#ifndef BFA_WITH_BLAS
    RowMap<Scalar>(y, rows, out_, Eigen::OuterStride<>(y_stride)).setZero();
#endif
    multiply(x, x_stride, rows, w, y, y_stride, Scalar(0));
  }

 private:
  // y = x · wᵀ + beta · y, beta 0 or 1 (Eigen's kernel always adds: `assign` zeroed y).
  void multiply(const Scalar* x, Index x_stride, Index rows, const Scalar* w, Scalar* y,
                Index y_stride, [[maybe_unused]] Scalar beta) noexcept {
    BFA_ASSERT(rows <= rows_);
    if (rows == 0) return;
    if (rows == 1) {  // one input row (the inter head): a matrix-vector product
      gemv(x, w, y, beta);
      return;
    }
#ifdef BFA_WITH_BLAS
    if constexpr (std::is_same_v<Scalar, float>) {
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, int(rows), int(out_), int(in_), 1.0f, x,
                  int(x_stride), w, int(in_), beta, y, int(y_stride));
    } else {
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasTrans, int(rows), int(out_), int(in_), 1.0, x,
                  int(x_stride), w, int(in_), beta, y, int(y_stride));
    }
#else
    // Wᵀ read as a column-major [in, out] matrix with outer stride `in`: no transpose copy.
    Kernel::run(rows, out_, in_, x, x_stride, w, in_, y, 1, y_stride, Scalar(1), *blocking_,
                nullptr);
#endif
  }

  // y[out] = w[out, in] · x[in] + beta · y: no packing, no allocation.
  void gemv(const Scalar* x, const Scalar* w, Scalar* y,
            [[maybe_unused]] Scalar beta) const noexcept {
#ifdef BFA_WITH_BLAS
    if constexpr (std::is_same_v<Scalar, float>) {
      cblas_sgemv(CblasRowMajor, CblasNoTrans, int(out_), int(in_), 1.0f, w, int(in_), x, 1, beta,
                  y, 1);
    } else {
      cblas_dgemv(CblasRowMajor, CblasNoTrans, int(out_), int(in_), 1.0, w, int(in_), x, 1, beta, y,
                  1);
    }
#else
    Eigen::Map<VectorX<Scalar>, Eigen::Unaligned> yv(y, out_);
    yv.noalias() += Eigen::Map<const RowMatrixX<Scalar>, Eigen::Unaligned>(w, out_, in_) *
                    Eigen::Map<const VectorX<Scalar>, Eigen::Unaligned>(x, in_);
#endif
  }

  Index rows_ = 0;
  Index out_ = 0;
  Index in_ = 0;
#ifndef BFA_WITH_BLAS
  std::unique_ptr<Blocking> blocking_;
#endif
};

}  // namespace bfa::detail
