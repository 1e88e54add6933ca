// SPDX-License-Identifier: GPL-3.0-or-later
// The state of a model, and the one path through which the mesh under both changes.

#include "viscera/state.hpp"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>

#include "parameters.hpp"
#include "stepping.hpp"

namespace viscera {

namespace {

// a workspace for nv vertices and ns springs (moved into a state: that cannot throw)
Workspace sized_workspace(std::size_t nv, std::size_t ns) {
  Workspace w;
  for (Buffer<double>* b : w.vertex_buffers()) *b = Buffer<double>(3 * nv, 0.0);
  w.spring_directions = Buffer<double>(3 * ns, 0.0);
  w.spring_lengths = Buffer<double>(ns, 0.0);
  return w;
}

// gives the state new arrays, all allocated beforehand (as the arguments): the moves cannot throw
void move_in(State& state, Buffer<double> x, Buffer<double> v, Buffer<double> f, Workspace w, const TopologyId& id) noexcept {
  state.positions = std::move(x);
  state.velocities = std::move(v);
  state.external_forces = std::move(f);
  state.work = std::move(w);
  state.topology_id = id;
  ++state.position_writes;
}

// the state at rest; its arrays keep their memory (and views) when it is sized for this topology
void reset_unlocked(const Model& model, State& state) {
  const auto nv = static_cast<std::size_t>(model.n_vertices());
  std::vector<double> rest(model.rest_positions.begin(), model.rest_positions.end());
  if (detail::sized_for(model, state)) {
    state.positions.assign(std::move(rest));
    state.velocities.fill(0.0);
    state.external_forces.fill(0.0);
  } else {
    move_in(state, Buffer<double>(std::move(rest)), Buffer<double>(3 * nv, 0.0), Buffer<double>(3 * nv, 0.0),
            sized_workspace(nv, static_cast<std::size_t>(model.n_springs())), model.topology_id);
  }
  state.time = 0.0;
  ++state.position_writes;
}

}  // namespace

State::State(const Model& model) {
  std::shared_lock guard(model.lock);
  reset_unlocked(model, *this);
}

void reset(const Model& model, State& state) {
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  reset_unlocked(model, state);
}

std::vector<std::unique_lock<StateLock>> detail::lock_states_ahead(std::span<State* const> states) {
  std::vector<std::unique_lock<StateLock>> guards;
  for (State* s : states)
    if (s != nullptr && std::none_of(guards.begin(), guards.end(), [&](const auto& g) { return g.mutex() == &s->lock; }))
      guards.push_back(lock_ahead(s->lock));
  return guards;
}

std::array<Buffer<double>*, detail::kStateArrays> detail::state_arrays(State& s) {
  std::array<Buffer<double>*, kStateArrays> out;
  out[0] = &s.positions, out[1] = &s.velocities, out[2] = &s.external_forces;
  const auto vertex = s.work.vertex_buffers();
  std::copy(vertex.begin(), vertex.end(), out.begin() + kValueArrays);
  out[kStateArrays - 2] = &s.work.spring_directions;
  out[kStateArrays - 1] = &s.work.spring_lengths;
  return out;
}

std::size_t detail::state_array_size(std::size_t array, std::size_t nv, std::size_t ns) {
  return array < kStateArrays - 2 ? 3 * nv : array == kStateArrays - 2 ? 3 * ns : ns;
}

void copy_state(const Model& model, const State& source, State& target) {
  if (&source == &target) return;
  std::shared_lock model_guard(model.lock);
  std::scoped_lock guard(source.lock, target.lock);  // in an order that cannot deadlock
  if (!detail::sized_for(model, source))
    throw std::invalid_argument("copy_state: the source state was sized for another model or topology");
  if (!detail::sized_for(model, target))
    move_in(target, Buffer<double>(source.positions.size()), Buffer<double>(source.velocities.size()),
            Buffer<double>(source.external_forces.size()),
            sized_workspace(static_cast<std::size_t>(model.n_vertices()), static_cast<std::size_t>(model.n_springs())),
            source.topology_id);
  std::copy(source.positions.begin(), source.positions.end(), target.positions.begin());
  std::copy(source.velocities.begin(), source.velocities.end(), target.velocities.begin());
  std::copy(source.external_forces.begin(), source.external_forces.end(), target.external_forces.begin());
  target.time = source.time;
  ++target.position_writes;
}

void change_mesh(Model& model, State& state, const TetMesh& new_mesh, const VertexTransfer& transfer) {
  // checks that need no lock first: the mesh may be large
  validate(new_mesh);
  std::lock_guard model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  if (!detail::sized_for(model, state))
    throw std::invalid_argument("change_mesh: the state was sized for another model or topology");
  detail::check_options(model.options);  // the fields are public: check them again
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
  std::uint64_t next_id = model.next_vertex_id;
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
    ids[static_cast<std::size_t>(v)] = keeps_id ? model.vertex_ids[static_cast<std::size_t>(last)] : next_id++;
  }
  for (int v = 0; v < nv; ++v)
    if (fixed[static_cast<std::size_t>(v)])
      for (int c = 0; c < 3; ++c) v3[3 * v + c] = 0.0;

  // the new model and state arrays, all allocated (and the parameters checked) before anything
  // changes; then moved into place, which cannot throw: model and state change whole or not at all
  Model next = detail::build(model.options, new_mesh, fixed);
  next.vertex_ids = Buffer<std::uint64_t>(std::move(ids));
  next.next_vertex_id = next_id;
  detail::carry_element_ids(model, next);
  Buffer<double> positions(std::move(x)), velocities(std::move(v3)), forces(std::move(f));
  Workspace work = sized_workspace(static_cast<std::size_t>(nv), static_cast<std::size_t>(next.n_springs()));
  model = std::move(next);  // the lock being held is not assigned (ModelLock's assignment does nothing)
  move_in(state, std::move(positions), std::move(velocities), std::move(forces), std::move(work), model.topology_id);
}

}  // namespace viscera
