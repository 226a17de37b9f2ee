/// @file policy_step.cpp
/// One control step of a pi0- or RDT-shaped policy the way a C++ runtime runs it on
/// LibTorch, with bfa between the vision encoder and the backbone.
///
///   images --encode--> tokens (N x 1152, f32 or bf16, LibTorch's memory)
///          --bfa::Pruner (reads that memory in place, writes K rows into a tensor
///            allocated once)--> K tokens + their position ids (pi0) or position
///            embeddings (RDT, a SideArray) --backbone--> actions
///
/// Three modes: `full` (no pruning, N tokens), `pruned` (bfa::Pruner runs the heads),
/// `scores` (the module's own heads run in TorchScript, only the scores go to
/// bfa::Selector, then the kept rows are gathered). Every tensor the backbone sees has
/// the same shape step after step.
///
///   policy_step check --policy pi0|rdt --dir DIR [--bf16] --dump OUT.safetensors
///   policy_step bench --policy P --dir DIR [--dir2 DIR2] [--threads 1,2] [--reps R]
///                     [--warmup W] [--modes full,pruned,scores] [--rdt-reference 0|1]
///                     [--bf16] [--betas 0.5] [--out FILE.md]
///   (every command: [--malloc keep|default], see keep_freed_memory)
///   policy_step sweep --policy P --dir DIR --dir2 DIR2 --betas 0,0.1,...
///                     [--threads 2] [--reps R] [--png FILE] [--out FILE.md]
///
/// `bench` reports every component's wall and process CPU time (medians) and the full /
/// pruned ratio of every round; with two directories (the same policy at two depths) it
/// also composes the step at full depth from the per-layer costs (difference of the two
/// depths).

#include <ATen/Parallel.h>
#include <cairo.h>
#include <malloc.h>
#include <torch/script.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "bfa/io/safetensors.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/pruner.hpp"
#include "bfa/quality.hpp"
#include "bfa/selection.hpp"

#ifdef BFA_COUNT_ALLOCATIONS
#include "alloc_counter.hpp"
#endif

namespace {

using Clock = std::chrono::steady_clock;
using bfa::Index;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

/// CPU time of the whole process (every thread), ms.
double cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return 1e3 * double(ts.tv_sec) + 1e-6 * double(ts.tv_nsec);
}

/// Wall and process CPU time since start(), ms. On a shared machine the CPU time of a
/// 1-thread step counts only the time it ran, so it moves far less with the load.
struct Lap {
  Clock::time_point wall0;
  double cpu0 = 0;
  void start() {
    wall0 = Clock::now();
    cpu0 = cpu_ms();
  }
  double wall() const { return ms_since(wall0); }
  double cpu() const { return cpu_ms() - cpu0; }
};

template <class F>
long count_allocations(F&& f) {
#ifdef BFA_COUNT_ALLOCATIONS
  return bfa::testing::allocations_in(f);
#else
  f();
  return -1;
#endif
}

// The shapes the Python script writes (make_policies.py).
constexpr Index kWidth = 1152;
constexpr Index kPi0Lang = 48, kPi0Actions = 50, kPi0ActionDim = 32, kPi0Vocab = 1024;
constexpr Index kRdtLang = 32, kRdtLangDim = 4096, kRdtActions = 64, kRdtActionDim = 128;

enum class Mode { full, pruned, scores };
const char* mode_name(Mode m) {
  return m == Mode::full ? "full" : m == Mode::pruned ? "pruned" : "scores";
}

/// Component times of one step, ms.
struct Times {
  double encode = 0;    ///< the vision encoder (RDT: 3 new images; the previous frame is cached)
  double heads = 0;     ///< scores mode: the TorchScript heads
  double bfa = 0;       ///< bfa's part: Pruner::prune, or Selector::select + gathers
  double backbone = 0;  ///< pi0: the prefix (K/V cache); RDT: adaptors + the condition's K/V
  double act = 0;       ///< pi0: 10 flow steps of the expert; RDT: 5 denoising steps
  double adapt = 0;     ///< RDT: the adaptors alone (part of `backbone`)
  double act_reference = 0;  ///< RDT: 5 denoising steps projecting the K/V in each one
  long allocations = 0;      ///< heap allocations inside bfa's part
  double total() const { return encode + heads + bfa + backbone + act; }
  /// RDT as its published inference code runs the backbone (K/V projected in every
  /// denoising step); the encoder, heads and bfa are the same work as in total().
  double total_reference() const { return encode + heads + bfa + adapt + act_reference; }
};

/// What bfa needs per configuration (β): the pruner, the selector of the scores mode,
/// and the K-row tensors the backbone reads, allocated once.
struct Pruning {
  double beta;
  std::unique_ptr<bfa::Pruner<float>> pruner;
  std::unique_ptr<bfa::Selector<float>> selector;
  bfa::BasicSelection<float> selection;
  torch::Tensor tokens;     // K x 1152, the encoder's dtype
  torch::Tensor positions;  // pi0: K + L position ids (int64)
  torch::Tensor pos_embed;  // RDT: K x 2048 position embeddings (module dtype)
  Index k = 0;
};

class Policy {
 public:
  Policy(std::string policy, const std::string& dir, bool bf16)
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
      suffix_positions_ =
          torch::arange(n_ + kPi0Lang, n_ + kPi0Lang + 1 + kPi0Actions, torch::kLong);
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

  /// RDT: the runtime's cache holds the previous frame's tokens (encoded at the last
  /// step); this primes it with the encoding of `previous_images_`.
  void reset_history() {
    if (policy_ != "rdt") return;
    c10::InferenceMode guard;
    buffer_.narrow(0, n_ / 2, n_ / 2).copy_(encode_raw(previous_images_));
  }

  const std::string& policy() const { return policy_; }
  const std::vector<long>& depths() const { return depths_; }
  Index num_tokens() const { return n_; }
  torch::ScalarType token_dtype() const { return bf16_ ? torch::kBFloat16 : module_dtype(); }
  torch::ScalarType module_dtype() const {
    if (policy_ == "rdt") return module_.attr("x_pos").toTensor().scalar_type();
    return module_.attr("projector").toModule().attr("weight").toTensor().scalar_type();
  }

  /// Configures bfa for one β: heads from the file, K from (N_v, α, β), K-row tensors.
  Pruning make_pruning(double beta) const {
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

  /// One control step; returns the actions.
  torch::Tensor step(Mode mode, Pruning& p, Times& t) {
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
      t.allocations = count_allocations([&] { prune(tokens, p); });
      t.bfa = lap.wall();
      c.bfa = lap.cpu();
    } else if (mode == Mode::scores) {
      lap.start();
      auto s = module_.run_method("score", tokens).toTuple();
      torch::Tensor intra = s->elements()[0].toTensor(), inter = s->elements()[1].toTensor();
      t.heads = lap.wall();
      c.heads = lap.cpu();
      lap.start();
      t.allocations = count_allocations([&] { select_and_gather(tokens, intra, inter, p); });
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
      const torch::Tensor img = cond->elements()[0].toTensor(),
                          lang = cond->elements()[1].toTensor();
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

  /// RDT: also run the backbone the way the published inference code does (the
  /// condition's K/V projected in every denoising step), timed as `act_reference`.
  bool kv_per_step = false;
  torch::Tensor last_actions_reference;
  /// The process CPU time of each component of the last step (the fields of Times).
  Times last_cpu;

  // For the check: what the step saw.
  torch::Tensor last_tokens;
  torch::Tensor images() const { return images_; }
  torch::Tensor lang() const { return lang_; }
  torch::Tensor state() const { return state_; }
  torch::Tensor noise() const { return noise_; }

 private:
  torch::Tensor encode_raw(const torch::Tensor& images) {
    return module_.run_method("encode", images, bf16_).toTensor().contiguous();
  }

  // pi0: the encoder output is the token matrix. RDT: the runtime keeps the previous
  // frame's tokens (encoded one step ago) and appends the current frame's.
  torch::Tensor encode_step() {
    if (policy_ == "pi0") return last_tokens = encode_raw(images_);
    const Index half = n_ / 2;
    buffer_.narrow(0, 0, half).copy_(buffer_.narrow(0, half, half));
    torch::Tensor cur = encode_raw(images_);
    buffer_.narrow(0, half, half).copy_(cur);
    // The next step's "previous frame" is this frame: keep the images as they are, the
    // buffer's second half now holds them.
    return last_tokens = buffer_;
  }

  template <class T>
  static bfa::TokenMap<T> view_of(const torch::Tensor& t) {
    return bfa::TokenMap<T>(reinterpret_cast<const T*>(t.data_ptr()), t.size(0), t.size(1),
                            t.stride(0));
  }
  template <class T>
  static bfa::MutableTokenMap<T> mutable_view_of(torch::Tensor& t) {
    return bfa::MutableTokenMap<T>(reinterpret_cast<T*>(t.data_ptr()), t.size(0), t.size(1),
                                   t.stride(0));
  }

  // bfa on LibTorch's memory: the tokens are read in place (at::BFloat16 and
  // Eigen::bfloat16 are the same 16 bits), the K kept rows land in p.tokens.
  template <class T>
  void prune_as(const torch::Tensor& tokens, Pruning& p) {
    if (policy_ == "pi0") {
      p.pruner->prune(view_of<T>(tokens), mutable_view_of<T>(p.tokens));
    } else if (image_pos_.scalar_type() == torch::kBFloat16) {
      p.pruner->prune(view_of<T>(tokens), mutable_view_of<T>(p.tokens),
                      {bfa::SideArray(view_of<Eigen::bfloat16>(image_pos_),
                                      mutable_view_of<Eigen::bfloat16>(p.pos_embed))});
    } else {
      p.pruner->prune(
          view_of<T>(tokens), mutable_view_of<T>(p.tokens),
          {bfa::SideArray(view_of<float>(image_pos_), mutable_view_of<float>(p.pos_embed))});
    }
  }

  void prune(const torch::Tensor& tokens, Pruning& p) {
    if (tokens.scalar_type() == torch::kBFloat16) {
      prune_as<Eigen::bfloat16>(tokens, p);
    } else {
      prune_as<float>(tokens, p);
    }
    write_positions(p, p.pruner->selection().kept);
  }

  // pi0's position ids of the kept image tokens are their original indices (language
  // tokens keep theirs, N + j, written once).
  void write_positions(Pruning& p, const std::vector<Index>& kept) const {
    if (policy_ != "pi0") return;
    std::int64_t* pos = p.positions.data_ptr<std::int64_t>();
    for (Index i = 0; i < p.k; ++i) pos[i] = kept[std::size_t(i)];
  }

  template <class T>
  void gather_as(const torch::Tensor& tokens, Pruning& p) {
    const std::vector<Index>& kept = p.selection.kept;
    bfa::gather_rows(view_of<T>(tokens), kept.data(), p.k, mutable_view_of<T>(p.tokens));
    if (policy_ == "rdt") {
      if (image_pos_.scalar_type() == torch::kBFloat16) {
        bfa::gather(bfa::SideArray(view_of<Eigen::bfloat16>(image_pos_),
                                   mutable_view_of<Eigen::bfloat16>(p.pos_embed)),
                    kept.data(), p.k, 0, 0);
      } else {
        bfa::gather(bfa::SideArray(view_of<float>(image_pos_), mutable_view_of<float>(p.pos_embed)),
                    kept.data(), p.k, 0, 0);
      }
    }
  }

  void select_and_gather(const torch::Tensor& tokens, const torch::Tensor& intra,
                         const torch::Tensor& inter, Pruning& p) {
    p.selector->select(intra.data_ptr<float>(), inter.data_ptr<float>(), p.selection);
    if (tokens.scalar_type() == torch::kBFloat16) {
      gather_as<Eigen::bfloat16>(tokens, p);
    } else {
      gather_as<float>(tokens, p);
    }
    write_positions(p, p.selection.kept);
  }

  std::string policy_;
  bool bf16_;
  torch::jit::script::Module module_;
  std::string heads_path_;
  std::vector<long> depths_;
  Index views_ = 0, grid_ = 0, n_ = 0;
  bfa::ViewLayout layout_;
  torch::Tensor images_, previous_images_, lang_, state_, noise_;
  torch::Tensor full_positions_, suffix_positions_, image_pos_, buffer_;
};

/// What a runtime does about its allocator before the first step. LibTorch's CPU
/// allocator is plain malloc/free; glibc serves a block above its mmap threshold (at
/// most 32 MiB, however it adapts) with a fresh mapping and unmaps it on free, so every
/// step faults in such temporaries page by page again: the full RDT step's [N, 4096]
/// K/V projections and attention scores are 36-72 MiB, the pruned step's stay below
/// the threshold. Serving every block from the heap (M_MMAP_MAX = 0) and never
/// returning freed memory to the system (M_TRIM_THRESHOLD) lets each step reuse the
/// last one's pages, as a caching allocator would. `--malloc default` leaves glibc's
/// settings (the measurement of the previous version).
void keep_freed_memory() {
  if (mallopt(M_MMAP_MAX, 0) != 1 ||
      mallopt(M_TRIM_THRESHOLD, std::numeric_limits<int>::max()) != 1)
    throw std::runtime_error("mallopt refused M_MMAP_MAX / M_TRIM_THRESHOLD");
}

// ------------------------------------------------------------------------------ options
struct Args {
  std::string cmd, policy = "pi0", dir, dir2, dump, out, png;
  std::string malloc = "keep";  ///< keep: freed memory stays in the heap (see main)
  bool bf16 = false;
  bool rdt_reference = true;  ///< RDT: also time the K/V-per-denoising-step backbone
  std::vector<int> threads{1};
  std::vector<double> betas{bfa::kDefaultBeta};
  std::vector<Mode> modes{Mode::full, Mode::pruned, Mode::scores};
  int reps = 3;
  int warmup = 1;
};

std::vector<double> parse_list(const std::string& s) {
  std::vector<double> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(std::stod(item));
  return v;
}

Args parse(int argc, char** argv) {
  Args a;
  if (argc < 2) throw std::invalid_argument("usage: policy_step check|bench|sweep [options]");
  a.cmd = argv[1];
  for (int i = 2; i < argc; ++i) {
    const std::string k = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument(k + " needs a value");
      return argv[++i];
    };
    if (k == "--policy")
      a.policy = value();
    else if (k == "--dir")
      a.dir = value();
    else if (k == "--dir2")
      a.dir2 = value();
    else if (k == "--dump")
      a.dump = value();
    else if (k == "--out")
      a.out = value();
    else if (k == "--png")
      a.png = value();
    else if (k == "--bf16")
      a.bf16 = true;
    else if (k == "--reps")
      a.reps = std::stoi(value());
    else if (k == "--warmup")
      a.warmup = std::stoi(value());
    else if (k == "--malloc") {
      a.malloc = value();
      if (a.malloc != "keep" && a.malloc != "default")
        throw std::invalid_argument("--malloc is '" + a.malloc + "' but must be keep or default");
    } else if (k == "--rdt-reference")
      a.rdt_reference = value() != "0";
    else if (k == "--modes") {
      a.modes.clear();
      std::stringstream ss(value());
      std::string m;
      while (std::getline(ss, m, ',')) {
        if (m == "full")
          a.modes.push_back(Mode::full);
        else if (m == "pruned")
          a.modes.push_back(Mode::pruned);
        else if (m == "scores")
          a.modes.push_back(Mode::scores);
        else
          throw std::invalid_argument("--modes has '" + m + "' but takes full, pruned, scores");
      }
      if (a.modes.empty() || a.modes.front() != Mode::full)
        throw std::invalid_argument("--modes must start with full (the ratios' reference)");
    } else if (k == "--betas")
      a.betas = parse_list(value());
    else if (k == "--threads") {
      a.threads.clear();
      for (double t : parse_list(value())) a.threads.push_back(int(t));
    } else {
      throw std::invalid_argument("unknown option " + k);
    }
  }
  if (a.dir.empty()) throw std::invalid_argument("--dir is required");
  return a;
}

// ------------------------------------------------------------------------------ check
void add_tensor(bfa::io::SafetensorsWriter& w, const std::string& name, const torch::Tensor& t) {
  torch::Tensor f = t.to(torch::kDouble).contiguous();
  std::vector<std::int64_t> shape(t.sizes().begin(), t.sizes().end());
  if (t.scalar_type() == torch::kFloat || t.scalar_type() == torch::kBFloat16) {
    torch::Tensor g = t.to(torch::kFloat).contiguous();
    w.add_matrix(name, g.data_ptr<float>(), shape, bfa::io::Dtype::F32);
  } else {
    w.add_matrix(name, f.data_ptr<double>(), shape, bfa::io::Dtype::F64);
  }
}

void add_indices(bfa::io::SafetensorsWriter& w, const std::string& name,
                 const std::vector<Index>& v) {
  std::vector<double> d(v.begin(), v.end());
  w.add_matrix(name, d.data(), {std::int64_t(d.size())}, bfa::io::Dtype::F64);
}

int run_check(const Args& a) {
  at::set_num_threads(a.threads.front());
  Policy policy(a.policy, a.dir, a.bf16);
  policy.kv_per_step = a.policy == "rdt";
  Pruning p = policy.make_pruning(a.betas.front());
  bfa::io::SafetensorsWriter w;
  Times t;
  torch::Tensor previous;
  torch::Tensor actions = policy.step(Mode::pruned, p, t);
  const torch::Tensor actions_reference = policy.last_actions_reference;
  if (a.policy == "rdt") previous = policy.last_tokens.narrow(0, 0, policy.num_tokens() / 2);
  const torch::Tensor tokens = policy.last_tokens.clone();
  const std::vector<Index> kept = p.pruner->selection().kept;
  std::cout << a.policy << ": pruned step K=" << p.k << " of N=" << policy.num_tokens()
            << ", bfa allocations " << t.allocations << "\n";
  if (a.policy == "rdt") add_tensor(w, "previous", previous);
  Times ts;
  policy.reset_history();  // every mode sees the same two frames
  torch::Tensor actions_scores = policy.step(Mode::scores, p, ts);
  Times tf;
  policy.reset_history();
  torch::Tensor actions_full = policy.step(Mode::full, p, tf);
  if (t.allocations > 0 || ts.allocations > 0) {
    std::cerr << "bfa allocated in the step: " << t.allocations << " / " << ts.allocations << "\n";
    return 1;
  }
  add_tensor(w, "images", policy.images());
  add_tensor(w, "lang", policy.lang());
  add_tensor(w, "state", policy.state());
  add_tensor(w, "noise", policy.noise());
  add_tensor(w, "tokens", tokens);
  add_tensor(w, "tokens_bf16", torch::tensor({a.bf16 ? 1.0 : 0.0}, torch::kDouble));
  add_tensor(w, "beta", torch::tensor({p.beta}, torch::kDouble));
  add_indices(w, "kept", kept);
  add_indices(w, "kept_scores", p.selection.kept);
  add_tensor(w, "actions", actions);
  add_tensor(w, "actions_scores", actions_scores);
  add_tensor(w, "actions_full", actions_full);
  if (a.policy == "rdt") add_tensor(w, "actions_reference", actions_reference);
  w.write(a.dump);
  std::cout << "wrote " << a.dump << "\n";
  return 0;
}

// ------------------------------------------------------------------------------ bench
double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// Median component times of many steps.
struct Summary {
  std::vector<double> encode, heads, bfa, backbone, act, adapt, act_reference, total;
  std::vector<double> total_reference;  ///< RDT: the step under the reference schedule
  long max_allocations = 0;
  void add(const Times& t) {
    total_reference.push_back(t.total_reference());
    adapt.push_back(t.adapt);
    act_reference.push_back(t.act_reference);
    encode.push_back(t.encode);
    heads.push_back(t.heads);
    bfa.push_back(t.bfa);
    backbone.push_back(t.backbone);
    act.push_back(t.act);
    total.push_back(t.total());
    max_allocations = std::max(max_allocations, t.allocations);
  }
  Times med() const {
    Times t;
    t.encode = median(encode);
    t.heads = median(heads);
    t.bfa = median(bfa);
    t.backbone = median(backbone);
    t.act = median(act);
    t.adapt = median(adapt);
    t.act_reference = median(act_reference);
    t.allocations = max_allocations;
    return t;
  }
};

/// t(full depth) = t(d1) + (L − d1) · (t(d2) − t(d1)) / (d2 − d1), per component.
Times compose(const Times& t1, const Times& t2, const std::vector<long>& d1,
              const std::vector<long>& d2, const std::vector<long>& full) {
  auto lin = [](double a, double b, long x1, long x2, long x) {
    return a + double(x - x1) * (b - a) / double(x2 - x1);
  };
  Times t = t1;
  t.encode = lin(t1.encode, t2.encode, d1[0], d2[0], full[0]);
  t.backbone = lin(t1.backbone, t2.backbone, d1[1], d2[1], full[1]);
  t.act = lin(t1.act, t2.act, d1[2], d2[2], full[2]);
  t.adapt = 0.5 * (t1.adapt + t2.adapt);  // the adaptors have no layers: same work at any depth
  t.act_reference = lin(t1.act_reference, t2.act_reference, d1[2], d2[2], full[2]);
  return t;
}

std::vector<long> full_depth(const std::string& policy) {
  return policy == "pi0" ? std::vector<long>{27, 18, 18} : std::vector<long>{27, 28, 28};
}

std::string depth_name(const std::vector<long>& d) {
  std::ostringstream s;
  s << d[0] << "/" << d[1] << "/" << d[2];
  return s.str();
}

std::string fmt(double x, int prec = 1) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(prec);
  s << x;
  return s.str();
}

/// The rows of one policy/depth/thread count: one per mode run (times[i] of modes[i],
/// modes[0] is full); with `reference`, RDT's K/V-per-denoising-step rows as well (the
/// backbone column is then the adaptors alone, the actions column the 5 steps that
/// project the K/V again).
void row(std::ostream& o, const std::string& what, int threads, const std::string& depth,
         const std::vector<Mode>& modes, const std::vector<Times>& times, bool reference) {
  for (int r = 0; r < (reference ? 2 : 1); ++r) {
    auto total = [&](const Times& t) { return r ? t.total_reference() : t.total(); };
    const double full = total(times[0]);
    for (std::size_t i = 0; i < modes.size(); ++i) {
      const Times& t = times[i];
      o << "| " << what << " | " << threads << " | " << depth << " | " << mode_name(modes[i])
        << (r ? ", K/V per denoising step" : "") << " | " << fmt(t.encode) << " | " << fmt(t.heads)
        << " | " << fmt(t.bfa, 2) << " | " << fmt(r ? t.adapt : t.backbone) << " | "
        << fmt(r ? t.act_reference : t.act) << " | **" << fmt(total(t)) << "** | ";
      if (modes[i] == Mode::full) {
        o << " | |\n";
        continue;
      }
      const bool bold = modes[i] == Mode::pruned;
      o << (bold ? "**" : "") << fmt(full / total(t), 2) << "x" << (bold ? "**" : "") << " | "
        << fmt(100.0 * t.bfa / total(t), 2) << "% |\n";
    }
  }
}

int run_bench(const Args& a) {
  std::vector<std::unique_ptr<Policy>> policies;
  policies.push_back(std::make_unique<Policy>(a.policy, a.dir, a.bf16));
  if (!a.dir2.empty()) policies.push_back(std::make_unique<Policy>(a.policy, a.dir2, a.bf16));
  std::vector<Pruning> prunings;
  const bool reference = a.policy == "rdt" && a.rdt_reference;
  for (auto& pol : policies) {
    prunings.push_back(pol->make_pruning(a.betas.front()));
    pol->kv_per_step = reference;
  }
  const std::vector<Mode>& modes = a.modes;
  // summaries[policy][threads][mode]
  std::map<std::tuple<std::size_t, int, int>, Summary> sums, cpu_sums;
  for (int rep = -a.warmup; rep < a.reps; ++rep) {  // rep < 0: warm-up, not recorded
    for (int th : a.threads) {
      at::set_num_threads(th);
      for (std::size_t i = 0; i < policies.size(); ++i) {
        for (Mode m : modes) {
          Times t;
          policies[i]->step(m, prunings[i], t);
          const Times& c = policies[i]->last_cpu;
          if (rep >= 0) {
            sums[{i, th, int(m)}].add(t);
            cpu_sums[{i, th, int(m)}].add(c);
          }
          std::cerr << "rep " << rep << " threads " << th << " depth "
                    << depth_name(policies[i]->depths()) << " " << mode_name(m) << ": "
                    << fmt(t.total()) << " ms (encode " << fmt(t.encode, 0) << ", backbone "
                    << fmt(t.backbone, 0) << ", act " << fmt(t.act, 0) << ", bfa " << fmt(t.bfa, 2)
                    << " ms, " << t.allocations << " allocations";
          if (reference)
            std::cerr << "; K/V per denoising step: " << fmt(t.total_reference()) << " ms, act "
                      << fmt(t.act_reference, 0);
          // CPU time against wall time: the share of the cores this step got.
          std::cerr << "; CPU " << fmt(c.total() + (reference ? c.act_reference : 0), 0)
                    << " ms)\n";
        }
      }
    }
  }
  std::ostringstream o;
  const Index k = prunings.front().k, n = policies.front()->num_tokens();
  o << "\n"
    << a.policy << ": N=" << n << " image tokens, K=" << k << " kept (beta "
    << prunings.front().beta << "), encoder output " << (a.bf16 ? "bf16" : "module dtype")
    << ", medians of " << a.reps << " interleaved steps after " << a.warmup
    << " warm-up round(s) (ms), malloc " << a.malloc
    << "; composed rows: per-layer cost = "
       "difference of the two depths, the encoder's median pooled over the modes\n\n";
  o << "| policy | threads | depth enc/backbone/expert | mode | encode | heads (TorchScript) | "
       "bfa | backbone prefix/condition | actions | step | full/this | bfa share |\n";
  o << "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  long allocs = 0;
  for (int th : a.threads) {
    std::vector<std::vector<Times>> meds, meds_cpu;
    for (std::size_t i = 0; i < policies.size(); ++i) {
      std::vector<Times> t;
      for (Mode m : modes) {
        t.push_back(sums[{i, th, int(m)}].med());
        allocs = std::max(allocs, t.back().allocations);
      }
      row(o, a.policy + " measured", th, depth_name(policies[i]->depths()), modes, t, reference);
      std::vector<Times> tc;
      for (Mode m : modes) tc.push_back(cpu_sums[{i, th, int(m)}].med());
      row(o, a.policy + " measured, CPU time", th, depth_name(policies[i]->depths()), modes, tc,
          reference);
      // The encoder does the same work in every mode: the composition uses the median
      // of all its samples, so that its noise (multiplied by the layer count) does not
      // masquerade as a difference between the modes.
      std::vector<double> enc, enc_cpu;
      for (Mode m : modes) {
        const auto& e = sums[{i, th, int(m)}].encode;
        enc.insert(enc.end(), e.begin(), e.end());
        const auto& ec = cpu_sums[{i, th, int(m)}].encode;
        enc_cpu.insert(enc_cpu.end(), ec.begin(), ec.end());
      }
      for (Times& x : t) x.encode = median(enc);
      for (Times& x : tc) x.encode = median(enc_cpu);
      meds.push_back(t);
      meds_cpu.push_back(tc);
    }
    if (policies.size() == 2) {
      const auto& d1 = policies[0]->depths();
      const auto& d2 = policies[1]->depths();
      const auto full = full_depth(a.policy);
      std::vector<Times> c, cc;
      for (std::size_t m = 0; m < modes.size(); ++m) {
        c.push_back(compose(meds[0][m], meds[1][m], d1, d2, full));
        cc.push_back(compose(meds_cpu[0][m], meds_cpu[1][m], d1, d2, full));
      }
      row(o, a.policy + " **composed**", th, depth_name(full) + " (composed)", modes, c, reference);
      row(o, a.policy + " **composed**, CPU time", th, depth_name(full) + " (composed)", modes, cc,
          reference);
    }
  }
  // Each round ran full, pruned, ... one after the other, so the ratio within a round
  // compares steps that met the same machine; its median over rounds is the number to read
  // on a machine whose load drifts between rounds.
  const auto pruned = std::find(modes.begin(), modes.end(), Mode::pruned);
  auto per_round = [&](std::map<std::tuple<std::size_t, int, int>, Summary>& by, const char* what) {
    if (pruned == modes.end()) return;
    o << "\nfull / pruned per round, " << what
      << " (each round: the modes one after the other)\n\n";
    o << "| threads | depth | round | full | pruned | full/pruned |"
      << (reference ? " full, K/V per denoising step | pruned, K/V per denoising step | "
                      "full/pruned, K/V per denoising step |"
                    : "")
      << "\n|---|---|---|---:|---:|---:|" << (reference ? "---:|---:|---:|" : "") << "\n";
    for (int th : a.threads) {
      for (std::size_t i = 0; i < policies.size(); ++i) {
        const Summary& f = by[{i, th, int(Mode::full)}];
        const Summary& q = by[{i, th, int(*pruned)}];
        std::vector<double> ratio, ratio_reference;
        for (std::size_t r = 0; r < f.total.size(); ++r) {
          ratio.push_back(f.total[r] / q.total[r]);
          ratio_reference.push_back(f.total_reference[r] / q.total_reference[r]);
          o << "| " << th << " | " << depth_name(policies[i]->depths()) << " | " << r << " | "
            << fmt(f.total[r]) << " | " << fmt(q.total[r]) << " | " << fmt(ratio.back(), 3)
            << "x |";
          if (reference)
            o << " " << fmt(f.total_reference[r]) << " | " << fmt(q.total_reference[r]) << " | "
              << fmt(ratio_reference.back(), 3) << "x |";
          o << "\n";
        }
        o << "| " << th << " | " << depth_name(policies[i]->depths()) << " | **median** | | | **"
          << fmt(median(ratio), 3) << "x** |";
        if (reference) o << " | | **" << fmt(median(ratio_reference), 3) << "x** |";
        o << "\n";
      }
    }
  };
  per_round(sums, "wall time (ms)");
  per_round(cpu_sums, "process CPU time (ms; with 1 thread, the time the step ran)");
  o << "\nheap allocations inside bfa's part of a step (max over steps): " << allocs << "\n";
  std::cout << o.str();
  if (!a.out.empty()) std::ofstream(a.out, std::ios::app) << o.str();
  return 0;
}

// ------------------------------------------------------------------------------ sweep
/// The paper's prune-ratio curve: step time (composed at full depth from two depths)
/// and the quality benchmark's recall for each β.
void draw_curve(const std::string& path, const std::string& title, const std::vector<double>& betas,
                const std::vector<double>& ms, const std::vector<double>& recall, double full_ms) {
  const int W = 760, H = 480, left = 80, right = 80, top = 50, bottom = 110;
  const double pw = W - left - right, ph = H - top - bottom;
  struct Colour {
    double r, g, b;
  };
  const Colour axis{0.24, 0.24, 0.24}, blue{0.12, 0.47, 0.71}, orange{0.90, 0.47, 0.08},
      grey{0.6, 0.6, 0.6}, rule{0.9, 0.9, 0.9};
  cairo_surface_t* surface = cairo_image_surface_create(CAIRO_FORMAT_RGB24, W, H);
  cairo_t* cr = cairo_create(surface);
  auto colour = [&](Colour c) { cairo_set_source_rgb(cr, c.r, c.g, c.b); };
  // Text anchored at (x, y): ax = 0 left, 0.5 centred, 1 right; y is the baseline.
  auto text = [&](double x, double y, const std::string& t, Colour c, double ax = 0) {
    cairo_text_extents_t e;
    cairo_text_extents(cr, t.c_str(), &e);
    colour(c);
    cairo_move_to(cr, x - ax * e.x_advance, y);
    cairo_show_text(cr, t.c_str());
  };
  colour({1, 1, 1});
  cairo_paint(cr);
  cairo_select_font_face(cr, "DejaVu Sans", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_font_size(cr, 13);
  const double tmax = std::max(full_ms, *std::max_element(ms.begin(), ms.end())) * 1.1;
  auto X = [&](double b) { return left + b / 0.8 * pw; };
  auto Yt = [&](double t) { return top + ph - t / tmax * ph; };
  auto Yr = [&](double r) { return top + ph - r * ph; };
  cairo_set_line_width(cr, 1);
  for (int i = 0; i <= 4; ++i) {  // rules and tick labels of both axes
    const double y = top + ph - ph * i / 4;
    colour(rule);
    cairo_move_to(cr, left, y + 0.5);
    cairo_line_to(cr, left + pw, y + 0.5);
    cairo_stroke(cr);
    text(left - 8, y + 4, fmt(tmax / 1000.0 * i / 4, 1) + " s", blue, 1);
    text(left + pw + 8, y + 4, fmt(i * 25.0, 0) + " %", orange);
  }
  for (double b : betas) text(X(b), top + ph + 18, fmt(b, 1), axis, 0.5);
  colour(axis);
  cairo_rectangle(cr, left + 0.5, top + 0.5, pw, ph);
  cairo_stroke(cr);
  const double dash[] = {5, 4};  // the unpruned step
  cairo_set_dash(cr, dash, 2, 0);
  colour(grey);
  cairo_move_to(cr, left, Yt(full_ms));
  cairo_line_to(cr, left + pw, Yt(full_ms));
  cairo_stroke(cr);
  cairo_set_dash(cr, nullptr, 0, 0);
  cairo_set_line_width(cr, 2.5);
  auto curve = [&](const std::vector<double>& v, auto&& Y, Colour c) {
    colour(c);
    for (std::size_t i = 0; i < betas.size(); ++i)
      (i == 0 ? cairo_move_to : cairo_line_to)(cr, X(betas[i]), Y(v[i]));
    cairo_stroke(cr);
    for (std::size_t i = 0; i < betas.size(); ++i) {
      cairo_arc(cr, X(betas[i]), Y(v[i]), 3.5, 0, 6.2832);
      cairo_fill(cr);
    }
  };
  curve(ms, Yt, blue);
  curve(recall, Yr, orange);
  cairo_set_font_size(cr, 15);
  text(left, 28, title, axis);
  cairo_set_font_size(cr, 13);
  text(left + pw / 2, top + ph + 38, "global drop ratio \xce\xb2", axis, 0.5);
  text(left, H - 44, "blue, left axis: step time (full depth, composed)", blue);
  text(left, H - 27, "orange, right axis: recall of task-relevant tokens", orange);
  text(left, H - 10, "grey dashes: the unpruned step", grey);
  cairo_destroy(cr);
  const cairo_status_t st = cairo_surface_write_to_png(surface, path.c_str());
  cairo_surface_destroy(surface);
  BFA_CHECK(st == CAIRO_STATUS_SUCCESS, "cannot write the curve to ", path, ": ",
            cairo_status_to_string(st));
}

int run_sweep(const Args& a) {
  BFA_CHECK(!a.dir2.empty(), "sweep needs --dir2 (a second depth to compose from)");
  Policy p1(a.policy, a.dir, a.bf16), p2(a.policy, a.dir2, a.bf16);
  std::vector<Pruning> r1, r2;
  for (double b : a.betas) {
    r1.push_back(p1.make_pruning(b));
    r2.push_back(p2.make_pruning(b));
  }
  at::set_num_threads(a.threads.front());
  std::vector<Summary> s1(a.betas.size()), s2(a.betas.size());
  Summary f1, f2;
  for (int rep = -a.warmup; rep < a.reps; ++rep) {
    for (std::size_t i = 0; i < a.betas.size(); ++i) {
      Times t;
      p1.step(Mode::pruned, r1[i], t);
      if (rep >= 0) s1[i].add(t);
      p2.step(Mode::pruned, r2[i], t);
      if (rep >= 0) s2[i].add(t);
      std::cerr << "rep " << rep << " beta " << a.betas[i] << " K=" << r1[i].k << "\n";
    }
    Times t;
    p1.step(Mode::full, r1[0], t);
    if (rep >= 0) f1.add(t);
    p2.step(Mode::full, r2[0], t);
    if (rep >= 0) f2.add(t);
  }
  const auto full = full_depth(a.policy);
  // The encoder's work is the same at every beta: one median over all its samples.
  auto pooled = [](const std::vector<Summary>& s, const Summary& f) {
    std::vector<double> e = f.encode;
    for (const Summary& x : s) e.insert(e.end(), x.encode.begin(), x.encode.end());
    return median(e);
  };
  const double e1 = pooled(s1, f1), e2 = pooled(s2, f2);
  auto composed = [&](Times t1, Times t2) {
    t1.encode = e1;
    t2.encode = e2;
    return compose(t1, t2, p1.depths(), p2.depths(), full);
  };
  const double full_ms = composed(f1.med(), f2.med()).total();
  std::vector<double> ms, recall;
  std::ostringstream o;
  o << "\n"
    << a.policy << " prune-ratio curve, " << a.threads.front() << " thread(s), " << a.reps
    << " round(s), step composed at full depth " << depth_name(full)
    << " (the encoder's median pooled over all steps)"
    << "; recall: the quality benchmark (bfa::run_quality, strategy bfapp) at the same beta\n\n";
  o << "| beta | K | step ms (composed) | speedup vs full | bfa ms | recall | camera share |\n";
  o << "|---|---|---|---|---|---|---|\n";
  for (std::size_t i = 0; i < a.betas.size(); ++i) {
    const Times c = composed(s1[i].med(), s2[i].med());
    bfa::QualityOptions q;
    q.selection.beta = a.betas[i];
    q.strategies = {"bfapp"};
    const bfa::QualityReport rep = bfa::run_quality(q);
    ms.push_back(c.total());
    recall.push_back(rep.rows.front().recall);
    o << "| " << fmt(a.betas[i], 1) << " | " << r1[i].k << " | " << fmt(c.total(), 0) << " | "
      << fmt(full_ms / c.total(), 2) << "x | " << fmt(c.bfa, 2) << " | "
      << fmt(rep.rows.front().recall, 3) << " | " << fmt(rep.rows.front().camera_share, 3)
      << " |\n";
  }
  o << "\nfull (unpruned) step, composed: " << fmt(full_ms, 0) << " ms\n";
  std::cout << o.str();
  if (!a.out.empty()) std::ofstream(a.out, std::ios::app) << o.str();
  if (!a.png.empty()) {
    draw_curve(a.png, a.policy + ": step time and recall vs the global drop ratio beta", a.betas,
               ms, recall, full_ms);
    std::cout << "wrote " << a.png << "\n";
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const Args a = parse(argc, argv);
    if (a.malloc == "keep") keep_freed_memory();
    // Plain interpretation of the graphs, as the Python reference runs them: no
    // profiling runs, no re-specialisation when K differs from N.
    torch::jit::setGraphExecutorOptimize(false);
    if (a.cmd == "check") return run_check(a);
    if (a.cmd == "bench") return run_bench(a);
    if (a.cmd == "sweep") return run_sweep(a);
    std::cerr << "unknown command " << a.cmd << " (check, bench or sweep)\n";
    return 2;
  } catch (const std::invalid_argument& e) {
    std::cerr << "policy_step: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "policy_step: " << e.what() << "\n";
    return 1;
  }
}
