// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/quality.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <utility>

#include "fixtures.hpp"

namespace viscera {
namespace {

TEST(Quality, RegularTet) {
  const Eigen::Vector3d a(1, 1, 1), b(1, -1, -1), c(-1, 1, -1), d(-1, -1, 1);
  EXPECT_NEAR(radius_edge_ratio(a, b, c, d), std::sqrt(6.0) / 4.0, 1e-14);
  const auto angles = dihedral_angles_deg(a, b, c, d);
  for (int e = 0; e < 6; ++e) EXPECT_NEAR(angles[e], std::acos(1.0 / 3.0) * 180.0 / std::numbers::pi, 1e-12);
  TetMesh m;
  m.vertices.resize(4, 3);
  m.vertices << a.transpose(), b.transpose(), c.transpose(), d.transpose();
  m.tets.resize(1, 4);
  m.tets << 0, 1, 2, 3;
  if (tet_volumes(m)[0] < 0) std::swap(m.tets(0, 2), m.tets(0, 3));
  const TetQuality q = tet_quality(m);
  EXPECT_NEAR(q.min_dihedral_deg, 70.528779365509308, 1e-10);
  EXPECT_NEAR(q.max_dihedral_deg, 70.528779365509308, 1e-10);
  EXPECT_NEAR(q.max_radius_edge, 0.61237243569579447, 1e-14);
}

TEST(Quality, CornerTetAndFlatTet) {
  // corner tet: circumcentre (a/2, a/2, a/2), R = a sqrt(3)/2, shortest edge a; right angles at the
  // axis edges, acos(1/sqrt(3)) = 54.74 degrees at the slanted ones
  const TetMesh m = test::corner_tet(2.0);
  const TetQuality q = tet_quality(m);
  EXPECT_NEAR(q.max_radius_edge, std::sqrt(3.0) / 2.0, 1e-14);
  EXPECT_NEAR(q.max_dihedral_deg, 90.0, 1e-12);
  EXPECT_NEAR(q.min_dihedral_deg, std::acos(1.0 / std::sqrt(3.0)) * 180.0 / std::numbers::pi, 1e-12);
  const Eigen::Vector3d o(0, 0, 0), x(1, 0, 0), y(0, 1, 0), xy(1, 1, 0);
  EXPECT_EQ(radius_edge_ratio(o, x, y, xy), std::numeric_limits<double>::infinity());
  EXPECT_THROW(tet_quality(TetMesh{}), std::invalid_argument);
  TetMesh bad = m;
  bad.tets(0, 3) = 4;
  EXPECT_THROW(tet_quality(bad), std::invalid_argument);
}

// From about 1e77 m or 1e-77 m on the corner tet's fourth powers overflow or underflow: measured scaled (its
// dihedral angles came out 45 degrees, its ratio inf, its circumcentre NaN)
TEST(Quality, ExtremeScalesMeasureAsUnitOnes) {
  const Eigen::Vector3d o(0, 0, 0), x(1, 0, 0), y(0, 1, 0), z(0, 0, 1);
  const auto angles = dihedral_angles_deg(o, x, y, z);
  for (const double scale : {1e-200, 1e-120, 1e-85, 1e-65, 1e65, 1e78, 1e95, 1e120, 1e200}) {
    const Eigen::Vector3d shift(0.5 * scale, -2.0 * scale, 0.0);
    const Eigen::Vector3d a = shift, b = scale * x + shift, c = scale * y + shift, d = scale * z + shift;
    EXPECT_NEAR(radius_edge_ratio(a, b, c, d), std::sqrt(3.0) / 2.0, 1e-14) << scale;
    EXPECT_LT((dihedral_angles_deg(a, b, c, d) - angles).cwiseAbs().maxCoeff(), 1e-10) << scale;
    EXPECT_LT(((circumcentre(a, b, c, d) - shift) / scale - Eigen::Vector3d::Constant(0.5)).norm(), 1e-14) << scale;
  }
}

}  // namespace
}  // namespace viscera
