// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: a tet's springs and the isotropic_fit rule that sets them.
//
// Linearised, a spring of stiffness k and rest length l along the unit vector u, in a tet of volume
// V, is the P1 element of the elasticity tensor k l^2 / V u (x) u (x) u (x) u. So a tet's springs give
// it the tensor C_T = sum_s k_s l_s^2 / V u_s^(x4): eq. 2 (k = E V / l^2 per tet) gives
// E sum_e u_e^(x4), whose isotropic part is right on every tet but which is anisotropic (cubic on a
// regular tet), and how the anisotropies of neighbouring tets add up depends on the layout.
//
// Six edge directions cannot make a fully symmetric tensor isotropic in general. A tet has seven more
// lengths that behave like springs, each q = 6 V / |a x b| for two of its edge vectors a, b: the
// heights of its 4 corners over the opposite faces and the 3 distances between opposite edges. For a
// uniform strain e, dq / q = n . e n with n the unit normal of a and b, so each adds
// kappa q^2 / V n^(x4). With the 13, the lattice tets fit the isotropic tensor exactly, but tets with
// right angles (the boundary layers of the box meshes) and most tets of Delaunay and Mesh_3 meshes do
// not (their 13 directions span 10-12 of the 15 dimensions; relative residuals 0.2-0.5). The step
// measures the distances between opposite edges along their material lines instead (the same first
// variation, a bounded gradient: feature_edges.hpp), the heights as written here.
//
// The isotropic_fibres rule gives up the edges: a fibre of stiffness s [J] along a rest axis n, energy
// s (|F n| - 1)^2 / 2 (F the tet's deformation gradient), adds s / V n^(x4), and 6 equal fibres along
// the axes of an icosahedron (feature_edges.hpp) are exactly isotropic on every tet. Every tet then
// has the same energy density of F: one nonlinear material, whatever the layout.

#include <array>

#include <Eigen/Core>

#include "feature_edges.hpp"

namespace viscera::detail {

// The length [m] of feature spring f of the tet x (corners as rows), > 0 for a positive tet.
double feature_length(const Eigen::Matrix<double, 4, 3>& x, int f);

struct TetFit {
  std::array<double, 6> edges{};     // stiffness [N/m] this tet gives to each of its edges (kTetEdges order)
  std::array<double, 7> features{};  // stiffness [N/m] of its feature springs (kFeatureEdges order)
  std::array<double, 6> fibres{};    // stiffness [J] of its fibres (kFibreAxes order): isotropic_fibres only
  double residual = 0.0;  // |C_T - C| / |C| (Frobenius): 0 = the tet's tensor is the target exactly
};

// The isotropic_fit of a positively oriented tet: the 13 stiffnesses >= 0 whose tensor C_T is closest
// (least squares over its 81 components) to the fully symmetric isotropic tensor
// C = mu (d_ij d_kl + d_ik d_jl + d_il d_jk) [Pa] (Lame lambda = mu: Poisson ratio 1/4), then scaled so
// that the isotropic part of C_T is C's (a least-squares fit alone shrinks it where it cannot be exact).
TetFit fit_tet(const Eigen::Matrix<double, 4, 3>& x, double mu);

// The isotropic_fibres rule of a positively oriented tet: no springs, its 6 fibres of stiffness
// 2.5 mu V [J] each, whose tensor is exactly C (residual ~1e-16) whatever the tet's shape.
TetFit fibre_tet(const Eigen::Matrix<double, 4, 3>& x, double mu);

// The inverse [1/m] of the rest edge matrix Dm = [x1 - x0, x2 - x0, x3 - x0] (columns), row-major: the
// deformation gradient of corners p is F = Ds G, Ds the same matrix of p, and a fibre's stretch along
// n is |sum_a (p_a - p_0) (G n)_a| (a = 1..3).
std::array<double, 9> rest_frame(const Eigen::Matrix<double, 4, 3>& x);

// The fit's solver: min |A w - b| over w >= 0, given the normal equations G = A^T A (positive
// definite) and c = A^T b. With `guess`, a passive set guessed from the unconstrained solution is
// tried first and kept when it meets the optimality conditions; Lawson and Hanson's active-set method
// from zero otherwise (alone without `guess`). The minimiser is unique, so both give it.
Eigen::Matrix<double, 13, 1> nnls(const Eigen::Matrix<double, 13, 13>& G, const Eigen::Matrix<double, 13, 1>& c,
                                  bool guess = true);

// The tensor C_T [Pa] of a tet's springs, as its 15 distinct components (i <= j <= k <= l), each
// scaled by the square root of its multiplicity, so that Euclidean norms are Frobenius norms of the
// full tensor.
Eigen::Matrix<double, 15, 1> spring_tensor(const Eigen::Matrix<double, 4, 3>& x, const TetFit& fit);
// The same for C = mu (d_ij d_kl + d_ik d_jl + d_il d_jk).
Eigen::Matrix<double, 15, 1> isotropic_tensor(double mu);

}  // namespace viscera::detail
