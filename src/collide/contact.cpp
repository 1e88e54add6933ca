// SPDX-License-Identifier: GPL-3.0-or-later
// The contact response between the tissue and a rigid tool (contact.hpp).
#include "viscera/contact.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "viscera/collide.hpp"

namespace viscera {

namespace {

using Eigen::Vector3d;

Vector3d at(const double* x, int i) { return {x[3 * i], x[3 * i + 1], x[3 * i + 2]}; }
void add(double* x, int i, const Vector3d& d) {
  x[3 * i] += d.x(), x[3 * i + 1] += d.y(), x[3 * i + 2] += d.z();
}

}  // namespace

void validate(const ContactOptions& o, const Tool& tool) {
  if (o.iterations < 1) throw std::invalid_argument("contact: iterations must be >= 1");
  if (!(std::isfinite(o.max_face_depth) && o.max_face_depth > 0))
    throw std::invalid_argument("contact: max_face_depth must be finite and > 0");
  if (!(std::isfinite(o.refit_fraction) && o.refit_fraction >= 0))
    throw std::invalid_argument("contact: refit_fraction must be finite and >= 0");
  if (!(std::isfinite(o.rounding) && o.rounding >= 0))
    throw std::invalid_argument("contact: rounding must be finite and >= 0 [m]");
  for (std::size_t b = 0; b < tool.boxes.size(); ++b)
    if (o.rounding > tool.boxes[b].half_extents.minCoeff())
      throw std::invalid_argument("contact: rounding (" + std::to_string(o.rounding) + " m) exceeds the smallest half extent of box " +
                                  (b < tool.box_names.size() ? "'" + tool.box_names[b] + "'" : std::to_string(b)) + " (" +
                                  std::to_string(tool.boxes[b].half_extents.minCoeff()) + " m)");
}

Pierce pierce(const Obb& box, const Vector3d& a, const Vector3d& b, const Vector3d& c) { return pierce(RoundedBox{box}, a, b, c); }

Pierce pierce(const RoundedBox& rounded, const Vector3d& a, const Vector3d& b, const Vector3d& c) {
  const Obb& box = rounded.core;
  const double radius = rounded.radius;
  Pierce best;
  best.depth = -radius;
  const Vector3d area = (b - a).cross(c - a);
  const double area2 = area.squaredNorm();
  const double scale = std::max({(b - a).squaredNorm(), (c - a).squaredNorm(), (c - b).squaredNorm()});
  if (!(area2 > 1e-24 * scale * scale)) return best;  // degenerate face: no normal
  const Vector3d n = area / std::sqrt(area2);
  // barycentric coordinates of the projection of q, if inside the face (to rounding)
  const auto inside = [&](const Vector3d& q, Eigen::Vector3d& w) {
    w = {(c - b).cross(q - b).dot(area), (a - c).cross(q - c).dot(area), (b - a).cross(q - a).dot(area)};
    w /= area2;
    return (w.array() >= -1e-12).all();
  };
  const auto consider = [&](const Vector3d& q) {
    const double depth = -n.dot(q - a);
    if (!(depth > best.depth)) return;
    Eigen::Vector3d w;
    if (!inside(q, w)) return;
    best.depth = depth, best.point = q, best.weights = w.cwiseMax(0.0) / w.cwiseMax(0.0).sum();
  };
  // box corners
  std::array<Vector3d, 8> corners;
  for (int k = 0; k < 8; ++k) corners[k] = box.corner(k), consider(corners[k]);
  // box edges across the prism's sides (the planes through each face edge and n)
  const std::array<Vector3d, 3> p{a, b, c};
  for (int e = 0; e < 3; ++e) {
    const Vector3d& p0 = p[e];
    const Vector3d side = (p[(e + 1) % 3] - p0).cross(n);
    for (int axis = 0; axis < 3; ++axis)
      for (int k = 0; k < 8; ++k) {
        if (k & (1 << axis)) continue;
        const Vector3d& e0 = corners[k];
        const Vector3d& e1 = corners[k | (1 << axis)];
        const double s0 = side.dot(e0 - p0), s1 = side.dot(e1 - p0);
        if ((s0 < 0) == (s1 < 0) || s0 == s1) continue;
        consider(e0 + (s0 / (s0 - s1)) * (e1 - e0));
      }
  }
  // the prism's edges into the box: the lowest point of each line p + t n inside the box
  const Vector3d dir = box.axes.transpose() * n;
  for (const Vector3d& q : p) {
    const Vector3d o = box.to_local(q);
    double lo = -std::numeric_limits<double>::infinity(), hi = std::numeric_limits<double>::infinity();
    for (int axis = 0; axis < 3 && lo <= hi; ++axis) {
      const double h = box.half_extents(axis);
      if (std::abs(dir(axis)) < 1e-300) {
        if (std::abs(o(axis)) > h) hi = -lo;
        continue;
      }
      double t0 = (-h - o(axis)) / dir(axis), t1 = (h - o(axis)) / dir(axis);
      if (t0 > t1) std::swap(t0, t1);
      lo = std::max(lo, t0), hi = std::min(hi, t1);
    }
    if (lo <= hi && std::isfinite(lo)) consider(q + lo * n);
  }
  if (!(best.depth > -radius)) return Pierce{};
  best.depth += radius, best.point -= radius * n;
  return best;
}

ContactResult ContactSolver::resolve(const Model& model, State& state, const Tool& tool, const SurfaceTree& tree,
                                     double dt, double margin, double reach, const ContactOptions& options) {
  ContactResult result;
  const int nv = model.n_vertices();
  size_for(nv);  // (a no-op once sized: Interaction sizes it at construction and after each change)
  double* x = state.positions.data();
  double* v = state.velocities.data();
  const double* inverse_mass = model.inverse_masses.data();
  const double* mass = model.masses.data();
  const Vector3d origin = tool.pose.position;
  Vector3d impulse = Vector3d::Zero(), angular = Vector3d::Zero();

  // the faces near each box by the tree's boxes, widened by the margin (how far the vertices may
  // have moved since the tree was fitted): the candidates of every pass
  const int nb = static_cast<int>(tool.boxes.size());
  if (static_cast<int>(reach_.size()) != nb + 1) reach_.assign(nb + 1, 0);
  candidates_.clear();
  for (int i = 0; i < nb; ++i) {
    reach_[i] = static_cast<int>(candidates_.size());
    Eigen::AlignedBox3d wide = bounding_box(tool.world_box(i));
    wide.min().array() -= margin, wide.max().array() += margin;
    tree.query(wide, candidates_);
  }
  reach_[nb] = static_cast<int>(candidates_.size());

  for (int pass = 0; pass < options.iterations; ++pass) {
    bool moved = false;
    for (int i = 0; i < static_cast<int>(tool.boxes.size()); ++i) {
      const Obb box = tool.world_box(i);
      const RoundedBox rounded_box = rounded(box, options.rounding);
      // the faces whose triangle at the current positions overlaps the box, among those near it
      faces_.clear();
      for (int k = reach_[i]; k < reach_[i + 1]; ++k) {
        const auto& s = tree.face_vertices(candidates_[k]);
        if (overlaps(box, at(x, s[0]), at(x, s[1]), at(x, s[2]))) faces_.push_back(candidates_[k]);
      }
      if (faces_.empty()) continue;

      // faces pierced between their vertices by a corner or an edge of the box: pushed off it
      if (options.faces)
        for (int f : faces_) {
          const auto& s = tree.face_vertices(f);
          const Vector3d a = at(x, s[0]), b = at(x, s[1]), c = at(x, s[2]);
          const Pierce pierce = viscera::pierce(rounded_box, a, b, c);
          if (!(pierce.depth > 0)) continue;
          const double longest = std::sqrt(std::max({(b - a).squaredNorm(), (c - a).squaredNorm(), (c - b).squaredNorm()}));
          if (pierce.depth > options.max_face_depth * longest) {
            ++result.skipped;
            continue;
          }
          if (pierce.depth > reach) {
            ++result.beyond_reach;
            continue;
          }
          double denominator = 0.0, most = 0.0;  // (most: the largest share, w_k / m_k)
          for (int k = 0; k < 3; ++k) {
            denominator += pierce.weights(k) * pierce.weights(k) * inverse_mass[s[k]];
            most = std::max(most, pierce.weights(k) * inverse_mass[s[k]]);
          }
          if (!(denominator > 0)) continue;  // every vertex fixed
          // a corner moves `most / denominator` times the depth: 1 for equal masses, without bound for a
          // point near a fixed corner (its free corners weigh little: a vertex went 1.6 m, 34 times the
          // depth, and the body diverged); capped at kMaxPushRatio, the rest of the depth left there (the
          // fixed corner holds the face)
          const double scale = std::min(1.0, kMaxPushRatio * denominator / most);
          const Vector3d n = (at(x, s[1]) - at(x, s[0])).cross(at(x, s[2]) - at(x, s[0])).normalized();
          // the face's point over the deepest one goes down to it
          const double lambda = scale * pierce.depth / denominator;
          // its velocity towards the tool, relative to the tool's there, removed
          Vector3d vw = Vector3d::Zero();
          for (int k = 0; k < 3; ++k) vw += pierce.weights(k) * at(v, s[k]);
          const double approach = (vw - tool.velocity.at(pierce.point, origin)).dot(n);
          const double mu = approach > 0 ? scale * approach / denominator : 0.0;
          Vector3d j = Vector3d::Zero();
          for (int k = 0; k < 3; ++k) {
            const double share = pierce.weights(k) * inverse_mass[s[k]];
            add(x, s[k], -lambda * share * n);
            if (mu > 0) {
              add(v, s[k], -mu * share * n);
              j -= mass[s[k]] * mu * share * n;
            }
          }
          impulse += j, angular += (pierce.point - origin).cross(j);
          result.max_depth = std::max(result.max_depth, pierce.depth);
          ++result.faces, moved = true;
        }

      // vertices inside the box: back to its surface through the nearest face, velocity towards the
      // tool removed
      ++visit_;
      for (int f : faces_)
        for (int slot : tree.face_vertices(f)) {
          if (stamp_[slot] == visit_) continue;
          stamp_[slot] = visit_;
          if (inverse_mass[slot] == 0.0) continue;
          const Vector3d p = at(x, slot);
          if (!box.contains(p)) continue;
          const Exit exit = nearest_exit(rounded_box, p);
          if (!(exit.depth > 0)) continue;  // in a corner of the box, outside its rounding
          add(x, slot, exit.point - p);
          const double approach = (at(v, slot) - tool.velocity.at(exit.point, origin)).dot(exit.normal);
          if (approach < 0) {
            const Vector3d dv = -approach * exit.normal;
            add(v, slot, dv);
            impulse += mass[slot] * dv, angular += (exit.point - origin).cross(mass[slot] * dv);
          }
          result.max_depth = std::max(result.max_depth, exit.depth);
          ++result.vertices, moved = true;
        }
    }
    if (!moved) break;
  }
  result.impulse = impulse;
  result.force = -impulse / dt;
  result.torque = -angular / dt;
  return result;
}

}  // namespace viscera
