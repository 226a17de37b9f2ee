// The instantiations bfa_native_tests needs (only the selection's), compiled with the
// test's own instruction set; src/instantiations.cpp has the library's full set.
#include "bfa/selection.hpp"

namespace bfa {

template class Selector<float>;
template class Selector<double>;

}  // namespace bfa
