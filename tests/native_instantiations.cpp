// The instantiations bfa_native_tests needs (the selection's and the heads'), compiled
// with the test's own instruction set; src/instantiations.cpp has the library's full set.
#include "bfa/heads.hpp"
#include "bfa/selection.hpp"

namespace bfa {

template class Mlp<float>;
template class Mlp<double>;
template struct Heads<float>;
template struct Heads<double>;
template class Selector<float>;
template class Selector<double>;

}  // namespace bfa
