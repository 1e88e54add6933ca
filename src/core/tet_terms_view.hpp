// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the raw view of a model's tet terms (feature springs, volume term) that the step's kernels
// read (tet_terms.hpp, tet_forces.hpp). It includes nothing, so that the AVX2 kernel's translation unit
// (tet_forces_avx2.cpp) holds no inline code of other headers (see there).

namespace viscera::detail {

struct TetTermsView {
  int nt = 0;
  const int* tets = nullptr;                // #T x 4
  const double* rest_volumes = nullptr;     // #T [m^3]
  const double* feature_stiffness = nullptr;  // #T x 7 [N/m], null but under isotropic_fit
  const double* feature_lengths = nullptr;    // #T x 7 rest lengths [m]
  const double* fibre_stiffness = nullptr;    // #T x 6 [J], null but under isotropic_fibres
  const double* fibre_frames = nullptr;       // #T x 9 [1/m]: inverse rest edge matrices, row-major
  double volume_modulus = 0.0;              // lambda - mu [Pa], 0 without the volume term
  double retardation = 0.0;  // beta [s] of the kelvin_voigt rule (damping c = beta s), 0 under the others
  bool any() const { return feature_stiffness != nullptr || fibre_stiffness != nullptr || volume_modulus > 0.0; }
};

}  // namespace viscera::detail
