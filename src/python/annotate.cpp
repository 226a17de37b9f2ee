// Python bindings of annotate.hpp: boxes, resizes, phases, camera roles, the box and
// phase-interval files, and annotate (patch and view labels).
#include "bfa/annotate.hpp"

#include <pybind11/operators.h>
#include <pybind11/stl.h>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {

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

namespace {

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

}  // namespace

void bind_annotate(py::module_& m) {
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
}

}  // namespace bfa::python
