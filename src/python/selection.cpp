// Python bindings of selection.hpp: default_alpha, SelectionOptions, Selection (the result,
// owned by Python) and Selector (scores -> Selection).
#include "bfa/selection.hpp"

#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <mutex>
#include <optional>
#include <sstream>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {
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

}  // namespace

void bind_selection(py::module_& m) {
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
}

}  // namespace bfa::python
