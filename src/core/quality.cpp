// SPDX-License-Identifier: GPL-3.0-or-later
// Shape quality of tetrahedra: radius-edge ratio and dihedral angles.

#include "viscera/quality.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <sstream>
#include <stdexcept>

#include <Eigen/Geometry>

namespace viscera {

namespace {
// A tet whose edges' products overflow or underflow is measured scaled to unit size: the circumcentre's
// numerator and the dihedral angles' cross products go as the fourth power of the size, beyond about
// 1e77 m or below 1e-77 m (at 1e200 m its dihedral angles came out 45 degrees where they are 54.7, its
// radius-edge ratio inf, its circumcentre NaN). Edge vectors beyond 1e60 m or below 1e-60 m are scaled;
// others are measured as they are, bit for bit. Returns the scale, 1 for none.
double scale_of(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c, const Eigen::Vector3d& d) {
  const double size = std::max({(b - a).cwiseAbs().maxCoeff(), (c - a).cwiseAbs().maxCoeff(), (d - a).cwiseAbs().maxCoeff()});
  return size > 1e60 || (size < 1e-60 && size > 0.0) ? size : 1.0;
}
}  // namespace

Eigen::Vector3d circumcentre(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                             const Eigen::Vector3d& d) {
  if (const double scale = scale_of(a, b, c, d); scale != 1.0 && std::isfinite(scale))
    return a + scale * circumcentre(Eigen::Vector3d::Zero(), (b - a) / scale, (c - a) / scale, (d - a) / scale);
  // relative to a: (|u|^2 v x w + |v|^2 w x u + |w|^2 u x v) / (2 u . (v x w))
  const Eigen::Vector3d u = b - a, v = c - a, w = d - a;
  const double det = 2.0 * u.dot(v.cross(w));
  if (det == 0.0) return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  return a + (u.squaredNorm() * v.cross(w) + v.squaredNorm() * w.cross(u) + w.squaredNorm() * u.cross(v)) / det;
}

double radius_edge_ratio(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                         const Eigen::Vector3d& d) {
  if (const double scale = scale_of(a, b, c, d); scale != 1.0 && std::isfinite(scale))
    return radius_edge_ratio(Eigen::Vector3d::Zero(), (b - a) / scale, (c - a) / scale, (d - a) / scale);
  const double shortest = std::sqrt(std::min({(b - a).squaredNorm(), (c - a).squaredNorm(), (d - a).squaredNorm(),
                                              (c - b).squaredNorm(), (d - b).squaredNorm(), (d - c).squaredNorm()}));
  if (shortest == 0.0) return std::numeric_limits<double>::infinity();
  const double ratio = (circumcentre(a, b, c, d) - a).norm() / shortest;
  return std::isfinite(ratio) ? ratio : std::numeric_limits<double>::infinity();
}

Eigen::Matrix<double, 6, 1> dihedral_angles_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                                const Eigen::Vector3d& c, const Eigen::Vector3d& d) {
  if (const double scale = scale_of(a, b, c, d); scale != 1.0 && std::isfinite(scale))
    return dihedral_angles_deg(Eigen::Vector3d::Zero(), (b - a) / scale, (c - a) / scale, (d - a) / scale);
  const std::array<const Eigen::Vector3d*, 4> p{&a, &b, &c, &d};
  // edge (i, j) and the two other corners (k, l)
  static constexpr int kEdges[6][4] = {{0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2},
                                       {1, 2, 0, 3}, {1, 3, 0, 2}, {2, 3, 0, 1}};
  Eigen::Matrix<double, 6, 1> out;
  for (int e = 0; e < 6; ++e) {
    const auto [i, j, k, l] = kEdges[e];
    const Eigen::Vector3d edge = (*p[j] - *p[i]).normalized();
    // the directions to k and l perpendicular to the edge; their angle is the dihedral angle
    Eigen::Vector3d s = *p[k] - *p[i], t = *p[l] - *p[i];
    s -= s.dot(edge) * edge;
    t -= t.dot(edge) * edge;
    out[e] = std::atan2(s.cross(t).norm(), s.dot(t)) * 180.0 / std::numbers::pi;
  }
  return out;
}

TetQuality tet_quality(const TetMesh& mesh) {
  if (mesh.tets.rows() == 0) throw std::invalid_argument("tet_quality of a mesh without tets");
  const Eigen::Index nv = mesh.vertices.rows();
  TetQuality q{180.0, 0.0, 0.0};
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t) {
    for (int a = 0; a < 4; ++a)
      if (mesh.tets(t, a) < 0 || mesh.tets(t, a) >= nv) {
        std::ostringstream s;
        s << "tet " << t << " has vertex index " << mesh.tets(t, a) << " out of range [0, " << nv << ")";
        throw std::invalid_argument(s.str());
      }
    const Eigen::Vector3d a = mesh.vertices.row(mesh.tets(t, 0)), b = mesh.vertices.row(mesh.tets(t, 1)),
                          c = mesh.vertices.row(mesh.tets(t, 2)), d = mesh.vertices.row(mesh.tets(t, 3));
    if (!(a.allFinite() && b.allFinite() && c.allFinite() && d.allFinite())) {  // (it gave min 180 > max 0 degrees)
      std::ostringstream s;
      s << "tet " << t << " has a vertex whose coordinates are not finite";
      throw std::invalid_argument(s.str());
    }
    const auto angles = dihedral_angles_deg(a, b, c, d);
    q.min_dihedral_deg = std::min(q.min_dihedral_deg, angles.minCoeff());
    q.max_dihedral_deg = std::max(q.max_dihedral_deg, angles.maxCoeff());
    q.max_radius_edge = std::max(q.max_radius_edge, radius_edge_ratio(a, b, c, d));
  }
  return q;
}

}  // namespace viscera
