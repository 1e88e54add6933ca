// SPDX-License-Identifier: GPL-3.0-or-later
// Forces, the three integrators, energy and the static equilibrium solve.
// Everything here runs on raw pointers into buffers sized beforehand: nothing allocates.

#include "viscera/step.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>

#include "names.hpp"

namespace viscera {

namespace {

constexpr detail::NameTable<Integrator, 3> kIntegrators{{
    {"symplectic_euler", Integrator::symplectic_euler},
    {"implicit_euler", Integrator::implicit_euler},
    {"implicit_damping", Integrator::implicit_damping},
}};

// raw views of the model, taken once per call
struct ModelView {
  int nv, ns;
  const double *mass, *inv_mass, *l0, *k, *c;
  const int* spring;
  const std::uint8_t* fixed;
  double g[3];
  explicit ModelView(const Model& m)
      : nv(m.n_vertices()), ns(m.n_springs()), mass(m.masses.data()), inv_mass(m.inverse_masses.data()),
        l0(m.rest_lengths.data()), k(m.stiffness.data()), c(m.damping.data()), spring(m.springs.data()),
        fixed(m.fixed.data()), g{m.options.gravity[0], m.options.gravity[1], m.options.gravity[2]} {}
};

enum ForceTerms { kElastic = 1, kDamping = 2, kAll = 3 };

// f = gravity + external + spring forces (elastic and/or damping) at (x, v); stores each spring's
// unit direction and length at x when dirs/lengths are given.
void forces(const ModelView& m, const double* x, const double* v, const double* fext, double* f, int terms,
            double* dirs = nullptr, double* lengths = nullptr) {
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) f[3 * i + a] = m.mass[i] * m.g[a] + fext[3 * i + a];
  for (int s = 0; s < m.ns; ++s) {
    const int i = m.spring[2 * s], j = m.spring[2 * s + 1];
    const double dx = x[3 * i] - x[3 * j], dy = x[3 * i + 1] - x[3 * j + 1], dz = x[3 * i + 2] - x[3 * j + 2];
    const double l = std::sqrt(dx * dx + dy * dy + dz * dz);
    const double inv = l > 0.0 ? 1.0 / l : 0.0;
    const double ux = dx * inv, uy = dy * inv, uz = dz * inv;
    double fs = 0.0;
    if (terms & kElastic) fs += m.k[s] * (l - m.l0[s]);
    if (terms & kDamping) {
      const double rel = (v[3 * i] - v[3 * j]) * ux + (v[3 * i + 1] - v[3 * j + 1]) * uy + (v[3 * i + 2] - v[3 * j + 2]) * uz;
      fs += m.c[s] * rel;
    }
    f[3 * i] -= fs * ux;
    f[3 * i + 1] -= fs * uy;
    f[3 * i + 2] -= fs * uz;
    f[3 * j] += fs * ux;
    f[3 * j + 1] += fs * uy;
    f[3 * j + 2] += fs * uz;
    if (dirs) {
      dirs[3 * s] = ux;
      dirs[3 * s + 1] = uy;
      dirs[3 * s + 2] = uz;
      lengths[s] = l;
    }
  }
}

// y = A p for A = a_m M + a_c C + a_k K, with C = sum c u u^T and K = sum k (u u^T + alpha (I - u u^T)),
// alpha = max(0, 1 - l0/l) (the geometric term, clamped so that A stays positive definite);
// rows of fixed vertices are the identity.
struct SystemMatrix {
  const ModelView& m;
  const double* dirs;
  const double* lengths;
  double a_m, a_c, a_k;

  void apply(const double* p, double* y) const {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) y[3 * i + a] = (m.fixed[i] ? 1.0 : a_m * m.mass[i]) * p[3 * i + a];
    for (int s = 0; s < m.ns; ++s) {
      const int i = m.spring[2 * s], j = m.spring[2 * s + 1];
      const double* u = dirs + 3 * s;
      const double w[3] = {(m.fixed[i] ? 0.0 : p[3 * i]) - (m.fixed[j] ? 0.0 : p[3 * j]),
                           (m.fixed[i] ? 0.0 : p[3 * i + 1]) - (m.fixed[j] ? 0.0 : p[3 * j + 1]),
                           (m.fixed[i] ? 0.0 : p[3 * i + 2]) - (m.fixed[j] ? 0.0 : p[3 * j + 2])};
      const double wu = w[0] * u[0] + w[1] * u[1] + w[2] * u[2];
      const double alpha = a_k > 0.0 ? std::max(0.0, 1.0 - m.l0[s] / lengths[s]) : 0.0;
      const double along = (a_c * m.c[s] + a_k * m.k[s] * (1.0 - alpha)) * wu;
      const double across = a_k * m.k[s] * alpha;
      for (int a = 0; a < 3; ++a) {
        const double ya = along * u[a] + across * w[a];
        if (!m.fixed[i]) y[3 * i + a] += ya;
        if (!m.fixed[j]) y[3 * j + a] -= ya;
      }
    }
  }

  void diagonal(double* d) const {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) d[3 * i + a] = m.fixed[i] ? 1.0 : a_m * m.mass[i];
    for (int s = 0; s < m.ns; ++s) {
      const int i = m.spring[2 * s], j = m.spring[2 * s + 1];
      const double* u = dirs + 3 * s;
      const double alpha = a_k > 0.0 ? std::max(0.0, 1.0 - m.l0[s] / lengths[s]) : 0.0;
      for (int a = 0; a < 3; ++a) {
        const double daa = (a_c * m.c[s] + a_k * m.k[s] * (1.0 - alpha)) * u[a] * u[a] + a_k * m.k[s] * alpha;
        if (!m.fixed[i]) d[3 * i + a] += daa;
        if (!m.fixed[j]) d[3 * j + a] += daa;
      }
    }
  }
};

double dot(const double* a, const double* b, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

// Jacobi-preconditioned conjugate gradient on A x = b; x holds the initial guess. Returns iterations.
int conjugate_gradient(const SystemMatrix& A, const double* b, double* x, Workspace& w, int max_iterations,
                       double tolerance) {
  const int n = 3 * A.m.nv;
  double *r = w.r.data(), *z = w.z.data(), *p = w.p.data(), *ap = w.ap.data(), *d = w.diagonal.data();
  A.diagonal(d);
  A.apply(x, ap);
  for (int i = 0; i < n; ++i) r[i] = b[i] - ap[i];
  const double stop = tolerance * tolerance * std::max(dot(b, b, n), 1e-300);
  for (int i = 0; i < n; ++i) z[i] = r[i] / d[i];
  for (int i = 0; i < n; ++i) p[i] = z[i];
  double rz = dot(r, z, n);
  int it = 0;
  for (; it < max_iterations && dot(r, r, n) > stop; ++it) {
    A.apply(p, ap);
    const double pap = dot(p, ap, n);
    if (!(pap > 0.0)) break;
    const double alpha = rz / pap;
    for (int i = 0; i < n; ++i) {
      x[i] += alpha * p[i];
      r[i] -= alpha * ap[i];
      z[i] = r[i] / d[i];
    }
    const double rz_new = dot(r, z, n);
    const double beta = rz_new / rz;
    rz = rz_new;
    for (int i = 0; i < n; ++i) p[i] = z[i] + beta * p[i];
  }
  return it;
}

void check_state(const Model& model, const State& state) {
  if (state.topology_version != model.topology_version || state.positions.size() != model.rest_positions.size())
    throw std::invalid_argument("the state was sized for another model or topology: make a new State, or "
                                "carry it over with change_mesh");
}

// explicit: v += dt f / m; x += dt v
void symplectic_euler(const ModelView& m, State& state, double dt) {
  double *x = state.positions.data(), *v = state.velocities.data(), *f = state.work.force.data();
  forces(m, x, v, state.external_forces.data(), f, kAll);
  for (int i = 0; i < m.nv; ++i) {
    if (m.fixed[i]) continue;
    for (int a = 0; a < 3; ++a) {
      v[3 * i + a] += dt * f[3 * i + a] * m.inv_mass[i];
      x[3 * i + a] += dt * v[3 * i + a];
    }
  }
}

// elastic forces explicit, damping implicit: (M + dt C) v' = M v + dt f_elastic(x)
int implicit_damping(const ModelView& m, State& state, double dt, const StepOptions& o) {
  Workspace& w = state.work;
  double *x = state.positions.data(), *v = state.velocities.data(), *f = w.force.data(), *b = w.rhs.data();
  forces(m, x, v, state.external_forces.data(), f, kElastic, w.spring_directions.data(), w.spring_lengths.data());
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) b[3 * i + a] = m.fixed[i] ? 0.0 : m.mass[i] * v[3 * i + a] + dt * f[3 * i + a];
  const SystemMatrix A{m, w.spring_directions.data(), w.spring_lengths.data(), 1.0, dt, 0.0};
  const int it = conjugate_gradient(A, b, v, w, o.max_cg_iterations, o.cg_tolerance);
  for (int i = 0; i < m.nv; ++i) {
    if (m.fixed[i]) continue;
    for (int a = 0; a < 3; ++a) x[3 * i + a] += dt * v[3 * i + a];
  }
  return it;
}

// backward Euler residual g(v) = M (v - v0) - dt f(x0 + dt v, v) into g; returns |g|
double euler_residual(const ModelView& m, State& state, double dt, const double* v, double* g) {
  Workspace& w = state.work;
  const double *x0 = state.positions.data(), *v0 = state.velocities.data();
  double *xt = w.trial_positions.data(), *f = w.force.data();
  for (int i = 0; i < 3 * m.nv; ++i) xt[i] = x0[i] + dt * v[i];
  forces(m, xt, v, state.external_forces.data(), f, kAll, w.spring_directions.data(), w.spring_lengths.data());
  double norm = 0.0;
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) {
      const int k = 3 * i + a;
      g[k] = m.fixed[i] ? 0.0 : m.mass[i] * (v[k] - v0[k]) - dt * f[k];
      norm += g[k] * g[k];
    }
  return std::sqrt(norm);
}

// backward Euler: Newton on v' with A = M + dt C + dt^2 K, backtracking on |g|
void implicit_euler(const ModelView& m, State& state, double dt, const StepOptions& o, StepInfo& info) {
  Workspace& w = state.work;
  const int n = 3 * m.nv;
  double *v = w.velocity_iterate.data(), *trial = w.trial_velocities.data(), *g = w.rhs.data(),
         *delta = w.solution.data();
  std::copy(state.velocities.data(), state.velocities.data() + n, v);
  double residual = euler_residual(m, state, dt, v, g);
  // converged relative to the first residual, or to the impulse of the weights over the step when the
  // body is (nearly) at rest and the first residual is round-off
  double weights = 0.0;
  for (int i = 0; i < m.nv; ++i) weights += m.mass[i] * m.mass[i] * (m.g[0] * m.g[0] + m.g[1] * m.g[1] + m.g[2] * m.g[2]);
  const double scale = std::max(residual, dt * std::sqrt(weights)) + 1e-300;
  const SystemMatrix A{m, w.spring_directions.data(), w.spring_lengths.data(), 1.0, dt, dt * dt};
  for (int it = 0; it < o.max_newton_iterations && residual > o.newton_tolerance * scale; ++it) {
    // solve A delta = -g at the current iterate (directions were stored by the residual)
    for (int i = 0; i < n; ++i) {
      g[i] = -g[i];
      delta[i] = 0.0;
    }
    info.cg_iterations += conjugate_gradient(A, g, delta, w, o.max_cg_iterations, o.cg_tolerance);
    ++info.newton_iterations;
    // backtrack until the residual decreases
    double s = 1.0, trial_residual = 0.0;
    for (int ls = 0; ls < 8; ++ls, s *= 0.5) {
      for (int i = 0; i < n; ++i) trial[i] = v[i] + s * delta[i];
      trial_residual = euler_residual(m, state, dt, trial, g);
      if (trial_residual < residual) break;
    }
    std::copy(trial, trial + n, v);
    residual = trial_residual;
  }
  double *x = state.positions.data(), *v0 = state.velocities.data();
  for (int i = 0; i < m.nv; ++i) {
    if (m.fixed[i]) continue;
    for (int a = 0; a < 3; ++a) {
      v0[3 * i + a] = v[3 * i + a];
      x[3 * i + a] += dt * v[3 * i + a];
    }
  }
}

// sum of k (l - l0)^2 / 2 [J]
double elastic_energy(const ModelView& m, const double* x) {
  double e = 0.0;
  for (int s = 0; s < m.ns; ++s) {
    const int i = m.spring[2 * s], j = m.spring[2 * s + 1];
    const double dx = x[3 * i] - x[3 * j], dy = x[3 * i + 1] - x[3 * j + 1], dz = x[3 * i + 2] - x[3 * j + 2];
    const double stretch = std::sqrt(dx * dx + dy * dy + dz * dz) - m.l0[s];
    e += 0.5 * m.k[s] * stretch * stretch;
  }
  return e;
}

// elastic energy minus the work of gravity and the external forces [J]
double potential_energy(const ModelView& m, const double* x, const double* fext) {
  double e = elastic_energy(m, x);
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) e -= (m.mass[i] * m.g[a] + fext[3 * i + a]) * x[3 * i + a];
  return e;
}

}  // namespace

Integrator integrator_from_name(std::string_view n) { return detail::from_name(n, kIntegrators, "integrator"); }
const char* name(Integrator integrator) { return detail::name_of(integrator, kIntegrators); }

double stable_dt(const Model& model, Integrator integrator) {
  switch (integrator) {
    case Integrator::symplectic_euler: return model.dt_damped;
    case Integrator::implicit_damping: return model.dt_undamped;
    case Integrator::implicit_euler: return 1e-3;
  }
  return model.dt_damped;
}

double step_size(const Model& model, const StepOptions& options) {
  const double dt = options.dt ? *options.dt : stable_dt(model, options.integrator);
  if (!(std::isfinite(dt) && dt > 0.0))  // the message is built only on this error path
    throw std::invalid_argument("time step dt must be finite and positive, got " + std::to_string(dt) + " s");
  return dt;
}

StepInfo step(const Model& model, State& state, const StepOptions& options) {
  check_state(model, state);
  // the messages are built only on the error paths
  if (options.integrator != Integrator::symplectic_euler &&
      (options.max_cg_iterations < 1 || !(options.cg_tolerance > 0.0 && std::isfinite(options.cg_tolerance))))
    throw std::invalid_argument("max_cg_iterations must be >= 1 and cg_tolerance finite and positive");
  if (options.integrator == Integrator::implicit_euler &&
      (options.max_newton_iterations < 1 ||
       !(options.newton_tolerance > 0.0 && std::isfinite(options.newton_tolerance))))
    throw std::invalid_argument("max_newton_iterations must be >= 1 and newton_tolerance finite and positive");
  StepInfo info;
  info.dt = step_size(model, options);
  const ModelView m(model);
  switch (options.integrator) {
    case Integrator::symplectic_euler: symplectic_euler(m, state, info.dt); break;
    case Integrator::implicit_damping: info.cg_iterations = implicit_damping(m, state, info.dt, options); break;
    case Integrator::implicit_euler: implicit_euler(m, state, info.dt, options, info); break;
  }
  state.time += info.dt;
  return info;
}

Energy energy(const Model& model, const State& state) {
  check_state(model, state);
  const ModelView m(model);
  Energy e;
  const double *x = state.positions.data(), *v = state.velocities.data();
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) {
      e.kinetic += 0.5 * m.mass[i] * v[3 * i + a] * v[3 * i + a];
      e.gravitational -= m.mass[i] * m.g[a] * x[3 * i + a];
    }
  e.elastic = elastic_energy(m, x);
  return e;
}

StaticInfo solve_static(const Model& model, State& state, const StaticOptions& o) {
  check_state(model, state);
  const ModelView m(model);
  if (std::none_of(model.fixed.begin(), model.fixed.end(), [](std::uint8_t f) { return f != 0; }))
    throw std::invalid_argument("solve_static needs fixed vertices: without them the equilibrium is not unique");
  Workspace& w = state.work;
  const int n = 3 * m.nv;
  double *x = state.positions.data(), *f = w.force.data(), *delta = w.solution.data(), *trial = w.trial_positions.data();
  const double* fext = state.external_forces.data();
  std::fill(state.velocities.begin(), state.velocities.end(), 0.0);

  // force scale: the largest vertex weight (or applied force)
  double scale = 0.0;
  const double gn = std::sqrt(m.g[0] * m.g[0] + m.g[1] * m.g[1] + m.g[2] * m.g[2]);
  for (int i = 0; i < m.nv; ++i) scale = std::max(scale, m.mass[i] * gn);
  for (int i = 0; i < n; ++i) scale = std::max(scale, std::abs(fext[i]));
  if (scale == 0.0) scale = 1.0;

  const double* zero_v = w.velocity_iterate.data();
  std::fill(w.velocity_iterate.begin(), w.velocity_iterate.end(), 0.0);
  const SystemMatrix K{m, w.spring_directions.data(), w.spring_lengths.data(), 0.0, 0.0, 1.0};
  StaticInfo info;
  auto free_residual = [&] {
    double r = 0.0;
    for (int i = 0; i < m.nv; ++i)
      if (!m.fixed[i])
        for (int a = 0; a < 3; ++a) r = std::max(r, std::abs(f[3 * i + a]));
    return r;
  };
  forces(m, x, zero_v, fext, f, kElastic, w.spring_directions.data(), w.spring_lengths.data());
  info.residual = free_residual();
  double pe = potential_energy(m, x, fext);
  for (; info.iterations < o.max_iterations && info.residual > o.tolerance * scale; ++info.iterations) {
    // Newton direction: K delta = f on the free vertices
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) f[3 * i + a] = m.fixed[i] ? 0.0 : f[3 * i + a];
    std::fill(delta, delta + n, 0.0);
    conjugate_gradient(K, f, delta, w, o.max_cg_iterations, o.cg_tolerance);
    // backtracking on the potential energy
    // (near the solution energy differences drown in round-off: accept within a few ulps of |pe|)
    double s = 1.0;
    for (int ls = 0; ls < 30; ++ls, s *= 0.5) {
      for (int i = 0; i < n; ++i) trial[i] = x[i] + s * delta[i];
      const double pe_trial = potential_energy(m, trial, fext);
      if (pe_trial <= pe + 1e-14 * std::abs(pe)) {
        pe = pe_trial;
        break;
      }
    }
    std::copy(trial, trial + n, x);
    forces(m, x, zero_v, fext, f, kElastic, w.spring_directions.data(), w.spring_lengths.data());
    info.residual = free_residual();
  }
  info.converged = info.residual <= o.tolerance * scale;
  return info;
}

}  // namespace viscera
