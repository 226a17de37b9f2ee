// Synthetic episodes: determinism, the phase sequence, ground truth recomputed from the
// boxes with explicit loops, the wrist label following its arm, and a signature that a
// linear head can learn but a "not background" detector cannot.

#include "bfa/synthetic.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

namespace bfa {
namespace {

SceneOptions small_scene() {
  SceneOptions o;
  o.head_grid = {8, 10};
  o.wrist_grid = {6, 6};
  o.token_dim = 24;
  o.num_frames = 40;
  return o;
}

bool same_boxes(const std::vector<Box>& a, const std::vector<Box>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (a[i] != b[i]) return false;
  return true;
}

bool same_episode(const Episode& a, const Episode& b) {
  if (!(a.layout == b.layout) || a.frames.size() != b.frames.size()) return false;
  for (std::size_t f = 0; f < a.frames.size(); ++f) {
    const Frame &x = a.frames[f], &y = b.frames[f];
    if (x.tokens != y.tokens || x.patch_labels != y.patch_labels ||
        x.view_labels != y.view_labels || x.phases != y.phases)
      return false;
    for (std::size_t v = 0; v < x.boxes.size(); ++v)
      if (!same_boxes(x.boxes[v].grippers, y.boxes[v].grippers) ||
          !same_boxes(x.boxes[v].targets, y.boxes[v].targets) ||
          !same_boxes(x.boxes[v].distractors, y.boxes[v].distractors))
        return false;
  }
  return true;
}

double area(const Box& b) {
  return b.empty() ? 0.0 : (b.x1 - b.x0) * (b.y1 - b.y0);
}

TEST(Synthetic, SameSeedSameEpisodeOtherSeedOtherEpisode) {
  const SceneOptions o = small_scene();
  const Episode a = make_episode(o, 7), b = make_episode(o, 7), c = make_episode(o, 8);
  EXPECT_TRUE(same_episode(a, b));
  EXPECT_FALSE(same_episode(a, c));
  EXPECT_NE(a.frames[0].tokens, c.frames[0].tokens);
  // The class directions belong to the signature seed, not to the episode.
  EXPECT_EQ(a.signatures.target, c.signatures.target);
  SceneOptions other = o;
  other.signature_seed = 1;
  EXPECT_NE(make_signatures(other).target, a.signatures.target);
}

TEST(Synthetic, ShapesFollowTheOptions) {
  for (Index arms : {1, 2}) {
    SceneOptions o = small_scene();
    o.num_arms = arms;
    const Episode e = make_episode(o, 3);
    ASSERT_EQ(e.num_views(), 1 + arms);
    EXPECT_EQ(e.num_arms(), arms);
    EXPECT_EQ(e.layout.grid(0), o.head_grid);
    for (Index v = 1; v < e.num_views(); ++v) EXPECT_EQ(e.layout.grid(v), o.wrist_grid);
    EXPECT_EQ(e.roles.head, 0);
    ASSERT_EQ(e.num_frames(), o.num_frames);
    for (const Frame& f : e.frames) {
      EXPECT_EQ(f.tokens.rows(), e.layout.num_tokens());
      EXPECT_EQ(f.tokens.cols(), o.token_dim);
      EXPECT_TRUE(f.tokens.allFinite());
      EXPECT_EQ(Index(f.patch_labels.size()), e.layout.num_tokens());
      EXPECT_EQ(Index(f.view_labels.size()), e.num_views());
      EXPECT_EQ(Index(f.phases.size()), arms);
      ASSERT_EQ(Index(f.boxes.size()), e.num_views());
      for (const ViewBoxes& vb : f.boxes) {
        EXPECT_EQ(Index(vb.grippers.size()), arms);
        EXPECT_EQ(Index(vb.targets.size()), arms);
        EXPECT_EQ(Index(vb.distractors.size()), o.num_distractors);
      }
    }
  }
}

TEST(Synthetic, ArmsGoThroughThePhasesInOrder) {
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    SceneOptions o = small_scene();
    o.num_frames = 8 + Index(seed * 7);
    const Episode e = make_episode(o, seed);
    for (Index a = 0; a < e.num_arms(); ++a) {
      // Runs of equal phases: optional idle, the four active phases, optional idle.
      std::vector<Phase> runs;
      for (const Frame& f : e.frames)
        if (runs.empty() || runs.back() != f.phases[std::size_t(a)])
          runs.push_back(f.phases[std::size_t(a)]);
      if (runs.front() == Phase::idle) runs.erase(runs.begin());
      if (runs.back() == Phase::idle) runs.pop_back();
      EXPECT_EQ(runs, (std::vector<Phase>{Phase::approaching, Phase::starting_operation,
                                          Phase::moving_with_object, Phase::retracting}))
          << "seed " << seed << " arm " << a;
    }
  }
}

TEST(Synthetic, PatchLabelsAreTheGripperAndTargetBoxesRecomputed) {
  const Episode e = make_episode(small_scene(), 11);
  const double p = double(e.patch.width);
  Index ones = 0;
  for (const Frame& f : e.frames)
    for (Index v = 0; v < e.num_views(); ++v) {
      const Grid g = e.layout.grid(v);
      std::vector<Box> boxes = f.boxes[std::size_t(v)].grippers;
      for (const Box& b : f.boxes[std::size_t(v)].targets) boxes.push_back(b);
      for (Index r = 0; r < g.rows; ++r)
        for (Index c = 0; c < g.cols; ++c) {
          bool hit = false;
          for (const Box& b : boxes)
            hit = hit || (std::min(b.x1, (c + 1) * p) > std::max(b.x0, c * p) &&
                          std::min(b.y1, (r + 1) * p) > std::max(b.y0, r * p));
          const float label = f.patch_labels[std::size_t(e.layout.global(v, r, c))];
          EXPECT_EQ(label, hit ? 1.0f : 0.0f) << "view " << v << " (" << r << ", " << c << ")";
          ones += hit;
        }
      // Boxes lie inside the image.
      for (const Box& b : boxes)
        if (!b.empty()) {
          EXPECT_GE(b.x0, 0.0);
          EXPECT_GE(b.y0, 0.0);
          EXPECT_LE(b.x1, g.cols * p);
          EXPECT_LE(b.y1, g.rows * p);
        }
    }
  EXPECT_GT(ones, 0);
}

TEST(Synthetic, WristLabelFollowsItsArmAndTheHeadIsAlwaysOne) {
  for (std::uint64_t seed = 0; seed < 10; ++seed) {
    const Episode e = make_episode(small_scene(), seed);
    Index interacting = 0;
    for (const Frame& f : e.frames) {
      EXPECT_EQ(f.view_labels[0], 1.0f);
      for (Index a = 0; a < e.num_arms(); ++a) {
        const Phase ph = f.phases[std::size_t(a)];
        const bool on = ph == Phase::starting_operation || ph == Phase::moving_with_object;
        EXPECT_EQ(f.view_labels[std::size_t(1 + a)], on ? 1.0f : 0.0f);
        interacting += on;
        // In the head view the gripper meets its object exactly while it holds it, and
        // never while it rests.
        const ViewBoxes& head = f.boxes[0];
        const bool meet = overlaps(head.grippers[std::size_t(a)], head.targets[std::size_t(a)]);
        if (on) {
          EXPECT_TRUE(meet);
        }
        if (ph == Phase::idle) {
          EXPECT_FALSE(meet);
        }
      }
    }
    EXPECT_GT(interacting, 0);
  }
}

TEST(Synthetic, TheTargetLooksLargeInTheWristCameraWhileItsArmWorks) {
  double near_area = 0, far_area = 0;
  Index near_n = 0, far_n = 0;
  for (std::uint64_t seed = 0; seed < 10; ++seed) {
    const Episode e = make_episode(small_scene(), seed);
    for (const Frame& f : e.frames)
      for (Index a = 0; a < e.num_arms(); ++a) {
        const double s = area(f.boxes[std::size_t(1 + a)].targets[std::size_t(a)]);
        if (interacts(f.phases[std::size_t(a)]))
          near_area += s, ++near_n;
        else if (f.phases[std::size_t(a)] == Phase::idle)
          far_area += s, ++far_n;
        // A wrist camera shows its own fingers and no other gripper.
        for (Index b = 0; b < e.num_arms(); ++b)
          EXPECT_EQ(f.boxes[std::size_t(1 + a)].grippers[std::size_t(b)].empty(), a != b);
      }
  }
  ASSERT_GT(near_n, 0);
  ASSERT_GT(far_n, 0);
  EXPECT_GT(near_area / double(near_n), 3.0 * far_area / double(far_n));
}

// The carried object is in the fingers: its own wrist camera sees it as at the grasp
// (the box of starting-operation), whatever the arm's height, while the head camera still
// sees it move.
TEST(Synthetic, ACarriedObjectLooksAsAtTheGraspInItsWristCamera) {
  Index carried = 0;
  for (std::uint64_t seed = 0; seed < 5; ++seed) {
    const Episode e = make_episode(small_scene(), seed);
    for (Index a = 0; a < e.num_arms(); ++a) {
      const std::size_t arm = std::size_t(a), cam = std::size_t(1 + a);
      Box grasp;
      for (const Frame& f : e.frames)
        if (f.phases[arm] == Phase::starting_operation) grasp = f.boxes[cam].targets[arm];
      ASSERT_FALSE(grasp.empty());
      // Half the image wide with the defaults (object 0.1 in a window of 0.2), centred.
      const double w = double(small_scene().wrist_grid.cols * small_scene().patch_px);
      EXPECT_NEAR(grasp.x1 - grasp.x0, 0.5 * w, 1e-9);
      EXPECT_NEAR(grasp.x0 + grasp.x1, w, 1e-9);
      for (const Frame& f : e.frames)
        if (f.phases[arm] == Phase::moving_with_object) {
          const Box& b = f.boxes[cam].targets[arm];
          EXPECT_NEAR(b.x0, grasp.x0, 1e-9);
          EXPECT_NEAR(b.x1, grasp.x1, 1e-9);
          EXPECT_NEAR(b.y0, grasp.y0, 1e-9);
          EXPECT_NEAR(b.y1, grasp.y1, 1e-9);
          ++carried;
        }
    }
  }
  EXPECT_GT(carried, 0);
}

// A wrist camera sees its own fingers shut at the grasp (docs/synthetic.md): open (the
// lowest tenth of the image) while idle and approaching, shutting over the first third of
// starting-operation, shut (three tenths) while carrying, opening again while retracting.
TEST(Synthetic, TheFingersShutAtTheGraspInTheirWristCamera) {
  const SceneOptions o = small_scene();
  const double w = double(o.wrist_grid.cols * o.patch_px),
               h = double(o.wrist_grid.rows * o.patch_px);
  Index shutting = 0;
  for (std::uint64_t seed = 0; seed < 5; ++seed) {
    const Episode e = make_episode(o, seed);
    for (Index a = 0; a < e.num_arms(); ++a) {
      const std::size_t arm = std::size_t(a), cam = std::size_t(1 + a);
      double before = -1;  // the previous frame's finger reach, as a share of the height
      Phase previous = Phase::idle;
      for (const Frame& f : e.frames) {
        const Box& b = f.boxes[cam].grippers[arm];
        ASSERT_FALSE(b.empty());
        EXPECT_NEAR(b.x0, 0.3 * w, 1e-9);
        EXPECT_NEAR(b.x1, 0.7 * w, 1e-9);
        EXPECT_NEAR(b.y1, h, 1e-9);
        const double reach = (b.y1 - b.y0) / h;
        const Phase ph = f.phases[arm];
        SCOPED_TRACE("seed " + std::to_string(seed) + " arm " + std::to_string(a));
        if (ph == Phase::idle || ph == Phase::approaching) {
          EXPECT_NEAR(reach, 0.1, 1e-9);
        }
        if (ph == Phase::moving_with_object) {
          EXPECT_NEAR(reach, 0.3, 1e-9);
        }
        if (ph == Phase::moving_with_object && previous == Phase::starting_operation) {
          EXPECT_NEAR(before, 0.3, 1e-9);  // shut by the end of the grasp
        }
        if (ph == Phase::idle && previous == Phase::retracting) {
          EXPECT_NEAR(before, 0.1, 1e-9);  // open again by the end of the retreat
        }
        if (ph == Phase::starting_operation) {
          EXPECT_GT(reach, 0.1 + 1e-9);  // already shutting in the phase's first frame
          if (previous == Phase::starting_operation) {
            EXPECT_GE(reach, before);
          }
          ++shutting;
        }
        if (ph == Phase::retracting && previous == Phase::retracting) {
          EXPECT_LE(reach, before);
        }
        before = reach;
        previous = ph;
      }
    }
  }
  EXPECT_GT(shutting, 0);
}

TEST(Synthetic, TheSignatureIsLearnableAndDistractorsAreNotBackground) {
  SceneOptions o;  // defaults: 3 views of 16x16, D = 64
  o.num_frames = 20;
  const Episode e = make_episode(o, 2026);
  const VectorX<float> u = (e.signatures.gripper + e.signatures.target).normalized();
  double lab = 0, bg = 0, dis = 0, lab_dev = 0, dis_dev = 0;
  Index n_lab = 0, n_bg = 0, n_dis = 0;
  const double p = double(e.patch.width);
  for (const Frame& f : e.frames)
    for (Index v = 0; v < e.num_views(); ++v) {
      const Grid g = e.layout.grid(v);
      for (Index r = 0; r < g.rows; ++r)
        for (Index c = 0; c < g.cols; ++c) {
          const Index n = e.layout.global(v, r, c);
          const VectorX<float> t = f.tokens.row(n).transpose();
          const double proj = double(t.dot(u));
          // Distance from the view's background level: what a "not background" detector
          // would threshold.
          const double dev =
              double((t - float(o.background) * e.signatures.background.row(v).transpose()).norm());
          bool in_distractor = false;
          for (const Box& b : f.boxes[std::size_t(v)].distractors)
            in_distractor =
                in_distractor || (std::min(b.x1, (c + 1) * p) - std::max(b.x0, c * p) >= p / 2 &&
                                  std::min(b.y1, (r + 1) * p) - std::max(b.y0, r * p) >= p / 2);
          if (f.patch_labels[std::size_t(n)] == 1.0f) {
            lab += proj, lab_dev += dev, ++n_lab;
          } else if (in_distractor) {
            dis += proj, dis_dev += dev, ++n_dis;
          } else {
            bg += proj, ++n_bg;
          }
        }
    }
  ASSERT_GT(n_lab, 50);
  ASSERT_GT(n_dis, 20);
  lab /= double(n_lab), bg /= double(n_bg), dis /= double(n_dis);
  EXPECT_GT(lab, bg + 1.0) << lab << " vs background " << bg;
  EXPECT_GT(lab, dis + 1.0) << lab << " vs distractors " << dis;
  EXPECT_LT(std::abs(bg), 0.2);
  EXPECT_LT(std::abs(dis), 0.3);
  // Distractor patches stand out from the background as much as labelled ones do.
  EXPECT_GT(dis_dev / double(n_dis), 0.9 * lab_dev / double(n_lab));
}

TEST(Synthetic, RefusesBadOptionsNamingTheKnob) {
  auto message = [](const SceneOptions& o) {
    try {
      make_episode(o, 0);
    } catch (const InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  SceneOptions o;
  o.num_arms = 3;
  EXPECT_NE(message(o).find("num_arms=3"), std::string::npos);
  o = {};
  o.num_frames = 5;
  EXPECT_NE(message(o).find("num_frames=5"), std::string::npos);
  o = {};
  o.noise = -1;
  EXPECT_NE(message(o).find("noise=-1"), std::string::npos);
  o = {};
  o.token_dim = 0;
  EXPECT_NE(message(o).find("token_dim=0"), std::string::npos);
  o = {};
  o.wrist_grid = {0, 4};
  EXPECT_NE(message(o).find("0x4"), std::string::npos);
  o = {};
  o.wrist_fov_near = 0.9;
  EXPECT_NE(message(o).find("wrist_fov_near=0.9"), std::string::npos);
}

}  // namespace
}  // namespace bfa
