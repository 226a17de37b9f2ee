#pragma once
/// @file tensor.hpp
/// Row-major matrix aliases and the zero-copy views over caller buffers.
///
/// A foreign runtime hands over `(const T* data, rows, cols, row_stride)`; `TokenMap`
/// wraps it in an `Eigen::Map` with an outer stride, so nothing is copied
/// (`map().data() == data`). Element types: float, double, Eigen::half and
/// Eigen::bfloat16. Arithmetic is done in `compute_t<T>`: double for double, float
/// for everything else.

#include <Eigen/Core>
#include <cstdint>
#include <type_traits>

#include "bfa/detail/abi.hpp"
#include "bfa/detail/checked.hpp"
#include "bfa/error.hpp"

namespace bfa {

using Index = Eigen::Index;

template <class Scalar>
using RowMatrixX = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowMatrixXf = RowMatrixX<float>;
using RowMatrixXd = RowMatrixX<double>;
template <class Scalar>
using VectorX = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;

/// A strided row-major view of caller memory (read-only).
template <class T>
using ConstRowMap = Eigen::Map<const RowMatrixX<T>, Eigen::Unaligned, Eigen::OuterStride<>>;
/// A strided row-major view of caller memory (writable).
template <class T>
using RowMap = Eigen::Map<RowMatrixX<T>, Eigen::Unaligned, Eigen::OuterStride<>>;
/// What the core kernels take: any strided row-major block of `Scalar`, no copy.
template <class Scalar>
using ConstRowRef = Eigen::Ref<const RowMatrixX<Scalar>, 0, Eigen::OuterStride<>>;
template <class Scalar>
using RowRef = Eigen::Ref<RowMatrixX<Scalar>, 0, Eigen::OuterStride<>>;

/// True for the element types a caller's buffer may hold.
template <class T>
inline constexpr bool is_element_v =
    std::is_same_v<T, float> || std::is_same_v<T, double> || std::is_same_v<T, Eigen::half> ||
    std::is_same_v<T, Eigen::bfloat16>;

/// The arithmetic type used for buffers of element type T.
template <class T>
using compute_t = std::conditional_t<std::is_same_v<T, double>, double, float>;

/// Human-readable name of an element type ("f32", "f64", "f16", "bf16").
template <class T>
constexpr const char* element_name() {
  if constexpr (std::is_same_v<T, float>) return "f32";
  if constexpr (std::is_same_v<T, double>) return "f64";
  if constexpr (std::is_same_v<T, Eigen::half>) return "f16";
  if constexpr (std::is_same_v<T, Eigen::bfloat16>) return "bf16";
  return "?";
}

namespace detail {
/// The shape checks of a view: a non-negative shape, a stride >= cols, a non-null pointer
/// when there is an element, and a span ((rows − 1)·row_stride + cols elements) whose
/// bytes are addressable, so that no offset a kernel forms from the view overflows.
template <class T>
void check_view(const T* data, Index rows, Index cols, Index row_stride, const char* what) {
  BFA_CHECK(rows >= 0 && cols >= 0, what, " has a negative shape (", rows, " x ", cols, ")");
  BFA_CHECK(row_stride >= cols, what, " has row_stride=", row_stride, " but cols=", cols,
            " (the stride must be >= cols)");
  BFA_CHECK(data != nullptr || rows == 0 || cols == 0, what, " is a null pointer with shape ", rows,
            " x ", cols);
  Index span = 0, bytes = 0;
  BFA_CHECK(rows == 0 || (mul_fits(rows - 1, row_stride, span) && add_fits(span, cols, span) &&
                          mul_fits(span, Index(sizeof(T)), bytes)),
            what, " of ", rows, " x ", cols, " with row_stride=", row_stride,
            " spans more bytes than a 64-bit address space holds");
}
}  // namespace detail

/// Zero-copy read-only view of a row-major matrix in caller memory.
///
/// @param data        first element of row 0 (caller-owned, must outlive the view)
/// @param rows, cols  shape, e.g. N tokens x D channels
/// @param row_stride  elements between the starts of consecutive rows (>= cols);
///                    defaults to cols (dense)
/// @note Thread safety: a view is a pointer and three integers; share it freely.
template <class T>
class TokenMap {
  static_assert(is_element_v<T>, "TokenMap holds float, double, Eigen::half or Eigen::bfloat16");

 public:
  using Element = T;

  TokenMap() = default;
  TokenMap(const T* data, Index rows, Index cols, Index row_stride = -1)
      : data_(data), rows_(rows), cols_(cols), stride_(row_stride < 0 ? cols : row_stride) {
    detail::check_view(data_, rows_, cols_, stride_, "token buffer");
  }

  const T* data() const noexcept { return data_; }
  Index rows() const noexcept { return rows_; }
  Index cols() const noexcept { return cols_; }
  Index row_stride() const noexcept { return stride_; }
  bool empty() const noexcept { return data_ == nullptr; }
  const T* row(Index r) const noexcept { return data_ + r * stride_; }

  /// The Eigen view over the same memory.
  ConstRowMap<T> map() const noexcept {
    return ConstRowMap<T>(data_, rows_, cols_, Eigen::OuterStride<>(stride_));
  }

 private:
  const T* data_ = nullptr;
  Index rows_ = 0;
  Index cols_ = 0;
  Index stride_ = 0;
};

/// Zero-copy writable view of a row-major matrix in caller memory (outputs).
template <class T>
class MutableTokenMap {
  static_assert(is_element_v<T>, "MutableTokenMap holds float, double, Eigen::half or bfloat16");

 public:
  using Element = T;

  MutableTokenMap() = default;
  MutableTokenMap(T* data, Index rows, Index cols, Index row_stride = -1)
      : data_(data), rows_(rows), cols_(cols), stride_(row_stride < 0 ? cols : row_stride) {
    detail::check_view<T>(data_, rows_, cols_, stride_, "output buffer");
  }

  T* data() const noexcept { return data_; }
  Index rows() const noexcept { return rows_; }
  Index cols() const noexcept { return cols_; }
  Index row_stride() const noexcept { return stride_; }
  T* row(Index r) const noexcept { return data_ + r * stride_; }

  RowMap<T> map() const noexcept {
    return RowMap<T>(data_, rows_, cols_, Eigen::OuterStride<>(stride_));
  }

 private:
  T* data_ = nullptr;
  Index rows_ = 0;
  Index cols_ = 0;
  Index stride_ = 0;
};

/// Views over Eigen matrices the caller already has (dense, row-major).
template <class T>
TokenMap<T> token_map(const RowMatrixX<T>& m) {
  return TokenMap<T>(m.data(), m.rows(), m.cols(), m.cols());
}
template <class T>
MutableTokenMap<T> mutable_token_map(RowMatrixX<T>& m) {
  return MutableTokenMap<T>(m.data(), m.rows(), m.cols(), m.cols());
}

/// Scalar conversions for the half-precision element types (round to nearest even).
inline float to_float(Eigen::half h) noexcept {
  return static_cast<float>(h);
}
inline float to_float(Eigen::bfloat16 b) noexcept {
  return static_cast<float>(b);
}
inline float to_float(float f) noexcept {
  return f;
}
inline double to_float(double d) noexcept {
  return d;
}

}  // namespace bfa
