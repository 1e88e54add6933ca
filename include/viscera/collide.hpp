// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Exact geometric queries between a tool's oriented boxes and the tissue's surface triangles, in
// double precision. Lengths in metres. Every function is pure and allocates nothing. They are the
// collision's inner loop and check nothing: the box must pass validate(box) (the tool validate(tool))
// and the points be finite, or the answer means nothing (Python's wrappers check both).

#include <array>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "viscera/tool.hpp"

namespace viscera {

// Whether the closed box and the closed triangle (a, b, c) share a point: the separating-axis test
// on the 13 candidate axes (the box's 3 face normals, the triangle's normal, and the 9 cross
// products of box axes with triangle edges). A degenerate triangle (a segment or a point) is
// handled: it overlaps when its segment or point does. Touching counts. An axis shorter than 1e-12
// times the lengths it is the cross product of (edges parallel to within 1e-12 rad, a sliver that
// thin) is skipped, which can only turn "apart" into "overlap", for a triangle within about 1e-12 of
// its size of the box; no division, so no NaN from a zero axis.
bool overlaps(const Obb& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c);

// Whether the closed box and the closed axis-aligned box share a point (15-axis separating-axis test,
// near-parallel cross axes skipped as above). An empty aligned box overlaps nothing.
bool overlaps(const Obb& box, const Eigen::AlignedBox3d& aabb);

// The axis-aligned bounding box of an oriented box.
Eigen::AlignedBox3d bounding_box(const Obb& box);

// The points where the box's surface and the triangle's meet along the boundary of their
// intersection: where each triangle edge enters or leaves the box (at most 2 per edge) and where
// each of the box's 12 edges crosses the triangle (at most 1 per edge, none when the edge is parallel
// to the triangle's plane, none for a degenerate triangle). At most 18 points; none when they do not
// touch or the triangle lies in the box's interior. Each point lies on the box's surface and on the
// triangle (to rounding). A triangle edge lying in a box face gives the ends of its part in that face;
// a triangle vertex on the surface ends two edges and comes twice, a point where a box edge crosses a
// triangle edge comes from both (the points are not deduplicated).
struct IntersectionPoints {
  static constexpr int kMax = 18;
  std::array<Eigen::Vector3d, kMax> points;
  int count = 0;
};
IntersectionPoints intersection_points(const Obb& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                       const Eigen::Vector3d& c);

// The closest point of the closed box to p (p itself when inside) and the distance to it [m].
Eigen::Vector3d closest_point(const Obb& box, const Eigen::Vector3d& p);
double distance(const Obb& box, const Eigen::Vector3d& p);
// The distance [m] from p to the nearest of the tool's boxes in the world (0 inside one).
double distance(const Tool& tool, const Eigen::Vector3d& p);

// For a point inside the box: the nearest point on the box's surface (through the face of least
// depth), that face's outward unit normal and the depth [m] (>= 0). For a point outside: the
// closest point, the unit direction from it to p, and depth 0.
struct Exit {
  Eigen::Vector3d point{0, 0, 0};
  Eigen::Vector3d normal{0, 0, 0};
  double depth = 0.0;
};
Exit nearest_exit(const Obb& box, const Eigen::Vector3d& p);

// A box with rounded edges and corners: its core swept by a ball of the radius [m].
struct RoundedBox {
  Obb core;
  double radius = 0.0;
};
// `box` with its edges and corners rounded by `rounding` [m], capped at its smallest half extent (the
// core is then flat along that axis); 0: the box itself.
RoundedBox rounded(const Obb& box, double rounding);
// nearest_exit for a rounded box: depth <= 0 when p is outside it.
Exit nearest_exit(const RoundedBox& box, const Eigen::Vector3d& p);

}  // namespace viscera
