// SPDX-License-Identifier: GPL-3.0-or-later
// The state of a model, and the one path through which the mesh under both changes.

#include "viscera/state.hpp"

#include <cmath>
#include <sstream>
#include <stdexcept>

#include "parameters.hpp"

namespace viscera {

namespace {

void size_workspace(Workspace& w, std::size_t nv, std::size_t ns) {
  for (Buffer<double>* b : {&w.force, &w.rhs, &w.solution, &w.r, &w.z, &w.p, &w.ap, &w.diagonal, &w.velocity_iterate,
                            &w.trial_velocities, &w.trial_positions})
    b->assign(std::vector<double>(3 * nv, 0.0));
  w.spring_directions.assign(std::vector<double>(3 * ns, 0.0));
  w.spring_lengths.assign(std::vector<double>(ns, 0.0));
}

}  // namespace

State::State(const Model& model) { reset(model, *this); }

void reset(const Model& model, State& state) {
  const auto nv = static_cast<std::size_t>(model.n_vertices());
  state.positions.assign(std::vector<double>(model.rest_positions.begin(), model.rest_positions.end()));
  state.velocities.assign(std::vector<double>(3 * nv, 0.0));
  state.external_forces.assign(std::vector<double>(3 * nv, 0.0));
  state.time = 0.0;
  state.topology_version = model.topology_version;
  size_workspace(state.work, nv, static_cast<std::size_t>(model.n_springs()));
}

void change_mesh(Model& model, State& state, const TetMesh& new_mesh, const VertexTransfer& transfer) {
  if (state.topology_version != model.topology_version)
    throw std::invalid_argument("change_mesh: the state was sized for another model or topology");
  validate(new_mesh);
  const auto nv_old = static_cast<int>(model.n_vertices());
  const auto nv = static_cast<int>(new_mesh.vertices.rows());
  if (transfer.sources.rows() != nv || transfer.weights.rows() != nv) {
    std::ostringstream s;
    s << "change_mesh: transfer has " << transfer.sources.rows() << " source rows and " << transfer.weights.rows()
      << " weight rows for a mesh of " << nv << " vertices";
    throw std::invalid_argument(s.str());
  }
  // check the transfer before anything changes
  for (int v = 0; v < nv; ++v) {
    double sum = 0.0;
    int used = 0;
    for (int a = 0; a < 4; ++a) {
      const int src = transfer.sources(v, a);
      if (src < 0) continue;
      if (src >= nv_old || !std::isfinite(transfer.weights(v, a))) {
        std::ostringstream s;
        s << "change_mesh: new vertex " << v << " has source " << src << " (old mesh has " << nv_old
          << " vertices) or a non-finite weight";
        throw std::invalid_argument(s.str());
      }
      sum += transfer.weights(v, a);
      ++used;
    }
    if (used == 0 || std::abs(sum - 1.0) > 1e-9) {
      std::ostringstream s;
      s << "change_mesh: the weights of new vertex " << v << " sum to " << sum << " over " << used
        << " sources (expected 1)";
      throw std::invalid_argument(s.str());
    }
  }

  // carry every per-vertex array over: interpolate, add, remove, compact. A copied vertex (one source,
  // weight 1) keeps its id (the first copy only) and its external force; every other vertex gets a new
  // id and no external force (forces are not densities: interpolating them would create force).
  std::vector<std::uint8_t> fixed(static_cast<std::size_t>(nv)), id_taken(static_cast<std::size_t>(nv_old), 0);
  std::vector<std::uint64_t> ids(static_cast<std::size_t>(nv));
  std::vector<double> x(3 * static_cast<std::size_t>(nv)), v3(x.size()), f(x.size());
  for (int v = 0; v < nv; ++v) {
    bool all_fixed = true;
    int last = -1, sources = 0;
    for (int a = 0; a < 4; ++a) {
      const int src = transfer.sources(v, a);
      const double w = transfer.weights(v, a);
      if (src < 0 || w == 0.0) continue;
      all_fixed = all_fixed && model.fixed[static_cast<std::size_t>(src)];
      last = src;
      ++sources;
      for (int c = 0; c < 3; ++c) {
        x[3 * v + c] += w * state.positions[3 * src + c];
        v3[3 * v + c] += w * state.velocities[3 * src + c];
      }
    }
    fixed[static_cast<std::size_t>(v)] = all_fixed ? 1 : 0;
    const bool copy = sources == 1;  // the weights sum to 1, so this one is 1
    if (copy)
      for (int c = 0; c < 3; ++c) f[3 * v + c] = state.external_forces[3 * last + c];
    const bool keeps_id = copy && !id_taken[static_cast<std::size_t>(last)];
    if (keeps_id) id_taken[static_cast<std::size_t>(last)] = 1;
    ids[static_cast<std::size_t>(v)] = keeps_id ? model.vertex_ids[static_cast<std::size_t>(last)] : model.next_vertex_id++;
  }

  // new parameters, then the state arrays, sized for the new topology
  detail::assign(model, new_mesh, fixed);
  model.vertex_ids.assign(std::move(ids));
  state.positions.assign(std::move(x));
  state.velocities.assign(std::move(v3));
  state.external_forces.assign(std::move(f));
  for (int v = 0; v < nv; ++v)
    if (fixed[static_cast<std::size_t>(v)])
      for (int c = 0; c < 3; ++c) state.velocities[3 * v + c] = 0.0;
  state.topology_version = model.topology_version;
  size_workspace(state.work, static_cast<std::size_t>(nv), static_cast<std::size_t>(model.n_springs()));
}

}  // namespace viscera
