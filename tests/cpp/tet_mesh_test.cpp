// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/tet_mesh.hpp"

#include <gtest/gtest.h>

#include <array>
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

TEST(TetMesh, FunctionsCheckTheIndicesTheyRead) {
  TetMesh m = unit_tet();
  m.tets(0, 3) = 100000000;
  EXPECT_THROW(tet_volumes(m), std::invalid_argument);
  EXPECT_THROW(unique_edges(m), std::invalid_argument);
  EXPECT_THROW(boundary_faces(m), std::invalid_argument);
  EXPECT_THROW(mesh_warnings(m), std::invalid_argument);
  Faces faces(1, 3);
  faces << 0, 1, -1;
  EXPECT_THROW(enclosed_volume(unit_tet().vertices, faces), std::invalid_argument);
}

// two corner tets: the second given by its vertices (appended) and its tet
TetMesh with_tet(TetMesh m, const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>& extra, std::array<int, 4> tet) {
  const Eigen::Index nv = m.vertices.rows();
  m.vertices.conservativeResize(nv + extra.rows(), 3);
  m.vertices.bottomRows(extra.rows()) = extra;
  m.tets.conservativeResize(m.tets.rows() + 1, 4);
  for (int a = 0; a < 4; ++a) m.tets(m.tets.rows() - 1, a) = tet[a];
  const auto r = m.tets.row(m.tets.rows() - 1);
  if (signed_volume(m.vertices.row(r[0]), m.vertices.row(r[1]), m.vertices.row(r[2]), m.vertices.row(r[3])) < 0)
    std::swap(m.tets(m.tets.rows() - 1, 2), m.tets(m.tets.rows() - 1, 3));
  return m;
}

TEST(TetMesh, TheSharedCheckRefusesWhatNoBodyIs) {
  const TetMesh one = unit_tet();
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> none(0, 3), apex(1, 3), apex2(1, 3);
  apex << 0.3, 0.3, -1.0;
  apex2 << 0.2, 0.2, 0.5;
  // a tet given twice
  EXPECT_NE(error_of(with_tet(one, none, {0, 1, 2, 3})).find("same vertices"), std::string::npos);
  // three tets on the face (0, 1, 2)
  const TetMesh two = with_tet(one, apex, {0, 2, 1, 4});
  EXPECT_EQ(error_of(two), "");
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> far(1, 3);
  far << 0.25, 0.25, 2.0;
  EXPECT_NE(error_of(with_tet(two, far, {0, 1, 2, 5})).find("shared by 3 tets"), std::string::npos);
  // two tets on the same side of their shared face
  EXPECT_NE(error_of(with_tet(one, apex2, {0, 1, 2, 4})).find("same side"), std::string::npos);
  // a piece inside another
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> small = one.vertices * 0.2;
  small.rowwise() += Eigen::RowVector3d(0.1, 0.1, 0.1);
  EXPECT_NE(error_of(with_tet(one, small, {4, 5, 6, 7})).find("overlap"), std::string::npos);
  // beyond the range of double
  TetMesh huge = one;
  huge.vertices *= 1e200;
  EXPECT_NE(error_of(huge).find("beyond the range of double"), std::string::npos);
}

TEST(TetMesh, WarningsNameCracksAndUnheldPieces) {
  const TetMesh one = unit_tet();
  EXPECT_TRUE(mesh_warnings(one).empty());
  // a second tet touching the first along a face, through copies of its vertices
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> copies(4, 3);
  copies << 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1;
  const TetMesh cracked = with_tet(one, copies, {4, 5, 6, 7});
  EXPECT_EQ(error_of(cracked), "");
  const auto w = mesh_warnings(cracked);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_NE(w[0].find("coincide"), std::string::npos) << w[0];
  EXPECT_NE(w[0].find("3 such pairs"), std::string::npos) << w[0];
  // with a vertex of the first fixed, the second piece is held by nothing
  const auto held = mesh_warnings(cracked, {0});
  ASSERT_EQ(held.size(), 2u);
  EXPECT_NE(held[1].find("no fixed vertex"), std::string::npos) << held[1];
  EXPECT_EQ(mesh_warnings(cracked, {0, 4}).size(), 1u);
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

namespace viscera {
namespace {

// a box or combined mesh is the same layout at every size: its vertices scale, its tets stay (the
// Delaunay ties of the lattice were once broken by rounding, so box(4) had 1028 tets at 0.1 m, 1076
// at 0.04 m and 1108 at 1 m)
TEST(Meshes, TheLayoutDoesNotDependOnTheSize) {
  auto same_layout = [](const TetMesh& a, const TetMesh& b, double scale) {
    if (a.tets != b.tets || a.vertices.rows() != b.vertices.rows()) return false;
    return ((a.vertices * scale - b.vertices).cwiseAbs().maxCoeff() <= 1e-12 * scale);
  };
  for (const int n : {2, 3, 4, 5, 8}) {
    const TetMesh unit = box(n, 1.0);
    for (const double side : {0.1, 0.04, 0.3, 7.0})
      EXPECT_TRUE(same_layout(unit, box(n, side), side)) << "box(" << n << ", " << side << ")";
    EXPECT_TRUE(same_layout(box(n, 1.0, BoxLayout::five), box(n, 0.04, BoxLayout::five), 0.04));
  }
  for (const int n : {2, 4})
    for (const double side : {0.1, 0.04, 0.3}) EXPECT_TRUE(same_layout(combined(n, 1.0), combined(n, side), side));
}

}  // namespace
}  // namespace viscera
