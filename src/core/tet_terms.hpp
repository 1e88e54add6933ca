// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the elastic terms of a tet beside its edge springs, for the step kernel (header only, so
// that it inlines): the 7 feature springs of the isotropic_fit rule and the 6 fibres of isotropic_fibres
// (tet_fit.hpp), and the volume term of a Poisson ratio above 1/4.
//
// Each term is a scalar e(x) of the tet's corners with energy s e^2 / 2: a feature spring has
// e = q - q0 and s = its stiffness [N/m] (a height q = 6 V / |a x b|, a distance between opposite edges
// q = |F n| along its material line, n the rest vector of length q0: feature_edges.hpp), a fibre
// e = |F n| - 1 (n a unit axis) and s [J]; the volume term e = V - V0 and s = (lambda - mu) / V0
// [Pa / m^3], so that its energy density is (lambda - mu) / 2 (tr eps)^2 to first order; the inversion
// barrier of isotropic_fibres (tet_terms_view.hpp) e = d^2 / (d + kBarrierRatio V0), d = kBarrierRatio V0 - V > 0, and s = K / V0. Under the
// kelvin_voigt damping rule each is damped as the springs are, by c = beta s on the rate de/dt;
// under the other rules they are undamped (those rules are defined on springs between two masses).

#include <cmath>

#include "tet_fit.hpp"
#include "tet_terms_view.hpp"
#include "viscera/model.hpp"

namespace viscera::detail {

inline TetTermsView tet_terms_view(const Model& model) {
  TetTermsView v;
  v.nt = model.n_tets();
  v.tets = model.tets.data();
  v.rest_volumes = model.tet_volumes.data();
  if (model.feature_stiffness.size() != 0) {
    v.feature_stiffness = model.feature_stiffness.data();
    v.feature_lengths = model.feature_lengths.data();
  }
  if (model.fibre_stiffness.size() != 0) v.fibre_stiffness = model.fibre_stiffness.data();
  if (model.rest_frames.size() != 0) v.rest_frames = model.rest_frames.data();
  v.volume_modulus = model.volume_modulus;
  if (model.options.stiffness == StiffnessRule::isotropic_fibres) {
    const double bulk = model.options.material.young / (3.0 * (1.0 - 2.0 * model.options.material.poisson));
    v.barrier_modulus = bulk;
  }
  if (model.options.damping == DampingRule::kelvin_voigt) v.retardation = model.options.retardation_time;
  return v;
}

// The signed volume [m^3] of the tet with corners p and its gradient g[c] with respect to each corner
// (written out, each value once: the compiler's packing of in-place updates stalled on its stores).
inline double volume_gradient(const double p[4][3], double g[4][3]) {
  constexpr double sixth = 1.0 / 6.0;
  const double e1[3] = {p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]};
  const double e2[3] = {p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]};
  const double e3[3] = {p[3][0] - p[0][0], p[3][1] - p[0][1], p[3][2] - p[0][2]};
  for (int a = 0; a < 3; ++a) {
    const int b = (a + 1) % 3, c = (a + 2) % 3;
    g[1][a] = sixth * (e2[b] * e3[c] - e2[c] * e3[b]);
    g[2][a] = sixth * (e3[b] * e1[c] - e3[c] * e1[b]);
    g[3][a] = sixth * (e1[b] * e2[c] - e1[c] * e2[b]);
    g[0][a] = -(g[1][a] + g[2][a] + g[3][a]);
  }
  return e1[0] * g[1][0] + e1[1] * g[1][1] + e1[2] * g[1][2];
}

// The rest vector n [m] of feature spring f of tet t (a distance between opposite edges,
// feature_edges.hpp): q0^2 G^T m, of length q0.
inline void feature_axis(const TetTermsView& m, int t, int f, double n[3]) {
  const double* g = m.rest_frames + 9 * t;
  const int* w = kFeatureNormals.m[f];
  const double q0 = m.feature_lengths[kFeatureSprings * t + f], scale = q0 * q0;
  for (int j = 0; j < 3; ++j) n[j] = scale * (w[0] * g[j] + w[1] * g[3 + j] + w[2] * g[6 + j]);
}

// Calls line(s, e, gamma, u) for each material line of tet t (corners p) whose stiffness is not zero:
// its feature springs between opposite edges and its fibres, each a rest vector n with e = |F n| - |n|
// (feature_edges.hpp, tet_fit.hpp); gamma[c] the weights of the corners in F n = sum_c gamma[c] p[c]
// (gamma[a] = G_a . n, gamma[0] = -(gamma[1] + gamma[2] + gamma[3])) and u = F n / |F n|, so that the
// gradient of e with respect to corner c is gamma[c] u. A line of zero length |F n| (the tet flattened
// onto a plane normal to it) has no direction and is skipped.
template <class Line>
inline void for_each_material_line(const TetTermsView& m, int t, const double p[4][3], Line&& line) {
  if (m.rest_frames == nullptr) return;
  const double* frame = m.rest_frames + 9 * t;
  double e[3][3];  // the edges from corner 0
  for (int a = 0; a < 3; ++a)
    for (int i = 0; i < 3; ++i) e[a][i] = p[a + 1][i] - p[0][i];
  const auto along = [&](double s, const double* n, double rest) {
    double gamma[4], d[3] = {0.0, 0.0, 0.0};
    for (int a = 0; a < 3; ++a) {
      gamma[a + 1] = frame[3 * a] * n[0] + frame[3 * a + 1] * n[1] + frame[3 * a + 2] * n[2];
      for (int i = 0; i < 3; ++i) d[i] += gamma[a + 1] * e[a][i];
    }
    gamma[0] = -(gamma[1] + gamma[2] + gamma[3]);
    const double length = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    if (!(length > 0.0)) return;
    const double u[3] = {d[0] / length, d[1] / length, d[2] / length};
    line(s, length - rest, gamma, u);
  };
  for (int f = kFeatureHeights; m.feature_stiffness != nullptr && f < kFeatureSprings; ++f) {
    const double s = m.feature_stiffness[kFeatureSprings * t + f];
    if (s == 0.0) continue;
    double n[3];
    feature_axis(m, t, f, n);
    along(s, n, m.feature_lengths[kFeatureSprings * t + f]);
  }
  for (int b = 0; m.fibre_stiffness != nullptr && b < kFibres; ++b) {
    const double s = m.fibre_stiffness[kFibres * t + b];
    if (s != 0.0) along(s, kFibreAxes[b], 1.0);
  }
}

// The forces of tet t's material lines (its feature springs between opposite edges, its fibres),
// -s (e + beta de/dt) grad e with e = |F n| - |n| (see add_tet_forces), added to f. The batched kernels
// compute the same in lanes.
// Written as a P1 element: with d = F n, u = d / |d| and the line's force fs, the corner forces are
// -fs (G n)_a u, so that P = sum fs u n^T is gathered first and corner a (1..3) gets -P G_a (G_a the
// row a of G), corner 0 minus their sum; the rate of a line's length is u . (dF/dt) n.
inline void add_tet_line_forces(const TetTermsView& m, int t, const double* x, const double* v, bool elastic, double* f) {
  if (m.rest_frames == nullptr || (m.fibre_stiffness == nullptr && m.feature_stiffness == nullptr)) return;
  const int* k = m.tets + 4 * t;
  const double* g = m.rest_frames + 9 * t;
  // F = sum_a (x_a - x_0) G_a^T, and dF/dt the same of the velocities
  double big_f[3][3] = {}, rate_f[3][3] = {};
  for (int a = 0; a < 3; ++a) {
    const double* xa = x + 3 * k[a + 1];
    const double* x0 = x + 3 * k[0];
    for (int i = 0; i < 3; ++i) {
      const double e = xa[i] - x0[i];
      for (int j = 0; j < 3; ++j) big_f[i][j] += e * g[3 * a + j];
    }
    if (v != nullptr) {
      const double* va = v + 3 * k[a + 1];
      const double* v0 = v + 3 * k[0];
      for (int i = 0; i < 3; ++i) {
        const double e = va[i] - v0[i];
        for (int j = 0; j < 3; ++j) rate_f[i][j] += e * g[3 * a + j];
      }
    }
  }
  double p[3][3] = {};  // sum over the lines of fs u n^T
  // a line of zero stiffness adds 0, one of zero length no direction (u = 0), as for_each_material_line
  // skips both
  const auto line = [&](double s, const double* n, double rest) {
    double d[3];
    for (int i = 0; i < 3; ++i) d[i] = big_f[i][0] * n[0] + big_f[i][1] * n[1] + big_f[i][2] * n[2];
    const double length = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    const double inverse = length > 0.0 ? 1.0 / length : 0.0;
    const double u[3] = {d[0] * inverse, d[1] * inverse, d[2] * inverse};
    double fs = elastic ? s * (length - rest) : 0.0;
    if (v != nullptr) {
      double rate = 0.0;
      for (int i = 0; i < 3; ++i) rate += u[i] * (rate_f[i][0] * n[0] + rate_f[i][1] * n[1] + rate_f[i][2] * n[2]);
      fs += m.retardation * s * rate;
    }
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) p[i][j] += fs * u[i] * n[j];
  };
  if (m.feature_stiffness != nullptr)
    for (int q = kFeatureHeights; q < kFeatureSprings; ++q) {
      double n[3];
      feature_axis(m, t, q, n);
      line(m.feature_stiffness[kFeatureSprings * t + q], n, m.feature_lengths[kFeatureSprings * t + q]);
    }
  if (m.fibre_stiffness != nullptr) {
    // (unrolled, without branches: the axes' zero components fold away)
#pragma GCC unroll 6
    for (int b = 0; b < kFibres; ++b) line(m.fibre_stiffness[kFibres * t + b], kFibreAxes[b], 1.0);
  }
  double f0[3] = {0.0, 0.0, 0.0};
  for (int a = 0; a < 3; ++a) {
    double* fa = f + 3 * k[a + 1];
    for (int i = 0; i < 3; ++i) {
      const double force = p[i][0] * g[3 * a] + p[i][1] * g[3 * a + 1] + p[i][2] * g[3 * a + 2];
      fa[i] -= force;
      f0[i] += force;
    }
  }
  for (int i = 0; i < 3; ++i) f[3 * k[0] + i] += f0[i];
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
  double gv[4][3];
  const double volume = volume_gradient(p, gv);
  if (m.volume_modulus > 0.0) term(m.volume_modulus / m.rest_volumes[t], volume - m.rest_volumes[t], gv);
  if (m.barrier_modulus > 0.0) {
    const double v0 = m.rest_volumes[t], d = kBarrierRatio * v0 - volume;
    if (d > 0.0) {  // e = d^2 / (d + c), de/dx = -(d (d + 2 c) / (d + c)^2) grad V, c = kBarrierRatio V0
      const double c = kBarrierRatio * v0, inverse = 1.0 / (d + c), slope = d * (d + 2.0 * c) * inverse * inverse;
      double g[4][3];
      for (int corner = 0; corner < 4; ++corner)
        for (int i = 0; i < 3; ++i) g[corner][i] = -slope * gv[corner][i];
      term(m.barrier_modulus / v0, d * d * inverse, g);
    }
  }
  // the heights, as distances 6 V / |a x b| (feature_edges.hpp)
  for (int f = 0; m.feature_stiffness != nullptr && f < kFeatureHeights; ++f) {
    const double s = m.feature_stiffness[kFeatureSprings * t + f];
    if (s == 0.0) continue;
    const int* q = kFeatureEdges[f];
    double a[3], b[3], c[3];
    sub(p[q[1]], p[q[0]], a), sub(p[q[3]], p[q[2]], b), cross(a, b, c);
    const double norm = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
    if (!(norm > 0.0)) continue;  // a face collapsed onto a line: no plane to measure from (a degenerate tet)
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
  for_each_material_line(m, t, p, [&](double s, double e, const double gamma[4], const double* u) {
    double g[4][3];
    for (int corner = 0; corner < 4; ++corner)
      for (int i = 0; i < 3; ++i) g[corner][i] = gamma[corner] * u[i];
    term(s, e, g);
  });
}

// The elastic energy [J] of tet t's own terms at positions x (#V x 3): s e^2 / 2 summed.
inline double tet_energy(const TetTermsView& m, int t, const double* x) {
  double e = 0.0;
  for_each_tet_term(m, t, x, [&](double s, double d, const auto&) { e += 0.5 * s * d * d; });
  return e;
}

// The elastic energy [J] k (l - l0)^2 / 2 of a spring of stiffness k [N/m] and rest length l0 [m]
// between vertices i and j at positions x (#V x 3).
inline double spring_energy(const double* x, int i, int j, double l0, double k) {
  const double dx = x[3 * i] - x[3 * j], dy = x[3 * i + 1] - x[3 * j + 1], dz = x[3 * i + 2] - x[3 * j + 2];
  const double stretch = std::sqrt(dx * dx + dy * dy + dz * dz) - l0;
  return 0.5 * k * stretch * stretch;
}

// The forces of tet t's own terms, -s (e + beta de/dt) grad e (the elastic part when `elastic`, the
// damping part when v is given: velocities, #V x 3), added to f (#V x 3): for_each_tet_term with that
// force, factored for the step kernel: a height's gradient is 6 / |c| grad V plus terms at the ends of
// its face's two edges, so that grad V is scaled once per tet (with the volume terms) and each height
// adds to its 4 corners alone; the material lines (the distances between opposite edges, the fibres)
// go through the tet's deformation gradient (add_tet_line_forces).
// The step runs it through add_all_tet_forces (tet_forces.hpp): batched SIMD kernels that compute the
// same, several tets at once, and this one for the tail; a change here is a change there
// (tet_forces_lanes.hpp), which tests/cpp/tet_forces_test.cpp compares.
inline void add_tet_forces(const TetTermsView& m, int t, const double* x, const double* v, bool elastic, double* f) {
  const int* k = m.tets + 4 * t;
  double p[4][3], u[4][3];
  for (int c = 0; c < 4; ++c)
    for (int a = 0; a < 3; ++a) p[c][a] = x[3 * k[c] + a];
  if (v != nullptr)
    for (int c = 0; c < 4; ++c)
      for (int a = 0; a < 3; ++a) u[c][a] = v[3 * k[c] + a];
  auto sub = [](const double* a, const double* b, double* w) { w[0] = a[0] - b[0], w[1] = a[1] - b[1], w[2] = a[2] - b[2]; };
  auto cross = [](const double* a, const double* b, double* w) {
    w[0] = a[1] * b[2] - a[2] * b[1], w[1] = a[2] * b[0] - a[0] * b[2], w[2] = a[0] * b[1] - a[1] * b[0];
  };
  auto dot = [](const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; };
  double gv[4][3];
  const double volume = volume_gradient(p, gv);
  double volume_rate = 0.0;
  if (v != nullptr)
    for (int c = 0; c < 4; ++c) volume_rate += dot(gv[c], u[c]);
  double along = 0.0;  // the forces along grad V: -along grad V
  if (m.volume_modulus > 0.0) {
    const double s = m.volume_modulus / m.rest_volumes[t];
    along += (elastic ? s * (volume - m.rest_volumes[t]) : 0.0) + (v != nullptr ? m.retardation * s * volume_rate : 0.0);
  }
  if (m.barrier_modulus > 0.0) {  // -s (e + beta de/dt) grad e, grad e = -e' grad V, de/dt = -e' dV/dt
    const double v0 = m.rest_volumes[t], d = kBarrierRatio * v0 - volume;
    if (d > 0.0) {
      const double s = m.barrier_modulus / v0, c = kBarrierRatio * v0, inverse = 1.0 / (d + c);
      const double e = d * d * inverse, slope = d * (d + 2.0 * c) * inverse * inverse;
      along += (elastic ? -s * e * slope : 0.0) + (v != nullptr ? m.retardation * s * slope * slope * volume_rate : 0.0);
    }
  }
  if (m.feature_stiffness == nullptr) {
    for (int c = 0; c < 4; ++c)
      for (int a = 0; a < 3; ++a) f[3 * k[c] + a] -= along * gv[c][a];
    add_tet_line_forces(m, t, x, v, elastic, f);
    return;
  }
  // the heights (distances) at their edges' ends and along grad V
  double fc[4][3];
  for (int c = 0; c < 4; ++c) fc[c][0] = fc[c][1] = fc[c][2] = 0.0;
  for (int q = 0; q < kFeatureHeights; ++q) {
    const double s = m.feature_stiffness[kFeatureSprings * t + q];
    if (s == 0.0) continue;
    const int* e = kFeatureEdges[q];
    double a[3], b[3], n[3];
    sub(p[e[1]], p[e[0]], a), sub(p[e[3]], p[e[2]], b), cross(a, b, n);
    const double norm = std::sqrt(dot(n, n));
    if (!(norm > 0.0)) continue;  // a face collapsed onto a line: no plane to measure from (a degenerate tet)
    const double inverse = 1.0 / norm;
    for (double& ni : n) ni *= inverse;
    // q = 6 V / |c|: grad q = 6 grad V / |c| - (q / |c|) grad |c|, grad |c| = b x n at e1 (minus at e0), n x a at e3
    const double length = 6.0 * volume * inverse, w = length * inverse;
    double bn[3], na[3];
    cross(b, n, bn), cross(n, a, na);
    double fs = elastic ? s * (length - m.feature_lengths[kFeatureSprings * t + q]) : 0.0;
    if (v != nullptr) {
      double du1[3], du3[3];
      sub(u[e[1]], u[e[0]], du1), sub(u[e[3]], u[e[2]], du3);
      fs += m.retardation * s * (6.0 * inverse * volume_rate - w * (dot(bn, du1) + dot(na, du3)));
    }
    along += 6.0 * inverse * fs;
    const double side = fs * w;
    for (int i = 0; i < 3; ++i) {
      fc[e[1]][i] += side * bn[i];
      fc[e[0]][i] -= side * bn[i];
      fc[e[3]][i] += side * na[i];
      fc[e[2]][i] -= side * na[i];
    }
  }
  for (int c = 0; c < 4; ++c)
    for (int a = 0; a < 3; ++a) f[3 * k[c] + a] += fc[c][a] - along * gv[c][a];
  add_tet_line_forces(m, t, x, v, elastic, f);
}

}  // namespace viscera::detail
