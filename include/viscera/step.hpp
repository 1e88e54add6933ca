// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Time stepping and static equilibrium. Forces on spring (i, j), with d = x_i - x_j, u = d / |d|:
//   f_i = -(k (|d| - l0) + c ((v_i - v_j) . u)) u,  f_j = -f_i,
// plus gravity m_i g and the state's external forces. Fixed vertices do not move.

#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

#include "viscera/interrupt.hpp"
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

// A step whose result is not finite or stretches a spring beyond max_stretch. The state holds the values of
// the failed step (state.time is its end): reset it, or restore a copy (copy_state). See
// StepOptions::max_stretch.
class DivergenceError : public std::runtime_error {
 public:
  DivergenceError(const std::string& what, int vertex, double time)
      : std::runtime_error(what), vertex(vertex), time(time) {}
  int vertex;   // the first free vertex with a value that is not finite, else an end of the most stretched spring
                // (-1 when there is neither: positions beyond the range of double in a body without springs);
                // for an implicit solve whose values were not finite (it commits none), the free vertex
                // with the largest external force (-1 if none has one)
  double time;  // [s], the state's time when it was found
};


struct StepOptions {
  Integrator integrator = Integrator::symplectic_euler;
  std::optional<double> dt;  // [s]; empty = stable_dt(model, integrator)
  int max_newton_iterations = 8;
  double newton_tolerance = 1e-8;  // on the residual, relative to the step's impulse scale (or round-off in M v)
  int max_cg_iterations = 500;
  double cg_tolerance = 1e-10;  // relative residual of each linear solve
  // the divergence check (DivergenceError): a free vertex whose position or velocity is not finite
  // after the step (every step), or a spring longer than max_stretch times its rest length (no tissue
  // stretches tenfold: an unstable step does, long before its values overflow; every step of the
  // implicit integrators, one in 16 of symplectic Euler, each one beyond 1.5 times its stable step)
  double max_stretch = 10.0;
  InterruptCallback interrupted;
};

struct StepInfo {
  double dt = 0.0;              // the step taken [s]
  int newton_iterations = 0;
  int cg_iterations = 0;        // summed over Newton iterations
  bool converged = true;        // the implicit solves reached their tolerances (always true explicitly)
};

// Advances the state by one step. Allocates nothing; takes the model's lock shared and the state's
// exclusive. Throws std::invalid_argument for dt <= 0 or not finite, bad solver limits or max_stretch,
// or a state sized for another model or topology (before anything changes); DivergenceError when the
// result is not finite or a spring is stretched beyond options.max_stretch (fused into the force and
// update loops, see StepOptions::max_stretch); Interrupted when
// options.interrupted asks for it (the state is then unchanged).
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
  double elastic = 0.0;        // [J], sum of k (l - l0)^2 / 2 over the springs, and over the tets' own terms
                               // (feature springs, volume term: see Model)
  double gravitational = 0.0;  // [J], -sum m g . x
  double total() const { return kinetic + elastic + gravitational; }
};
Energy energy(const Model& model, const State& state);

struct StaticOptions {
  int max_iterations = 100;
  double tolerance = 1e-9;  // largest free-vertex force, relative to the largest vertex weight m |g|
  // the conjugate gradient's limits (both preconditioners)
  int max_cg_iterations = 2000;
  double cg_tolerance = 1e-10;
  InterruptCallback interrupted;
};
struct StaticInfo {
  int iterations = 0;
  double residual = 0.0;  // largest free-vertex force [N]
  bool converged = false;
};

// Moves the state to the static equilibrium under gravity and external forces (Newton with a line
// search on the potential energy; each direction by CG on the assembled Gauss-Newton stiffness,
// preconditioned by its incomplete Cholesky factorisation, or by matrix-free Jacobi-preconditioned CG
// where that fails), velocities zero. Allocates (the matrix): a set-up call, not one for the haptic loop. Never writes a non-finite position: an iterate
// that is not finite ends the solve (converged = false) at the last good one. Throws
// std::invalid_argument without fixed vertices (the equilibrium is then not unique) or for bad
// limits, DivergenceError if the state's positions or external forces are not finite to begin with,
// Interrupted when options.interrupted asks for it.
StaticInfo solve_static(const Model& model, State& state, const StaticOptions& options = {});

}  // namespace viscera
