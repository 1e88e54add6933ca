// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the connectivity of a tet mesh, built per vertex so that memory stays a few integers a
// tet (no global sort of every edge or face).

#include <vector>

#include "viscera/tet_mesh.hpp"

namespace viscera::detail {

// The corners of face f of a tet (the face opposite corner f), ordered so that its normal points out
// of a positively oriented tet.
inline constexpr int kFaceCorners[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};
// The corners (a, b) of a tet's 6 edges.
inline constexpr int kTetEdges[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};

// Throws std::invalid_argument naming the first tet with a vertex index outside [0, #V).
void check_tet_indices(const TetMesh& mesh);

// The tets around each vertex (compressed rows): those of vertex v are tets[offsets[v] .. offsets[v + 1]).
struct VertexTets {
  std::vector<int> offsets;  // #V + 1
  std::vector<int> tets;     // 4 #T
};
VertexTets vertex_tets(const TetMesh& mesh);  // indices must be in range

struct EdgeVolume {
  int i, j;       // i < j
  double volume;  // sum of the volumes of the tets sharing the edge [m^3]
};
// The unique edges sorted by (i, j), each with the summed volume of its tets (#T volumes given).
std::vector<EdgeVolume> edges_with_volumes(const TetMesh& mesh, const VertexTets& around,
                                           const Eigen::VectorXd& tet_volumes);

// For every tet t and face f, the tet on the other side of the face (-1 on the boundary): #T x 4.
// Throws std::invalid_argument naming the first face that is not shared the way a conforming mesh
// shares it: two tets with the same four vertices, a face of more than two tets, or two tets on the
// same side of their shared face. Tets must be valid one by one (positive volume).
std::vector<int> face_neighbours(const TetMesh& mesh, const VertexTets& around);

}  // namespace viscera::detail
