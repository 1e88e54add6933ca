// SPDX-License-Identifier: GPL-3.0-or-later
// Generated rest meshes: boxes and the two-resolution block. The only CGAL user so far.

#include "viscera/meshes.hpp"

#include <array>
#include <cmath>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <CGAL/Delaunay_triangulation_3.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Triangulation_vertex_base_with_info_3.h>

namespace viscera {

namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using VertexBase = CGAL::Triangulation_vertex_base_with_info_3<int, Kernel>;
using Tds = CGAL::Triangulation_data_structure_3<VertexBase>;
using Delaunay = CGAL::Delaunay_triangulation_3<Kernel, Tds>;

// points on an integer lattice (units of `unit` metres), each once
using LatticePoint = std::array<int, 3>;

void check_side(double side) {
  if (!(std::isfinite(side) && side > 0.0)) {
    std::ostringstream s;
    s << "box side must be finite and positive, got " << side << " m";
    throw std::invalid_argument(s.str());
  }
}

// corners and centres of the cubes of size `step` (lattice units) filling [x0, x1] x [0, y1] x [0, y1]
void add_bcc(std::set<LatticePoint>& points, int x0, int x1, int y1, int step) {
  for (int x = x0; x <= x1; x += step)
    for (int y = 0; y <= y1; y += step)
      for (int z = 0; z <= y1; z += step) {
        points.insert({x, y, z});
        if (x < x1 && y < y1 && z < y1) points.insert({x + step / 2, y + step / 2, z + step / 2});
      }
}

// the Delaunay tetrahedralisation of lattice points, positively oriented
TetMesh delaunay(const std::set<LatticePoint>& points, double unit) {
  TetMesh mesh;
  mesh.vertices.resize(static_cast<Eigen::Index>(points.size()), 3);
  std::vector<std::pair<Kernel::Point_3, int>> input;
  input.reserve(points.size());
  int index = 0;
  for (const auto& p : points) {
    mesh.vertices.row(index) << p[0] * unit, p[1] * unit, p[2] * unit;
    input.emplace_back(Kernel::Point_3(p[0] * unit, p[1] * unit, p[2] * unit), index);
    ++index;
  }
  const Delaunay dt(input.begin(), input.end());
  mesh.tets.resize(static_cast<Eigen::Index>(dt.number_of_finite_cells()), 4);
  Eigen::Index t = 0;
  for (auto cell = dt.finite_cells_begin(); cell != dt.finite_cells_end(); ++cell, ++t)
    for (int a = 0; a < 4; ++a) mesh.tets(t, a) = cell->vertex(a)->info();
  // CGAL's positive orientation is ours; make sure of it
  for (Eigen::Index k = 0; k < mesh.tets.rows(); ++k) {
    const auto r = mesh.tets.row(k);
    if (signed_volume(mesh.vertices.row(r[0]), mesh.vertices.row(r[1]), mesh.vertices.row(r[2]),
                      mesh.vertices.row(r[3])) < 0.0)
      std::swap(mesh.tets(k, 2), mesh.tets(k, 3));
  }
  return mesh;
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

BoxLayout box_layout_from_name(std::string_view n) {
  if (n == "bcc") return BoxLayout::bcc;
  if (n == "five") return BoxLayout::five;
  throw std::invalid_argument("unknown box layout '" + std::string(n) + "' (expected one of bcc, five)");
}

const char* name(BoxLayout layout) { return layout == BoxLayout::bcc ? "bcc" : "five"; }

TetMesh box(int n, double side, BoxLayout layout) {
  check_side(side);
  if (n < 1 || n > 512) throw std::invalid_argument("box resolution n must be in [1, 512], got " + std::to_string(n));
  if (layout == BoxLayout::five) return five_tet_box(n, side);
  // lattice unit: half a cube, so that cube centres are integer points
  std::set<LatticePoint> points;
  add_bcc(points, 0, 2 * n, 2 * n, 2);
  return delaunay(points, side / (2 * n));
}

TetMesh combined(int n, double side) {
  check_side(side);
  if (n < 2 || n % 2 != 0 || n > 256)
    throw std::invalid_argument("combined resolution n must be even and in [2, 256], got " + std::to_string(n));
  // lattice unit: a quarter of a coarse cube; coarse cubes are 4 units, fine cubes 2
  std::set<LatticePoint> points;
  const int full = 4 * n, half = 2 * n;
  add_bcc(points, 0, half, full, 4);
  add_bcc(points, half, full, full, 2);
  return delaunay(points, side / full);
}

}  // namespace viscera
