// Python bindings of heads.hpp: Heads (held in float64), with their files (io/weights.hpp)
// and their state_dict-like tensors.
#include "bfa/heads.hpp"

#include <pybind11/stl.h>

#include <optional>
#include <sstream>

#include "arrays.hpp"
#include "bfa/io/weights.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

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
  for (const io::TensorInfo& t : f.tensors()) out[py::str(t.name)] = tensor_array(f.view(t.name));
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

}  // namespace

void bind_heads(py::module_& m) {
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
}

}  // namespace bfa::python
