// The Python module `bfa._bfa`, part 2 (being written).
#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {
void bind_extra(py::module_&) {}
}  // namespace bfa::python
