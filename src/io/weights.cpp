#include "bfa/io/weights.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <map>
#include <string_view>

#include "messages.hpp"

namespace bfa::io {
namespace {

[[noreturn]] void fail(const SafetensorsFile& f, const std::string& what) {
  messages::fail_in(f.name(), what);
}

std::string shape_str(const std::vector<std::int64_t>& s) {
  return messages::shape_text(s);
}

struct LayerNames {
  const TensorInfo* weight = nullptr;
  const TensorInfo* bias = nullptr;
};

// Collects `prefix.{k}.weight|bias` entries, keyed by k.
std::map<long, LayerNames> collect(const SafetensorsFile& f, std::string_view prefix) {
  std::map<long, LayerNames> layers;
  for (const TensorInfo& t : f.tensors()) {
    std::string_view name = t.name;
    if (name.size() <= prefix.size() + 1 || name.substr(0, prefix.size()) != prefix ||
        name[prefix.size()] != '.')
      continue;
    std::string_view rest = name.substr(prefix.size() + 1);
    const std::size_t dot = rest.find('.');
    const std::string_view index = rest.substr(0, dot);
    const std::string_view field = dot == std::string_view::npos ? "" : rest.substr(dot + 1);
    long k = -1;
    const auto [end, ec] = std::from_chars(index.data(), index.data() + index.size(), k);
    if (index.empty() || ec != std::errc() || end != index.data() + index.size() || k < 0)
      fail(f, "tensor '" + messages::shown(t.name) + "' is not of the form " + std::string(prefix) +
                  ".{k}.weight or " + std::string(prefix) + ".{k}.bias with k a layer index");
    LayerNames& l = layers[k];
    if (field == "weight")
      l.weight = &t;
    else if (field == "bias")
      l.bias = &t;
    else
      fail(f, "tensor '" + messages::shown(t.name) + "' is neither a weight nor a bias of layer " +
                  std::string(prefix) + "." + std::to_string(k));
  }
  return layers;
}

template <class Scalar>
Mlp<Scalar> read_mlp(const SafetensorsFile& f, std::string_view prefix, Activation act) {
  const auto layers = collect(f, prefix);
  if (layers.empty())
    fail(f, "has no " + std::string(prefix) + ".{k}.weight tensor (the " + std::string(prefix) +
                " head is missing)");
  std::vector<Linear<Scalar>> out;
  Index prev_out = -1;
  std::string prev_name;
  for (const auto& [k, names] : layers) {
    const std::string base = std::string(prefix) + "." + std::to_string(k);
    if (!names.weight) fail(f, "has " + base + ".bias but no " + base + ".weight");
    const TensorInfo& w = *names.weight;
    if (w.shape.size() != 2)
      fail(f, "tensor '" + messages::shown(w.name) + "' has shape " + shape_str(w.shape) +
                  " but a Linear weight must be 2-D [out, in]");
    const Index rows = Index(w.shape[0]), cols = Index(w.shape[1]);
    if (rows < 1 || cols < 1)
      fail(f, "tensor '" + messages::shown(w.name) + "' has shape " + shape_str(w.shape) +
                  " but both extents must be >= 1");
    if (prev_out >= 0 && cols != prev_out)
      fail(f, "tensor '" + messages::shown(w.name) + "' has shape " + shape_str(w.shape) + " but " +
                  prev_name + " has " + std::to_string(prev_out) + " outputs, so it must be [" +
                  std::to_string(rows) + ", " + std::to_string(prev_out) + "]");
    Linear<Scalar> l;
    l.weight = f.matrix<Scalar>(w.name);
    if (names.bias) {
      const TensorInfo& b = *names.bias;
      if (b.shape.size() != 1 || b.shape[0] != w.shape[0])
        fail(f, "tensor '" + messages::shown(b.name) + "' has shape " + shape_str(b.shape) +
                    " but must be [" + std::to_string(rows) + "] (the out of " + w.name + ")");
      l.bias = f.matrix<Scalar>(b.name).col(0);
    } else {
      l.bias = VectorX<Scalar>::Zero(rows);
    }
    if (!l.weight.allFinite())
      fail(f, "tensor '" + messages::shown(w.name) + "' holds a NaN or Inf");
    if (!l.bias.allFinite()) fail(f, "tensor '" + base + ".bias' holds a NaN or Inf");
    prev_out = rows;
    prev_name = w.name;
    out.push_back(std::move(l));
  }
  return Mlp<Scalar>(std::move(out), act);
}

}  // namespace

template <class Scalar>
Heads<Scalar> load_heads(const SafetensorsFile& f, const HeadsExpectation& expect) {
  Activation act = Activation::gelu;
  if (auto it = f.metadata().find("activation"); it != f.metadata().end()) {
    try {
      act = parse_activation(it->second);
    } catch (const InvalidArgument& e) {
      fail(f, std::string("metadata activation: ") + e.what());
    }
  }
  Heads<Scalar> h{read_mlp<Scalar>(f, "intra", act), read_mlp<Scalar>(f, "inter", act)};
  const auto last = [&](std::string_view prefix) {
    const auto layers = collect(f, prefix);
    return std::string(prefix) + "." + std::to_string(layers.rbegin()->first) + ".weight";
  };
  if (h.intra.out_features() != 1)
    fail(f, "tensor '" + last("intra") + "' has " + std::to_string(h.intra.out_features()) +
                " outputs but the intra head must end in 1 (shape [1, " +
                std::to_string(h.intra.layers().back().in_features()) + "])");
  const Index V = h.inter.out_features();
  if (h.inter.in_features() % V != 0)
    fail(f, "the inter head reads " + std::to_string(h.inter.in_features()) +
                " inputs, which is not V*D_c for its V=" + std::to_string(V) + " outputs");
  if (expect.num_views > 0 && V != expect.num_views)
    fail(f, "tensor '" + last("inter") + "' has " + std::to_string(V) +
                " outputs but the inter head must end in V=" + std::to_string(expect.num_views) +
                " (shape [" + std::to_string(expect.num_views) + ", " +
                std::to_string(h.inter.layers().back().in_features()) + "])");
  if (expect.token_dim > 0 && h.intra.in_features() != expect.token_dim)
    fail(f, "the intra head reads D=" + std::to_string(h.intra.in_features()) +
                " but the tokens have D=" + std::to_string(expect.token_dim));
  if (expect.summary_dim > 0 && h.summary_dim() != expect.summary_dim)
    fail(f, "the inter head reads D_c=" + std::to_string(h.summary_dim()) +
                " per view but the summaries have D_c=" + std::to_string(expect.summary_dim));
  return h;
}

template <class Scalar>
Heads<Scalar> load_heads(const std::string& path, const HeadsExpectation& expect) {
  return load_heads<Scalar>(SafetensorsFile::load(path), expect);
}

template <class Scalar>
void add_heads(SafetensorsWriter& w, const Heads<Scalar>& h, Dtype stored) {
  for (const auto& [prefix, mlp] :
       {std::pair<const char*, const Mlp<Scalar>*>{"intra", &h.intra}, {"inter", &h.inter}}) {
    for (Index k = 0; k < mlp->depth(); ++k) {
      const Linear<Scalar>& l = mlp->layer(k);
      const std::string base = std::string(prefix) + "." + std::to_string(2 * k);
      w.add_matrix(base + ".weight", l.weight.data(), {l.out_features(), l.in_features()}, stored);
      w.add_matrix(base + ".bias", l.bias.data(), {l.out_features()}, stored);
    }
  }
  w.set_metadata("activation", to_string(h.intra.activation()));
}

template <class Scalar>
void save_heads(const std::string& path, const Heads<Scalar>& h, Dtype stored) {
  SafetensorsWriter w;
  add_heads(w, h, stored);
  w.write(path);
}

template Heads<float> load_heads(const SafetensorsFile&, const HeadsExpectation&);
template Heads<double> load_heads(const SafetensorsFile&, const HeadsExpectation&);
template Heads<float> load_heads(const std::string&, const HeadsExpectation&);
template Heads<double> load_heads(const std::string&, const HeadsExpectation&);
template void add_heads(SafetensorsWriter&, const Heads<float>&, Dtype);
template void add_heads(SafetensorsWriter&, const Heads<double>&, Dtype);
template void save_heads(const std::string&, const Heads<float>&, Dtype);
template void save_heads(const std::string&, const Heads<double>&, Dtype);

}  // namespace bfa::io
