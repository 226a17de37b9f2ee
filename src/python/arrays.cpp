// Array exchange of the Python module (arrays.hpp): DLPack and the buffer protocol in,
// numpy out, and `_array_info`, which shows what the module reads from an array.
#include "arrays.hpp"

#include <dlpack/dlpack.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cstdint>
#include <memory>

#include "module.hpp"

namespace bfa::python {

const char* dtype_name(Dtype d) noexcept {
  switch (d) {
    case Dtype::f32:
      return "float32";
    case Dtype::f64:
      return "float64";
    case Dtype::f16:
      return "float16";
    case Dtype::bf16:
      return "bfloat16";
    case Dtype::i64:
      return "int64";
    case Dtype::i32:
      return "int32";
    case Dtype::u8:
      return "uint8";
    case Dtype::boolean:
      return "bool";
    case Dtype::other:
      break;
  }
  return "unsupported";
}

std::size_t dtype_size(Dtype d) noexcept {
  switch (d) {
    case Dtype::f64:
    case Dtype::i64:
      return 8;
    case Dtype::f32:
    case Dtype::i32:
      return 4;
    case Dtype::f16:
    case Dtype::bf16:
      return 2;
    case Dtype::u8:
    case Dtype::boolean:
      return 1;
    case Dtype::other:
      break;
  }
  return 0;
}

std::string shape_string(const std::vector<std::int64_t>& s) {
  std::string out = "[";
  for (std::size_t i = 0; i < s.size(); ++i) out += (i ? ", " : "") + std::to_string(s[i]);
  return out + "]";
}

[[noreturn]] void value_error(const std::string& m) {
  throw py::value_error(m);
}
[[noreturn]] void type_error(const std::string& m) {
  throw py::type_error(m);
}

std::string type_name(const py::handle& obj) {
  return py::str(py::type::handle_of(obj).attr("__qualname__")).cast<std::string>();
}

namespace {

Dtype from_dlpack(DLDataType t) {
  if (t.lanes != 1) return Dtype::other;
  switch (t.code) {
    case kDLFloat:
      return t.bits == 32   ? Dtype::f32
             : t.bits == 64 ? Dtype::f64
             : t.bits == 16 ? Dtype::f16
                            : Dtype::other;
    case kDLBfloat:
      return t.bits == 16 ? Dtype::bf16 : Dtype::other;
    case kDLInt:
      return t.bits == 64 ? Dtype::i64 : t.bits == 32 ? Dtype::i32 : Dtype::other;
    case kDLUInt:
      return t.bits == 8 ? Dtype::u8 : Dtype::other;
    case 6:  // kDLBool (DLPack >= 0.8)
      return t.bits == 8 ? Dtype::boolean : Dtype::other;
    default:
      return Dtype::other;
  }
}

std::string dlpack_type_text(DLDataType t) {
  static const char* codes[] = {"int", "uint", "float", "opaque", "bfloat", "complex", "bool"};
  std::string c = t.code < 7 ? codes[t.code] : "code" + std::to_string(int(t.code));
  std::string s = c + std::to_string(int(t.bits));
  if (t.lanes != 1) s += "x" + std::to_string(int(t.lanes));
  return s;
}

// Buffer-protocol format -> dtype (native little-endian only).
Dtype from_format(const char* fmt, Py_ssize_t itemsize) {
  std::string f = fmt ? fmt : "B";
  if (!f.empty() && (f[0] == '@' || f[0] == '=' || f[0] == '<')) f.erase(0, 1);
  if (f.size() != 1) return Dtype::other;
  switch (f[0]) {
    case 'f':
      return itemsize == 4 ? Dtype::f32 : Dtype::other;
    case 'd':
      return itemsize == 8 ? Dtype::f64 : Dtype::other;
    case 'e':
      return itemsize == 2 ? Dtype::f16 : Dtype::other;
    case 'q':
    case 'l':
      return itemsize == 8 ? Dtype::i64 : itemsize == 4 ? Dtype::i32 : Dtype::other;
    case 'i':
      return itemsize == 4 ? Dtype::i32 : Dtype::other;
    case 'B':
      return itemsize == 1 ? Dtype::u8 : Dtype::other;
    case '?':
      return itemsize == 1 ? Dtype::boolean : Dtype::other;
    default:
      return Dtype::other;
  }
}

const char* device_name(int type) {
  switch (type) {
    case kDLCPU:
      return "cpu";
    case kDLCUDA:
      return "cuda";
    case kDLCUDAHost:
      return "cuda_host";
    case kDLROCM:
      return "rocm";
    case kDLMetal:
      return "metal";
    default:
      return "a non-CPU device";
  }
}

void check_layout(ArrayView& a) {
  const std::size_t es = dtype_size(a.dtype);
  if (es > 1 && a.data != nullptr && reinterpret_cast<std::uintptr_t>(a.data) % es != 0 &&
      a.numel() > 0)
    value_error(std::string(a.name) + " has its data at an address not aligned to its " +
                std::to_string(es) + "-byte elements (" + a.dtype_text +
                "); pass an aligned array (numpy.ascontiguousarray)");
  for (std::size_t i = 0; i < a.strides.size(); ++i)
    if (a.strides[i] < 0)
      value_error(std::string(a.name) + " has a negative stride on axis " + std::to_string(i) +
                  " (strides " + shape_string(a.strides) +
                  " elements); pass a copy with positive strides");
}

bool view_dlpack(const py::handle& obj, ArrayView& a, std::string& failure) {
  if (py::hasattr(obj, "__dlpack_device__")) {
    py::tuple dev = obj.attr("__dlpack_device__")();
    const int type = dev[0].cast<int>();
    if (type != kDLCPU)
      value_error(std::string(a.name) + " must be in CPU memory but is on " + device_name(type) +
                  " (DLPack device type " + std::to_string(type) + "); move it with .cpu()");
  }
  py::object cap;
  try {
    cap = obj.attr("__dlpack__")();
  } catch (py::error_already_set& e) {
    failure = e.what();
    return false;
  }
  if (!PyCapsule_IsValid(cap.ptr(), "dltensor"))
    type_error(std::string(a.name) + ": __dlpack__ did not return a 'dltensor' capsule");
  auto* managed = static_cast<DLManagedTensor*>(PyCapsule_GetPointer(cap.ptr(), "dltensor"));
  const DLTensor& t = managed->dl_tensor;
  if (t.device.device_type != kDLCPU)
    value_error(std::string(a.name) + " must be in CPU memory but is on " +
                device_name(t.device.device_type));
  // The capsule keeps the producer's memory alive; its destructor releases it (the
  // capsule is not renamed, so the producer's deleter runs).
  a.owner = cap;
  a.dtype = from_dlpack(t.dtype);
  a.dtype_text = a.dtype == Dtype::other ? dlpack_type_text(t.dtype) : dtype_name(a.dtype);
  a.data = static_cast<char*>(t.data) + t.byte_offset;
  a.shape.assign(t.shape, t.shape + t.ndim);
  a.strides.resize(std::size_t(t.ndim));
  if (t.strides != nullptr) {
    a.strides.assign(t.strides, t.strides + t.ndim);
  } else {
    std::int64_t s = 1;
    for (int i = t.ndim; i-- > 0;) {
      a.strides[std::size_t(i)] = s;
      s *= std::max<std::int64_t>(t.shape[i], 1);
    }
  }
  return true;
}

bool view_buffer(const py::handle& obj, ArrayView& a, bool writable, std::string& failure) {
  if (!PyObject_CheckBuffer(obj.ptr())) return false;
  // A failed PyObject_GetBuffer leaves nothing to release: the buffer is owned (and released
  // by the deleter) only once the call has succeeded.
  auto view = std::make_unique<Py_buffer>();
  const int flags = (writable ? PyBUF_WRITABLE : 0) | PyBUF_STRIDES | PyBUF_FORMAT;
  if (PyObject_GetBuffer(obj.ptr(), view.get(), flags) != 0) {
    py::error_already_set e;
    failure = e.what();
    if (writable) value_error(std::string(a.name) + " must be a writable array (" + failure + ")");
    return false;
  }
  auto buf = std::shared_ptr<Py_buffer>(view.release(), [](Py_buffer* b) {
    PyBuffer_Release(b);
    delete b;
  });
  a.buffer = buf;
  a.owner = py::reinterpret_borrow<py::object>(obj);
  a.dtype = from_format(buf->format, buf->itemsize);
  a.dtype_text = a.dtype == Dtype::other
                     ? std::string("buffer format '") + (buf->format ? buf->format : "B") + "'"
                     : dtype_name(a.dtype);
  a.data = buf->buf;
  a.writable = !buf->readonly;
  a.shape.assign(buf->shape, buf->shape + buf->ndim);
  a.strides.resize(std::size_t(buf->ndim));
  for (int i = 0; i < buf->ndim; ++i) {
    const Py_ssize_t s = buf->strides[i];
    if (buf->itemsize > 0 && s % buf->itemsize != 0)
      value_error(std::string(a.name) + " has a stride of " + std::to_string(s) +
                  " bytes on axis " + std::to_string(i) + ", not a multiple of its " +
                  std::to_string(buf->itemsize) + "-byte elements");
    a.strides[std::size_t(i)] = buf->itemsize > 0 ? s / buf->itemsize : 0;
  }
  return true;
}

}  // namespace

std::string ArrayView::shape_text() const {
  return shape_string(shape);
}

std::int64_t ArrayView::numel() const noexcept {
  std::int64_t n = 1;
  for (auto s : shape) n *= s;
  return n;
}

bool ArrayView::contiguous() const noexcept {
  std::int64_t expect = 1;
  for (std::size_t i = shape.size(); i-- > 0;) {
    if (shape[i] != 1 && strides[i] != expect) return false;
    expect *= shape[i];
  }
  return true;
}

ArrayView view_array(const py::handle& obj, const char* name, bool writable) {
  ArrayView a;
  a.name = name;
  if (obj.is_none()) type_error(std::string(name) + " must be an array, got None");
  std::string failure;
  bool ok = false;
  if (py::hasattr(obj, "__dlpack__")) ok = view_dlpack(obj, a, failure);
  if (!ok) ok = view_buffer(obj, a, writable, failure);
  if (!ok)
    type_error(std::string(name) +
               " must be an array with __dlpack__ or the buffer protocol (numpy, torch, JAX), "
               "got " +
               type_name(obj) + (failure.empty() ? "" : " (" + failure + ")"));
  check_layout(a);
  return a;
}

Matrix as_matrix(const ArrayView& a, bool allow_batch, bool allow_1d) {
  Matrix m;
  m.data = a.data;
  m.dtype = a.dtype;
  const auto fail_shape = [&] {
    std::string expected = allow_batch ? "2-D [rows, cols] or 3-D [batch, rows, cols]" : "2-D";
    if (allow_1d) expected += " (or 1-D)";
    value_error(std::string(a.name) + " must be " + expected + ", got shape " + a.shape_text());
  };
  if (a.ndim() == 1 && allow_1d) {
    m.rows = a.shape[0];
    m.cols = 1;
    m.stride = a.shape[0] <= 1 ? 1 : a.strides[0];
    if (m.rows > 1 && m.stride < 1)
      value_error(std::string(a.name) + " has stride " + std::to_string(m.stride) +
                  " elements; rows must not overlap");
    return m;
  }
  if (a.ndim() != 2 && !(a.ndim() == 3 && allow_batch)) fail_shape();
  const std::size_t r = a.ndim() == 3 ? 1 : 0;
  const std::int64_t rows = a.shape[r], cols = a.shape[r + 1];
  if (cols > 1 && a.strides[r + 1] != 1)
    value_error(std::string(a.name) +
                " must have a contiguous last axis (stride 1) but has strides " +
                shape_string(a.strides) + " (elements) for shape " + a.shape_text() +
                "; pass a view whose rows are contiguous, or a copy");
  std::int64_t stride = rows <= 1 ? std::max<std::int64_t>(cols, a.strides[r]) : a.strides[r];
  if (rows > 1 && stride < cols)
    value_error(std::string(a.name) + " has a row stride of " + std::to_string(stride) +
                " elements but rows of " + std::to_string(cols) +
                " (rows would overlap); strides " + shape_string(a.strides));
  if (rows <= 1) stride = cols;
  m.cols = cols;
  m.stride = stride;
  if (a.ndim() == 3) {
    const std::int64_t b = a.shape[0];
    if (b > 1 && rows > 0 && a.strides[0] != rows * stride)
      value_error(std::string(a.name) + " of shape " + a.shape_text() + " has a batch stride of " +
                  std::to_string(a.strides[0]) +
                  " elements but must have rows x row stride = " + std::to_string(rows * stride) +
                  " (the observations must follow each other with one row stride)");
    m.batch = b;
    m.rows = b * rows;
  } else {
    m.rows = rows;
  }
  return m;
}

void require_float(const ArrayView& a) {
  if (a.dtype != Dtype::f32 && a.dtype != Dtype::f64 && a.dtype != Dtype::f16 &&
      a.dtype != Dtype::bf16)
    type_error(std::string(a.name) + " must hold float32, float64, float16 or bfloat16, got " +
               a.dtype_text);
}

namespace {

template <class Out>
Out element_as(const ArrayView& a, const char* p) {
  switch (a.dtype) {
    case Dtype::f32: {
      float v;
      std::memcpy(&v, p, 4);
      return Out(v);
    }
    case Dtype::f64: {
      double v;
      std::memcpy(&v, p, 8);
      return Out(v);
    }
    case Dtype::f16: {
      Eigen::half v;
      std::memcpy(&v, p, 2);
      return Out(static_cast<float>(v));
    }
    case Dtype::bf16: {
      Eigen::bfloat16 v;
      std::memcpy(&v, p, 2);
      return Out(static_cast<float>(v));
    }
    case Dtype::i64: {
      std::int64_t v;
      std::memcpy(&v, p, 8);
      return Out(v);
    }
    case Dtype::i32: {
      std::int32_t v;
      std::memcpy(&v, p, 4);
      return Out(v);
    }
    case Dtype::u8:
    case Dtype::boolean:
      return Out(*reinterpret_cast<const std::uint8_t*>(p));
    case Dtype::other:
      break;
  }
  return Out(0);
}

}  // namespace

// Row-major copy of any strided array, converted to Out.
template <class Out>
std::vector<Out> copy_all(const ArrayView& a) {
  if (a.dtype == Dtype::other)
    type_error(std::string(a.name) + " must hold numbers (float, int or bool), got " +
               a.dtype_text);
  const std::int64_t n = a.numel();
  std::vector<Out> out(std::size_t(std::max<std::int64_t>(n, 0)));
  if (n == 0) return out;
  const std::size_t es = dtype_size(a.dtype);
  std::vector<std::int64_t> idx(a.shape.size(), 0);
  for (std::int64_t i = 0; i < n; ++i) {
    std::int64_t off = 0;
    for (std::size_t k = 0; k < idx.size(); ++k) off += idx[k] * a.strides[k];
    out[std::size_t(i)] =
        element_as<Out>(a, static_cast<const char*>(a.data) + off * std::int64_t(es));
    for (std::size_t k = idx.size(); k-- > 0;) {
      if (++idx[k] < a.shape[k]) break;
      idx[k] = 0;
    }
  }
  return out;
}

template std::vector<float> copy_all<float>(const ArrayView& a);
template std::vector<double> copy_all<double>(const ArrayView& a);

ArrayView view_or_asarray(const py::handle& obj, const char* name) {
  if (py::hasattr(obj, "__dlpack__") || PyObject_CheckBuffer(obj.ptr()))
    return view_array(obj, name);
  if (obj.is_none()) type_error(std::string(name) + " must be an array, got None");
  py::object arr;
  try {
    arr = py::module_::import("numpy").attr("asarray")(obj);
  } catch (py::error_already_set& e) {
    type_error(std::string(name) + " must be an array or a sequence of numbers, got " +
               type_name(obj) + " (" + e.what() + ")");
  }
  ArrayView a = view_array(arr, name);
  if (a.dtype == Dtype::other)
    type_error(std::string(name) + " must be an array or a sequence of numbers, got " +
               type_name(obj) + " (" + a.dtype_text + ")");
  a.owner = arr;
  return a;
}

Doubles to_doubles(const py::handle& obj, const char* name) {
  const ArrayView a = view_or_asarray(obj, name);
  return Doubles{copy_all<double>(a), a.shape};
}

Floats to_floats(const py::handle& obj, const char* name) {
  const ArrayView a = view_or_asarray(obj, name);
  return Floats{copy_all<float>(a), a.shape};
}

py::dtype numpy_dtype(Dtype d) {
  switch (d) {
    case Dtype::f32:
      return py::dtype::of<float>();
    case Dtype::f64:
      return py::dtype::of<double>();
    case Dtype::f16:
      return py::dtype("float16");
    case Dtype::i64:
      return py::dtype::of<std::int64_t>();
    case Dtype::i32:
      return py::dtype::of<std::int32_t>();
    case Dtype::u8:
      return py::dtype::of<std::uint8_t>();
    case Dtype::boolean:
      return py::dtype("bool");
    default:
      break;
  }
  type_error(std::string("numpy has no dtype for ") + dtype_name(d) +
             "; pass an output array (out=...) of that dtype, e.g. a torch tensor");
}

// An output like `like` (a torch tensor: `new_empty`, same dtype; otherwise numpy).
py::object new_output(const py::handle& like, Dtype dtype, std::vector<py::ssize_t> shape) {
  if (py::hasattr(like, "new_empty")) {
    py::tuple t(shape.size());
    for (std::size_t i = 0; i < shape.size(); ++i) t[i] = py::int_(shape[i]);
    return like.attr("new_empty")(t);
  }
  return py::array(numpy_dtype(dtype), shape);
}

void bind_arrays(py::module_& m) {
  m.def(
      "_array_info",
      [](const py::handle& obj, bool writable) {
        const ArrayView a = view_array(obj, "array", writable);
        return py::dict(py::arg("address") = reinterpret_cast<std::uintptr_t>(a.data),
                        py::arg("dtype") = dtype_name(a.dtype), py::arg("shape") = a.shape,
                        py::arg("strides") = a.strides);
      },
      py::arg("array"), py::arg("writable") = false,
      "What the module reads from an array: the address of its first element (the pointer "
      "handed to C++, no copy), dtype, shape, strides in elements. For tests and debugging.");
}

}  // namespace bfa::python
