#pragma once
// Array exchange of the Python module: any object with `__dlpack__` (numpy >= 1.22, torch,
// JAX) or the buffer protocol becomes a typed, strided view of its memory without a copy;
// results go back as numpy arrays. Every check names the argument, what was expected and
// what came, and raises TypeError (wrong kind or dtype) or ValueError (shape, stride,
// device, alignment).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "bfa/tensor.hpp"

namespace bfa::python {

namespace py = pybind11;

/// Element types an array may hold.
enum class Dtype { f32, f64, f16, bf16, i64, i32, u8, boolean, other };

const char* dtype_name(Dtype d) noexcept;
std::size_t dtype_size(Dtype d) noexcept;

/// A strided view of a caller's array, alive as long as this object (it holds the DLPack
/// capsule or the buffer).
struct ArrayView {
  py::object owner;                   // the capsule, or the buffer's exporter
  std::shared_ptr<Py_buffer> buffer;  // set for the buffer protocol (released at the end)
  const char* name = "array";         // the argument's name, for messages
  void* data = nullptr;
  Dtype dtype = Dtype::other;
  std::string dtype_text;  // as the producer wrote it, for messages
  std::vector<std::int64_t> shape;
  std::vector<std::int64_t> strides;  // in elements
  bool writable = true;

  std::int64_t ndim() const noexcept { return std::int64_t(shape.size()); }
  std::string shape_text() const;
  std::int64_t numel() const noexcept;
  /// True when the elements are dense in row-major order.
  bool contiguous() const noexcept;
};

/// Views `obj` through `__dlpack__` (CPU memory only), else the buffer protocol.
/// @throws py::type_error when `obj` offers neither; py::value_error for a device other
///         than the CPU, negative or non-element strides, or misaligned data.
ArrayView view_array(const py::handle& obj, const char* name, bool writable = false);

/// The view as a 2-D matrix of `rows x cols` with a row stride: accepts [R, C], and [B, R, C]
/// with batch stride = R·row stride (then rows = B·R). The last axis must be contiguous.
struct Matrix {
  void* data = nullptr;
  Dtype dtype = Dtype::other;
  Index rows = 0, cols = 0, stride = 0;
  Index batch = 0;  // B for a 3-D input, 0 for 2-D
};
/// `allow_1d`: a 1-D [C] array is one row.
Matrix as_matrix(const ArrayView& a, bool allow_batch, bool allow_1d = false);

/// Raises TypeError unless the dtype is one of the four float types.
void require_float(const ArrayView& a);

/// A float64 copy of any array-like (lists too, through numpy.asarray), flattened in
/// row-major order, with its shape. For small inputs (labels, scores, boxes).
struct Doubles {
  std::vector<double> values;
  std::vector<std::int64_t> shape;
};
Doubles to_doubles(const py::handle& obj, const char* name);
/// The same in float32.
struct Floats {
  std::vector<float> values;
  std::vector<std::int64_t> shape;
};
Floats to_floats(const py::handle& obj, const char* name);

/// numpy arrays that own a copy of `values`, shaped as given.
template <class T>
py::array_t<T> to_numpy(const T* values, std::vector<py::ssize_t> shape) {
  py::array_t<T> out(shape);
  std::size_t n = 1;
  for (auto s : shape) n *= std::size_t(s);
  if (n > 0) std::memcpy(out.mutable_data(), values, n * sizeof(T));
  return out;
}
template <class T>
py::array_t<T> to_numpy(const std::vector<T>& v) {
  return to_numpy(v.data(), {py::ssize_t(v.size())});
}
template <class Scalar>
py::array_t<Scalar> to_numpy(const RowMatrixX<Scalar>& m) {
  return to_numpy(m.data(), {py::ssize_t(m.rows()), py::ssize_t(m.cols())});
}

/// Python bytes holding a copy of `b` (encoded files: PNG, SVG, PDF, safetensors).
inline py::bytes to_bytes(const std::vector<std::uint8_t>& b) {
  return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
}

/// numpy dtype object of an element type (bf16: none; use torch for that).
py::dtype numpy_dtype(Dtype d);

/// A new output array like `like` (a torch tensor: `like.new_empty`, same dtype; otherwise
/// numpy of `dtype`), shaped as given.
py::object new_output(const py::handle& like, Dtype dtype, std::vector<py::ssize_t> shape);

/// view_array when `obj` offers DLPack or the buffer protocol; anything else (lists, tuples,
/// scalars) through numpy.asarray. TypeError unless the result holds numbers.
ArrayView view_or_asarray(const py::handle& obj, const char* name);

/// A row-major copy of any strided numeric array, converted to Out (float or double).
/// @throws py::type_error unless the array holds numbers (float, int or bool).
template <class Out>
std::vector<Out> copy_all(const ArrayView& a);
extern template std::vector<float> copy_all<float>(const ArrayView& a);
extern template std::vector<double> copy_all<double>(const ArrayView& a);

// ---- for the messages of every binding file

/// "[2, 3]": a shape or strides as the messages write them.
std::string shape_string(const std::vector<std::int64_t>& s);
/// The Python type name of `obj` (its __qualname__).
std::string type_name(const py::handle& obj);
/// Raise ValueError / TypeError with `m`.
[[noreturn]] void value_error(const std::string& m);
[[noreturn]] void type_error(const std::string& m);

/// Calls f(T*) with T the C++ type of a float dtype.
template <class F>
decltype(auto) dispatch_float(Dtype d, void* p, F&& f) {
  switch (d) {
    case Dtype::f32:
      return f(static_cast<float*>(p));
    case Dtype::f64:
      return f(static_cast<double*>(p));
    case Dtype::f16:
      return f(static_cast<Eigen::half*>(p));
    case Dtype::bf16:
      return f(static_cast<Eigen::bfloat16*>(p));
    default:
      break;
  }
  throw py::type_error("internal: not a float dtype");
}

}  // namespace bfa::python
