// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Shape quality of tetrahedra.

#include <Eigen/Core>

#include "viscera/tet_mesh.hpp"

namespace viscera {

// The centre [m] of the sphere through a, b, c, d; not finite for a flat tet.
Eigen::Vector3d circumcentre(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                             const Eigen::Vector3d& d);

// Circumradius / shortest edge (dimensionless) of the tetrahedron (a, b, c, d) [m]: sqrt(6)/4 = 0.612 for a regular
// tet, large for needles and caps; +inf for a flat tet (any orientation; slivers can stay small).
double radius_edge_ratio(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                         const Eigen::Vector3d& d);

// The six interior dihedral angles [degrees] of the tetrahedron at its edges (a,b), (a,c), (a,d),
// (b,c), (b,d), (c,d): acos(1/3) = 70.53 degrees each for a regular tet; near 0 or 180 for slivers.
Eigen::Matrix<double, 6, 1> dihedral_angles_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                                const Eigen::Vector3d& c, const Eigen::Vector3d& d);

struct TetQuality {
  double min_dihedral_deg = 0.0;  // smallest dihedral angle of any tet [degrees]
  double max_dihedral_deg = 0.0;  // largest [degrees]
  double max_radius_edge = 0.0;   // largest radius_edge_ratio
};

// The quality figures of a mesh's tets; std::invalid_argument on a mesh without tets or with an index
// out of range (nothing else is checked).
TetQuality tet_quality(const TetMesh& mesh);

}  // namespace viscera
