// SPDX-License-Identifier: GPL-3.0-or-later
// Forces, the three integrators, energy and the static equilibrium solve.
// Everything the steps do runs on raw pointers into buffers sized beforehand: nothing allocates.
// solve_static (a set-up call, not the hot path) assembles its Newton matrix for a preconditioner.

#include "viscera/step.hpp"

#include "tet_forces.hpp"
#include "tet_terms.hpp"

#include <Eigen/IterativeLinearSolvers>

#include <algorithm>
#include <cstring>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "names.hpp"
#include "stepping.hpp"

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
  double alpha;              // the mass-proportional damping [1/s]: -alpha m v on each vertex
  detail::TetTermsView tet;  // the tets' own terms (feature springs, volume), when the model has them
  std::size_t tet_room;      // the tets the model's arrays have room for (reserve)
  explicit ModelView(const Model& m)
      : nv(m.n_vertices()), ns(m.n_springs()), mass(m.masses.data()), inv_mass(m.inverse_masses.data()),
        l0(m.rest_lengths.data()), k(m.stiffness.data()), c(m.damping.data()), spring(m.springs.data()),
        fixed(m.fixed.data()), g{m.options.gravity[0], m.options.gravity[1], m.options.gravity[2]},
        alpha(m.options.mass_damping), tet(detail::tet_terms_view(m)), tet_room(m.tets.capacity() / 4) {}
};

enum ForceTerms { kElastic = 1, kDamping = 2, kAll = 3 };

// calls an interrupt callback about every 50 ms (a clock read per call otherwise)
class Poll {
 public:
  explicit Poll(const InterruptCallback& callback) : callback_(callback) {}
  void operator()() {
    if (!callback_) return;
    const auto now = std::chrono::steady_clock::now();
    if (next_ == std::chrono::steady_clock::time_point{}) next_ = now + std::chrono::milliseconds(50);
    if (now < next_) return;
    next_ = now + std::chrono::milliseconds(50);
    if (callback_()) throw Interrupted("interrupted");
  }

 private:
  const InterruptCallback& callback_;
  std::chrono::steady_clock::time_point next_{};
};

// the divergence check fused into the update loops: whether a free vertex's new position is not
// finite (its sum: NaN and infinities propagate through it, and a velocity that is not finite makes
// the position so too, so one add a coordinate is the whole check), and whether a spring was longer
// than max_stretch times its rest length in the step's force evaluation
struct Faults {
  bool not_finite = false, stretched = false;
  bool any() const { return not_finite || stretched; }
};

// the commit of one free vertex: new velocity and position, the position added to `sum`
inline void commit(double* x, double* v, int i, const double vn[3], double dt, double& sum) {
  for (int a = 0; a < 3; ++a) {
    const double xn = x[3 * i + a] + dt * vn[a];
    sum += xn;
    v[3 * i + a] = vn[a];
    x[3 * i + a] = xn;
  }
}

// symplectic Euler checks the stretch of its springs on one step in this many (the check costs a few
// percent of the force loop; an unstable run takes many more steps than this to overflow)
constexpr int kStretchCheckInterval = 16;

// f = gravity + external + spring forces (elastic and/or damping, the mass damping with the latter) at (x, v); stores each spring's
// unit direction and length at x when dirs/lengths are given. Returns whether a spring is longer than
// max_stretch times its rest length (checked when kCheckStretch).
template <bool kCheckStretch = false>
bool forces(const ModelView& m, const double* x, const double* v, const double* fext, double* f, int terms,
            double* dirs = nullptr, double* lengths = nullptr, double max_stretch = HUGE_VAL) {
  bool overstretched = false;
  if ((terms & kDamping) && m.alpha > 0.0) {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) f[3 * i + a] = m.mass[i] * (m.g[a] - m.alpha * v[3 * i + a]) + fext[3 * i + a];
  } else {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) f[3 * i + a] = m.mass[i] * m.g[a] + fext[3 * i + a];
  }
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
    if constexpr (kCheckStretch) overstretched |= l > max_stretch * m.l0[s];
  }
  // the tets' own terms: f = -s (e + beta de/dt) grad e
  const bool elastic = terms & kElastic, damped = (terms & kDamping) && m.tet.retardation > 0.0;
  if (m.tet.any() && (elastic || damped)) detail::add_all_tet_forces(m.tet, x, damped ? v : nullptr, elastic, f);
  return overstretched;
}

// y = A p for A = a_m M + a_c C + a_k K, with C = alpha_m M + sum c u u^T (alpha_m: the mass damping)
// and K = sum k (u u^T + alpha (I - u u^T)),
// alpha = max(0, 1 - l0/l) (the geometric term, clamped so that A stays positive definite);
// rows of fixed vertices are the identity. The tets' own terms add (a_k + a_c beta) sum s g g^T at the
// positions x (their Gauss-Newton part: positive semidefinite; beta = 0 unless kelvin_voigt).
struct SystemMatrix {
  const ModelView& m;
  const double* dirs;
  const double* lengths;
  double a_m, a_c, a_k;
  const double* x = nullptr;  // positions of the tets' terms (needed when the model has them)
  // With the tets' terms in the matrix (has_tet_terms), their Gauss-Newton blocks at x (#T x kTetBlock,
  // the workspace's: with_tet_blocks), set by assemble_tet_blocks() at the start of each solve and read
  // by apply(), diagonal() and lower_triplets(): the terms' gradients are evaluated once per linear
  // solve, not once per product (a conjugate-gradient solve takes tens of products).
  double* blocks = nullptr;
  double tet_coefficient() const { return a_k + a_c * m.tet.retardation; }
  double mass_coefficient() const { return a_m + a_c * m.alpha; }
  bool has_tet_terms() const { return tet_coefficient() > 0.0 && m.tet.any(); }

  // the matrix with its blocks in the workspace where it has the tets' terms: sized by a state's first
  // implicit step (the only allocation of the hot path, 144 doubles a tet: never made for a state that
  // steps explicitly), with room for half as many tets again within the room the model's arrays have (a
  // reserve() before), so that the steps after a mesh change resize it in place (they allocated after
  // each growing change); it grows again once the mesh has grown by half (all the model's room would
  // take 1.2 kB per reserved tet and state)
  SystemMatrix& with_tet_blocks(Workspace& w) {
    if (!has_tet_terms()) return *this;
    const std::size_t size = kTetBlock * static_cast<std::size_t>(m.tet.nt);
    if (w.tet_blocks.size() != size) {
      std::vector<double>& blocks_array = w.tet_blocks.edit();
      if (blocks_array.capacity() < size) blocks_array.reserve(std::max(size, std::min(size + size / 2, kTetBlock * m.tet_room)));
      blocks_array.assign(size, 0.0);
    }
    blocks = w.tet_blocks.data();
    return *this;
  }

  // each tet's sum of s g g^T over its terms (g: the term's gradient, 4 corners x 3), unscaled by
  // tet_coefficient(): a 12 x 12 matrix, row-major (whole, so that its product is plain sums)
  void assemble_tet_blocks() const {
    for (int t = 0; t < m.tet.nt; ++t) {
      double* b = blocks + kTetBlock * static_cast<std::size_t>(t);
      std::fill(b, b + kTetBlock, 0.0);
      detail::for_each_tet_term(m.tet, t, x, [&](double s, double, const auto& g) {
        const double* q = &g[0][0];
        for (int r = 0; r < 12; ++r) {
          const double sr = s * q[r];
          for (int c = 0; c < 12; ++c) b[12 * r + c] += sr * q[c];
        }
      });
    }
  }

  void apply(const double* p, double* y) const {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) y[3 * i + a] = (m.fixed[i] ? 1.0 : mass_coefficient() * m.mass[i]) * p[3 * i + a];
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
    const double tk = tet_coefficient();
    if (has_tet_terms())
      for (int t = 0; t < m.tet.nt; ++t) {
        const int* k = m.tet.tets + 4 * t;
        const double* b = blocks + kTetBlock * static_cast<std::size_t>(t);
        double q[12], out[12];
        for (int c = 0; c < 4; ++c)
          for (int a = 0; a < 3; ++a) q[3 * c + a] = m.fixed[k[c]] ? 0.0 : p[3 * k[c] + a];
        // out = B q as a sum of B's columns (its rows: B is symmetric), twelve independent sums
        // rather than a chain of additions per entry
        for (int r = 0; r < 12; ++r) out[r] = 0.0;
        for (int c = 0; c < 12; ++c)
          for (int r = 0; r < 12; ++r) out[r] += b[12 * c + r] * q[c];
        for (int c = 0; c < 4; ++c)
          if (!m.fixed[k[c]])
            for (int a = 0; a < 3; ++a) y[3 * k[c] + a] += tk * out[3 * c + a];
      }
  }

  // The matrix's lower triangle as triplets (the same entries, in the same order, for every x: a
  // pattern analysed once serves every Newton iteration). Fixed rows and columns: the identity.
  void lower_triplets(std::vector<Eigen::Triplet<double>>& out) const {
    out.clear();
    const auto add = [&](int vi, int vj, int a, int b, double value) {  // vertex vi's dof a, vj's dof b
      const int r = 3 * vi + a, c = 3 * vj + b;
      if (r >= c) out.emplace_back(r, c, value);
    };
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) add(i, i, a, a, m.fixed[i] ? 1.0 : mass_coefficient() * m.mass[i]);
    for (int s = 0; s < m.ns; ++s) {
      const int i = m.spring[2 * s], j = m.spring[2 * s + 1];
      const double* u = dirs + 3 * s;
      const double alpha = a_k > 0.0 ? std::max(0.0, 1.0 - m.l0[s] / lengths[s]) : 0.0;
      const double along = a_c * m.c[s] + a_k * m.k[s] * (1.0 - alpha), across = a_k * m.k[s] * alpha;
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
          const double v = along * u[a] * u[b] + (a == b ? across : 0.0);
          if (!m.fixed[i]) add(i, i, a, b, v);
          if (!m.fixed[j]) add(j, j, a, b, v);
          if (!m.fixed[i] && !m.fixed[j]) add(i, j, a, b, -v), add(j, i, a, b, -v);
        }
    }
    const double tk = tet_coefficient();
    if (has_tet_terms()) {
      assemble_tet_blocks();
      for (int t = 0; t < m.tet.nt; ++t) {
        const int* k = m.tet.tets + 4 * t;
        const double* b = blocks + kTetBlock * static_cast<std::size_t>(t);
        for (int c = 0; c < 4; ++c)
          for (int d = 0; d < 4; ++d)
            if (!m.fixed[k[c]] && !m.fixed[k[d]])
              for (int a = 0; a < 3; ++a)
                for (int e = 0; e < 3; ++e) add(k[c], k[d], a, e, tk * b[12 * (3 * c + a) + 3 * d + e]);
      }
    }
  }

  void diagonal(double* d) const {
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) d[3 * i + a] = m.fixed[i] ? 1.0 : mass_coefficient() * m.mass[i];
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
    const double tk = tet_coefficient();
    if (has_tet_terms())
      for (int t = 0; t < m.tet.nt; ++t) {
        const int* k = m.tet.tets + 4 * t;
        const double* b = blocks + kTetBlock * static_cast<std::size_t>(t);
        for (int c = 0; c < 4; ++c)
          if (!m.fixed[k[c]])
            for (int a = 0; a < 3; ++a) {
              const int r = 3 * c + a;
              d[3 * k[c] + a] += tk * b[13 * r];  // entry (r, r)
            }
      }
  }
};

double dot(const double* a, const double* b, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

struct Solve {
  int iterations = 0;
  bool converged = false;
  bool finite = true;  // the system's right-hand side and residual were finite
};

// Preconditioned conjugate gradient on A x = b (n unknowns), x holding the initial guess: apply(p, y)
// sets y = A p, precondition(r, z) sets z = M^-1 r. Polls every iteration.
template <class Apply, class Precondition>
Solve preconditioned_cg(int n, const Apply& apply, const Precondition& precondition, const double* b, double* x,
                        Workspace& w, int max_iterations, double tolerance, Poll& poll) {
  double *r = w.r.data(), *z = w.z.data(), *p = w.p.data(), *ap = w.ap.data();
  apply(x, ap);
  for (int i = 0; i < n; ++i) r[i] = b[i] - ap[i];
  const double stop = tolerance * tolerance * std::max(dot(b, b, n), 1e-300);
  precondition(r, z);
  for (int i = 0; i < n; ++i) p[i] = z[i];
  double rz = dot(r, z, n), rr = dot(r, r, n);
  const bool finite = std::isfinite(rr);  // a NaN or infinite force: no iteration would run
  int it = 0;
  for (; it < max_iterations && rr > stop; ++it) {
    poll();
    apply(p, ap);
    const double pap = dot(p, ap, n);
    if (!(pap > 0.0)) break;
    const double alpha = rz / pap;
    for (int i = 0; i < n; ++i) {
      x[i] += alpha * p[i];
      r[i] -= alpha * ap[i];
    }
    precondition(r, z);
    const double rz_new = dot(r, z, n);
    const double beta = rz_new / rz;
    rz = rz_new;
    rr = dot(r, r, n);
    for (int i = 0; i < n; ++i) p[i] = z[i] + beta * p[i];
  }
  return {it, rr <= stop, finite && std::isfinite(rr)};
}

// Jacobi-preconditioned conjugate gradient on A x = b, matrix-free; x holds the initial guess.
Solve conjugate_gradient(const SystemMatrix& A, const double* b, double* x, Workspace& w, int max_iterations,
                         double tolerance, Poll& poll) {
  const int n = 3 * A.m.nv;
  if (A.has_tet_terms()) A.assemble_tet_blocks();
  double* d = w.diagonal.data();
  A.diagonal(d);
  return preconditioned_cg(
      n, [&](const double* p, double* y) { A.apply(p, y); },
      [&](const double* r, double* z) {
        for (int i = 0; i < n; ++i) z[i] = r[i] / d[i];
      },
      b, x, w, max_iterations, tolerance, poll);
}

}  // namespace

// a state is stepped only with the model (and topology) it was sized for: the sizes of every array
// are checked too, as a C++ caller can resize them
bool detail::sized_for(const Model& model, const State& state) {
  const auto nv3 = 3 * static_cast<std::size_t>(model.n_vertices()), ns = static_cast<std::size_t>(model.n_springs());
  const Workspace& w = state.work;
  bool sized = state.topology_id == model.topology_id && state.positions.size() == nv3 &&
               state.velocities.size() == nv3 && state.external_forces.size() == nv3 &&
               w.spring_directions.size() == 3 * ns && w.spring_lengths.size() == ns;
  for (const Buffer<double>* b : w.vertex_buffers()) sized = sized && b->size() == nv3;
  return sized;
}

void detail::check_state(const Model& model, const State& state) {
  if (model.topology_id == 0)  // (no model has it: a step on a moved-from one ran on no vertices)
    throw std::invalid_argument("the model has no mesh (default-constructed or moved from): make it with make_model");
  if (!sized_for(model, state))
    throw std::invalid_argument("the state was sized for another model or topology: make a new State, or "
                                "carry it over with change_mesh, or reset it");
  if (const char* sizes = model_size_error(model))
    throw std::invalid_argument(std::string("the model's arrays were resized by hand: ") + sizes);
}

namespace {

// explicit: v += dt f / m; x += dt v
// (`beyond`: the step is beyond the stable one, where a run grows by orders of magnitude a step and
// every step is checked: 3 steps of 1e30 s had left a state at 1e191 m, unchecked)
Faults symplectic_euler(const ModelView& m, State& state, double dt, const StepOptions& o, bool beyond) {
  double *x = state.positions.data(), *v = state.velocities.data(), *f = state.work.force.data();
  Faults faults;
  int& since = state.work.steps_since_stretch_check;  // 0 on a state's first step: checked
  if (since == 0 || beyond) {
    faults.stretched = forces<true>(m, x, v, state.external_forces.data(), f, kAll, nullptr, nullptr, o.max_stretch);
  } else {
    forces(m, x, v, state.external_forces.data(), f, kAll);
  }
  since = (since + 1) % kStretchCheckInterval;
  double sum = 0.0;
  for (int i = 0; i < m.nv; ++i) {
    if (m.fixed[i]) continue;
    const double vn[3] = {v[3 * i] + dt * f[3 * i] * m.inv_mass[i], v[3 * i + 1] + dt * f[3 * i + 1] * m.inv_mass[i],
                          v[3 * i + 2] + dt * f[3 * i + 2] * m.inv_mass[i]};
    commit(x, v, i, vn, dt, sum);
  }
  faults.not_finite = !std::isfinite(sum);
  return faults;
}

// elastic forces explicit, damping implicit: (M + dt C) v' = M v + dt f_elastic(x), solved into the
// workspace and committed only once solved (an interrupted solve leaves the state as it was)
Faults implicit_damping(const ModelView& m, State& state, double dt, const StepOptions& o, Poll& poll, StepInfo& info) {
  Workspace& w = state.work;
  double *x = state.positions.data(), *v = state.velocities.data(), *f = w.force.data(), *b = w.rhs.data(),
         *vs = w.solution.data();
  Faults faults;
  faults.stretched = forces<true>(m, x, v, state.external_forces.data(), f, kElastic, w.spring_directions.data(),
                                  w.spring_lengths.data(), o.max_stretch);
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) b[3 * i + a] = m.fixed[i] ? 0.0 : m.mass[i] * v[3 * i + a] + dt * f[3 * i + a];
  std::copy(v, v + 3 * m.nv, vs);
  // (the tets' terms are in its matrix only through their damping, kelvin_voigt's)
  const SystemMatrix A =
      SystemMatrix{m, w.spring_directions.data(), w.spring_lengths.data(), 1.0, dt, 0.0, x}.with_tet_blocks(w);
  const Solve solve = conjugate_gradient(A, b, vs, w, o.max_cg_iterations, o.cg_tolerance, poll);
  info.cg_iterations = solve.iterations;
  info.converged = solve.converged;
  faults.not_finite = !solve.finite;
  double sum = 0.0;
  for (int i = 0; i < m.nv; ++i)
    if (!m.fixed[i]) commit(x, v, i, vs + 3 * i, dt, sum);
  faults.not_finite = faults.not_finite || !std::isfinite(sum);
  return faults;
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

// backward Euler: Newton on v' with A = M + dt C + dt^2 K, backtracking on |g|; the state changes
// only in the final commit
Faults implicit_euler(const ModelView& m, State& state, double dt, const StepOptions& o, Poll& poll, StepInfo& info) {
  Workspace& w = state.work;
  const int n = 3 * m.nv;
  double *v = w.velocity_iterate.data(), *trial = w.trial_velocities.data(), *g = w.rhs.data(),
         *delta = w.solution.data();
  std::copy(state.velocities.data(), state.velocities.data() + n, v);
  double residual = euler_residual(m, state, dt, v, g);
  const bool finite = std::isfinite(residual);  // a NaN or infinite force: Newton would not iterate
  // converged relative to the first residual, or to the impulse of the weights over the step when the
  // body is (nearly) at rest and the first residual is round-off
  // and below the round-off that M (v - v0) leaves (a rigid motion without gravity: the first residual is
  // that round-off, and no Newton step lowers it), |M v| summed in the same pass
  double weights = 0.0, momentum = 0.0;
  for (int i = 0; i < m.nv; ++i) {
    const double m2 = m.mass[i] * m.mass[i];
    weights += m2 * (m.g[0] * m.g[0] + m.g[1] * m.g[1] + m.g[2] * m.g[2]);
    momentum += m2 * (v[3 * i] * v[3 * i] + v[3 * i + 1] * v[3 * i + 1] + v[3 * i + 2] * v[3 * i + 2]);
  }
  const double scale = std::max(residual, dt * std::sqrt(weights)) + 1e-300;
  const double roundoff = 1e3 * std::numeric_limits<double>::epsilon() * std::sqrt(momentum);
  const double stop = std::max(o.newton_tolerance * scale, roundoff);
  const SystemMatrix A =
      SystemMatrix{m, w.spring_directions.data(), w.spring_lengths.data(), 1.0, dt, dt * dt, w.trial_positions.data()}
          .with_tet_blocks(w);
  for (int it = 0; it < o.max_newton_iterations && residual > stop; ++it) {
    // solve A delta = -g at the current iterate (directions were stored by the residual)
    for (int i = 0; i < n; ++i) {
      g[i] = -g[i];
      delta[i] = 0.0;
    }
    info.cg_iterations += conjugate_gradient(A, g, delta, w, o.max_cg_iterations, o.cg_tolerance, poll).iterations;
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
  info.converged = residual <= stop;
  // the lengths of the last residual: those of the new positions
  Faults faults;
  const double* lengths = w.spring_lengths.data();
  for (int s = 0; s < m.ns; ++s) faults.stretched |= lengths[s] > o.max_stretch * m.l0[s];
  double *x = state.positions.data(), *v0 = state.velocities.data();
  double sum = 0.0;
  for (int i = 0; i < m.nv; ++i)
    if (!m.fixed[i]) commit(x, v0, i, v + 3 * i, dt, sum);
  faults.not_finite = !finite || !std::isfinite(sum);
  return faults;
}

// the error of a step whose check failed (the cold path: builds the message)
[[noreturn, gnu::cold]] void diverged(const Model& model, const State& state, const Faults& faults, double dt,
                                      const StepOptions& o) {
  const int nv = model.n_vertices();
  const double* x = state.positions.data();
  const double* u = state.velocities.data();
  // the first free vertex with a value that is not finite, else the first end of the most stretched spring
  int v = -1;
  for (int i = 0; i < nv && v < 0 && faults.not_finite; ++i)
    if (!model.fixed[i])
      for (int a = 0; a < 3; ++a)
        if (!std::isfinite(x[3 * i + a]) || !std::isfinite(u[3 * i + a])) v = i;
  const bool value_not_finite = v >= 0;
  int other = -1;
  double stretch = 0.0;
  if (v < 0)
    for (int s = 0; s < model.n_springs(); ++s) {
      const int i = model.springs[2 * s], j = model.springs[2 * s + 1];
      const double l = std::sqrt((x[3 * i] - x[3 * j]) * (x[3 * i] - x[3 * j]) + (x[3 * i + 1] - x[3 * j + 1]) * (x[3 * i + 1] - x[3 * j + 1]) +
                                 (x[3 * i + 2] - x[3 * j + 2]) * (x[3 * i + 2] - x[3 * j + 2]));
      if (l / model.rest_lengths[s] > stretch) stretch = l / model.rest_lengths[s], v = i, other = j;
    }
  if (faults.not_finite && !value_not_finite && !(stretch > o.max_stretch) && o.integrator != Integrator::symplectic_euler) {
    // an implicit solve whose values were not finite commits none: the cause is in its inputs (an
    // external force that is not finite or overflows it); no spring is to blame (the message named
    // the most stretched one, 1 times its rest length, at a fixed vertex)
    const double* f = state.external_forces.data();
    int largest = -1;
    double most = 0.0;
    for (int i = 0; i < nv && std::isfinite(most); ++i)  // (the first that is not finite, else the largest)
      for (int a = 0; a < 3 && !model.fixed[i]; ++a) {
        const double size = std::abs(f[3 * i + a]);
        if (!std::isfinite(size)) {
          most = std::numeric_limits<double>::infinity(), largest = i;
          break;
        }
        if (size > most) most = size, largest = i;
      }
    std::ostringstream s;
    s << "the step to t = " << state.time << " s diverged: the " << name(o.integrator) << " solve's values were not finite";
    if (largest >= 0)
      s << "; the largest external force is at vertex " << largest << ": (" << f[3 * largest] << ", " << f[3 * largest + 1]
        << ", " << f[3 * largest + 2] << ") N";
    s << "; dt = " << dt << " s; the state holds the failed step's values";
    throw DivergenceError(s.str(), largest, state.time);
  }
  if (v < 0) {  // a sum that overflowed without a spring to show for it: say so plainly
    throw DivergenceError("the step to t = " + std::to_string(state.time) + " s diverged: positions beyond the range of double",
                          -1, state.time);
  }
  std::ostringstream s;
  s << "the step to t = " << state.time << " s diverged at vertex " << v << ": position (" << x[3 * v] << ", "
    << x[3 * v + 1] << ", " << x[3 * v + 2] << ") m, velocity (" << u[3 * v] << ", " << u[3 * v + 1] << ", "
    << u[3 * v + 2] << ") m/s";
  if (other >= 0)
    s << ", its spring to vertex " << other << " " << stretch << " times its rest length (max_stretch " << o.max_stretch << ")";
  else
    s << " (not finite)";
  s << "; ";
  const double stable = detail::stable_dt_unlocked(model, o.integrator);
  if (dt > stable && o.integrator != Integrator::implicit_euler)
    s << "dt = " << dt << " s is " << dt / stable << " times the stable step " << stable << " s";
  else
    s << "dt = " << dt << " s (the stable step is " << stable << " s)";
  s << "; the state holds the failed step's values";
  throw DivergenceError(s.str(), v, state.time);
}

// sum of k (l - l0)^2 / 2 over the springs and s e^2 / 2 over the tets' own terms [J]
double elastic_energy(const ModelView& m, const double* x) {
  double e = 0.0;
  for (int s = 0; s < m.ns; ++s) e += detail::spring_energy(x, m.spring[2 * s], m.spring[2 * s + 1], m.l0[s], m.k[s]);
  if (m.tet.any())
    for (int t = 0; t < m.tet.nt; ++t) e += detail::tet_energy(m.tet, t, x);
  return e;
}

// elastic energy minus the work of gravity and the external forces [J]
double potential_energy(const ModelView& m, const double* x, const double* fext) {
  double e = elastic_energy(m, x);
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a) e -= (m.mass[i] * m.g[a] + (m.fixed[i] ? 0.0 : fext[3 * i + a])) * x[3 * i + a];  // (a fixed vertex's force acts on nothing)
  return e;
}

}  // namespace

Integrator integrator_from_name(std::string_view n) { return detail::from_name(n, kIntegrators, "integrator"); }
const char* name(Integrator integrator) { return detail::name_of(integrator, kIntegrators); }

double detail::stable_dt_unlocked(const Model& model, Integrator integrator) {
  switch (integrator) {
    case Integrator::symplectic_euler: return model.dt_damped;
    case Integrator::implicit_damping: return model.dt_undamped;
    case Integrator::implicit_euler: return 1e-3;
  }
  detail::check_named(integrator, kIntegrators, "integrator");  // (throws: a value cast from a bad int)
  return model.dt_damped;
}

double detail::step_size_unlocked(const Model& model, const StepOptions& options) {
  const double dt = options.dt ? *options.dt : stable_dt_unlocked(model, options.integrator);
  if (!(std::isfinite(dt) && dt > 0.0))  // the message is built only on this error path
    throw std::invalid_argument("time step dt must be finite and positive, got " + std::to_string(dt) + " s");
  return dt;
}

double stable_dt(const Model& model, Integrator integrator) {
  std::shared_lock guard(model.lock);
  return detail::stable_dt_unlocked(model, integrator);
}

double step_size(const Model& model, const StepOptions& options) {
  std::shared_lock guard(model.lock);
  return detail::step_size_unlocked(model, options);
}

StepInfo step(const Model& model, State& state, const StepOptions& options) {
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  return detail::step_unlocked(model, state, options);
}

StepInfo detail::step_unlocked(const Model& model, State& state, const StepOptions& options) {
  detail::check_state(model, state);
  if (!std::isfinite(state.time)) throw std::invalid_argument("the state's time is not finite");
  // the messages are built only on the error paths
  if (!(options.max_stretch > 1.0))
    throw std::invalid_argument("max_stretch must be above 1, got " + std::to_string(options.max_stretch));
  if (options.integrator != Integrator::symplectic_euler &&
      (options.max_cg_iterations < 1 || !(options.cg_tolerance > 0.0 && std::isfinite(options.cg_tolerance))))
    throw std::invalid_argument("max_cg_iterations must be >= 1 and cg_tolerance finite and positive");
  if (options.integrator == Integrator::implicit_euler &&
      (options.max_newton_iterations < 1 ||
       !(options.newton_tolerance > 0.0 && std::isfinite(options.newton_tolerance))))
    throw std::invalid_argument("max_newton_iterations must be >= 1 and newton_tolerance finite and positive");
  StepInfo info;
  info.dt = detail::step_size_unlocked(model, options);
  // the time must advance by the step, to 1e-3 of it (at 1e12 s a step of 1e-5 s left it where it was
  // while the body moved)
  if (const double advance = (state.time + info.dt) - state.time; !(std::abs(advance - info.dt) <= 1e-3 * info.dt))
    [[unlikely]] {
    std::ostringstream s;
    s << "the state's time (" << state.time << " s) is too large to advance by the step (" << info.dt
      << " s): it would advance by " << advance << " s; set it nearer 0";
    throw std::invalid_argument(s.str());
  }
  // a fixed vertex is held at rest: a velocity a caller gave it is dropped (it drove the free vertices
  // through the damping under two integrators of three, and counted as kinetic energy)
  // (the mask read 8 bytes at a time, not a byte and a branch per vertex: most words hold no fixed
  // vertex)
  {
    const std::uint8_t* fixed = model.fixed.data();
    double* v = state.velocities.data();
    const std::size_t n = model.fixed.size();
    for (std::size_t i = 0; i < n; i += 8) {
      std::uint64_t word = 0;
      std::memcpy(&word, fixed + i, std::min<std::size_t>(8, n - i));
      if (word == 0) [[likely]] continue;
      for (std::size_t k = i, end = std::min(i + 8, n); k < end; ++k)
        if (fixed[k]) v[3 * k] = v[3 * k + 1] = v[3 * k + 2] = 0.0;
    }
  }
  const ModelView m(model);
  Poll poll(options.interrupted);
  Faults faults;
  switch (options.integrator) {
    case Integrator::symplectic_euler:
      faults = symplectic_euler(m, state, info.dt, options, info.dt > 1.5 * model.dt_damped);
      break;
    case Integrator::implicit_damping: faults = implicit_damping(m, state, info.dt, options, poll, info); break;
    case Integrator::implicit_euler: faults = implicit_euler(m, state, info.dt, options, poll, info); break;
    default: detail::check_named(options.integrator, kIntegrators, "integrator");  // (it ran no step, silently)
  }
  state.time += info.dt;
  if (faults.any()) [[unlikely]]
    diverged(model, state, faults, info.dt, options);
  return info;
}

Energy energy(const Model& model, const State& state) {
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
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
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
  const ModelView m(model);
  if (std::none_of(model.fixed.begin(), model.fixed.end(), [](std::uint8_t f) { return f != 0; }))
    throw std::invalid_argument("solve_static needs fixed vertices: without them the equilibrium is not unique");
  if (o.max_iterations < 0 || o.max_cg_iterations < 1 || !(o.tolerance >= 0.0 && std::isfinite(o.tolerance)) ||
      !(o.cg_tolerance > 0.0 && std::isfinite(o.cg_tolerance)))
    throw std::invalid_argument("solve_static: max_iterations must be >= 0, max_cg_iterations >= 1, tolerance >= 0 "
                                "and cg_tolerance > 0, both finite");
  Workspace& w = state.work;
  ++state.position_writes;  // (an interaction's surface tree is refitted at its next call)
  const int n = 3 * m.nv;
  double *x = state.positions.data(), *f = w.force.data(), *delta = w.solution.data(), *trial = w.trial_positions.data();
  const double* fext = state.external_forces.data();

  // a state that is not finite has no equilibrium to go to: say where, change nothing
  for (int i = 0; i < m.nv; ++i)
    for (int a = 0; a < 3; ++a)
      if (!std::isfinite(x[3 * i + a]) || (!m.fixed[i] && !std::isfinite(fext[3 * i + a]))) {  // (a fixed vertex's force acts on nothing, as in step)
        std::ostringstream s;
        s << "solve_static: vertex " << i << " has a non-finite " << (std::isfinite(x[3 * i + a]) ? "external force" : "position")
          << " (position (" << x[3 * i] << ", " << x[3 * i + 1] << ", " << x[3 * i + 2] << ") m) before the solve";
        throw DivergenceError(s.str(), i, state.time);
      }
  std::fill(state.velocities.begin(), state.velocities.end(), 0.0);
  Poll poll(o.interrupted);

  // force scale: the largest vertex weight (or applied force)
  double scale = 0.0;
  const double gn = std::sqrt(m.g[0] * m.g[0] + m.g[1] * m.g[1] + m.g[2] * m.g[2]);
  for (int i = 0; i < m.nv; ++i) scale = std::max(scale, m.mass[i] * gn);
  for (int i = 0; i < n; ++i)
    if (!m.fixed[i / 3]) scale = std::max(scale, std::abs(fext[i]));  // (a fixed vertex's loosened the tolerance)
  if (scale == 0.0) scale = 1.0;

  const double* zero_v = w.velocity_iterate.data();
  std::fill(w.velocity_iterate.begin(), w.velocity_iterate.end(), 0.0);
  const SystemMatrix K = SystemMatrix{m, w.spring_directions.data(), w.spring_lengths.data(), 0.0, 0.0, 1.0, x}.with_tet_blocks(w);
  StaticInfo info;
  // Newton directions by CG on the assembled matrix, preconditioned with its
  // incomplete Cholesky factorisation (Eigen's, its pattern analysed once), Jacobi where that fails:
  // the tets' terms (isotropic_fit's feature springs, the volume term) condition the matrix too
  // badly for Jacobi (the organ scenario's 3,756-vertex isotropic_fit model: 82 s of set-up before,
  // 8.4 s now).
  std::vector<Eigen::Triplet<double>> triplets;
  Eigen::SparseMatrix<double> matrix(n, n);
  Eigen::IncompleteCholesky<double, Eigen::Lower> cholesky;
  bool analysed = false;
  using Vector = Eigen::Map<Eigen::VectorXd>;
  using ConstVector = Eigen::Map<const Eigen::VectorXd>;
  const auto preconditioned = [&]() {
    K.lower_triplets(triplets);
    matrix.setFromTriplets(triplets.begin(), triplets.end());
    if (!analysed) cholesky.analyzePattern(matrix), analysed = true;
    cholesky.factorize(matrix);
    if (cholesky.info() != Eigen::Success) return false;
    std::fill(delta, delta + n, 0.0);
    const Solve solve = preconditioned_cg(
        n,
        [&](const double* p, double* y) {
          Vector(y, n).noalias() = matrix.selfadjointView<Eigen::Lower>() * ConstVector(p, n);
        },
        [&](const double* r, double* z) { Vector(z, n) = cholesky.solve(ConstVector(r, n)); }, f, delta, w,
        o.max_cg_iterations, o.cg_tolerance, poll);
    return solve.finite && ConstVector(delta, n).allFinite();
  };
  auto free_residual = [&] {  // the largest free force; NaN if any is
    double r = 0.0;
    for (int i = 0; i < m.nv; ++i)
      if (!m.fixed[i])
        for (int a = 0; a < 3; ++a)
          if (!(std::abs(f[3 * i + a]) <= r)) r = std::abs(f[3 * i + a]);
    return r;
  };
  forces(m, x, zero_v, fext, f, kElastic, w.spring_directions.data(), w.spring_lengths.data());
  info.residual = free_residual();
  double pe = potential_energy(m, x, fext);
  for (; info.iterations < o.max_iterations && info.residual > o.tolerance * scale; ++info.iterations) {
    poll();
    // Newton direction: K delta = f on the free vertices
    for (int i = 0; i < m.nv; ++i)
      for (int a = 0; a < 3; ++a) f[3 * i + a] = m.fixed[i] ? 0.0 : f[3 * i + a];
    if (!preconditioned()) {
      std::fill(delta, delta + n, 0.0);
      conjugate_gradient(K, f, delta, w, o.max_cg_iterations, o.cg_tolerance, poll);
    }
    // backtracking on the potential energy (a non-finite trial has a non-finite energy and is never
    // taken); near the solution energy differences drown in round-off: accept within a few ulps of |pe|
    double s = 1.0;
    bool accepted = false;
    for (int ls = 0; ls < 30 && !accepted; ++ls, s *= 0.5) {
      for (int i = 0; i < n; ++i) trial[i] = x[i] + s * delta[i];
      const double pe_trial = potential_energy(m, trial, fext);
      accepted = pe_trial <= pe + 1e-14 * std::abs(pe);
      if (accepted) pe = pe_trial;
    }
    if (!accepted) break;  // no descent left: the last iterate stands, and says whether it converged
    std::copy(trial, trial + n, x);
    forces(m, x, zero_v, fext, f, kElastic, w.spring_directions.data(), w.spring_lengths.data());
    info.residual = free_residual();
  }
  info.converged = info.residual <= o.tolerance * scale;
  return info;
}

}  // namespace viscera
