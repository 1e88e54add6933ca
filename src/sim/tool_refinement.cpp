// SPDX-License-Identifier: GPL-3.0-or-later
// Refinement at the instrument (tool_refinement.hpp).
#include "viscera/tool_refinement.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <mutex>
#include <shared_mutex>
#include <stdexcept>
#include <string>

#include "viscera/collide.hpp"

namespace viscera {

namespace {

using Eigen::Vector3d;
using Clock = std::chrono::steady_clock;

Vector3d row(const Buffer<double>& x, int i) { return {x[3 * i], x[3 * i + 1], x[3 * i + 2]}; }

// what is left of a budget after `spent` operations and the time since `start`
Budget remaining(const Budget& budget, long spent, Clock::time_point start) {
  Budget left = budget;
  left.max_operations = std::max(0L, budget.max_operations - spent);
  left.max_microseconds =
      std::max(0.0, budget.max_microseconds - std::chrono::duration<double, std::micro>(Clock::now() - start).count());
  return left;
}

long operations(const OperationStats& s) { return s.inserted + s.split + s.removed + s.refused; }

}  // namespace

ToolRefinement::ToolRefinement(Multiresolution& multires, const ToolRefinementOptions& options)
    : multires_(multires), options_(options) {
  const ToolRefinementOptions& o = options_;
  if (!(std::isfinite(o.h_min) && o.h_min > 0)) throw std::invalid_argument("tool refinement: h_min must be finite and > 0 [m]");
  if (!(o.h_max >= o.h_min)) throw std::invalid_argument("tool refinement: h_max must be >= h_min [m]");
  if (!(std::isfinite(o.slope) && o.slope >= 0)) throw std::invalid_argument("tool refinement: slope must be finite and >= 0");
  if (!(std::isfinite(o.merge_fraction) && o.merge_fraction >= 0 && o.merge_fraction <= 10))
    throw std::invalid_argument("tool refinement: merge_fraction must be in [0, 10]");
  if (o.max_points < 0) throw std::invalid_argument("tool refinement: max_points must be >= 0");
  if (!(std::isfinite(o.release_distance) && o.release_distance >= 0))
    throw std::invalid_argument("tool refinement: release_distance must be finite and >= 0 [m]");
  if (o.adapt_interval < 0) throw std::invalid_argument("tool refinement: adapt_interval must be >= 0");
  // (adapt() checks them too, but only at the first update's sizing-field pass, after points were inserted)
  try {
    o.adapt.validate();
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string("tool refinement: adapt.") + e.what());
  }
  if (o.h_min < multires.inspect([](const LiveMesh& l) { return l.options().min_edge_length; }))
    throw std::invalid_argument("tool refinement: h_min is below the live mesh's min_edge_length, which no edge gets shorter than");
  if (o.ring_sweeps < 0 || o.ring_sweeps > 1000) throw std::invalid_argument("tool refinement: ring_sweeps must be in [0, 1000]");
  if (!(std::isfinite(o.contact_radius) && o.contact_radius >= 0))
    throw std::invalid_argument("tool refinement: contact_radius must be finite and >= 0 [m]");
  if (options_.release_distance == 0) options_.release_distance = 2 * options_.h_min;
  if (options_.contact_radius == 0) options_.contact_radius = 3 * options_.h_min;
}

ToolRefinementStats ToolRefinement::update(const Interaction& interaction, const Budget& budget) {
  const auto start = Clock::now();
  std::lock_guard guard(mutex_);
  ToolRefinementStats stats;
  const Model& model = interaction.model();
  if (&model != &multires_.model())
    throw std::invalid_argument("tool refinement: the interaction's model is not the multiresolution's");
  const Contacts& contacts = interaction.contacts();
  const Tool& tool = interaction.tool();
  const double merge = options_.merge_fraction * options_.h_min;

  // the contact in the rest configuration, and the points to insert; the inserted points the tool
  // has left, and those it has not (they keep the sizing field's region)
  std::vector<Vector3d> points, region;
  std::vector<std::uint64_t> leaving;
  {
    const auto interaction_guard = interaction.lock();  // let go before the mesh changes (update() takes it)
    std::shared_lock model_guard(model.lock);
    const State& state = interaction.state();
    const std::unique_lock state_guard = lock_ahead(state.lock);  // (a refinement-side call: ahead of the steps)
    interaction.check_topology();  // (its contacts index the state)
    const SurfaceTree& tree = interaction.tree();
    // the points inserted before: kept while the tool is near, released once it has left
    std::vector<Vector3d> placed;
    std::vector<std::uint64_t> kept;
    for (const std::uint64_t id : inserted_) {
      const auto slot = model.incidence.vertex_slot.find(id);
      if (slot == model.incidence.vertex_slot.end()) continue;  // removed since (coarsening)
      kept.push_back(id);
      if (distance(tool, row(state.positions, slot->second)) > options_.release_distance)
        leaving.push_back(id);
      else
        region.push_back(row(model.rest_positions, slot->second));
      placed.push_back(row(model.rest_positions, slot->second));
    }
    inserted_.swap(kept);
    for (std::size_t k = 0; k < contacts.points.size(); ++k) {
      const auto& s = tree.face_vertices(contacts.faces[contacts.point_entry[k]]);
      const Vector3d a = row(state.positions, s[0]), b = row(state.positions, s[1]), c = row(state.positions, s[2]);
      const Vector3d n = (b - a).cross(c - a);
      const double n2 = n.squaredNorm();
      if (!(n2 > 0)) continue;
      const Vector3d& q = contacts.points[k];
      Vector3d w((c - b).cross(q - b).dot(n), (a - c).cross(q - c).dot(n), (b - a).cross(q - a).dot(n));
      w = w.cwiseMax(0.0);
      if (!(w.sum() > 0)) continue;
      w /= w.sum();
      const Vector3d ra = row(model.rest_positions, s[0]), rb = row(model.rest_positions, s[1]),
                     rc = row(model.rest_positions, s[2]);
      // on the rest face, then a little inside the body: a point exactly on a boundary face is
      // coplanar with it (its new tets would be flat); inside, it encroaches on the face, which the
      // live mesh then splits (Shewchuk)
      const Vector3d normal = (rb - ra).cross(rc - ra);
      if (!(normal.squaredNorm() > 0)) continue;
      const Vector3d rest = w(0) * ra + w(1) * rb + w(2) * rc - 0.1 * options_.h_min * normal.normalized();
      region.push_back(rest);
      bool near = (rest - ra).norm() < merge || (rest - rb).norm() < merge || (rest - rc).norm() < merge;
      // merged with this call's points, the points inserted before, and the points refused since
      // the last sizing-field pass (retried after it, when the mesh around has changed)
      for (const auto* list : {&points, &placed, &refused_})
        for (const Vector3d& p : *list) near = near || (rest - p).norm() < merge;
      if (near || static_cast<int>(points.size()) >= options_.max_points) {
        ++stats.merged;
        continue;
      }
      points.push_back(rest);
    }
  }

  // 1. the intersection points (a point on the boundary splits its face)
  long spent = 0;
  if (!points.empty()) {
    // interpolated, not relaxed: a point at the tool's surface relaxed with the contact ignored would
    // move into the tool (the springs pull it back towards the rest shape the tool holds away)
    // (and no closer than `merge` to any vertex: the merge above sees only the face's corners, and
    // a point near another vertex made an edge down to the live mesh's floor, whose short stable
    // step the whole body then took)
    stats.points = multires_.insert(points, remaining(budget, spent, start), LiveMesh::Mode::refinement,
                                    Transfer::interpolate, merge);
    if (stats.points.refused > 0) refused_.insert(refused_.end(), points.begin(), points.end());
    spent += operations(stats.points);
    inserted_.insert(inserted_.end(), stats.points.added_vertices.begin(), stats.points.added_vertices.end());
  }
  // 2. the points the tool has left
  if (!leaving.empty() && !stats.points.interrupted) {
    stats.released = multires_.remove(leaving, remaining(budget, spent, start), options_.ring_sweeps);
    spent += operations(stats.released);
  }
  // 3. the sizing field around the contact
  if (options_.adapt_interval > 0 && calls_ % options_.adapt_interval == 0 && !stats.points.interrupted &&
      !stats.released.interrupted) {
    SizingField field;
    field.h_min = options_.h_min;
    field.h_max = options_.h_max;
    field.slope = options_.slope;
    // balls around the contact, their centres merged within h_min (the field is evaluated per tet)
    for (const Vector3d& p : region) {
      bool near = false;
      for (const auto& ball : field.balls) near = near || (ball.centre - p).norm() < options_.h_min;
      if (!near) field.balls.push_back({p, options_.contact_radius});
    }
    stats.adapted = multires_.adapt(field, options_.adapt, remaining(budget, spent, start), options_.ring_sweeps);
    stats.adapt_ran = true;
    refused_.clear();
  }
  // the inserted points this call's release or coarsening removed (inserted() listed them until the
  // next update)
  if (stats.released.removed > 0 || stats.adapted.removed > 0) {
    std::shared_lock model_guard(model.lock);
    std::erase_if(inserted_, [&](std::uint64_t id) { return !model.incidence.vertex_slot.count(id); });
  }
  ++calls_;
  stats.interrupted = stats.points.interrupted || stats.released.interrupted || stats.adapted.interrupted;
  stats.microseconds = std::chrono::duration<double, std::micro>(Clock::now() - start).count();
  return stats;
}

}  // namespace viscera
