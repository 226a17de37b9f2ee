#include "bfa/synthetic.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <random>

namespace bfa {
namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;

/// SplitMix64's finaliser: independent streams from one seed (layout, noise, signatures),
/// so that changing the episode length does not move the objects.
std::uint64_t mix(std::uint64_t seed, std::uint64_t stream) noexcept {
  std::uint64_t z = seed + 0x9e3779b97f4a7c15ULL * (stream + 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/// std::mt19937_64 with this file's own, fully specified mappings.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : engine_(seed) {}

  /// Uniform in [0, 1), 53 random bits.
  double uniform() noexcept { return double(engine_() >> 11) * 0x1.0p-53; }
  double uniform(double lo, double hi) noexcept { return lo + (hi - lo) * uniform(); }

  /// Uniform integer in [0, n), n ≥ 1, by rejection (unbiased).
  Index below(Index n) noexcept {
    const std::uint64_t bound = std::uint64_t(n);
    const std::uint64_t threshold = (std::uint64_t(0) - bound) % bound;
    for (;;) {
      const std::uint64_t r = engine_();
      if (r >= threshold) return Index(r % bound);
    }
  }

  /// Standard normal by Box–Muller; the second value of each pair is kept for the next
  /// call.
  double normal() noexcept {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    const double u1 = double((engine_() >> 11) + 1) * 0x1.0p-53;  // (0, 1]: log is finite
    const double u2 = uniform();
    const double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(kTwoPi * u2);
    has_spare_ = true;
    return r * std::cos(kTwoPi * u2);
  }

 private:
  std::mt19937_64 engine_;
  double spare_ = 0.0;
  bool has_spare_ = false;
};

struct Vec2 {
  double x = 0, y = 0;
};

Vec2 lerp(Vec2 a, Vec2 b, double t) noexcept {
  return {a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t};
}

double smoothstep(double u) noexcept {
  return u * u * (3.0 - 2.0 * u);
}

/// Height of the gripper while it carries its object (0 = grasp height, 1 = rest).
constexpr double kLift = 0.2;

/// Phases in the order an arm goes through them.
constexpr std::array<Phase, 4> kActive = {Phase::approaching, Phase::starting_operation,
                                          Phase::moving_with_object, Phase::retracting};

/// One arm's task: where it rests, where its target is picked and placed, and when.
struct ArmPlan {
  Vec2 home, pick, place;
  Index start = 0;                ///< first frame of approaching
  std::array<Index, 4> len = {};  ///< frames per active phase, each ≥ 1
  Index active() const noexcept { return len[0] + len[1] + len[2] + len[3]; }
};

/// Where an arm and its target are in one frame.
struct ArmState {
  Phase phase = Phase::idle;
  Vec2 gripper;
  double height = 1.0;   ///< 0 at the object, 1 at rest
  double closure = 0.0;  ///< the fingers: 0 open, 1 shut
  Vec2 target;
};

/// Share of starting-operation the fingers take to shut, and of retracting to open again.
constexpr double kFingerTravel = 1.0 / 3.0;

ArmState state_at(const ArmPlan& p, Index f) noexcept {
  ArmState s;
  s.gripper = p.home;
  s.target = p.pick;
  Index t = f - p.start;
  if (t < 0) return s;
  if (t >= p.active()) {
    s.target = p.place;
    return s;
  }
  std::size_t k = 0;
  while (t >= p.len[k]) t -= p.len[k++];
  const double progress = double(t + 1) / double(p.len[k]);
  const double u = smoothstep(progress);
  const double travel = std::min(1.0, progress / kFingerTravel);
  s.phase = kActive[k];
  switch (s.phase) {
    case Phase::approaching:
      s.gripper = lerp(p.home, p.pick, u);
      s.height = 1.0 - u;
      break;
    case Phase::starting_operation:
      s.gripper = p.pick;
      s.height = 0.0;
      s.closure = travel;  // the gripper is commanded shut as the phase begins
      break;
    case Phase::moving_with_object:
      s.gripper = lerp(p.pick, p.place, u);
      s.height = kLift;
      s.closure = 1.0;
      s.target = s.gripper;
      break;
    default:  // retracting
      s.gripper = lerp(p.place, p.home, u);
      s.height = kLift + (1.0 - kLift) * u;
      s.closure = 1.0 - travel;  // released at the place, opening as the arm rises
      s.target = p.place;
      break;
  }
  return s;
}

/// Table units → pixels of one camera: pixel = ((x − x0)·scale, (y − y0)·scale).
struct Camera {
  double x0 = 0, y0 = 0, sx = 1, sy = 1;
  double width = 0, height = 0;  ///< image size in pixels
};

/// The square of side `side` centred at c, in the camera's pixels, clipped to its image;
/// Box{} when nothing of it is in view.
Box project(const Camera& cam, Vec2 c, double side) noexcept {
  Box b;
  b.x0 = std::max(0.0, (c.x - side / 2 - cam.x0) * cam.sx);
  b.x1 = std::min(cam.width, (c.x + side / 2 - cam.x0) * cam.sx);
  b.y0 = std::max(0.0, (c.y - side / 2 - cam.y0) * cam.sy);
  b.y1 = std::min(cam.height, (c.y + side / 2 - cam.y0) * cam.sy);
  return b.empty() ? Box{} : b;
}

/// Fraction of patch (r, c) that the boxes cover (summed, at most 1).
double coverage(const std::vector<Box>& boxes, Index r, Index c, double p) noexcept {
  double area = 0.0;
  for (const Box& b : boxes) {
    const double w = std::min(b.x1, double(c + 1) * p) - std::max(b.x0, double(c) * p);
    const double h = std::min(b.y1, double(r + 1) * p) - std::max(b.y0, double(r) * p);
    if (w > 0 && h > 0) area += w * h;
  }
  return std::min(1.0, area / (p * p));
}

bool squares_apart(Vec2 a, Vec2 b, double side, double margin) noexcept {
  return std::abs(a.x - b.x) >= side + margin || std::abs(a.y - b.y) >= side + margin;
}

void check_positive(double x, const char* what) {
  BFA_CHECK(std::isfinite(x) && x > 0.0, "SceneOptions::", what, "=", x, " must be finite and > 0");
}
void check_nonnegative(double x, const char* what) {
  BFA_CHECK(std::isfinite(x) && x >= 0.0, "SceneOptions::", what, "=", x,
            " must be finite and >= 0");
}

}  // namespace

void SceneOptions::validate() const {
  BFA_CHECK(num_arms == 1 || num_arms == 2, "SceneOptions::num_arms=", num_arms,
            " but must be 1 or 2");
  for (const Grid* g : {&head_grid, &wrist_grid})
    BFA_CHECK(g->rows >= 1 && g->cols >= 1, "SceneOptions: a grid is ", g->rows, "x", g->cols,
              " but both sides must be >= 1");
  BFA_CHECK(patch_px >= 1, "SceneOptions::patch_px=", patch_px, " must be >= 1");
  const Index side = std::max({head_grid.rows, head_grid.cols, wrist_grid.rows, wrist_grid.cols});
  BFA_CHECK(side <= kMaxPixelExtent / patch_px, "SceneOptions: a grid side of ", side,
            " patches of ", patch_px, " px exceeds ", kMaxPixelExtent, " px");
  BFA_CHECK(token_dim >= 1, "SceneOptions::token_dim=", token_dim, " must be >= 1");
  check_nonnegative(noise, "noise");
  check_nonnegative(signature, "signature");
  check_nonnegative(background, "background");
  BFA_CHECK(num_distractors >= 0 && num_distractors <= 64,
            "SceneOptions::num_distractors=", num_distractors, " is outside [0, 64]");
  BFA_CHECK(num_frames >= 8 && num_frames <= 1000000, "SceneOptions::num_frames=", num_frames,
            " is outside [8, 1000000]");
  check_positive(object_size, "object_size");
  check_positive(gripper_size, "gripper_size");
  BFA_CHECK(object_size <= 0.25, "SceneOptions::object_size=", object_size, " must be <= 0.25");
  BFA_CHECK(gripper_size <= 0.25, "SceneOptions::gripper_size=", gripper_size, " must be <= 0.25");
  check_positive(wrist_fov_near, "wrist_fov_near");
  check_positive(wrist_fov_far, "wrist_fov_far");
  BFA_CHECK(wrist_fov_near <= wrist_fov_far, "SceneOptions::wrist_fov_near=", wrist_fov_near,
            " exceeds wrist_fov_far=", wrist_fov_far);
}

SceneSignatures make_signatures(const SceneOptions& options) {
  options.validate();
  const Index D = options.token_dim, V = 1 + options.num_arms, count = 3 + V;
  Rng rng(mix(options.signature_seed, 3));
  std::vector<Eigen::VectorXd> dirs;
  for (Index k = 0; k < count; ++k) {
    Eigen::VectorXd x(D);
    for (Index d = 0; d < D; ++d) x[d] = rng.normal();
    // Gram–Schmidt against the earlier directions while there is room for orthogonality.
    if (k < D)
      for (const Eigen::VectorXd& e : dirs) x -= x.dot(e) * e;
    const double n = x.norm();
    if (n > 1e-12) x /= n;
    dirs.push_back(std::move(x));
  }
  SceneSignatures s;
  s.gripper = dirs[0].cast<float>();
  s.target = dirs[1].cast<float>();
  s.distractor = dirs[2].cast<float>();
  s.background.resize(V, D);
  for (Index v = 0; v < V; ++v) s.background.row(v) = dirs[std::size_t(3 + v)].cast<float>();
  return s;
}

Episode make_episode(const SceneOptions& options, std::uint64_t seed) {
  options.validate();
  const Index A = options.num_arms, V = 1 + A, F = options.num_frames, D = options.token_dim;
  const double p = double(options.patch_px), obj = options.object_size;

  Episode ep;
  ep.options = options;
  ep.seed = seed;
  std::vector<Grid> grids{options.head_grid};
  for (Index a = 0; a < A; ++a) grids.push_back(options.wrist_grid);
  ep.layout = ViewLayout(grids);
  ep.roles.num_views = V;
  ep.roles.head = 0;
  for (Index a = 0; a < A; ++a) ep.roles.wrist.push_back(1 + a);
  ep.patch = PatchSize{options.patch_px, options.patch_px};
  ep.signatures = make_signatures(options);

  // ---- the scene: homes, targets, distractors, schedules (layout stream) ----
  Rng layout_rng(mix(seed, 1));
  std::vector<ArmPlan> plans(static_cast<std::size_t>(A));
  for (Index a = 0; a < A; ++a) {
    ArmPlan& plan = plans[std::size_t(a)];
    // One arm works the whole table; two arms split it into left and right halves.
    const double lo = A == 1 ? 0.1 : (a == 0 ? 0.1 : 0.55);
    const double hi = A == 1 ? 0.9 : (a == 0 ? 0.45 : 0.9);
    plan.home = {A == 1 ? 0.5 : (a == 0 ? 0.2 : 0.8), 0.95};
    auto draw = [&] {
      return Vec2{layout_rng.uniform(lo + obj / 2, hi - obj / 2),
                  layout_rng.uniform(0.15 + obj / 2, 0.6 - obj / 2)};
    };
    plan.pick = draw();
    plan.place = draw();
    for (int tries = 0; tries < 100 && !squares_apart(plan.pick, plan.place, obj, obj / 2); ++tries)
      plan.place = draw();
    const Index active =
        std::clamp<Index>(Index(std::lround(double(F) * layout_rng.uniform(0.65, 0.85))), 4, F);
    plan.start = layout_rng.below(F - active + 1);
    const std::array<double, 4> base = {3.0, 1.5, 3.0, 2.5};
    std::array<double, 4> w{};
    double total = 0.0;
    for (std::size_t k = 0; k < 4; ++k) total += (w[k] = base[k] * layout_rng.uniform(0.75, 1.25));
    Index used = 0;
    for (std::size_t k = 0; k < 3; ++k) {
      plan.len[k] = 1 + Index(std::floor(double(active - 4) * w[k] / total));
      used += plan.len[k];
    }
    plan.len[3] = active - used;
  }
  std::vector<Vec2> distractors;
  for (Index i = 0; i < options.num_distractors; ++i) {
    Vec2 c;
    for (int tries = 0; tries < 200; ++tries) {
      c = {layout_rng.uniform(0.05 + obj / 2, 0.95 - obj / 2),
           layout_rng.uniform(0.1 + obj / 2, 0.75 - obj / 2)};
      bool ok = true;
      for (const ArmPlan& plan : plans)
        ok = ok && squares_apart(c, plan.pick, obj, obj / 4) &&
             squares_apart(c, plan.place, obj, obj / 4);
      for (const Vec2& d : distractors) ok = ok && squares_apart(c, d, obj, obj / 4);
      if (ok) break;
    }
    distractors.push_back(c);
  }

  // ---- frames (noise stream) ----
  Rng noise_rng(mix(seed, 2));
  const Grid hg = options.head_grid, wg = options.wrist_grid;
  Camera head;
  head.width = double(hg.cols) * p;
  head.height = double(hg.rows) * p;
  head.sx = head.width;
  head.sy = head.height;
  const double wrist_w = double(wg.cols) * p, wrist_h = double(wg.rows) * p;
  // The gripper's fingers at the bottom centre of its wrist image, whatever the height:
  // open, only their roots are in view (the lowest tenth of the image); shut, they reach
  // three tenths up the image, as far as the middle of a held object.
  auto fingers = [&](double closure) {
    return Box{0.3 * wrist_w, (0.9 - 0.2 * closure) * wrist_h, 0.7 * wrist_w, wrist_h};
  };

  ep.frames.resize(std::size_t(F));
  std::vector<ArmState> states(static_cast<std::size_t>(A));
  std::vector<Box> labelled;
  for (Index f = 0; f < F; ++f) {
    Frame& fr = ep.frames[std::size_t(f)];
    fr.phases.resize(std::size_t(A));
    for (Index a = 0; a < A; ++a) {
      states[std::size_t(a)] = state_at(plans[std::size_t(a)], f);
      fr.phases[std::size_t(a)] = states[std::size_t(a)].phase;
    }
    fr.boxes.resize(std::size_t(V));
    for (Index v = 0; v < V; ++v) {
      ViewBoxes& vb = fr.boxes[std::size_t(v)];
      Camera cam = head, held = head;
      if (v > 0) {
        const ArmState& s = states[std::size_t(v - 1)];
        // The camera over the table (at the arm's height) and the same camera's view of
        // the plane of the fingers (as at grasp height, whatever the arm's height).
        auto wrist_camera = [&](double fov) {
          Camera c;
          c.width = wrist_w;
          c.height = wrist_h;
          c.sx = c.sy = wrist_w / fov;
          c.x0 = s.gripper.x - fov / 2;
          c.y0 = s.gripper.y - 0.75 * fov * wrist_h / wrist_w;
          return c;
        };
        cam = wrist_camera(options.wrist_fov_near +
                           (options.wrist_fov_far - options.wrist_fov_near) * s.height);
        held = wrist_camera(options.wrist_fov_near);
      }
      for (Index a = 0; a < A; ++a) {
        const ArmState& s = states[std::size_t(a)];
        if (v == 0)
          vb.grippers.push_back(project(cam, s.gripper, options.gripper_size));
        else
          vb.grippers.push_back(v == 1 + a ? fingers(s.closure) : Box{});
        // An object in the gripper is at the fingers' distance from the wrist camera, not
        // on the table below it: its own wrist camera sees it as at the grasp, whatever the
        // arm's height (the window of table width wrist_fov_near around the gripper).
        if (v == 1 + a && s.phase == Phase::moving_with_object)
          vb.targets.push_back(project(held, s.target, obj));
        else
          vb.targets.push_back(project(cam, s.target, obj));
      }
      for (const Vec2& d : distractors) vb.distractors.push_back(project(cam, d, obj));
    }

    // Ground truth through annotate.hpp (docs/annotation.md).
    fr.patch_labels.assign(std::size_t(ep.layout.num_tokens()), 0.0f);
    for (Index v = 0; v < V; ++v) {
      const ViewBoxes& vb = fr.boxes[std::size_t(v)];
      labelled.assign(vb.grippers.begin(), vb.grippers.end());
      labelled.insert(labelled.end(), vb.targets.begin(), vb.targets.end());
      Eigen::Map<VectorX<float>> out(fr.patch_labels.data() + ep.layout.offset(v),
                                     ep.layout.view_size(v));
      patch_labels_from_boxes(labelled, ep.layout.grid(v), ep.patch, ImageResize(), out);
    }
    const VectorX<float> vl = view_labels_from_phases(ep.roles, fr.phases);
    fr.view_labels.assign(vl.data(), vl.data() + vl.size());

    // Tokens: background + signatures weighted by coverage + noise, channel by channel.
    fr.tokens.resize(ep.layout.num_tokens(), D);
    for (Index v = 0; v < V; ++v) {
      const ViewBoxes& vb = fr.boxes[std::size_t(v)];
      const Grid g = ep.layout.grid(v);
      for (Index r = 0; r < g.rows; ++r)
        for (Index c = 0; c < g.cols; ++c) {
          const double cg = options.signature * coverage(vb.grippers, r, c, p);
          const double ct = options.signature * coverage(vb.targets, r, c, p);
          const double cd = options.signature * coverage(vb.distractors, r, c, p);
          float* row = fr.tokens.row(ep.layout.global(v, r, c)).data();
          for (Index d = 0; d < D; ++d)
            row[d] = float(
                options.background * double(ep.signatures.background(v, d)) +
                cg * double(ep.signatures.gripper[d]) + ct * double(ep.signatures.target[d]) +
                cd * double(ep.signatures.distractor[d]) + options.noise * noise_rng.normal());
        }
    }
  }
  return ep;
}

}  // namespace bfa
