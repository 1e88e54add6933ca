// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Generated rest meshes.

#include <string_view>

#include "viscera/tet_mesh.hpp"

namespace viscera {

enum class BoxLayout {
  bcc,   // cube corners and cube centres (a body-centred cubic lattice), Delaunay-tetrahedralised:
         // every interior tet alike, no preferred diagonal (the cospherical ties at the boundary are
         // split mirrored, where CGAL's Delaunay triangulation of the points splits them one way: a
         // live mesh replaces those tets, see LiveMesh)
  five,  // each cube split into 5 tets, the split alternating from cube to cube
};
BoxLayout box_layout_from_name(std::string_view name);  // throws std::invalid_argument
const char* name(BoxLayout layout);

// The cube [0, side]^3 [m] made of n^3 cubes.
TetMesh box(int n, double side = 0.1, BoxLayout layout = BoxLayout::bcc);

// The cube [0, side]^3 [m] with its half x < side/2 at resolution n and its half x > side/2 at 2n
// (bcc lattices of both halves, one conforming Delaunay tetrahedralisation). n even, >= 2.
TetMesh combined(int n, double side = 0.1);

}  // namespace viscera
