/// @file io/safetensors_dtypes.cpp
/// The element types of safetensors files (docs/file-formats.md): their names and sizes,
/// and the conversions between their little-endian bytes and float / double, in both
/// directions (TensorView reads, the writer's add_matrix stores).

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "bfa/io/safetensors.hpp"
#include "messages.hpp"
#include "safetensors_internal.hpp"

namespace bfa::io {
namespace {

using messages::shown;

template <class T>
T load_le(const std::uint8_t* p) noexcept {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

/// Element `p` of dtype `dtype`, converted to Scalar.
template <class Scalar>
Scalar load_element(const std::uint8_t* p, Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
      return static_cast<Scalar>(
          static_cast<float>(Eigen::numext::bit_cast<Eigen::half>(load_le<std::uint16_t>(p))));
    case Dtype::BF16:
      return static_cast<Scalar>(
          static_cast<float>(Eigen::numext::bit_cast<Eigen::bfloat16>(load_le<std::uint16_t>(p))));
    case Dtype::F32:
      return static_cast<Scalar>(load_le<float>(p));
    case Dtype::F64:
      return static_cast<Scalar>(load_le<double>(p));
    case Dtype::I64:
      return static_cast<Scalar>(load_le<std::int64_t>(p));
  }
  return Scalar(0);
}

template <class Scalar>
void convert_all(const std::uint8_t* src, Dtype dtype, std::int64_t numel, Scalar* out) {
  const std::size_t n = static_cast<std::size_t>(numel);
  if (n == 0) return;
  // Same representation: one bulk copy (memcpy has no alignment requirement).
  if ((std::is_same_v<Scalar, float> && dtype == Dtype::F32) ||
      (std::is_same_v<Scalar, double> && dtype == Dtype::F64)) {
    std::memcpy(out, src, n * sizeof(Scalar));
    return;
  }
  const std::size_t step = dtype_size(dtype);
  // One switch per tensor, not per element.
  switch (dtype) {
    case Dtype::F16:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F16);
      break;
    case Dtype::BF16:
      for (std::size_t i = 0; i < n; ++i)
        out[i] = load_element<Scalar>(src + i * step, Dtype::BF16);
      break;
    case Dtype::F32:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F32);
      break;
    case Dtype::F64:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F64);
      break;
    case Dtype::I64:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::I64);
      break;
  }
}

/// Writes `value` as one element of dtype `dtype` at `p`.
template <class Scalar>
void store_element(std::uint8_t* p, Dtype dtype, Scalar value) noexcept {
  switch (dtype) {
    case Dtype::F16: {
      const auto bits =
          Eigen::numext::bit_cast<std::uint16_t>(Eigen::half(static_cast<float>(value)));
      std::memcpy(p, &bits, 2);
      break;
    }
    case Dtype::BF16: {
      const auto bits =
          Eigen::numext::bit_cast<std::uint16_t>(Eigen::bfloat16(static_cast<float>(value)));
      std::memcpy(p, &bits, 2);
      break;
    }
    case Dtype::F32: {
      const float f = static_cast<float>(value);
      std::memcpy(p, &f, 4);
      break;
    }
    case Dtype::F64: {
      const double d = static_cast<double>(value);
      std::memcpy(p, &d, 8);
      break;
    }
    case Dtype::I64:  // add_converted refuses it: integers go through add_indices
      break;
  }
}

/// `numel` values as elements of `dtype`, for the writer.
template <class Scalar>
std::vector<std::uint8_t> encode_as(const Scalar* data, std::int64_t numel, Dtype dtype) {
  const std::size_t step = dtype_size(dtype);
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(numel) * step);
  for (std::size_t i = 0; i < static_cast<std::size_t>(numel); ++i) {
    store_element(bytes.data() + i * step, dtype, data[i]);
  }
  return bytes;
}

}  // namespace

// --- dtypes ---------------------------------------------------------------------------

const char* dtype_name(Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
      return "F16";
    case Dtype::BF16:
      return "BF16";
    case Dtype::F32:
      return "F32";
    case Dtype::F64:
      return "F64";
    case Dtype::I64:
      return "I64";
  }
  return "?";
}

std::size_t dtype_size(Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
    case Dtype::BF16:
      return 2;
    case Dtype::F32:
      return 4;
    case Dtype::F64:
    case Dtype::I64:
      return 8;
  }
  return 0;
}

std::int64_t TensorInfo::numel() const noexcept {
  // Unsigned arithmetic: a TensorInfo built by hand may hold extents the reader would
  // refuse, and wrapping is defined where signed overflow is not.
  std::uint64_t n = 1;
  for (const std::int64_t d : shape) n *= static_cast<std::uint64_t>(d);
  return static_cast<std::int64_t>(n);
}

// --- TensorView -----------------------------------------------------------------------

TensorView::TensorView(const std::uint8_t* data, const TensorInfo& info)
    : data_(data), dtype_(info.dtype), shape_(info.shape), numel_(info.numel()), name_(info.name) {}

double TensorView::at(std::int64_t i) const {
  if (i < 0 || i >= numel_) {
    throw std::out_of_range(bfa::detail::concat("tensor '", shown(name_), "': element ", i,
                                                " is out of range [0, ", numel_, ")"));
  }
  return load_element<double>(data_ + static_cast<std::size_t>(i) * dtype_size(dtype_), dtype_);
}

void TensorView::convert(float* out) const {
  convert_all(data_, dtype_, numel_, out);
}

void TensorView::convert(double* out) const {
  convert_all(data_, dtype_, numel_, out);
}

namespace safetensors_internal {

std::vector<std::uint8_t> encode(const float* data, std::int64_t numel, Dtype dtype) {
  return encode_as(data, numel, dtype);
}

std::vector<std::uint8_t> encode(const double* data, std::int64_t numel, Dtype dtype) {
  return encode_as(data, numel, dtype);
}

}  // namespace safetensors_internal
}  // namespace bfa::io
