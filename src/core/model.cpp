// SPDX-License-Identifier: GPL-3.0-or-later
// Parameter rules (eqs. 1-3) and the construction of a model from a rest mesh.

#include <algorithm>
#include <array>
#include <map>
#include <atomic>
#include <cmath>
#include <shared_mutex>
#include <sstream>
#include <limits>
#include <stdexcept>
#include <string>

#include "adjacency.hpp"
#include "names.hpp"
#include "parameters.hpp"
#include "stepping.hpp"
#include "tet_terms.hpp"
#include "viscera/step.hpp"

namespace viscera {

namespace {

constexpr detail::NameTable<StiffnessRule, 5> kStiffness{{
    {"constant", StiffnessRule::constant},
    {"inverse_length", StiffnessRule::inverse_length},
    {"van_gelder", StiffnessRule::van_gelder},
    {"isotropic_fit", StiffnessRule::isotropic_fit},
    {"isotropic_fibres", StiffnessRule::isotropic_fibres},
}};
constexpr detail::NameTable<DampingRule, 6> kDamping{{
    {"none", DampingRule::none},
    {"constant", DampingRule::constant},
    {"critical", DampingRule::critical},
    {"paloc", DampingRule::paloc},
    {"paloc_literal", DampingRule::paloc_literal},
    {"kelvin_voigt", DampingRule::kelvin_voigt},
}};

void require_positive(double value, const char* what) {
  if (!(std::isfinite(value) && value > 0.0)) {
    std::ostringstream s;
    s << what << " must be finite and positive, got " << value;
    throw std::invalid_argument(s.str());
  }
}

}  // namespace

StiffnessRule stiffness_rule_from_name(std::string_view n) { return detail::from_name(n, kStiffness, "stiffness rule"); }
DampingRule damping_rule_from_name(std::string_view n) { return detail::from_name(n, kDamping, "damping rule"); }
const char* name(StiffnessRule rule) { return detail::name_of(rule, kStiffness); }
const char* name(DampingRule rule) { return detail::name_of(rule, kDamping); }

namespace detail {

void check_options(const ModelOptions& o) {
  detail::check_named(o.stiffness, kStiffness, "stiffness rule");  // (values cast from a bad int were taken silently)
  detail::check_named(o.damping, kDamping, "damping rule");
  require_positive(o.material.density, "density D [kg/m^3]");
  require_positive(o.material.young, "Young's modulus E [Pa]");
  for (int a = 0; a < 3; ++a)
    if (!std::isfinite(o.gravity[a])) throw std::invalid_argument("gravity must be finite");
  if (o.stiffness == StiffnessRule::constant)
    require_positive(o.constant_stiffness, "constant_stiffness [N/m] (needed by the constant stiffness rule)");
  if (o.stiffness == StiffnessRule::inverse_length)
    require_positive(o.inverse_length_coefficient,
                     "inverse_length_coefficient [N] (needed by the inverse_length stiffness rule)");
  if (o.damping == DampingRule::constant)
    require_positive(o.constant_damping, "constant_damping [N s/m] (needed by the constant damping rule)");
  if (o.damping == DampingRule::paloc) require_positive(o.reference_length, "reference_length l_ref [m]");
  const double nu = o.material.poisson;
  if (!(nu >= 0.25 && nu <= 0.495)) {
    std::ostringstream s;
    s << "Poisson ratio nu must lie in [0.25, 0.495] (springs make 1/4, a volume term adds to it), got " << nu;
    throw std::invalid_argument(s.str());
  }
  if (nu != 0.25 && (o.stiffness == StiffnessRule::constant || o.stiffness == StiffnessRule::inverse_length)) {
    std::ostringstream s;
    s << "the " << name(o.stiffness) << " stiffness rule takes no Poisson ratio other than 0.25 (got " << nu
      << "): use van_gelder, isotropic_fit or isotropic_fibres";
    throw std::invalid_argument(s.str());
  }
  if (o.damping == DampingRule::kelvin_voigt) require_positive(o.retardation_time, "retardation_time beta [s]");
  if (!(std::isfinite(o.mass_damping) && o.mass_damping >= 0.0 && o.mass_damping <= 1e6)) {
    std::ostringstream s;
    s << "mass_damping alpha must be finite and in [0, 1e6] 1/s, got " << o.mass_damping;
    throw std::invalid_argument(s.str());
  }
  if (o.stiffness == StiffnessRule::isotropic_fibres &&
      (o.damping == DampingRule::critical || o.damping == DampingRule::paloc || o.damping == DampingRule::paloc_literal)) {
    std::ostringstream s;
    s << "the " << name(o.damping) << " damping rule damps springs by their stiffness, and isotropic_fibres has "
      << "none on the edges (its fibres are in the tets): it would leave the body undamped; use kelvin_voigt, or "
      << "none with mass_damping";
    throw std::invalid_argument(s.str());
  }
}

// the springs' share of the stiffness: mu / mu(nu = 1/4) = 1.25 / (1 + nu)
double shear_fraction(const ModelOptions& o) { return 1.25 / (1.0 + o.material.poisson); }

double spring_stiffness(const ModelOptions& o, double l, double incident_volume, double fitted) {
  switch (o.stiffness) {
    case StiffnessRule::constant: return o.constant_stiffness;
    case StiffnessRule::inverse_length: return o.inverse_length_coefficient / l;
    case StiffnessRule::van_gelder: return shear_fraction(o) * o.material.young * incident_volume / (l * l);  // eq. 2
    case StiffnessRule::isotropic_fit:
    case StiffnessRule::isotropic_fibres: return fitted;  // (0: no tet gives its edges a share)
  }
  return 0.0;
}

double volume_modulus(const ModelOptions& o) {
  const double e = o.material.young, nu = o.material.poisson;
  if (nu == 0.25) return 0.0;
  const double lambda = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), mu = e / (2.0 * (1.0 + nu));
  return std::max(0.0, lambda - mu);
}

TetFit tet_springs(const ModelOptions& o, const Eigen::Matrix<double, 4, 3>& x) {
  const double mu = o.material.young / (2.0 * (1.0 + o.material.poisson));
  return o.stiffness == StiffnessRule::isotropic_fibres ? fibre_tet(x, mu) : fit_tet(x, mu);
}

double spring_damping(const ModelOptions& o, double k, double m, double l) {
  switch (o.damping) {
    case DampingRule::none: return 0.0;
    case DampingRule::constant: return o.constant_damping;
    case DampingRule::critical: return 2.0 * std::sqrt(k * m);
    case DampingRule::paloc: return 2.0 * std::sqrt(k * m) * o.reference_length / l;
    case DampingRule::paloc_literal: return 2.0 * std::sqrt(k * m) / l;
    case DampingRule::kelvin_voigt: return o.retardation_time * k;
  }
  return 0.0;
}

Parameters compute_parameters(const TetMesh& mesh, const ModelOptions& o) {
  Parameters p;
  p.tet_volumes = tet_volumes(mesh);
  const Eigen::Index nv = mesh.vertices.rows(), nt = mesh.tets.rows();

  // mass, eq. 1, from the summed volume of the tets around each vertex
  Eigen::VectorXd around = Eigen::VectorXd::Zero(nv);
  for (Eigen::Index t = 0; t < nt; ++t)
    for (int a = 0; a < 4; ++a) around[mesh.tets(t, a)] += p.tet_volumes[t];
  p.masses.resize(nv);
  for (Eigen::Index v = 0; v < nv; ++v) p.masses[v] = vertex_mass(o, around[v]);

  // springs: unique edges, each with the summed volume of the tets sharing it
  const std::vector<EdgeVolume> edges = edges_with_volumes(mesh, vertex_tets(mesh), p.tet_volumes);
  const auto ns = static_cast<Eigen::Index>(edges.size());
  p.volume_modulus = volume_modulus(o);

  // isotropic_fit: every tet's springs, and the sum of the tets' shares on each edge (edges are sorted)
  // (isotropic_fibres: every tet's fibres, and no shares)
  Eigen::VectorXd fitted = Eigen::VectorXd::Zero(ns);
  const bool springs = has_tet_springs(o), fibres = has_tet_fibres(o);
  if (springs || fibres) {
    p.tet_edge_stiffness.resize(springs ? 6 * nt : 0);
    p.feature_stiffness.resize(springs ? kFeatureSprings * nt : 0);
    p.feature_lengths.resize(springs ? kFeatureSprings * nt : 0);
    p.fibre_stiffness.resize(fibres ? kFibres * nt : 0);
    p.rest_frames.resize(9 * nt);
    p.fit_residuals.resize(nt);
    for (Eigen::Index t = 0; t < nt; ++t) {
      Eigen::Matrix<double, 4, 3> x;
      for (int a = 0; a < 4; ++a) x.row(a) = mesh.vertices.row(mesh.tets(t, a));
      const TetFit fit = tet_springs(o, x);
      p.fit_residuals[t] = fit.residual;
      const std::array<double, 9> frame = rest_frame(x);
      for (int c = 0; c < 9; ++c) p.rest_frames[9 * t + c] = frame[static_cast<std::size_t>(c)];
      if (fibres) {
        for (int b = 0; b < kFibres; ++b) p.fibre_stiffness[kFibres * t + b] = fit.fibres[static_cast<std::size_t>(b)];
        continue;
      }
      for (int e = 0; e < 6; ++e) {
        p.tet_edge_stiffness[6 * t + e] = fit.edges[static_cast<std::size_t>(e)];
        const int i = std::min(mesh.tets(t, kTetEdges[e][0]), mesh.tets(t, kTetEdges[e][1]));
        const int j = std::max(mesh.tets(t, kTetEdges[e][0]), mesh.tets(t, kTetEdges[e][1]));
        const auto at = std::lower_bound(edges.begin(), edges.end(), std::pair(i, j),
                                         [](const EdgeVolume& a, std::pair<int, int> b) { return std::pair(a.i, a.j) < b; });
        fitted[at - edges.begin()] += fit.edges[static_cast<std::size_t>(e)];
      }
      for (int f = 0; f < kFeatureSprings; ++f) {
        p.feature_stiffness[kFeatureSprings * t + f] = fit.features[static_cast<std::size_t>(f)];
        p.feature_lengths[kFeatureSprings * t + f] = feature_length(x, f);
      }
    }
  }
  p.springs.resize(ns, 2);
  p.rest_lengths.resize(ns);
  p.stiffness.resize(ns);
  p.damping.resize(ns);
  for (Eigen::Index s = 0; s < ns; ++s) {
    const auto& e = edges[static_cast<std::size_t>(s)];
    p.springs.row(s) << e.i, e.j;
    const double l = (mesh.vertices.row(e.i) - mesh.vertices.row(e.j)).norm();
    p.rest_lengths[s] = l;
    p.stiffness[s] = spring_stiffness(o, l, e.volume, fitted[s]);
    p.damping[s] = spring_damping(o, p.stiffness[s], p.masses[e.i] + p.masses[e.j], l);
  }
  return p;
}

namespace {
// the packed index of corners c <= d (row-major upper triangle)
constexpr int kPacked[4][4] = {{0, 1, 2, 3}, {1, 4, 5, 6}, {2, 5, 7, 8}, {3, 6, 8, 9}};
}  // namespace

void tet_row_weights(const Model& model, int t, double w[kRowWeights]) {
  tet_row_weights(tet_terms_view(model), t, model.rest_positions.data(), w);
}

void tet_row_weights(const TetTermsView& view, int t, const double* rest, double w[kRowWeights]) {
  for (int i = 0; i < kRowWeights; ++i) w[i] = 0.0;
  if (!view.any()) return;
  // a term s e^2 / 2 has the Hessian blocks s g_c g_d^T at rest, of norm s |g_c| |g_d|
  const auto add = [&](double s, double, const auto& g) {
    double norm[4];
    for (int c = 0; c < 4; ++c) norm[c] = std::sqrt(g[c][0] * g[c][0] + g[c][1] * g[c][1] + g[c][2] * g[c][2]);
    for (int c = 0; c < 4; ++c)
      for (int d = c; d < 4; ++d) w[kPacked[c][d]] += s * norm[c] * norm[d];
  };
  for_each_tet_term(view, t, rest, add);
  if (view.barrier_modulus > 0.0) {
    // the inversion barrier is 0 at rest, but its stiffness rises to K / V0 along grad V as a tet
    // inverts (tet_terms_view.hpp): counted at that bound, so that the step stays stable where tets
    // are turned inside out (a flat tet's, K |grad V|^2 / V0, is large)
    const int* k = view.tets + 4 * t;
    double p[4][3], gv[4][3];
    for (int c = 0; c < 4; ++c)
      for (int a = 0; a < 3; ++a) p[c][a] = rest[3 * k[c] + a];
    volume_gradient(p, gv);
    add(view.barrier_modulus / view.rest_volumes[t], 0.0, gv);
  }
}

void tet_rows(const double w[kRowWeights], const double r[4], double rows[4]) {
  for (int c = 0; c < 4; ++c) {
    double sum = 0.0;
    for (int d = 0; d < 4; ++d)
      if (r[d] != 0.0) sum += w[kPacked[c][d]] * r[d];  // (a fixed corner adds nothing, not 0 x an overflow)
    rows[c] = r[c] != 0.0 ? r[c] * sum : 0.0;
  }
}

void stable_steps(double w2, double g, double& dt_undamped, double& dt_damped) {
  // (no stiffness: 1 ms; a bound that is not a number stays one, and make_model refuses it)
  const double none = std::isnan(w2) || std::isnan(g) ? w2 + g : 1e-3;
  dt_undamped = w2 > 0.0 ? 0.9 * 2.0 / std::sqrt(w2) : none;
  // (sqrt(g^2 + 4 w2) - g) / w2, written without the cancellation that loses digits when g^2 >> w2
  // (hypot where g^2 overflows, for a tiny mass; the plain sum elsewhere, bit for bit as before)
  const double root = std::isfinite(g * g + 4.0 * w2) ? std::sqrt(g * g + 4.0 * w2) : std::hypot(g, 2.0 * std::sqrt(w2));
  dt_damped = w2 > 0.0 ? 0.9 * 4.0 / (root + g) : none;
}

void spectral_rows(const Model& model, std::vector<double>& kb, std::vector<double>& cb) {
  const int nv = model.n_vertices();
  kb.assign(static_cast<std::size_t>(nv), 0.0);
  cb.assign(static_cast<std::size_t>(nv), 0.0);
  const double* m = model.masses.data();
  const std::uint8_t* fixed = model.fixed.data();
  // row i of M^-1/2 A M^-1/2: diagonal block norm <= sum a/m_i, off-diagonal blocks a/sqrt(m_i m_j)
  for (int s = 0; s < model.n_springs(); ++s) {
    const int i = model.springs[2 * s], j = model.springs[2 * s + 1];
    const double k = model.stiffness[s], c = model.damping[s];
    const double product = m[i] * m[j];  // (it underflows for tiny masses: then the roots' product)
    const double off = fixed[i] || fixed[j]                                 ? 0.0
                       : product >= std::numeric_limits<double>::min() ? 1.0 / std::sqrt(product)
                                                                        : 1.0 / (std::sqrt(m[i]) * std::sqrt(m[j]));
    kb[i] += k * (1.0 / m[i] + off);
    kb[j] += k * (1.0 / m[j] + off);
    cb[i] += c * (1.0 / m[i] + off);
    cb[j] += c * (1.0 / m[j] + off);
  }
  // the tets' own terms, each tet once
  const TetTermsView view = tet_terms_view(model);
  if (view.any()) {
    double w[kRowWeights], r[4], rows[4];
    for (int t = 0; t < model.n_tets(); ++t) {
      const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
      tet_row_weights(model, t, w);
      for (int c = 0; c < 4; ++c) r[c] = fixed[k[c]] ? 0.0 : 1.0 / std::sqrt(m[k[c]]);
      tet_rows(w, r, rows);
      for (int c = 0; c < 4; ++c) {
        kb[static_cast<std::size_t>(k[c])] += rows[c];
        cb[static_cast<std::size_t>(k[c])] += view.retardation * rows[c];
      }
    }
  }
  for (int v = 0; v < nv; ++v)
    if (fixed[v]) kb[static_cast<std::size_t>(v)] = cb[static_cast<std::size_t>(v)] = 0.0;
}

void spectral_bounds(const Model& model, double& w2, double& g) {
  std::vector<double> kb, cb;
  spectral_rows(model, kb, cb);
  w2 = kb.empty() ? 0.0 : *std::max_element(kb.begin(), kb.end());
  g = cb.empty() ? 0.0 : *std::max_element(cb.begin(), cb.end());
  g += mass_damping_row(model);
}

void check_parameters(const Parameters& p, const ModelOptions& o) {
  auto fail = [](const char* what, Eigen::Index i, double value, const char* unit) {
    std::ostringstream s;
    s << what << " " << i << " comes out as " << value << " " << unit
      << ": the mesh or the material is beyond the range of double";
    throw std::invalid_argument(s.str());
  };
  for (Eigen::Index v = 0; v < p.masses.size(); ++v)
    if (!(std::isfinite(p.masses[v]) && p.masses[v] > 0.0)) fail("the mass of vertex", v, p.masses[v], "kg");
  for (Eigen::Index s = 0; s < p.stiffness.size(); ++s) {
    if (!(std::isfinite(p.rest_lengths[s]) && p.rest_lengths[s] > 0.0)) fail("the rest length of spring", s, p.rest_lengths[s], "m");
    // (a fitted spring may be 0: its tets' feature springs carry what it would)
    if (!(std::isfinite(p.stiffness[s]) && (p.stiffness[s] > 0.0 || ((has_tet_springs(o) || has_tet_fibres(o)) && p.stiffness[s] == 0.0))))
      fail("the stiffness of spring", s, p.stiffness[s], "N/m");
    if (!(std::isfinite(p.damping[s]) && p.damping[s] >= 0.0)) fail("the damping of spring", s, p.damping[s], "N s/m");
  }
}

Model build(const ModelOptions& options, const TetMesh& mesh, const std::vector<std::uint8_t>& fixed) {
  const Parameters p = compute_parameters(mesh, options);
  check_parameters(p, options);
  const auto nv = static_cast<std::size_t>(mesh.vertices.rows());
  auto buffer = [](const auto& eigen) {
    using T = std::decay_t<decltype(eigen(0))>;
    return Buffer<T>(std::vector<T>(eigen.data(), eigen.data() + eigen.size()));
  };
  Model model;
  model.options = options;
  model.rest_positions = buffer(mesh.vertices);
  model.tets = buffer(mesh.tets);
  model.tet_volumes = buffer(p.tet_volumes);
  model.masses = buffer(p.masses);
  model.fixed = Buffer<std::uint8_t>(fixed);
  std::vector<double> inverse(nv);
  for (std::size_t v = 0; v < nv; ++v) {
    inverse[v] = fixed[v] ? 0.0 : 1.0 / p.masses[static_cast<Eigen::Index>(v)];
    if (!std::isfinite(inverse[v])) {  // (a subnormal density: the other rules refused it by their steps)
      std::ostringstream s;
      s << "vertex " << v << " has mass " << p.masses[static_cast<Eigen::Index>(v)]
        << " kg, whose inverse is beyond the range of double (the density or the mesh is too small)";
      throw std::invalid_argument(s.str());
    }
  }
  model.inverse_masses = Buffer<double>(std::move(inverse));
  model.springs = buffer(p.springs);
  model.rest_lengths = buffer(p.rest_lengths);
  model.stiffness = buffer(p.stiffness);
  model.damping = buffer(p.damping);
  model.tet_edge_stiffness = buffer(p.tet_edge_stiffness);
  model.feature_stiffness = buffer(p.feature_stiffness);
  model.feature_lengths = buffer(p.feature_lengths);
  model.fibre_stiffness = buffer(p.fibre_stiffness);
  model.rest_frames = buffer(p.rest_frames);
  model.fit_residuals = buffer(p.fit_residuals);
  model.volume_modulus = p.volume_modulus;
  model.topology_id = TopologyId::next();

  // stable explicit steps at rest
  double w2 = 0.0, g = 0.0;
  spectral_bounds(model, w2, g);
  stable_steps(w2, g, model.dt_undamped, model.dt_damped);
  if (!(std::isfinite(model.dt_undamped) && model.dt_undamped > 0.0 && std::isfinite(model.dt_damped) && model.dt_damped > 0.0)) {
    std::ostringstream s;
    s << "the stable explicit step comes out as " << model.dt_damped << " s (undamped " << model.dt_undamped
      << " s): the mesh or the material is beyond the range of double";
    throw std::invalid_argument(s.str());
  }
  return model;
}

}  // namespace detail

Scales reference_scales(const TetMesh& reference, const ModelOptions& options) {
  validate(reference);
  ModelOptions o = options;
  o.stiffness = StiffnessRule::van_gelder;
  o.damping = DampingRule::paloc;
  detail::check_options(o);
  const detail::Parameters p = detail::compute_parameters(reference, o);
  Scales s;
  s.constant_stiffness = p.stiffness.mean();
  s.inverse_length_coefficient = s.constant_stiffness / p.rest_lengths.cwiseInverse().mean();
  s.constant_damping = p.damping.mean();
  return s;
}

namespace {
// (a thread holds few model locks at once: past this many it records no more, and those go unchecked)
constexpr int kMaxRecordedLocks = 16;
thread_local const void* held_shared[kMaxRecordedLocks];
thread_local int n_held_shared = 0, n_unrecorded = 0;
}  // namespace

void detail::refuse_if_held_shared(const void* lock) {
  for (int k = 0; k < n_held_shared; ++k)
    if (held_shared[k] == lock)
      throw std::logic_error(
          "internal error: a thread took a model's lock while it held it shared (this deadlocks once a change "
          "waits between the two holds)");
}

void detail::enter_shared(const void* lock) {
  refuse_if_held_shared(lock);
  if (n_held_shared < kMaxRecordedLocks)
    held_shared[n_held_shared++] = lock;
  else
    ++n_unrecorded;
}

void detail::leave_shared(const void* lock) noexcept {
  for (int k = 0; k < n_held_shared; ++k)
    if (held_shared[k] == lock) {
      held_shared[k] = held_shared[--n_held_shared];
      return;
    }
  if (n_unrecorded > 0) --n_unrecorded;
}

TopologyId TopologyId::next() {
  static std::atomic<std::uint64_t> counter{0};
  return TopologyId(counter.fetch_add(1, std::memory_order_relaxed) + 1);
}

Model make_model(const TetMesh& mesh, const ModelOptions& options) {
  validate(mesh);
  detail::check_options(options);
  const auto nv = static_cast<int>(mesh.vertices.rows());
  std::vector<std::uint8_t> fixed(static_cast<std::size_t>(nv), 0);
  for (const int v : options.fixed) {
    if (v < 0 || v >= nv) {
      std::ostringstream s;
      s << "fixed vertex index " << v << " out of range [0, " << nv << ")";
      throw std::invalid_argument(s.str());
    }
    if (fixed[static_cast<std::size_t>(v)]) {
      std::ostringstream s;
      s << "fixed vertex index " << v << " repeats (fixed holds vertex indices, each once)";
      throw std::invalid_argument(s.str());
    }
    fixed[static_cast<std::size_t>(v)] = 1;
  }
  ModelOptions stored = options;
  stored.fixed.clear();  // the mask in model.fixed is the truth from here on
  Model model = detail::build(stored, mesh, fixed);
  auto counting = [](std::size_t n) {
    std::vector<std::uint64_t> ids(n);
    for (std::size_t i = 0; i < n; ++i) ids[i] = i;
    return Buffer<std::uint64_t>(std::move(ids));
  };
  model.vertex_ids = counting(static_cast<std::size_t>(nv));
  model.tet_ids = counting(static_cast<std::size_t>(model.n_tets()));
  model.spring_ids = counting(static_cast<std::size_t>(model.n_springs()));
  model.next_vertex_id = static_cast<std::uint64_t>(nv);
  model.next_tet_id = static_cast<std::uint64_t>(model.n_tets());
  model.next_spring_id = static_cast<std::uint64_t>(model.n_springs());
  return model;
}

namespace detail {

void carry_element_ids(const Model& old, Model& model) {
  // keys of vertex-id sets, sorted
  auto key = [](auto ids) {
    std::sort(ids.begin(), ids.end());
    return ids;
  };
  std::map<std::array<std::uint64_t, 4>, std::uint64_t> old_tets;
  for (int t = 0; t < old.n_tets(); ++t) {
    std::array<std::uint64_t, 4> k;
    for (int a = 0; a < 4; ++a) k[static_cast<std::size_t>(a)] = old.vertex_ids[static_cast<std::size_t>(old.tets[4 * static_cast<std::size_t>(t) + a])];
    old_tets[key(k)] = old.tet_ids[static_cast<std::size_t>(t)];
  }
  std::map<std::array<std::uint64_t, 2>, std::uint64_t> old_springs;
  for (int s = 0; s < old.n_springs(); ++s)
    old_springs[key(std::array<std::uint64_t, 2>{old.vertex_ids[static_cast<std::size_t>(old.springs[2 * static_cast<std::size_t>(s)])],
                                                 old.vertex_ids[static_cast<std::size_t>(old.springs[2 * static_cast<std::size_t>(s) + 1])]})] =
        old.spring_ids[static_cast<std::size_t>(s)];
  model.next_tet_id = old.next_tet_id;
  model.next_spring_id = old.next_spring_id;
  std::vector<std::uint64_t> tet_ids(static_cast<std::size_t>(model.n_tets()));
  for (int t = 0; t < model.n_tets(); ++t) {
    std::array<std::uint64_t, 4> k;
    for (int a = 0; a < 4; ++a) k[static_cast<std::size_t>(a)] = model.vertex_ids[static_cast<std::size_t>(model.tets[4 * static_cast<std::size_t>(t) + a])];
    const auto found = old_tets.find(key(k));
    tet_ids[static_cast<std::size_t>(t)] = found != old_tets.end() ? found->second : model.next_tet_id++;
  }
  std::vector<std::uint64_t> spring_ids(static_cast<std::size_t>(model.n_springs()));
  for (int s = 0; s < model.n_springs(); ++s) {
    const auto found = old_springs.find(key(std::array<std::uint64_t, 2>{
        model.vertex_ids[static_cast<std::size_t>(model.springs[2 * static_cast<std::size_t>(s)])],
        model.vertex_ids[static_cast<std::size_t>(model.springs[2 * static_cast<std::size_t>(s) + 1])]}));
    spring_ids[static_cast<std::size_t>(s)] = found != old_springs.end() ? found->second : model.next_spring_id++;
  }
  model.tet_ids = Buffer<std::uint64_t>(std::move(tet_ids));
  model.spring_ids = Buffer<std::uint64_t>(std::move(spring_ids));
}

TetMesh rest_mesh_unlocked(const Model& model) {
  TetMesh mesh;
  mesh.vertices = Eigen::Map<const Vertices>(model.rest_positions.data(), model.n_vertices(), 3);
  mesh.tets = Eigen::Map<const Tets>(model.tets.data(), model.n_tets(), 4);
  return mesh;
}

}  // namespace detail

TetMesh rest_mesh(const Model& model) {
  std::shared_lock guard(model.lock);
  return detail::rest_mesh_unlocked(model);
}

const char* detail::model_size_error(const Model& model) {
  const auto nv = static_cast<std::size_t>(model.n_vertices());
  const auto nt = static_cast<std::size_t>(model.n_tets());
  const auto ns = static_cast<std::size_t>(model.n_springs());
  if (model.rest_positions.size() != 3 * nv || model.inverse_masses.size() != nv || model.fixed.size() != nv ||
      model.vertex_ids.size() != nv)
    return "per-vertex array sizes differ";
  if (model.tets.size() != 4 * nt || model.tet_ids.size() != nt) return "tet array sizes differ";
  if (model.springs.size() != 2 * ns || model.stiffness.size() != ns || model.damping.size() != ns ||
      model.spring_ids.size() != ns)
    return "per-spring array sizes differ";
  const auto whole = [nt](std::size_t size, std::size_t width) { return size == 0 || size == width * nt; };
  const bool features = model.feature_stiffness.size() != 0, fibres = model.fibre_stiffness.size() != 0;
  if (!whole(model.tet_edge_stiffness.size(), 6) || !whole(model.feature_stiffness.size(), kFeatureSprings) ||
      model.feature_lengths.size() != model.feature_stiffness.size() || !whole(model.fibre_stiffness.size(), kFibres) ||
      !whole(model.fit_residuals.size(), 1) || !whole(model.rest_frames.size(), 9) ||
      ((features || fibres) && model.rest_frames.size() != 9 * nt))
    return "per-tet rule array sizes differ (the rest frames go with feature springs and fibres)";
  return nullptr;
}

void validate(const Model& model) {
  std::shared_lock guard(model.lock);
  auto fail = [](const std::string& what) { throw std::logic_error("model invalid: " + what); };
  const auto nv = static_cast<std::size_t>(model.n_vertices());
  const auto nt = static_cast<std::size_t>(model.n_tets());
  const auto ns = static_cast<std::size_t>(model.n_springs());
  if (const char* sizes = detail::model_size_error(model)) fail(sizes);
  // ids unique and below the next ones
  auto check_ids = [&](const Buffer<std::uint64_t>& buffer, std::uint64_t next, const char* what) {
    std::vector<std::uint64_t> ids(buffer.begin(), buffer.end());
    std::sort(ids.begin(), ids.end());
    if (std::adjacent_find(ids.begin(), ids.end()) != ids.end()) fail(std::string(what) + " ids repeat");
    if (!ids.empty() && ids.back() >= next) fail(std::string("a ") + what + " id is not below the next one");
  };
  check_ids(model.vertex_ids, model.next_vertex_id, "vertex");
  check_ids(model.tet_ids, model.next_tet_id, "tet");
  check_ids(model.spring_ids, model.next_spring_id, "spring");
  // the rest mesh is valid and the parameters equal a fresh recomputation
  const TetMesh mesh = detail::rest_mesh_unlocked(model);
  try {
    validate(mesh);
  } catch (const std::invalid_argument& e) {
    fail(e.what());
  }
  const detail::Parameters p = detail::compute_parameters(mesh, model.options);
  auto same = [](double a, double b) { return std::abs(a - b) <= 1e-12 * std::max(std::abs(a), std::abs(b)); };
  if (static_cast<std::size_t>(p.springs.rows()) != ns) fail("springs are not the unique tet edges");
  for (std::size_t v = 0; v < nv; ++v) {
    if (!(std::isfinite(model.masses[v]) && model.masses[v] > 0.0)) fail("mass of vertex " + std::to_string(v) + " is not positive");
    if (!same(model.masses[v], p.masses[static_cast<Eigen::Index>(v)])) fail("mass of vertex " + std::to_string(v));
    const double inv = model.fixed[v] ? 0.0 : 1.0 / model.masses[v];
    if (model.inverse_masses[v] != inv) fail("inverse mass of vertex " + std::to_string(v));
  }
  for (std::size_t t = 0; t < nt; ++t)
    if (!same(model.tet_volumes[t], p.tet_volumes[static_cast<Eigen::Index>(t)])) fail("volume of tet " + std::to_string(t));
  // the tets' own springs, where the rule gives them
  auto same_array = [&](const Buffer<double>& b, const Eigen::VectorXd& fresh, const char* what) {
    if (b.size() != static_cast<std::size_t>(fresh.size())) fail(std::string(what) + ": size differs from the rule's");
    for (std::size_t i = 0; i < b.size(); ++i)
      if (!(std::abs(b[i] - fresh[static_cast<Eigen::Index>(i)]) <= 1e-12 * std::max(std::abs(b[i]), std::abs(fresh[static_cast<Eigen::Index>(i)])) + 1e-300))
        fail(std::string(what) + " of entry " + std::to_string(i) + " differs from its rule");
  };
  same_array(model.tet_edge_stiffness, p.tet_edge_stiffness, "tet_edge_stiffness");
  same_array(model.feature_stiffness, p.feature_stiffness, "feature_stiffness");
  same_array(model.feature_lengths, p.feature_lengths, "feature_lengths");
  same_array(model.fibre_stiffness, p.fibre_stiffness, "fibre_stiffness");
  same_array(model.rest_frames, p.rest_frames, "rest_frames");
  same_array(model.fit_residuals, p.fit_residuals, "fit_residuals");
  if (model.volume_modulus != p.volume_modulus) fail("volume_modulus differs from the material's");
  // springs in any order: each the fresh edge with the same end slots
  std::map<std::pair<int, int>, Eigen::Index> fresh;
  for (Eigen::Index e = 0; e < p.springs.rows(); ++e) fresh[{p.springs(e, 0), p.springs(e, 1)}] = e;
  for (std::size_t s = 0; s < ns; ++s) {
    const int i = model.springs[2 * s], j = model.springs[2 * s + 1];
    const auto found = fresh.find({i, j});
    if (i >= j || found == fresh.end()) fail("spring " + std::to_string(s) + " is not a tet edge (i < j)");
    const Eigen::Index e = found->second;
    fresh.erase(found);
    if (!same(model.rest_lengths[s], p.rest_lengths[e]) || !same(model.stiffness[s], p.stiffness[e]) ||
        !same(model.damping[s], p.damping[e]))
      fail("parameters of spring " + std::to_string(s) + " differ from their rules");
  }
  // the stable steps are those of the parameters
  double w2 = 0.0, g = 0.0, dt_undamped = 0.0, dt_damped = 0.0;
  detail::spectral_bounds(model, w2, g);
  detail::stable_steps(w2, g, dt_undamped, dt_damped);
  if (!same(model.dt_undamped, dt_undamped) || !same(model.dt_damped, dt_damped)) {
    std::ostringstream s;
    s.precision(17);
    s << "stable steps differ from the parameters' (undamped " << model.dt_undamped << " s against " << dt_undamped
      << ", damped " << model.dt_damped << " s against " << dt_damped << ")";
    fail(s.str());
  }
  // the incidence, where built, is the arrays'
  const Incidence& in = model.incidence;
  if (in.built) {
    if (in.vertex_tets.size() != nv || in.vertex_springs.size() != nv || in.vertex_slot.size() != nv ||
        in.tet_slot.size() != nt || in.row_stiffness.size() != nv || in.row_damping.size() != nv)
      fail("incidence sizes differ from the arrays'");
    const bool terms = detail::tet_terms_view(model).any();
    if (in.tet_row_weights.size() != (terms ? detail::kRowWeights * nt : 0)) fail("incidence: tet_row_weights has the wrong size");
    double w[detail::kRowWeights];
    for (std::size_t t = 0; terms && t < nt; ++t) {
      detail::tet_row_weights(model, static_cast<int>(t), w);
      for (int i = 0; i < detail::kRowWeights; ++i)
        if (!same(in.tet_row_weights[detail::kRowWeights * t + static_cast<std::size_t>(i)], w[i])) fail("Gershgorin weights of tet " + std::to_string(t));
    }
    std::vector<std::size_t> tet_uses(nv, 0), spring_uses(nv, 0);
    for (std::size_t t = 0; t < nt; ++t) {
      for (int a = 0; a < 4; ++a) ++tet_uses[static_cast<std::size_t>(model.tets[4 * t + static_cast<std::size_t>(a)])];
      const auto found = in.tet_slot.find(model.tet_ids[t]);
      if (found == in.tet_slot.end() || found->second != static_cast<int>(t)) fail("tet slot map");
    }
    for (std::size_t s = 0; s < ns; ++s)
      for (int a = 0; a < 2; ++a) ++spring_uses[static_cast<std::size_t>(model.springs[2 * s + static_cast<std::size_t>(a)])];
    for (std::size_t v = 0; v < nv; ++v) {
      const auto found = in.vertex_slot.find(model.vertex_ids[v]);
      if (found == in.vertex_slot.end() || found->second != static_cast<int>(v)) fail("vertex slot map");
      if (in.vertex_tets[v].size() != tet_uses[v] || in.vertex_springs[v].size() != spring_uses[v])
        fail("incidence of vertex " + std::to_string(v));
      if (in.row_scale.size() != nv || !same(in.row_scale[v], model.fixed[v] ? 0.0 : 1.0 / std::sqrt(model.masses[v])))
        fail("row scale of vertex " + std::to_string(v));
      for (const int t : in.vertex_tets[v]) {
        const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
        if (k[0] != static_cast<int>(v) && k[1] != static_cast<int>(v) && k[2] != static_cast<int>(v) && k[3] != static_cast<int>(v))
          fail("incidence of vertex " + std::to_string(v) + " lists a tet without it");
      }
      for (const int s : in.vertex_springs[v])
        if (model.springs[2 * static_cast<std::size_t>(s)] != static_cast<int>(v) && model.springs[2 * static_cast<std::size_t>(s) + 1] != static_cast<int>(v))
          fail("incidence of vertex " + std::to_string(v) + " lists a spring without it");
    }
  }
}

}  // namespace viscera
