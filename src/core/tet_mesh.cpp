// SPDX-License-Identifier: GPL-3.0-or-later
// Geometry of a rest mesh: validation, warnings, volumes, edges, boundary.

#include "viscera/tet_mesh.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "adjacency.hpp"

namespace viscera {

namespace {

Eigen::Vector3d corner(const TetMesh& mesh, Eigen::Index t, int a) { return mesh.vertices.row(mesh.tets(t, a)); }

// every vertex and every tet centre must lie outside the tets it does not belong to: the points go
// into a grid of about two a cell, and each tet looks at the points of the cells its bounding box
// covers. The grid lines sit at quantiles of the points' coordinates, axis by axis, so that cells
// stay evenly filled however the points are spread (graded meshes, a vertex far away)
void check_overlaps(const TetMesh& mesh, const Eigen::VectorXd& volumes) {
  const Eigen::Index nt = mesh.tets.rows(), nv = mesh.vertices.rows();
  const Eigen::Index np = nv + nt;  // points: the vertices, then the tet centres
  auto point = [&](Eigen::Index p) -> Eigen::Vector3d {
    if (p < nv) return mesh.vertices.row(p);
    const Eigen::Index t = p - nv;
    return (corner(mesh, t, 0) + corner(mesh, t, 1) + corner(mesh, t, 2) + corner(mesh, t, 3)) / 4.0;
  };

  // grid lines: dims[a] - 1 inner boundaries per axis, at quantiles of the coordinates
  const long per_axis = std::max(1L, std::lround(std::cbrt(static_cast<double>(np) / 2.0)));
  std::array<std::vector<double>, 3> lines;
  {
    std::vector<double> coordinate(static_cast<std::size_t>(np));
    for (int a = 0; a < 3; ++a) {
      for (Eigen::Index p = 0; p < np; ++p) coordinate[static_cast<std::size_t>(p)] = point(p)[a];
      std::sort(coordinate.begin(), coordinate.end());
      for (long k = 1; k < per_axis; ++k) {
        const double x = coordinate[static_cast<std::size_t>(k * np / per_axis)];
        if (lines[a].empty() || x > lines[a].back()) lines[a].push_back(x);
      }
    }
  }
  const std::array<long, 3> dims{static_cast<long>(lines[0].size()) + 1, static_cast<long>(lines[1].size()) + 1,
                                 static_cast<long>(lines[2].size()) + 1};
  auto index = [&](double x, int a) {  // the slab of x along axis a (NaN-free: coordinates are finite)
    return static_cast<long>(std::upper_bound(lines[a].begin(), lines[a].end(), x) - lines[a].begin());
  };
  auto cell = [&](long x, long y, long z) { return static_cast<std::size_t>((x * dims[1] + y) * dims[2] + z); };

  // the points of each cell, compressed rows
  const auto ncells = static_cast<std::size_t>(dims[0] * dims[1] * dims[2]);
  std::vector<int> offsets(ncells + 1, 0), points(static_cast<std::size_t>(np)), cell_of(static_cast<std::size_t>(np));
  for (Eigen::Index p = 0; p < np; ++p) {
    const Eigen::Vector3d q = point(p);
    cell_of[static_cast<std::size_t>(p)] = static_cast<int>(cell(index(q[0], 0), index(q[1], 1), index(q[2], 2)));
    ++offsets[static_cast<std::size_t>(cell_of[static_cast<std::size_t>(p)]) + 1];
  }
  for (std::size_t c = 0; c < ncells; ++c) offsets[c + 1] += offsets[c];
  {
    std::vector<int> next(offsets.begin(), offsets.end() - 1);
    for (Eigen::Index p = 0; p < np; ++p)
      points[static_cast<std::size_t>(next[static_cast<std::size_t>(cell_of[static_cast<std::size_t>(p)])]++)] = static_cast<int>(p);
  }
  std::vector<int>().swap(cell_of);
  // their coordinates in that order: a tet reads the points near it from consecutive memory (read
  // through the mesh, a centre's four corners, about 70 candidates a tet made the check 10 s long
  // on 1.5e6 tets)
  std::vector<Eigen::Vector3d> at(static_cast<std::size_t>(np));
  for (Eigen::Index k = 0; k < np; ++k) at[static_cast<std::size_t>(k)] = point(points[static_cast<std::size_t>(k)]);

  // each tet against the points near it: strictly inside (every barycentric coordinate above round-off);
  // the tets in the order of their centres' cells, so that consecutive tets read the same cells (in
  // the mesh's order each tet's cells missed the cache: 5.5 s on 1.5e6 tets)
  for (const int centre : points) {
    if (centre < nv) continue;
    const Eigen::Index u = centre - nv;
    const Eigen::Vector3d a = corner(mesh, u, 0), b = corner(mesh, u, 1), c = corner(mesh, u, 2), d = corner(mesh, u, 3);
    const Eigen::Vector3d box_lo = a.cwiseMin(b).cwiseMin(c).cwiseMin(d), box_hi = a.cwiseMax(b).cwiseMax(c).cwiseMax(d);
    const double tolerance = 1e-9 * volumes[u];
    std::array<long, 3> first{}, last{};
    for (int k = 0; k < 3; ++k) {
      first[k] = index(box_lo[k], k);
      last[k] = index(box_hi[k], k);
    }
    for (long x = first[0]; x <= last[0]; ++x)
      for (long y = first[1]; y <= last[1]; ++y)
        for (long z = first[2]; z <= last[2]; ++z) {
          const std::size_t here = cell(x, y, z);
          for (int k = offsets[here]; k < offsets[here + 1]; ++k) {
            const Eigen::Vector3d& q = at[static_cast<std::size_t>(k)];
            if ((q.array() <= box_lo.array()).any() || (q.array() >= box_hi.array()).any()) continue;
            const int p = points[static_cast<std::size_t>(k)];
            if (p == nv + u || (p < nv && (mesh.tets.row(u).array() == p).any())) continue;
            if (signed_volume(q, b, c, d) > tolerance && signed_volume(a, q, c, d) > tolerance &&
                signed_volume(a, b, q, d) > tolerance && signed_volume(a, b, c, q) > tolerance) {
              std::ostringstream s;
              if (p < nv)
                s << "vertex " << p << " lies inside tet " << u << ", which it is not a corner of: the tets overlap";
              else
                s << "the centre of tet " << (p - nv) << " lies inside tet " << u << ": the tets overlap";
              throw std::invalid_argument(s.str());
            }
          }
        }
  }
}

}  // namespace

double signed_volume(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                     const Eigen::Vector3d& d) {
  return (b - a).dot((c - a).cross(d - a)) / 6.0;
}

void validate(const TetMesh& mesh) {
  const Eigen::Index nv = mesh.vertices.rows();
  if (nv == 0) throw std::invalid_argument("mesh has no vertices");
  if (mesh.tets.rows() == 0) throw std::invalid_argument("mesh has no tetrahedra");
  // coordinates
  for (Eigen::Index v = 0; v < nv; ++v)
    for (int a = 0; a < 3; ++a)
      if (!std::isfinite(mesh.vertices(v, a))) {
        std::ostringstream s;
        s << "vertex " << v << " has a non-finite coordinate (" << mesh.vertices(v, 0) << ", "
          << mesh.vertices(v, 1) << ", " << mesh.vertices(v, 2) << ")";
        throw std::invalid_argument(s.str());
      }
  // indices and volumes, one tet at a time
  detail::check_tet_indices(mesh);
  std::vector<char> used(static_cast<std::size_t>(nv), 0);
  const Eigen::VectorXd volumes = tet_volumes(mesh);
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t) {
    for (int a = 0; a < 4; ++a) {
      const int v = mesh.tets(t, a);
      used[static_cast<std::size_t>(v)] = 1;
      for (int b = 0; b < a; ++b)
        if (mesh.tets(t, b) == v) {
          std::ostringstream s;
          s << "tet " << t << " repeats vertex " << v;
          throw std::invalid_argument(s.str());
        }
    }
    const double vol = volumes[t];
    if (!(std::isfinite(vol) && vol > 0.0)) {
      std::ostringstream s;
      s << "tet " << t << " (vertices " << mesh.tets(t, 0) << ", " << mesh.tets(t, 1) << ", " << mesh.tets(t, 2)
        << ", " << mesh.tets(t, 3) << ") has " << (vol < 0.0 ? "negative" : vol > 0.0 ? "non-finite" : "zero")
        << " volume " << vol << " m^3: "
        << (vol < 0.0 ? "inverted" : vol > 0.0 ? "its coordinates are beyond the range of double" : "degenerate");
      throw std::invalid_argument(s.str());
    }
  }
  // every vertex carries mass: one that no tet uses would have none
  for (Eigen::Index v = 0; v < nv; ++v)
    if (!used[static_cast<std::size_t>(v)])
      throw std::invalid_argument("vertex " + std::to_string(v) + " is used by no tet (it would have no mass)");
  // tets together: shared faces, then overlaps in space
  detail::face_neighbours(mesh, detail::vertex_tets(mesh));
  check_overlaps(mesh, volumes);
}

std::vector<std::string> mesh_warnings(const TetMesh& mesh, const std::vector<int>& fixed) {
  detail::check_tet_indices(mesh);
  const auto nv = static_cast<int>(mesh.vertices.rows());
  std::vector<std::string> warnings;

  // coincident vertices: pairs closer than round-off of the body's size, found through a grid of that
  // cell (neighbours in lexicographic order missed pairs with other vertices of their plane sorted
  // between them). A pair that shares no tet is a crack; one that shares a tet, a tet with a corner
  // on another. (None for a mesh with a coordinate that is not finite: validate refuses it, and the
  // grid's cells would not be integers.)
  const bool finite = mesh.vertices.allFinite();
  const double size = nv > 0 && finite ? (mesh.vertices.colwise().maxCoeff() - mesh.vertices.colwise().minCoeff()).norm() : 0.0;
  const double tolerance = 1e-12 * size;
  if (nv > 1 && tolerance > 0.0 && std::isfinite(size)) {
    const Eigen::RowVector3d low = mesh.vertices.colwise().minCoeff();
    using Cell = std::array<std::int64_t, 3>;
    const auto cell = [&](int v) {
      Cell c;
      for (int a = 0; a < 3; ++a) c[static_cast<std::size_t>(a)] = static_cast<std::int64_t>(std::floor((mesh.vertices(v, a) - low[a]) / tolerance));
      return c;
    };
    std::vector<std::pair<Cell, int>> cells(static_cast<std::size_t>(nv));
    for (int v = 0; v < nv; ++v) cells[static_cast<std::size_t>(v)] = {cell(v), v};
    std::sort(cells.begin(), cells.end());
    const detail::VertexTets around = detail::vertex_tets(mesh);
    const auto share_a_tet = [&](int p, int q) {
      for (int k = around.offsets[static_cast<std::size_t>(p)]; k < around.offsets[static_cast<std::size_t>(p) + 1]; ++k)
        for (int c = 0; c < 4; ++c)
          if (mesh.tets(around.tets[static_cast<std::size_t>(k)], c) == q) return true;
      return false;
    };
    int cracks = 0, crack_p = -1, crack_q = -1, collapsed = 0, collapsed_p = -1, collapsed_q = -1;
    for (const auto& [c, p] : cells)
      for (std::int64_t dx = -1; dx <= 1; ++dx)
        for (std::int64_t dy = -1; dy <= 1; ++dy) {
          // (the three cells along z are neighbours in the sorted order: one search for them)
          const Cell first{c[0] + dx, c[1] + dy, c[2] - 1}, last{c[0] + dx, c[1] + dy, c[2] + 1};
          for (auto it = std::lower_bound(cells.begin(), cells.end(), std::make_pair(first, -1));
               it != cells.end() && it->first <= last; ++it) {
            const int q = it->second;
            if (q <= p || !((mesh.vertices.row(p) - mesh.vertices.row(q)).norm() <= tolerance)) continue;
            if (share_a_tet(p, q)) {
              if (collapsed++ == 0) collapsed_p = p, collapsed_q = q;
            } else if (cracks++ == 0) {
              crack_p = p, crack_q = q;
            }
          }
        }
    if (cracks > 0) {
      std::ostringstream s;
      s << "vertices " << crack_p << " and " << crack_q << " coincide at (" << mesh.vertices(crack_p, 0) << ", "
        << mesh.vertices(crack_p, 1) << ", " << mesh.vertices(crack_p, 2) << ") m but share no tet: the body is "
        << "cracked there (" << cracks << " such pair" << (cracks > 1 ? "s" : "") << "; a cut, or a mesh exported with split vertices)";
      warnings.push_back(s.str());
    }
    if (collapsed > 0) {
      std::ostringstream s;
      s << "vertices " << collapsed_p << " and " << collapsed_q << " of one tet coincide at (" << mesh.vertices(collapsed_p, 0)
        << ", " << mesh.vertices(collapsed_p, 1) << ", " << mesh.vertices(collapsed_p, 2) << ") m (" << collapsed << " such pair"
        << (collapsed > 1 ? "s" : "") << "): a tet collapsed to round-off, whose springs have no length to speak of";
      warnings.push_back(s.str());
    }
  }

  // far from the origin: the round-off of the coordinates against the shortest edge (a body 1e12 m out
  // sagged 1.4 times as far as at the origin, without a word)
  if (nv > 0 && mesh.tets.rows() > 0 && finite) {
    double shortest = std::numeric_limits<double>::infinity();
    for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
      for (const auto& e : detail::kTetEdges)
        shortest = std::min(shortest, (mesh.vertices.row(mesh.tets(t, e[0])) - mesh.vertices.row(mesh.tets(t, e[1]))).norm());
    const double farthest = mesh.vertices.cwiseAbs().maxCoeff();
    const double roundoff = std::numeric_limits<double>::epsilon() * farthest;
    if (shortest > 0.0 && roundoff > 1e-6 * shortest) {
      std::ostringstream s;
      s << "coordinates up to " << farthest << " m carry a round-off of " << roundoff << " m, " << roundoff / shortest
        << " of the shortest edge (" << shortest << " m): the springs' small stretches are lost in it; move the "
        << "mesh near the origin";
      warnings.push_back(s.str());
    }
  }

  // pieces (connected through shared vertices) that no fixed vertex holds, when some vertex is fixed
  if (!fixed.empty()) {
    std::vector<int> parent(static_cast<std::size_t>(nv));
    std::iota(parent.begin(), parent.end(), 0);
    auto root = [&](int v) {
      while (parent[static_cast<std::size_t>(v)] != v) v = parent[static_cast<std::size_t>(v)] = parent[static_cast<std::size_t>(parent[static_cast<std::size_t>(v)])];
      return v;
    };
    for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
      for (int a = 1; a < 4; ++a) parent[static_cast<std::size_t>(root(mesh.tets(t, a)))] = root(mesh.tets(t, 0));
    std::vector<char> held(static_cast<std::size_t>(nv), 0);
    for (const int v : fixed) {
      if (v < 0 || v >= nv) throw std::invalid_argument("fixed vertex index " + std::to_string(v) + " out of range");
      held[static_cast<std::size_t>(root(v))] = 1;
    }
    std::vector<int> size_of(static_cast<std::size_t>(nv), 0);
    for (int v = 0; v < nv; ++v) ++size_of[static_cast<std::size_t>(root(v))];
    int pieces = 0, free_pieces = 0, free_vertices = 0, example = -1;
    for (int v = 0; v < nv; ++v)
      if (root(v) == v) {
        ++pieces;
        if (!held[static_cast<std::size_t>(v)]) {
          ++free_pieces;
          free_vertices += size_of[static_cast<std::size_t>(v)];
          if (example < 0) example = v;
        }
      }
    if (free_pieces > 0) {
      std::ostringstream s;
      s << free_pieces << " of the body's " << pieces << " pieces (" << free_vertices << " vertices, one of them vertex "
        << example << ") ha" << (free_pieces > 1 ? "ve" : "s") << " no fixed vertex: "
        << (free_pieces > 1 ? "they move" : "it moves") << " freely, and under gravity fall" << (free_pieces > 1 ? "" : "s")
        << " for ever";
      warnings.push_back(s.str());
    }
  }
  return warnings;
}

std::vector<std::string> check_mesh(const TetMesh& mesh, const std::vector<int>& fixed) {
  validate(mesh);
  return mesh_warnings(mesh, fixed);
}

Eigen::VectorXd tet_volumes(const TetMesh& mesh) {
  detail::check_tet_indices(mesh);
  Eigen::VectorXd vol(mesh.tets.rows());
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    vol[t] = signed_volume(corner(mesh, t, 0), corner(mesh, t, 1), corner(mesh, t, 2), corner(mesh, t, 3));
  return vol;
}

Edges unique_edges(const TetMesh& mesh) {
  detail::check_tet_indices(mesh);
  const auto edges =
      detail::edges_with_volumes(mesh, detail::vertex_tets(mesh), Eigen::VectorXd::Zero(mesh.tets.rows()));
  Edges out(static_cast<Eigen::Index>(edges.size()), 2);
  for (std::size_t e = 0; e < edges.size(); ++e) out.row(static_cast<Eigen::Index>(e)) << edges[e].i, edges[e].j;
  return out;
}

Faces boundary_faces(const TetMesh& mesh) {
  detail::check_tet_indices(mesh);
  const std::vector<int> across = detail::face_neighbours(mesh, detail::vertex_tets(mesh));
  const auto count = static_cast<Eigen::Index>(std::count(across.begin(), across.end(), -1));
  Faces out(count, 3);
  Eigen::Index row = 0;
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (int f = 0; f < 4; ++f)
      if (across[4 * static_cast<std::size_t>(t) + static_cast<std::size_t>(f)] < 0) {
        const auto& c = detail::kFaceCorners[f];
        out.row(row++) << mesh.tets(t, c[0]), mesh.tets(t, c[1]), mesh.tets(t, c[2]);
      }
  return out;
}

double enclosed_volume(const Vertices& vertices, const Faces& faces) {
  for (Eigen::Index f = 0; f < faces.rows(); ++f)
    for (int a = 0; a < 3; ++a)
      if (faces(f, a) < 0 || faces(f, a) >= vertices.rows()) {
        std::ostringstream s;
        s << "face " << f << " has vertex index " << faces(f, a) << " out of range [0, " << vertices.rows() << ")";
        throw std::invalid_argument(s.str());
      }
  for (Eigen::Index f = 0; f < faces.rows(); ++f)
    for (int a = 0; a < 3; ++a)
      if (!vertices.row(faces(f, a)).allFinite()) {
        std::ostringstream s;
        s << "vertex " << faces(f, a) << " (of face " << f << ") has a coordinate that is not finite";
        throw std::invalid_argument(s.str());
      }
  // the volume of faces that do not close depends on the origin: refuse them. Each directed edge must be
  // matched by as many reverse ones (once on a manifold surface; twice on the boundary of two tets that
  // share only an edge, which validate accepts)
  std::vector<std::pair<int, int>> directed;
  directed.reserve(3 * static_cast<std::size_t>(faces.rows()));
  for (Eigen::Index f = 0; f < faces.rows(); ++f)
    for (int a = 0; a < 3; ++a) directed.emplace_back(faces(f, a), faces(f, (a + 1) % 3));
  std::sort(directed.begin(), directed.end());
  std::size_t unmatched = 0;
  std::pair<int, int> example{-1, -1};
  for (std::size_t e = 0; e < directed.size();) {
    std::size_t end = e;
    while (end < directed.size() && directed[end] == directed[e]) ++end;
    const auto reverse = std::equal_range(directed.begin(), directed.end(), std::make_pair(directed[e].second, directed[e].first));
    if (static_cast<std::size_t>(reverse.second - reverse.first) != end - e && unmatched++ == 0) example = directed[e];
    e = end;
  }
  if (faces.rows() == 0 || unmatched > 0) {
    std::ostringstream s;
    if (faces.rows() == 0)
      s << "enclosed_volume: no faces";
    else
      s << "enclosed_volume: the faces do not close a volume (" << unmatched << " directed edges without as many opposite "
        << "ones, e.g. edge " << example.first << "-" << example.second << "): an open or inconsistently oriented surface";
    throw std::invalid_argument(s.str());
  }
  // divergence theorem: V = sum over faces of a . (b x c) / 6
  double vol = 0.0;
  for (Eigen::Index f = 0; f < faces.rows(); ++f) {
    const Eigen::Vector3d a = vertices.row(faces(f, 0)), b = vertices.row(faces(f, 1)), c = vertices.row(faces(f, 2));
    vol += a.dot(b.cross(c));
  }
  return vol / 6.0;
}

}  // namespace viscera
