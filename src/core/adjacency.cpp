// SPDX-License-Identifier: GPL-3.0-or-later
// Connectivity of a tet mesh: tets around vertices, unique edges, face neighbours.

#include "adjacency.hpp"

#include <algorithm>
#include <array>
#include <sstream>
#include <stdexcept>

namespace viscera::detail {

void check_tet_indices(const TetMesh& mesh) {
  const Eigen::Index nv = mesh.vertices.rows();
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (int a = 0; a < 4; ++a) {
      const int v = mesh.tets(t, a);
      if (v < 0 || v >= nv) {
        std::ostringstream s;
        s << "tet " << t << " has vertex index " << v << " out of range [0, " << nv << ")";
        throw std::invalid_argument(s.str());
      }
    }
}

VertexTets vertex_tets(const TetMesh& mesh) {
  const auto nv = static_cast<std::size_t>(mesh.vertices.rows());
  const auto nt = static_cast<int>(mesh.tets.rows());
  VertexTets out;
  out.offsets.assign(nv + 1, 0);
  // count, prefix sums, fill
  for (int t = 0; t < nt; ++t)
    for (int a = 0; a < 4; ++a) ++out.offsets[static_cast<std::size_t>(mesh.tets(t, a)) + 1];
  for (std::size_t v = 0; v < nv; ++v) out.offsets[v + 1] += out.offsets[v];
  out.tets.resize(static_cast<std::size_t>(out.offsets[nv]));
  std::vector<int> next(out.offsets.begin(), out.offsets.end() - 1);
  for (int t = 0; t < nt; ++t)
    for (int a = 0; a < 4; ++a) out.tets[static_cast<std::size_t>(next[static_cast<std::size_t>(mesh.tets(t, a))]++)] = t;
  return out;
}

std::vector<EdgeVolume> edges_with_volumes(const TetMesh& mesh, const VertexTets& around,
                                           const Eigen::VectorXd& tet_volumes) {
  const int nv = static_cast<int>(mesh.vertices.rows());
  std::vector<EdgeVolume> edges, local;
  edges.reserve(static_cast<std::size_t>(mesh.tets.rows()) * 2);  // about 1.2 to 1.5 edges a tet
  for (int i = 0; i < nv; ++i) {
    // the neighbours j > i through the tets around i, each with its tet's volume, then merged
    local.clear();
    for (int k = around.offsets[static_cast<std::size_t>(i)]; k < around.offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const int t = around.tets[static_cast<std::size_t>(k)];
      for (int a = 0; a < 4; ++a)
        if (const int j = mesh.tets(t, a); j > i) local.push_back({i, j, tet_volumes[t]});
    }
    std::sort(local.begin(), local.end(), [](const EdgeVolume& x, const EdgeVolume& y) { return x.j < y.j; });
    for (const auto& e : local) {
      if (!edges.empty() && edges.back().i == i && edges.back().j == e.j)
        edges.back().volume += e.volume;
      else
        edges.push_back(e);
    }
  }
  return edges;
}

std::vector<int> face_neighbours(const TetMesh& mesh, const VertexTets& around) {
  const int nv = static_cast<int>(mesh.vertices.rows());
  std::vector<int> neighbours(static_cast<std::size_t>(mesh.tets.rows()) * 4, -1);
  struct Face {
    int b, c;  // the face's other two vertices, a < b < c
    int tet, face;
  };
  std::vector<Face> local;
  auto corner = [&](int t, int a) { return mesh.tets(t, a); };
  auto fail = [](const std::ostringstream& s) { throw std::invalid_argument(s.str()); };
  for (int a = 0; a < nv; ++a) {
    // the faces whose smallest vertex is a, through the tets around a (the three faces of each that
    // hold a), grouped by their other two vertices
    local.clear();
    for (int k = around.offsets[static_cast<std::size_t>(a)]; k < around.offsets[static_cast<std::size_t>(a) + 1]; ++k) {
      const int t = around.tets[static_cast<std::size_t>(k)];
      for (int f = 0; f < 4; ++f) {
        if (corner(t, f) == a) continue;  // the face opposite a
        int b = -1, c = -1;
        for (int q = 0; q < 4; ++q) {
          const int v = corner(t, q);
          if (q == f || v == a) continue;
          (b < 0 ? b : c) = v;
        }
        if (b < a || c < a) continue;  // a is not the face's smallest vertex
        if (b > c) std::swap(b, c);
        local.push_back({b, c, t, f});
      }
    }
    std::sort(local.begin(), local.end(),
              [](const Face& x, const Face& y) { return x.b != y.b ? x.b < y.b : (x.c != y.c ? x.c < y.c : x.tet < y.tet); });
    for (std::size_t g = 0; g < local.size();) {
      std::size_t end = g + 1;
      while (end < local.size() && local[end].b == local[g].b && local[end].c == local[g].c) ++end;
      const std::size_t count = end - g;
      // a tet given twice: the same vertex opposite the shared face
      for (std::size_t x = g; x < end; ++x)
        for (std::size_t y = x + 1; y < end; ++y)
          if (corner(local[x].tet, local[x].face) == corner(local[y].tet, local[y].face)) {
            std::ostringstream s;
            s << "tets " << local[x].tet << " and " << local[y].tet << " have the same vertices (" << a << ", "
              << local[x].b << ", " << local[x].c << ", " << corner(local[x].tet, local[x].face)
              << "): a tet given twice doubles its mass";
            fail(s);
          }
      if (count > 2) {
        std::ostringstream s;
        s << "triangle (" << a << ", " << local[g].b << ", " << local[g].c << ") is shared by " << count << " tets (";
        for (std::size_t x = g; x < end; ++x) s << (x > g ? ", " : "") << local[x].tet;
        s << "): the mesh is not manifold";
        fail(s);
      }
      if (count == 2) {
        // the two tets must lie on opposite sides of the face
        const Face &p = local[g], &q = local[g + 1];
        const Eigen::Vector3d va = mesh.vertices.row(a), vb = mesh.vertices.row(p.b), vc = mesh.vertices.row(p.c);
        const double sp = signed_volume(va, vb, vc, mesh.vertices.row(corner(p.tet, p.face)));
        const double sq = signed_volume(va, vb, vc, mesh.vertices.row(corner(q.tet, q.face)));
        if ((sp > 0.0) == (sq > 0.0)) {
          std::ostringstream s;
          s << "tets " << p.tet << " and " << q.tet << " lie on the same side of their shared triangle (" << a << ", "
            << p.b << ", " << p.c << "): they overlap (the mesh is folded)";
          fail(s);
        }
        neighbours[4 * static_cast<std::size_t>(p.tet) + static_cast<std::size_t>(p.face)] = q.tet;
        neighbours[4 * static_cast<std::size_t>(q.tet) + static_cast<std::size_t>(q.face)] = p.tet;
      }
      g = end;
    }
  }
  return neighbours;
}

}  // namespace viscera::detail
