// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the feature springs and fibres of a tet (tet_fit.hpp), in a header of their own that includes nothing, so
// that the step's AVX2 kernel (tet_forces_avx2.cpp) reads them without pulling in any inline code.

namespace viscera::detail {

// The 7 feature springs of a tet, each the length q = 6 V / |a x b| at rest, a = x[p1] - x[p0],
// b = x[p3] - x[p2], listed as {p0, p1, p2, p3}: the heights of corners 0..3 (a, b two edges of the
// opposite face), then the distances between the opposite edges 01|23, 02|13, 03|12 (how the step
// measures them deformed: below).
inline constexpr int kFeatureSprings = 7;
inline constexpr int kFeatureHeights = 4;  // the first 4
inline constexpr int kFeatureEdges[kFeatureSprings][4] = {{1, 2, 1, 3}, {0, 2, 0, 3}, {0, 1, 0, 3}, {0, 1, 0, 2},
                                                          {0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2}};

// The heights (the first kFeatureHeights) are measured as distances, q = 6 V / |a x b|: signed, they
// fall to 0 as the tet flattens and turn negative as it inverts, which holds the body against
// inversion. The distances between opposite edges are measured along their material lines: q = |F n|
// for the rest vector n = q0 n0, n0 the unit rest common perpendicular of the two edges and q0 = 6 V0
// / |a0 x b0| the rest distance (F the tet's deformation gradient). As two opposite edges turn parallel
// the gradient of 6 V / |a x b| grows as 1 / |a x b| (a flattened tet's energy grew 13.8-fold in one
// step at the stable step, tests/python/test_stiffness_rules.py), that of |F n| stays at its rest size;
// the distance between two lines is stationary under sliding its feet along them, so both have the
// first variation q0 n0 . dF n0 at rest: the linear response, and so the fit, are the same. (A height
// has a singular gradient only where its face collapses onto a line; measured along its material line
// too, it never turns negative, and the organ scenario's body, held against inversion by the heights
// alone, let far more tets invert under the probe: a trial build's, see the notes.) In the dual basis of the rest edges (the rows G_k of the
// inverse rest edge matrix, Model::rest_frames; e_i x e_j = 6 V eps_ijk G_k for e_i = x_i - x_0),
// a0 x b0 = 6 V0 sum_k m[k] G_k with the integer vector m = alpha x beta of the edges' coefficients,
// a0 = sum alpha_i e_i: so q0 = 1 / |G^T m| and n = q0^2 G^T m, from the frame and the rest length.
struct FeatureNormals {
  int m[kFeatureSprings][3];
};
inline constexpr FeatureNormals kFeatureNormals = [] {
  FeatureNormals out{};
  for (int f = 0; f < kFeatureSprings; ++f) {
    const int* q = kFeatureEdges[f];
    int alpha[3] = {0, 0, 0}, beta[3] = {0, 0, 0};  // a0 = sum alpha_i e_i (e_i = x_i - x_0, i = 1..3)
    if (q[1] > 0) alpha[q[1] - 1] += 1;
    if (q[0] > 0) alpha[q[0] - 1] -= 1;
    if (q[3] > 0) beta[q[3] - 1] += 1;
    if (q[2] > 0) beta[q[2] - 1] -= 1;
    for (int k = 0; k < 3; ++k) {
      const int i = (k + 1) % 3, j = (k + 2) % 3;
      out.m[f][k] = alpha[i] * beta[j] - alpha[j] * beta[i];
    }
  }
  return out;
}();
inline constexpr bool feature_normals_are_unit_combinations() {
  for (const auto& m : kFeatureNormals.m)
    for (const int w : m)
      if (w < -1 || w > 1) return false;
  return true;
}
static_assert(feature_normals_are_unit_combinations(), "the batched kernel adds or subtracts the rows of G");

// The 6 fibres of a tet (the isotropic_fibres rule):
// the stretch |F n| of the tet's uniform deformation gradient F along the 6 axes n of a regular
// icosahedron, fixed in the rest frame: (0, +-1, phi), (+-1, phi, 0), (phi, 0, +-1) / |...|, phi the
// golden ratio. Their fourth powers sum to an isotropic tensor (the axes are a spherical 5-design),
// so with equal stiffnesses the fibres alone are exactly isotropic on a tet of any shape; a mirror in a
// coordinate plane maps the set onto itself.
inline constexpr int kFibres = 6;
inline constexpr double kFibreA = 0.52573111211913360603;  // 1 / sqrt(1 + phi^2)
inline constexpr double kFibreB = 0.85065080835203993218;  // phi / sqrt(1 + phi^2)
inline constexpr double kFibreAxes[kFibres][3] = {{0.0, kFibreA, kFibreB}, {0.0, -kFibreA, kFibreB}, {kFibreA, kFibreB, 0.0},
                                                 {-kFibreA, kFibreB, 0.0}, {kFibreB, 0.0, kFibreA}, {kFibreB, 0.0, -kFibreA}};

}  // namespace viscera::detail
