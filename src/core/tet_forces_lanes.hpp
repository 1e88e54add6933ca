// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the batched kernel of the tets' own forces (tet_forces.hpp), generic in its lane width W,
// written with the compiler's vector extensions (GCC, Clang). Included by tet_forces.cpp (W = 2, the
// target's baseline: SSE2 on x86-64) and by tet_forces_avx2.cpp (W = 4, compiled with -mavx2 -mfma).
//
// Everything here has internal linkage (an unnamed namespace) and calls no function defined elsewhere
// but the compiler's intrinsics: code compiled with AVX2 must not reach other callers through the
// linker, as an inline function of external linkage would (the linker keeps one of its copies for
// every caller, perhaps the AVX2 one, which then runs on processors without AVX2).
//
// Each batch is W consecutive tets, one a lane. It computes, lane by lane, what add_tet_forces
// (tet_terms.hpp) computes for one tet, and adds each tet's corner forces to f one tet after the other,
// as the scalar loop does. A material line (a feature spring, a fibre) of zero length |F n| (or not a
// number) has its inverse set to 0 (no division by 0 is made), so its direction and forces are zero in
// its lane: it contributes nothing, as add_tet_forces skips it, and no infinity or NaN reaches another
// lane (each lane is computed apart).

#if !defined(__GNUC__)
#error "tet_forces_lanes.hpp needs the GCC / Clang vector extensions"
#endif

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__AVX__)
#include <immintrin.h>
#endif

#include "feature_edges.hpp"
#include "tet_terms_view.hpp"

namespace viscera::detail {
namespace {

template <int W>
struct Lanes;

template <>
struct Lanes<2> {
  typedef double V __attribute__((vector_size(16)));
  typedef long long M __attribute__((vector_size(16)));
  template <class Get>
  static V make(Get&& get) { return V{get(0), get(1)}; }  // lane l = get(l)
#if defined(__SSE2__)
  static V sqrt(V a) { return _mm_sqrt_pd(a); }
#else
  static V sqrt(V a) { return V{__builtin_sqrt(a[0]), __builtin_sqrt(a[1])}; }
#endif
};

#if defined(__AVX__)
template <>
struct Lanes<4> {
  typedef double V __attribute__((vector_size(32)));
  typedef long long M __attribute__((vector_size(32)));
  template <class Get>
  static V make(Get&& get) { return V{get(0), get(1), get(2), get(3)}; }
  static V sqrt(V a) { return _mm256_sqrt_pd(a); }
};
#endif

// body.template operator()<q>() for q = 0 .. N - 1, each inlined (the compile-time index of a feature
// spring or a fibre)
template <int N, class Body>
__attribute__((always_inline)) inline void unrolled(Body& body) {
  if constexpr (N > 0) {
    unrolled<N - 1>(body);
    body.template operator()<N - 1>();
  }
}

// 1 / x in the lanes where `live`, 0 elsewhere, with no division by 0 made
template <class V, class M>
__attribute__((always_inline)) inline V masked_inverse(V x, M live) {
  const V one = V{} + 1.0;
  return (V)((M)(one / (V)(((M)x & live) | ((M)one & ~live))) & live);
}

// what a batch computes beside the volume term
enum Terms { kVolumeOnly = 0, kWithFeatures = 1, kWithFibres = 2 };

// the batches [begin, begin + W * batches) of the tets, with the feature springs, the fibres or neither
// (kTerms), their elastic part (kElastic) and/or their damping part (kDamped: v given)
template <int W, int kTerms, bool kElastic, bool kDamped>
void add_batches(const TetTermsView& m, int begin, int batches, const double* x, const double* v, double* f) {
  using V = typename Lanes<W>::V;
  using M = typename Lanes<W>::M;
  using L = Lanes<W>;
  constexpr V zero = {};
  const V one = zero + 1.0, six = zero + 6.0, sixth = zero + 1.0 / 6.0;
  const bool volume_term = m.volume_modulus > 0.0, barrier = m.barrier_modulus > 0.0;
  const V modulus = zero + m.volume_modulus, beta = zero + m.retardation, barrier_modulus = zero + m.barrier_modulus;
  const V ratio = zero + kBarrierRatio;
  for (int batch = 0; batch < batches; ++batch) {
    const int t0 = begin + W * batch;
    const int* k = m.tets + 4 * t0;  // tet t0 + l: corners k[4 l .. 4 l + 3]
    V p[4][3], u[4][3];
    for (int c = 0; c < 4; ++c)
      for (int a = 0; a < 3; ++a) p[c][a] = L::make([&](int l) { return x[3 * k[4 * l + c] + a]; });
    if constexpr (kDamped)
      for (int c = 0; c < 4; ++c)
        for (int a = 0; a < 3; ++a) u[c][a] = L::make([&](int l) { return v[3 * k[4 * l + c] + a]; });
    auto dot = [](const V* a, const V* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; };
    // the volume and its gradient gv (volume_gradient)
    V gv[4][3];
    V e1[3], e2[3], e3[3];
    for (int a = 0; a < 3; ++a) e1[a] = p[1][a] - p[0][a], e2[a] = p[2][a] - p[0][a], e3[a] = p[3][a] - p[0][a];
    for (int a = 0; a < 3; ++a) {
      const int b = (a + 1) % 3, c = (a + 2) % 3;
      gv[1][a] = sixth * (e2[b] * e3[c] - e2[c] * e3[b]);
      gv[2][a] = sixth * (e3[b] * e1[c] - e3[c] * e1[b]);
      gv[3][a] = sixth * (e1[b] * e2[c] - e1[c] * e2[b]);
      gv[0][a] = -(gv[1][a] + gv[2][a] + gv[3][a]);
    }
    const V volume = e1[0] * gv[1][0] + e1[1] * gv[1][1] + e1[2] * gv[1][2];
    V volume_rate = zero;
    if constexpr (kDamped)
      for (int c = 0; c < 4; ++c) volume_rate += dot(gv[c], u[c]);
    V along = zero;  // the forces along grad V: -along grad V
    if (volume_term || barrier) {
      V rest;
      __builtin_memcpy(&rest, m.rest_volumes + t0, sizeof rest);
      if (volume_term) {
        const V s = modulus / rest;
        along += (kElastic ? s * (volume - rest) : zero) + (kDamped ? beta * s * volume_rate : zero);
      }
      if (barrier) {  // the inversion barrier (add_tet_forces), d = ratio V0 - V where positive, 0 elsewhere
        const V gap = ratio * rest - volume;
        const M active = (M)(gap > zero);
        bool compressed = false;  // (rarely: the divisions below are skipped for a batch it spares)
        for (int l = 0; l < W; ++l) compressed = compressed || active[l] != 0;
        if (compressed) {
          const V d = (V)((M)gap & active);
          const V c = ratio * rest, inverse = one / (d + c);
          const V s = barrier_modulus / rest, e = d * d * inverse, slope = d * (d + c + c) * inverse * inverse;
          along += (kElastic ? -(s * e * slope) : zero) + (kDamped ? beta * s * slope * slope * volume_rate : zero);
        }
      }
    }
    V out[4][3];  // the corner forces of the batch
    if constexpr (kTerms == kVolumeOnly) {
      for (int c = 0; c < 4; ++c)
        for (int a = 0; a < 3; ++a) out[c][a] = -(along * gv[c][a]);
    } else {
      // the material lines (add_tet_line_forces), lane by lane: F = sum_a e_a G_a^T (and dF/dt), P =
      // sum fs u n^T, corner a (1..3) -P G_a, corner 0 their negated sum; a line of zero length has
      // u = 0 (its inverse masked), one of zero stiffness fs = 0
      const double* frame = m.rest_frames + 9 * t0;
      V g[3][3];
      for (int a = 0; a < 3; ++a)
        for (int j = 0; j < 3; ++j) g[a][j] = L::make([&](int l) { return frame[9 * l + 3 * a + j]; });
      const V* e[3] = {e1, e2, e3};
      V big_f[3][3], rate_f[3][3];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          big_f[i][j] = e[0][i] * g[0][j] + e[1][i] * g[1][j] + e[2][i] * g[2][j];
          if constexpr (kDamped)
            rate_f[i][j] = (u[1][i] - u[0][i]) * g[0][j] + (u[2][i] - u[0][i]) * g[1][j] + (u[3][i] - u[0][i]) * g[2][j];
        }
      V stress[3][3] = {};
      V fc[4][3] = {};  // the heights' terms at their edges' ends
      // a line along n (3 lane vectors, or 3 constants) of rest length `rest` and stiffness s
      auto line = [&](const V s, const auto& n, const V rest) __attribute__((always_inline)) {
        V d[3];
        for (int i = 0; i < 3; ++i) d[i] = big_f[i][0] * n[0] + big_f[i][1] * n[1] + big_f[i][2] * n[2];
        const V length = Lanes<W>::sqrt(dot(d, d));
        const V inverse = masked_inverse(length, (M)(length > zero));
        V dir[3];
        for (int i = 0; i < 3; ++i) dir[i] = d[i] * inverse;
        V fs = zero;
        if constexpr (kElastic) fs = s * (length - rest);
        if constexpr (kDamped) {
          V rate = zero;
          for (int i = 0; i < 3; ++i) rate += dir[i] * (rate_f[i][0] * n[0] + rate_f[i][1] * n[1] + rate_f[i][2] * n[2]);
          fs += beta * s * rate;
        }
        for (int i = 0; i < 3; ++i) {
          const V side = fs * dir[i];
          stress[i][0] += side * n[0], stress[i][1] += side * n[1], stress[i][2] += side * n[2];
        }
      };
      if constexpr (kTerms == kWithFibres) {
        const double* stiffness = m.fibre_stiffness + kFibres * t0;
        auto fibre = [&]<int b>() __attribute__((always_inline)) {
          constexpr double n[3] = {kFibreAxes[b][0], kFibreAxes[b][1], kFibreAxes[b][2]};
          line(L::make([&](int l) { return stiffness[kFibres * l + b]; }), n, one);
        };
        unrolled<kFibres>(fibre);
      } else {
        // the heights, as distances 6 V / |a x b| (add_tet_forces)
        const double* stiffness = m.feature_stiffness + kFeatureSprings * t0;
        const double* lengths = m.feature_lengths + kFeatureSprings * t0;
        auto height = [&]<int q>() __attribute__((always_inline)) {
          constexpr int e0 = kFeatureEdges[q][0], e1_ = kFeatureEdges[q][1], e2_ = kFeatureEdges[q][2],
                        e3_ = kFeatureEdges[q][3];
          const V s = L::make([&](int l) { return stiffness[kFeatureSprings * l + q]; });
          V a[3], b[3], n[3];
          for (int i = 0; i < 3; ++i) a[i] = p[e1_][i] - p[e0][i], b[i] = p[e3_][i] - p[e2_][i];
          n[0] = a[1] * b[2] - a[2] * b[1], n[1] = a[2] * b[0] - a[0] * b[2], n[2] = a[0] * b[1] - a[1] * b[0];
          const V norm = Lanes<W>::sqrt(dot(n, n));
          const V inverse = masked_inverse(norm, (M)(norm > zero) & (M)(s != zero));
          for (V& ni : n) ni *= inverse;
          const V length = six * volume * inverse, w = length * inverse;
          V bn[3], na[3];
          bn[0] = b[1] * n[2] - b[2] * n[1], bn[1] = b[2] * n[0] - b[0] * n[2], bn[2] = b[0] * n[1] - b[1] * n[0];
          na[0] = n[1] * a[2] - n[2] * a[1], na[1] = n[2] * a[0] - n[0] * a[2], na[2] = n[0] * a[1] - n[1] * a[0];
          V fs = zero;
          if constexpr (kElastic) {
            const V rest = L::make([&](int l) { return lengths[kFeatureSprings * l + q]; });
            fs = s * (length - rest);
          }
          if constexpr (kDamped) {
            V du1[3], du3[3];
            for (int i = 0; i < 3; ++i) du1[i] = u[e1_][i] - u[e0][i], du3[i] = u[e3_][i] - u[e2_][i];
            fs += beta * s * (six * inverse * volume_rate - w * (dot(bn, du1) + dot(na, du3)));
          }
          along += six * inverse * fs;
          const V side = fs * w;
          for (int i = 0; i < 3; ++i) {
            fc[e1_][i] += side * bn[i];
            fc[e0][i] -= side * bn[i];
            fc[e3_][i] += side * na[i];
            fc[e2_][i] -= side * na[i];
          }
        };
        unrolled<kFeatureHeights>(height);
        // the distances between opposite edges, as material lines: n = q0^2 sum_k m[k] G_k
        // (feature_edges.hpp), m[k] in {-1, 0, 1}: the rows added or subtracted, the zeros left out
        auto feature = [&]<int r>() __attribute__((always_inline)) {
          constexpr int q = kFeatureHeights + r;
          constexpr int w0 = kFeatureNormals.m[q][0], w1 = kFeatureNormals.m[q][1], w2 = kFeatureNormals.m[q][2];
          const V q0 = L::make([&](int l) { return lengths[kFeatureSprings * l + q]; });
          const V scale = q0 * q0;
          V n[3];
          for (int j = 0; j < 3; ++j) {
            V sum = zero;
            if constexpr (w0 != 0) sum = w0 > 0 ? sum + g[0][j] : sum - g[0][j];
            if constexpr (w1 != 0) sum = w1 > 0 ? sum + g[1][j] : sum - g[1][j];
            if constexpr (w2 != 0) sum = w2 > 0 ? sum + g[2][j] : sum - g[2][j];
            n[j] = scale * sum;
          }
          line(L::make([&](int l) { return stiffness[kFeatureSprings * l + q]; }), n, q0);
        };
        unrolled<kFeatureSprings - kFeatureHeights>(feature);
      }
      for (int c = 0; c < 4; ++c)
        for (int a = 0; a < 3; ++a) out[c][a] = fc[c][a] - along * gv[c][a];
      for (int a = 0; a < 3; ++a)
        for (int i = 0; i < 3; ++i) {
          const V force = stress[i][0] * g[a][0] + stress[i][1] * g[a][1] + stress[i][2] * g[a][2];
          out[a + 1][i] -= force;
          out[0][i] += force;
        }
    }
    // the scatter, one tet after the other
    for (int l = 0; l < W; ++l)
      for (int c = 0; c < 4; ++c) {
        double* fv = f + 3 * k[4 * l + c];
        fv[0] += out[c][0][l], fv[1] += out[c][1][l], fv[2] += out[c][2][l];
      }
  }
}

// add_batches with the parts chosen at run time
template <int W, int kTerms>
void run_parts(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic, double* f) {
  if (elastic && v != nullptr) add_batches<W, kTerms, true, true>(m, begin, batches, x, v, f);
  else if (elastic) add_batches<W, kTerms, true, false>(m, begin, batches, x, v, f);
  else if (v != nullptr) add_batches<W, kTerms, false, true>(m, begin, batches, x, v, f);
}

// add_batches with the terms chosen at run time (nothing to do without features, fibres, volume term,
// elastic and damping parts)
template <int W>
void run_batches(const TetTermsView& m, int begin, int batches, const double* x, const double* v, bool elastic,
                 double* f) {
  if (m.feature_stiffness != nullptr) run_parts<W, kWithFeatures>(m, begin, batches, x, v, elastic, f);
  else if (m.fibre_stiffness != nullptr) run_parts<W, kWithFibres>(m, begin, batches, x, v, elastic, f);
  else if (m.volume_modulus > 0.0) run_parts<W, kVolumeOnly>(m, begin, batches, x, v, elastic, f);
}

}  // namespace
}  // namespace viscera::detail
