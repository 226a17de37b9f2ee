#pragma once
/// @file detail/gemm.hpp
/// Y += X · Wᵀ for one affine layer, with every buffer owned by the caller.
///
/// Eigen's `Y.noalias() = X * W.transpose()` allocates its packing buffers on each
/// call once they pass EIGEN_STACK_ALLOCATION_LIMIT, which the per-step call must not do.
/// This wrapper builds Eigen's blocking object once (`reserve`, at configuration) and then
/// drives Eigen's own GEMM kernel with it, so the arithmetic is Eigen's and the call is
/// allocation-free. With BFA_WITH_BLAS the same call goes to cblas_?gemm.
///
/// A float layer may instead run in reduced precision (HeadPrecision, detail/quant.hpp):
/// `reserve` then takes the weights and keeps their converted copy (bf16-rounded floats,
/// bf16 packed for the `vdpbf16ps` kernel, or packed int8 with per-channel scales) and the
/// per-call scratch, so `run` stays allocation-free and reads its own copy, not the `w` it
/// is given. The layer keeps the kernel table of its `reserve` (quant_kernels()), whose
/// packing its copy follows.

#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <memory>
#include <type_traits>
#include <vector>

#ifdef BFA_WITH_BLAS
#include <cblas.h>
// OpenBLAS's thread count (a process-wide setting), declared weak: present in every
// OpenBLAS, absent from other CBLAS libraries.
extern "C" void openblas_set_num_threads(int) __attribute__((weak));
#endif

#include "bfa/detail/quant.hpp"
#include "bfa/error.hpp"
#include "bfa/precision.hpp"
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
  LayerGemm(const LayerGemm&) = delete;
  LayerGemm& operator=(const LayerGemm&) = delete;

  /// Sizes the packing buffers for up to `rows` input rows of width `in` and `out`
  /// outputs. Calls with fewer rows reuse them; allocates. With a precision other than
  /// fp32 (float only), `w` ([out, in], row stride in) is converted here and `run` uses
  /// the converted copy.
  /// @throws InvalidArgument for bf16/int8 with Scalar = double, or without weights.
  void reserve(Index rows, Index out, Index in, HeadPrecision precision = HeadPrecision::fp32,
               const Scalar* w = nullptr) {
    rows_ = rows;
    out_ = out;
    in_ = in;
    precision_ = precision;
    if (precision != HeadPrecision::fp32) {
      BFA_CHECK((std::is_same_v<Scalar, float>), "head precision ", to_string(precision),
                " needs float heads, but these compute in double");
      BFA_CHECK(w != nullptr, "head precision ", to_string(precision),
                " needs the layer's weights at reserve");
      if constexpr (std::is_same_v<Scalar, float>) convert(rows, w);
    }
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
    if constexpr (std::is_same_v<Scalar, float>) {
      if (precision_ == HeadPrecision::int8) {
        BFA_ASSERT(rows <= rows_);
        const QuantKernels& k = *quant_;
        k.quantize_rows(x, x_stride, rows, in_, packed_in_, act_.data(), act_scale_.data());
        k.gemm_int8(act_.data(), rows, act_scale_.data(), packed(), y, y_stride);
        return;
      }
      if (precision_ == HeadPrecision::bf16) {
        BFA_ASSERT(rows <= rows_);
        if (quant_->gemm_bf16 != nullptr) {  // bf16 instructions
          quant_->to_bf16(x, x_stride, rows, in_, packed_in_, bf16_x_.data());
          quant_->gemm_bf16(bf16_x_.data(), rows, packed_bf16(), y, y_stride);
          return;
        }
        quant_->round_bf16(x, x_stride, rows, in_, rounded_x_.data(), in_);
        multiply(rounded_x_.data(), in_, rows, rounded_w_.data(), y, y_stride, Scalar(1));
        return;
      }
    }
    multiply(x, x_stride, rows, w, y, y_stride, Scalar(1));
  }

  HeadPrecision precision() const noexcept {
    return precision_;
  }

  /// y[rows, out] = x[rows, in] · w[out, in]ᵀ (y is only written).
  void assign(const Scalar* x, Index x_stride, Index rows, const Scalar* w, Scalar* y,
              Index y_stride) noexcept {
    if (precision_ != HeadPrecision::fp32) {
      RowMap<Scalar>(y, rows, out_, Eigen::OuterStride<>(y_stride)).setZero();
      run(x, x_stride, rows, w, y, y_stride);
      return;
    }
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

  // The reduced-precision copies of the weights and the per-call scratch (float only).
  void convert(Index rows, const float* w) {
    quant_ = &quant_kernels();
    if (precision_ == HeadPrecision::bf16 && quant_->gemm_bf16 != nullptr) {
      packed_in_ = (in_ + kBf16DepthStep - 1) / kBf16DepthStep * kBf16DepthStep;
      packed_out_ = (out_ + 15) / 16 * 16;
      bf16_w_.resize(std::size_t(packed_bf16_elems(out_, in_)));
      bf16_x_.resize(std::size_t(std::max<Index>(rows, 1) * packed_in_));
      pack_bf16(w, out_, in_, bf16_w_.data());
      return;
    }
    if (precision_ == HeadPrecision::bf16) {
      rounded_w_.resize(std::size_t(out_ * in_));
      rounded_x_.resize(std::size_t(rows * in_));
      quant_->round_bf16(w, in_, out_, in_, rounded_w_.data(), in_);
      return;
    }
    BFA_CHECK(in_ <= kInt8MaxDepth, "head precision int8 needs layers of at most ", kInt8MaxDepth,
              " inputs (its sums are int32), but this layer has ", in_);
    packed_in_ = (in_ + kInt8DepthStep - 1) / kInt8DepthStep * kInt8DepthStep;
    packed_out_ = (out_ + 15) / 16 * 16;
    packed_w_.resize(std::size_t(packed_int8_bytes(out_, in_)));
    comp_.resize(std::size_t(packed_out_));
    w_scale_.resize(std::size_t(packed_out_));
    act_.resize(std::size_t(std::max<Index>(rows, 1) * packed_in_));
    act_scale_.resize(std::size_t(std::max<Index>(rows, 1)));
    pack_int8(w, out_, in_, packed_w_.data(), comp_.data(), w_scale_.data(), quant_->int8_panel);
  }

  PackedInt8 packed() const noexcept {
    return PackedInt8{packed_w_.data(), comp_.data(), w_scale_.data(),   out_, in_,
                      packed_out_,      packed_in_,   quant_->int8_panel};
  }

  PackedBf16 packed_bf16() const noexcept {
    return PackedBf16{bf16_w_.data(), out_, in_, packed_out_, packed_in_};
  }

  template <class T>
  using AlignedVector = std::vector<T, Eigen::aligned_allocator<T>>;  // 64-byte aligned

  Index rows_ = 0;
  Index out_ = 0;
  Index in_ = 0;
  HeadPrecision precision_ = HeadPrecision::fp32;
  const QuantKernels* quant_ = nullptr;           // the table of reserve (reduced precision)
  AlignedVector<float> rounded_w_, rounded_x_;    // bf16, emulated
  AlignedVector<std::uint16_t> bf16_w_, bf16_x_;  // bf16, vdpbf16ps
  AlignedVector<std::int8_t> packed_w_;           // int8
  AlignedVector<std::int32_t> comp_;
  AlignedVector<float> w_scale_, act_scale_;
  AlignedVector<std::uint8_t> act_;
  Index packed_in_ = 0, packed_out_ = 0;
#ifndef BFA_WITH_BLAS
  std::unique_ptr<Blocking> blocking_;
#endif
};

}  // namespace bfa::detail
