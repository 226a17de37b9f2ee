// Python bindings of the files (include/bfa/io/ and the CLI's episode files): tokens and
// scores files, labels and features files (`bfa annotate` / `bfa train`, read with the
// CLI's own code), and raw safetensors access.
#include <pybind11/stl.h>

#include <cctype>
#include <map>
#include <optional>

#include "arrays.hpp"
#include "bfa/annotate.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "episode_files.hpp"
#include "module.hpp"

namespace bfa::python {

io::Dtype parse_stored(const std::string& name) {
  std::string n;
  for (char c : name) n += char(std::toupper(static_cast<unsigned char>(c)));
  if (n == "F32" || n == "FLOAT32") return io::Dtype::F32;
  if (n == "F64" || n == "FLOAT64") return io::Dtype::F64;
  if (n == "F16" || n == "FLOAT16") return io::Dtype::F16;
  if (n == "BF16" || n == "BFLOAT16") return io::Dtype::BF16;
  value_error("dtype must be F32, F64, F16 or BF16, got '" + name + "'");
}

py::array_t<double> tensor_array(const io::TensorView& v) {
  std::vector<py::ssize_t> shape(v.shape().begin(), v.shape().end());
  py::array_t<double> a(shape);
  v.copy_to(a.mutable_data());
  return a;
}

namespace {

struct PyTokenFile {
  ViewLayout layout;
  py::object tokens, cls;
};

struct PyLabelsFile {
  cli::LabelsFile f;
};

}  // namespace

void bind_io(py::module_& m) {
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

  // ---- episode files
  py::class_<PyLabelsFile>(m, "LabelsFile", "A labels file: layout and per-episode labels.")
      .def_property_readonly("name", [](const PyLabelsFile& f) { return f.f.name; })
      .def_property_readonly("layout", [](const PyLabelsFile& f) { return f.f.layout; })
      .def_property_readonly("episodes", [](const PyLabelsFile& f) { return f.f.episodes; });
  m.def(
      "load_labels",
      [](const std::string& path) {
        py::gil_scoped_release release;
        return PyLabelsFile{cli::load_labels(path)};
      },
      py::arg("path"), "Reads a labels file (`bfa annotate --output`, docs/file-formats.md).");
  m.def(
      "save_labels",
      [](const std::string& path, const ViewLayout& layout,
         const std::vector<EpisodeLabels>& episodes,
         const std::map<std::string, std::string>& extra) {
        cli::save_labels(path, layout, episodes, extra);
      },
      py::arg("path"), py::arg("layout"), py::arg("episodes"),
      py::arg("extra") = std::map<std::string, std::string>(),
      "Writes patch.{e} [F, N] and view.{e} [F, V] for every episode, metadata grids.");
  py::class_<cli::FeaturesFile>(m, "FeaturesFile", R"doc(
A features file (`bfa train --features`): tokens.{e} [F, N, D], optional cls.{e} [F, V, D_c],
metadata grids. FeaturesFile.open validates it; tokens(e) / cls(e) read one episode.
)doc")
      .def_static("open", &cli::FeaturesFile::open, py::arg("path"))
      .def_property_readonly("name", &cli::FeaturesFile::name)
      .def_property_readonly("layout", &cli::FeaturesFile::layout)
      .def_property_readonly("token_dim", &cli::FeaturesFile::token_dim)
      .def_property_readonly("cls_dim", &cli::FeaturesFile::cls_dim)
      .def_property_readonly("episodes", &cli::FeaturesFile::episodes)
      .def("frames", &cli::FeaturesFile::frames, py::arg("episode"))
      .def(
          "tokens",
          [](const cli::FeaturesFile& f, Index e) {
            const RowMatrixXf t = f.tokens(e);
            const Index F = f.frames(e), N = f.layout().num_tokens();
            return to_numpy(t.data(), {py::ssize_t(F), py::ssize_t(N), py::ssize_t(t.cols())});
          },
          py::arg("episode"), "Episode e's tokens [F, N, D] (float32).")
      .def(
          "cls",
          [](const cli::FeaturesFile& f, Index e) -> py::object {
            const RowMatrixXf c = f.cls(e);
            if (c.rows() == 0) return py::none();
            const Index F = f.frames(e), V = f.layout().num_views();
            return to_numpy(c.data(), {py::ssize_t(F), py::ssize_t(V), py::ssize_t(c.cols())});
          },
          py::arg("episode"), "Episode e's CLS rows [F, V, D_c] (float32), or None.");
  m.def(
      "save_features",
      [](const std::string& path, const ViewLayout& layout, const py::dict& tokens,
         const py::object& cls, const std::string& dtype) {
        const io::Dtype stored = parse_stored(dtype);
        io::SafetensorsWriter w;
        const auto add = [&](const std::string& prefix, const py::handle& key,
                             const py::handle& value) {
          const Index e = key.cast<Index>();
          const std::string name = prefix + "." + std::to_string(e);
          const std::string label = prefix + "[" + std::to_string(e) + "]";
          const Doubles d = to_doubles(value, label.c_str());
          if (d.shape.size() != 3)
            value_error(label + " must be [F, " + (prefix == "tokens" ? "N, D" : "V, D_c") +
                        "], got shape " + shape_string(d.shape));
          w.add_matrix<double>(name, d.values.data(), d.shape, stored);
        };
        for (const auto& [k, v] : tokens) add("tokens", k, v);
        if (!cls.is_none())
          for (const auto& [k, v] : cls.cast<py::dict>()) add("cls", k, v);
        w.set_metadata("grids", cli::format_grids(layout));
        w.write(path);
        cli::FeaturesFile::open(path);  // the reader's checks, so a bad file is not left unseen
      },
      py::arg("path"), py::arg("layout"), py::arg("tokens"), py::arg("cls") = py::none(),
      py::arg("dtype") = "F32",
      "Writes a features file: tokens {episode: [F, N, D]}, cls {episode: [F, V, D_c]} or "
      "None, metadata grids; then opens it with FeaturesFile's checks (raising on a shape "
      "that does not fit the layout).");
  m.def(
      "check_agreement",
      [](const cli::FeaturesFile& f, const PyLabelsFile& l) { cli::check_agreement(f, l.f); },
      py::arg("features"), py::arg("labels"),
      "Raises ValueError unless features and labels have the same grids, episodes and frames.");

  // ---- raw safetensors
  py::class_<io::SafetensorsFile>(m, "SafetensorsFile", R"doc(
A validated safetensors file (docs/file-formats.md): every rule is checked on load, errors name the file.
tensors: the names; metadata: dict; tensor(name): float64 numpy copy; indices(name): int64
(kept indices); info(name): dtype and shape.
)doc")
      .def_static(
          "load",
          [](const std::string& path) {
            py::gil_scoped_release release;
            return io::SafetensorsFile::load(path);
          },
          py::arg("path"))
      .def_static(
          "from_bytes",
          [](const py::bytes& b, const std::string& name) {
            const std::string s = b;
            return io::SafetensorsFile::from_memory(std::vector<std::uint8_t>(s.begin(), s.end()),
                                                    name);
          },
          py::arg("data"), py::arg("name") = "<memory>")
      .def_property_readonly("name", &io::SafetensorsFile::name)
      .def_property_readonly("metadata", &io::SafetensorsFile::metadata)
      .def_property_readonly("tensors",
                             [](const io::SafetensorsFile& f) {
                               py::list l;
                               for (const auto& t : f.tensors()) l.append(t.name);
                               return l;
                             })
      .def("__contains__",
           [](const io::SafetensorsFile& f, const std::string& n) { return f.find(n) != nullptr; })
      .def(
          "info",
          [](const io::SafetensorsFile& f, const std::string& n) {
            const io::TensorInfo& t = f.at(n);
            return py::make_tuple(io::dtype_name(t.dtype), t.shape);
          },
          py::arg("name"), "(dtype name, shape) of a tensor.")
      .def(
          "tensor",
          [](const io::SafetensorsFile& f, const std::string& n) {
            return tensor_array(f.view(n));
          },
          py::arg("name"), "The tensor as a float64 numpy array.")
      .def(
          "indices",
          [](const io::SafetensorsFile& f, const std::string& n) {
            const std::vector<std::int64_t> v = f.indices(n);
            py::array_t<std::int64_t> a(py::ssize_t(v.size()));
            std::copy(v.begin(), v.end(), a.mutable_data());
            return a;
          },
          py::arg("name"),
          "An index tensor (I64, or integral floats of older files such as kept F64) as a "
          "flat int64 numpy array.");
  py::class_<io::SafetensorsWriter>(m, "SafetensorsWriter", "Builds a safetensors file.")
      .def(py::init<>())
      .def(
          "add",
          [](io::SafetensorsWriter& w, const std::string& name, const py::handle& array,
             const std::string& dtype) {
            const Doubles d = to_doubles(array, name.c_str());
            w.add_matrix<double>(name, d.values.data(), d.shape, parse_stored(dtype));
          },
          py::arg("name"), py::arg("array"), py::arg("dtype") = "F32",
          "Adds a tensor (any numeric array), stored as F32, F64, F16 or BF16.")
      .def("set_metadata", &io::SafetensorsWriter::set_metadata, py::arg("key"), py::arg("value"))
      .def("to_bytes", [](const io::SafetensorsWriter& w) { return to_bytes(w.to_bytes()); })
      .def("write", &io::SafetensorsWriter::write, py::arg("path"));
}

}  // namespace bfa::python
