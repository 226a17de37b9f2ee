// The two importance heads at VLA shapes, and the floor every prune sits on: one bare
// GEMM of the intra head's first layer through the same backend (detail::LayerGemm).
#include "bench_parts.hpp"

namespace bfa::bench {
namespace {

const bool registered = [] {
  for (const Shape& s : vla_shapes()) {
    add("heads/" + s.name, [s](benchmark::State& st) { heads(st, s); });
    add("floor/" + s.name, [s](benchmark::State& st) { floor_gemm(st, s); });
  }
  return true;
}();

}  // namespace
}  // namespace bfa::bench
