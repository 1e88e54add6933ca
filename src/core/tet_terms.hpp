// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the elastic terms of a tet beside its edge springs, for the step kernel (header only, so
// that it inlines): the 7 feature springs of the isotropic_fit rule (tet_fit.hpp) and the volume term
// of a Poisson ratio above 1/4.
//
// Each term is a scalar e(x) of the tet's corners with energy s e^2 / 2: a feature spring has
// e = q - q0 and s = its stiffness [N/m]; the volume term e = V - V0 and s = (lambda - mu) / V0
// [Pa / m^3], so that its energy density is (lambda - mu) / 2 (tr eps)^2 to first order. Under the
// kelvin_voigt damping rule each is damped as the springs are, by c = beta s on the rate de/dt;
// under the other rules they are undamped (those rules are defined on springs between two masses).

#include <cmath>

#include "tet_fit.hpp"
#include "viscera/model.hpp"

namespace viscera::detail {

struct TetTermsView {
  int nt = 0;
  const int* tets = nullptr;                // #T x 4
  const double* rest_volumes = nullptr;     // #T [m^3]
  const double* feature_stiffness = nullptr;  // #T x 7 [N/m], null without feature springs
  const double* feature_lengths = nullptr;    // #T x 7 rest lengths [m]
  double volume_modulus = 0.0;              // lambda - mu [Pa], 0 without the volume term
  double retardation = 0.0;  // beta [s] of the kelvin_voigt rule (damping c = beta s), 0 under the others
  bool any() const { return feature_stiffness != nullptr || volume_modulus > 0.0; }
};

inline TetTermsView tet_terms_view(const Model& model) {
  TetTermsView v;
  v.nt = model.n_tets();
  v.tets = model.tets.data();
  v.rest_volumes = model.tet_volumes.data();
  if (model.feature_stiffness.size() != 0) {
    v.feature_stiffness = model.feature_stiffness.data();
    v.feature_lengths = model.feature_lengths.data();
  }
  v.volume_modulus = model.volume_modulus;
  if (model.options.damping == DampingRule::kelvin_voigt) v.retardation = model.options.retardation_time;
  return v;
}

// Calls term(s, e, g) for each term of tet t at positions x (#V x 3) whose stiffness is not zero, with
// g[c][0..2] the gradient of e with respect to corner c.
template <class Term>
inline void for_each_tet_term(const TetTermsView& m, int t, const double* x, Term&& term) {
  const int* k = m.tets + 4 * t;
  double p[4][3];
  for (int c = 0; c < 4; ++c)
    for (int a = 0; a < 3; ++a) p[c][a] = x[3 * k[c] + a];
  auto sub = [](const double* u, const double* v, double* w) { w[0] = u[0] - v[0], w[1] = u[1] - v[1], w[2] = u[2] - v[2]; };
  auto cross = [](const double* u, const double* v, double* w) {
    w[0] = u[1] * v[2] - u[2] * v[1], w[1] = u[2] * v[0] - u[0] * v[2], w[2] = u[0] * v[1] - u[1] * v[0];
  };
  double e1[3], e2[3], e3[3], gv[4][3];
  sub(p[1], p[0], e1), sub(p[2], p[0], e2), sub(p[3], p[0], e3);
  cross(e2, e3, gv[1]), cross(e3, e1, gv[2]), cross(e1, e2, gv[3]);
  for (int a = 0; a < 3; ++a) {
    gv[1][a] /= 6.0, gv[2][a] /= 6.0, gv[3][a] /= 6.0;
    gv[0][a] = -(gv[1][a] + gv[2][a] + gv[3][a]);
  }
  const double volume = e1[0] * gv[1][0] + e1[1] * gv[1][1] + e1[2] * gv[1][2];
  if (m.volume_modulus > 0.0) term(m.volume_modulus / m.rest_volumes[t], volume - m.rest_volumes[t], gv);
  if (m.feature_stiffness == nullptr) return;
  for (int f = 0; f < kFeatureSprings; ++f) {
    const double s = m.feature_stiffness[kFeatureSprings * t + f];
    if (s == 0.0) continue;
    const int* q = kFeatureEdges[f];
    double a[3], b[3], c[3];
    sub(p[q[1]], p[q[0]], a), sub(p[q[3]], p[q[2]], b), cross(a, b, c);
    const double norm = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
    if (!(norm > 0.0)) continue;  // two parallel edges: no length to measure (a degenerate tet)
    const double inverse = 1.0 / norm;
    for (double& ci : c) ci *= inverse;
    // q = 6 V / |c|: dq = 6 dV / |c| - q d|c| / |c|, d|c| = (b x n) . da + (n x a) . db
    const double length = 6.0 * volume * inverse;
    double g[4][3], bn[3], na[3];
    cross(b, c, bn), cross(c, a, na);
    for (int corner = 0; corner < 4; ++corner)
      for (int i = 0; i < 3; ++i) g[corner][i] = 6.0 * inverse * gv[corner][i];
    const double w = length * inverse;
    for (int i = 0; i < 3; ++i) {
      g[q[1]][i] -= w * bn[i];
      g[q[0]][i] += w * bn[i];
      g[q[3]][i] -= w * na[i];
      g[q[2]][i] += w * na[i];
    }
    term(s, length - m.feature_lengths[kFeatureSprings * t + f], g);
  }
}

}  // namespace viscera::detail
