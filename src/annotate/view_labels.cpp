/// @file annotate/view_labels.cpp
/// Arm phases and view labels (annotate.hpp): the phase names, the camera roles, view
/// labels from interaction flags or phases, gripper/object overlap, and the smoothing of
/// per-frame flags.

#include <algorithm>
#include <iterator>
#include <optional>
#include <set>
#include <string_view>
#include <tuple>
#include <vector>

#include "bfa/annotate.hpp"
#include "internal.hpp"

namespace bfa {

using annotate_internal::check_out;
using annotate_internal::fill_view_labels;
using annotate_internal::kPhaseNames;

namespace {

void check_flags(const CameraRoles& roles, std::size_t n, const char* what) {
  BFA_CHECK(static_cast<Index>(n) == roles.num_arms(), "got ", n, " ", what,
            " but the camera roles have ", roles.num_arms(), " arms");
}

}  // namespace

namespace annotate_internal {

void fill_view_labels(const CameraRoles& roles, const std::vector<bool>& interacting,
                      float* out) noexcept {
  std::fill(out, out + roles.num_views, 0.0f);
  out[roles.head] = 1.0f;
  for (Index a = 0; a < roles.num_arms(); ++a) {
    const Index w = roles.wrist[static_cast<std::size_t>(a)];
    if (w != CameraRoles::kNoView && interacting[static_cast<std::size_t>(a)]) out[w] = 1.0f;
  }
}

}  // namespace annotate_internal

// ------------------------------------------------------------------------------------
// Phases and views

const char* phase_name(Phase p) noexcept {
  const auto i = static_cast<std::size_t>(p);
  return i < std::size(kPhaseNames) ? kPhaseNames[i] : "?";
}

std::optional<Phase> phase_from_name(std::string_view name) noexcept {
  for (std::size_t i = 0; i < std::size(kPhaseNames); ++i) {
    const std::string_view candidate = kPhaseNames[i];
    if (candidate.size() != name.size()) continue;
    bool same = true;
    for (std::size_t k = 0; k < name.size() && same; ++k)
      same = candidate[k] == (name[k] == '_' ? '-' : name[k]);
    if (same) return static_cast<Phase>(i);
  }
  return std::nullopt;
}

void CameraRoles::validate() const {
  BFA_CHECK(num_views >= 1, "camera roles have num_views=", num_views,
            " but need at least one view");
  BFA_CHECK(head >= 0 && head < num_views, "camera roles: the head camera is view ", head,
            " but there are V=", num_views, " views");
  for (std::size_t a = 0; a < wrist.size(); ++a) {
    const Index w = wrist[a];
    if (w == kNoView) continue;
    BFA_CHECK(w >= 0 && w < num_views, "camera roles: arm ", a, " has wrist camera view ", w,
              " but there are V=", num_views, " views (kNoView = -1 means none)");
    BFA_CHECK(w != head, "camera roles: arm ", a, " has wrist camera view ", w,
              ", which is also the head camera");
    for (std::size_t b = 0; b < a; ++b)
      BFA_CHECK(wrist[b] != w, "camera roles: arms ", b, " and ", a,
                " both have wrist camera view ", w);
  }
}

void view_labels_from_interaction(const CameraRoles& roles, const std::vector<bool>& interacting,
                                  Eigen::Ref<VectorX<float>> out) {
  roles.validate();
  check_flags(roles, interacting.size(), "interaction flags");
  check_out(out.size(), roles.num_views, "view label");
  fill_view_labels(roles, interacting, out.data());
}

VectorX<float> view_labels_from_interaction(const CameraRoles& roles,
                                            const std::vector<bool>& interacting) {
  VectorX<float> out(std::max<Index>(roles.num_views, 0));
  view_labels_from_interaction(roles, interacting, out);
  return out;
}

void view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases,
                             Eigen::Ref<VectorX<float>> out) {
  check_flags(roles, phases.size(), "arm phases");
  std::vector<bool> interacting(phases.size());
  for (std::size_t a = 0; a < phases.size(); ++a) interacting[a] = interacts(phases[a]);
  view_labels_from_interaction(roles, interacting, out);
}

VectorX<float> view_labels_from_phases(const CameraRoles& roles, const std::vector<Phase>& phases) {
  VectorX<float> out(std::max<Index>(roles.num_views, 0));
  view_labels_from_phases(roles, phases, out);
  return out;
}

bool boxes_interact(const std::vector<Box>& gripper_boxes,
                    const std::vector<Box>& object_boxes) noexcept {
  for (const Box& g : gripper_boxes)
    for (const Box& o : object_boxes)
      if (overlaps(g, o)) return true;
  return false;
}

std::vector<bool> smooth_flags(const std::vector<bool>& flags, Index min_run) {
  BFA_CHECK(min_run >= 0, "min_run=", min_run, " but must be >= 0");
  if (min_run <= 1 || flags.size() < 2) return flags;

  // The runs as a doubly linked list; the short ones also in a set ordered by
  // (length, start), whose first element is the next run to flip.
  struct Run {
    Index start;
    Index len;
    bool value;
    Index prev;
    Index next;
    bool alive;
  };
  std::vector<Run> runs;
  const Index n = static_cast<Index>(flags.size());
  for (Index i = 0; i < n;) {
    Index j = i;
    while (j < n && flags[static_cast<std::size_t>(j)] == flags[static_cast<std::size_t>(i)]) ++j;
    const Index id = static_cast<Index>(runs.size());
    runs.push_back({i, j - i, flags[static_cast<std::size_t>(i)], id - 1, -1, true});
    if (id > 0) runs[static_cast<std::size_t>(id - 1)].next = id;
    i = j;
  }
  using Key = std::tuple<Index, Index, Index>;  // (len, start, id)
  std::set<Key> short_runs;
  auto key = [&](Index id) {
    const Run& r = runs[static_cast<std::size_t>(id)];
    return Key{r.len, r.start, id};
  };
  for (Index id = 0; id < static_cast<Index>(runs.size()); ++id)
    if (runs[static_cast<std::size_t>(id)].len < min_run) short_runs.insert(key(id));

  while (!short_runs.empty()) {
    const Index id = std::get<2>(*short_runs.begin());
    Run& r = runs[static_cast<std::size_t>(id)];
    if (r.prev < 0 && r.next < 0) break;  // the only run: nothing to flip it to
    short_runs.erase(short_runs.begin());
    // Flipping r makes it equal to both neighbours (flags are binary): merge all three
    // into r's slot.
    for (Index nb : {r.prev, r.next}) {
      if (nb < 0) continue;
      Run& o = runs[static_cast<std::size_t>(nb)];
      short_runs.erase(key(nb));
      o.alive = false;
    }
    if (r.prev >= 0) {
      const Run& p = runs[static_cast<std::size_t>(r.prev)];
      r.start = p.start;
      r.len += p.len;
      r.prev = p.prev;
    }
    if (r.next >= 0) {
      const Run& q = runs[static_cast<std::size_t>(r.next)];
      r.len += q.len;
      r.next = q.next;
    }
    r.value = !r.value;
    if (r.prev >= 0) runs[static_cast<std::size_t>(r.prev)].next = id;
    if (r.next >= 0) runs[static_cast<std::size_t>(r.next)].prev = id;
    if (r.len < min_run) short_runs.insert(key(id));
  }

  std::vector<bool> out(flags.size());
  for (const Run& r : runs)
    if (r.alive)
      for (Index i = r.start; i < r.start + r.len; ++i) out[static_cast<std::size_t>(i)] = r.value;
  return out;
}

}  // namespace bfa
