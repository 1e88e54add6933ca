// SPDX-License-Identifier: GPL-3.0-or-later
// Parameter rules (eqs. 1-3) and the construction of a model from a rest mesh.

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>
#include <string>

#include "adjacency.hpp"
#include "names.hpp"
#include "parameters.hpp"
#include "viscera/step.hpp"

namespace viscera {

namespace {

constexpr detail::NameTable<StiffnessRule, 3> kStiffness{{
    {"constant", StiffnessRule::constant},
    {"inverse_length", StiffnessRule::inverse_length},
    {"van_gelder", StiffnessRule::van_gelder},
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
  if (o.damping == DampingRule::kelvin_voigt) require_positive(o.retardation_time, "retardation_time beta [s]");
}

Parameters compute_parameters(const TetMesh& mesh, const ModelOptions& o) {
  Parameters p;
  p.tet_volumes = tet_volumes(mesh);
  const Eigen::Index nv = mesh.vertices.rows(), nt = mesh.tets.rows();

  // mass, eq. 1: m_i = D sum_j V_j / 4 over the tets incident to i
  p.masses = Eigen::VectorXd::Zero(nv);
  for (Eigen::Index t = 0; t < nt; ++t)
    for (int a = 0; a < 4; ++a) p.masses[mesh.tets(t, a)] += o.material.density * p.tet_volumes[t] / 4.0;

  // springs: unique edges, each with the summed volume of the tets sharing it
  const std::vector<EdgeVolume> edges = edges_with_volumes(mesh, vertex_tets(mesh), p.tet_volumes);
  const auto ns = static_cast<Eigen::Index>(edges.size());
  p.springs.resize(ns, 2);
  p.rest_lengths.resize(ns);
  p.stiffness.resize(ns);
  p.damping.resize(ns);
  for (Eigen::Index s = 0; s < ns; ++s) {
    const auto& e = edges[static_cast<std::size_t>(s)];
    p.springs.row(s) << e.i, e.j;
    const double l = (mesh.vertices.row(e.i) - mesh.vertices.row(e.j)).norm();
    p.rest_lengths[s] = l;

    // stiffness: constant, k = a / l, or eq. 2: k = E sum_j V_j / l^2
    double k = 0.0;
    switch (o.stiffness) {
      case StiffnessRule::constant: k = o.constant_stiffness; break;
      case StiffnessRule::inverse_length: k = o.inverse_length_coefficient / l; break;
      case StiffnessRule::van_gelder: k = o.material.young * e.volume / (l * l); break;
    }
    p.stiffness[s] = k;

    // damping from k and the end masses M = m_i + m_j
    const double m = p.masses[e.i] + p.masses[e.j];
    double c = 0.0;
    switch (o.damping) {
      case DampingRule::none: c = 0.0; break;
      case DampingRule::constant: c = o.constant_damping; break;
      case DampingRule::critical: c = 2.0 * std::sqrt(k * m); break;
      case DampingRule::paloc: c = 2.0 * std::sqrt(k * m) * o.reference_length / l; break;
      case DampingRule::paloc_literal: c = 2.0 * std::sqrt(k * m) / l; break;
      case DampingRule::kelvin_voigt: c = o.retardation_time * k; break;
    }
    p.damping[s] = c;
  }
  return p;
}

void spectral_bounds(const Model& model, double& w2, double& g) {
  const int nv = model.n_vertices();
  std::vector<double> kb(static_cast<std::size_t>(nv), 0.0), cb(static_cast<std::size_t>(nv), 0.0);
  const double* m = model.masses.data();
  const std::uint8_t* fixed = model.fixed.data();
  // row i of M^-1/2 A M^-1/2: diagonal block norm <= sum a/m_i, off-diagonal blocks a/sqrt(m_i m_j)
  for (int s = 0; s < model.n_springs(); ++s) {
    const int i = model.springs[2 * s], j = model.springs[2 * s + 1];
    const double k = model.stiffness[s], c = model.damping[s];
    const double off = fixed[i] || fixed[j] ? 0.0 : 1.0 / std::sqrt(m[i] * m[j]);
    kb[i] += k * (1.0 / m[i] + off);
    kb[j] += k * (1.0 / m[j] + off);
    cb[i] += c * (1.0 / m[i] + off);
    cb[j] += c * (1.0 / m[j] + off);
  }
  w2 = 0.0;
  g = 0.0;
  for (int v = 0; v < nv; ++v)
    if (!fixed[v]) {
      w2 = std::max(w2, kb[v]);
      g = std::max(g, cb[v]);
    }
}

void check_parameters(const Parameters& p) {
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
    if (!(std::isfinite(p.stiffness[s]) && p.stiffness[s] > 0.0)) fail("the stiffness of spring", s, p.stiffness[s], "N/m");
    if (!(std::isfinite(p.damping[s]) && p.damping[s] >= 0.0)) fail("the damping of spring", s, p.damping[s], "N s/m");
  }
}

Model build(const ModelOptions& options, const TetMesh& mesh, const std::vector<std::uint8_t>& fixed) {
  const Parameters p = compute_parameters(mesh, options);
  check_parameters(p);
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
  for (std::size_t v = 0; v < nv; ++v) inverse[v] = fixed[v] ? 0.0 : 1.0 / p.masses[static_cast<Eigen::Index>(v)];
  model.inverse_masses = Buffer<double>(std::move(inverse));
  model.springs = buffer(p.springs);
  model.rest_lengths = buffer(p.rest_lengths);
  model.stiffness = buffer(p.stiffness);
  model.damping = buffer(p.damping);
  model.topology_id = TopologyId::next();

  // stable explicit steps at rest
  double w2 = 0.0, g = 0.0;
  spectral_bounds(model, w2, g);
  model.dt_undamped = w2 > 0.0 ? 0.9 * 2.0 / std::sqrt(w2) : 1e-3;
  model.dt_damped = w2 > 0.0 ? 0.9 * (std::sqrt(g * g + 4.0 * w2) - g) / w2 : 1e-3;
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
  std::vector<std::uint64_t> ids(static_cast<std::size_t>(nv));
  for (std::size_t v = 0; v < ids.size(); ++v) ids[v] = v;
  model.vertex_ids = Buffer<std::uint64_t>(std::move(ids));
  model.next_vertex_id = static_cast<std::uint64_t>(nv);
  return model;
}

namespace detail {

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

void validate(const Model& model) {
  std::shared_lock guard(model.lock);
  auto fail = [](const std::string& what) { throw std::logic_error("model invalid: " + what); };
  const auto nv = static_cast<std::size_t>(model.n_vertices());
  const auto ns = static_cast<std::size_t>(model.n_springs());
  if (model.rest_positions.size() != 3 * nv || model.inverse_masses.size() != nv || model.fixed.size() != nv ||
      model.vertex_ids.size() != nv)
    fail("per-vertex array sizes differ");
  if (model.tets.size() != 4 * static_cast<std::size_t>(model.n_tets())) fail("tet array sizes differ");
  if (model.springs.size() != 2 * ns || model.stiffness.size() != ns || model.damping.size() != ns)
    fail("per-spring array sizes differ");
  // ids unique and below next_vertex_id
  std::vector<std::uint64_t> ids(model.vertex_ids.begin(), model.vertex_ids.end());
  std::sort(ids.begin(), ids.end());
  if (std::adjacent_find(ids.begin(), ids.end()) != ids.end()) fail("vertex ids repeat");
  if (!ids.empty() && ids.back() >= model.next_vertex_id) fail("a vertex id is not below next_vertex_id");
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
  for (std::size_t s = 0; s < ns; ++s) {
    const auto e = static_cast<Eigen::Index>(s);
    if (model.springs[2 * s] != p.springs(e, 0) || model.springs[2 * s + 1] != p.springs(e, 1))
      fail("spring " + std::to_string(s) + " is not the tet edge it should be");
    if (!same(model.rest_lengths[s], p.rest_lengths[e]) || !same(model.stiffness[s], p.stiffness[e]) ||
        !same(model.damping[s], p.damping[e]))
      fail("parameters of spring " + std::to_string(s) + " differ from their rules");
  }
}

}  // namespace viscera
