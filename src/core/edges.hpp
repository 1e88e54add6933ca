// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the unique edges of a tet mesh, each with the summed volume of the tets sharing it.

#include <vector>

#include "viscera/tet_mesh.hpp"

namespace viscera::detail {

struct EdgeVolume {
  int i, j;       // i < j
  double volume;  // sum of the volumes of the tets sharing the edge [m^3]
};

// Sorted by (i, j). tet_volumes: #T volumes to sum (zeros when only the edges are wanted).
std::vector<EdgeVolume> edges_with_volumes(const TetMesh& mesh, const Eigen::VectorXd& tet_volumes);

}  // namespace viscera::detail
