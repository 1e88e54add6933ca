// SPDX-License-Identifier: GPL-3.0-or-later
// Generated rest meshes: boxes and the two-resolution block. The only CGAL user so far.

#include "viscera/meshes.hpp"

#include <array>
#include <cmath>
#include <map>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <CGAL/Delaunay_triangulation_3.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Triangulation_vertex_base_with_info_3.h>

#include "../core/names.hpp"

namespace viscera {

namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using VertexBase = CGAL::Triangulation_vertex_base_with_info_3<int, Kernel>;
using Tds = CGAL::Triangulation_data_structure_3<VertexBase>;
using Delaunay = CGAL::Delaunay_triangulation_3<Kernel, Tds>;

// points on an integer lattice (units of `unit` metres), each once
using LatticePoint = std::array<int, 3>;

// the side must make a mesh that validates: its volume finite, the smallest tet's (a 48th of a
// cube of side / 2n at most) a normal double
void check_side(double side, int n) {
  std::ostringstream s;
  if (!(std::isfinite(side) && side > 0.0)) {
    s << "side must be finite and positive, got " << side << " m";
    throw std::invalid_argument(s.str());
  }
  const double unit = side / (2.0 * n);
  if (!std::isfinite(side * side * side) || !std::isnormal(unit * unit * unit / 48.0)) {
    s << "side " << side << " m is beyond what double can mesh (its tet volumes would "
      << (std::isfinite(side * side * side) ? "underflow" : "overflow") << ")";
    throw std::invalid_argument(s.str());
  }
}

// corners and centres of the cubes of size `step` (lattice units) filling [x0, x1] x [0, full]^2, and
// the centres of their faces on the boundary of the cube [0, full]^3: without those, the Delaunay
// tetrahedralisation splits each boundary square along one diagonal (CGAL's symbolic perturbation
// picks the same one everywhere), and the block leans sideways under its own weight.
void add_bcc(std::set<LatticePoint>& points, int x0, int x1, int full, int step) {
  const int half = step / 2;
  for (int x = x0; x <= x1; x += step)
    for (int y = 0; y <= full; y += step)
      for (int z = 0; z <= full; z += step) {
        points.insert({x, y, z});
        if (x == x1 || y == full || z == full) continue;
        points.insert({x + half, y + half, z + half});
        // boundary face centres of this cube
        if (x == 0) points.insert({0, y + half, z + half});
        if (x + step == full) points.insert({full, y + half, z + half});
        if (y == 0) points.insert({x + half, 0, z + half});
        if (y + step == full) points.insert({x + half, full, z + half});
        if (z == 0) points.insert({x + half, y + half, 0});
        if (z + step == full) points.insert({x + half, y + half, full});
      }
}

// the tets of the Delaunay tetrahedralisation of lattice points (indices into `points`), taken on
// the integer coordinates themselves: lattice points are cospherical in groups, and scaled by a unit
// that is not a power of two they would be so only up to rounding, which would then pick the tets
// (the layout would depend on the mesh's size). Exact, the ties go to CGAL's symbolic perturbation,
// which depends on the points' order alone.
std::vector<std::array<int, 4>> delaunay(const std::vector<LatticePoint>& points) {
  std::vector<std::pair<Kernel::Point_3, int>> input;
  input.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    const auto& p = points[i];
    input.emplace_back(Kernel::Point_3(p[0], p[1], p[2]), static_cast<int>(i));
  }
  const Delaunay dt(input.begin(), input.end());
  std::vector<std::array<int, 4>> tets;
  tets.reserve(dt.number_of_finite_cells());
  for (auto cell = dt.finite_cells_begin(); cell != dt.finite_cells_end(); ++cell)
    tets.push_back({cell->vertex(0)->info(), cell->vertex(1)->info(), cell->vertex(2)->info(), cell->vertex(3)->info()});
  return tets;
}

// Delaunay-tetrahedralises the points with coordinate `axis` <= plane of the lattice points and
// mirrors the result across that plane, for each (axis, plane) in turn. Lattice point sets have
// cospherical points, which CGAL resolves by a symbolic perturbation that favours one direction; the
// mirrors make the mesh symmetric, so a symmetric load cannot make it lean. The triangulation of a
// mirror plane is its own image, so the two halves conform.
TetMesh symmetric_delaunay(const std::set<LatticePoint>& points, const std::vector<std::pair<int, int>>& mirrors,
                           double unit) {
  std::vector<LatticePoint> part;
  for (const auto& p : points) {
    bool inside = true;
    for (const auto& [axis, plane] : mirrors) inside = inside && p[axis] <= plane;
    if (inside) part.push_back(p);
  }
  std::vector<std::array<int, 4>> tets = delaunay(part);
  for (const auto& [axis, plane] : mirrors) {
    // the mirror image of every point off the plane
    std::map<LatticePoint, int> index;
    for (std::size_t i = 0; i < part.size(); ++i) index[part[i]] = static_cast<int>(i);
    const std::size_t n = part.size();
    std::vector<int> image(n);
    for (std::size_t i = 0; i < n; ++i) {
      LatticePoint q = part[i];
      q[axis] = 2 * plane - q[axis];
      const auto found = index.find(q);
      if (found != index.end()) {
        image[i] = found->second;
      } else {
        image[i] = static_cast<int>(part.size());
        index[q] = image[i];
        part.push_back(q);
      }
    }
    const std::size_t nt = tets.size();
    for (std::size_t t = 0; t < nt; ++t) {
      const auto& k = tets[t];
      tets.push_back({image[k[0]], image[k[2]], image[k[1]], image[k[3]]});  // a mirror flips orientation
    }
  }
  TetMesh out;
  out.vertices.resize(static_cast<Eigen::Index>(part.size()), 3);
  for (std::size_t i = 0; i < part.size(); ++i)
    out.vertices.row(static_cast<Eigen::Index>(i)) << part[i][0] * unit, part[i][1] * unit, part[i][2] * unit;
  out.tets.resize(static_cast<Eigen::Index>(tets.size()), 4);
  for (std::size_t t = 0; t < tets.size(); ++t)
    for (int a = 0; a < 4; ++a) out.tets(static_cast<Eigen::Index>(t), a) = tets[t][a];
  // CGAL's positive orientation is ours; make sure of it
  for (Eigen::Index k = 0; k < out.tets.rows(); ++k) {
    const auto r = out.tets.row(k);
    if (signed_volume(out.vertices.row(r[0]), out.vertices.row(r[1]), out.vertices.row(r[2]),
                      out.vertices.row(r[3])) < 0.0)
      std::swap(out.tets(k, 2), out.tets(k, 3));
  }
  return out;
}

// n^3 cubes, each in 5 tets, the split alternating with the parity of the cube
TetMesh five_tet_box(int n, double side) {
  TetMesh mesh;
  const int m = n + 1;
  const double h = side / n;
  mesh.vertices.resize(static_cast<Eigen::Index>(m) * m * m, 3);
  auto id = [m](int x, int y, int z) { return x + m * (y + m * z); };
  for (int z = 0; z < m; ++z)
    for (int y = 0; y < m; ++y)
      for (int x = 0; x < m; ++x) mesh.vertices.row(id(x, y, z)) << x * h, y * h, z * h;
  // corner c = dx + 2 dy + 4 dz
  static constexpr int kEven[5][4] = {{1, 2, 4, 7}, {0, 1, 2, 4}, {3, 1, 2, 7}, {5, 1, 4, 7}, {6, 2, 4, 7}};
  static constexpr int kOdd[5][4] = {{0, 3, 5, 6}, {1, 0, 3, 5}, {2, 0, 3, 6}, {4, 0, 5, 6}, {7, 3, 5, 6}};
  mesh.tets.resize(static_cast<Eigen::Index>(n) * n * n * 5, 4);
  Eigen::Index t = 0;
  for (int z = 0; z < n; ++z)
    for (int y = 0; y < n; ++y)
      for (int x = 0; x < n; ++x) {
        const auto& split = (x + y + z) % 2 == 0 ? kEven : kOdd;
        for (const auto& tet : split) {
          for (int a = 0; a < 4; ++a) {
            const int c = tet[a];
            mesh.tets(t, a) = id(x + (c & 1), y + ((c >> 1) & 1), z + ((c >> 2) & 1));
          }
          const auto r = mesh.tets.row(t);
          if (signed_volume(mesh.vertices.row(r[0]), mesh.vertices.row(r[1]), mesh.vertices.row(r[2]),
                            mesh.vertices.row(r[3])) < 0.0)
            std::swap(mesh.tets(t, 2), mesh.tets(t, 3));
          ++t;
        }
      }
  return mesh;
}

}  // namespace

constexpr detail::NameTable<BoxLayout, 2> kLayouts{{{"bcc", BoxLayout::bcc}, {"five", BoxLayout::five}}};

BoxLayout box_layout_from_name(std::string_view n) { return detail::from_name(n, kLayouts, "box layout"); }
const char* name(BoxLayout layout) { return detail::name_of(layout, kLayouts); }

TetMesh box(int n, double side, BoxLayout layout) {
  if (n < 1 || n > 128) throw std::invalid_argument("box resolution n must be in [1, 128], got " + std::to_string(n));
  check_side(side, n);
  detail::check_named(layout, kLayouts, "box layout");
  if (layout == BoxLayout::five) return five_tet_box(n, side);
  // lattice unit: half a cube, so that cube centres are integer points
  std::set<LatticePoint> points;
  add_bcc(points, 0, 2 * n, 2 * n, 2);
  // mirrored in x and y across the mid planes; those are lattice planes of cube corners for even n only
  if (n % 2 == 0) return symmetric_delaunay(points, {{0, n}, {1, n}}, side / (2 * n));
  return symmetric_delaunay(points, {}, side / (2 * n));
}

TetMesh combined(int n, double side) {
  if (n < 2 || n % 2 != 0 || n > 64)
    throw std::invalid_argument("combined resolution n must be even and in [2, 64], got " + std::to_string(n));
  check_side(side, 2 * n);
  // lattice unit: a quarter of a coarse cube; coarse cubes are 4 units, fine cubes 2
  std::set<LatticePoint> points;
  const int full = 4 * n, half = 2 * n;
  add_bcc(points, 0, half, full, 4);
  add_bcc(points, half, full, full, 2);
  return symmetric_delaunay(points, {{1, half}}, side / full);  // mirrored in y
}

}  // namespace viscera
