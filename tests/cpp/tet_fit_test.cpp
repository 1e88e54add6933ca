// SPDX-License-Identifier: GPL-3.0-or-later
// The isotropic_fit rule of a tet's springs (src/core/tet_fit.hpp).

#include "../../src/core/tet_fit.hpp"

#include <cmath>
#include <algorithm>
#include <array>
#include <cstdio>
#include <random>
#include <vector>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "../../src/core/adjacency.hpp"
#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/model.hpp"
#include "viscera/state.hpp"
#include "viscera/step.hpp"
#include "../../src/core/tet_terms.hpp"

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

// the full 81-component tensor sum_s k_s q_s^2 / V n_s^(x4) of a tet's 13 springs and its 6 fibres (s / V
// n^(x4)), built here from the definition (q: the spring's length, n: its direction, the normal of a
// and b for a feature spring, the icosahedron's axis for a fibre)
using Tensor = std::array<std::array<std::array<std::array<double, 3>, 3>, 3>, 3>;
Tensor full_tensor(const Corners& x, const TetFit& fit) {
  Tensor c{};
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
  for (int b = 0; b < kFibres; ++b)  // a fibre of stiffness s [J]: s / V n^(x4)
    add(Eigen::Vector3d(kFibreAxes[b][0], kFibreAxes[b][1], kFibreAxes[b][2]), fit.fibres[b] / v);
  return c;
}

double full_tensor_error(const Corners& x, const TetFit& fit, double mu) {
  const Tensor c = full_tensor(x, fit);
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

// The terms of a tet with a unit stiffness on each feature spring, in kFeatureEdges order: e and g
// of each (for_each_tet_term), at positions x of its corners
struct FeatureTerms {
  double e[kFeatureSprings];
  double g[kFeatureSprings][4][3];
};
FeatureTerms feature_terms(const Corners& rest, const Corners& x) {
  static constexpr int kCorners[4] = {0, 1, 2, 3};
  double stiffness[kFeatureSprings], lengths[kFeatureSprings], positions[12];
  for (int f = 0; f < kFeatureSprings; ++f) stiffness[f] = 1.0, lengths[f] = feature_length(rest, f);
  const std::array<double, 9> frame = rest_frame(rest);
  const double v0 = volume(rest);
  for (int c = 0; c < 4; ++c)
    for (int i = 0; i < 3; ++i) positions[3 * c + i] = x(c, i);
  TetTermsView view;
  view.nt = 1, view.tets = kCorners, view.rest_volumes = &v0;
  view.feature_stiffness = stiffness, view.feature_lengths = lengths, view.rest_frames = frame.data();
  FeatureTerms out{};
  int f = 0;
  for_each_tet_term(view, 0, positions, [&](double, double e, const auto& g) {
    out.e[f] = e;
    for (int c = 0; c < 4; ++c)
      for (int i = 0; i < 3; ++i) out.g[f][c][i] = g[c][i];
    ++f;
  });
  EXPECT_EQ(f, kFeatureSprings);
  return out;
}

// The heights are measured as distances 6 V / |a x b|, the distances between opposite edges along
// their material lines |F n| (feature_edges.hpp): at rest both have the distance's first variation
// (so the fit and the linear response are those of the distances), and where two opposite edges turn
// parallel the material line's gradient stays at its rest size, where the distance's grows as 1 / |a x b|
TEST(TetFit, FeatureSpringsHaveTheDistancesFirstVariationAndABoundedGradient) {
  std::mt19937 rng(5);
  std::normal_distribution<double> normal(0.0, 1.0);
  double worst = 0.0;
  for (int trial = 0; trial < 200; ++trial) {
    Corners x;
    for (int c = 0; c < 4; ++c)
      for (int i = 0; i < 3; ++i) x(c, i) = 0.01 * normal(rng);
    if (volume(x) < 0.0) x.row(0).swap(x.row(1));
    const FeatureTerms terms = feature_terms(x, x);
    const double h = 1e-8;
    for (int f = 0; f < kFeatureSprings; ++f) {
      EXPECT_NEAR(terms.e[f], 0.0, 1e-14);
      double largest = 0.0, difference = 0.0;
      for (int c = 0; c < 4; ++c)
        for (int i = 0; i < 3; ++i) {
          Corners up = x, down = x;
          up(c, i) += h, down(c, i) -= h;
          const double fd = (feature_length(up, f) - feature_length(down, f)) / (2.0 * h);
          largest = std::max(largest, std::abs(fd));
          difference = std::max(difference, std::abs(fd - terms.g[f][c][i]));
        }
      worst = std::max(worst, difference / largest);
    }
  }
  EXPECT_LT(worst, 1e-5);
  // edges 0-2 and 1-3 of a regular tet turning parallel (V / V0 from 0.0085 down)
  const double side = 0.01, lift = 0.6 * side;
  Corners rest;
  rest << 0, 0, 0, side, 0, 0, side / 2, side * std::sqrt(3.0) / 2, 0, side / 2, side * std::sqrt(3.0) / 6,
      side * std::sqrt(2.0 / 3.0);
  const FeatureTerms at_rest = feature_terms(rest, rest);
  auto norm = [](const double (&g)[4][3]) {
    double n = 0.0;
    for (int c = 0; c < 4; ++c)
      for (int i = 0; i < 3; ++i) n += g[c][i] * g[c][i];
    return std::sqrt(n);
  };
  constexpr int kPair = 5;  // 02|13
  ASSERT_EQ(kFeatureEdges[kPair][1], 2);
  ASSERT_EQ(kFeatureEdges[kPair][3], 3);
  for (const double eps : {1e-1, 1e-2, 1e-3}) {
    Corners x;
    x << 0, 0, 0, 0, lift, 0.2 * side, side, 0, 0, side, lift, (0.2 - eps) * side;
    const FeatureTerms terms = feature_terms(rest, x);
    EXPECT_LT(norm(terms.g[kPair]), 1.5 * norm(at_rest.g[kPair])) << eps;
    // the distance's, for comparison: 3.16, 39 and 399 times its rest size
    double g_distance = 0.0;
    for (int c = 0; c < 4; ++c)
      for (int i = 0; i < 3; ++i) {
        Corners up = x, down = x;
        up(c, i) += 1e-10, down(c, i) -= 1e-10;
        const double fd = (feature_length(up, kPair) - feature_length(down, kPair)) / 2e-10;
        g_distance += fd * fd;
      }
    EXPECT_GT(std::sqrt(g_distance), 0.2 / eps * norm(at_rest.g[kPair])) << eps;
  }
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
    for (const double k : fit.fibres) EXPECT_EQ(k, 0.0);  // (isotropic_fibres' own)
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
  EXPECT_LT(fit_tet(x, mu).residual, 1e-6);  // with the feature springs, exact (but for the ridge term, ~1e-7)
}

TEST(TetFit, TheBoxLayoutsFitExactly) {
  for (const BoxLayout layout : {BoxLayout::bcc, BoxLayout::five}) {
    const TetMesh m = box(4, 0.1, layout);
    int exact = 0;
    double worst = 0.0;
    for (Eigen::Index t = 0; t < m.tets.rows(); ++t) {
      const double r = fit_tet(corners(m, t), 1.2e4).residual;
      worst = std::max(worst, r);
      exact += r < 1e-5;
    }
    std::printf("%s: %d of %d tets exact, worst residual %.3g\n", name(layout), exact, int(m.tets.rows()), worst);
    // the five layout's tets (cube corners and the regular tet) all fit; of the bcc layout's, the
    // lattice tets do, the half octahedra at the faces (and the mirror planes) do not
    if (layout == BoxLayout::five) EXPECT_LT(worst, 1e-6);
    else EXPECT_GT(exact, 0.4 * m.tets.rows());
  }
}

// the springs of a tet do not depend on the order of its corners: where the least-squares fit is not
// unique (symmetric tets) the ridge term picks one fit, the same for every order (a mirrored tet gets
// its image's springs, and the body does not lean)
TEST(TetFit, TheSpringsDoNotDependOnTheOrderOfTheCorners) {
  static constexpr int kEven[12][4] = {{0, 1, 2, 3}, {0, 2, 3, 1}, {0, 3, 1, 2}, {1, 0, 3, 2}, {1, 2, 0, 3}, {1, 3, 2, 0},
                                       {2, 0, 1, 3}, {2, 1, 3, 0}, {2, 3, 0, 1}, {3, 0, 2, 1}, {3, 1, 0, 2}, {3, 2, 1, 0}};
  auto edge_of = [](int a, int b) {
    for (int e = 0; e < 6; ++e)
      if ((kTetEdges[e][0] == a && kTetEdges[e][1] == b) || (kTetEdges[e][0] == b && kTetEdges[e][1] == a)) return e;
    return -1;
  };
  std::vector<Corners> tets;
  Corners regular;
  regular << 1, 1, 1, -1, 1, -1, 1, -1, -1, -1, -1, 1;
  tets.push_back(regular);
  const TetMesh m = box(2, 0.1, BoxLayout::bcc);
  for (Eigen::Index t = 0; t < m.tets.rows(); t += 7) tets.push_back(corners(m, t));
  const TetMesh five = box(1, 0.1, BoxLayout::five);
  for (Eigen::Index t = 0; t < five.tets.rows(); ++t) tets.push_back(corners(five, t));
  double worst = 0.0;
  for (const Corners& x : tets) {
    const TetFit fit = fit_tet(x, 1.2e4);
    double scale = 0.0;
    for (const double k : fit.edges) scale = std::max(scale, k);
    for (const double k : fit.features) scale = std::max(scale, k);
    for (const auto& p : kEven) {
      Corners y;
      for (int c = 0; c < 4; ++c) y.row(c) = x.row(p[c]);
      const TetFit other = fit_tet(y, 1.2e4);
      for (int e = 0; e < 6; ++e)
        worst = std::max(worst, std::abs(other.edges[e] - fit.edges[edge_of(p[kTetEdges[e][0]], p[kTetEdges[e][1]])]) / scale);
      for (int c = 0; c < 4; ++c) worst = std::max(worst, std::abs(other.features[c] - fit.features[p[c]]) / scale);
      for (int f = 4; f < 7; ++f) {  // the distance between edges p0p1 and p2p3 is the old one of the pair holding p0p1
        const int* q = kFeatureEdges[f];
        const int old = edge_of(p[q[0]], p[q[1]]);
        const int match = old == 0 || old == 5 ? 4 : old == 1 || old == 4 ? 5 : 6;
        worst = std::max(worst, std::abs(other.features[f] - fit.features[match]) / scale);
      }
    }
  }
  EXPECT_LT(worst, 1e-6);
}

// a few jittered tets of the five layout, as a model under the rule (no gravity, no damping)
Model jittered_model(double poisson, std::uint32_t seed, StiffnessRule rule = StiffnessRule::isotropic_fit) {
  const TetMesh mesh = test::jittered(box(1, 0.02, BoxLayout::five), 0.002, seed);
  ModelOptions o;
  o.stiffness = rule;
  o.damping = DampingRule::none;
  o.material.poisson = poisson;
  o.gravity = Eigen::Vector3d::Zero();
  return make_model(mesh, o);
}

// the stiffness matrix at rest of the springs (k u u^T) and the tets' own terms (s g g^T)
Eigen::MatrixXd network_stiffness(const Model& model) {
  const int nv = model.n_vertices();
  Eigen::MatrixXd network = Eigen::MatrixXd::Zero(3 * nv, 3 * nv);
  for (int s = 0; s < model.n_springs(); ++s) {  // k u u^T in the blocks ii, jj, -ij, -ji
    const int i = model.springs[2 * s], j = model.springs[2 * s + 1];
    Eigen::Vector3d u;
    for (int c = 0; c < 3; ++c) u[c] = model.rest_positions[3 * j + c] - model.rest_positions[3 * i + c];
    const Eigen::Matrix3d b = model.stiffness[s] * u.normalized() * u.normalized().transpose();
    network.block<3, 3>(3 * i, 3 * i) += b, network.block<3, 3>(3 * j, 3 * j) += b;
    network.block<3, 3>(3 * i, 3 * j) -= b, network.block<3, 3>(3 * j, 3 * i) -= b;
  }
  const TetTermsView view = tet_terms_view(model);
  for (int t = 0; t < model.n_tets(); ++t) {
    const int* k = model.tets.data() + 4 * t;
    for_each_tet_term(view, t, model.rest_positions.data(), [&](double s, double e, const auto& g) {
      EXPECT_NEAR(e, 0.0, 1e-15);  // at rest
      for (int c = 0; c < 4; ++c)
        for (int d = 0; d < 4; ++d)
          for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) network(3 * k[c] + a, 3 * k[d] + b) += s * g[c][a] * g[d][b];
    });
  }
  return network;
}

// linearised at rest, the 13 springs of every tet (and its volume term) are exactly the P1 element of
// the tensor C_T (+ (lambda - mu) d d): stiffness matrices equal to 1e-12
TEST(TetFit, TheSpringsAreTheP1ElementOfTheirTensor) {
  for (const auto& [rule, poisson] : {std::pair(StiffnessRule::isotropic_fit, 0.25), std::pair(StiffnessRule::isotropic_fit, 0.45),
                                     std::pair(StiffnessRule::isotropic_fibres, 0.25), std::pair(StiffnessRule::isotropic_fibres, 0.45)}) {
    const Model model = jittered_model(poisson, 3, rule);
    const int nv = model.n_vertices();
    const Eigen::MatrixXd network = network_stiffness(model);
    Eigen::MatrixXd fem = Eigen::MatrixXd::Zero(3 * nv, 3 * nv);
    for (int t = 0; t < model.n_tets(); ++t) {
      const int* k = model.tets.data() + 4 * t;
      // P1: K_(ca)(db) = V C_aibj G_ci G_dj, C_T from the tet's 13 stiffnesses by its definition
      Corners x;
      for (int c = 0; c < 4; ++c)
        for (int a = 0; a < 3; ++a) x(c, a) = model.rest_positions[3 * k[c] + a];
      const double v = volume(x);
      Eigen::Matrix3d edges;
      for (int c = 0; c < 3; ++c) edges.col(c) = (x.row(c + 1) - x.row(0)).transpose();
      const Eigen::Matrix3d inverse = edges.inverse();  // rows: gradients of the barycentric coordinates 1..3
      Eigen::Matrix<double, 4, 3> grad;
      grad.bottomRows<3>() = inverse;
      grad.row(0) = -inverse.colwise().sum();
      TetFit fit;
      // (each rule's own arrays: the other's are empty)
      if (rule == StiffnessRule::isotropic_fit) {
        for (int e = 0; e < 6; ++e) fit.edges[e] = model.tet_edge_stiffness[6 * t + e];
        for (int f = 0; f < kFeatureSprings; ++f) fit.features[f] = model.feature_stiffness[kFeatureSprings * t + f];
      } else {
        for (int b = 0; b < kFibres; ++b) fit.fibres[b] = model.fibre_stiffness[kFibres * t + b];
      }
      Tensor tensor = full_tensor(x, fit);
      for (int i = 0; i < 3; ++i)
        for (int p = 0; p < 3; ++p) tensor[i][i][p][p] += model.volume_modulus;
      for (int c = 0; c < 4; ++c)
        for (int d = 0; d < 4; ++d)
          for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
              double sum = 0.0;
              for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) sum += tensor[a][i][b][j] * grad(c, i) * grad(d, j);
              fem(3 * k[c] + a, 3 * k[d] + b) += v * sum;
            }
    }
    EXPECT_EQ(poisson > 0.25, model.volume_modulus > 0.0);
    EXPECT_LT((network - fem).norm(), 1e-12 * fem.norm()) << name(rule) << ", nu = " << poisson;
  }
}

// isotropic_fibres: on every tet, however badly shaped (slivers, needles, caps), the 6 fibres' tensor is
// the isotropic one, and linearised the tet is the P1 element of C(E, nu) itself
TEST(TetFit, TheFibresAreExactlyIsotropicOnEveryTet) {
  std::mt19937 rng(21);
  std::uniform_real_distribution<double> coordinate(-1.0, 1.0);
  const double mu = 1.2e4;
  int n = 0;
  double worst = 0.0;
  for (int trial = 0; trial < 2000; ++trial) {
    Corners x;
    for (int a = 0; a < 4; ++a)
      for (int c = 0; c < 3; ++c) x(a, c) = 0.01 * coordinate(rng);
    if (trial % 4 == 0) x.row(3) = 0.3 * x.row(0) + 0.3 * x.row(1) + 0.4 * x.row(2) + 1e-4 * x.row(3);  // a sliver
    if (volume(x) < 0.0) x.row(0).swap(x.row(1));
    if (!(volume(x) > 0.0)) continue;
    const TetFit fit = fibre_tet(x, mu);
    ++n;
    for (const double k : fit.edges) EXPECT_EQ(k, 0.0);
    for (const double k : fit.features) EXPECT_EQ(k, 0.0);
    for (const double k : fit.fibres) EXPECT_NEAR(k, 2.5 * mu * volume(x), 1e-9 * mu * volume(x));  // (a sliver's volume: to rounding)
    worst = std::max(worst, full_tensor_error(x, fit, mu));
    EXPECT_LT(fit.residual, 1e-14);
  }
  EXPECT_GT(n, 1900);
  EXPECT_LT(worst, 1e-9);  // (rebuilt here with this file's volume, which a sliver's rounding shifts by ~1e-12)
  // and the fibres' stretch is 1 at rest and follows F: under x -> A x, |A n| (a fibre's gradient of
  // corner c is gamma_c u, so sum_c gamma_c x_c = F n)
  Corners x;
  x << 0, 0, 0, 0.02, 0.001, 0, 0.003, 0.015, 0, 0.002, 0.004, 0.01;
  Eigen::Matrix3d a;
  a << 1.1, 0.2, -0.1, 0.05, 0.9, 0.3, -0.2, 0.1, 1.3;
  Model model = jittered_model(0.25, 1, StiffnessRule::isotropic_fibres);
  const TetTermsView view = tet_terms_view(model);
  ASSERT_NE(view.fibre_stiffness, nullptr);
  ASSERT_EQ(view.feature_stiffness, nullptr);
  std::vector<double> deformed(model.rest_positions.begin(), model.rest_positions.end());
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Eigen::Vector3d p = a * Eigen::Vector3d(deformed[3 * v], deformed[3 * v + 1], deformed[3 * v + 2]);
    for (int c = 0; c < 3; ++c) deformed[3 * v + c] = p[c];
  }
  int fibres = 0;
  for (int t = 0; t < model.n_tets(); ++t) {
    const int* k = model.tets.data() + 4 * t;
    double p[4][3], rest[4][3];
    for (int c = 0; c < 4; ++c)
      for (int i = 0; i < 3; ++i) p[c][i] = deformed[3 * k[c] + i], rest[c][i] = model.rest_positions[3 * k[c] + i];
    int b = 0;
    for_each_material_line(view, t, rest, [&](double, double e, const double*, const double*) { EXPECT_NEAR(e, 0.0, 1e-14); });
    for_each_material_line(view, t, p, [&](double, double e, const double gamma[4], const double* u) {
      const double stretch = e + 1.0;
      const Eigen::Vector3d n(kFibreAxes[b][0], kFibreAxes[b][1], kFibreAxes[b][2]);
      EXPECT_NEAR(stretch, (a * n).norm(), 1e-13);
      Eigen::Vector3d fn = Eigen::Vector3d::Zero();
      for (int c = 0; c < 4; ++c) fn += gamma[c] * Eigen::Vector3d(p[c][0], p[c][1], p[c][2]);
      EXPECT_LT((fn - a * n).norm(), 1e-13);
      EXPECT_LT((Eigen::Vector3d(u[0], u[1], u[2]) - (a * n).normalized()).norm(), 1e-13);
      ++b, ++fibres;
    });
  }
  EXPECT_EQ(fibres, 6 * model.n_tets());
}

// isotropic_fibres takes no damping rule that damps springs by their stiffness: it has none on the edges
TEST(TetFit, TheFibresRuleRefusesTheSpringDampingRules) {
  const TetMesh mesh = box(1, 0.02, BoxLayout::five);
  for (const DampingRule damping : {DampingRule::critical, DampingRule::paloc, DampingRule::paloc_literal}) {
    ModelOptions o;
    o.stiffness = StiffnessRule::isotropic_fibres;
    o.damping = damping;
    try {
      make_model(mesh, o);
      ADD_FAILURE() << name(damping) << " was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("kelvin_voigt"), std::string::npos) << e.what();
    }
  }
  for (const DampingRule damping : {DampingRule::none, DampingRule::kelvin_voigt}) {
    ModelOptions o;
    o.stiffness = StiffnessRule::isotropic_fibres;
    o.damping = damping;
    const Model model = make_model(mesh, o);
    for (std::size_t s = 0; s < model.stiffness.size(); ++s) EXPECT_EQ(model.stiffness[s], 0.0);
    EXPECT_NO_THROW(validate(model));
  }
}

// that the forces at the state's positions (by one explicit step from rest: v = dt f / m) are minus
// the gradient of the elastic energy (central differences of step h), to 1e-6 of the largest
void expect_forces_are_the_energys_gradient(const Model& model, const State& state, double h) {
  State stepped = state;
  StepOptions step_options;
  step_options.dt = 1e-6;
  step(model, stepped, step_options);
  double worst = 0.0, scale = 0.0;
  for (int v = 0; v < model.n_vertices(); ++v)
    for (int c = 0; c < 3; ++c) {
      const double force = model.masses[v] * stepped.velocities[3 * v + c] / 1e-6;
      State plus = state, minus = state;
      plus.positions[3 * v + c] += h;
      minus.positions[3 * v + c] -= h;
      const double gradient = (energy(model, plus).elastic - energy(model, minus).elastic) / (2 * h);
      worst = std::max(worst, std::abs(force + gradient));
      scale = std::max(scale, std::abs(force));
    }
  EXPECT_GT(scale, 0.0);
  EXPECT_LT(worst, 1e-6 * scale);
}

// the forces of the tets' own terms are minus the gradient of their energy (central differences)
TEST(TetFit, TetTermForcesAreTheGradientOfTheirEnergy) {
  for (const StiffnessRule rule : {StiffnessRule::isotropic_fit, StiffnessRule::isotropic_fibres}) {
    SCOPED_TRACE(name(rule));
    const Model model = jittered_model(0.45, 5, rule);
    State state(model);
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> push(-0.003, 0.003);  // large: 15 % of the size
    for (double& x : state.positions) x += push(rng);
    expect_forces_are_the_energys_gradient(model, state, 1e-7);
  }
}

// the same where the inversion barrier of isotropic_fibres acts: the box crushed to 30 % of its height
// (every tet below half its rest volume), and mirrored (every tet inside out)
TEST(TetFit, TheInversionBarriersForcesAreTheGradientOfItsEnergy) {
  for (const double poisson : {0.25, 0.45})
    for (const double squeeze : {0.3, -0.4}) {
      SCOPED_TRACE(testing::Message() << "nu " << poisson << ", z scaled by " << squeeze);
      const Model model = jittered_model(poisson, 5, StiffnessRule::isotropic_fibres);
      ASSERT_GT(detail::tet_terms_view(model).barrier_modulus, 0.0);
      State state(model);
      std::mt19937 rng(3);
      std::uniform_real_distribution<double> push(-0.0005, 0.0005);
      for (int v = 0; v < model.n_vertices(); ++v) {
        state.positions[3 * static_cast<std::size_t>(v) + 2] *= squeeze;
        for (int c = 0; c < 3; ++c) state.positions[3 * static_cast<std::size_t>(v) + c] += push(rng);
      }
      expect_forces_are_the_energys_gradient(model, state, 1e-8);
    }
}

// A tet mirrored through one face has every fibre at its rest length (F is a reflection): without the
// barrier it would stay inside out at zero energy: its energy is the barrier's alone, by the formula.
// The barrier turns it back, and it comes to rest at its rest volume.
TEST(TetFit, AnInvertedTetIsTurnedBackByTheBarrier) {
  const TetMesh mesh = test::corner_tet(0.01);
  ModelOptions o;
  o.stiffness = StiffnessRule::isotropic_fibres;
  o.damping = DampingRule::none;
  o.mass_damping = 200.0;
  o.gravity.setZero();
  const Model model = make_model(mesh, o);
  const double v0 = model.tet_volumes[0];
  auto volume = [&](const State& s) {
    auto p = [&](int c) { return Eigen::Vector3d(s.positions[3 * c], s.positions[3 * c + 1], s.positions[3 * c + 2]); };
    return signed_volume(p(0), p(1), p(2), p(3));
  };
  State state(model);
  state.positions[11] = -0.01;  // corner 3 through the face z = 0
  ASSERT_NEAR(volume(state), -v0, 1e-18);
  const double bulk = o.material.young / (3.0 * (1.0 - 2.0 * o.material.poisson));
  const double s = bulk / v0, c = detail::kBarrierRatio * v0, d = c + v0, e = d * d / (d + c);
  EXPECT_NEAR(energy(model, state).elastic, 0.5 * s * e * e, 1e-9 * s * e * e);
  for (int i = 0; i < 20000; ++i) step(model, state, StepOptions{});
  EXPECT_NEAR(volume(state), v0, 1e-3 * v0);
}

// under kelvin_voigt every term is damped by c = beta s: at rest the damping force is -beta K v
TEST(TetFit, KelvinVoigtDampsTheTetsTermsAsTheSprings) {
  for (const StiffnessRule rule : {StiffnessRule::isotropic_fit, StiffnessRule::isotropic_fibres}) {
  SCOPED_TRACE(name(rule));
  TetMesh mesh = box(1, 0.02, BoxLayout::five);
  ModelOptions o;
  o.stiffness = rule;
  o.damping = DampingRule::kelvin_voigt;
  o.material.poisson = 0.4;
  o.gravity = Eigen::Vector3d::Zero();
  const Model model = make_model(mesh, o);
  const Eigen::MatrixXd k = network_stiffness(model);
  State state(model);
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> speed(-0.01, 0.01);
  for (double& v : state.velocities) v = speed(rng);
  const Eigen::VectorXd v0 = Eigen::Map<const Eigen::VectorXd>(state.velocities.data(), 3 * model.n_vertices());
  StepOptions options;
  options.dt = 1e-9;  // the positions barely move: the force is that at rest
  step(model, state, options);
  const Eigen::VectorXd expected = -model.options.retardation_time * (k * v0);
  double worst = 0.0;
  for (int v = 0; v < model.n_vertices(); ++v)
    for (int c = 0; c < 3; ++c)
      worst = std::max(worst, std::abs(model.masses[v] * (state.velocities[3 * v + c] - v0[3 * v + c]) / 1e-9 - expected[3 * v + c]));
  EXPECT_LT(worst, 1e-6 * expected.cwiseAbs().maxCoeff());
  }
}

}  // namespace
}  // namespace viscera::detail

namespace viscera::detail {
namespace {

// the fit's solver: the guessed passive set and Lawson-Hanson from zero give the same minimiser, which
// meets the optimality conditions; random problems, many of them with most of the unconstrained
// solution negative, so that the guess fails and falls back too
TEST(TetFit, TheGuessAndTheActiveSetMethodAgree) {
  std::mt19937 rng(11);
  std::normal_distribution<double> normal(0.0, 1.0);
  int constrained = 0;
  for (int trial = 0; trial < 500; ++trial) {
    Eigen::Matrix<double, 15, 13> a;
    Eigen::Matrix<double, 15, 1> b;
    for (int i = 0; i < 15; ++i) {
      b[i] = normal(rng) + (trial % 2 ? 0.0 : -1.0);
      for (int j = 0; j < 13; ++j) a(i, j) = normal(rng);
    }
    Eigen::Matrix<double, 13, 13> g = a.transpose() * a;
    g.diagonal().array() += 1e-6;
    const Eigen::Matrix<double, 13, 1> c = a.transpose() * b;
    const Eigen::Matrix<double, 13, 1> guessed = nnls(g, c, true), plain = nnls(g, c, false);
    EXPECT_LT((guessed - plain).norm(), 1e-9 * (1.0 + plain.norm())) << "trial " << trial;
    const Eigen::Matrix<double, 13, 1> gradient = c - g * plain;  // KKT: 0 where w > 0, <= 0 where w = 0
    for (int j = 0; j < 13; ++j) {
      EXPECT_GE(plain[j], 0.0);
      if (plain[j] > 0.0) EXPECT_NEAR(gradient[j], 0.0, 1e-9 * c.norm());
      else EXPECT_LE(gradient[j], 1e-9 * c.norm());
    }
    constrained += (plain.array() == 0.0).count() > 3;
  }
  EXPECT_GT(constrained, 100);  // the problems do reach the constraints (and the guess's limit)
}

}  // namespace
}  // namespace viscera::detail
