// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the feature springs and fibres of a tet (tet_fit.hpp), in a header of their own that includes nothing, so
// that the step's AVX2 kernel (tet_forces_avx2.cpp) reads them without pulling in any inline code.

namespace viscera::detail {

// The 7 feature springs of a tet: q = 6 V / |a x b|, a = x[p1] - x[p0], b = x[p3] - x[p2], listed as
// {p0, p1, p2, p3}: the heights of corners 0..3 (a, b two edges of the opposite face), then the
// distances between the opposite edges 01|23, 02|13, 03|12.
inline constexpr int kFeatureSprings = 7;
inline constexpr int kFeatureEdges[kFeatureSprings][4] = {{1, 2, 1, 3}, {0, 2, 0, 3}, {0, 1, 0, 3}, {0, 1, 0, 2},
                                                          {0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2}};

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
