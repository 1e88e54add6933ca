// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// A tetrahedral mesh at rest: the input every model is built from.

#include <Eigen/Core>

namespace viscera {

// #V by 3 vertex coordinates [m], one row a vertex.
using Vertices = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
// #T by 4 vertex indices, one row a tetrahedron, positively oriented:
// (b - a) . ((c - a) x (d - a)) > 0.
using Tets = Eigen::Matrix<int, Eigen::Dynamic, 4, Eigen::RowMajor>;
// #F by 3 vertex indices of triangles.
using Faces = Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor>;
// #S by 2 vertex indices of springs (edges), i < j.
using Edges = Eigen::Matrix<int, Eigen::Dynamic, 2, Eigen::RowMajor>;

struct TetMesh {
  Vertices vertices;
  Tets tets;
};

// Throws std::invalid_argument naming the first offending element: an empty mesh, a non-finite
// coordinate, an index out of range, a repeated vertex in a tet, a tet whose signed volume is
// not positive (inverted or degenerate), or a vertex that no tet uses.
void validate(const TetMesh& mesh);

// Signed volume [m^3] of the tetrahedron (a, b, c, d); positive when positively oriented.
double signed_volume(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                     const Eigen::Vector3d& d);

// #T signed tet volumes [m^3].
Eigen::VectorXd tet_volumes(const TetMesh& mesh);

// The unique edges of the tets, sorted, each with i < j.
Edges unique_edges(const TetMesh& mesh);

// Triangles used by exactly one tet, oriented with outward normals.
// Throws std::invalid_argument if a triangle is shared by more than two tets (non-manifold).
Faces boundary_faces(const TetMesh& mesh);

// Volume [m^3] enclosed by closed, outward-oriented triangles (divergence theorem).
double enclosed_volume(const Vertices& vertices, const Faces& faces);

}  // namespace viscera
