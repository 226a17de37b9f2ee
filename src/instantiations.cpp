// Explicit instantiations of the hot templates for float and double, so that callers'
// translation units (and the test suite) do not compile them again.
#include "bfa/heads.hpp"
#include "bfa/mlp.hpp"
#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"

namespace bfa {

template class Mlp<float>;
template class Mlp<double>;
template struct Heads<float>;
template struct Heads<double>;
template class Selector<float>;
template class Selector<double>;
template class Pruner<float>;
template class Pruner<double>;

}  // namespace bfa
