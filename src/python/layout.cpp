// Python bindings of layout.hpp: ViewLayout, and the (rows, cols) tuples a Grid is in Python.
#include "bfa/layout.hpp"

#include <pybind11/operators.h>
#include <pybind11/stl.h>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {

Grid to_grid(const py::handle& obj, const char* name) {
  const auto is_int = [](const py::handle& x) {
    return py::isinstance<py::int_>(x) || py::hasattr(x, "__index__");
  };
  if (py::isinstance<py::str>(obj) || !py::isinstance<py::sequence>(obj) || py::len(obj) != 2 ||
      !is_int(obj[py::int_(0)]) || !is_int(obj[py::int_(1)]))
    throw py::type_error(std::string(name) + " must be (rows, cols) integers, got " +
                         py::repr(obj).cast<std::string>());
  return Grid{obj[py::int_(0)].cast<Index>(), obj[py::int_(1)].cast<Index>()};
}

py::tuple from_grid(const Grid& g) {
  return py::make_tuple(g.rows, g.cols);
}

py::list from_grids(const std::vector<Grid>& grids) {
  py::list out;
  for (const Grid& g : grids) out.append(from_grid(g));
  return out;
}

namespace {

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

void bind_layout(py::module_& m) {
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
          "grids", [](const ViewLayout& l) { return from_grids(l.grids()); }, "[(H_v, W_v), ...]")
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
}

}  // namespace bfa::python
