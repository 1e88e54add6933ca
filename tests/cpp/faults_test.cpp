// SPDX-License-Identifier: GPL-3.0-or-later
// Numerical faults and interrupts (step.hpp): a diverging step is reported where it starts, a long
// call stops when asked.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>

#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/simulate.hpp"
#include "viscera/step.hpp"

namespace viscera {
namespace {

Model block(int n = 2) {
  const TetMesh mesh = box(n);
  return make_model(mesh, test::base_fixed(mesh));
}

int first_free(const Model& model) {
  for (int v = 0; v < model.n_vertices(); ++v)
    if (!model.fixed[v]) return v;
  return -1;
}

// whether vertices a and b share a spring
bool neighbours(const Model& model, int a, int b) {
  for (int s = 0; s < model.n_springs(); ++s)
    if ((model.springs[2 * s] == a && model.springs[2 * s + 1] == b) || (model.springs[2 * s] == b && model.springs[2 * s + 1] == a))
      return true;
  return false;
}

TEST(Faults, ANonFiniteValueIsCaughtAtTheFirstStepWithItsVertex) {
  const Model model = block();
  for (const Integrator integrator : {Integrator::symplectic_euler, Integrator::implicit_damping, Integrator::implicit_euler}) {
    State state(model);
    const int v = first_free(model) + 3;
    state.velocities[3 * v + 1] = std::numeric_limits<double>::infinity();
    StepOptions o;
    o.integrator = integrator;
    try {
      step(model, state, o);
      ADD_FAILURE() << name(integrator) << ": no DivergenceError";
    } catch (const DivergenceError& e) {
      // found on the first step: the vertex itself or one of its neighbours (its forces spread the value)
      EXPECT_TRUE(e.vertex == v || neighbours(model, e.vertex, v)) << name(integrator) << ": " << e.vertex;
      EXPECT_DOUBLE_EQ(e.time, stable_dt(model, integrator)) << name(integrator);
      EXPECT_NE(std::string(e.what()).find("not finite"), std::string::npos) << e.what();
    }
  }
}

// An implicit solve that a non-finite or overflowing external force makes non-finite names that
// force's vertex (it named the most stretched spring, 1 times its rest length, at a fixed vertex)
TEST(Faults, AnImplicitSolveSpoiltByAnExternalForceNamesItsVertex) {
  const Model model = block(4);
  const int v = first_free(model) + 5;
  for (const double force : {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(), 1e300})
    for (const Integrator integrator : {Integrator::implicit_damping, Integrator::implicit_euler}) {
      State state(model);
      state.external_forces[3 * v + 2] = force;
      StepOptions o;
      o.integrator = integrator;
      try {
        for (int k = 0; k < 3; ++k) step(model, state, o);
        ADD_FAILURE() << name(integrator) << " " << force << ": no DivergenceError";
      } catch (const DivergenceError& e) {
        const std::string what = e.what();
        if (what.find("solve's values were not finite") != std::string::npos) {
          EXPECT_EQ(e.vertex, v) << what;
          EXPECT_NE(what.find("external force is at vertex " + std::to_string(v)), std::string::npos) << what;
        } else {  // (a finite force may diverge as a stretch or a value that is not finite, at that vertex or a neighbour)
          EXPECT_TRUE(e.vertex == v || neighbours(model, e.vertex, v)) << what;
        }
        EXPECT_EQ(what.find("1 times its rest length"), std::string::npos) << what;
      }
    }
}

TEST(Faults, AnUnstableStepIsCaughtLongBeforeItsValuesOverflow) {
  const Model model = block(4);
  State state(model);
  StepOptions o;
  o.dt = 20.0 * stable_dt(model, Integrator::symplectic_euler);
  double largest = 0.0;
  EXPECT_THROW(
      {
        for (int i = 0; i < 100000; ++i) step(model, state, o);
      },
      DivergenceError);
  for (const double x : state.positions) largest = std::max(largest, std::abs(x));
  EXPECT_LT(largest, 1e30);  // the stretch check (one step in 16) caught it, long before an overflow
}

TEST(Faults, TheStretchLimitIsAnOption) {
  const Model model = block();
  State state(model);
  const int v = first_free(model);
  state.positions[3 * v + 2] += 0.5;  // pulled 0.5 m out of a 0.1 m cube: its springs stretch ~10-fold
  StepOptions o;
  o.max_stretch = 4.0;
  try {
    step(model, state, o);
    ADD_FAILURE() << "no DivergenceError";
  } catch (const DivergenceError& e) {
    EXPECT_NE(std::string(e.what()).find("times its rest length"), std::string::npos) << e.what();
  }
  o.max_stretch = 1.0;
  EXPECT_THROW(step(model, state, o), std::invalid_argument);
}

TEST(Faults, SolveStaticRefusesANonFiniteStateAndNeverWritesOne) {
  const Model model = block();
  State state(model);
  const int v = first_free(model);
  state.positions[3 * v] = std::nan("");
  EXPECT_THROW(solve_static(model, state), DivergenceError);
  EXPECT_TRUE(std::isnan(state.positions[3 * v]));  // left as it was
  State good(model);
  const StaticInfo info = solve_static(model, good);
  EXPECT_TRUE(info.converged);
}

TEST(Faults, StepInfoSaysWhetherTheImplicitSolvesConverged) {
  const Model model = block(4);
  State state(model);
  StepOptions o;
  o.integrator = Integrator::implicit_euler;
  EXPECT_TRUE(step(model, state, o).converged);
  for (std::size_t i = 0; i < state.velocities.size(); ++i) state.velocities[i] = model.fixed[i / 3] ? 0.0 : 0.5;
  o.max_newton_iterations = 1;
  o.max_cg_iterations = 1;
  EXPECT_FALSE(step(model, state, o).converged);
}

TEST(Faults, InterruptedCallsStopAndLeaveAWholeStep) {
  const Model model = block(4);
  // simulate: stops between two steps
  State state(model);
  StepOptions o;
  int polls = 0;
  o.interrupted = [&] { return ++polls >= 2; };
  EXPECT_THROW(simulate(model, state, o, 1e4, {0}, 1.0), Interrupted);
  const double dt = stable_dt(model, Integrator::symplectic_euler);
  EXPECT_NEAR(std::remainder(state.time, dt), 0.0, 1e-9 * state.time);  // a whole number of steps
  EXPECT_GT(state.time, 0.0);
  // solve_static: stops in its linear solve, positions those of the last accepted iterate (all finite)
  State statics(model);
  StaticOptions so;
  so.max_cg_iterations = 100000000;
  so.cg_tolerance = 1e-300;
  so.interrupted = [] { return true; };
  EXPECT_THROW(solve_static(model, statics, so), Interrupted);
  for (const double x : statics.positions) EXPECT_TRUE(std::isfinite(x));
}

}  // namespace
}  // namespace viscera
