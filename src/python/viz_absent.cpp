// bfa.viz in a build without the pictures (BFA_VIZ=OFF, or libpng and Cairo not found when
// bfa was configured): the submodule is there, and every name asked of it says why it is not.
// Compiled instead of viz.cpp (src/python/CMakeLists.txt).
#include <string>

#include "module.hpp"
#include "no_pictures.hpp"

namespace bfa::python {

void bind_viz(py::module_& m) {
  py::module_ none =
      m.def_submodule("viz", (std::string("The pictures of bfa: ") + cli::kNoPictures).c_str());
  none.def("__getattr__", [](const std::string& name) -> py::object {
    throw py::attribute_error("bfa.viz." + name + ": " + cli::kNoPictures);
  });
}

}  // namespace bfa::python
