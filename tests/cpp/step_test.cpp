// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/step.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <vector>
#include <numbers>
#include <stdexcept>

#include "allocations.hpp"
#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/simulate.hpp"

// every allocation of this test binary is counted (allocations.hpp): malloc and friends are
// interposed here
using viscera::test::g_allocations;
#if VISCERA_COUNTS_ALLOCATIONS
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
}
extern "C" {
void* malloc(std::size_t n) {
  ++g_allocations;
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t size) {
  ++g_allocations;
  return __libc_calloc(n, size);
}
void* realloc(void* p, std::size_t n) {
  ++g_allocations;
  return __libc_realloc(p, n);
}
void* memalign(std::size_t alignment, std::size_t n) {
  ++g_allocations;
  return __libc_memalign(alignment, n);
}
void* aligned_alloc(std::size_t alignment, std::size_t n) {
  ++g_allocations;
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** p, std::size_t alignment, std::size_t n) {
  ++g_allocations;
  *p = __libc_memalign(alignment, n);
  return *p ? 0 : 12;  // ENOMEM
}
}
#endif

namespace viscera {
namespace {

ModelOptions block_options(DampingRule damping) {
  ModelOptions o;  // D = 1000, E = 3e4, van_gelder, g = -9.81 z
  o.damping = damping;
  return o;
}

// the block with its base (z = 0) fixed
Model block(const TetMesh& mesh, DampingRule damping) {
  ModelOptions o = block_options(damping);
  for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
  return make_model(mesh, o);
}

bool finite(const State& s) {
  return std::all_of(s.positions.begin(), s.positions.end(), [](double x) { return std::isfinite(x); });
}

double max_distance(const State& a, const State& b) {
  double d = 0.0;
  for (std::size_t i = 0; i < a.positions.size(); ++i) d = std::max(d, std::abs(a.positions[i] - b.positions[i]));
  return d;
}

TEST(Step, TwoMassesOneSpringOscillateAtTheirFrequency) {
  // two masses on one spring of the corner tet's edge: omega^2 = k / mu, mu = m / 2
  const TetMesh mesh = test::corner_tet(0.01);
  ModelOptions o;
  o.damping = DampingRule::none;
  o.gravity.setZero();
  Model model = make_model(mesh, o);
  // keep only the spring (0, 1): zero the others through a model copy
  for (int s = 1; s < model.n_springs(); ++s) model.stiffness[s] = 0.0;
  ASSERT_EQ(model.springs[0], 0);
  ASSERT_EQ(model.springs[1], 1);
  State state(model);
  state.positions[3] += 1e-4;  // stretch
  const double omega = std::sqrt(model.stiffness[0] / (model.masses[0] / 2.0));
  const double period = 2.0 * std::numbers::pi / omega;
  StepOptions so;
  so.dt = period / 2000.0;
  // count upward zero crossings of the stretch over 5 periods
  double previous = 1e-4;
  int crossings = 0;
  double first = 0.0, last = 0.0;
  for (int i = 0; i < 10000; ++i) {
    step(model, state, so);
    const double stretch = state.positions[3] - state.positions[0] - 0.01;
    if (previous < 0.0 && stretch >= 0.0) {
      last = state.time;
      if (crossings++ == 0) first = state.time;
    }
    previous = stretch;
  }
  ASSERT_GE(crossings, 4);
  EXPECT_NEAR((last - first) / (crossings - 1), period, 1e-3 * period);
}

TEST(Step, UndampedExplicitEnergyStaysBounded) {
  for (const TetMesh& mesh : {box(4), combined(2)}) {
    const Model model = block(mesh, DampingRule::none);
    State state(model);
    const StepOptions so;  // symplectic Euler, dt auto
    const double e0 = energy(model, state).total();
    double early = 0.0, late = 0.0, peak_kinetic = 0.0;
    for (int i = 0; i < 10000; ++i) {
      step(model, state, so);
      const Energy e = energy(model, state);
      (i < 2000 ? early : late) = std::max(i < 2000 ? early : late, std::abs(e.total() - e0));
      peak_kinetic = std::max(peak_kinetic, e.kinetic);
    }
    ASSERT_TRUE(finite(state));
    EXPECT_GT(peak_kinetic, 0.0);
    // symplectic Euler's energy error oscillates with O(dt) and does not grow
    EXPECT_LT(early, 0.1 * peak_kinetic) << "energy error " << early << " J, peak kinetic " << peak_kinetic << " J";
    EXPECT_LT(late, 1.5 * early) << "energy error grows: " << early << " J in the first 2000 steps, " << late
                                 << " J in the last 8000";
  }
}

TEST(Step, AutomaticStepIsStableWithDampingAndNotFarFromTheLimit) {
  for (const DampingRule d : {DampingRule::critical, DampingRule::paloc, DampingRule::kelvin_voigt}) {
    const Model model = block(combined(2), d);
    State state(model);
    const StepOptions so;
    const double e0 = energy(model, state).total();
    for (int i = 0; i < 5000; ++i) step(model, state, so);
    ASSERT_TRUE(finite(state)) << name(d);
    EXPECT_LT(energy(model, state).total(), e0) << name(d);  // damping dissipates
    // the bound is conservative, but within a small factor of the real limit
    State fast(model);
    StepOptions too_large;
    too_large.dt = 4.0 * stable_dt(model, Integrator::symplectic_euler);
    bool diverged = false;
    try {
      for (int i = 0; i < 5000; ++i) step(model, fast, too_large);
    } catch (const DivergenceError&) {
      diverged = true;
    }
    EXPECT_TRUE(diverged || max_distance(fast, state) >= 0.05) << name(d) << ": 4x the automatic step is stable";
  }
}

TEST(Step, ImplicitEulerIsStableAtFiftyTimesTheExplicitLimitAndFindsTheStatics) {
  const Model model = block(box(4), DampingRule::paloc);
  State statics(model);
  const StaticInfo info = solve_static(model, statics);
  ASSERT_TRUE(info.converged) << info.residual;

  // implicit Euler, dt = 50 x the undamped explicit limit
  State implicit(model);
  StepOptions io;
  io.integrator = Integrator::implicit_euler;
  io.dt = 50.0 * model.dt_undamped;
  for (int i = 0; i < 100; ++i) step(model, implicit, io);
  ASSERT_TRUE(finite(implicit));
  EXPECT_LT(max_distance(implicit, statics), 1e-7);

  // the explicit damped run settles there too
  State explicit_run(model);
  simulate(model, explicit_run, StepOptions{}, 4.0, {}, 1.0);
  EXPECT_LT(max_distance(explicit_run, statics), 1e-6);  // sag / 2000

  // and so does the implicit-damping variant
  State imex(model);
  StepOptions xo;
  xo.integrator = Integrator::implicit_damping;
  simulate(model, imex, xo, 4.0, {}, 1.0);
  EXPECT_LT(max_distance(imex, statics), 1e-6);
}

// The implicit steps' matrix holds the tets' own terms (feature springs, fibres, the volume term) as
// blocks assembled once per linear solve: with them Newton converges in a few iterations at 50 times
// the explicit limit, and the run settles at the statics (a wrong block slows or stops Newton).
TEST(Step, ImplicitEulerWithTetTermsConvergesAndFindsTheStatics) {
  for (const StiffnessRule rule : {StiffnessRule::isotropic_fit, StiffnessRule::isotropic_fibres}) {
    const TetMesh mesh = box(4);
    ModelOptions o = block_options(rule == StiffnessRule::isotropic_fibres ? DampingRule::kelvin_voigt : DampingRule::paloc);
    o.stiffness = rule;
    o.material.poisson = 0.45;  // the volume term too
    for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
      if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
    const Model model = make_model(mesh, o);
    State statics(model);
    ASSERT_TRUE(solve_static(model, statics).converged) << name(rule);
    State implicit(model);
    StepOptions io;
    io.integrator = Integrator::implicit_euler;
    io.dt = 50.0 * model.dt_undamped;
    int most = 0;
    for (int i = 0; i < 200; ++i) {
      const StepInfo info = step(model, implicit, io);
      ASSERT_TRUE(info.converged) << name(rule) << " step " << i;
      most = std::max(most, info.newton_iterations);
    }
    EXPECT_LE(most, 5) << name(rule);  // (the products recomputed from the terms take 5 and 4 too)
    EXPECT_LT(max_distance(implicit, statics), 1e-7) << name(rule);
    // the implicit-damping variant (damping in the matrix, with the tets' terms under kelvin_voigt)
    State imex(model);
    StepOptions xo;
    xo.integrator = Integrator::implicit_damping;
    for (int i = 0; i < 20; ++i) ASSERT_TRUE(step(model, imex, xo).converged) << name(rule);
  }
}

// A free body in rigid translation without gravity: the first residual of backward Euler is round-off
// in M (v - v0), which no Newton step lowers; the step is converged at once (it reported 8 iterations
// and converged = false) and moves the body by dt v
TEST(Step, ImplicitEulerOnARigidMotionConvergesAtOnce) {
  ModelOptions o = block_options(DampingRule::paloc);
  o.gravity = Eigen::Vector3d::Zero();
  const Model model = make_model(box(4), o);
  State s(model);
  for (std::size_t i = 0; i < s.velocities.size(); ++i) s.velocities[i] = i % 3 == 0 ? 0.01 : -0.02 * (i % 3);
  const std::vector<double> x0(s.positions.begin(), s.positions.end());
  StepOptions io;
  io.integrator = Integrator::implicit_euler;
  io.dt = 1e-3;
  const StepInfo info = step(model, s, io);
  EXPECT_TRUE(info.converged);
  EXPECT_EQ(info.newton_iterations, 0);
  for (std::size_t i = 0; i < x0.size(); ++i) EXPECT_NEAR(s.positions[i] - x0[i], 1e-3 * s.velocities[i], 1e-15);
}

TEST(Step, StaticSolveBalancesTheForces) {
  const Model model = block(combined(2), DampingRule::paloc);
  State s(model);
  const StaticInfo info = solve_static(model, s);
  EXPECT_TRUE(info.converged);
  // total spring force on the fixed base balances the weight
  double weight = 0.0;
  for (const double m : model.masses) weight += m * 9.81;
  double base = 0.0;
  for (int sp = 0; sp < model.n_springs(); ++sp) {
    const int i = model.springs[2 * sp], j = model.springs[2 * sp + 1];
    if (model.fixed[i] == model.fixed[j]) continue;
    const int free = model.fixed[i] ? j : i, held = model.fixed[i] ? i : j;
    Eigen::Vector3d d(s.positions[3 * free] - s.positions[3 * held], s.positions[3 * free + 1] - s.positions[3 * held + 1],
                      s.positions[3 * free + 2] - s.positions[3 * held + 2]);
    const double l = d.norm();
    base += model.stiffness[sp] * (l - model.rest_lengths[sp]) * d[2] / l;  // pull on the free vertex, along z
  }
  double fixed_weight = 0.0;
  for (int v = 0; v < model.n_vertices(); ++v)
    if (model.fixed[v]) fixed_weight += model.masses[v] * 9.81;
  EXPECT_NEAR(-base, weight - fixed_weight, 1e-6 * weight);
}

TEST(Step, StepAllocatesNothing) {
  if (!VISCERA_COUNTS_ALLOCATIONS) GTEST_SKIP() << "the sanitizer owns malloc: allocations are not counted";
  const Model model = block(box(4), DampingRule::paloc);
  for (const Integrator integrator :
       {Integrator::symplectic_euler, Integrator::implicit_damping, Integrator::implicit_euler}) {
    State state(model);
    StepOptions so;
    so.integrator = integrator;
    step(model, state, so);  // warm
    const long before = g_allocations.load();
    for (int i = 0; i < 1000; ++i) step(model, state, so);
    EXPECT_EQ(g_allocations.load() - before, 0) << name(integrator);
  }
  // with the tets' own terms (feature springs or fibres, volume term, damped: the batched tet kernels)
  for (const StiffnessRule rule : {StiffnessRule::isotropic_fit, StiffnessRule::isotropic_fibres}) {
    const TetMesh mesh = box(4);
    ModelOptions o = block_options(DampingRule::kelvin_voigt);
    o.stiffness = rule;
    o.material.poisson = 0.45;
    for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
      if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
    const Model fit = make_model(mesh, o);
    State state(fit);
    StepOptions so;
    step(fit, state, so);  // warm
    const long before = g_allocations.load();
    for (int i = 0; i < 200; ++i) step(fit, state, so);
    EXPECT_EQ(g_allocations.load() - before, 0) << name(rule);
  }
  // the counter sees allocations (so that the test above can fail)
  const long before = g_allocations.load();
  { std::vector<double> v(10); }
  { Eigen::MatrixXd m = Eigen::MatrixXd::Zero(8, 8); }
  EXPECT_GE(g_allocations.load() - before, 2);
}

// Internal forces (springs, fibres, their damping) sum to zero, so the body's momentum P feels the
// mass damping alone: dP/dt = -alpha P. Symplectic Euler gives P (1 - alpha dt) per step, the implicit
// integrators (the damping implicit) P / (1 + alpha dt).
TEST(Step, MassDampingDecaysAFreeBodysMomentumAsItsIntegratorPredicts) {
  for (const StiffnessRule rule : {StiffnessRule::van_gelder, StiffnessRule::isotropic_fibres}) {
    ModelOptions o;
    o.stiffness = rule;
    o.damping = rule == StiffnessRule::isotropic_fibres ? DampingRule::kelvin_voigt : DampingRule::paloc;
    o.gravity.setZero();
    o.mass_damping = 40.0;
    const Model model = make_model(box(2), o);
    for (const Integrator integrator : {Integrator::symplectic_euler, Integrator::implicit_damping, Integrator::implicit_euler}) {
      State state(model);
      // a rigid drift plus a random field (so that the internal forces act)
      std::srand(7);
      for (std::size_t i = 0; i < state.velocities.size(); ++i)
        state.velocities[i] = (i % 3 == 0 ? 0.05 : 0.0) + 0.02 * (std::rand() / double(RAND_MAX) - 0.5);
      auto momentum = [&] {
        Eigen::Vector3d p = Eigen::Vector3d::Zero();
        for (int v = 0; v < model.n_vertices(); ++v)
          for (int a = 0; a < 3; ++a) p[a] += model.masses[v] * state.velocities[3 * static_cast<std::size_t>(v) + a];
        return p;
      };
      StepOptions so;
      so.integrator = integrator;
      const double dt = 0.5 * model.dt_damped;
      so.dt = dt;
      so.cg_tolerance = 1e-13;
      so.newton_tolerance = 1e-13;
      const Eigen::Vector3d p0 = momentum();
      const int n = 200;
      for (int i = 0; i < n; ++i) step(model, state, so);
      const double factor = integrator == Integrator::symplectic_euler ? std::pow(1.0 - o.mass_damping * dt, n)
                                                                       : std::pow(1.0 + o.mass_damping * dt, -n);
      ASSERT_LT(factor, 0.9) << "the test must see the damping";
      EXPECT_LT((momentum() - factor * p0).norm(), 1e-8 * p0.norm()) << name(rule) << ", " << name(integrator);
    }
  }
}

// alpha M adds alpha to every free row of M^-1 C: the damped step is that of the bound g + alpha
TEST(Step, MassDampingEntersTheDampedStableStep) {
  ModelOptions o = block_options(DampingRule::none);
  const TetMesh mesh = box(2);
  for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
  const Model undamped = make_model(mesh, o);
  EXPECT_DOUBLE_EQ(undamped.dt_damped, undamped.dt_undamped);
  o.mass_damping = 2e4;
  const Model model = make_model(mesh, o);
  EXPECT_DOUBLE_EQ(model.dt_undamped, undamped.dt_undamped);
  const double w = 0.9 * 2.0 / model.dt_undamped;  // sqrt of the stiffness bound
  EXPECT_NEAR(model.dt_damped, 0.9 * 4.0 / (std::sqrt(2e4 * 2e4 + 4.0 * w * w) + 2e4), 1e-12 * model.dt_damped);
  EXPECT_LT(model.dt_damped, 0.5 * model.dt_undamped);
  // the step it gives is stable
  State state(model);
  for (int i = 0; i < 2000; ++i) step(model, state, StepOptions{});
  EXPECT_TRUE(finite(state));
}

TEST(Step, BadInputRaises) {
  const Model model = block(box(2), DampingRule::paloc);
  State state(model);
  StepOptions so;
  so.dt = 0.0;
  EXPECT_THROW(step(model, state, so), std::invalid_argument);
  so.dt = -1e-3;
  EXPECT_THROW(step(model, state, so), std::invalid_argument);
  so.dt = std::nan("");
  EXPECT_THROW(step(model, state, so), std::invalid_argument);
  EXPECT_THROW(integrator_from_name("rk4"), std::invalid_argument);
  for (const double alpha : {-1.0, std::nan(""), 1e7}) {
    ModelOptions o;
    o.mass_damping = alpha;
    EXPECT_THROW(make_model(box(2), o), std::invalid_argument) << alpha;
  }
  // a state of another topology
  const Model other = block(box(4), DampingRule::paloc);
  State foreign(other);
  EXPECT_THROW(step(model, foreign, StepOptions{}), std::logic_error);
  // statics without fixed vertices
  const Model floating = make_model(box(2), ModelOptions{});
  State f(floating);
  EXPECT_THROW(solve_static(floating, f), std::invalid_argument);
}

}  // namespace
}  // namespace viscera
