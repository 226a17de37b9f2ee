// The Python module `bfa._bfa`, part 1: array exchange, layouts, selection, the heads,
// the pruner, training and the heads/tokens/scores files. Everything here converts the
// caller's objects and forwards to the C++ core; the computation is the library's.
#include <dlpack/dlpack.h>
#include <pybind11/operators.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <sstream>
#include <variant>

#include "arrays.hpp"
#include "bfa/bfa.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/train.hpp"
#include "module.hpp"

namespace bfa::python {

// =====================================================================================
// Arrays
// =====================================================================================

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

namespace {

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

}  // namespace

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

io::Dtype parse_stored(const std::string& name) {
  std::string n;
  for (char c : name) n += char(std::toupper(static_cast<unsigned char>(c)));
  if (n == "F32" || n == "FLOAT32") return io::Dtype::F32;
  if (n == "F64" || n == "FLOAT64") return io::Dtype::F64;
  if (n == "F16" || n == "FLOAT16") return io::Dtype::F16;
  if (n == "BF16" || n == "BFLOAT16") return io::Dtype::BF16;
  value_error("dtype must be F32, F64, F16 or BF16, got '" + name + "'");
}

namespace {

// An output like `like` (a torch tensor: `new_empty`, same dtype; otherwise numpy).
py::object new_output(const py::handle& like, Dtype dtype, std::vector<py::ssize_t> shape) {
  if (py::hasattr(like, "new_empty")) {
    py::tuple t(shape.size());
    for (std::size_t i = 0; i < shape.size(); ++i) t[i] = py::int_(shape[i]);
    return like.attr("new_empty")(t);
  }
  return py::array(numpy_dtype(dtype), shape);
}

// Numbers as std::vector<Index> (grids, hidden widths).
std::vector<Index> to_indices(const py::handle& obj, const char* name) {
  std::vector<Index> out;
  for (const py::handle item : obj) {
    if (!py::isinstance<py::int_>(item) && !py::hasattr(item, "__index__"))
      type_error(std::string(name) + " must hold integers, got " + type_name(item));
    out.push_back(item.cast<Index>());
  }
  return out;
}

}  // namespace

// =====================================================================================
// Selection results
// =====================================================================================

/// A selection, owned by Python (a copy of the C++ result, which the C++ objects reuse).
struct PySelection {
  std::vector<Index> kept;
  std::vector<Index> kept_per_view;
  std::vector<double> intra, refined, inter;
  Index replaced_nonfinite = 0;
  py::object side;  // the pruned side arrays (a list; null until set, so no GIL is needed)

  template <class Scalar>
  static PySelection from(const BasicSelection<Scalar>& s) {
    PySelection p;
    p.kept = s.kept;
    p.kept_per_view = s.kept_per_view;
    p.intra.assign(s.intra.begin(), s.intra.end());
    p.refined.assign(s.refined.begin(), s.refined.end());
    p.inter.assign(s.inter.begin(), s.inter.end());
    p.replaced_nonfinite = s.replaced_nonfinite;
    return p;
  }
};

namespace {

// A read-only numpy view of a vector owned by `self`.
template <class T>
py::array vector_view(py::object self, const std::vector<T>& v) {
  py::array_t<T> a({py::ssize_t(v.size())}, {py::ssize_t(sizeof(T))}, v.data(), self);
  py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  return std::move(a);
}

SelectionOptions make_selection_options(std::optional<std::vector<double>> alpha, double beta,
                                        bool saw, double eps, const std::string& normalization,
                                        bool strict) {
  SelectionOptions o;
  if (alpha) o.alpha = *alpha;
  o.beta = beta;
  o.saw.enabled = saw;
  o.saw.eps = eps;
  o.saw.normalization = parse_normalization(normalization);
  o.strict = strict;
  return o;
}

// =====================================================================================
// Selector
// =====================================================================================

class PySelector {
 public:
  PySelector(const ViewLayout& layout, const SelectionOptions& options)
      : d_(layout, options), f_(layout, options) {}

  Index output_size() const { return d_.output_size(); }
  const ViewLayout& layout() const { return d_.layout(); }
  const SelectionOptions& options() const { return d_.options(); }

  PySelection select(const py::handle& intra, const py::handle& inter) {
    const ArrayView probe = view_or_asarray(intra, "intra");
    const Index N = layout().num_tokens(), V = layout().num_views();
    if (probe.numel() != N)
      value_error("intra must hold N=" + std::to_string(N) + " scores (one per token), got shape " +
                  probe.shape_text());
    PySelection out;
    if (probe.dtype == Dtype::f64 || probe.dtype == Dtype::i64 || probe.dtype == Dtype::i32) {
      const Doubles i = Doubles{copy_all<double>(probe), probe.shape};
      const Doubles e = to_doubles(inter, "inter");
      check_inter(e.values.size(), e.shape, V);
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(mutex_);
      out = PySelection::from(d_.select(i.values.data(), e.values.data()));
    } else {
      const std::vector<float> i = copy_all<float>(probe);
      const Floats e = to_floats(inter, "inter");
      check_inter(e.values.size(), e.shape, V);
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(mutex_);
      out = PySelection::from(f_.select(i.data(), e.values.data()));
    }
    return out;
  }

 private:
  static void check_inter(std::size_t n, const std::vector<std::int64_t>& shape, Index v) {
    if (Index(n) != v)
      value_error("inter must hold V=" + std::to_string(v) + " scores (one per view), got shape " +
                  shape_string(shape));
  }
  Selector<double> d_;
  Selector<float> f_;
  std::mutex mutex_;
};

// =====================================================================================
// Heads
// =====================================================================================

struct PyHeads {
  Heads<double> h;
};

template <class To, class From>
Heads<To> convert_heads(const Heads<From>& h) {
  const auto conv = [](const Mlp<From>& m) {
    std::vector<Linear<To>> layers;
    for (const auto& l : m.layers())
      layers.push_back({l.weight.template cast<To>(), l.bias.template cast<To>()});
    return Mlp<To>(std::move(layers), m.activation());
  };
  return Heads<To>{conv(h.intra), conv(h.inter)};
}

std::vector<Index> widths(const Mlp<double>& m) {
  std::vector<Index> w;
  if (m.depth() == 0) return w;
  w.push_back(m.in_features());
  for (const auto& l : m.layers()) w.push_back(l.out_features());
  return w;
}

// The heads' tensors under their state_dict names, through the library's own writer.
py::dict heads_to_tensors(const Heads<double>& h) {
  io::SafetensorsWriter w;
  io::add_heads(w, h, io::Dtype::F64);
  const io::SafetensorsFile f = io::SafetensorsFile::from_memory(w.to_bytes(), "<heads>");
  py::dict out;
  for (const io::TensorInfo& t : f.tensors()) {
    std::vector<py::ssize_t> shape(t.shape.begin(), t.shape.end());
    py::array_t<double> a(shape);
    f.view(t.name).copy_to(a.mutable_data());
    out[py::str(t.name)] = a;
  }
  return out;
}

// A state_dict-like mapping -> heads, read by the library's loader (same names, checks
// and messages as a file).
Heads<double> heads_from_tensors(const py::dict& tensors, const std::string& activation) {
  io::SafetensorsWriter w;
  for (const auto& [key, value] : tensors) {
    if (!py::isinstance<py::str>(key))
      type_error("tensor names must be str, got " + type_name(key));
    const std::string name = key.cast<std::string>();
    if (name.rfind("intra.", 0) != 0 && name.rfind("inter.", 0) != 0) continue;
    const std::string label = "tensors['" + name + "']";
    py::object v = py::reinterpret_borrow<py::object>(value);
    if (py::hasattr(v, "detach")) v = v.attr("detach")();
    const ArrayView a = view_or_asarray(v, label.c_str());
    require_float(a);
    const std::vector<double> values = copy_all<double>(a);
    w.add_matrix<double>(name, values.data(), a.shape, io::Dtype::F64);
  }
  w.set_metadata("activation", to_string(parse_activation(activation)));
  return io::load_heads<double>(io::SafetensorsFile::from_memory(w.to_bytes(), "<tensors>"));
}

py::tuple heads_score(const PyHeads& self, const ViewLayout& layout, const py::handle& tokens,
                      const py::handle& cls) {
  const ArrayView tv = view_array(tokens, "tokens");
  require_float(tv);
  const Matrix t = as_matrix(tv, false);
  std::optional<ArrayView> cv;
  Matrix c;
  if (!cls.is_none()) {
    cv = view_array(cls, "cls");
    c = as_matrix(*cv, false);
    if (c.dtype != t.dtype)
      type_error("cls has dtype " + std::string(dtype_name(c.dtype)) + " but tokens have " +
                 dtype_name(t.dtype));
  }
  const Heads<double>& h = self.h;
  if (t.rows != layout.num_tokens())
    value_error("tokens have " + std::to_string(t.rows) +
                " rows but the layout has N=" + std::to_string(layout.num_tokens()));
  h.validate_for(layout, t.cols, cv ? c.cols : 0);
  if (cv && c.rows != layout.num_views())
    value_error("cls has " + std::to_string(c.rows) +
                " rows but the layout has V=" + std::to_string(layout.num_views()));
  auto ws = h.make_workspace(layout);
  {
    py::gil_scoped_release release;
    dispatch_float(t.dtype, t.data, [&](auto* p) {
      using T = std::remove_pointer_t<decltype(p)>;
      h.score(layout, static_cast<const T*>(p), t.stride,
              cv ? static_cast<const T*>(c.data) : static_cast<const T*>(nullptr), c.stride, ws);
      return 0;
    });
  }
  return py::make_tuple(to_numpy(ws.intra().data(), {py::ssize_t(ws.intra().size())}),
                        to_numpy(ws.inter().data(), {py::ssize_t(ws.inter().size())}));
}

// =====================================================================================
// Pruner
// =====================================================================================

// One side array: the input and its output, as rows of bytes.
struct SidePair {
  ArrayView in, out;
  Matrix min, mout;
};

class PyPruner {
 public:
  PyPruner(const PyHeads& heads, const ViewLayout& layout, const SelectionOptions& options,
           Index max_batch, Index threads, const std::string& precision,
           const std::string& head_precision, bool force_head_precision, double rescore_fraction) {
    PrunerOptions o;
    o.selection = options;
    o.max_batch = max_batch;
    o.threads = threads;
    if (head_precision != "fp32" && head_precision != "bf16" && head_precision != "int8")
      value_error("head_precision must be 'fp32', 'bf16' or 'int8', got '" + head_precision + "'");
    o.head_precision = parse_head_precision(head_precision);
    o.force_head_precision = force_head_precision;
    o.rescore_fraction = rescore_fraction;  // the Pruner checks its range
    if (o.head_precision != HeadPrecision::fp32 && precision == "float64")
      value_error("head_precision='" + head_precision +
                  "' needs precision='float32' (the float pruner), got precision='float64'");
    if (precision == "float32")
      p_ = std::make_unique<Pruner<float>>(convert_heads<float>(heads.h), layout, o);
    else if (precision == "float64")
      p_ = std::make_unique<Pruner<double>>(heads.h, layout, o);
    else
      value_error("precision must be 'float32' or 'float64', got '" + precision + "'");
    precision_ = precision;
  }

  template <class F>
  decltype(auto) visit(F&& f) const {
    return std::visit([&](const auto& p) -> decltype(auto) { return f(*p); }, p_);
  }
  Index output_size() const {
    return visit([](const auto& p) { return p.output_size(); });
  }
  Index input_size() const {
    return visit([](const auto& p) { return p.input_size(); });
  }
  Index token_dim() const {
    return visit([](const auto& p) { return p.token_dim(); });
  }
  Index summary_dim() const {
    return visit([](const auto& p) { return p.summary_dim(); });
  }
  Index max_batch() const {
    return visit([](const auto& p) { return p.options().max_batch; });
  }
  Index threads() const {
    return visit([](const auto& p) { return p.options().threads; });
  }
  const ViewLayout& layout() const {
    return visit([](const auto& p) -> const ViewLayout& { return p.layout(); });
  }
  const std::string& precision() const { return precision_; }
  std::string head_precision() const {
    return visit([](const auto& p) { return std::string(to_string(p.options().head_precision)); });
  }
  std::string head_precision_run() const {
    return visit([](const auto& p) { return std::string(to_string(p.head_precision())); });
  }
  double rescore_fraction() const {
    return visit([](const auto& p) { return p.options().rescore_fraction; });
  }

  PySelection select(const py::handle& tokens, const py::handle& cls) {
    const Inputs in = inputs(tokens, cls, false);
    PySelection out;
    {
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(mutex_);
      std::visit(
          [&](auto& p) {
            dispatch_float(in.t.dtype, in.t.data, [&](auto* d) {
              using T = std::remove_pointer_t<decltype(d)>;
              out = PySelection::from(p->select(in.tokens<T>(), in.cls<T>()));
              return 0;
            });
          },
          p_);
    }
    return out;
  }

  py::tuple prune(const py::handle& tokens, const py::handle& cls, const py::handle& out,
                  const py::sequence& side, bool batch) {
    const Inputs in = inputs(tokens, cls, batch);
    const Index B = batch ? std::max<Index>(in.t.batch, 1) : 1;
    const Index K = output_size(), D = in.t.cols;
    // The output: the caller's, or a new array like the tokens.
    py::object out_obj;
    if (out.is_none()) {
      std::vector<py::ssize_t> shape{py::ssize_t(K), py::ssize_t(D)};
      if (batch) shape.insert(shape.begin(), py::ssize_t(B));
      out_obj = new_output(tokens, in.t.dtype, shape);
    } else {
      out_obj = py::reinterpret_borrow<py::object>(out);
    }
    const ArrayView ov = view_array(out_obj, "out", true);
    const Matrix o = as_matrix(ov, batch);
    if (o.dtype != in.t.dtype)
      type_error("out has dtype " + ov.dtype_text + " but tokens have " + dtype_name(in.t.dtype));
    if (o.rows != B * K || o.cols != D)
      value_error("out must have shape " +
                  std::string(batch ? "[B, K, D] = [" + std::to_string(B) + ", " : "[K, D] = [") +
                  std::to_string(K) + ", " + std::to_string(D) + "], got " + ov.shape_text());
    // Side arrays: (input, output) pairs or bare inputs (an output is made for them).
    std::vector<SidePair> pairs;
    std::deque<std::string> labels;  // names of the side arrays, for messages
    py::list side_outputs;
    Index i = 0;
    for (const py::handle item : side) {
      const std::string label = "side[" + std::to_string(i) + "]";
      SidePair sp;
      py::object src = py::reinterpret_borrow<py::object>(item), dst;
      if ((py::isinstance<py::tuple>(item) || py::isinstance<py::list>(item)) &&
          py::len(item) == 2) {
        src = py::reinterpret_borrow<py::object>(item[py::int_(0)]);
        dst = py::reinterpret_borrow<py::object>(item[py::int_(1)]);
      }
      labels.push_back(label + " input");
      sp.in = view_array(src, labels.back().c_str());
      sp.min = as_matrix(sp.in, batch, !batch);
      const Index rows_per = batch && sp.in.ndim() == 3 ? sp.in.shape[1] : sp.min.rows / B;
      (void)rows_per;
      if (dst.is_none() || !dst) {
        std::vector<py::ssize_t> shape(sp.in.shape.begin(), sp.in.shape.end());
        shape[batch && sp.in.ndim() == 3 ? 1 : 0] =
            py::ssize_t(batch && sp.in.ndim() == 3 ? K : B * K);
        if (sp.in.dtype == Dtype::other)
          type_error(labels.back() + " has dtype " + sp.in.dtype_text +
                     "; give an output array with it, (input, output)");
        dst = new_output(src, sp.in.dtype, shape);
      }
      labels.push_back(label + " output");
      sp.out = view_array(dst, labels.back().c_str(), true);
      sp.mout = as_matrix(sp.out, batch, !batch);
      const std::size_t es = dtype_size(sp.in.dtype);
      if (sp.in.dtype != sp.out.dtype || (es != 2 && es != 4 && es != 8))
        type_error(label + ": input (" + sp.in.dtype_text + ") and output (" + sp.out.dtype_text +
                   ") must have the same dtype with 2-, 4- or 8-byte elements");
      side_outputs.append(dst);
      pairs.push_back(std::move(sp));
      ++i;
    }
    PySelection sel_one;
    std::vector<PySelection> sels;
    {
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(mutex_);
      std::vector<SideArray> sides;
      sides.reserve(pairs.size());
      for (const SidePair& sp : pairs) sides.push_back(make_side(sp));
      std::visit(
          [&](auto& p) {
            dispatch_float(in.t.dtype, in.t.data, [&](auto* d) {
              using T = std::remove_pointer_t<decltype(d)>;
              MutableTokenMap<T> om(static_cast<T*>(o.data), o.rows, o.cols, o.stride);
              if (batch) {
                p->prune_batch(B, in.tokens<T>(), om, SideArrays(sides), in.cls<T>());
                for (Index b = 0; b < B; ++b) sels.push_back(PySelection::from(p->selection(b)));
              } else {
                sel_one =
                    PySelection::from(p->prune(in.tokens<T>(), om, SideArrays(sides), in.cls<T>()));
              }
              return 0;
            });
          },
          p_);
    }
    if (!batch) {
      sel_one.side = side_outputs;
      return py::make_tuple(out_obj, py::cast(std::move(sel_one)));
    }
    py::list l;
    for (auto& s : sels) {
      s.side = side_outputs;
      l.append(py::cast(std::move(s)));
    }
    return py::make_tuple(out_obj, l);
  }

 private:
  struct Inputs {
    ArrayView tv, cv;
    Matrix t, c;
    bool has_cls = false;
    template <class T>
    TokenMap<T> tokens() const {
      return TokenMap<T>(static_cast<const T*>(t.data), t.rows, t.cols, t.stride);
    }
    template <class T>
    TokenMap<T> cls() const {
      if (!has_cls) return TokenMap<T>();
      return TokenMap<T>(static_cast<const T*>(c.data), c.rows, c.cols, c.stride);
    }
  };

  Inputs inputs(const py::handle& tokens, const py::handle& cls, bool batch) const {
    Inputs in;
    in.tv = view_array(tokens, "tokens");
    require_float(in.tv);
    in.t = as_matrix(in.tv, true);
    const Index N = input_size(), D = token_dim(), V = layout().num_views();
    if (!batch && in.t.batch > 1)
      value_error(
          "prune and select take one observation, tokens [N, D] (or [1, N, D]), got shape " +
          in.tv.shape_text() + "; use prune_batch for a batch");
    if (batch && in.tv.ndim() != 3)
      value_error("prune_batch takes tokens [B, N, D], got shape " + in.tv.shape_text());
    if (batch && in.t.batch > max_batch())
      value_error("tokens hold a batch of B=" + std::to_string(in.t.batch) +
                  " but the pruner was made for max_batch=" + std::to_string(max_batch()));
    if (in.tv.ndim() == 3 && in.tv.shape[1] != N)
      value_error("tokens must have shape [B, N=" + std::to_string(N) + ", D=" + std::to_string(D) +
                  "], got " + in.tv.shape_text());
    if (in.tv.ndim() == 2 && in.t.rows != N)
      value_error("tokens must have shape [N=" + std::to_string(N) + ", D=" + std::to_string(D) +
                  "], got " + in.tv.shape_text());
    if (in.t.cols != D)
      value_error("tokens have D=" + std::to_string(in.t.cols) + " (shape " + in.tv.shape_text() +
                  ") but the intra head expects D=" + std::to_string(D));
    if (!cls.is_none()) {
      in.cv = view_array(cls, "cls");
      in.c = as_matrix(in.cv, true);
      in.has_cls = true;
      if (in.c.dtype != in.t.dtype)
        type_error("cls has dtype " + in.cv.dtype_text + " but tokens have " +
                   dtype_name(in.t.dtype) + " (they must match)");
      const Index B = batch ? std::max<Index>(in.t.batch, 1) : 1;
      if (in.c.rows != B * V || in.c.cols != summary_dim())
        value_error(
            "cls must have shape " +
            std::string(batch ? "[B, V, D_c] = [" + std::to_string(B) + ", " : "[V, D_c] = [") +
            std::to_string(V) + ", " + std::to_string(summary_dim()) + "], got " +
            in.cv.shape_text());
    }
    return in;
  }

  static SideArray make_side(const SidePair& sp) {
    switch (dtype_size(sp.in.dtype)) {
      case 2:
        return side_of<Eigen::half>(sp);
      case 4:
        return side_of<float>(sp);
      default:
        return side_of<double>(sp);
    }
  }
  // Rows are copied as bytes: an element type of the same size stands for any dtype.
  template <class T>
  static SideArray side_of(const SidePair& sp) {
    return SideArray(
        TokenMap<T>(static_cast<const T*>(sp.min.data), sp.min.rows, sp.min.cols, sp.min.stride),
        MutableTokenMap<T>(static_cast<T*>(sp.mout.data), sp.mout.rows, sp.mout.cols,
                           sp.mout.stride));
  }

  std::variant<std::unique_ptr<Pruner<float>>, std::unique_ptr<Pruner<double>>> p_;
  std::string precision_;
  std::mutex mutex_;
};

// =====================================================================================
// Training
// =====================================================================================

struct PyAuxLoss {
  double loss = 0, intra = 0, inter = 0;
  py::dict grads;
  py::object d_tokens, d_tokens_intra, d_summaries, d_cls;
};

// Observation b of a [B, ...] or [...] array, as float64 rows.
struct Batched {
  std::vector<double> values;
  std::vector<std::int64_t> shape;  // as given
  Index batch = 1;                  // B (1 without a batch axis)
  Index rows = 0, cols = 0;         // per observation
};

Batched batched(const py::handle& obj, const char* name, int base_ndim, bool batched_input) {
  const Doubles d = to_doubles(obj, name);
  Batched b;
  b.values = d.values;
  b.shape = d.shape;
  const int nd = int(d.shape.size());
  const int want = base_ndim + (batched_input ? 1 : 0);
  if (nd != want)
    value_error(std::string(name) + " must be " + std::to_string(want) + "-D (" +
                (batched_input ? "batched like the tokens" : "one observation") + "), got shape " +
                shape_string(d.shape));
  b.batch = batched_input ? d.shape[0] : 1;
  const int o = batched_input ? 1 : 0;
  b.rows = d.shape[std::size_t(o)];
  b.cols = base_ndim == 2 ? d.shape[std::size_t(o + 1)] : 1;
  return b;
}

PyAuxLoss py_aux_loss(const PyHeads& heads, const py::handle& tokens,
                      const py::handle& patch_labels, const py::handle& view_labels,
                      const ViewLayout& layout, const py::handle& cls, double lambda_inter,
                      double lambda_intra) {
  py::object t = py::reinterpret_borrow<py::object>(tokens);
  const ArrayView probe = view_or_asarray(t, "tokens");
  if (probe.ndim() != 2 && probe.ndim() != 3)
    value_error("tokens must be [N, D] or [B, N, D], got shape " + probe.shape_text());
  const bool is_batch = probe.ndim() == 3;
  const Batched tk = batched(tokens, "tokens", 2, is_batch);
  const Batched pl = batched(patch_labels, "patch_labels", 1, is_batch);
  const Batched vl = batched(view_labels, "view_labels", 1, is_batch);
  std::optional<Batched> cl;
  if (!cls.is_none()) cl = batched(cls, "cls", 2, is_batch);
  const Index B = tk.batch;
  for (const auto* x : {&pl, &vl})
    if (x->batch != B)
      value_error("patch_labels and view_labels must have the batch size B=" + std::to_string(B) +
                  " of the tokens");
  if (cl && cl->batch != B)
    value_error("cls has batch " + std::to_string(cl->batch) +
                " but tokens have B=" + std::to_string(B));
  if (B < 1) value_error("tokens hold an empty batch (B=0)");
  const AuxLossWeights w{lambda_inter, lambda_intra};
  const Index N = tk.rows, D = tk.cols;
  const Index V = layout.num_views();
  const Index Dc = cl ? cl->cols : D;
  AuxLoss total;
  HeadsGradient<double> gsum;
  RowMatrixXd d_tok(B * N, D), d_tok_intra(B * N, D), d_sum(B * V, Dc);
  {
    py::gil_scoped_release release;
    const double inv = 1.0 / double(B);
    for (Index b = 0; b < B; ++b) {
      const ConstRowMap<double> tb(tk.values.data() + b * N * D, N, D, Eigen::OuterStride<>(D));
      const RowMatrixXd empty;
      const ConstRowMap<double> cb =
          cl ? ConstRowMap<double>(cl->values.data() + b * cl->rows * Dc, cl->rows, Dc,
                                   Eigen::OuterStride<>(Dc))
             : ConstRowMap<double>(empty.data(), 0, 0, Eigen::OuterStride<>(0));
      const Eigen::Map<const VectorX<double>> yi(pl.values.data() + b * pl.rows, pl.rows);
      const Eigen::Map<const VectorX<double>> yv(vl.values.data() + b * vl.rows, vl.rows);
      AuxGradients<double> g;
      const AuxLoss l = aux_loss<double>(heads.h, layout, tb, cb, yi, yv, w, &g);
      total.intra += l.intra * inv;
      total.inter += l.inter * inv;
      total.total += l.total * inv;
      if (b == 0) gsum = HeadsGradient<double>::zeros_like(heads.h);
      for (std::size_t k = 0; k < gsum.intra.size(); ++k) {
        gsum.intra[k].weight += inv * g.heads.intra[k].weight;
        gsum.intra[k].bias += inv * g.heads.intra[k].bias;
      }
      for (std::size_t k = 0; k < gsum.inter.size(); ++k) {
        gsum.inter[k].weight += inv * g.heads.inter[k].weight;
        gsum.inter[k].bias += inv * g.heads.inter[k].bias;
      }
      d_tok.middleRows(b * N, N) = inv * g.tokens_total;
      d_tok_intra.middleRows(b * N, N) = inv * g.tokens;
      d_sum.middleRows(b * V, V) = inv * g.summaries;
    }
  }
  PyAuxLoss out;
  out.loss = total.total;
  out.intra = total.intra;
  out.inter = total.inter;
  const auto put = [&](const char* prefix, const MlpGradient<double>& g) {
    for (std::size_t k = 0; k < g.size(); ++k) {
      const std::string base = std::string(prefix) + "." + std::to_string(2 * k);
      out.grads[py::str(base + ".weight")] = to_numpy(g[k].weight);
      out.grads[py::str(base + ".bias")] =
          to_numpy(g[k].bias.data(), {py::ssize_t(g[k].bias.size())});
    }
  };
  put("intra", gsum.intra);
  put("inter", gsum.inter);
  const auto shaped = [&](const RowMatrixXd& m, Index rows, Index cols) {
    std::vector<py::ssize_t> s{py::ssize_t(rows), py::ssize_t(cols)};
    if (is_batch) s.insert(s.begin(), py::ssize_t(B));
    return py::object(to_numpy(m.data(), s));
  };
  out.d_tokens = shaped(d_tok, N, D);
  out.d_tokens_intra = shaped(d_tok_intra, N, D);
  out.d_summaries = shaped(d_sum, V, Dc);
  out.d_cls = cl ? out.d_summaries : py::none();
  return out;
}

struct PyDataset {
  Dataset<double> data;
};

PyDataset make_dataset(const ViewLayout& layout, const py::handle& tokens,
                       const py::handle& patch_labels, const py::handle& view_labels,
                       const py::handle& cls) {
  const Batched tk = batched(tokens, "tokens", 2, true);
  const Batched pl = batched(patch_labels, "patch_labels", 1, true);
  const Batched vl = batched(view_labels, "view_labels", 1, true);
  std::optional<Batched> cl;
  if (!cls.is_none()) cl = batched(cls, "cls", 2, true);
  const Index E = tk.batch;
  if (pl.batch != E || vl.batch != E || (cl && cl->batch != E))
    value_error("tokens hold E=" + std::to_string(E) +
                " examples; patch_labels, view_labels and cls must hold as many");
  PyDataset d;
  d.data.layout = layout;
  for (Index e = 0; e < E; ++e) {
    Example<double> x;
    x.tokens = ConstRowMap<double>(tk.values.data() + e * tk.rows * tk.cols, tk.rows, tk.cols,
                                   Eigen::OuterStride<>(tk.cols));
    if (cl)
      x.cls = ConstRowMap<double>(cl->values.data() + e * cl->rows * cl->cols, cl->rows, cl->cols,
                                  Eigen::OuterStride<>(cl->cols));
    x.intra_labels = Eigen::Map<const VectorX<double>>(pl.values.data() + e * pl.rows, pl.rows);
    x.inter_labels = Eigen::Map<const VectorX<double>>(vl.values.data() + e * vl.rows, vl.rows);
    d.data.examples.push_back(std::move(x));
  }
  return d;
}

// A Python exception raised inside the epoch callback, carried through the C++ fit.
struct CallbackRaised {};

py::list py_fit(PyHeads& heads, const PyDataset& train, const TrainOptions& options,
                const PyDataset* heldout, const py::object& on_epoch) {
  std::optional<py::error_already_set> raised;
  EpochCallback cb;
  if (!on_epoch.is_none()) {
    cb = [&](const EpochReport& r) {
      py::gil_scoped_acquire acquire;
      try {
        on_epoch(r);
      } catch (py::error_already_set& e) {
        raised = std::move(e);
        throw CallbackRaised{};
      }
    };
  }
  std::vector<EpochReport> history;
  Heads<double> work = heads.h;
  try {
    py::gil_scoped_release release;
    history = fit<double>(work, train.data, options, heldout ? &heldout->data : nullptr, cb);
  } catch (const CallbackRaised&) {
    heads.h = work;  // the epochs finished before the callback raised
    throw std::move(*raised);
  }
  heads.h = work;
  py::list out;
  for (const auto& r : history) out.append(py::cast(r));
  return out;
}

// =====================================================================================
// Files: tokens and scores
// =====================================================================================

struct PyTokenFile {
  ViewLayout layout;
  py::object tokens, cls;
};

}  // namespace

void bind_core(py::module_& m) {
  // ---- errors: bfa's types, derived from the built-in ones users catch
  static py::exception<InvalidArgument> invalid(m, "InvalidArgument", PyExc_ValueError);
  static py::exception<FormatError> format(m, "FormatError", invalid.ptr());
  static py::exception<NonFiniteError> nonfinite(m, "NonFiniteError", invalid.ptr());
  static py::exception<IoError> ioerr(m, "IoError", PyExc_OSError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const FormatError& e) {
      PyErr_SetString(format.ptr(), e.what());
    } catch (const NonFiniteError& e) {
      PyErr_SetString(nonfinite.ptr(), e.what());
    } catch (const InvalidArgument& e) {
      PyErr_SetString(invalid.ptr(), e.what());
    } catch (const IoError& e) {
      PyErr_SetString(ioerr.ptr(), e.what());
    }
  });

  // ---- layout
  py::class_<ViewLayout>(m, "ViewLayout", R"doc(
V views, each a grid of H_v x W_v patches, stacked view after view (docs/semantics.md).

Token n of view v sits at (r, c) with n = r*W_v + c; its global index is g = off_v + n.

    ViewLayout([(16, 16), (16, 16), (16, 16)])   # pi0: 3 views of 16x16
    ViewLayout.uniform(3, 27, 27)                # RDT
)doc")
      .def(py::init([](const py::iterable& grids) {
             std::vector<Grid> g;
             for (const py::handle item : grids) {
               const std::vector<Index> rc = to_indices(item, "each grid");
               if (rc.size() != 2)
                 value_error("each grid must be (rows, cols), got " +
                             py::repr(item).cast<std::string>());
               g.push_back({rc[0], rc[1]});
             }
             return ViewLayout(std::move(g));
           }),
           py::arg("grids"), "grids: a sequence of (rows, cols), one per view.")
      .def_static("uniform", &ViewLayout::uniform, py::arg("views"), py::arg("rows"),
                  py::arg("cols"), "V identical grids of rows x cols.")
      .def_property_readonly("num_views", &ViewLayout::num_views, "V")
      .def_property_readonly("num_tokens", &ViewLayout::num_tokens, "N = sum of H_v*W_v")
      .def_property_readonly(
          "grids",
          [](const ViewLayout& l) {
            py::list out;
            for (const Grid& g : l.grids()) out.append(py::make_tuple(g.rows, g.cols));
            return out;
          },
          "[(H_v, W_v), ...]")
      .def(
          "offset",
          [](const ViewLayout& l, Index v) {
            if (v < 0 || v > l.num_views()) throw py::index_error("view index out of range");
            return l.offset(v);
          },
          py::arg("view"), "off_v = N_0 + ... + N_{v-1} (v = V gives N).")
      .def(
          "view_size",
          [](const ViewLayout& l, Index v) {
            if (v < 0 || v >= l.num_views()) throw py::index_error("view index out of range");
            return l.view_size(v);
          },
          py::arg("view"), "N_v = H_v*W_v.")
      .def(
          "global_index",
          [](const ViewLayout& l, Index v, Index r, Index c) {
            if (v < 0 || v >= l.num_views() || r < 0 || r >= l.grid(v).rows || c < 0 ||
                c >= l.grid(v).cols)
              throw py::index_error("(view, row, col) outside the layout");
            return l.global(v, r, c);
          },
          py::arg("view"), py::arg("row"), py::arg("col"), "g = off_v + row*W_v + col.")
      .def(
          "locate",
          [](const ViewLayout& l, Index g) {
            const TokenPosition p = l.locate(g);
            return py::make_tuple(p.view, p.row, p.col);
          },
          py::arg("index"), "(view, row, col) of global index g.")
      .def(py::self == py::self)
      .def("__repr__", [](const ViewLayout& l) {
        std::string s = "ViewLayout([";
        for (std::size_t v = 0; v < l.grids().size(); ++v)
          s += (v ? ", (" : "(") + std::to_string(l.grids()[v].rows) + ", " +
               std::to_string(l.grids()[v].cols) + ")";
        return s + "])";
      });

  m.def("default_alpha", &default_alpha, py::arg("views"),
        "Paper default local drop ratios: (0.3, 0.2, 0.2) for V=3, else 0.2 per view.");

  // ---- selection options
  py::class_<SelectionOptions>(m, "SelectionOptions", R"doc(
Options of the BFA++ selection (docs/semantics.md).

alpha          per-view local drop ratios in [0, 1]; None: default_alpha(V)
beta           global drop ratio in [0, 1) (0.5)
saw            spatial adaptive weighting on (True) or off (the no_saw ablation)
eps            SAW's epsilon > 0 (0.01)
normalization  'minmax' (default), 'max' or 'none'
strict         non-finite scores raise NonFiniteError instead of being replaced by 0
)doc")
      .def(py::init(&make_selection_options), py::arg("alpha") = py::none(),
           py::arg("beta") = kDefaultBeta, py::arg("saw") = true, py::arg("eps") = 0.01,
           py::arg("normalization") = "minmax", py::arg("strict") = false)
      .def_property(
          "alpha", [](const SelectionOptions& o) { return o.alpha; },
          [](SelectionOptions& o, const std::vector<double>& a) { o.alpha = a; },
          "per-view local drop ratios (empty: the default for V)")
      .def_readwrite("beta", &SelectionOptions::beta)
      .def_property(
          "saw", [](const SelectionOptions& o) { return o.saw.enabled; },
          [](SelectionOptions& o, bool b) { o.saw.enabled = b; })
      .def_property(
          "eps", [](const SelectionOptions& o) { return o.saw.eps; },
          [](SelectionOptions& o, double e) { o.saw.eps = e; })
      .def_property(
          "normalization",
          [](const SelectionOptions& o) { return std::string(to_string(o.saw.normalization)); },
          [](SelectionOptions& o, const std::string& n) {
            o.saw.normalization = parse_normalization(n);
          })
      .def_readwrite("strict", &SelectionOptions::strict)
      .def("__repr__", [](const SelectionOptions& o) {
        std::ostringstream s;
        s << "SelectionOptions(alpha=[";
        for (std::size_t i = 0; i < o.alpha.size(); ++i) s << (i ? ", " : "") << o.alpha[i];
        s << "], beta=" << o.beta << ", saw=" << (o.saw.enabled ? "True" : "False")
          << ", eps=" << o.saw.eps << ", normalization='" << to_string(o.saw.normalization)
          << "', strict=" << (o.strict ? "True" : "False") << ")";
        return s.str();
      });

  // ---- selection result
  py::class_<PySelection>(m, "Selection", R"doc(
The result of a selection (docs/semantics.md), owned by Python.

kept               int64 [K]: global token indices, ascending (position ids, index_select)
kept_per_view      int64 [V]: how many of them each view keeps (sums to K)
intra              float64 [N]: S_intra after non-finite replacement
refined            float64 [N]: the refined scores (SAW + normalisation)
inter              float64 [V]: S_inter after non-finite replacement
replaced_nonfinite how many non-finite scores were replaced by 0
side               the pruned side arrays (Pruner.prune), in the order given
)doc")
      .def_property_readonly(
          "kept", [](py::object self) { return vector_view(self, self.cast<PySelection&>().kept); })
      .def_property_readonly("kept_per_view",
                             [](py::object self) {
                               return vector_view(self, self.cast<PySelection&>().kept_per_view);
                             })
      .def_property_readonly(
          "intra",
          [](py::object self) { return vector_view(self, self.cast<PySelection&>().intra); })
      .def_property_readonly(
          "refined",
          [](py::object self) { return vector_view(self, self.cast<PySelection&>().refined); })
      .def_property_readonly(
          "inter",
          [](py::object self) { return vector_view(self, self.cast<PySelection&>().inter); })
      .def_readonly("replaced_nonfinite", &PySelection::replaced_nonfinite)
      .def_property_readonly("side",
                             [](const PySelection& s) { return s.side ? s.side : py::list(); })
      .def("__len__", [](const PySelection& s) { return s.kept.size(); })
      .def("__repr__", [](const PySelection& s) {
        std::string r = "Selection(K=" + std::to_string(s.kept.size()) + ", kept_per_view=[";
        for (std::size_t i = 0; i < s.kept_per_view.size(); ++i)
          r += (i ? ", " : "") + std::to_string(s.kept_per_view[i]);
        return r + "], replaced_nonfinite=" + std::to_string(s.replaced_nonfinite) + ")";
      });

  py::class_<PySelector>(m, "Selector", R"doc(
Scores -> Selection: non-finite handling, SAW and normalisation, hierarchical selection
(docs/semantics.md), for a runtime that runs the heads elsewhere.

    sel = Selector(layout, SelectionOptions()).select(intra, inter)

intra: N sigmoid scores (view-major raster order), inter: V scores. float32 scores run
Selector<float>, float64 Selector<double> (the C++ classes; both give the selection of the
double sums). Thread safety: calls on one object are serialised.
)doc")
      .def(py::init<const ViewLayout&, const SelectionOptions&>(), py::arg("layout"),
           py::arg("options") = SelectionOptions())
      .def("select", &PySelector::select, py::arg("intra"), py::arg("inter"),
           "Selects from N intra scores and V inter scores; returns a Selection.")
      .def_property_readonly("output_size", &PySelector::output_size, "K")
      .def_property_readonly("layout", &PySelector::layout)
      .def_property_readonly("options", &PySelector::options);

  // ---- heads
  py::class_<PyHeads>(m, "Heads", R"doc(
The two importance heads (docs/semantics.md): intra D -> 1 per token, inter V*D_c -> V, each a chain
of Linear layers with one activation between them, then a sigmoid. Held in float64.

Tensor names are PyTorch's state_dict names (intra.{k}.weight [out, in], intra.{k}.bias,
inter.{k}.weight, inter.{k}.bias, k the nn.Sequential indices 0, 2, 4, ...).
)doc")
      .def_static(
          "random",
          [](Index token_dim, Index views, std::optional<Index> summary_dim,
             const std::vector<Index>& intra_hidden, const std::vector<Index>& inter_hidden,
             const std::string& activation, std::uint64_t seed) {
            return PyHeads{Heads<double>::random(token_dim, views, summary_dim.value_or(token_dim),
                                                 intra_hidden, inter_hidden,
                                                 parse_activation(activation), seed)};
          },
          py::arg("token_dim"), py::arg("views"), py::arg("summary_dim") = py::none(),
          py::arg("intra_hidden") = std::vector<Index>{256},
          py::arg("inter_hidden") = std::vector<Index>{64}, py::arg("activation") = "gelu",
          py::arg("seed") = 0,
          "Seeded heads with torch.nn.Linear's default initialisation (summary_dim None: D).")
      .def_static(
          "load",
          [](const std::string& path, Index token_dim, Index num_views, Index summary_dim) {
            py::gil_scoped_release release;
            return PyHeads{io::load_heads<double>(
                path, io::HeadsExpectation{token_dim, num_views, summary_dim})};
          },
          py::arg("path"), py::arg("token_dim") = 0, py::arg("num_views") = 0,
          py::arg("summary_dim") = 0,
          "Reads a heads safetensors file (0: that dimension is not checked). Raises "
          "FormatError (a ValueError) naming the file when it breaks the format, IoError "
          "(an OSError) when it cannot be read.")
      .def(
          "save",
          [](const PyHeads& h, const std::string& path, const std::string& dtype) {
            const io::Dtype d = parse_stored(dtype);
            py::gil_scoped_release release;
            io::save_heads(path, h.h, d);
          },
          py::arg("path"), py::arg("dtype") = "F32",
          "Writes a safetensors file that Heads.load, the C++ loader, `bfa prune --weights` "
          "and torch's load_state_dict read.")
      .def_static(
          "from_tensors",
          [](const py::dict& t, const std::string& a) { return PyHeads{heads_from_tensors(t, a)}; },
          py::arg("tensors"), py::arg("activation") = "gelu",
          "Heads from a mapping name -> array (a state_dict: torch tensors, numpy "
          "arrays). Names outside intra.*/inter.* are ignored; everything else is "
          "checked as Heads.load checks a file.")
      .def(
          "to_tensors", [](const PyHeads& h) { return heads_to_tensors(h.h); },
          "The weights as a dict name -> float64 numpy array (state_dict names).")
      .def("score", &heads_score, py::arg("layout"), py::arg("tokens"), py::arg("cls") = py::none(),
           "S_intra [N] and S_inter [V] (float64) of one observation, tokens [N, D] (any float "
           "dtype, any row stride); cls [V, D_c] or None for the per-view token means.")
      .def_property_readonly(
          "token_dim", [](const PyHeads& h) { return h.h.token_dim(); }, "D")
      .def_property_readonly(
          "num_views", [](const PyHeads& h) { return h.h.num_views(); }, "V")
      .def_property_readonly(
          "summary_dim", [](const PyHeads& h) { return h.h.summary_dim(); }, "D_c")
      .def_property_readonly(
          "activation",
          [](const PyHeads& h) { return std::string(to_string(h.h.intra.activation())); })
      .def_property_readonly(
          "intra_widths", [](const PyHeads& h) { return widths(h.h.intra); }, "[D, hidden..., 1]")
      .def_property_readonly(
          "inter_widths", [](const PyHeads& h) { return widths(h.h.inter); },
          "[V*D_c, hidden..., V]")
      .def("__repr__", [](const PyHeads& h) {
        std::ostringstream s;
        s << "Heads(token_dim=" << h.h.token_dim() << ", views=" << h.h.num_views()
          << ", summary_dim=" << h.h.summary_dim() << ", activation='"
          << to_string(h.h.intra.activation()) << "')";
        return s.str();
      });

  // ---- pruner
  py::class_<PyPruner>(m, "Pruner", R"doc(
BFA++ end to end: heads -> SAW -> hierarchical selection -> the kept rows (docs/semantics.md).

    pruner = Pruner(heads, layout, SelectionOptions(), max_batch=1, threads=1)
    pruned, sel = pruner.prune(tokens)          # tokens [N, D] -> pruned [K, D]

Configured once (validated, every buffer allocated); each prune reads the caller's tokens in
place (numpy, torch, JAX: DLPack or the buffer protocol; float32/float64/float16/bfloat16;
any row stride with a contiguous last axis) and writes K rows into `out` (a new array like
the tokens when None: a torch tensor for torch tokens, else numpy). The GIL is released while
C++ computes. precision: 'float32' (Pruner<float>, default) or 'float64' (Pruner<double>).
head_precision: the heads' GEMM arithmetic, 'fp32' (default), or opt-in 'bf16' / 'int8'
(float32 pruners only; a few kept tokens may differ from fp32, docs/python.md). It is asked
for speed: where this CPU runs it slower than fp32 (bf16 without bf16 instructions, int8 on
the baseline kernel set) the heads run in fp32, unless force_head_precision=True;
head_precision_run says what runs. rescore_fraction (PrunerOptions::rescore_fraction, in
[0, 1]): where a reduced precision runs, the tokens within that fraction of the survivors
on each side of the global cut, and each view's extremes, are re-scored by the fp32 intra
head before a second selection; 0: the reduced precision alone; no effect on fp32.
)doc")
      .def(py::init<const PyHeads&, const ViewLayout&, const SelectionOptions&, Index, Index,
                    const std::string&, const std::string&, bool, double>(),
           py::arg("heads"), py::arg("layout"), py::arg("options") = SelectionOptions(),
           py::arg("max_batch") = 1, py::arg("threads") = 1, py::arg("precision") = "float32",
           py::arg("head_precision") = "fp32", py::arg("force_head_precision") = false,
           py::arg("rescore_fraction") = PrunerOptions{}.rescore_fraction)
      .def(
          "prune",
          [](PyPruner& p, const py::handle& tokens, const py::handle& cls, const py::handle& out,
             const py::sequence& side) { return p.prune(tokens, cls, out, side, false); },
          py::arg("tokens"), py::arg("cls") = py::none(), py::arg("out") = py::none(),
          py::arg("side") = py::tuple(), R"doc(
Prunes one observation. Returns (pruned, selection).

tokens  [N, D] (or [1, N, D]), not copied
cls     [V, D_c] CLS rows (same dtype), or None: per-view token means (needs D_c = D)
out     [K, D] of the tokens' dtype, written in place; None: a new array
side    arrays of N rows gathered with the tokens (e.g. position embeddings): each an
        (input [N, C], output [K, C]) pair, or a bare input (an output is made); any dtype
        with 2-, 4- or 8-byte elements. The outputs are in selection.side.
)doc")
      .def(
          "prune_batch",
          [](PyPruner& p, const py::handle& tokens, const py::handle& cls, const py::handle& out,
             const py::sequence& side) { return p.prune(tokens, cls, out, side, true); },
          py::arg("tokens"), py::arg("cls") = py::none(), py::arg("out") = py::none(),
          py::arg("side") = py::tuple(),
          "Prunes B <= max_batch observations, tokens [B, N, D] (cls [B, V, D_c], out [B, K, D], "
          "side inputs [B, N, C]) on `threads` threads. Returns (pruned, [Selection] * B), "
          "identical to B calls of prune.")
      .def("select", &PyPruner::select, py::arg("tokens"), py::arg("cls") = py::none(),
           "Scores and selects one observation without writing tokens; returns a Selection.")
      .def_property_readonly("output_size", &PyPruner::output_size,
                             "K, the rows every prune writes")
      .def_property_readonly("input_size", &PyPruner::input_size, "N")
      .def_property_readonly("token_dim", &PyPruner::token_dim, "D")
      .def_property_readonly("summary_dim", &PyPruner::summary_dim, "D_c")
      .def_property_readonly("max_batch", &PyPruner::max_batch)
      .def_property_readonly("threads", &PyPruner::threads)
      .def_property_readonly("precision", &PyPruner::precision)
      .def_property_readonly("head_precision", &PyPruner::head_precision,
                             "'fp32', 'bf16' or 'int8': the heads' GEMM arithmetic asked for")
      .def_property_readonly("head_precision_run", &PyPruner::head_precision_run,
                             "the arithmetic the heads run: head_precision, or 'fp32' where "
                             "this CPU runs it slower and force_head_precision is off")
      .def_property_readonly("rescore_fraction", &PyPruner::rescore_fraction,
                             "PrunerOptions::rescore_fraction: the share of the survivors "
                             "re-scored in fp32 on each side of the global cut where a "
                             "reduced head precision runs (0: none)")
      .def_property_readonly("layout", &PyPruner::layout);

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

  // ---- training
  py::class_<PyAuxLoss>(m, "AuxLossResult", R"doc(
L_aux and its gradients (bfa.aux_loss).

loss, intra, inter  L_aux = lambda_inter*L_inter + lambda_intra*L_intra, L_intra, L_inter
                    (batch: the mean over the observations)
grads               dict state_dict name -> float64 gradient (intra.0.weight, ...)
d_tokens            dL/dtokens, shape of the tokens (total: also through the token means
                    when cls is None)
d_tokens_intra      dL/dtokens through the intra head only
d_summaries         dL/dc_v, [V, D_c] (or [B, V, D_c])
d_cls               d_summaries when cls was given, else None
)doc")
      .def_readonly("loss", &PyAuxLoss::loss)
      .def_readonly("intra", &PyAuxLoss::intra)
      .def_readonly("inter", &PyAuxLoss::inter)
      .def_readonly("grads", &PyAuxLoss::grads)
      .def_readonly("d_tokens", &PyAuxLoss::d_tokens)
      .def_readonly("d_tokens_intra", &PyAuxLoss::d_tokens_intra)
      .def_readonly("d_summaries", &PyAuxLoss::d_summaries)
      .def_readonly("d_cls", &PyAuxLoss::d_cls)
      .def("__iter__",
           [](const PyAuxLoss& r) { return py::iter(py::make_tuple(r.loss, r.intra, r.inter)); })
      .def("__repr__", [](const PyAuxLoss& r) {
        std::ostringstream s;
        s.precision(17);
        s << "AuxLossResult(loss=" << r.loss << ", intra=" << r.intra << ", inter=" << r.inter
          << ")";
        return s.str();
      });

  m.def("aux_loss", &py_aux_loss, py::arg("heads"), py::arg("tokens"), py::arg("patch_labels"),
        py::arg("view_labels"), py::arg("layout"), py::arg("cls") = py::none(),
        py::arg("lambda_inter") = 0.1, py::arg("lambda_intra") = 0.1, R"doc(
The auxiliary loss of BFA++ post-training (docs/training.md, train.hpp) and all its gradients, in
float64.

tokens        [N, D] or [B, N, D]
patch_labels  [N] or [B, N], targets in [0, 1] (Intra-IP)
view_labels   [V] or [B, V], targets in [0, 1] (Inter-IP)
cls           [V, D_c] or [B, V, D_c]; None: the per-view token means
Returns an AuxLossResult (loss, intra, inter, grads, d_tokens, d_cls, ...). For a batch the
loss is (1/B) sum_b L_aux(b), as bfa's trainer minimises.
)doc");

  py::class_<TrainOptions>(m, "TrainOptions", "Settings of fit (train.hpp): Adam, lambdas, epochs.")
      .def(py::init([](Index epochs, Index batch_size, double learning_rate, double beta1,
                       double beta2, double eps, double weight_decay, bool decoupled,
                       double lambda_inter, double lambda_intra, std::uint64_t seed, bool shuffle,
                       Index patience, double min_delta, bool keep_best) {
             TrainOptions o;
             o.epochs = epochs;
             o.batch_size = batch_size;
             o.learning_rate = learning_rate;
             o.beta1 = beta1;
             o.beta2 = beta2;
             o.eps = eps;
             o.weight_decay = weight_decay;
             o.decoupled_weight_decay = decoupled;
             o.lambda_inter = lambda_inter;
             o.lambda_intra = lambda_intra;
             o.seed = seed;
             o.shuffle = shuffle;
             o.patience = patience;
             o.min_delta = min_delta;
             o.keep_best = keep_best;
             return o;
           }),
           py::arg("epochs") = 10, py::arg("batch_size") = 16, py::arg("learning_rate") = 1e-3,
           py::arg("beta1") = 0.9, py::arg("beta2") = 0.999, py::arg("eps") = 1e-8,
           py::arg("weight_decay") = 0.0, py::arg("decoupled_weight_decay") = false,
           py::arg("lambda_inter") = 0.1, py::arg("lambda_intra") = 0.1, py::arg("seed") = 0,
           py::arg("shuffle") = true, py::arg("patience") = 0, py::arg("min_delta") = 0.0,
           py::arg("keep_best") = false)
      .def_readwrite("epochs", &TrainOptions::epochs)
      .def_readwrite("batch_size", &TrainOptions::batch_size)
      .def_readwrite("learning_rate", &TrainOptions::learning_rate)
      .def_readwrite("beta1", &TrainOptions::beta1)
      .def_readwrite("beta2", &TrainOptions::beta2)
      .def_readwrite("eps", &TrainOptions::eps)
      .def_readwrite("weight_decay", &TrainOptions::weight_decay)
      .def_readwrite("decoupled_weight_decay", &TrainOptions::decoupled_weight_decay)
      .def_readwrite("lambda_inter", &TrainOptions::lambda_inter)
      .def_readwrite("lambda_intra", &TrainOptions::lambda_intra)
      .def_readwrite("seed", &TrainOptions::seed)
      .def_readwrite("shuffle", &TrainOptions::shuffle)
      .def_readwrite("patience", &TrainOptions::patience,
                     "early stopping: epochs in a row without held-out improvement (0: off)")
      .def_readwrite("min_delta", &TrainOptions::min_delta,
                     "early stopping: the improvement an epoch must beat the best by")
      .def_readwrite("keep_best", &TrainOptions::keep_best,
                     "return the weights of the best held-out epoch, not the last");

  py::class_<EvalMetrics>(m, "EvalMetrics", "Held-out quality of the heads (train.hpp).")
      .def_readonly("examples", &EvalMetrics::examples)
      .def_readonly("intra_loss", &EvalMetrics::intra_loss)
      .def_readonly("inter_loss", &EvalMetrics::inter_loss)
      .def_readonly("aux_loss", &EvalMetrics::aux_loss)
      .def_readonly("token_recall", &EvalMetrics::token_recall)
      .def_readonly("token_precision", &EvalMetrics::token_precision)
      .def_readonly("topk_recall", &EvalMetrics::topk_recall)
      .def_readonly("view_accuracy", &EvalMetrics::view_accuracy);

  py::class_<EpochReport>(m, "EpochReport", "What fit reports after each epoch.")
      .def_readonly("epoch", &EpochReport::epoch)
      .def_readonly("steps", &EpochReport::steps)
      .def_readonly("train_loss", &EpochReport::train_loss)
      .def_readonly("heldout", &EpochReport::heldout)
      .def_readonly("best_epoch", &EpochReport::best_epoch)
      .def_readonly("epochs_without_improvement", &EpochReport::epochs_without_improvement)
      .def("__repr__", [](const EpochReport& r) {
        return "EpochReport(epoch=" + std::to_string(r.epoch) +
               ", train_loss=" + std::to_string(r.train_loss) + ")";
      });

  py::class_<PyDataset>(m, "Dataset", R"doc(
Frozen features with labels, for fit and evaluate (train.hpp's Dataset, float64).

tokens [E, N, D], patch_labels [E, N], view_labels [E, V], cls [E, V, D_c] or None.
)doc")
      .def(py::init(&make_dataset), py::arg("layout"), py::arg("tokens"), py::arg("patch_labels"),
           py::arg("view_labels"), py::arg("cls") = py::none())
      .def("__len__", [](const PyDataset& d) { return d.data.size(); })
      .def_property_readonly("layout", [](const PyDataset& d) { return d.data.layout; });

  m.def("fit", &py_fit, py::arg("heads"), py::arg("train"), py::arg("options") = TrainOptions(),
        py::arg("heldout") = nullptr, py::arg("on_epoch") = py::none(), R"doc(
Trains both heads in place on frozen features with minibatch Adam (train.hpp's fit, float64).
on_epoch(report) is called after every epoch (an exception it raises stops training and
propagates; the heads keep the epochs done). Returns the list of EpochReport.
)doc");
  m.def(
      "evaluate",
      [](const PyHeads& h, const PyDataset& d, double lambda_inter, double lambda_intra) {
        py::gil_scoped_release release;
        return evaluate<double>(h.h, d.data, AuxLossWeights{lambda_inter, lambda_intra});
      },
      py::arg("heads"), py::arg("data"), py::arg("lambda_inter") = 0.1,
      py::arg("lambda_intra") = 0.1, "Held-out metrics of the heads (EvalMetrics).");

  // ---- tokens and scores files
  py::class_<PyTokenFile>(m, "TokenFile",
                          "A tokens file: layout, tokens [N, D], cls [V, D_c] or None.")
      .def_readonly("layout", &PyTokenFile::layout)
      .def_readonly("tokens", &PyTokenFile::tokens)
      .def_readonly("cls", &PyTokenFile::cls);
  m.def(
      "load_tokens",
      [](const std::string& path) {
        io::TokenFile<double> f;
        {
          py::gil_scoped_release release;
          f = io::load_tokens<double>(path);
        }
        return PyTokenFile{
            f.layout, to_numpy(f.tokens),
            f.cls.rows() == 0 ? py::object(py::none()) : py::object(to_numpy(f.cls))};
      },
      py::arg("path"),
      "Reads tokens.{v} [H_v, W_v, D] and the optional cls [V, D_c] (float64 arrays).");
  m.def(
      "save_tokens",
      [](const std::string& path, const ViewLayout& layout, const py::handle& tokens,
         const py::handle& cls, const std::string& dtype) {
        const Doubles t = to_doubles(tokens, "tokens");
        if (t.shape.size() != 2 || t.shape[0] != layout.num_tokens())
          value_error("tokens must be [N=" + std::to_string(layout.num_tokens()) +
                      ", D], got shape " + shape_string(t.shape));
        const RowMatrixXd tm =
            Eigen::Map<const RowMatrixXd>(t.values.data(), t.shape[0], t.shape[1]);
        std::optional<RowMatrixXd> cm;
        if (!cls.is_none()) {
          const Doubles c = to_doubles(cls, "cls");
          if (c.shape.size() != 2)
            value_error("cls must be [V, D_c], got shape " + shape_string(c.shape));
          cm = Eigen::Map<const RowMatrixXd>(c.values.data(), c.shape[0], c.shape[1]);
        }
        const io::Dtype d = parse_stored(dtype);
        py::gil_scoped_release release;
        io::save_tokens<double>(path, layout, tm, cm ? &*cm : nullptr, d);
      },
      py::arg("path"), py::arg("layout"), py::arg("tokens"), py::arg("cls") = py::none(),
      py::arg("dtype") = "F32", "Writes a tokens file (tokens [N, D] split into tokens.{v}).");
  m.def(
      "load_scores",
      [](const std::string& path) {
        io::ScoreFile<double> f;
        {
          py::gil_scoped_release release;
          f = io::load_scores<double>(path);
        }
        return py::make_tuple(f.layout, to_numpy(f.intra), to_numpy(f.inter));
      },
      py::arg("path"), "Reads a scores file: (layout, intra [N], inter [V]) as float64.");
  m.def(
      "save_scores",
      [](const std::string& path, const ViewLayout& layout, const py::handle& intra,
         const py::handle& inter, const std::string& dtype) {
        const Doubles i = to_doubles(intra, "intra");
        const Doubles e = to_doubles(inter, "inter");
        if (Index(i.values.size()) != layout.num_tokens())
          value_error("intra must hold N=" + std::to_string(layout.num_tokens()) +
                      " scores, got shape " + shape_string(i.shape));
        if (Index(e.values.size()) != layout.num_views())
          value_error("inter must hold V=" + std::to_string(layout.num_views()) +
                      " scores, got shape " + shape_string(e.shape));
        const io::Dtype d = parse_stored(dtype);
        py::gil_scoped_release release;
        io::save_scores<double>(path, layout, i.values.data(), e.values.data(), d);
      },
      py::arg("path"), py::arg("layout"), py::arg("intra"), py::arg("inter"),
      py::arg("dtype") = "F32", "Writes a scores file (intra.{v} [H_v, W_v], inter [V]).");
}

}  // namespace bfa::python

PYBIND11_MODULE(_bfa, m) {
  m.doc() = "bfa: BFA++ hierarchical visual token pruning (the compiled core; import bfa)";
  m.attr("__version__") = bfa::version();
  bfa::python::bind_core(m);
  bfa::python::bind_extra(m);
}
