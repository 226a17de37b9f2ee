#pragma once
// What the two translation units of the Python module share.
#include <pybind11/pybind11.h>

#include <string>

#include "bfa/io/safetensors.hpp"

namespace bfa::python {

namespace py = pybind11;

/// Binds ViewLayout, selection, heads, the pruner, training and the heads/tokens/scores
/// files (module_core.cpp).
void bind_core(py::module_& m);
/// Binds the strategies, annotation, pictures, episode files and raw safetensors access
/// (module_extra.cpp).
void bind_extra(py::module_& m);

/// "F32", "F16", "BF16", "F64" (case-insensitive) -> Dtype.
io::Dtype parse_stored(const std::string& name);

}  // namespace bfa::python
