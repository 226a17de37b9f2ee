// Python bindings of viz.hpp: the submodule bfa.viz (images, PNG, figures, heatmaps,
// overlays, timelines).
#include "bfa/viz.hpp"

#include <pybind11/operators.h>
#include <pybind11/stl.h>

#include "arrays.hpp"
#include "bfa/annotate.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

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

// Kept global indices (any numeric array) for the overlays.
std::vector<Index> kept_indices(const py::handle& kept) {
  const Doubles d = to_doubles(kept, "kept");
  return std::vector<Index>(d.values.begin(), d.values.end());
}

// S_inter of an episode, [frames, views], for the timelines.
Doubles timeline_scores(const py::handle& scores) {
  Doubles d = to_doubles(scores, "scores");
  if (d.shape.size() != 2)
    value_error("scores must be [frames, views], got shape " + shape_string(d.shape));
  return d;
}

std::vector<viz::Image> to_images(const py::iterable& images) {
  std::vector<viz::Image> out;
  for (const py::handle im : images)
    out.push_back(py::isinstance<viz::Image>(im) ? im.cast<viz::Image>() : image_from_array(im));
  return out;
}

}  // namespace

void bind_viz(py::module_& m) {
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
      "encode_png", [](const viz::Image& im) { return to_bytes(viz::encode_png(im)); },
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
            return to_bytes(f.encode(viz::parse_file_format(format)));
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
        const std::vector<Index> k = kept_indices(kept);
        return viz::kept_overlay_figure(layout, k.data(), k.size(), to_images(images), options);
      },
      py::arg("layout"), py::arg("kept"), py::arg("images") = py::list(),
      py::arg("options") = viz::OverlayOptions(), "render_kept_overlay as a Figure.");
  v.def(
      "inter_timeline_figure",
      [](const py::handle& scores, const viz::TimelineOptions& options) {
        const Doubles d = timeline_scores(scores);
        return viz::inter_timeline_figure(d.values.data(), d.shape[0], d.shape[1], options);
      },
      py::arg("scores"), py::arg("options") = viz::TimelineOptions(),
      "render_inter_timeline as a Figure.");
  v.def(
      "render_kept_overlay",
      [](const ViewLayout& layout, const py::handle& kept, const py::iterable& images,
         const viz::OverlayOptions& options) {
        const std::vector<Index> k = kept_indices(kept);
        return viz::render_kept_overlay(layout, k, to_images(images), options);
      },
      py::arg("layout"), py::arg("kept"), py::arg("images") = py::list(),
      py::arg("options") = viz::OverlayOptions(),
      "The kept patches bright, the pruned ones dimmed, per view.");
  v.def(
      "render_inter_timeline",
      [](const py::handle& scores, const viz::TimelineOptions& options) {
        const Doubles d = timeline_scores(scores);
        return viz::render_inter_timeline(d.values.data(), d.shape[0], d.shape[1], options);
      },
      py::arg("scores"), py::arg("options") = viz::TimelineOptions(),
      "S_inter over an episode's frames, scores [F, V], one line per camera.");
}

}  // namespace bfa::python
