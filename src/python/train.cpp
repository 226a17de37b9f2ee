// Python bindings of train.hpp: aux_loss and its gradients, TrainOptions, Dataset, fit and
// evaluate, all in float64.
#include "bfa/train.hpp"

#include <pybind11/stl.h>

#include <optional>
#include <sstream>

#include "arrays.hpp"
#include "module.hpp"

namespace bfa::python {
namespace {

struct PyAuxLoss {
  double loss = 0, intra = 0, inter = 0;
  py::dict grads;
  py::object d_tokens, d_tokens_intra, d_summaries, d_cls;
};

// Observation b of a [B, ...] or [...] array, as float64 rows.
struct Batched {
  std::vector<double> values;
  std::vector<std::int64_t> shape;  // as given
  Index batch = 1;                  // B (1 without a batch axis)
  Index rows = 0, cols = 0;         // per observation
};

Batched batched(const py::handle& obj, const char* name, int base_ndim, bool batched_input) {
  const Doubles d = to_doubles(obj, name);
  Batched b;
  b.values = d.values;
  b.shape = d.shape;
  const int nd = int(d.shape.size());
  const int want = base_ndim + (batched_input ? 1 : 0);
  if (nd != want)
    value_error(std::string(name) + " must be " + std::to_string(want) + "-D (" +
                (batched_input ? "batched like the tokens" : "one observation") + "), got shape " +
                shape_string(d.shape));
  b.batch = batched_input ? d.shape[0] : 1;
  const int o = batched_input ? 1 : 0;
  b.rows = d.shape[std::size_t(o)];
  b.cols = base_ndim == 2 ? d.shape[std::size_t(o + 1)] : 1;
  return b;
}

// Labelled observations, read in this order: tokens [(B,) N, D], patch_labels [(B,) N],
// view_labels [(B,) V] and cls [(B,) V, D_c] unless None.
struct Labelled {
  Batched tokens, patch_labels, view_labels;
  std::optional<Batched> cls;
};

Labelled labelled(const py::handle& tokens, const py::handle& patch_labels,
                  const py::handle& view_labels, const py::handle& cls, bool batched_input) {
  Labelled l{batched(tokens, "tokens", 2, batched_input),
             batched(patch_labels, "patch_labels", 1, batched_input),
             batched(view_labels, "view_labels", 1, batched_input), std::nullopt};
  if (!cls.is_none()) l.cls = batched(cls, "cls", 2, batched_input);
  return l;
}

PyAuxLoss py_aux_loss(const PyHeads& heads, const py::handle& tokens,
                      const py::handle& patch_labels, const py::handle& view_labels,
                      const ViewLayout& layout, const py::handle& cls, double lambda_inter,
                      double lambda_intra) {
  py::object t = py::reinterpret_borrow<py::object>(tokens);
  const ArrayView probe = view_or_asarray(t, "tokens");
  if (probe.ndim() != 2 && probe.ndim() != 3)
    value_error("tokens must be [N, D] or [B, N, D], got shape " + probe.shape_text());
  const bool is_batch = probe.ndim() == 3;
  const Labelled in = labelled(tokens, patch_labels, view_labels, cls, is_batch);
  const Batched &tk = in.tokens, &pl = in.patch_labels, &vl = in.view_labels;
  const std::optional<Batched>& cl = in.cls;
  const Index B = tk.batch;
  for (const auto* x : {&pl, &vl})
    if (x->batch != B)
      value_error("patch_labels and view_labels must have the batch size B=" + std::to_string(B) +
                  " of the tokens");
  if (cl && cl->batch != B)
    value_error("cls has batch " + std::to_string(cl->batch) +
                " but tokens have B=" + std::to_string(B));
  if (B < 1) value_error("tokens hold an empty batch (B=0)");
  const AuxLossWeights w{lambda_inter, lambda_intra};
  const Index N = tk.rows, D = tk.cols;
  const Index V = layout.num_views();
  const Index Dc = cl ? cl->cols : D;
  AuxLoss total;
  HeadsGradient<double> gsum;
  RowMatrixXd d_tok(B * N, D), d_tok_intra(B * N, D), d_sum(B * V, Dc);
  {
    py::gil_scoped_release release;
    const double inv = 1.0 / double(B);
    for (Index b = 0; b < B; ++b) {
      const ConstRowMap<double> tb(tk.values.data() + b * N * D, N, D, Eigen::OuterStride<>(D));
      const RowMatrixXd empty;
      const ConstRowMap<double> cb =
          cl ? ConstRowMap<double>(cl->values.data() + b * cl->rows * Dc, cl->rows, Dc,
                                   Eigen::OuterStride<>(Dc))
             : ConstRowMap<double>(empty.data(), 0, 0, Eigen::OuterStride<>(0));
      const Eigen::Map<const VectorX<double>> yi(pl.values.data() + b * pl.rows, pl.rows);
      const Eigen::Map<const VectorX<double>> yv(vl.values.data() + b * vl.rows, vl.rows);
      AuxGradients<double> g;
      const AuxLoss l = aux_loss<double>(heads.h, layout, tb, cb, yi, yv, w, &g);
      total.intra += l.intra * inv;
      total.inter += l.inter * inv;
      total.total += l.total * inv;
      if (b == 0) gsum = HeadsGradient<double>::zeros_like(heads.h);
      for (std::size_t k = 0; k < gsum.intra.size(); ++k) {
        gsum.intra[k].weight += inv * g.heads.intra[k].weight;
        gsum.intra[k].bias += inv * g.heads.intra[k].bias;
      }
      for (std::size_t k = 0; k < gsum.inter.size(); ++k) {
        gsum.inter[k].weight += inv * g.heads.inter[k].weight;
        gsum.inter[k].bias += inv * g.heads.inter[k].bias;
      }
      d_tok.middleRows(b * N, N) = inv * g.tokens_total;
      d_tok_intra.middleRows(b * N, N) = inv * g.tokens;
      d_sum.middleRows(b * V, V) = inv * g.summaries;
    }
  }
  PyAuxLoss out;
  out.loss = total.total;
  out.intra = total.intra;
  out.inter = total.inter;
  const auto put = [&](const char* prefix, const MlpGradient<double>& g) {
    for (std::size_t k = 0; k < g.size(); ++k) {
      const std::string base = std::string(prefix) + "." + std::to_string(2 * k);
      out.grads[py::str(base + ".weight")] = to_numpy(g[k].weight);
      out.grads[py::str(base + ".bias")] =
          to_numpy(g[k].bias.data(), {py::ssize_t(g[k].bias.size())});
    }
  };
  put("intra", gsum.intra);
  put("inter", gsum.inter);
  const auto shaped = [&](const RowMatrixXd& m, Index rows, Index cols) {
    std::vector<py::ssize_t> s{py::ssize_t(rows), py::ssize_t(cols)};
    if (is_batch) s.insert(s.begin(), py::ssize_t(B));
    return py::object(to_numpy(m.data(), s));
  };
  out.d_tokens = shaped(d_tok, N, D);
  out.d_tokens_intra = shaped(d_tok_intra, N, D);
  out.d_summaries = shaped(d_sum, V, Dc);
  out.d_cls = cl ? out.d_summaries : py::none();
  return out;
}

struct PyDataset {
  Dataset<double> data;
};

PyDataset make_dataset(const ViewLayout& layout, const py::handle& tokens,
                       const py::handle& patch_labels, const py::handle& view_labels,
                       const py::handle& cls) {
  const Labelled in = labelled(tokens, patch_labels, view_labels, cls, true);
  const Batched &tk = in.tokens, &pl = in.patch_labels, &vl = in.view_labels;
  const std::optional<Batched>& cl = in.cls;
  const Index E = tk.batch;
  if (pl.batch != E || vl.batch != E || (cl && cl->batch != E))
    value_error("tokens hold E=" + std::to_string(E) +
                " examples; patch_labels, view_labels and cls must hold as many");
  PyDataset d;
  d.data.layout = layout;
  for (Index e = 0; e < E; ++e) {
    Example<double> x;
    x.tokens = ConstRowMap<double>(tk.values.data() + e * tk.rows * tk.cols, tk.rows, tk.cols,
                                   Eigen::OuterStride<>(tk.cols));
    if (cl)
      x.cls = ConstRowMap<double>(cl->values.data() + e * cl->rows * cl->cols, cl->rows, cl->cols,
                                  Eigen::OuterStride<>(cl->cols));
    x.intra_labels = Eigen::Map<const VectorX<double>>(pl.values.data() + e * pl.rows, pl.rows);
    x.inter_labels = Eigen::Map<const VectorX<double>>(vl.values.data() + e * vl.rows, vl.rows);
    d.data.examples.push_back(std::move(x));
  }
  return d;
}

// A Python exception raised inside the epoch callback, carried through the C++ fit.
struct CallbackRaised {};

py::list py_fit(PyHeads& heads, const PyDataset& train, const TrainOptions& options,
                const PyDataset* heldout, const py::object& on_epoch) {
  std::optional<py::error_already_set> raised;
  EpochCallback cb;
  if (!on_epoch.is_none()) {
    cb = [&](const EpochReport& r) {
      py::gil_scoped_acquire acquire;
      try {
        on_epoch(r);
      } catch (py::error_already_set& e) {
        raised = std::move(e);
        throw CallbackRaised{};
      }
    };
  }
  std::vector<EpochReport> history;
  Heads<double> work = heads.h;
  try {
    py::gil_scoped_release release;
    history = fit<double>(work, train.data, options, heldout ? &heldout->data : nullptr, cb);
  } catch (const CallbackRaised&) {
    heads.h = work;  // the epochs finished before the callback raised
    throw std::move(*raised);
  }
  heads.h = work;
  py::list out;
  for (const auto& r : history) out.append(py::cast(r));
  return out;
}

}  // namespace

void bind_train(py::module_& m) {
  py::class_<PyAuxLoss>(m, "AuxLossResult", R"doc(
L_aux and its gradients (bfa.aux_loss).

loss, intra, inter  L_aux = lambda_inter*L_inter + lambda_intra*L_intra, L_intra, L_inter
                    (batch: the mean over the observations)
grads               dict state_dict name -> float64 gradient (intra.0.weight, ...)
d_tokens            dL/dtokens, shape of the tokens (total: also through the token means
                    when cls is None)
d_tokens_intra      dL/dtokens through the intra head only
d_summaries         dL/dc_v, [V, D_c] (or [B, V, D_c])
d_cls               d_summaries when cls was given, else None
)doc")
      .def_readonly("loss", &PyAuxLoss::loss)
      .def_readonly("intra", &PyAuxLoss::intra)
      .def_readonly("inter", &PyAuxLoss::inter)
      .def_readonly("grads", &PyAuxLoss::grads)
      .def_readonly("d_tokens", &PyAuxLoss::d_tokens)
      .def_readonly("d_tokens_intra", &PyAuxLoss::d_tokens_intra)
      .def_readonly("d_summaries", &PyAuxLoss::d_summaries)
      .def_readonly("d_cls", &PyAuxLoss::d_cls)
      .def("__iter__",
           [](const PyAuxLoss& r) { return py::iter(py::make_tuple(r.loss, r.intra, r.inter)); })
      .def("__repr__", [](const PyAuxLoss& r) {
        std::ostringstream s;
        s.precision(17);
        s << "AuxLossResult(loss=" << r.loss << ", intra=" << r.intra << ", inter=" << r.inter
          << ")";
        return s.str();
      });

  m.def("aux_loss", &py_aux_loss, py::arg("heads"), py::arg("tokens"), py::arg("patch_labels"),
        py::arg("view_labels"), py::arg("layout"), py::arg("cls") = py::none(),
        py::arg("lambda_inter") = 0.1, py::arg("lambda_intra") = 0.1, R"doc(
The auxiliary loss of BFA++ post-training (docs/training.md, train.hpp) and all its gradients, in
float64.

tokens        [N, D] or [B, N, D]
patch_labels  [N] or [B, N], targets in [0, 1] (Intra-IP)
view_labels   [V] or [B, V], targets in [0, 1] (Inter-IP)
cls           [V, D_c] or [B, V, D_c]; None: the per-view token means
Returns an AuxLossResult (loss, intra, inter, grads, d_tokens, d_cls, ...). For a batch the
loss is (1/B) sum_b L_aux(b), as bfa's trainer minimises.
)doc");

  py::class_<TrainOptions>(m, "TrainOptions", "Settings of fit (train.hpp): Adam, lambdas, epochs.")
      .def(py::init([](Index epochs, Index batch_size, double learning_rate, double beta1,
                       double beta2, double eps, double weight_decay, bool decoupled,
                       double lambda_inter, double lambda_intra, std::uint64_t seed, bool shuffle,
                       Index patience, double min_delta, bool keep_best) {
             TrainOptions o;
             o.epochs = epochs;
             o.batch_size = batch_size;
             o.learning_rate = learning_rate;
             o.beta1 = beta1;
             o.beta2 = beta2;
             o.eps = eps;
             o.weight_decay = weight_decay;
             o.decoupled_weight_decay = decoupled;
             o.lambda_inter = lambda_inter;
             o.lambda_intra = lambda_intra;
             o.seed = seed;
             o.shuffle = shuffle;
             o.patience = patience;
             o.min_delta = min_delta;
             o.keep_best = keep_best;
             return o;
           }),
           py::arg("epochs") = 10, py::arg("batch_size") = 16, py::arg("learning_rate") = 1e-3,
           py::arg("beta1") = 0.9, py::arg("beta2") = 0.999, py::arg("eps") = 1e-8,
           py::arg("weight_decay") = 0.0, py::arg("decoupled_weight_decay") = false,
           py::arg("lambda_inter") = 0.1, py::arg("lambda_intra") = 0.1, py::arg("seed") = 0,
           py::arg("shuffle") = true, py::arg("patience") = 0, py::arg("min_delta") = 0.0,
           py::arg("keep_best") = false)
      .def_readwrite("epochs", &TrainOptions::epochs)
      .def_readwrite("batch_size", &TrainOptions::batch_size)
      .def_readwrite("learning_rate", &TrainOptions::learning_rate)
      .def_readwrite("beta1", &TrainOptions::beta1)
      .def_readwrite("beta2", &TrainOptions::beta2)
      .def_readwrite("eps", &TrainOptions::eps)
      .def_readwrite("weight_decay", &TrainOptions::weight_decay)
      .def_readwrite("decoupled_weight_decay", &TrainOptions::decoupled_weight_decay)
      .def_readwrite("lambda_inter", &TrainOptions::lambda_inter)
      .def_readwrite("lambda_intra", &TrainOptions::lambda_intra)
      .def_readwrite("seed", &TrainOptions::seed)
      .def_readwrite("shuffle", &TrainOptions::shuffle)
      .def_readwrite("patience", &TrainOptions::patience,
                     "early stopping: epochs in a row without held-out improvement (0: off)")
      .def_readwrite("min_delta", &TrainOptions::min_delta,
                     "early stopping: the improvement an epoch must beat the best by")
      .def_readwrite("keep_best", &TrainOptions::keep_best,
                     "return the weights of the best held-out epoch, not the last");

  py::class_<EvalMetrics>(m, "EvalMetrics", "Held-out quality of the heads (train.hpp).")
      .def_readonly("examples", &EvalMetrics::examples)
      .def_readonly("intra_loss", &EvalMetrics::intra_loss)
      .def_readonly("inter_loss", &EvalMetrics::inter_loss)
      .def_readonly("aux_loss", &EvalMetrics::aux_loss)
      .def_readonly("token_recall", &EvalMetrics::token_recall)
      .def_readonly("token_precision", &EvalMetrics::token_precision)
      .def_readonly("topk_recall", &EvalMetrics::topk_recall)
      .def_readonly("view_accuracy", &EvalMetrics::view_accuracy);

  py::class_<EpochReport>(m, "EpochReport", "What fit reports after each epoch.")
      .def_readonly("epoch", &EpochReport::epoch)
      .def_readonly("steps", &EpochReport::steps)
      .def_readonly("train_loss", &EpochReport::train_loss)
      .def_readonly("heldout", &EpochReport::heldout)
      .def_readonly("best_epoch", &EpochReport::best_epoch)
      .def_readonly("epochs_without_improvement", &EpochReport::epochs_without_improvement)
      .def("__repr__", [](const EpochReport& r) {
        return "EpochReport(epoch=" + std::to_string(r.epoch) +
               ", train_loss=" + std::to_string(r.train_loss) + ")";
      });

  py::class_<PyDataset>(m, "Dataset", R"doc(
Frozen features with labels, for fit and evaluate (train.hpp's Dataset, float64).

tokens [E, N, D], patch_labels [E, N], view_labels [E, V], cls [E, V, D_c] or None.
)doc")
      .def(py::init(&make_dataset), py::arg("layout"), py::arg("tokens"), py::arg("patch_labels"),
           py::arg("view_labels"), py::arg("cls") = py::none())
      .def("__len__", [](const PyDataset& d) { return d.data.size(); })
      .def_property_readonly("layout", [](const PyDataset& d) { return d.data.layout; });

  m.def("fit", &py_fit, py::arg("heads"), py::arg("train"), py::arg("options") = TrainOptions(),
        py::arg("heldout") = nullptr, py::arg("on_epoch") = py::none(), R"doc(
Trains both heads in place on frozen features with minibatch Adam (train.hpp's fit, float64).
on_epoch(report) is called after every epoch (an exception it raises stops training and
propagates; the heads keep the epochs done). Returns the list of EpochReport.
)doc");
  m.def(
      "evaluate",
      [](const PyHeads& h, const PyDataset& d, double lambda_inter, double lambda_intra) {
        py::gil_scoped_release release;
        return evaluate<double>(h.h, d.data, AuxLossWeights{lambda_inter, lambda_intra});
      },
      py::arg("heads"), py::arg("data"), py::arg("lambda_inter") = 0.1,
      py::arg("lambda_intra") = 0.1, "Held-out metrics of the heads (EvalMetrics).");
}

}  // namespace bfa::python
