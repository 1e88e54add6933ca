// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// A tetrahedral mesh at rest: the input every model is built from.

#include <string>
#include <vector>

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

// The one check of a mesh that every entry point shares (make_model, change_mesh, the readers and
// writers, `viscera mesh`). Throws std::invalid_argument naming the first offending element:
// - an empty mesh, a non-finite coordinate, an index out of range, a repeated vertex in a tet;
// - a tet whose signed volume is not finite and positive (inverted, degenerate, or beyond the range
//   of double), or a vertex that no tet uses (it would have no mass);
// - two tets with the same vertices (double mass), a triangle shared by more than two tets (not
//   manifold), two tets on the same side of their shared triangle (folded);
// - tets that overlap in space: a vertex, or the centre of a tet, strictly inside a tet it does not
//   belong to (pieces laid over each other).
// O(#T) time and a few integers a tet of memory.
void validate(const TetMesh& mesh);

// What a valid mesh may still get wrong, one sentence each, empty when nothing is: vertices that
// coincide without sharing a tet (the body is cracked there: a cut, or a mesh exported with split
// vertices), and, when some vertices are fixed, pieces of the body that no fixed vertex holds (they
// move freely: under gravity they fall for ever). `fixed` are vertex indices (checked).
std::vector<std::string> mesh_warnings(const TetMesh& mesh, const std::vector<int>& fixed = {});

// validate(mesh), then mesh_warnings(mesh, fixed): the errors throw, the warnings come back.
std::vector<std::string> check_mesh(const TetMesh& mesh, const std::vector<int>& fixed = {});

// Signed volume [m^3] of the tetrahedron (a, b, c, d); positive when positively oriented.
double signed_volume(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                     const Eigen::Vector3d& d);

// The functions below check the indices they read (std::invalid_argument when one is out of range)
// and nothing more: on a mesh that does not validate their results mean little.

// #T signed tet volumes [m^3].
Eigen::VectorXd tet_volumes(const TetMesh& mesh);

// The unique edges of the tets, sorted, each with i < j.
Edges unique_edges(const TetMesh& mesh);

// Triangles used by exactly one tet, oriented with outward normals, in the order of their tets.
// Throws std::invalid_argument if a triangle is shared other than by one or two tets on opposite
// sides (see validate).
Faces boundary_faces(const TetMesh& mesh);

// Volume [m^3] enclosed by closed, outward-oriented triangles (divergence theorem): negative for inward
// ones. Throws std::invalid_argument for an index out of range, a coordinate that is not finite, or faces
// that do not close (each directed edge needs its reverse once: an open or inconsistently oriented
// surface, whose divergence-theorem sum would depend on the origin).
double enclosed_volume(const Vertices& vertices, const Faces& faces);

}  // namespace viscera
