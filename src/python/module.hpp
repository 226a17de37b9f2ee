#pragma once
// What the binding files of the Python module share: one bind_* per concept, each in the
// file named after the header it binds (src/python/<header>.cpp), and the Python-side types
// that more than one of them uses. module.cpp calls the bind_* in the order below: a type
// is registered before the functions whose signatures name it (pybind11 writes the C++ name
// of a type not yet registered into a signature).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <string>
#include <vector>

#include "bfa/heads.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/layout.hpp"
#include "bfa/selection.hpp"

namespace bfa {
struct PatchSize;
}  // namespace bfa

namespace bfa::python {

namespace py = pybind11;

/// InvalidArgument, FormatError, NonFiniteError, IoError and their translator (error.cpp).
void bind_error(py::module_& m);
/// `_array_info`, what the module reads from an array (arrays.cpp).
void bind_arrays(py::module_& m);
/// ViewLayout (layout.cpp).
void bind_layout(py::module_& m);
/// default_alpha, SelectionOptions, Selection, Selector (selection.cpp).
void bind_selection(py::module_& m);
/// Heads, their files and tensors (heads.cpp).
void bind_heads(py::module_& m);
/// Pruner (pruner.cpp).
void bind_pruner(py::module_& m);
/// aux_loss, TrainOptions, EvalMetrics, EpochReport, Dataset, fit, evaluate (train.cpp).
void bind_train(py::module_& m);
/// The strategies (strategies.cpp).
void bind_strategies(py::module_& m);
/// Annotation: boxes, resizes, phases, camera roles, annotate (annotate.cpp).
void bind_annotate(py::module_& m);
/// The files: tokens, scores, labels, features, raw safetensors (io.cpp).
void bind_io(py::module_& m);
/// The submodule bfa.viz (viz.cpp).
void bind_viz(py::module_& m);

// ---- types and conversions more than one binding file uses

/// A selection, owned by Python (a copy of the C++ result, which the C++ objects reuse).
/// Bound in selection.cpp; the Pruner returns it too.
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

/// The heads as Python holds them, in float64. Bound in heads.cpp; the Pruner and the
/// training functions take them.
struct PyHeads {
  Heads<double> h;
};

/// (rows, cols) integers -> Grid; TypeError naming `name` otherwise (layout.cpp).
Grid to_grid(const py::handle& obj, const char* name);
/// Grid -> (rows, cols), and grids -> [(rows, cols), ...] (layout.cpp).
py::tuple from_grid(const Grid& g);
py::list from_grids(const std::vector<Grid>& grids);
/// A PatchSize, an int (square) or (width, height) -> PatchSize (annotate.cpp).
PatchSize to_patch(const py::handle& obj);

/// "F32", "F16", "BF16", "F64" (case-insensitive) -> Dtype (io.cpp).
io::Dtype parse_stored(const std::string& name);
/// A float64 numpy copy of a stored tensor, in its shape (io.cpp).
py::array_t<double> tensor_array(const io::TensorView& v);

}  // namespace bfa::python
