// SPDX-License-Identifier: GPL-3.0-or-later
// The isotropic_fit rule of a tet's springs (src/core/tet_fit.hpp).

#include "../../src/core/tet_fit.hpp"

#include <cmath>
#include <algorithm>
#include <cstdio>
#include <random>
#include <vector>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "../../src/core/adjacency.hpp"
#include "viscera/meshes.hpp"

namespace viscera::detail {
namespace {

using Corners = Eigen::Matrix<double, 4, 3>;

Corners corners(const TetMesh& m, Eigen::Index t) {
  Corners x;
  for (int a = 0; a < 4; ++a) x.row(a) = m.vertices.row(m.tets(t, a));
  return x;
}

double volume(const Corners& x) {
  return (x.row(1) - x.row(0)).dot(Eigen::RowVector3d(x.row(2) - x.row(0)).cross(Eigen::RowVector3d(x.row(3) - x.row(0)))) / 6.0;
}

// the full 81-component tensor sum_s k_s q_s^2 / V n_s^(x4), built here from the definition
double full_tensor_error(const Corners& x, const TetFit& fit, double mu) {
  double c[3][3][3][3] = {};
  auto add = [&](Eigen::Vector3d n, double weight) {
    n.normalize();
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        for (int k = 0; k < 3; ++k)
          for (int l = 0; l < 3; ++l) c[i][j][k][l] += weight * n[i] * n[j] * n[k] * n[l];
  };
  const double v = volume(x);
  for (int e = 0; e < 6; ++e) {
    const Eigen::Vector3d d = (x.row(kTetEdges[e][1]) - x.row(kTetEdges[e][0])).transpose();
    add(d, fit.edges[e] * d.squaredNorm() / v);
  }
  for (int f = 0; f < kFeatureSprings; ++f) {
    const int* p = kFeatureEdges[f];
    const Eigen::Vector3d a = (x.row(p[1]) - x.row(p[0])).transpose(), b = (x.row(p[3]) - x.row(p[2])).transpose();
    const double q = feature_length(x, f);
    add(a.cross(b), fit.features[f] * q * q / v);
  }
  double error = 0.0, norm = 0.0;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 3; ++k)
        for (int l = 0; l < 3; ++l) {
          const double t = mu * ((i == j) * (k == l) + (i == k) * (j == l) + (i == l) * (j == k));
          error += (c[i][j][k][l] - t) * (c[i][j][k][l] - t);
          norm += t * t;
        }
  return std::sqrt(error / norm);
}

TEST(TetFit, FeatureLengthsAreHeightsAndDistancesBetweenOppositeEdges) {
  Corners x;
  x << 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 5;  // a corner tet: heights over the axis planes are the axes
  EXPECT_NEAR(feature_length(x, 1), 2.0, 1e-14);  // corner 1 over the face 0 2 3 (the plane x = 0)
  EXPECT_NEAR(feature_length(x, 2), 3.0, 1e-14);
  EXPECT_NEAR(feature_length(x, 3), 5.0, 1e-14);
  // corner 0 over the face 1 2 3: 1 / sqrt(1/4 + 1/9 + 1/25)
  EXPECT_NEAR(feature_length(x, 0), 1.0 / std::sqrt(0.25 + 1.0 / 9 + 0.04), 1e-14);
  // edges 01 (the x axis) and 23 (in the plane x = 0): their distance is 0 along x... both lines
  // meet the x = 0 plane; 01 passes through the origin, so the distance is that of the origin to
  // the line 23 in the yz plane: 15 / sqrt(9 + 25)
  EXPECT_NEAR(feature_length(x, 4), 15.0 / std::sqrt(34.0), 1e-14);
}

TEST(TetFit, TheFittedTensorIsTheReportedDistanceFromTheTarget) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> jitter(-0.25, 0.25);
  const double mu = 1.2e4;  // E = 3e4 Pa at nu = 1/4
  int n = 0;
  std::vector<double> fitted, eq2;
  for (int trial = 0; trial < 300; ++trial) {
    Corners x;  // a regular tet, jittered: well shaped
    x << 1, 1, 1, -1, 1, -1, 1, -1, -1, -1, -1, 1;  // positively oriented
    for (int a = 0; a < 4; ++a)
      for (int c = 0; c < 3; ++c) x(a, c) = 0.01 * (x(a, c) + jitter(rng));
    if (volume(x) <= 0.0) continue;
    const TetFit fit = fit_tet(x, mu);
    ++n;
    for (const double k : fit.edges) EXPECT_GE(k, 0.0);
    for (const double k : fit.features) EXPECT_GE(k, 0.0);
    EXPECT_NEAR(full_tensor_error(x, fit, mu), fit.residual, 1e-9);
    EXPECT_NEAR((spring_tensor(x, fit) - isotropic_tensor(mu)).norm() / isotropic_tensor(mu).norm(), fit.residual, 1e-12);
    // the isotropic part is exact: <C_T, T> = <T, T>
    EXPECT_NEAR(spring_tensor(x, fit).dot(isotropic_tensor(mu)) / isotropic_tensor(mu).squaredNorm(), 1.0, 1e-12);
    // and no other non-negative choice of the 13 is closer than the least-squares fit before scaling:
    // eq. 2's own springs (edges E V / l^2, no features) are not
    TetFit vg;
    const double v = volume(x);
    for (int e = 0; e < 6; ++e)
      vg.edges[e] = 2.5 * mu * v / (x.row(kTetEdges[e][1]) - x.row(kTetEdges[e][0])).squaredNorm();
    EXPECT_LT(fit.residual, full_tensor_error(x, vg, mu));
    fitted.push_back(fit.residual);
    eq2.push_back(full_tensor_error(x, vg, mu));
  }
  EXPECT_GT(n, 250);
  // 13 springs cannot make every tensor of the 15-dimensional fully symmetric space: a generic tet
  // keeps a residual, but a much smaller one than eq. 2's
  std::sort(fitted.begin(), fitted.end());
  std::sort(eq2.begin(), eq2.end());
  std::printf("residual, median (max): fit %.3f (%.3f), eq. 2 %.3f (%.3f)\n", fitted[fitted.size() / 2], fitted.back(),
              eq2[eq2.size() / 2], eq2.back());
  EXPECT_LT(fitted[fitted.size() / 2], 0.1 * eq2[eq2.size() / 2]);
}

TEST(TetFit, EqTwoIsExactlyIsotropicInTheMeanButNotPerTet) {
  // a regular tet under eq. 2 (k = E V / l^2): the cubic tensor C1111 = E, C1122 = E / 2 in the
  // cube's axes, against the isotropic 3 mu = 1.2 E and mu = 0.4 E
  Corners x;
  x << 1, 1, 1, -1, 1, -1, 1, -1, -1, -1, -1, 1;  // positively oriented
  const double mu = 0.4;
  TetFit vg;
  for (int e = 0; e < 6; ++e) vg.edges[e] = volume(x) / 8.0;  // E = 1, l^2 = 8
  EXPECT_NEAR(spring_tensor(x, vg).dot(isotropic_tensor(mu)), isotropic_tensor(mu).squaredNorm(), 1e-12);
  EXPECT_NEAR(full_tensor_error(x, vg, mu), std::sqrt(1.0 / 24.0), 1e-12);  // 3 (0.2 E)^2 + 18 (0.1 E)^2 over 45 (0.4 E)^2
  EXPECT_LT(fit_tet(x, mu).residual, 1e-9);  // with the feature springs, exact
}

TEST(TetFit, TheBoxLayoutsFitExactly) {
  for (const BoxLayout layout : {BoxLayout::bcc, BoxLayout::five}) {
    const TetMesh m = box(4, 0.1, layout);
    int exact = 0;
    double worst = 0.0;
    for (Eigen::Index t = 0; t < m.tets.rows(); ++t) {
      const double r = fit_tet(corners(m, t), 1.2e4).residual;
      worst = std::max(worst, r);
      exact += r < 1e-9;
    }
    std::printf("%s: %d of %d tets exact, worst residual %.3f\n", name(layout), exact, int(m.tets.rows()), worst);
    // the five layout's tets (cube corners and the regular tet) all fit; of the bcc layout's, the
    // lattice tets do, the half octahedra at the faces (and the mirror planes) do not
    if (layout == BoxLayout::five) EXPECT_LT(worst, 1e-9);
    else EXPECT_GT(exact, 0.4 * m.tets.rows());
  }
}

}  // namespace
}  // namespace viscera::detail
