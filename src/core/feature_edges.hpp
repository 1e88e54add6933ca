// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the feature springs of a tet (tet_fit.hpp), in a header of their own that includes nothing, so
// that the step's AVX2 kernel (tet_forces_avx2.cpp) reads them without pulling in any inline code.

namespace viscera::detail {

// The 7 feature springs of a tet: q = 6 V / |a x b|, a = x[p1] - x[p0], b = x[p3] - x[p2], listed as
// {p0, p1, p2, p3}: the heights of corners 0..3 (a, b two edges of the opposite face), then the
// distances between the opposite edges 01|23, 02|13, 03|12.
inline constexpr int kFeatureSprings = 7;
inline constexpr int kFeatureEdges[kFeatureSprings][4] = {{1, 2, 1, 3}, {0, 2, 0, 3}, {0, 1, 0, 3}, {0, 1, 0, 2},
                                                          {0, 1, 2, 3}, {0, 2, 1, 3}, {0, 3, 1, 2}};

}  // namespace viscera::detail
