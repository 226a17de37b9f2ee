#include "bfa/io/tokens.hpp"

#include <string>

#include "messages.hpp"

namespace bfa::io {
namespace {

[[noreturn]] void fail(const SafetensorsFile& f, const std::string& what) {
  messages::fail_in(f.name(), what);
}

std::string shape_str(const std::vector<std::int64_t>& s) {
  return messages::shape_text(s);
}

// Counts the consecutive `prefix.0`, `prefix.1`, … tensors.
Index count_views(const SafetensorsFile& f, const std::string& prefix) {
  Index v = 0;
  while (f.find(prefix + "." + std::to_string(v))) ++v;
  if (v == 0)
    fail(f, "has no tensor '" + prefix + ".0' (views are " + prefix + ".0, " + prefix + ".1, …)");
  return v;
}

}  // namespace

template <class Scalar>
TokenFile<Scalar> load_tokens(const SafetensorsFile& f) {
  const Index V = count_views(f, "tokens");
  std::vector<Grid> grids;
  Index D = -1;
  for (Index v = 0; v < V; ++v) {
    const TensorInfo& t = f.at("tokens." + std::to_string(v));
    if (t.shape.size() != 3 || t.shape[0] < 1 || t.shape[1] < 1 || t.shape[2] < 1)
      fail(f, "tensor 'tokens." + std::to_string(v) + "' has shape " + shape_str(t.shape) +
                  " but must be [H, W, D] with every extent >= 1");
    if (D >= 0 && t.shape[2] != D)
      fail(f, "tensor 'tokens." + std::to_string(v) + "' has D=" + std::to_string(t.shape[2]) +
                  " but tokens.0 has D=" + std::to_string(D));
    D = t.shape[2];
    grids.push_back({Index(t.shape[0]), Index(t.shape[1])});
  }
  TokenFile<Scalar> out;
  out.layout = ViewLayout(grids);
  out.tokens.resize(out.layout.num_tokens(), D);
  for (Index v = 0; v < V; ++v)
    f.view("tokens." + std::to_string(v)).copy_to(out.tokens.row(out.layout.offset(v)).data());
  if (const TensorInfo* c = f.find("cls")) {
    if (c->shape.size() != 2 || c->shape[0] != V || c->shape[1] < 1)
      fail(f, "tensor 'cls' has shape " + shape_str(c->shape) +
                  " but must be [V=" + std::to_string(V) + ", D_c]");
    out.cls = f.matrix<Scalar>("cls");
  }
  return out;
}

template <class Scalar>
TokenFile<Scalar> load_tokens(const std::string& path) {
  return load_tokens<Scalar>(SafetensorsFile::load(path));
}

template <class Scalar>
ScoreFile<Scalar> load_scores(const SafetensorsFile& f) {
  const Index V = count_views(f, "intra");
  std::vector<Grid> grids;
  for (Index v = 0; v < V; ++v) {
    const TensorInfo& t = f.at("intra." + std::to_string(v));
    if (t.shape.size() != 2 || t.shape[0] < 1 || t.shape[1] < 1)
      fail(f, "tensor 'intra." + std::to_string(v) + "' has shape " + shape_str(t.shape) +
                  " but must be [H, W] with both extents >= 1");
    grids.push_back({Index(t.shape[0]), Index(t.shape[1])});
  }
  ScoreFile<Scalar> out;
  out.layout = ViewLayout(grids);
  out.intra.resize(std::size_t(out.layout.num_tokens()));
  for (Index v = 0; v < V; ++v)
    f.view("intra." + std::to_string(v)).copy_to(out.intra.data() + out.layout.offset(v));
  const TensorInfo* inter = f.find("inter");
  if (!inter) fail(f, "has no tensor 'inter' (shape [V=" + std::to_string(V) + "])");
  if (inter->shape.size() != 1 || inter->shape[0] != V)
    fail(f, "tensor 'inter' has shape " + shape_str(inter->shape) +
                " but must be [V=" + std::to_string(V) + "]");
  out.inter.resize(std::size_t(V));
  f.view("inter").copy_to(out.inter.data());
  return out;
}

template <class Scalar>
ScoreFile<Scalar> load_scores(const std::string& path) {
  return load_scores<Scalar>(SafetensorsFile::load(path));
}

template <class Scalar>
void save_tokens(const std::string& path, const ViewLayout& layout,
                 const RowMatrixX<Scalar>& tokens, const RowMatrixX<Scalar>* cls, Dtype stored) {
  BFA_CHECK(tokens.rows() == layout.num_tokens(), "tokens have ", tokens.rows(),
            " rows but the layout has N=", layout.num_tokens());
  SafetensorsWriter w;
  for (Index v = 0; v < layout.num_views(); ++v)
    w.add_matrix("tokens." + std::to_string(v), tokens.row(layout.offset(v)).data(),
                 {layout.grid(v).rows, layout.grid(v).cols, tokens.cols()}, stored);
  if (cls && cls->size() > 0) {
    BFA_CHECK(cls->rows() == layout.num_views(), "cls has ", cls->rows(),
              " rows but the layout has V=", layout.num_views());
    w.add_matrix("cls", cls->data(), {cls->rows(), cls->cols()}, stored);
  }
  w.write(path);
}

template <class Scalar>
void save_scores(const std::string& path, const ViewLayout& layout, const Scalar* intra,
                 const Scalar* inter, Dtype stored) {
  SafetensorsWriter w;
  for (Index v = 0; v < layout.num_views(); ++v)
    w.add_matrix("intra." + std::to_string(v), intra + layout.offset(v),
                 {layout.grid(v).rows, layout.grid(v).cols}, stored);
  w.add_matrix("inter", inter, {layout.num_views()}, stored);
  w.write(path);
}

template TokenFile<float> load_tokens(const SafetensorsFile&);
template TokenFile<double> load_tokens(const SafetensorsFile&);
template TokenFile<float> load_tokens(const std::string&);
template TokenFile<double> load_tokens(const std::string&);
template ScoreFile<float> load_scores(const SafetensorsFile&);
template ScoreFile<double> load_scores(const SafetensorsFile&);
template ScoreFile<float> load_scores(const std::string&);
template ScoreFile<double> load_scores(const std::string&);
template void save_tokens(const std::string&, const ViewLayout&, const RowMatrixX<float>&,
                          const RowMatrixX<float>*, Dtype);
template void save_tokens(const std::string&, const ViewLayout&, const RowMatrixX<double>&,
                          const RowMatrixX<double>*, Dtype);
template void save_scores(const std::string&, const ViewLayout&, const float*, const float*, Dtype);
template void save_scores(const std::string&, const ViewLayout&, const double*, const double*,
                          Dtype);

}  // namespace bfa::io
