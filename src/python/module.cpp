// The Python module `bfa._bfa`. Each binding file registers one concept of include/bfa
// (module.hpp lists them); every one converts the caller's objects and forwards to the C++
// core, the computation is the library's. The order is that of the signatures: a type is
// bound before the functions that name it.
#include "module.hpp"

#include "bfa/version.hpp"

PYBIND11_MODULE(_bfa, m) {
  namespace bp = bfa::python;
  m.doc() = "bfa: BFA++ hierarchical visual token pruning (the compiled core; import bfa)";
  m.attr("__version__") = bfa::version();
  bp::bind_error(m);
  bp::bind_arrays(m);
  bp::bind_layout(m);
  bp::bind_selection(m);
  bp::bind_heads(m);
  bp::bind_pruner(m);
  bp::bind_train(m);
  bp::bind_strategies(m);
  bp::bind_annotate(m);
  bp::bind_io(m);
  bp::bind_viz(m);
}
