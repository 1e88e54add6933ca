// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Time stepping and static equilibrium. Forces on spring (i, j), with d = x_i - x_j, u = d / |d|:
//   f_i = -(k (|d| - l0) + c ((v_i - v_j) . u)) u,  f_j = -f_i,
// plus gravity m_i g and the state's external forces. Fixed vertices do not move.

#include <optional>
#include <string_view>

#include "viscera/model.hpp"
#include "viscera/state.hpp"

namespace viscera {

enum class Integrator {
  symplectic_euler,  // explicit: v += dt f(x, v) / m; x += dt v
  implicit_euler,    // backward Euler, Newton on the new velocities, matrix-free CG
  implicit_damping,  // elastic forces explicit, damping implicit (one linear CG solve a step)
};
Integrator integrator_from_name(std::string_view name);  // throws std::invalid_argument
const char* name(Integrator integrator);

struct StepOptions {
  Integrator integrator = Integrator::symplectic_euler;
  std::optional<double> dt;  // [s]; empty = stable_dt(model, integrator)
  int max_newton_iterations = 8;
  double newton_tolerance = 1e-8;  // on the residual, relative to the step's impulse scale
  int max_cg_iterations = 500;
  double cg_tolerance = 1e-10;  // relative residual of each linear solve
};

struct StepInfo {
  double dt = 0.0;              // the step taken [s]
  int newton_iterations = 0;
  int cg_iterations = 0;        // summed over Newton iterations
};

// Advances the state by one step. Allocates nothing. Throws std::invalid_argument for dt <= 0 or
// not finite, bad solver limits, or a state sized for another model or topology.
StepInfo step(const Model& model, State& state, const StepOptions& options);

// The step [s] that step() takes with these options: options.dt, or stable_dt() when it is empty.
// Throws std::invalid_argument for dt <= 0 or not finite.
double step_size(const Model& model, const StepOptions& options);

// The automatic step [s]. For symplectic_euler, a bound derived from block-Gershgorin estimates
// of the largest mass-normalised stiffness (w^2) and damping (g) eigenvalues at rest:
//   dt = 0.9 (sqrt(g^2 + 4 w^2) - g) / w^2   (the stability limit of a damped mode, 2/w undamped);
// for implicit_damping the undamped part 0.9 * 2 / w; for implicit_euler (unconditionally stable)
// the haptic period 1e-3 s.
double stable_dt(const Model& model, Integrator integrator);

struct Energy {
  double kinetic = 0.0;        // [J]
  double elastic = 0.0;        // [J], sum of k (l - l0)^2 / 2
  double gravitational = 0.0;  // [J], -sum m g . x
  double total() const { return kinetic + elastic + gravitational; }
};
Energy energy(const Model& model, const State& state);

struct StaticOptions {
  int max_iterations = 100;
  double tolerance = 1e-9;  // largest free-vertex force, relative to the largest vertex weight m |g|
  int max_cg_iterations = 2000;
  double cg_tolerance = 1e-10;
};
struct StaticInfo {
  int iterations = 0;
  double residual = 0.0;  // largest free-vertex force [N]
  bool converged = false;
};

// Moves the state to the static equilibrium under gravity and external forces (Newton with a line
// search on the potential energy), velocities zero. Throws std::invalid_argument without fixed
// vertices (the equilibrium is then not unique).
StaticInfo solve_static(const Model& model, State& state, const StaticOptions& options = {});

}  // namespace viscera
