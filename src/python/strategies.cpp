// Python bindings of strategies.hpp: StrategyOptions, StrategyResult, Strategy and the
// functions around them (make_strategy, strategy_names, split_budget, ...).
#include "bfa/strategies.hpp"

#include <pybind11/stl.h>

#include <memory>
#include <mutex>
#include <optional>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

class PyStrategy {
 public:
  explicit PyStrategy(std::unique_ptr<Strategy> s) : s_(std::move(s)), r_(s_->make_result()) {}
  Strategy& get() { return *s_; }
  const Strategy& get() const { return *s_; }

  StrategyResult run(const py::handle& intra, const py::handle& inter, const py::handle& tokens,
                     const py::handle& external) {
    std::optional<Floats> i, e, x;
    if (!intra.is_none()) i = to_floats(intra, "intra");
    if (!inter.is_none()) e = to_floats(inter, "inter");
    if (!external.is_none()) x = to_floats(external, "external");
    std::optional<ArrayView> tv;
    RowMatrixXf converted;
    TokenMap<float> tmap;
    if (!tokens.is_none()) {
      tv = view_array(tokens, "tokens");
      require_float(*tv);
      const Matrix t = as_matrix(*tv, false);
      if (t.dtype == Dtype::f32) {
        tmap = TokenMap<float>(static_cast<const float*>(t.data), t.rows, t.cols, t.stride);
      } else {
        const Floats f = to_floats(tokens, "tokens");
        converted = Eigen::Map<const RowMatrixXf>(f.values.data(), t.rows, t.cols);
        tmap = token_map(converted);
      }
    }
    StrategyInputs in;
    if (i) in.intra = ScoreSpan(i->values.data(), Index(i->values.size()));
    if (e) in.inter = ScoreSpan(e->values.data(), Index(e->values.size()));
    if (x) in.external = ScoreSpan(x->values.data(), Index(x->values.size()));
    in.tokens = tmap;
    py::gil_scoped_release release;
    std::lock_guard<std::mutex> lock(mutex_);
    s_->run(in, r_);
    return r_;
  }

 private:
  std::unique_ptr<Strategy> s_;
  StrategyResult r_;
  std::mutex mutex_;
};

}  // namespace

void bind_strategies(py::module_& m) {
  py::class_<StrategyOptions>(m, "StrategyOptions", R"doc(
Configuration shared by all strategies (strategies.hpp).

selection           SelectionOptions: alpha, beta (the budget K), SAW, strict
seed                `random`: seed of its generator (0)
dart_pivots         `dart`: number of pivots (4)
adaptive_threshold  `adaptive_ratio`: scores below count as unimportant (0.5)
adaptive_factor     `adaptive_ratio`: fraction of those dropped (0.8)
token_dim           D of the tokens `dart` and `pool` see (0: from the first run)
)doc")
      .def(py::init([](const SelectionOptions& sel, std::uint64_t seed, Index pivots,
                       double threshold, double factor, Index token_dim) {
             StrategyOptions o;
             o.selection = sel;
             o.seed = seed;
             o.dart_pivots = pivots;
             o.adaptive_threshold = threshold;
             o.adaptive_factor = factor;
             o.token_dim = token_dim;
             return o;
           }),
           py::arg("selection") = SelectionOptions(), py::arg("seed") = 0,
           py::arg("dart_pivots") = 4, py::arg("adaptive_threshold") = 0.5,
           py::arg("adaptive_factor") = 0.8, py::arg("token_dim") = 0)
      .def_readwrite("selection", &StrategyOptions::selection)
      .def_readwrite("seed", &StrategyOptions::seed)
      .def_readwrite("dart_pivots", &StrategyOptions::dart_pivots)
      .def_readwrite("adaptive_threshold", &StrategyOptions::adaptive_threshold)
      .def_readwrite("adaptive_factor", &StrategyOptions::adaptive_factor)
      .def_readwrite("token_dim", &StrategyOptions::token_dim);

  py::class_<StrategyResult>(m, "StrategyResult", R"doc(
The result of a strategy run. Index strategies fill kept/kept_per_view; `pool` fills
pooled [P, D], pooled_grids and kept_per_view (rows per view). Score vectors are empty for
strategies that do not use them.
)doc")
      .def_property_readonly(
          "kind", [](const StrategyResult& r) { return to_string(r.kind); },
          "'indices' or 'pooled_rows'")
      .def_readonly("adaptive_size", &StrategyResult::adaptive_size)
      .def_property_readonly(
          "kept", [](const StrategyResult& r) { return to_numpy(r.kept); },
          "int64 ascending global indices")
      .def_property_readonly("kept_per_view",
                             [](const StrategyResult& r) { return to_numpy(r.kept_per_view); })
      .def_property_readonly("pooled", [](const StrategyResult& r) { return to_numpy(r.pooled); })
      .def_property_readonly("pooled_grids",
                             [](const StrategyResult& r) { return from_grids(r.pooled_grids); })
      .def_property_readonly("intra", [](const StrategyResult& r) { return to_numpy(r.intra); })
      .def_property_readonly("refined", [](const StrategyResult& r) { return to_numpy(r.refined); })
      .def_property_readonly("inter", [](const StrategyResult& r) { return to_numpy(r.inter); })
      .def_readonly("replaced_nonfinite", &StrategyResult::replaced_nonfinite)
      .def("__len__", &StrategyResult::size);

  py::class_<PyStrategy>(m, "Strategy", R"doc(
One token-reduction strategy (docs/strategies.md) for a fixed layout; make it with make_strategy.
run(intra=None, inter=None, tokens=None, external=None) reads what `needs` names (scores
as float32, tokens [N, D]) and returns a StrategyResult.
)doc")
      .def("run", &PyStrategy::run, py::arg("intra") = py::none(), py::arg("inter") = py::none(),
           py::arg("tokens") = py::none(), py::arg("external") = py::none())
      .def_property_readonly("name",
                             [](const PyStrategy& s) { return std::string(s.get().name()); })
      .def_property_readonly(
          "budget", [](const PyStrategy& s) { return s.get().budget(); }, "K")
      .def_property_readonly("output_size",
                             [](const PyStrategy& s) { return s.get().output_size(); })
      .def_property_readonly("output_kind",
                             [](const PyStrategy& s) { return to_string(s.get().output_kind()); })
      .def_property_readonly("adaptive_size",
                             [](const PyStrategy& s) { return s.get().adaptive_size(); })
      .def_property_readonly("needs", [](const PyStrategy& s) {
        const StrategyNeeds& n = s.get().needs();
        py::list l;
        if (n.intra) l.append("intra");
        if (n.inter) l.append("inter");
        if (n.tokens) l.append("tokens");
        if (n.external) l.append("external");
        return l;
      });

  m.def(
      "make_strategy",
      [](const std::string& name, const ViewLayout& layout, const StrategyOptions& options) {
        return std::make_unique<PyStrategy>(make_strategy(name, layout, options));
      },
      py::arg("name"), py::arg("layout"), py::arg("options") = StrategyOptions(),
      "Builds the strategy `name` (see strategy_names()).");
  m.def("strategy_names", &strategy_names,
        "no_inter, view_budget, flat, no_saw, pool, random, adaptive_ratio, bfapp, dart, "
        "topk_external.");
  m.def(
      "paper_label", [](const std::string& n) { return paper_label(n); }, py::arg("name"),
      "The paper's row label of a strategy.");
  m.def("split_budget", &split_budget, py::arg("layout"), py::arg("budget"), py::arg("weights"),
        "view_budget's split of `budget` tokens over the views in proportion to `weights`.");
  m.def(
      "pool_target_grids",
      [](const ViewLayout& l, Index budget) { return from_grids(pool_target_grids(l, budget)); },
      py::arg("layout"), py::arg("budget"), "pool's per-view target grids for a budget.");
}

}  // namespace bfa::python
