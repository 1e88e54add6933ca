// SPDX-License-Identifier: GPL-3.0-or-later
// The isotropic_fit rule (tet_fit.hpp): a non-negative least-squares fit of a tet's 13 spring
// tensors to the isotropic one; and the isotropic_fibres rule, a tet's 6 fibres.

#include "tet_fit.hpp"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>
#include <Eigen/Cholesky>
#include <Eigen/LU>

#include "adjacency.hpp"

namespace viscera::detail {

namespace {

using Vector15 = Eigen::Matrix<double, 15, 1>;
using Columns = Eigen::Matrix<double, 15, 13>;

// the 15 index sets i <= j <= k <= l of a fully symmetric 4th-order tensor in 3D, and the square
// root of how many of the 81 components each stands for
struct SymmetricBasis {
  int index[15][4];
  double weight[15];
  SymmetricBasis() {
    int n = 0;
    for (int i = 0; i < 3; ++i)
      for (int j = i; j < 3; ++j)
        for (int k = j; k < 3; ++k)
          for (int l = k; l < 3; ++l) {
            int count[3] = {0, 0, 0};
            for (const int c : {i, j, k, l}) ++count[c];
            const int f[5] = {1, 1, 2, 6, 24};
            index[n][0] = i, index[n][1] = j, index[n][2] = k, index[n][3] = l;
            weight[n] = std::sqrt(24.0 / (f[count[0]] * f[count[1]] * f[count[2]]));
            ++n;
          }
  }
};
const SymmetricBasis kBasis;

// u (x) u (x) u (x) u of a unit vector in the basis
Vector15 fourth_power(const Eigen::Vector3d& u) {
  Vector15 t;
  for (int n = 0; n < 15; ++n) {
    const int* k = kBasis.index[n];
    t[n] = kBasis.weight[n] * u[k[0]] * u[k[1]] * u[k[2]] * u[k[3]];
  }
  return t;
}

Eigen::Vector3d row(const Eigen::Matrix<double, 4, 3>& x, int a) { return x.row(a).transpose(); }

double volume(const Eigen::Matrix<double, 4, 3>& x) {
  return (row(x, 1) - row(x, 0)).dot((row(x, 2) - row(x, 0)).cross(row(x, 3) - row(x, 0))) / 6.0;
}

// the tensor of one unit of stiffness [N/m] of each of the 13 springs: edges, then features
Columns columns(const Eigen::Matrix<double, 4, 3>& x) {
  const double v = volume(x);
  Columns a;
  for (int e = 0; e < 6; ++e) {
    const Eigen::Vector3d d = row(x, kTetEdges[e][1]) - row(x, kTetEdges[e][0]);
    const double l = d.norm();
    a.col(e) = (l * l / v) * fourth_power(d / l);
  }
  for (int f = 0; f < kFeatureSprings; ++f) {
    const int* p = kFeatureEdges[f];
    const Eigen::Vector3d c = (row(x, p[1]) - row(x, p[0])).cross(row(x, p[3]) - row(x, p[2]));
    const double q = 6.0 * v / c.norm();
    a.col(6 + f) = (q * q / v) * fourth_power(c / c.norm());
  }
  return a;
}


}  // namespace

// Lawson and Hanson's active-set method, min |A w - b| over w >= 0, on the normal equations: G = A^T A
// and c = A^T b (13 x 13; G positive definite, see the ridge term in fit_tet). Each least-squares
// solve on the passive set is a Cholesky factorisation of its rows and columns of G (nothing allocates)
Eigen::Matrix<double, 13, 1> nnls(const Eigen::Matrix<double, 13, 13>& G, const Eigen::Matrix<double, 13, 1>& c, bool guess) {
  using Vector13 = Eigen::Matrix<double, 13, 1>;
  Vector13 w = Vector13::Zero();
  bool passive[13] = {};
  const double tolerance = 1e-12 * c.cwiseAbs().maxCoeff();
  // (the passive rows and columns gathered into a matrix of at most 13 x 13, held inline)
  using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 13, 13>;
  using SmallVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 13, 1>;
  auto solve = [&]() {
    int index[13], n = 0;
    for (int j = 0; j < 13; ++j)
      if (passive[j]) index[n++] = j;
    Small sub(n, n);
    SmallVector rhs(n);
    for (int p = 0; p < n; ++p) {
      rhs[p] = c[index[p]];
      for (int q = 0; q < n; ++q) sub(p, q) = G(index[p], index[q]);
    }
    const SmallVector x = Eigen::LLT<Small>(sub).solve(rhs);
    Vector13 z = Vector13::Zero();
    for (int p = 0; p < n; ++p) z[index[p]] = x[p];
    return z;
  };
  // A guess first: from the unconstrained solution, the most negative stiffness dropped or the
  // steepest zero one taken back, one at a time (most tets keep 12 of the 13); kept once it meets the
  // optimality conditions (zero gradient on the passive set, none pointing into the feasible set
  // elsewhere), which identify the unique minimiser. Else the method proper, from zero.
  std::fill(passive, passive + 13, true);
  for (int tries = 0; guess && tries < 6; ++tries) {
    const Vector13 z = solve();
    int worst = -1;
    for (int j = 0; j < 13; ++j)
      if (passive[j] && z[j] <= 0.0 && (worst < 0 || z[j] < z[worst])) worst = j;
    if (worst < 0) {
      const Vector13 g = c - G * z;
      for (int j = 0; j < 13; ++j)
        if (!passive[j] && g[j] > tolerance && (worst < 0 || g[j] > g[worst])) worst = j;
      if (worst < 0) return z;
    }
    passive[worst] = !passive[worst];
  }
  std::fill(passive, passive + 13, false);
  for (int outer = 0; outer < 3 * 13; ++outer) {
    const Vector13 g = c - G * w;
    int best = -1;
    for (int j = 0; j < 13; ++j)
      if (!passive[j] && g[j] > tolerance && (best < 0 || g[j] > g[best])) best = j;
    if (best < 0) break;
    passive[best] = true;
    Vector13 z = solve();
    for (int inner = 0; inner < 13; ++inner) {
      // step from w towards z as far as w stays feasible; the variable that blocks leaves the passive
      // set (by its index, not by a test w_j <= 0 that round-off can miss, which would loop)
      int blocking = -1;
      double alpha = 1.0;
      for (int j = 0; j < 13; ++j)
        if (passive[j] && z[j] <= 0.0) {
          const double a = w[j] / (w[j] - z[j]);
          if (blocking < 0 || a < alpha) alpha = a, blocking = j;
        }
      if (blocking < 0) break;  // z is feasible
      w += alpha * (z - w);
      passive[blocking] = false;
      for (int j = 0; j < 13; ++j)
        if (!passive[j] || w[j] <= 0.0) passive[j] = false, w[j] = 0.0;
      z = solve();
    }
    w = z.cwiseMax(0.0);
  }
  return w;
}

double feature_length(const Eigen::Matrix<double, 4, 3>& x, int f) {
  const int* p = kFeatureEdges[f];
  return 6.0 * volume(x) / (row(x, p[1]) - row(x, p[0])).cross(row(x, p[3]) - row(x, p[2])).norm();
}

Vector15 isotropic_tensor(double mu) {
  Vector15 t;
  for (int n = 0; n < 15; ++n) {
    const int* k = kBasis.index[n];
    const auto d = [](int a, int b) { return a == b ? 1.0 : 0.0; };
    t[n] = kBasis.weight[n] * mu * (d(k[0], k[1]) * d(k[2], k[3]) + d(k[0], k[2]) * d(k[1], k[3]) + d(k[0], k[3]) * d(k[1], k[2]));
  }
  return t;
}

Vector15 spring_tensor(const Eigen::Matrix<double, 4, 3>& x, const TetFit& fit) {
  Eigen::Matrix<double, 13, 1> w;
  for (int e = 0; e < 6; ++e) w[e] = fit.edges[static_cast<std::size_t>(e)];
  for (int f = 0; f < kFeatureSprings; ++f) w[6 + f] = fit.features[static_cast<std::size_t>(f)];
  Vector15 tensor = columns(x) * w;
  // a fibre of stiffness s [J] along n: s / V n^(x4)
  const double v = volume(x);
  for (int b = 0; b < kFibres; ++b)
    tensor += (fit.fibres[static_cast<std::size_t>(b)] / v) *
              fourth_power(Eigen::Vector3d(kFibreAxes[b][0], kFibreAxes[b][1], kFibreAxes[b][2]));
  return tensor;
}

TetFit fit_tet(const Eigen::Matrix<double, 4, 3>& x, double mu) {
  const Columns a = columns(x);
  const Vector15 target = isotropic_tensor(mu);
  // Where the 13 tensors are linearly dependent (symmetric tets, as on the lattices) the least-squares
  // fit is not unique, and the active-set method would pick one by the order of the corners: a
  // mirrored tet would get other springs than its image, and the body would lean. A small ridge term
  // eps |z|^2 on the column-normalised stiffnesses z makes the minimiser unique (of all the equally
  // good fits, the one that spreads the stiffness most evenly) at a cost of order eps in the residual.
  constexpr double kRidge = 1e-6;
  Eigen::Matrix<double, 13, 1> norms;
  for (int j = 0; j < 13; ++j) norms[j] = a.col(j).norm();
  Eigen::Matrix<double, 15, 13> normalised;
  for (int j = 0; j < 13; ++j) normalised.col(j) = a.col(j) / norms[j];
  Eigen::Matrix<double, 13, 13> gram = normalised.transpose().lazyProduct(normalised);
  gram.diagonal().array() += kRidge;  // z has the units of the target
  Eigen::Matrix<double, 13, 1> w = nnls(gram, normalised.transpose() * target).cwiseQuotient(norms);
  // the isotropic part of C_T is its projection on the target's direction (the fully symmetric
  // isotropic tensors are one line): scaled to the target's
  const double along = target.dot(a * w);
  if (along > 0.0) w *= target.squaredNorm() / along;
  TetFit fit;
  for (int e = 0; e < 6; ++e) fit.edges[static_cast<std::size_t>(e)] = w[e];
  for (int f = 0; f < kFeatureSprings; ++f) fit.features[static_cast<std::size_t>(f)] = w[6 + f];
  fit.residual = (a * w - target).norm() / target.norm();
  return fit;
}

TetFit fibre_tet(const Eigen::Matrix<double, 4, 3>& x, double mu) {
  // the 6 axes' fourth powers sum to 0.4 (d d + d d + d d): each fibre s = mu V / 0.4
  TetFit fit;
  fit.fibres.fill(2.5 * mu * volume(x));
  const Vector15 target = isotropic_tensor(mu);
  fit.residual = (spring_tensor(x, fit) - target).norm() / target.norm();
  return fit;
}

std::array<double, 9> rest_frame(const Eigen::Matrix<double, 4, 3>& x) {
  Eigen::Matrix3d dm;
  for (int a = 1; a < 4; ++a) dm.col(a - 1) = row(x, a) - row(x, 0);
  const Eigen::Matrix3d g = dm.inverse();
  std::array<double, 9> frame;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) frame[static_cast<std::size_t>(3 * r + c)] = g(r, c);
  return frame;
}

}  // namespace viscera::detail
