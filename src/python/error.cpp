// Python bindings of error.hpp: bfa's exception types, derived from the built-in ones users
// catch (InvalidArgument and its FormatError and NonFiniteError are ValueErrors, IoError an
// OSError), and the translator that raises them for the C++ exceptions.
#include "bfa/error.hpp"

#include "module.hpp"

namespace bfa::python {

void bind_error(py::module_& m) {
  static py::exception<InvalidArgument> invalid(m, "InvalidArgument", PyExc_ValueError);
  static py::exception<FormatError> format(m, "FormatError", invalid.ptr());
  static py::exception<NonFiniteError> nonfinite(m, "NonFiniteError", invalid.ptr());
  static py::exception<IoError> ioerr(m, "IoError", PyExc_OSError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const FormatError& e) {
      PyErr_SetString(format.ptr(), e.what());
    } catch (const NonFiniteError& e) {
      PyErr_SetString(nonfinite.ptr(), e.what());
    } catch (const InvalidArgument& e) {
      PyErr_SetString(invalid.ptr(), e.what());
    } catch (const IoError& e) {
      PyErr_SetString(ioerr.ptr(), e.what());
    }
  });
}

}  // namespace bfa::python
