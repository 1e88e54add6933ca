// SPDX-License-Identifier: GPL-3.0-or-later
// The batched kernels of the tets' own forces (src/core/tet_forces.hpp) against the scalar
// add_tet_forces (src/core/tet_terms.hpp), tet by tet.

#include "../../src/core/tet_forces.hpp"

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "../../src/core/tet_terms.hpp"
#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/model.hpp"

namespace viscera::detail {
namespace {

// box(3, five) jittered: 135 tets, not a multiple of 2 or 4 (each kernel has a tail)
Model jittered_model(StiffnessRule rule, double poisson, std::uint32_t seed) {
  const TetMesh mesh = test::jittered(box(3, 0.03, BoxLayout::five), 0.002, seed);
  ModelOptions o;
  o.stiffness = rule;
  o.damping = DampingRule::kelvin_voigt;  // the tets' terms are damped (retardation > 0)
  o.material.poisson = poisson;
  return make_model(mesh, o);
}

// the forces of all tets by add_tet_forces, one after the other, added to f0
std::vector<double> scalar_forces(const TetTermsView& m, const std::vector<double>& x, const double* v, bool elastic,
                                  std::vector<double> f0) {
  for (int t = 0; t < m.nt; ++t) add_tet_forces(m, t, x.data(), v, elastic, f0.data());
  return f0;
}

std::vector<TetKernel> available_kernels() {
  std::vector<TetKernel> kernels;
  for (const TetKernel k : {TetKernel::scalar, TetKernel::sse2, TetKernel::avx2})
    if (tet_kernel_available(k)) kernels.push_back(k);
  return kernels;
}

// each available kernel's forces (added to the same random f0) against the scalar ones, for the elastic
// part alone, the damping part alone and both: |f - f_scalar| <= 1e-12 |f_scalar - f0|, everything finite
void expect_kernels_match(const TetTermsView& view, const std::vector<double>& x, const std::vector<double>& v,
                          std::uint32_t seed, const char* what) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::vector<double> f0(x.size());
  for (double& fi : f0) fi = unit(rng);
  struct Mode {
    const char* name;
    bool elastic, damped;
  };
  for (const Mode mode : {Mode{"elastic", true, false}, Mode{"damped", false, true}, Mode{"both", true, true}}) {
    const double* vp = mode.damped ? v.data() : nullptr;
    const std::vector<double> expected = scalar_forces(view, x, vp, mode.elastic, f0);
    double norm = 0.0;
    for (std::size_t i = 0; i < x.size(); ++i) norm += (expected[i] - f0[i]) * (expected[i] - f0[i]);
    norm = std::sqrt(norm);
    ASSERT_GT(norm, 0.0) << what << ", " << mode.name;
    for (const TetKernel kernel : available_kernels()) {
      std::vector<double> f = f0;
      add_all_tet_forces(kernel, view, x.data(), vp, mode.elastic, f.data());
      double error = 0.0;
      bool finite = true;
      for (std::size_t i = 0; i < x.size(); ++i) {
        error += (f[i] - expected[i]) * (f[i] - expected[i]);
        finite = finite && std::isfinite(f[i]);
      }
      EXPECT_TRUE(finite) << what << ", " << mode.name << ", " << tet_kernel_name(kernel);
      EXPECT_LE(std::sqrt(error), 1e-12 * norm) << what << ", " << mode.name << ", " << tet_kernel_name(kernel);
    }
  }
}

// random positions about the rest shape (large: 10 % of a cube) and random velocities
void random_state(const Model& model, std::uint32_t seed, std::vector<double>& x, std::vector<double>& v) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> push(-0.001, 0.001), speed(-0.05, 0.05);
  x.assign(model.rest_positions.begin(), model.rest_positions.end());
  for (double& xi : x) xi += push(rng);
  v.resize(x.size());
  for (double& vi : v) vi = speed(rng);
}

TEST(TetForces, TheWidestAvailableKernelIsChosen) {
  EXPECT_TRUE(tet_kernel_available(TetKernel::scalar));
  EXPECT_TRUE(tet_kernel_available(TetKernel::sse2));
  const TetKernel expected = tet_kernel_available(TetKernel::avx2) ? TetKernel::avx2 : TetKernel::sse2;
  EXPECT_EQ(tet_kernel(), expected);
  std::printf("tet kernel: %s (avx2 %s)\n", tet_kernel_name(tet_kernel()),
              tet_kernel_available(TetKernel::avx2) ? "available" : "not available");
#if defined(__x86_64__) && defined(__GNUC__)
  // on an x86-64 processor with AVX2 and FMA the AVX2 kernel must be compiled in and chosen
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
    EXPECT_EQ(tet_kernel(), TetKernel::avx2);
  }
#endif
}

TEST(TetForces, BatchedKernelsEqualTheScalarOneOnIsotropicFit) {
  for (const double poisson : {0.25, 0.45}) {
    const Model model = jittered_model(StiffnessRule::isotropic_fit, poisson, 7);
    ASSERT_EQ(model.n_tets() % 4, 3);
    const TetTermsView view = tet_terms_view(model);
    ASSERT_NE(view.feature_stiffness, nullptr);
    EXPECT_EQ(poisson > 0.25, view.volume_modulus > 0.0);
    ASSERT_GT(view.retardation, 0.0);
    for (std::uint32_t seed = 1; seed <= 3; ++seed) {
      std::vector<double> x, v;
      random_state(model, seed, x, v);
      expect_kernels_match(view, x, v, seed, poisson > 0.25 ? "isotropic_fit, nu 0.45" : "isotropic_fit, nu 0.25");
    }
  }
}

// isotropic_fibres: the batches do the volume term, the fibres follow tet by tet
TEST(TetForces, BatchedKernelsEqualTheScalarOneOnIsotropicFibres) {
  for (const double poisson : {0.25, 0.45}) {
    const Model model = jittered_model(StiffnessRule::isotropic_fibres, poisson, 12);
    const TetTermsView view = tet_terms_view(model);
    ASSERT_NE(view.fibre_stiffness, nullptr);
    ASSERT_EQ(view.feature_stiffness, nullptr);
    ASSERT_GT(view.retardation, 0.0);
    for (std::uint32_t seed = 1; seed <= 3; ++seed) {
      std::vector<double> x, v;
      random_state(model, seed, x, v);
      expect_kernels_match(view, x, v, seed, poisson > 0.25 ? "isotropic_fibres, nu 0.45" : "isotropic_fibres, nu 0.25");
    }
  }
}

// the inversion barrier (isotropic_fibres), in the batches' volume part: the box crushed to 30 % of its
// height, mirrored, and half of each (the barrier acts in some lanes of a batch and not in others)
TEST(TetForces, BatchedKernelsEqualTheScalarOneOnTheInversionBarrier) {
  for (const double poisson : {0.25, 0.45}) {
    const Model model = jittered_model(StiffnessRule::isotropic_fibres, poisson, 12);
    const TetTermsView view = tet_terms_view(model);
    ASSERT_GT(view.barrier_modulus, 0.0);
    for (std::uint32_t seed = 1; seed <= 3; ++seed) {
      std::vector<double> x, v;
      random_state(model, seed, x, v);
      const double squeeze = seed == 1 ? 0.3 : -0.4;
      for (std::size_t i = 2; i < x.size(); i += 3)
        if (seed != 3 || model.rest_positions[i - 2] < 0.015) x[i] *= squeeze;
      int crushed = 0;
      for (int t = 0; t < model.n_tets(); ++t) {
        const int* k = model.tets.data() + 4 * t;
        auto p = [&](int c) { return Eigen::Vector3d(x[3 * k[c]], x[3 * k[c] + 1], x[3 * k[c] + 2]); };
        crushed += signed_volume(p(0), p(1), p(2), p(3)) < kBarrierRatio * model.tet_volumes[t];
      }
      ASSERT_GT(crushed, 0);
      if (seed == 3) {
        ASSERT_LT(crushed, model.n_tets());
      }
      expect_kernels_match(view, x, v, seed, poisson > 0.25 ? "barrier, nu 0.45" : "barrier, nu 0.25");
    }
  }
}

TEST(TetForces, BatchedKernelsEqualTheScalarOneOnTheVolumeTermAlone) {
  const Model model = jittered_model(StiffnessRule::van_gelder, 0.45, 8);
  const TetTermsView view = tet_terms_view(model);
  ASSERT_EQ(view.feature_stiffness, nullptr);
  ASSERT_GT(view.volume_modulus, 0.0);
  std::vector<double> x, v;
  random_state(model, 4, x, v);
  expect_kernels_match(view, x, v, 4, "van_gelder, nu 0.45");
}

// features of zero stiffness (skipped by add_tet_forces), spread over lanes and batches
TEST(TetForces, FeaturesOfZeroStiffnessContributeNothing) {
  const Model model = jittered_model(StiffnessRule::isotropic_fit, 0.45, 9);
  TetTermsView view = tet_terms_view(model);
  std::vector<double> stiffness(view.feature_stiffness, view.feature_stiffness + kFeatureSprings * view.nt);
  for (std::size_t i = 0; i < stiffness.size(); i += 3) stiffness[i] = 0.0;
  view.feature_stiffness = stiffness.data();
  std::vector<double> x, v;
  random_state(model, 5, x, v);
  expect_kernels_match(view, x, v, 5, "zero stiffnesses");
}

// degenerate tets: one flat with two parallel edges (|a x b| = 0 for its feature 01|23, measured along
// its material line, which has a length there), one with its corners on a line (|a x b| = 0 for all 7
// features, V = 0: its heights skipped), both inside a batch of each width: the kernels agree, no NaN
TEST(TetForces, DegenerateTetsFeaturesMatchInEveryKernel) {
  for (const double poisson : {0.25, 0.45}) {
    const Model model = jittered_model(StiffnessRule::isotropic_fit, poisson, 10);
    const TetTermsView view = tet_terms_view(model);
    std::vector<double> x, v;
    random_state(model, 6, x, v);
    auto set = [&](int vertex, double px, double py, double pz) {
      x[3 * vertex] = px, x[3 * vertex + 1] = py, x[3 * vertex + 2] = pz;
    };
    const int flat = 5, line_tet = [&] {  // a tet sharing no corner with `flat`, in the middle of a batch
      for (int t = 9; t < view.nt; t += 4) {
        bool shares = false;
        for (int a = 0; a < 4; ++a)
          for (int b = 0; b < 4; ++b) shares = shares || view.tets[4 * t + a] == view.tets[4 * flat + b];
        if (!shares) return t;
      }
      return -1;
    }();
    ASSERT_GE(line_tet, 0);
    const int* k = view.tets + 4 * flat;
    // exactly representable: x1 - x0 = x3 - x2 = (0.01, 0, 0)
    set(k[0], 0.0, 0.0, 0.0), set(k[1], 0.01, 0.0, 0.0), set(k[2], 0.0, 0.0078125, 0.0), set(k[3], 0.01, 0.0078125, 0.0);
    const int* j = view.tets + 4 * line_tet;
    set(j[0], 0.0, 0.0, 0.03125), set(j[1], 0.0, 0.0, 0.0625), set(j[2], 0.0, 0.0, 0.046875), set(j[3], 0.0, 0.0, 0.015625);
    // the scalar kernel indeed meets |a x b| = 0
    auto cross_norm = [&](const int* corners, int f) {
      const int* e = kFeatureEdges[f];
      double a[3], b[3];
      for (int i = 0; i < 3; ++i) {
        a[i] = x[3 * corners[e[1]] + i] - x[3 * corners[e[0]] + i];
        b[i] = x[3 * corners[e[3]] + i] - x[3 * corners[e[2]] + i];
      }
      const double c[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
      return std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
    };
    ASSERT_EQ(cross_norm(k, 4), 0.0);
    for (int f = 0; f < kFeatureSprings; ++f) ASSERT_EQ(cross_norm(j, f), 0.0);
    for (int f = 0; f < 4; ++f) ASSERT_GT(cross_norm(k, f), 0.0);  // its heights are measured
    expect_kernels_match(view, x, v, 6, poisson > 0.25 ? "degenerate, nu 0.45" : "degenerate, nu 0.25");
  }
}

// isotropic_fibres: a tet whose corners all meet in one point (F = 0: every fibre of zero length, no
// direction) in the middle of a batch, and one flattened onto a plane (F n = 0 for no axis, but V = 0)
TEST(TetForces, FibresOfZeroLengthContributeNothing) {
  const Model model = jittered_model(StiffnessRule::isotropic_fibres, 0.45, 13);
  const TetTermsView view = tet_terms_view(model);
  std::vector<double> x, v;
  random_state(model, 7, x, v);
  const int* k = view.tets + 4 * 5;
  for (int a = 0; a < 4; ++a)
    for (int i = 0; i < 3; ++i) x[3 * k[a] + i] = 0.01 * (i + 1);
  // the point's fibres add no force at all, elastic or damped, and no NaN (nor does its volume term:
  // grad V is 0 there)
  std::vector<double> f(x.size(), 0.0);
  add_tet_line_forces(view, 5, x.data(), v.data(), true, f.data());
  for (const double value : f) EXPECT_EQ(value, 0.0);
  add_tet_forces(view, 5, x.data(), v.data(), true, f.data());
  for (const double value : f) EXPECT_EQ(value, 0.0);
  expect_kernels_match(view, x, v, 7, "fibres, a point");
  const int* j = view.tets + 4 * 10;
  for (int a = 0; a < 4; ++a) x[3 * j[a] + 2] = 0.02;
  expect_kernels_match(view, x, v, 7, "fibres, a point and a flat tet");
}

// fewer tets than a batch: the tail alone
TEST(TetForces, FewerTetsThanALaneWidth) {
  const Model model = jittered_model(StiffnessRule::isotropic_fit, 0.45, 11);
  std::vector<double> x, v;
  random_state(model, 7, x, v);
  for (int nt = 0; nt <= 9; ++nt) {
    TetTermsView view = tet_terms_view(model);
    view.nt = nt;
    if (nt == 0) {
      std::vector<double> f(x.size(), 1.0);
      for (const TetKernel kernel : available_kernels()) add_all_tet_forces(kernel, view, x.data(), v.data(), true, f.data());
      for (double fi : f) EXPECT_EQ(fi, 1.0);
      continue;
    }
    expect_kernels_match(view, x, v, 7, "a few tets");
  }
}

}  // namespace
}  // namespace viscera::detail
