/// @file policy.cpp
/// Loading a TorchScript policy and running its step (policy.hpp).

#include "policy.hpp"

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "bfa/io/weights.hpp"

#ifdef BFA_COUNT_ALLOCATIONS
#include "alloc_counter.hpp"
#endif

namespace policy_step {
namespace {

// The shapes the Python script writes (make_policies.py).
constexpr Index kWidth = 1152;
constexpr Index kPi0Lang = 48, kPi0Actions = 50, kPi0ActionDim = 32, kPi0Vocab = 1024;
constexpr Index kRdtLang = 32, kRdtLangDim = 4096, kRdtActions = 64, kRdtActionDim = 128;

template <class F>
long count_allocations(F&& f) {
#ifdef BFA_COUNT_ALLOCATIONS
  return bfa::testing::allocations_in(f);
#else
  f();
  return -1;
#endif
}

}  // namespace

Policy::Policy(std::string policy, const std::string& dir, bool bf16)
    : policy_(std::move(policy)), bf16_(bf16) {
  const bool pi0 = policy_ == "pi0";
  BFA_CHECK(pi0 || policy_ == "rdt", "--policy is '", policy_, "' but must be pi0 or rdt");
  module_ = torch::jit::load(dir + "/" + policy_ + ".pt");
  module_.eval();
  heads_path_ = dir + "/" + policy_ + "_heads.safetensors";
  for (auto d : module_.attr("depths").toIntList()) depths_.push_back(d);
  views_ = pi0 ? 3 : 6;
  grid_ = pi0 ? 16 : 27;
  layout_ = bfa::ViewLayout::uniform(views_, grid_, grid_);
  n_ = layout_.num_tokens();
  torch::manual_seed(7);
  const Index cams = 3, side = pi0 ? 224 : 384;
  images_ = torch::randn({cams, 3, side, side});
  previous_images_ = torch::randn({cams, 3, side, side});
  if (pi0) {
    lang_ = torch::randint(kPi0Vocab, {kPi0Lang}, torch::kLong);
    state_ = torch::randn({kPi0ActionDim});
    noise_ = torch::randn({kPi0Actions, kPi0ActionDim});
    full_positions_ = torch::arange(n_ + kPi0Lang, torch::kLong);
    suffix_positions_ = torch::arange(n_ + kPi0Lang, n_ + kPi0Lang + 1 + kPi0Actions, torch::kLong);
  } else {
    lang_ = torch::randn({kRdtLang, kRdtLangDim});
    state_ = torch::randn({kRdtActionDim});
    noise_ = torch::randn({kRdtActions, kRdtActionDim});
    image_pos_ = module_.attr("image_pos").toTensor().detach().contiguous();
    BFA_CHECK(image_pos_.dim() == 2 && image_pos_.size(0) == n_, "image_pos has ",
              image_pos_.size(0), " rows but the layout has N=", n_, " tokens");
    // The runtime's token buffer: previous frame (3 views), then the current one.
    buffer_ = torch::empty({n_, kWidth}, torch::TensorOptions().dtype(token_dtype()));
    reset_history();
  }
}

void Policy::reset_history() {
  if (policy_ != "rdt") return;
  c10::InferenceMode guard;
  buffer_.narrow(0, n_ / 2, n_ / 2).copy_(encode_raw(previous_images_));
}

torch::ScalarType Policy::module_dtype() const {
  if (policy_ == "rdt") return module_.attr("x_pos").toTensor().scalar_type();
  return module_.attr("projector").toModule().attr("weight").toTensor().scalar_type();
}

Pruning Policy::make_pruning(double beta) const {
  Pruning p;
  p.beta = beta;
  bfa::PrunerOptions opt;
  opt.selection.beta = beta;
  bfa::io::HeadsExpectation expect;
  expect.token_dim = kWidth;
  expect.num_views = views_;
  p.pruner = std::make_unique<bfa::Pruner<float>>(bfa::io::load_heads<float>(heads_path_, expect),
                                                  layout_, opt);
  p.selector = std::make_unique<bfa::Selector<float>>(layout_, opt.selection);
  p.selection = p.selector->make_result();
  p.k = p.pruner->output_size();
  p.tokens = torch::empty({p.k, kWidth}, torch::TensorOptions().dtype(token_dtype()));
  if (policy_ == "pi0") {
    p.positions = torch::arange(n_ - p.k, n_ + kPi0Lang, torch::kLong);  // tail: language
  } else {
    p.pos_embed = torch::empty({p.k, image_pos_.size(1)}, image_pos_.options());
  }
  return p;
}

torch::Tensor Policy::step(Mode mode, Pruning& p, Times& t) {
  c10::InferenceMode guard;
  Times& c = last_cpu;
  c = Times{};
  Lap lap;
  lap.start();
  torch::Tensor tokens = encode_step();
  t.encode = lap.wall();
  c.encode = lap.cpu();
  torch::Tensor kept_tokens = tokens, positions = full_positions_, pos_embed = image_pos_;
  if (mode == Mode::pruned) {
    lap.start();
    t.allocations = count_allocations([&] { prune(tokens, image_pos_, p); });
    t.bfa = lap.wall();
    c.bfa = lap.cpu();
  } else if (mode == Mode::scores) {
    lap.start();
    auto s = module_.run_method("score", tokens).toTuple();
    torch::Tensor intra = s->elements()[0].toTensor(), inter = s->elements()[1].toTensor();
    t.heads = lap.wall();
    c.heads = lap.cpu();
    lap.start();
    t.allocations =
        count_allocations([&] { select_and_gather(tokens, intra, inter, image_pos_, p); });
    t.bfa = lap.wall();
    c.bfa = lap.cpu();
  }
  if (mode != Mode::full) {
    kept_tokens = p.tokens;
    positions = p.positions;
    pos_embed = p.pos_embed;
  }
  lap.start();
  torch::Tensor actions;
  if (policy_ == "pi0") {
    torch::Tensor cache = module_.run_method("prefix", kept_tokens, lang_, positions).toTensor();
    t.backbone = lap.wall();
    c.backbone = lap.cpu();
    lap.start();
    actions = module_.run_method("act", cache, suffix_positions_, state_, noise_).toTensor();
  } else {
    auto cond = module_.run_method("condition", kept_tokens, pos_embed, lang_).toTuple();
    const torch::Tensor img = cond->elements()[0].toTensor(), lang = cond->elements()[1].toTensor();
    t.adapt = lap.wall();
    c.adapt = lap.cpu();
    auto kv = module_.run_method("kv", img, lang).toTuple();
    t.backbone = lap.wall();
    c.backbone = lap.cpu();
    lap.start();
    actions = module_
                  .run_method("act", kv->elements()[0].toTensor(), kv->elements()[1].toTensor(),
                              state_, noise_)
                  .toTensor();
    t.act = lap.wall();
    c.act = lap.cpu();
    kv = {};  // the cached K/V are released before the reference schedule runs
    if (kv_per_step) {
      lap.start();
      last_actions_reference =
          module_.run_method("act_reference", img, lang, state_, noise_).toTensor();
      t.act_reference = lap.wall();
      c.act_reference = lap.cpu();
    }
    return actions;
  }
  t.act = lap.wall();
  c.act = lap.cpu();
  return actions;
}

torch::Tensor Policy::encode_raw(const torch::Tensor& images) {
  return module_.run_method("encode", images, bf16_).toTensor().contiguous();
}

torch::Tensor Policy::encode_step() {
  if (policy_ == "pi0") return last_tokens = encode_raw(images_);
  const Index half = n_ / 2;
  buffer_.narrow(0, 0, half).copy_(buffer_.narrow(0, half, half));
  torch::Tensor cur = encode_raw(images_);
  buffer_.narrow(0, half, half).copy_(cur);
  // The next step's "previous frame" is this frame: keep the images as they are, the
  // buffer's second half now holds them.
  return last_tokens = buffer_;
}

}  // namespace policy_step
