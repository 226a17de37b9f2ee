// Python bindings of pruner.hpp: Pruner (float32 or float64) on the caller's arrays in place,
// with side arrays gathered with the tokens.
#include "bfa/pruner.hpp"

#include <pybind11/stl.h>

#include <deque>
#include <memory>
#include <mutex>
#include <variant>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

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

}  // namespace

void bind_pruner(py::module_& m) {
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
}

}  // namespace bfa::python
