// SPDX-License-Identifier: GPL-3.0-or-later
// Exact queries between oriented boxes and triangles (collide.hpp). Everything is computed in the
// box's frame, where its axes are the coordinate axes: a cross product with a box axis is then a
// permutation of the other vector's coordinates, exact, and its near-zero cases are clean to detect.

#include "viscera/collide.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace viscera {

namespace {

using Eigen::Vector3d;

// A candidate axis whose length is below this fraction of the product of the lengths it is the cross
// product of is taken as zero and skipped: its direction is mostly rounding, and the other axes
// separate everything it would to within that fraction of the lengths (a sliver that thin is a
// segment, two edges that close to parallel share their separating planes).
constexpr double kParallel = 1e-12;

// whether the axis is long enough to test, given the squared lengths of the two vectors it is the
// cross product of (false for a zero, denormal-small or non-finite axis)
bool usable(const Vector3d& axis, double squared_a, double squared_b) {
  return axis.squaredNorm() > kParallel * kParallel * squared_a * squared_b;
}

// whether the axis separates the triangle (v0, v1, v2) from the box of half extents h centred at the
// origin: the triangle's projections all beyond the box's radius along it
bool separates(const Vector3d& axis, const Vector3d& h, const Vector3d& v0, const Vector3d& v1, const Vector3d& v2) {
  const double p0 = axis.dot(v0), p1 = axis.dot(v1), p2 = axis.dot(v2);
  const double r = h.dot(axis.cwiseAbs());
  return std::min({p0, p1, p2}) > r || std::max({p0, p1, p2}) < -r;
}

// e_k x v for the unit coordinate axis e_k
Vector3d cross_axis(int k, const Vector3d& v) {
  switch (k) {
    case 0: return {0.0, -v.z(), v.y()};
    case 1: return {v.z(), 0.0, -v.x()};
    default: return {-v.y(), v.x(), 0.0};
  }
}

}  // namespace

bool overlaps(const Obb& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Vector3d& h = box.half_extents;
  const Vector3d v0 = box.to_local(a), v1 = box.to_local(b), v2 = box.to_local(c);

  // the box's face normals: the triangle's bounding box against the box
  for (int k = 0; k < 3; ++k)
    if (std::min({v0[k], v1[k], v2[k]}) > h[k] || std::max({v0[k], v1[k], v2[k]}) < -h[k]) return false;

  // the triangle's normal (none for a segment or a point)
  const std::array<Vector3d, 3> edges{v1 - v0, v2 - v1, v0 - v2};
  const std::array<double, 3> squared{edges[0].squaredNorm(), edges[1].squaredNorm(), edges[2].squaredNorm()};
  const Vector3d normal = edges[0].cross(edges[1]);
  if (usable(normal, squared[0], squared[1]) && separates(normal, h, v0, v1, v2)) return false;

  // the box's axes crossed with the triangle's edges (a zero edge or one along the axis gives none)
  for (int k = 0; k < 3; ++k)
    for (int e = 0; e < 3; ++e) {
      const Vector3d axis = cross_axis(k, edges[e]);
      if (usable(axis, 1.0, squared[e]) && separates(axis, h, v0, v1, v2)) return false;
    }
  return true;
}

bool overlaps(const Obb& box, const Eigen::AlignedBox3d& aabb) {
  if (aabb.isEmpty()) return false;
  const Vector3d a = aabb.sizes() / 2;  // the aligned box's half extents
  const Vector3d& b = box.half_extents;
  const Eigen::Matrix3d& r = box.axes;  // column j: box axis j in world coordinates
  const Vector3d t = box.centre - aabb.center();

  // the world axes
  for (int i = 0; i < 3; ++i)
    if (std::abs(t[i]) > a[i] + b.dot(r.row(i).cwiseAbs().transpose())) return false;
  // the box's axes
  for (int j = 0; j < 3; ++j)
    if (std::abs(t.dot(r.col(j))) > a.dot(r.col(j).cwiseAbs()) + b[j]) return false;
  // the world axes crossed with the box's (skipped where they are near parallel)
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const Vector3d axis = cross_axis(i, r.col(j));
      if (!usable(axis, 1.0, 1.0)) continue;
      const double ra = a.dot(axis.cwiseAbs());
      const double rb = b.dot((r.transpose() * axis).cwiseAbs());
      if (std::abs(t.dot(axis)) > ra + rb) return false;
    }
  return true;
}

Eigen::AlignedBox3d bounding_box(const Obb& box) {
  const Vector3d reach = box.axes.cwiseAbs() * box.half_extents;
  return Eigen::AlignedBox3d(box.centre - reach, box.centre + reach);
}

IntersectionPoints intersection_points(const Obb& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                       const Eigen::Vector3d& c) {
  IntersectionPoints out;
  const Vector3d& h = box.half_extents;
  const std::array<Vector3d, 3> world{a, b, c};
  const std::array<Vector3d, 3> v{box.to_local(a), box.to_local(b), box.to_local(c)};
  const auto add = [&out](const Vector3d& p) {
    if (out.count < IntersectionPoints::kMax) out.points[static_cast<std::size_t>(out.count++)] = p;
  };

  // where each triangle edge enters and leaves the box (Liang-Barsky clipping against the 3 slabs)
  for (int e = 0; e < 3; ++e) {
    const int f = (e + 1) % 3;
    const Vector3d p = v[e], d = v[f] - v[e];
    double t0 = 0.0, t1 = 1.0;
    bool enters = false, leaves = false;  // whether the ends of the clipped part lie on a face plane
    bool in_face = false;                 // the edge lies in a face's plane (within the slab's bounds)
    bool misses = false;
    for (int k = 0; k < 3 && !misses; ++k) {
      if (d[k] == 0.0) {
        if (std::abs(p[k]) > h[k]) misses = true;
        else if (std::abs(p[k]) == h[k]) in_face = true;
        continue;
      }
      double ta = (-h[k] - p[k]) / d[k], tb = (h[k] - p[k]) / d[k];
      if (ta > tb) std::swap(ta, tb);
      if (ta >= t0) t0 = ta, enters = true;
      if (tb <= t1) t1 = tb, leaves = true;
    }
    if (misses || t0 > t1) continue;
    const Vector3d along = world[f] - world[e];
    const bool first = enters || in_face, second = leaves || in_face;
    const Vector3d start = world[e] + t0 * along, end = world[e] + t1 * along;
    if (first) add(start);
    if (second && (!first || end != start)) add(end);
  }

  // where each of the box's 12 edges crosses the triangle (none for a degenerate triangle, none for
  // an edge parallel to its plane)
  const Vector3d normal = (v[1] - v[0]).cross(v[2] - v[0]);
  if (!usable(normal, (v[1] - v[0]).squaredNorm(), (v[2] - v[0]).squaredNorm())) return out;
  for (int k = 0; k < 3; ++k) {
    if (!(std::abs(normal[k]) > kParallel * normal.norm())) continue;
    const int i = (k + 1) % 3, j = (k + 2) % 3;
    for (int corner = 0; corner < 4; ++corner) {
      // the edge along axis k at (+-h_i, +-h_j): x = start + t * 2 h_k e_k, t in [0, 1]
      Vector3d x;
      x[i] = corner & 1 ? h[i] : -h[i];
      x[j] = corner & 2 ? h[j] : -h[j];
      x[k] = -h[k];
      const double t = normal.dot(v[0] - x) / (2 * h[k] * normal[k]);
      if (!(t >= 0.0 && t <= 1.0)) continue;
      x[k] = std::clamp(-h[k] + 2 * h[k] * t, -h[k], h[k]);
      // inside the triangle: on the inner side of its three edges
      bool inside = true;
      for (int e = 0; e < 3 && inside; ++e)
        inside = normal.dot((v[(e + 1) % 3] - x).cross(v[(e + 2) % 3] - x)) >= 0.0;
      if (inside) add(box.centre + box.axes * x);
    }
  }
  return out;
}

Eigen::Vector3d closest_point(const Obb& box, const Eigen::Vector3d& p) {
  const Vector3d q = box.to_local(p);
  const Vector3d clamped = q.cwiseMax(-box.half_extents).cwiseMin(box.half_extents);
  if (clamped == q) return p;
  return box.centre + box.axes * clamped;
}

double distance(const Obb& box, const Eigen::Vector3d& p) {
  const Vector3d q = box.to_local(p);
  return (q.cwiseAbs() - box.half_extents).cwiseMax(0.0).norm();
}

double distance(const Tool& tool, const Eigen::Vector3d& p) {
  double nearest = std::numeric_limits<double>::infinity();
  for (int i = 0; i < static_cast<int>(tool.boxes.size()); ++i) nearest = std::min(nearest, distance(tool.world_box(i), p));
  return nearest;
}

Exit nearest_exit(const Obb& box, const Eigen::Vector3d& p) {
  const Vector3d& h = box.half_extents;
  Vector3d q = box.to_local(p);
  Exit exit;
  const Vector3d clamped = q.cwiseMax(-h).cwiseMin(h);
  if (clamped != q) {
    // outside: the closest point, and the direction from it to p
    exit.point = box.centre + box.axes * clamped;
    const Vector3d away = q - clamped;  // not zero; scaled first so that a tiny one normalises
    exit.normal = box.axes * (away / away.cwiseAbs().maxCoeff()).normalized();
    return exit;
  }
  // inside: out through the face of least depth (the first of equal ones)
  int k = 0;
  const Vector3d depths = h - q.cwiseAbs();
  exit.depth = std::max(depths.minCoeff(&k), 0.0);
  const double side = q[k] < 0.0 ? -1.0 : 1.0;
  q[k] = side * h[k];
  exit.point = box.centre + box.axes * q;
  exit.normal = side * box.axes.col(k);
  return exit;
}

RoundedBox rounded(const Obb& box, double rounding) {
  RoundedBox out{box, std::clamp(rounding, 0.0, box.half_extents.minCoeff())};
  out.core.half_extents.array() -= out.radius;
  return out;
}

Exit nearest_exit(const RoundedBox& box, const Eigen::Vector3d& p) {
  Exit exit = nearest_exit(box.core, p);
  if (box.radius == 0.0) return exit;
  // inside the core: out through its nearest face; outside: the radius less the distance to it
  exit.depth = box.core.contains(p) ? exit.depth + box.radius : box.radius - (p - exit.point).norm();
  exit.point += box.radius * exit.normal;
  return exit;
}

}  // namespace viscera
