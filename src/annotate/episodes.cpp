/// @file annotate/episodes.cpp
/// Whole-episode annotation (annotate.hpp): a box table, and optionally a phase table,
/// turned into per-frame patch and view labels for every configured view.

#include <algorithm>
#include <cstddef>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "bfa/annotate.hpp"
#include "internal.hpp"

namespace bfa {

using annotate_internal::check_box;
using annotate_internal::fill_view_labels;
using annotate_internal::make_raster;
using annotate_internal::mark_box;
using annotate_internal::Raster;

// ------------------------------------------------------------------------------------
// Whole episodes

ViewLayout AnnotationConfig::layout() const {
  std::vector<Grid> grids;
  grids.reserve(views.size());
  for (const ViewGeometry& g : views) grids.push_back(g.grid);
  return ViewLayout(std::move(grids));
}

void AnnotationConfig::validate() const {
  BFA_CHECK(!views.empty(), "annotation config has no views (V=0)");
  for (std::size_t v = 0; v < views.size(); ++v)
    make_raster(views[v].grid, views[v].patch, views[v].resize, detail::concat("view ", v, ": "));
  roles.validate();
  BFA_CHECK(roles.num_views == static_cast<Index>(views.size()),
            "camera roles have num_views=", roles.num_views, " but the config has V=", views.size(),
            " views");
  BFA_CHECK(min_interaction_run >= 1, "min_interaction_run=", min_interaction_run,
            " but must be >= 1 (1 = no smoothing)");
}

std::vector<EpisodeLabels> annotate(const BoxTable& table, const AnnotationConfig& config,
                                    const PhaseTable* phases) {
  config.validate();
  const ViewLayout layout = config.layout();
  const Index V = layout.num_views();
  const Index N = layout.num_tokens();
  const Index A = config.roles.num_arms();
  const Index head = config.roles.head;
  std::vector<Raster> rasters;
  for (const ViewGeometry& g : config.views)
    rasters.push_back(make_raster(g.grid, g.patch, g.resize, ""));

  const std::string& source = table.source.empty() ? std::string("<boxes>") : table.source;
  std::map<Index, std::vector<std::size_t>> by_episode;
  for (std::size_t i = 0; i < table.boxes.size(); ++i) {
    const LabeledBox& b = table.boxes[i];
    const std::string where =
        b.line > 0 ? detail::concat(source, ":", b.line, ":") : detail::concat("box ", i, ":");
    BFA_CHECK(b.episode >= 0, where, " episode ", b.episode, " is negative");
    BFA_CHECK(b.frame >= 0 && b.frame <= kMaxFrame, where, " frame ", b.frame, " is outside [0, ",
              kMaxFrame, "]");
    BFA_CHECK(b.view >= 0 && b.view < V, where, " view ", b.view, " is outside the V=", V,
              " configured views");
    if (b.kind == BoxKind::gripper)
      BFA_CHECK(b.arm >= 0 && b.arm < A, where, " gripper:", b.arm, " names an arm outside the ", A,
                " arms of the camera roles");
    check_box(b.box, detail::concat(where, " box"));
    by_episode[b.episode].push_back(i);
  }
  if (phases != nullptr) {
    for (const PhaseInterval& iv : phases->intervals())
      BFA_CHECK(iv.arm < A, "phase table: episode ", iv.episode, " has arm ", iv.arm,
                " but the camera roles have ", A, " arms");
    for (Index e : phases->episodes()) by_episode[e];
  }

  const auto labels_patches = [&](BoxKind kind) {
    switch (kind) {
      case BoxKind::target:
        return config.label_targets;
      case BoxKind::object:
        return config.label_objects;
      case BoxKind::gripper:
        return config.label_grippers;
    }
    return false;
  };

  std::vector<EpisodeLabels> result;
  result.reserve(by_episode.size());
  for (const auto& [episode, members] : by_episode) {
    Index F = 0;
    for (std::size_t i : members) F = std::max(F, table.boxes[i].frame + 1);
    if (phases != nullptr) F = std::max(F, phases->end_frame(episode));

    EpisodeLabels labels;
    labels.episode = episode;
    labels.patch = RowMatrixX<float>::Zero(F, N);
    labels.view = RowMatrixX<float>::Zero(F, V);
    for (std::size_t i : members) {
      const LabeledBox& b = table.boxes[i];
      if (!labels_patches(b.kind)) continue;
      mark_box(rasters[static_cast<std::size_t>(b.view)], b.box,
               labels.patch.row(b.frame).data() + layout.offset(b.view));
    }

    // interacting[a][f]
    std::vector<std::vector<bool>> interacting(static_cast<std::size_t>(A),
                                               std::vector<bool>(static_cast<std::size_t>(F)));
    if (phases != nullptr) {
      for (Index a = 0; a < A; ++a) {
        const std::vector<Phase> arm = phases->frames(episode, a, F);
        for (Index f = 0; f < F; ++f)
          interacting[static_cast<std::size_t>(a)][static_cast<std::size_t>(f)] =
              interacts(arm[static_cast<std::size_t>(f)]);
      }
    } else {
      std::vector<std::vector<Box>> objects(static_cast<std::size_t>(F));
      std::map<std::pair<Index, Index>, std::vector<Box>> grippers;  // (arm, frame)
      for (std::size_t i : members) {
        const LabeledBox& b = table.boxes[i];
        if (b.view != head) continue;
        if (b.kind == BoxKind::object) objects[static_cast<std::size_t>(b.frame)].push_back(b.box);
        if (b.kind == BoxKind::gripper) grippers[{b.arm, b.frame}].push_back(b.box);
      }
      for (const auto& [key, boxes] : grippers)
        interacting[static_cast<std::size_t>(key.first)][static_cast<std::size_t>(key.second)] =
            boxes_interact(boxes, objects[static_cast<std::size_t>(key.second)]);
      for (auto& arm : interacting) arm = smooth_flags(arm, config.min_interaction_run);
    }

    std::vector<bool> frame_flags(static_cast<std::size_t>(A));
    for (Index f = 0; f < F; ++f) {
      for (Index a = 0; a < A; ++a)
        frame_flags[static_cast<std::size_t>(a)] =
            interacting[static_cast<std::size_t>(a)][static_cast<std::size_t>(f)];
      fill_view_labels(config.roles, frame_flags, labels.view.row(f).data());
    }
    result.push_back(std::move(labels));
  }
  return result;
}

}  // namespace bfa
