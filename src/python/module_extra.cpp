// The Python module `bfa._bfa`, part 2: the strategies, annotation, the pictures, the
// episode files of `bfa annotate` / `bfa train`, and raw safetensors access. As in part 1,
// everything converts and forwards to the C++ core.
#include <pybind11/operators.h>
#include <pybind11/stl.h>

#include <map>
#include <mutex>
#include <optional>

#include "arrays.hpp"
#include "bfa/annotate.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/strategies.hpp"
#if BFA_WITH_VIZ  // the pictures, where this build has them (BFA_VIZ)
#include "bfa/viz.hpp"
#else
#include "no_pictures.hpp"
#endif
#include "episode_files.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

[[noreturn]] void value_error(const std::string& m) {
  throw py::value_error(m);
}

std::string shape_string(const std::vector<std::int64_t>& s) {
  std::string out = "[";
  for (std::size_t i = 0; i < s.size(); ++i) out += (i ? ", " : "") + std::to_string(s[i]);
  return out + "]";
}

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

PatchSize to_patch(const py::handle& obj) {
  if (py::isinstance<PatchSize>(obj)) return obj.cast<PatchSize>();
  if (py::isinstance<py::int_>(obj)) {
    const Index s = obj.cast<Index>();
    return PatchSize{s, s};
  }
  if (!py::isinstance<py::sequence>(obj) || py::len(obj) != 2)
    throw py::type_error("patch must be a PatchSize, an int or (width, height), got " +
                         py::repr(obj).cast<std::string>());
  for (int i = 0; i < 2; ++i)
    if (!py::isinstance<py::int_>(obj[py::int_(i)]))
      throw py::type_error("patch must be (width, height) integers, got " +
                           py::repr(obj).cast<std::string>());
  return PatchSize{obj[py::int_(0)].cast<Index>(), obj[py::int_(1)].cast<Index>()};
}

Box to_box(const py::handle& obj, std::size_t i) {
  if (py::isinstance<Box>(obj)) return obj.cast<Box>();
  const Doubles d = to_doubles(obj, "box");
  if (d.values.size() != 4)
    value_error("box " + std::to_string(i) + " must be a Box or (x0, y0, x1, y1), got shape " +
                shape_string(d.shape));
  return Box{d.values[0], d.values[1], d.values[2], d.values[3]};
}

std::vector<Box> to_boxes(const py::iterable& boxes) {
  std::vector<Box> out;
  for (const py::handle b : boxes) out.push_back(to_box(b, out.size()));
  return out;
}

py::array_t<float> labels_array(const VectorX<float>& v) {
  return to_numpy(v.data(), {py::ssize_t(v.size())});
}

Phase to_phase(const py::handle& obj) {
  if (py::isinstance<py::str>(obj)) {
    const std::string n = obj.cast<std::string>();
    if (const auto p = phase_from_name(n)) return *p;
    value_error("unknown phase '" + n +
                "' (idle, approaching, starting-operation, moving-with-object, retracting)");
  }
  return obj.cast<Phase>();
}

// ---- strategies

class PyStrategy {
 public:
  explicit PyStrategy(std::unique_ptr<Strategy> s) : s_(std::move(s)), r_(s_->make_result()) {}
  Strategy& get() { return *s_; }
  const Strategy& get() const { return *s_; }

  StrategyResult run(const py::handle& intra, const py::handle& inter, const py::handle& tokens,
                     const py::handle& external) {
    std::optional<Floats> i, e, x;
    if (!intra.is_none()) i = to_floats(intra, "intra");
    if (!inter.is_none()) e = to_floats(inter, "inter");
    if (!external.is_none()) x = to_floats(external, "external");
    std::optional<ArrayView> tv;
    RowMatrixXf converted;
    TokenMap<float> tmap;
    if (!tokens.is_none()) {
      tv = view_array(tokens, "tokens");
      require_float(*tv);
      const Matrix t = as_matrix(*tv, false);
      if (t.dtype == Dtype::f32) {
        tmap = TokenMap<float>(static_cast<const float*>(t.data), t.rows, t.cols, t.stride);
      } else {
        const Floats f = to_floats(tokens, "tokens");
        converted = Eigen::Map<const RowMatrixXf>(f.values.data(), t.rows, t.cols);
        tmap = token_map(converted);
      }
    }
    StrategyInputs in;
    if (i) in.intra = ScoreSpan(i->values.data(), Index(i->values.size()));
    if (e) in.inter = ScoreSpan(e->values.data(), Index(e->values.size()));
    if (x) in.external = ScoreSpan(x->values.data(), Index(x->values.size()));
    in.tokens = tmap;
    py::gil_scoped_release release;
    std::lock_guard<std::mutex> lock(mutex_);
    s_->run(in, r_);
    return r_;
  }

 private:
  std::unique_ptr<Strategy> s_;
  StrategyResult r_;
  std::mutex mutex_;
};

// ---- pictures
#if BFA_WITH_VIZ

viz::Image image_from_array(const py::handle& obj) {
  const ArrayView a = view_array(obj, "pixels");
  if (a.ndim() != 3 || a.shape[2] != 3)
    value_error("pixels must be [height, width, 3] (RGB), got shape " + a.shape_text());
  if (a.dtype != Dtype::u8) throw py::type_error("pixels must hold uint8, got " + a.dtype_text);
  const Doubles d = to_doubles(obj, "pixels");
  std::vector<std::uint8_t> rgb(d.values.size());
  for (std::size_t k = 0; k < rgb.size(); ++k) rgb[k] = std::uint8_t(d.values[k]);
  return viz::Image(int(a.shape[1]), int(a.shape[0]), std::move(rgb));
}

py::array_t<std::uint8_t> image_pixels(const viz::Image& im) {
  return to_numpy(im.rgb.data(), {py::ssize_t(im.height), py::ssize_t(im.width), 3});
}

std::vector<viz::Image> to_images(const py::iterable& images) {
  std::vector<viz::Image> out;
  for (const py::handle im : images)
    out.push_back(py::isinstance<viz::Image>(im) ? im.cast<viz::Image>() : image_from_array(im));
  return out;
}
#endif  // BFA_WITH_VIZ

// ---- episode files

struct PyLabelsFile {
  cli::LabelsFile f;
};

}  // namespace

void bind_extra(py::module_& m) {
  // ================================================================ strategies
  py::class_<StrategyOptions>(m, "StrategyOptions", R"doc(
Configuration shared by all strategies (strategies.hpp).

selection           SelectionOptions: alpha, beta (the budget K), SAW, strict
seed                `random`: seed of its generator (0)
dart_pivots         `dart`: number of pivots (4)
adaptive_threshold  `adaptive_ratio`: scores below count as unimportant (0.5)
adaptive_factor     `adaptive_ratio`: fraction of those dropped (0.8)
token_dim           D of the tokens `dart` and `pool` see (0: from the first run)
)doc")
      .def(py::init([](const SelectionOptions& sel, std::uint64_t seed, Index pivots,
                       double threshold, double factor, Index token_dim) {
             StrategyOptions o;
             o.selection = sel;
             o.seed = seed;
             o.dart_pivots = pivots;
             o.adaptive_threshold = threshold;
             o.adaptive_factor = factor;
             o.token_dim = token_dim;
             return o;
           }),
           py::arg("selection") = SelectionOptions(), py::arg("seed") = 0,
           py::arg("dart_pivots") = 4, py::arg("adaptive_threshold") = 0.5,
           py::arg("adaptive_factor") = 0.8, py::arg("token_dim") = 0)
      .def_readwrite("selection", &StrategyOptions::selection)
      .def_readwrite("seed", &StrategyOptions::seed)
      .def_readwrite("dart_pivots", &StrategyOptions::dart_pivots)
      .def_readwrite("adaptive_threshold", &StrategyOptions::adaptive_threshold)
      .def_readwrite("adaptive_factor", &StrategyOptions::adaptive_factor)
      .def_readwrite("token_dim", &StrategyOptions::token_dim);

  py::class_<StrategyResult>(m, "StrategyResult", R"doc(
The result of a strategy run. Index strategies fill kept/kept_per_view; `pool` fills
pooled [P, D], pooled_grids and kept_per_view (rows per view). Score vectors are empty for
strategies that do not use them.
)doc")
      .def_property_readonly(
          "kind", [](const StrategyResult& r) { return to_string(r.kind); },
          "'indices' or 'pooled_rows'")
      .def_readonly("adaptive_size", &StrategyResult::adaptive_size)
      .def_property_readonly(
          "kept", [](const StrategyResult& r) { return to_numpy(r.kept); },
          "int64 ascending global indices")
      .def_property_readonly("kept_per_view",
                             [](const StrategyResult& r) { return to_numpy(r.kept_per_view); })
      .def_property_readonly("pooled", [](const StrategyResult& r) { return to_numpy(r.pooled); })
      .def_property_readonly("pooled_grids",
                             [](const StrategyResult& r) {
                               py::list l;
                               for (const Grid& g : r.pooled_grids) l.append(from_grid(g));
                               return l;
                             })
      .def_property_readonly("intra", [](const StrategyResult& r) { return to_numpy(r.intra); })
      .def_property_readonly("refined", [](const StrategyResult& r) { return to_numpy(r.refined); })
      .def_property_readonly("inter", [](const StrategyResult& r) { return to_numpy(r.inter); })
      .def_readonly("replaced_nonfinite", &StrategyResult::replaced_nonfinite)
      .def("__len__", &StrategyResult::size);

  py::class_<PyStrategy>(m, "Strategy", R"doc(
One token-reduction strategy (docs/strategies.md) for a fixed layout; make it with make_strategy.
run(intra=None, inter=None, tokens=None, external=None) reads what `needs` names (scores
as float32, tokens [N, D]) and returns a StrategyResult.
)doc")
      .def("run", &PyStrategy::run, py::arg("intra") = py::none(), py::arg("inter") = py::none(),
           py::arg("tokens") = py::none(), py::arg("external") = py::none())
      .def_property_readonly("name",
                             [](const PyStrategy& s) { return std::string(s.get().name()); })
      .def_property_readonly(
          "budget", [](const PyStrategy& s) { return s.get().budget(); }, "K")
      .def_property_readonly("output_size",
                             [](const PyStrategy& s) { return s.get().output_size(); })
      .def_property_readonly("output_kind",
                             [](const PyStrategy& s) { return to_string(s.get().output_kind()); })
      .def_property_readonly("adaptive_size",
                             [](const PyStrategy& s) { return s.get().adaptive_size(); })
      .def_property_readonly("needs", [](const PyStrategy& s) {
        const StrategyNeeds& n = s.get().needs();
        py::list l;
        if (n.intra) l.append("intra");
        if (n.inter) l.append("inter");
        if (n.tokens) l.append("tokens");
        if (n.external) l.append("external");
        return l;
      });

  m.def(
      "make_strategy",
      [](const std::string& name, const ViewLayout& layout, const StrategyOptions& options) {
        return std::make_unique<PyStrategy>(make_strategy(name, layout, options));
      },
      py::arg("name"), py::arg("layout"), py::arg("options") = StrategyOptions(),
      "Builds the strategy `name` (see strategy_names()).");
  m.def("strategy_names", &strategy_names,
        "no_inter, view_budget, flat, no_saw, pool, random, adaptive_ratio, bfapp, dart, "
        "topk_external.");
  m.def(
      "paper_label", [](const std::string& n) { return paper_label(n); }, py::arg("name"),
      "The paper's row label of a strategy.");
  m.def("split_budget", &split_budget, py::arg("layout"), py::arg("budget"), py::arg("weights"),
        "view_budget's split of `budget` tokens over the views in proportion to `weights`.");
  m.def(
      "pool_target_grids",
      [](const ViewLayout& l, Index budget) {
        py::list out;
        for (const Grid& g : pool_target_grids(l, budget)) out.append(from_grid(g));
        return out;
      },
      py::arg("layout"), py::arg("budget"), "pool's per-view target grids for a budget.");

  // ================================================================ annotation
  py::class_<Box>(m, "Box", "A box [x0, x1) x [y0, y1) in pixels.")
      .def(py::init<>())
      .def(py::init([](double x0, double y0, double x1, double y1) {
             return Box{x0, y0, x1, y1};
           }),
           py::arg("x0"), py::arg("y0"), py::arg("x1"), py::arg("y1"))
      .def_readwrite("x0", &Box::x0)
      .def_readwrite("y0", &Box::y0)
      .def_readwrite("x1", &Box::x1)
      .def_readwrite("y1", &Box::y1)
      .def("empty", &Box::empty)
      .def(py::self == py::self)
      .def("__repr__", [](const Box& b) {
        return "Box(" + std::to_string(b.x0) + ", " + std::to_string(b.y0) + ", " +
               std::to_string(b.x1) + ", " + std::to_string(b.y1) + ")";
      });
  m.def(
      "overlaps",
      [](const py::handle& a, const py::handle& b) { return overlaps(to_box(a, 0), to_box(b, 1)); },
      py::arg("a"), py::arg("b"), "True when two boxes share positive area.");

  py::class_<PatchSize>(m, "PatchSize", "Patch width and height in encoder pixels.")
      .def(py::init([](Index w, Index h) {
             return PatchSize{w, h};
           }),
           py::arg("width"), py::arg("height"))
      .def_readwrite("width", &PatchSize::width)
      .def_readwrite("height", &PatchSize::height);

  py::class_<ImageResize>(m, "ImageResize", R"doc(
The encoder's resize from camera pixels to its input (docs/annotation.md). ImageResize() is the
identity (boxes already in encoder pixels); plain(...) scales x and y independently;
with_pad(...) is openpi's resize_with_pad (fit, centre, pad).
)doc")
      .def(py::init<>())
      .def_static("plain", &ImageResize::plain, py::arg("src_width"), py::arg("src_height"),
                  py::arg("dst_width"), py::arg("dst_height"))
      .def_static("with_pad", &ImageResize::with_pad, py::arg("src_width"), py::arg("src_height"),
                  py::arg("dst_width"), py::arg("dst_height"))
      .def_property_readonly("mode",
                             [](const ImageResize& r) {
                               return r.mode() == ResizeMode::none    ? "none"
                                      : r.mode() == ResizeMode::plain ? "plain"
                                                                      : "with_pad";
                             })
      .def_property_readonly("src_width", &ImageResize::src_width)
      .def_property_readonly("src_height", &ImageResize::src_height)
      .def_property_readonly("dst_width", &ImageResize::dst_width)
      .def_property_readonly("dst_height", &ImageResize::dst_height)
      .def_property_readonly("resized_width", &ImageResize::resized_width)
      .def_property_readonly("resized_height", &ImageResize::resized_height)
      .def_property_readonly("pad_left", &ImageResize::pad_left)
      .def_property_readonly("pad_top", &ImageResize::pad_top)
      .def(
          "map", [](const ImageResize& r, const py::handle& b) { return r.map(to_box(b, 0)); },
          py::arg("box"), "The box in the encoder's input pixels.");

  m.def(
      "patch_labels_from_boxes",
      [](const py::iterable& boxes, const py::handle& grid, const py::handle& patch,
         const ImageResize& resize) {
        return labels_array(patch_labels_from_boxes(to_boxes(boxes), to_grid(grid, "grid"),
                                                    to_patch(patch), resize));
      },
      py::arg("boxes"), py::arg("grid"), py::arg("patch"), py::arg("resize") = ImageResize(),
      "Patch labels [H*W] (float32 0/1, raster order): 1 where a patch meets a box with "
      "positive area. boxes: Box or (x0, y0, x1, y1) in camera pixels; grid (H, W); patch "
      "(pw, ph).");
  m.def(
      "patch_labels_from_mask",
      [](const py::handle& mask, const py::handle& grid, const py::handle& patch,
         const ImageResize& resize) {
        const ArrayView a = view_array(mask, "mask");
        if (a.dtype != Dtype::u8 && a.dtype != Dtype::boolean)
          throw py::type_error("mask must hold uint8 or bool, got " + a.dtype_text);
        const Matrix mm = as_matrix(a, false);
        const MaskView mv(static_cast<const std::uint8_t*>(mm.data), mm.rows, mm.cols, mm.stride);
        return labels_array(
            patch_labels_from_mask(mv, to_grid(grid, "grid"), to_patch(patch), resize));
      },
      py::arg("mask"), py::arg("grid"), py::arg("patch"), py::arg("resize") = ImageResize(),
      "Patch labels [H*W] from a pixel mask [height, width] (uint8/bool, nonzero = set).");

  py::enum_<Phase>(m, "Phase", "An arm's phase in a frame (docs/annotation.md).")
      .value("idle", Phase::idle)
      .value("approaching", Phase::approaching)
      .value("starting_operation", Phase::starting_operation)
      .value("moving_with_object", Phase::moving_with_object)
      .value("retracting", Phase::retracting);
  m.def("phase_name", &phase_name, py::arg("phase"));
  m.def("phase_from_name", &phase_from_name, py::arg("name"));
  m.def(
      "interacts", [](const py::handle& p) { return interacts(to_phase(p)); }, py::arg("phase"));

  py::class_<CameraRoles>(m, "CameraRoles", R"doc(
Which view is the head (global) camera and which the wrist camera of each arm
(wrist[a] = -1: arm a has none). paper_default(): 3 views, head 0, wrists 1 and 2.
)doc")
      .def(py::init([](Index num_views, Index head, const std::vector<Index>& wrist) {
             return CameraRoles{num_views, head, wrist};
           }),
           py::arg("num_views"), py::arg("head"), py::arg("wrist"))
      .def_static("paper_default", &CameraRoles::paper_default)
      .def_readwrite("num_views", &CameraRoles::num_views)
      .def_readwrite("head", &CameraRoles::head)
      .def_readwrite("wrist", &CameraRoles::wrist)
      .def("validate", &CameraRoles::validate);
  m.def(
      "view_labels_from_interaction",
      [](const CameraRoles& roles, const std::vector<bool>& interacting) {
        return labels_array(view_labels_from_interaction(roles, interacting));
      },
      py::arg("roles"), py::arg("interacting"),
      "View labels [V]: head 1, a wrist 1 exactly when its arm interacts.");
  m.def(
      "view_labels_from_phases",
      [](const CameraRoles& roles, const py::iterable& phases) {
        std::vector<Phase> p;
        for (const py::handle x : phases) p.push_back(to_phase(x));
        return labels_array(view_labels_from_phases(roles, p));
      },
      py::arg("roles"), py::arg("phases"),
      "View labels [V] from each arm's phase (Phase or its name).");
  m.def(
      "boxes_interact",
      [](const py::iterable& g, const py::iterable& o) {
        return boxes_interact(to_boxes(g), to_boxes(o));
      },
      py::arg("gripper_boxes"), py::arg("object_boxes"));
  m.def("smooth_flags", &smooth_flags, py::arg("flags"), py::arg("min_run"));

  py::class_<PhaseInterval>(m, "PhaseInterval", "Frames first..last of an arm in a phase.")
      .def(py::init([](Index episode, Index arm, const py::handle& phase, Index first, Index last) {
             return PhaseInterval{episode, arm, to_phase(phase), first, last};
           }),
           py::arg("episode"), py::arg("arm"), py::arg("phase"), py::arg("first"), py::arg("last"))
      .def_readwrite("episode", &PhaseInterval::episode)
      .def_readwrite("arm", &PhaseInterval::arm)
      .def_readwrite("phase", &PhaseInterval::phase)
      .def_readwrite("first", &PhaseInterval::first)
      .def_readwrite("last", &PhaseInterval::last)
      .def(py::self == py::self);
  py::class_<PhaseTable>(m, "PhaseTable", "Phase intervals per (episode, arm) (annotate.hpp).")
      .def(py::init<>())
      .def("add", &PhaseTable::add, py::arg("interval"))
      .def("overlapping", &PhaseTable::overlapping, py::arg("interval"))
      .def("phase", &PhaseTable::phase, py::arg("episode"), py::arg("arm"), py::arg("frame"))
      .def("frames", &PhaseTable::frames, py::arg("episode"), py::arg("arm"), py::arg("num_frames"))
      .def("intervals", &PhaseTable::intervals)
      .def("episodes", &PhaseTable::episodes)
      .def("end_frame", &PhaseTable::end_frame, py::arg("episode"))
      .def("__len__", &PhaseTable::size)
      .def(py::self == py::self);
  m.def("load_phase_intervals", &load_phase_intervals, py::arg("path"),
        "Reads a phase-interval file (docs/annotation.md).");
  m.def("parse_phase_intervals", &parse_phase_intervals, py::arg("text"),
        py::arg("source") = "<string>");
  m.def("format_phase_intervals", &format_phase_intervals, py::arg("table"));
  m.def("save_phase_intervals", &save_phase_intervals, py::arg("path"), py::arg("table"));

  py::enum_<BoxKind>(m, "BoxKind")
      .value("target", BoxKind::target)
      .value("object", BoxKind::object)
      .value("gripper", BoxKind::gripper);
  py::class_<LabeledBox>(m, "LabeledBox", "One line of a box file.")
      .def(py::init<>())
      .def_readwrite("episode", &LabeledBox::episode)
      .def_readwrite("frame", &LabeledBox::frame)
      .def_readwrite("view", &LabeledBox::view)
      .def_readwrite("kind", &LabeledBox::kind)
      .def_readwrite("arm", &LabeledBox::arm)
      .def_readwrite("box", &LabeledBox::box)
      .def_readwrite("line", &LabeledBox::line);
  py::class_<BoxTable>(m, "BoxTable", "The boxes of a box file, in file order.")
      .def(py::init<>())
      .def_readwrite("source", &BoxTable::source)
      .def_readwrite("boxes", &BoxTable::boxes);
  m.def("load_boxes", &load_boxes, py::arg("path"), "Reads a box file (docs/annotation.md).");
  m.def("parse_boxes", &parse_boxes, py::arg("text"), py::arg("source") = "<string>");

  py::class_<ViewGeometry>(m, "ViewGeometry", "A view's grid, patch size and resize.")
      .def(py::init([](const py::handle& grid, const py::handle& patch, const ImageResize& r) {
             return ViewGeometry{to_grid(grid, "grid"), to_patch(patch), r};
           }),
           py::arg("grid"), py::arg("patch"), py::arg("resize") = ImageResize())
      .def_property(
          "grid", [](const ViewGeometry& g) { return from_grid(g.grid); },
          [](ViewGeometry& g, const py::handle& v) { g.grid = to_grid(v, "grid"); })
      .def_readwrite("patch", &ViewGeometry::patch)
      .def_readwrite("resize", &ViewGeometry::resize);
  py::class_<AnnotationConfig>(m, "AnnotationConfig",
                               "Views, camera roles and options of annotate.")
      .def(py::init([](const std::vector<ViewGeometry>& views, const CameraRoles& roles,
                       Index min_run, bool targets, bool objects, bool grippers) {
             AnnotationConfig c;
             c.views = views;
             c.roles = roles;
             c.min_interaction_run = min_run;
             c.label_targets = targets;
             c.label_objects = objects;
             c.label_grippers = grippers;
             return c;
           }),
           py::arg("views"), py::arg("roles"), py::arg("min_interaction_run") = 1,
           py::arg("label_targets") = true, py::arg("label_objects") = true,
           py::arg("label_grippers") = true)
      .def_readwrite("views", &AnnotationConfig::views)
      .def_readwrite("roles", &AnnotationConfig::roles)
      .def_readwrite("min_interaction_run", &AnnotationConfig::min_interaction_run)
      .def_readwrite("label_targets", &AnnotationConfig::label_targets)
      .def_readwrite("label_objects", &AnnotationConfig::label_objects)
      .def_readwrite("label_grippers", &AnnotationConfig::label_grippers)
      .def("layout", &AnnotationConfig::layout)
      .def("validate", &AnnotationConfig::validate);
  py::class_<EpisodeLabels>(m, "EpisodeLabels", "One episode's labels: patch [F, N], view [F, V].")
      .def(py::init([](Index episode, const py::handle& patch, const py::handle& view) {
             const Floats p = to_floats(patch, "patch"), v = to_floats(view, "view");
             if (p.shape.size() != 2 || v.shape.size() != 2)
               value_error("patch must be [F, N] and view [F, V], got " + shape_string(p.shape) +
                           " and " + shape_string(v.shape));
             EpisodeLabels e;
             e.episode = episode;
             e.patch = Eigen::Map<const RowMatrixXf>(p.values.data(), p.shape[0], p.shape[1]);
             e.view = Eigen::Map<const RowMatrixXf>(v.values.data(), v.shape[0], v.shape[1]);
             return e;
           }),
           py::arg("episode"), py::arg("patch"), py::arg("view"))
      .def_readonly("episode", &EpisodeLabels::episode)
      .def_property_readonly("patch", [](const EpisodeLabels& e) { return to_numpy(e.patch); })
      .def_property_readonly("view", [](const EpisodeLabels& e) { return to_numpy(e.view); })
      .def_property_readonly("num_frames", &EpisodeLabels::num_frames);
  m.def("annotate", &annotate, py::arg("boxes"), py::arg("config"), py::arg("phases") = nullptr,
        "Per-episode patch and view labels from a box table (and phase intervals).");

  // ================================================================ episode files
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

  // ================================================================ raw safetensors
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
            const io::TensorView v = f.view(n);
            std::vector<py::ssize_t> shape(v.shape().begin(), v.shape().end());
            py::array_t<double> a(shape);
            v.copy_to(a.mutable_data());
            return a;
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
      .def("to_bytes",
           [](const io::SafetensorsWriter& w) {
             const std::vector<std::uint8_t> b = w.to_bytes();
             return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
           })
      .def("write", &io::SafetensorsWriter::write, py::arg("path"));

  // ================================================================ pictures (bfa.viz)
#if !BFA_WITH_VIZ
  // A build without the pictures: bfa.viz is there, and every name asked of it says why
  // it is not.
  py::module_ none =
      m.def_submodule("viz", (std::string("The pictures of bfa: ") + cli::kNoPictures).c_str());
  none.def("__getattr__", [](const std::string& name) -> py::object {
    throw py::attribute_error("bfa.viz." + name + ": " + cli::kNoPictures);
  });
#else
  py::module_ v =
      m.def_submodule("viz", "The pictures of bfa (viz.hpp): heatmaps, overlays, timelines, PNG.");
  py::class_<viz::Rgb>(v, "Rgb", "An RGB colour; a tuple (r, g, b) converts implicitly.")
      .def(py::init([](int r, int g, int b) {
             return viz::Rgb{std::uint8_t(r), std::uint8_t(g), std::uint8_t(b)};
           }),
           py::arg("r"), py::arg("g"), py::arg("b"))
      .def(py::init([](const py::tuple& t) {
        if (t.size() != 3) value_error("a colour is (r, g, b)");
        return viz::Rgb{t[0].cast<std::uint8_t>(), t[1].cast<std::uint8_t>(),
                        t[2].cast<std::uint8_t>()};
      }))
      .def_readwrite("r", &viz::Rgb::r)
      .def_readwrite("g", &viz::Rgb::g)
      .def_readwrite("b", &viz::Rgb::b)
      .def(py::self == py::self)
      .def("__iter__", [](const viz::Rgb& c) { return py::iter(py::make_tuple(c.r, c.g, c.b)); })
      .def("__repr__", [](const viz::Rgb& c) {
        return "Rgb(" + std::to_string(c.r) + ", " + std::to_string(c.g) + ", " +
               std::to_string(c.b) + ")";
      });
  py::implicitly_convertible<py::tuple, viz::Rgb>();
  py::class_<viz::Image>(v, "Image", "An RGB image; pixels: uint8 [height, width, 3].")
      .def(py::init([](int w, int h, viz::Rgb fill) { return viz::Image(w, h, fill); }),
           py::arg("width"), py::arg("height"), py::arg("fill") = viz::kWhite)
      .def(py::init(&image_from_array), py::arg("pixels"))
      .def_readonly("width", &viz::Image::width)
      .def_readonly("height", &viz::Image::height)
      .def_property_readonly("pixels", &image_pixels)
      .def("pixel", [](const viz::Image& im, int x, int y) {
        if (x < 0 || y < 0 || x >= im.width || y >= im.height)
          throw py::index_error("pixel outside the image");
        return im.pixel(x, y);
      });
  v.def(
      "encode_png",
      [](const viz::Image& im) {
        const auto b = viz::encode_png(im);
        return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
      },
      py::arg("image"));
  v.def("write_png", &viz::write_png, py::arg("path"), py::arg("image"));
  v.def("read_png", &viz::read_png, py::arg("path"));
  v.def(
      "decode_png",
      [](const py::bytes& b, const std::string& name) {
        const std::string s = b;
        return viz::decode_png(reinterpret_cast<const std::uint8_t*>(s.data()), s.size(), name);
      },
      py::arg("data"), py::arg("name") = "<memory>");
  v.def(
      "resize",
      [](const viz::Image& im, int w, int h, const std::string& filter) {
        if (filter != "bilinear" && filter != "area")
          value_error("filter must be 'bilinear' or 'area', got '" + filter + "'");
        return viz::resize(
            im, w, h, filter == "area" ? viz::ResizeFilter::area : viz::ResizeFilter::bilinear);
      },
      py::arg("image"), py::arg("width"), py::arg("height"), py::arg("filter") = "bilinear");
  v.def("viridis", &viz::viridis, py::arg("t"));
  v.def("category_colour", &viz::category_colour, py::arg("i"));
  v.def("stack_vertical", &viz::stack_vertical, py::arg("images"), py::arg("gap") = 0,
        py::arg("background") = viz::kWhite);

  py::class_<viz::ImagePlacement>(
      v, "ImagePlacement",
      "Where a camera image lies on its view's grid, in patch units: columns [x0, x1), rows "
      "[y0, y1); the default stretches it over the grid.")
      .def(py::init([](double x0, double y0, double x1, double y1) {
             return viz::ImagePlacement{x0, y0, x1, y1};
           }),
           py::arg("x0") = 0.0, py::arg("y0") = 0.0, py::arg("x1") = 0.0, py::arg("y1") = 0.0)
      .def_readwrite("x0", &viz::ImagePlacement::x0)
      .def_readwrite("y0", &viz::ImagePlacement::y0)
      .def_readwrite("x1", &viz::ImagePlacement::x1)
      .def_readwrite("y1", &viz::ImagePlacement::y1)
      .def_property_readonly("stretched", &viz::ImagePlacement::stretched);
  v.def(
      "placement_for",
      [](const std::string& mode, Index w, Index h, const py::handle& grid,
         const py::handle& patch) {
        if (mode != "pad" && mode != "plain" && mode != "none")
          value_error("mode must be 'pad', 'plain' or 'none', got '" + mode + "'");
        const auto g = grid.cast<std::pair<Index, Index>>();
        return viz::placement_for(mode == "pad"     ? ResizeMode::with_pad
                                  : mode == "plain" ? ResizeMode::plain
                                                    : ResizeMode::none,
                                  w, h, Grid{g.first, g.second}, to_patch(patch));
      },
      py::arg("mode"), py::arg("image_width"), py::arg("image_height"), py::arg("grid"),
      py::arg("patch") = 14,
      "The placement of a camera image on a (rows, cols) grid after the encoder's resize "
      "('pad' as openpi's resize_with_pad, or 'plain'), as annotate maps boxes.");
  py::class_<viz::TextBox>(v, "TextBox", "Where a label was drawn, in figure pixels.")
      .def_readonly("x", &viz::TextBox::x)
      .def_readonly("y", &viz::TextBox::y)
      .def_readonly("width", &viz::TextBox::width)
      .def_readonly("height", &viz::TextBox::height)
      .def_readonly("text", &viz::TextBox::text);
  py::class_<viz::Figure>(v, "Figure",
                          "A drawn picture: rasterise() it, or write() it as PNG, SVG or PDF.")
      .def_property_readonly("width", &viz::Figure::width)
      .def_property_readonly("height", &viz::Figure::height)
      // A copy: Python objects pointing into the figure would dangle once it is gone.
      .def_property_readonly(
          "text_boxes",
          [](const viz::Figure& f) { return std::vector<viz::TextBox>(f.text_boxes()); })
      .def("rasterise", &viz::Figure::rasterise)
      .def(
          "encode",
          [](const viz::Figure& f, const std::string& format) {
            const auto b = f.encode(viz::parse_file_format(format));
            return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
          },
          py::arg("format") = "png")
      .def(
          "write",
          [](const viz::Figure& f, const std::string& path, const std::string& format) {
            if (format.empty())
              f.write(path);
            else
              f.write(path, viz::parse_file_format(format));
          },
          py::arg("path"), py::arg("format") = "",
          "Writes the file; the format is 'png', 'svg' or 'pdf', or by default the path's "
          "extension's.");
  v.def("stack_figures", &viz::stack_figures, py::arg("figures"), py::arg("gap") = 0,
        py::arg("background") = viz::kWhite);
  py::class_<viz::FigureStyle>(v, "FigureStyle")
      .def(py::init<>())
      .def_readwrite("font_family", &viz::FigureStyle::font_family)
      .def_readwrite("font_size", &viz::FigureStyle::font_size)
      .def_readwrite("margin", &viz::FigureStyle::margin)
      .def_readwrite("gap", &viz::FigureStyle::gap)
      .def_readwrite("background", &viz::FigureStyle::background)
      .def_readwrite("foreground", &viz::FigureStyle::foreground);
  py::class_<viz::HeatmapOptions>(v, "HeatmapOptions")
      .def(py::init<>())
      .def_readwrite("cell", &viz::HeatmapOptions::cell)
      .def_readwrite("title", &viz::HeatmapOptions::title)
      .def_readwrite("view_names", &viz::HeatmapOptions::view_names)
      .def_property(
          "range",
          [](const viz::HeatmapOptions& o) {
            return o.range == viz::ValueRange::unit ? "unit" : "data";
          },
          [](viz::HeatmapOptions& o, const std::string& r) {
            if (r != "unit" && r != "data")
              value_error("range must be 'unit' or 'data', got '" + r + "'");
            o.range = r == "unit" ? viz::ValueRange::unit : viz::ValueRange::data;
          })
      .def_readwrite("heat_opacity", &viz::HeatmapOptions::heat_opacity)
      .def_readwrite("placements", &viz::HeatmapOptions::placements)
      .def_readwrite("style", &viz::HeatmapOptions::style);
  py::class_<viz::OverlayOptions>(v, "OverlayOptions")
      .def(py::init<>())
      .def_readwrite("cell", &viz::OverlayOptions::cell)
      .def_readwrite("title", &viz::OverlayOptions::title)
      .def_readwrite("view_names", &viz::OverlayOptions::view_names)
      .def_readwrite("pruned_brightness", &viz::OverlayOptions::pruned_brightness)
      .def_readwrite("outline_width", &viz::OverlayOptions::outline_width)
      .def_readwrite("outline", &viz::OverlayOptions::outline)
      .def_readwrite("canvas", &viz::OverlayOptions::canvas)
      .def_readwrite("placements", &viz::OverlayOptions::placements)
      .def_readwrite("style", &viz::OverlayOptions::style);
  py::class_<viz::Phase>(v, "TimelinePhase", "A labelled band of frames behind a timeline.")
      .def(py::init([](Index first, Index last, const std::string& label, const std::string& lane) {
             return viz::Phase{first, last, label, lane};
           }),
           py::arg("first_frame"), py::arg("last_frame"), py::arg("label"), py::arg("lane") = "")
      .def_readwrite("lane", &viz::Phase::lane)
      .def_readwrite("first_frame", &viz::Phase::first_frame)
      .def_readwrite("last_frame", &viz::Phase::last_frame)
      .def_readwrite("label", &viz::Phase::label);
  py::class_<viz::TimelineOptions>(v, "TimelineOptions")
      .def(py::init<>())
      .def_readwrite("title", &viz::TimelineOptions::title)
      .def_readwrite("camera_names", &viz::TimelineOptions::camera_names)
      .def_readwrite("phases", &viz::TimelineOptions::phases)
      .def_readwrite("plot_width", &viz::TimelineOptions::plot_width)
      .def_readwrite("plot_height", &viz::TimelineOptions::plot_height)
      .def_readwrite("line_width", &viz::TimelineOptions::line_width)
      .def_readwrite("x_label", &viz::TimelineOptions::x_label)
      .def_readwrite("y_label", &viz::TimelineOptions::y_label)
      .def_readwrite("style", &viz::TimelineOptions::style);

  v.def(
      "render_heatmap",
      [](const ViewLayout& layout, const py::handle& values, const py::iterable& images,
         const viz::HeatmapOptions& options) {
        const Doubles d = to_doubles(values, "values");
        return viz::render_heatmap(layout, d.values, to_images(images), options);
      },
      py::arg("layout"), py::arg("values"), py::arg("images") = py::list(),
      py::arg("options") = viz::HeatmapOptions(),
      "Per-patch values [N] (S_intra, refined, labels) as a heatmap per view, over the camera "
      "images when given (Image or uint8 [H, W, 3]).");
  v.def(
      "heatmap_figure",
      [](const ViewLayout& layout, const py::handle& values, const py::iterable& images,
         const viz::HeatmapOptions& options) {
        const Doubles d = to_doubles(values, "values");
        return viz::heatmap_figure(layout, d.values.data(), d.values.size(), to_images(images),
                                   options);
      },
      py::arg("layout"), py::arg("values"), py::arg("images") = py::list(),
      py::arg("options") = viz::HeatmapOptions(), "render_heatmap as a Figure.");
  v.def(
      "kept_overlay_figure",
      [](const ViewLayout& layout, const py::handle& kept, const py::iterable& images,
         const viz::OverlayOptions& options) {
        const Doubles d = to_doubles(kept, "kept");
        std::vector<Index> k(d.values.begin(), d.values.end());
        return viz::kept_overlay_figure(layout, k.data(), k.size(), to_images(images), options);
      },
      py::arg("layout"), py::arg("kept"), py::arg("images") = py::list(),
      py::arg("options") = viz::OverlayOptions(), "render_kept_overlay as a Figure.");
  v.def(
      "inter_timeline_figure",
      [](const py::handle& scores, const viz::TimelineOptions& options) {
        const Doubles d = to_doubles(scores, "scores");
        if (d.shape.size() != 2)
          value_error("scores must be [frames, views], got shape " + shape_string(d.shape));
        return viz::inter_timeline_figure(d.values.data(), d.shape[0], d.shape[1], options);
      },
      py::arg("scores"), py::arg("options") = viz::TimelineOptions(),
      "render_inter_timeline as a Figure.");
  v.def(
      "render_kept_overlay",
      [](const ViewLayout& layout, const py::handle& kept, const py::iterable& images,
         const viz::OverlayOptions& options) {
        const Doubles d = to_doubles(kept, "kept");
        std::vector<Index> k(d.values.begin(), d.values.end());
        return viz::render_kept_overlay(layout, k, to_images(images), options);
      },
      py::arg("layout"), py::arg("kept"), py::arg("images") = py::list(),
      py::arg("options") = viz::OverlayOptions(),
      "The kept patches bright, the pruned ones dimmed, per view.");
  v.def(
      "render_inter_timeline",
      [](const py::handle& scores, const viz::TimelineOptions& options) {
        const Doubles d = to_doubles(scores, "scores");
        if (d.shape.size() != 2)
          value_error("scores must be [frames, views], got shape " + shape_string(d.shape));
        return viz::render_inter_timeline(d.values.data(), d.shape[0], d.shape[1], options);
      },
      py::arg("scores"), py::arg("options") = viz::TimelineOptions(),
      "S_inter over an episode's frames, scores [F, V], one line per camera.");
#endif  // BFA_WITH_VIZ
}

}  // namespace bfa::python
