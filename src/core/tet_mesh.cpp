// SPDX-License-Identifier: GPL-3.0-or-later
// Geometry of a rest mesh: validation, volumes, edges, boundary.

#include "viscera/tet_mesh.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <string>
#include <stdexcept>
#include <vector>

#include <Eigen/Geometry>

#include "edges.hpp"

namespace viscera {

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
  // indices and volumes
  std::vector<char> used(static_cast<std::size_t>(nv), 0);
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t) {
    for (int a = 0; a < 4; ++a) {
      const int v = mesh.tets(t, a);
      if (v < 0 || v >= nv) {
        std::ostringstream s;
        s << "tet " << t << " has vertex index " << v << " out of range [0, " << nv << ")";
        throw std::invalid_argument(s.str());
      }
      used[static_cast<std::size_t>(v)] = 1;
      for (int b = 0; b < a; ++b)
        if (mesh.tets(t, b) == v) {
          std::ostringstream s;
          s << "tet " << t << " repeats vertex " << v;
          throw std::invalid_argument(s.str());
        }
    }
    const double vol = signed_volume(mesh.vertices.row(mesh.tets(t, 0)), mesh.vertices.row(mesh.tets(t, 1)),
                                     mesh.vertices.row(mesh.tets(t, 2)), mesh.vertices.row(mesh.tets(t, 3)));
    if (!(vol > 0.0)) {
      std::ostringstream s;
      s << "tet " << t << " (vertices " << mesh.tets(t, 0) << ", " << mesh.tets(t, 1) << ", " << mesh.tets(t, 2)
        << ", " << mesh.tets(t, 3) << ") has " << (vol < 0.0 ? "negative" : "zero") << " volume " << vol
        << " m^3: " << (vol < 0.0 ? "inverted" : "degenerate");
      throw std::invalid_argument(s.str());
    }
  }
  // every vertex carries mass: one that no tet uses would have none
  for (Eigen::Index v = 0; v < nv; ++v)
    if (!used[static_cast<std::size_t>(v)])
      throw std::invalid_argument("vertex " + std::to_string(v) + " is used by no tet (it would have no mass)");
}

Eigen::VectorXd tet_volumes(const TetMesh& mesh) {
  Eigen::VectorXd vol(mesh.tets.rows());
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    vol[t] = signed_volume(mesh.vertices.row(mesh.tets(t, 0)), mesh.vertices.row(mesh.tets(t, 1)),
                           mesh.vertices.row(mesh.tets(t, 2)), mesh.vertices.row(mesh.tets(t, 3)));
  return vol;
}

namespace detail {

std::vector<EdgeVolume> edges_with_volumes(const TetMesh& mesh, const Eigen::VectorXd& tet_volumes) {
  // every tet's six edges with its volume, sorted, then merged
  std::vector<EdgeVolume> all;
  all.reserve(static_cast<std::size_t>(mesh.tets.rows()) * 6);
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (int a = 0; a < 4; ++a)
      for (int b = a + 1; b < 4; ++b) {
        const int i = mesh.tets(t, a), j = mesh.tets(t, b);
        all.push_back({std::min(i, j), std::max(i, j), tet_volumes[t]});
      }
  std::sort(all.begin(), all.end(),
            [](const EdgeVolume& x, const EdgeVolume& y) { return x.i != y.i ? x.i < y.i : x.j < y.j; });
  std::vector<EdgeVolume> edges;
  for (const auto& e : all) {
    if (!edges.empty() && edges.back().i == e.i && edges.back().j == e.j)
      edges.back().volume += e.volume;
    else
      edges.push_back(e);
  }
  return edges;
}

}  // namespace detail

Edges unique_edges(const TetMesh& mesh) {
  const auto edges = detail::edges_with_volumes(mesh, Eigen::VectorXd::Zero(mesh.tets.rows()));
  Edges out(static_cast<Eigen::Index>(edges.size()), 2);
  for (std::size_t e = 0; e < edges.size(); ++e) out.row(static_cast<Eigen::Index>(e)) << edges[e].i, edges[e].j;
  return out;
}

Faces boundary_faces(const TetMesh& mesh) {
  // each tet face, oriented outward from its tet, keyed by its sorted vertices
  struct Face {
    std::array<int, 3> key;
    std::array<int, 3> oriented;
  };
  static constexpr int kFace[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};
  std::vector<Face> faces;
  faces.reserve(static_cast<std::size_t>(mesh.tets.rows()) * 4);
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (const auto& f : kFace) {
      Face face{{mesh.tets(t, f[0]), mesh.tets(t, f[1]), mesh.tets(t, f[2])}, {}};
      face.oriented = face.key;
      std::sort(face.key.begin(), face.key.end());
      faces.push_back(face);
    }
  std::sort(faces.begin(), faces.end(), [](const Face& a, const Face& b) { return a.key < b.key; });
  // keep the faces that occur once
  std::vector<std::array<int, 3>> boundary;
  for (std::size_t i = 0; i < faces.size();) {
    std::size_t j = i + 1;
    while (j < faces.size() && faces[j].key == faces[i].key) ++j;
    if (j - i == 1) boundary.push_back(faces[i].oriented);
    if (j - i > 2) {
      std::ostringstream s;
      s << "triangle (" << faces[i].key[0] << ", " << faces[i].key[1] << ", " << faces[i].key[2] << ") is shared by "
        << (j - i) << " tets: the mesh is not manifold";
      throw std::invalid_argument(s.str());
    }
    i = j;
  }
  Faces out(static_cast<Eigen::Index>(boundary.size()), 3);
  for (std::size_t f = 0; f < boundary.size(); ++f)
    out.row(static_cast<Eigen::Index>(f)) << boundary[f][0], boundary[f][1], boundary[f][2];
  return out;
}

double enclosed_volume(const Vertices& vertices, const Faces& faces) {
  // divergence theorem: V = sum over faces of a . (b x c) / 6
  double vol = 0.0;
  for (Eigen::Index f = 0; f < faces.rows(); ++f) {
    const Eigen::Vector3d a = vertices.row(faces(f, 0)), b = vertices.row(faces(f, 1)), c = vertices.row(faces(f, 2));
    vol += a.dot(b.cross(c));
  }
  return vol / 6.0;
}

}  // namespace viscera
