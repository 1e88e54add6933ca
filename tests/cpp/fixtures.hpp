// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Tiny meshes shared by the tests.

#include "viscera/tet_mesh.hpp"

namespace viscera::test {

// the corner tet of edge a [m]: three axis edges of length a, three face diagonals of length a sqrt(2)
inline TetMesh corner_tet(double a) {
  TetMesh m;
  m.vertices.resize(4, 3);
  m.vertices << 0, 0, 0, a, 0, 0, 0, a, 0, 0, 0, a;
  m.tets.resize(1, 4);
  m.tets << 0, 1, 2, 3;
  return m;
}

}  // namespace viscera::test
