// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the raw view of a model's tet terms (feature springs, volume term) that the step's kernels
// read (tet_terms.hpp, tet_forces.hpp). It includes nothing, so that the AVX2 kernel's translation unit
// (tet_forces_avx2.cpp) holds no inline code of other headers (see there).

namespace viscera::detail {

// The inversion barrier of isotropic_fibres (a fibre's energy depends on its length alone, so without it
// a tet turned inside out costs nothing). Below kBarrierRatio of its rest volume V0 a tet gets the
// energy s e^2 / 2 of a term of the kind the others are, with d = kBarrierRatio V0 - V > 0,
// e = d^2 / (d + kBarrierRatio V0) [m^3] and s = K / V0, K the bulk modulus. It is zero, with its
// first three derivatives, down to kBarrierRatio V0, so the linear response and everything near rest
// are the fibres' alone. Its stiffness d^2 W / dV^2 = (K / V0) x^2 ((x + 2)^2 + 2) / (x + 1)^4,
// x = d / (kBarrierRatio V0), rises with d towards K / V0, the volume stiffness a tet of the isotropic
// material has at rest, and never exceeds it. The stable step's bound (tet_row_weights) counts it at
// K / V0 along the rest grad V, though it is 0 at rest: without it the fibres' organ run diverged
// where tets turned inside out (tests/python/test_scenario.py). What a tet inverted far beyond its
// mirror image adds through the curvature of V (d^2 W / dV^2 dV/dx dV/dx is bounded, dW/dV d^2V/dx^2
// grows with d) no bound at rest covers (a mirrored tet is turned back at the automatic step,
// tests/cpp/tet_fit_test.cpp).
inline constexpr double kBarrierRatio = 0.5;

struct TetTermsView {
  int nt = 0;
  const int* tets = nullptr;                // #T x 4
  const double* rest_volumes = nullptr;     // #T [m^3]
  const double* feature_stiffness = nullptr;  // #T x 7 [N/m], null but under isotropic_fit
  const double* feature_lengths = nullptr;    // #T x 7 rest lengths [m]
  const double* fibre_stiffness = nullptr;    // #T x 6 [J], null but under isotropic_fibres
  const double* rest_frames = nullptr;        // #T x 9 [1/m]: inverse rest edge matrices, row-major; set
                                              // wherever feature_stiffness or fibre_stiffness is
  double volume_modulus = 0.0;              // lambda - mu [Pa], 0 without the volume term
  double barrier_modulus = 0.0;             // K [Pa] of the inversion barrier; > 0 only with the fibres
  double retardation = 0.0;  // beta [s] of the kelvin_voigt rule (damping c = beta s), 0 under the others
  bool any() const { return feature_stiffness != nullptr || fibre_stiffness != nullptr || volume_modulus > 0.0; }
};

}  // namespace viscera::detail
