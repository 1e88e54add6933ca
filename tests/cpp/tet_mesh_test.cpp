// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/tet_mesh.hpp"

#include <gtest/gtest.h>

#include <map>
#include <set>
#include <stdexcept>

#include "fixtures.hpp"
#include "viscera/meshes.hpp"

namespace viscera {
namespace {

TetMesh unit_tet() { return test::corner_tet(1.0); }

std::string error_of(const TetMesh& m) {
  try {
    validate(m);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(TetMesh, UnitTetVolumeAndBoundary) {
  const TetMesh m = unit_tet();
  EXPECT_NO_THROW(validate(m));
  EXPECT_DOUBLE_EQ(tet_volumes(m)[0], 1.0 / 6.0);
  EXPECT_EQ(unique_edges(m).rows(), 6);
  const Faces f = boundary_faces(m);
  EXPECT_EQ(f.rows(), 4);
  EXPECT_NEAR(enclosed_volume(m.vertices, f), 1.0 / 6.0, 1e-15);
}

TEST(TetMesh, ValidationNamesTheProblem) {
  TetMesh m = unit_tet();
  std::swap(m.tets(0, 0), m.tets(0, 1));
  EXPECT_NE(error_of(m).find("tet 0"), std::string::npos);
  EXPECT_NE(error_of(m).find("inverted"), std::string::npos);

  m = unit_tet();
  m.vertices(2, 1) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(error_of(m).find("vertex 2"), std::string::npos);

  m = unit_tet();
  m.tets(0, 3) = 7;
  EXPECT_NE(error_of(m).find("out of range"), std::string::npos);

  m = unit_tet();
  m.vertices.row(3) << 1, 1, 0;  // coplanar: zero volume
  EXPECT_NE(error_of(m).find("degenerate"), std::string::npos);

  m = unit_tet();
  m.tets(0, 3) = 0;
  EXPECT_NE(error_of(m).find("repeats"), std::string::npos);
}

// conforming: every interior triangle shared by exactly two tets, boundary = the cube's surface
void expect_conforming_cube(const TetMesh& m, double side) {
  ASSERT_NO_THROW(validate(m));
  std::map<std::array<int, 3>, int> count;
  static constexpr int kFace[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};
  for (Eigen::Index t = 0; t < m.tets.rows(); ++t)
    for (const auto& f : kFace) {
      std::array<int, 3> key{m.tets(t, f[0]), m.tets(t, f[1]), m.tets(t, f[2])};
      std::sort(key.begin(), key.end());
      ++count[key];
    }
  for (const auto& [key, n] : count) {
    ASSERT_LE(n, 2);
    if (n == 1) {  // a boundary triangle lies on a face of the cube
      bool on_face = false;
      for (int a = 0; a < 3; ++a) {
        const double c0 = m.vertices(key[0], a), c1 = m.vertices(key[1], a), c2 = m.vertices(key[2], a);
        for (const double plane : {0.0, side})
          on_face = on_face || (std::abs(c0 - plane) < 1e-12 && std::abs(c1 - plane) < 1e-12 && std::abs(c2 - plane) < 1e-12);
      }
      ASSERT_TRUE(on_face) << "boundary triangle inside the cube: the mesh does not conform";
    }
  }
  EXPECT_NEAR(tet_volumes(m).sum(), side * side * side, 1e-12 * side * side * side);
  EXPECT_NEAR(enclosed_volume(m.vertices, boundary_faces(m)), side * side * side, 1e-12 * side * side * side);
}

TEST(Meshes, BoxesConformAndFillTheCube) {
  for (const int n : {1, 2, 3, 4, 8}) {
    expect_conforming_cube(box(n, 0.1, BoxLayout::bcc), 0.1);
    expect_conforming_cube(box(n, 0.1, BoxLayout::five), 0.1);
  }
  EXPECT_EQ(box(4, 0.1, BoxLayout::five).tets.rows(), 5 * 64);
  EXPECT_EQ(box(4, 0.1, BoxLayout::bcc).vertices.rows(), 125 + 64 + 6 * 16);  // corners, centres, boundary face centres
}

TEST(Meshes, CombinedConformsAndFillsTheCube) {
  for (const int n : {2, 4, 8}) expect_conforming_cube(combined(n, 0.1), 0.1);
  EXPECT_THROW(combined(3, 0.1), std::invalid_argument);
  EXPECT_THROW(box(0, 0.1), std::invalid_argument);
  EXPECT_THROW(box(2, -1.0), std::invalid_argument);
}

}  // namespace
}  // namespace viscera

namespace viscera {
namespace {

// the generated meshes are mirror-symmetric, so a symmetric load cannot make them lean
bool mirror_symmetric(const TetMesh& m, int axis, double side) {
  std::set<std::array<long, 3>> points;
  auto key = [&](Eigen::RowVector3d p) {
    return std::array<long, 3>{std::lround(p[0] / side * 1e6), std::lround(p[1] / side * 1e6), std::lround(p[2] / side * 1e6)};
  };
  for (Eigen::Index v = 0; v < m.vertices.rows(); ++v) points.insert(key(m.vertices.row(v)));
  std::set<std::array<std::array<long, 3>, 4>> tets, mirrored;
  for (Eigen::Index t = 0; t < m.tets.rows(); ++t) {
    std::array<std::array<long, 3>, 4> a, b;
    for (int c = 0; c < 4; ++c) {
      Eigen::RowVector3d p = m.vertices.row(m.tets(t, c));
      a[c] = key(p);
      p[axis] = side - p[axis];
      b[c] = key(p);
    }
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    tets.insert(a);
    mirrored.insert(b);
  }
  return tets == mirrored;
}

TEST(Meshes, AreMirrorSymmetric) {
  EXPECT_TRUE(mirror_symmetric(box(4), 0, 0.1));
  EXPECT_TRUE(mirror_symmetric(box(4), 1, 0.1));
  EXPECT_TRUE(mirror_symmetric(box(8), 0, 0.1));
  EXPECT_TRUE(mirror_symmetric(combined(4), 1, 0.1));
  EXPECT_FALSE(mirror_symmetric(combined(4), 0, 0.1));  // its halves differ, of course
}

}  // namespace
}  // namespace viscera
