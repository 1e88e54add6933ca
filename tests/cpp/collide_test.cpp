// SPDX-License-Identifier: GPL-3.0-or-later
// The exact box-triangle queries against independent brute-force references: polygon clipping for
// the overlaps, the surface and the triangle for the intersection points, projections and dense
// samples for the distances.

#include "viscera/collide.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

namespace viscera {
namespace {

using Eigen::Matrix3d;
using Eigen::Vector3d;

Matrix3d random_rotation(std::mt19937_64& rng) {
  std::normal_distribution<double> n;
  Eigen::Quaterniond q(n(rng), n(rng), n(rng), n(rng));
  q.normalize();
  return q.toRotationMatrix();
}

double log_uniform(std::mt19937_64& rng, double lo, double hi) {
  return std::exp(std::uniform_real_distribution<double>(std::log(lo), std::log(hi))(rng));
}

// a random box and a triangle near it; kind 0-5: generic, 6: a sliver, 7: a segment, 8: a point or
// two coincident corners, 9: a large triangle cutting across
struct Case {
  Obb box;
  Vector3d a, b, c;
  int kind = 0;
};

Case random_case(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0), t(-0.5, 1.5);
  std::normal_distribution<double> n;
  const auto direction = [&] { return Vector3d(n(rng), n(rng), n(rng)).normalized(); };
  Case k;
  k.kind = std::uniform_int_distribution<int>(0, 9)(rng);
  k.box.axes = random_rotation(rng);
  k.box.centre = Vector3d(u(rng), u(rng), u(rng));
  for (int i = 0; i < 3; ++i) k.box.half_extents[i] = log_uniform(rng, 0.02, 2.0);  // aspect ratios to 100
  const double size = log_uniform(rng, 0.01, 2.0) * (k.kind == 9 ? 8.0 : 1.0);
  // the triangle's centre near the box (in the box's frame), its corners around it
  Vector3d m;
  for (int i = 0; i < 3; ++i) m[i] = u(rng) * (k.box.half_extents[i] + 0.45 * size);
  Vector3d la = m + 0.5 * size * direction(), lb = m + 0.5 * size * direction(), lc = m + 0.5 * size * direction();
  if (k.kind == 6) lc = la + t(rng) * (lb - la) + 1e-7 * (lb - la).norm() * direction();
  if (k.kind == 7) lc = la + t(rng) * (lb - la);
  if (k.kind == 8) lb = la, lc = u(rng) < 0 ? la : lc;
  const auto world = [&](const Vector3d& l) { return Vector3d(k.box.centre + k.box.axes * l); };
  k.a = world(la), k.b = world(lb), k.c = world(lc);
  return k;
}

// Sutherland-Hodgman: the convex polygon clipped by the slab |x_k| <= bound_k of every axis, in the
// frame given by (origin, axes: columns); whether anything is left
bool clip_survives(std::vector<Vector3d> polygon, const Vector3d& origin, const Matrix3d& axes, const Vector3d& bound) {
  for (Vector3d& p : polygon) p = axes.transpose() * (p - origin);
  std::vector<Vector3d> next;
  for (int k = 0; k < 3; ++k)
    for (const double side : {-1.0, 1.0}) {
      next.clear();
      const auto inside = [&](const Vector3d& p) { return bound[k] - side * p[k]; };
      for (std::size_t i = 0; i < polygon.size(); ++i) {
        const Vector3d& p = polygon[i];
        const Vector3d& q = polygon[(i + 1) % polygon.size()];
        const double sp = inside(p), sq = inside(q);
        if (sp >= 0) next.push_back(p);
        if ((sp >= 0) != (sq >= 0)) next.push_back(p + (q - p) * (sp / (sp - sq)));
      }
      polygon.swap(next);
      if (polygon.empty()) return false;
    }
  return true;
}

// the reference answer: 1 overlap, 0 apart, -1 within `tolerance` of touching (both legitimate)
int reference_overlap(const Obb& box, const Vector3d& a, const Vector3d& b, const Vector3d& c, double tolerance) {
  const std::vector<Vector3d> triangle{a, b, c};
  const Vector3d grow = Vector3d::Constant(tolerance);
  if (clip_survives(triangle, box.centre, box.axes, box.half_extents - grow)) return 1;
  if (!clip_survives(triangle, box.centre, box.axes, box.half_extents + grow)) return 0;
  return -1;
}

double scale_of(const Case& k) {
  return std::max({k.box.half_extents.maxCoeff(), (k.a - k.box.centre).norm(), (k.b - k.box.centre).norm(),
                   (k.c - k.box.centre).norm()});
}

TEST(CollideOverlap, AgreesWithClippingOnAHundredThousandRandomCases) {
  std::mt19937_64 rng(20240611);
  const int cases = 100000;
  int overlapping = 0, near_touching = 0, wrong = 0;
  std::array<int, 10> per_kind{}, overlapping_per_kind{};
  for (int i = 0; i < cases; ++i) {
    const Case k = random_case(rng);
    const int expected = reference_overlap(k.box, k.a, k.b, k.c, 1e-9 * scale_of(k));
    ++per_kind[k.kind];
    if (expected < 0) {
      ++near_touching;
      continue;
    }
    overlapping += expected;
    overlapping_per_kind[k.kind] += expected;
    if (overlaps(k.box, k.a, k.b, k.c) != (expected == 1) && ++wrong <= 5)
      ADD_FAILURE() << "case " << i << " (kind " << k.kind << "): overlaps() says " << !expected;
  }
  std::printf("[ overlap  ] %d of %d random cases overlap, %d near touching set apart; by kind:", overlapping, cases,
              near_touching);
  for (int kind = 0; kind < 10; ++kind) std::printf(" %d/%d", overlapping_per_kind[kind], per_kind[kind]);
  std::printf("\n");
  EXPECT_EQ(wrong, 0);
  // both answers frequent, in every kind of triangle
  EXPECT_GT(overlapping, cases * 35 / 100);
  EXPECT_LT(overlapping, cases * 65 / 100);
  for (int kind = 0; kind < 10; ++kind) {
    EXPECT_GT(overlapping_per_kind[kind], per_kind[kind] / 5) << "kind " << kind;
    EXPECT_LT(overlapping_per_kind[kind], per_kind[kind] * 4 / 5) << "kind " << kind;
  }
  EXPECT_LT(near_touching, cases / 1000);
}

// a box at a grid point with a signed permutation as its axes and triangles on a coarse grid: every
// quantity of the test is exact, so that touching happens often and must count
TEST(CollideOverlap, TouchingCountsOnExactGridCases) {
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<int> coordinate(-12, 12), extent(1, 8), kind(0, 3);
  const std::array<Matrix3d, 4> axes = [] {
    std::array<Matrix3d, 4> r;
    r[0].setIdentity();
    r[1] << 0, 1, 0, 0, 0, 1, 1, 0, 0;   // a cyclic permutation
    r[2] << -1, 0, 0, 0, -1, 0, 0, 0, 1;  // a half turn about z
    r[3] << 0, -1, 0, 1, 0, 0, 0, 0, 1;   // a quarter turn about z
    return r;
  }();
  int touching = 0, overlapping = 0;
  for (int i = 0; i < 20000; ++i) {
    Obb box;
    box.axes = axes[static_cast<std::size_t>(i % 4)];
    const auto draw = [&](std::uniform_int_distribution<int>& d, double unit) {
      Vector3d x;
      for (int k = 0; k < 3; ++k) x[k] = unit * d(rng);
      return x;
    };
    box.centre = draw(coordinate, 0.125);
    box.half_extents = draw(extent, 0.25);
    const auto point = [&] { return draw(coordinate, 0.25); };
    Vector3d a = point(), b = point(), c = point();
    if (kind(rng) == 0) c = b;  // a segment
    const int expected = reference_overlap(box, a, b, c, 1e-9);
    const bool got = overlaps(box, a, b, c);
    if (expected < 0) {
      ++touching;
      EXPECT_TRUE(got) << "a touching case " << i << " is not an overlap";
    } else {
      overlapping += expected;
      EXPECT_EQ(got, expected == 1) << "case " << i;
    }
    if (testing::Test::HasFailure()) break;
  }
  std::printf("[ overlap  ] grid cases: %d touching, %d overlapping of 20000\n", touching, overlapping);
  EXPECT_GT(touching, 200);
}

TEST(CollideOverlap, HandCasesDegenerateAndParallel) {
  Obb box;
  box.half_extents = Vector3d(1, 2, 3);
  // a segment along x beside the box: apart, touching, through
  EXPECT_FALSE(overlaps(box, {-5, 2.5, 0}, {5, 2.5, 0}, {5, 2.5, 0}));
  EXPECT_TRUE(overlaps(box, {-5, 2, 0}, {5, 2, 0}, {5, 2, 0}));
  EXPECT_TRUE(overlaps(box, {-5, 1, 1}, {5, 1, 1}, {-5, 1, 1}));
  // a segment along a diagonal past a corner (only a cross axis separates it)
  EXPECT_FALSE(overlaps(box, {2.1, 0, 3}, {0, 4.1, 3}, {2.1, 0, 3}));
  EXPECT_TRUE(overlaps(box, {2.0, 0, 3}, {0, 4.0, 3}, {0, 4.0, 3}));
  // points
  EXPECT_TRUE(overlaps(box, {1, 2, 3}, {1, 2, 3}, {1, 2, 3}));
  EXPECT_FALSE(overlaps(box, {1, 2, 3.0001}, {1, 2, 3.0001}, {1, 2, 3.0001}));
  // a triangle in the plane of a face, beside the face, touching it, over it
  EXPECT_FALSE(overlaps(box, {1.5, 0, 3}, {4, 0, 3}, {4, 1, 3}));
  EXPECT_TRUE(overlaps(box, {1, 0, 3}, {4, 0, 3}, {4, 1, 3}));
  EXPECT_TRUE(overlaps(box, {0, 0, 3}, {4, 0, 3}, {4, 1, 3}));
  // a large triangle whose plane passes near a corner, every vertex outside (only its normal separates)
  const Vector3d n = Vector3d(1, 2, 3).normalized();
  const double reach = n.cwiseAbs().dot(box.half_extents);  // the box's radius along n
  const Vector3d u = n.unitOrthogonal(), v = n.cross(u);
  for (const double gap : {1e-6, 0.0, -1e-6}) {
    const Vector3d o = (reach + gap) * n;
    EXPECT_EQ(overlaps(box, o + 20 * u, o - 10 * u + 17 * v, o - 10 * u - 17 * v), gap <= 0.0) << gap;
  }
  // a sliver of zero area and a triangle with a zero edge: no NaN, the segment's answer
  EXPECT_TRUE(overlaps(box, {-9, 0, 0}, {9, 0, 0}, {0, 0, 0}));
  EXPECT_FALSE(overlaps(box, {-9, 0, 3.5}, {9, 0, 3.5}, {0, 0, 3.5}));
  // edges a hair off a box axis (their cross axes nearly zero): the answers of the parallel ones
  for (const double tilt : {1e-15, 1e-13, 1e-11}) {
    EXPECT_FALSE(overlaps(box, {-5, 2.5, 0}, {5, 2.5 + tilt, 0}, {5, 2.5, tilt})) << tilt;
    EXPECT_TRUE(overlaps(box, {-5, 1.5, 0}, {5, 1.5 + tilt, 0}, {5, 1.5, tilt})) << tilt;
    EXPECT_TRUE(overlaps(box, {0, 2, 3}, {5, 2 + tilt, 3}, {5, 2, 3 + tilt})) << tilt;  // a corner on an edge
    // apart by 0.2 tilt (the edge's line touches it): below the bound the sliver counts as touching
    if (tilt > 1e-12) {
      EXPECT_FALSE(overlaps(box, {-5, 2, 3}, {5, 2 + tilt, 3}, {5, 2, 3 + tilt})) << tilt;
    }
  }
  // rotated: a box turned 45 degrees about z, a point just outside its edge and one on it
  Obb turned;
  turned.axes = Eigen::AngleAxisd(M_PI / 4, Vector3d::UnitZ()).toRotationMatrix();
  turned.half_extents = Vector3d(1, 1, 1);
  const Vector3d p(std::sqrt(2.0) + 1e-9, 0, 0);
  EXPECT_FALSE(overlaps(turned, p, p, p));
  EXPECT_TRUE(overlaps(turned, {0, 0, 0}, p, p));
}

// the closed boxes' reference: the oriented box's 12 face triangles clipped by the aligned box, or the
// aligned box's centre inside the oriented one (the aligned box within it); an aligned box flat in
// some axis is a rectangle, a segment or a point instead, clipped by the oriented box's slabs
int reference_box_overlap(const Obb& box, const Eigen::AlignedBox3d& aabb, double tolerance) {
  const Vector3d centre = aabb.center(), half = aabb.sizes() / 2;
  const int flat = static_cast<int>((half.array() == 0.0).count());
  const auto check = [&](double grow) {
    if (flat > 0) {
      // the aligned box's corners (those along a flat axis coincide) in cyclic order in its plane
      int i = 0, j = 1;
      if (flat == 1) {
        int k = 0;
        half.minCoeff(&k);
        i = (k + 1) % 3, j = (k + 2) % 3;
      }
      std::vector<Vector3d> polygon;
      for (const auto& [si, sj] : std::array<std::pair<double, double>, 4>{{{-1, -1}, {1, -1}, {1, 1}, {-1, 1}}}) {
        Vector3d x = centre;
        x[i] += si * half[i];
        x[j] += sj * half[j];
        polygon.push_back(x);
      }
      return clip_survives(polygon, box.centre, box.axes, box.half_extents + Vector3d::Constant(grow));
    }
    const Vector3d reach = half + Vector3d::Constant(grow);
    for (int axis = 0; axis < 3; ++axis)
      for (const int side : {0, 1}) {
        // the face's corners: those with bit `axis` equal to side, in cyclic order
        const int i = (axis + 1) % 3, j = (axis + 2) % 3;
        std::array<Vector3d, 4> q;
        const std::array<int, 4> bits_i{0, 1, 1, 0}, bits_j{0, 0, 1, 1};
        for (int c = 0; c < 4; ++c) q[c] = box.corner(side << axis | bits_i[c] << i | bits_j[c] << j);
        if (clip_survives({q[0], q[1], q[2]}, centre, Matrix3d::Identity(), reach) ||
            clip_survives({q[0], q[2], q[3]}, centre, Matrix3d::Identity(), reach))
          return true;
      }
    const Vector3d l = box.to_local(centre);
    return (l.cwiseAbs().array() <= box.half_extents.array() + grow).all();
  };
  if (check(-tolerance)) return 1;
  if (!check(tolerance)) return 0;
  return -1;
}

TEST(CollideOverlap, BoxesAgreeWithClippingOnRandomCases) {
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::uniform_int_distribution<int> flat(0, 7);
  const int cases = 30000;
  int overlapping = 0, near_touching = 0, wrong = 0, degenerate = 0, overlapping_degenerate = 0;
  for (int i = 0; i < cases; ++i) {
    Obb box;
    box.axes = random_rotation(rng);
    for (int k = 0; k < 3; ++k) box.half_extents[k] = log_uniform(rng, 0.02, 2.0);
    Vector3d half;
    for (int k = 0; k < 3; ++k) half[k] = log_uniform(rng, 0.01, 1.5);
    const int f = flat(rng);
    if (f < 3) half[f] = 0.0;                  // a rectangle
    if (f == 3) half.setZero();                // a point
    if (f == 4) half[0] = 0.0, half[2] = 0.0;  // a segment
    Vector3d centre;
    const Vector3d reach = bounding_box(box).sizes() / 2;
    for (int k = 0; k < 3; ++k) centre[k] = u(rng) * (reach[k] + half[k]) * 0.8;
    const Eigen::AlignedBox3d aabb(centre - half, centre + half);
    const int expected = reference_box_overlap(box, aabb, 1e-9 * (reach.norm() + centre.norm()));
    if (expected < 0) {
      ++near_touching;
      continue;
    }
    overlapping += expected;
    degenerate += f < 5;
    overlapping_degenerate += f < 5 && expected;
    if (overlaps(box, aabb) != (expected == 1) && ++wrong <= 5)
      ADD_FAILURE() << "case " << i << " (flat " << f << "): overlaps() says " << !expected;
  }
  std::printf("[ overlap  ] boxes: %d of %d random cases overlap (%d of %d flat ones), %d near touching set apart\n",
              overlapping, cases, overlapping_degenerate, degenerate, near_touching);
  EXPECT_EQ(wrong, 0);
  EXPECT_GT(overlapping, cases / 4);
  EXPECT_LT(overlapping, cases * 3 / 4);
  EXPECT_LT(near_touching, cases / 1000);
  // an empty aligned box overlaps nothing
  Eigen::AlignedBox3d empty;
  empty.setEmpty();
  EXPECT_FALSE(overlaps(Obb{{0, 0, 0}, Matrix3d::Identity(), {1, 1, 1}}, empty));
}

TEST(CollideOverlap, BoundingBoxHoldsTheCornersTightly) {
  std::mt19937_64 rng(3);
  for (int i = 0; i < 1000; ++i) {
    Obb box;
    box.axes = random_rotation(rng);
    box.centre = Vector3d::Random();
    for (int k = 0; k < 3; ++k) box.half_extents[k] = log_uniform(rng, 0.01, 2.0);
    const Eigen::AlignedBox3d bb = bounding_box(box);
    Eigen::AlignedBox3d corners;
    corners.setEmpty();
    for (int c = 0; c < 8; ++c) corners.extend(box.corner(c));
    EXPECT_LT((bb.min() - corners.min()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((bb.max() - corners.max()).cwiseAbs().maxCoeff(), 1e-12);
  }
}

// distance from p to the (possibly degenerate) triangle: to its plane inside it, else to its edges
double distance_to_triangle(const Vector3d& p, const Vector3d& a, const Vector3d& b, const Vector3d& c) {
  const auto segment = [&](const Vector3d& s, const Vector3d& e) {
    const Vector3d d = e - s;
    const double t = d.squaredNorm() > 0 ? std::clamp((p - s).dot(d) / d.squaredNorm(), 0.0, 1.0) : 0.0;
    return (s + t * d - p).norm();
  };
  double best = std::min({segment(a, b), segment(b, c), segment(c, a)});
  const Vector3d n = (b - a).cross(c - a);
  if (n.norm() > 1e-9 * (b - a).norm() * (c - a).norm()) {
    const double area = n.squaredNorm();
    const double u = n.dot((b - p).cross(c - p)) / area, v = n.dot((c - p).cross(a - p)) / area;
    if (u >= 0 && v >= 0 && u + v <= 1) best = std::min(best, std::abs(n.normalized().dot(p - a)));
  }
  return best;
}

TEST(CollideIntersection, PointsLieOnTheSurfaceAndTheTriangle) {
  std::mt19937_64 rng(5);
  int checked = 0, crossing = 0, points = 0, far = 0, inside = 0;
  for (int i = 0; i < 40000; ++i) {
    const Case k = random_case(rng);
    const double scale = scale_of(k), tolerance = 1e-9 * scale;
    const IntersectionPoints ip = intersection_points(k.box, k.a, k.b, k.c);
    ASSERT_LE(ip.count, IntersectionPoints::kMax);
    for (int j = 0; j < ip.count; ++j) {
      const Vector3d& p = ip.points[static_cast<std::size_t>(j)];
      const Vector3d l = k.box.to_local(p);
      const Vector3d over = l.cwiseAbs() - k.box.half_extents;  // <= 0 inside, 0 on a face
      EXPECT_LE(over.maxCoeff(), tolerance) << "case " << i << ": a point outside the box";
      EXPECT_GE(over.maxCoeff(), -tolerance) << "case " << i << ": a point inside the box, off its surface";
      EXPECT_LE(distance_to_triangle(p, k.a, k.b, k.c), tolerance) << "case " << i << ": a point off the triangle";
      // barycentric coordinates of a proper triangle
      const Vector3d n = (k.b - k.a).cross(k.c - k.a);
      if (n.norm() > 1e-3 * (k.b - k.a).norm() * (k.c - k.a).norm()) {  // (ill-conditioned for slivers)
        const double area = n.squaredNorm();
        const double u = n.dot((k.b - p).cross(k.c - p)) / area, v = n.dot((k.c - p).cross(k.a - p)) / area;
        EXPECT_GE(u, -1e-9);
        EXPECT_GE(v, -1e-9);
        EXPECT_GE(1 - u - v, -1e-9);
      }
    }
    points += ip.count;
    ++checked;
    // none when apart or inside, some when the triangle crosses the box's surface
    const std::vector<Vector3d> triangle{k.a, k.b, k.c};
    const Vector3d grow = Vector3d::Constant(tolerance);
    const bool meets_inner = clip_survives(triangle, k.box.centre, k.box.axes, k.box.half_extents - grow);
    const bool meets_outer = clip_survives(triangle, k.box.centre, k.box.axes, k.box.half_extents + grow);
    int in = 0, out = 0;
    for (const Vector3d* p : {&k.a, &k.b, &k.c}) {
      const Vector3d over = k.box.to_local(*p).cwiseAbs() - k.box.half_extents;
      in += over.maxCoeff() < -tolerance;
      out += over.maxCoeff() > tolerance;
    }
    // each edge from a vertex inside to one outside has a point on it; each edge through the box
    // with both ends outside has two
    const std::array<const Vector3d*, 3> corners{&k.a, &k.b, &k.c};
    for (int e = 0; e < 3; ++e) {
      const Vector3d &s = *corners[e], &t = *corners[(e + 1) % 3];
      const auto side = [&](const Vector3d& p) {
        const double over = (k.box.to_local(p).cwiseAbs() - k.box.half_extents).maxCoeff();
        return over < -tolerance ? -1 : over > tolerance ? 1 : 0;
      };
      int on_edge = 0;
      for (int j = 0; j < ip.count; ++j) on_edge += distance_to_triangle(ip.points[j], s, t, t) <= tolerance;
      if (side(s) * side(t) == -1) {
        EXPECT_GE(on_edge, 1) << "case " << i << ": no point where an edge crosses the surface";
      }
      if (side(s) == 1 && side(t) == 1 && clip_survives({s, t}, k.box.centre, k.box.axes, k.box.half_extents - grow)) {
        EXPECT_GE(on_edge, 2) << "case " << i << ": an edge through the box enters or leaves nowhere";
      }
    }
    if (!meets_outer) {
      ++far;
      EXPECT_EQ(ip.count, 0) << "case " << i << ": points of a triangle apart from the box";
    } else if (in == 3) {
      ++inside;
      EXPECT_EQ(ip.count, 0) << "case " << i << ": points of a triangle inside the box";
    } else if (meets_inner && out > 0) {
      ++crossing;
      EXPECT_GT(ip.count, 0) << "case " << i << " (kind " << k.kind << "): no point of a triangle crossing the surface";
    }
    if (testing::Test::HasFailure()) break;
  }
  std::printf("[ points   ] %d cases: %d crossing the surface (%d points in all), %d apart, %d inside\n", checked,
              crossing, points, far, inside);
  EXPECT_GT(crossing, 10000);
  EXPECT_GT(inside, 500);
  EXPECT_GT(far, 10000);
}

TEST(CollideIntersection, HandCases) {
  Obb box;
  box.half_extents = Vector3d(1, 1, 1);
  const auto sorted = [](const IntersectionPoints& ip) {
    std::vector<std::array<double, 3>> v;
    for (int j = 0; j < ip.count; ++j) v.push_back({ip.points[j].x(), ip.points[j].y(), ip.points[j].z()});
    std::sort(v.begin(), v.end());
    return v;
  };
  // a triangle in the mid plane from the centre: two edges leave, one box edge crosses it
  using P = std::vector<std::array<double, 3>>;
  EXPECT_EQ(sorted(intersection_points(box, {0, 0, 0}, {3, 0, 0}, {0, 3, 0})), (P{{0, 1, 0}, {1, 0, 0}, {1, 1, 0}}));
  // an edge through the box: enters and leaves
  EXPECT_EQ(sorted(intersection_points(box, {-2, 0.5, 0.5}, {2, 0.5, 0.5}, {0, 0.5, 5})),
            (P{{-1, 0.5, 0.5}, {-1, 0.5, 1}, {1, 0.5, 0.5}, {1, 0.5, 1}}));  // and two box edges cross it
  // an edge lying in a face: the ends of its part in the face
  const IntersectionPoints in_face = intersection_points(box, {-0.5, 0, 1}, {3, 0, 1}, {3, 0, 4});
  const auto has = [](const IntersectionPoints& ip, const Vector3d& x) {
    for (int j = 0; j < ip.count; ++j)
      if ((ip.points[j] - x).norm() < 1e-12) return true;
    return false;
  };
  EXPECT_TRUE(has(in_face, {-0.5, 0, 1}));
  EXPECT_TRUE(has(in_face, {1, 0, 1}));
  // inside, apart
  EXPECT_EQ(intersection_points(box, {0, 0, 0}, {0.5, 0, 0}, {0, 0.5, 0}).count, 0);
  EXPECT_EQ(intersection_points(box, {2, 0, 0}, {3, 0, 0}, {2, 1, 0}).count, 0);
  // a point on a face, a degenerate triangle through the box
  const IntersectionPoints point = intersection_points(box, {1, 0, 0}, {1, 0, 0}, {1, 0, 0});
  EXPECT_EQ(point.count, 3);  // once per (zero) edge
  for (int j = 0; j < point.count; ++j) EXPECT_EQ(point.points[j], Vector3d(1, 0, 0));
  EXPECT_EQ(sorted(intersection_points(box, {0, 0, -3}, {0, 0, 3}, {0, 0, 3})), (P{{0, 0, -1}, {0, 0, -1}, {0, 0, 1}, {0, 0, 1}}));
}

TEST(CollideDistance, HandCases) {
  // a box centred at (1, 2, 3), turned a quarter about z: its axis 0 along world y
  Obb box;
  box.centre = Vector3d(1, 2, 3);
  box.axes = Eigen::AngleAxisd(M_PI / 2, Vector3d::UnitZ()).toRotationMatrix();
  box.half_extents = Vector3d(1, 2, 3);  // world reach: x 2, y 1, z 3
  // inside
  const Vector3d inside(1.5, 2.25, 3.5);
  EXPECT_EQ(closest_point(box, inside), inside);
  EXPECT_EQ(distance(box, inside), 0.0);
  Exit e = nearest_exit(box, inside);
  EXPECT_NEAR(e.depth, 0.75, 1e-12);  // out through y = 3
  EXPECT_LT((e.point - Vector3d(1.5, 3, 3.5)).norm(), 1e-12);
  EXPECT_LT((e.normal - Vector3d(0, 1, 0)).norm(), 1e-12);
  // on a face
  const Vector3d on(3, 2.5, 4);
  EXPECT_NEAR(distance(box, on), 0.0, 1e-12);
  e = nearest_exit(box, on);
  EXPECT_NEAR(e.depth, 0.0, 1e-12);
  EXPECT_LT((e.point - on).norm(), 1e-12);
  EXPECT_LT((e.normal - Vector3d(1, 0, 0)).norm(), 1e-12);
  // outside near the corner (3, 3, 6)
  const Vector3d out(3.3, 3.4, 7.2);
  EXPECT_LT((closest_point(box, out) - Vector3d(3, 3, 6)).norm(), 1e-12);
  EXPECT_NEAR(distance(box, out), std::sqrt(0.09 + 0.16 + 1.44), 1e-12);
  e = nearest_exit(box, out);
  EXPECT_EQ(e.depth, 0.0);
  EXPECT_LT((e.point - Vector3d(3, 3, 6)).norm(), 1e-12);
  EXPECT_LT((e.normal - Vector3d(0.3, 0.4, 1.2).normalized()).norm(), 1e-12);
  // outside a face: the closest point straight below
  EXPECT_LT((closest_point(box, {1.5, 2.5, -1}) - Vector3d(1.5, 2.5, 0)).norm(), 1e-12);
  EXPECT_NEAR(distance(box, {1.5, 2.5, -1}), 1.0, 1e-12);
  // the tool: the nearest of its boxes, 0 inside one
  Tool probe = make_probe();
  probe.pose.position = Vector3d(0, 0, 0.5);
  EXPECT_EQ(distance(probe, {0, 0, 0.505}), 0.0);
  EXPECT_NEAR(distance(probe, {0, 0, 0.49}), 0.01, 1e-12);                   // below the tip
  EXPECT_NEAR(distance(probe, {0.01, 0, 0.6}), 0.01 - 0.003, 1e-12);         // beside the shaft
  EXPECT_NEAR(distance(probe, {0.01, 0, 0.505}), 0.01 - 0.002, 1e-12);       // beside the tip
}

TEST(CollideDistance, RandomPointsAgainstProjectionsAndSamples) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int i = 0; i < 300; ++i) {
    Obb box;
    box.axes = random_rotation(rng);
    box.centre = Vector3d(u(rng), u(rng), u(rng));
    for (int k = 0; k < 3; ++k) box.half_extents[k] = log_uniform(rng, 0.05, 1.0);
    const Vector3d& h = box.half_extents;
    Vector3d l;
    for (int k = 0; k < 3; ++k) l[k] = u(rng) * 2.0 * h[k];
    const Vector3d p = box.centre + box.axes * l;
    const double d = distance(box, p);
    const Vector3d q = closest_point(box, p);
    // the closest point: in the box, at the distance, and p - q makes an obtuse angle with the box
    const Vector3d lq = box.to_local(q);
    EXPECT_LE((lq.cwiseAbs() - h).maxCoeff(), 1e-12);
    EXPECT_NEAR((p - q).norm(), d, 1e-12);
    for (int c = 0; c < 8; ++c) EXPECT_LE((p - q).dot(box.corner(c) - q), 1e-12);
    // the distance against dense samples of the surface (inside: 0; outside, the samples' minimum
    // is at most a half cell diagonal above it)
    const int n = 40;
    double sampled = INFINITY, spacing = 0.0;
    for (int axis = 0; axis < 3; ++axis)
      for (const double side : {-1.0, 1.0}) {
        const int a = (axis + 1) % 3, b = (axis + 2) % 3;
        spacing = std::max({spacing, 2 * h[a] / n, 2 * h[b] / n});
        for (int s = 0; s <= n; ++s)
          for (int t = 0; t <= n; ++t) {
            Vector3d x;
            x[axis] = side * h[axis];
            x[a] = -h[a] + 2 * h[a] * s / n;
            x[b] = -h[b] + 2 * h[b] * t / n;
            sampled = std::min(sampled, (box.centre + box.axes * x - p).norm());
          }
      }
    if (box.contains(p)) {
      EXPECT_EQ(d, 0.0);
    } else {
      EXPECT_LE(d, sampled + 1e-12);
      EXPECT_GE(d, sampled - spacing);
    }
    // the nearest exit
    const Exit e = nearest_exit(box, p);
    EXPECT_NEAR(e.normal.norm(), 1.0, 1e-12);
    const Vector3d le = box.to_local(e.point);
    EXPECT_LE((le.cwiseAbs() - h).maxCoeff(), 1e-12);
    if (box.contains(p)) {
      // on the face of least depth, straight out of p
      const double depth = (h - l.cwiseAbs()).minCoeff();
      EXPECT_NEAR(e.depth, depth, 1e-12);
      EXPECT_NEAR((e.point - p).norm(), depth, 1e-12);
      EXPECT_GE((le.cwiseAbs() - h).maxCoeff(), -1e-12);  // on the surface
      EXPECT_NEAR((e.point - p).dot(e.normal), depth, 1e-12);
      EXPECT_LE(depth, sampled + 1e-12);
      EXPECT_GE(depth, sampled - spacing);
    } else {
      EXPECT_EQ(e.depth, 0.0);
      EXPECT_LT((e.point - q).norm(), 1e-12);
      EXPECT_LT((e.normal - (p - q).normalized()).norm(), 1e-9);
    }
  }
}

}  // namespace
}  // namespace viscera
