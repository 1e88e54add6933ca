// SPDX-License-Identifier: GPL-3.0-or-later
// A local change of the rest mesh applied to a model and its states (see change.hpp).

#include "viscera/change.hpp"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>

#include <Eigen/Dense>

#include "names.hpp"
#include "parameters.hpp"

namespace viscera {

namespace {

constexpr detail::NameTable<Transfer, 2> kTransfers{{{"interpolate", Transfer::interpolate}, {"relax", Transfer::relax}}};

// the corners (a, b) of a tet's 6 edges
constexpr int kEdges[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};

[[noreturn]] void refuse(const std::string& what) { throw std::invalid_argument("apply_change: " + what); }

std::uint64_t edge_key(int a, int b) {
  if (a > b) std::swap(a, b);
  return (static_cast<std::uint64_t>(static_cast<std::uint32_t>(a)) << 32) | static_cast<std::uint32_t>(b);
}

// Follows slots through swap-removes and appends, to report them as SlotChanges.
class SlotTracker {
 public:
  explicit SlotTracker(int size) : size_(size) {}
  // the element at `slot` is removed and the last one takes its place
  void remove(int slot) {
    const int last = size_ - 1;
    const int origin = origin_of(slot);
    if (origin >= 0) removed_.push_back(origin);
    if (slot != last) origins_[slot] = origin_of(last);
    origins_.erase(last);
    --size_;
  }
  void add() { origins_[size_++] = -1; }
  SlotChanges result() const {
    SlotChanges out;
    out.removed = removed_;
    for (const auto& [now, origin] : origins_) {
      if (origin < 0)
        out.added.push_back(now);
      else if (origin != now)
        out.moved.emplace_back(origin, now);
    }
    std::sort(out.removed.begin(), out.removed.end());
    std::sort(out.added.begin(), out.added.end());
    std::sort(out.moved.begin(), out.moved.end());
    return out;
  }

 private:
  int origin_of(int slot) const {
    const auto found = origins_.find(slot);
    return found == origins_.end() ? slot : found->second;
  }
  int size_;
  std::unordered_map<int, int> origins_;  // slot now -> slot before (-1: new), for touched slots only
  std::vector<int> removed_;
};

void erase_value(std::vector<int>& list, int value) {
  const auto found = std::find(list.begin(), list.end(), value);
  if (found != list.end()) {
    *found = list.back();
    list.pop_back();
  }
}

void replace_value(std::vector<int>& list, int from, int to) {
  const auto found = std::find(list.begin(), list.end(), from);
  if (found != list.end()) *found = to;
}

// swap-removes row `slot` of a flat array of rows of `width` values
template <class T>
void swap_remove(Buffer<T>& buffer, int slot, std::size_t width) {
  std::vector<T>& v = buffer.edit();
  const std::size_t last = v.size() / width - 1, s = static_cast<std::size_t>(slot);
  if (s != last)
    for (std::size_t c = 0; c < width; ++c) v[width * s + c] = v[width * last + c];
  v.resize(width * last);
}

Eigen::Vector3d row3(const Buffer<double>& b, int i) {
  return {b[3 * static_cast<std::size_t>(i)], b[3 * static_cast<std::size_t>(i) + 1], b[3 * static_cast<std::size_t>(i) + 2]};
}

}  // namespace

Transfer transfer_from_name(std::string_view n) { return detail::from_name(n, kTransfers, "transfer"); }
const char* name(Transfer transfer) { return detail::name_of(transfer, kTransfers); }

namespace detail {

void build_incidence(Model& model) {
  Incidence& in = model.incidence;
  const int nv = model.n_vertices(), nt = model.n_tets(), ns = model.n_springs();
  in.vertex_tets.assign(static_cast<std::size_t>(nv), {});
  in.vertex_springs.assign(static_cast<std::size_t>(nv), {});
  in.vertex_slot.clear();
  in.tet_slot.clear();
  in.vertex_slot.reserve(static_cast<std::size_t>(2 * nv));
  in.tet_slot.reserve(static_cast<std::size_t>(2 * nt));
  for (int t = 0; t < nt; ++t) {
    for (int a = 0; a < 4; ++a) in.vertex_tets[static_cast<std::size_t>(model.tets[4 * t + a])].push_back(t);
    in.tet_slot[model.tet_ids[static_cast<std::size_t>(t)]] = t;
  }
  for (int s = 0; s < ns; ++s)
    for (int a = 0; a < 2; ++a) in.vertex_springs[static_cast<std::size_t>(model.springs[2 * s + a])].push_back(s);
  for (int v = 0; v < nv; ++v) in.vertex_slot[model.vertex_ids[static_cast<std::size_t>(v)]] = v;
  in.row_stiffness.assign(static_cast<std::size_t>(nv), 0.0);
  in.row_damping.assign(static_cast<std::size_t>(nv), 0.0);
  in.max_row_stiffness = 0.0;
  in.max_row_damping = 0.0;
  for (int v = 0; v < nv; ++v) {
    const auto i = static_cast<std::size_t>(v);
    if (!model.fixed[i]) gershgorin_row(model, v, in.vertex_springs[i], in.row_stiffness[i], in.row_damping[i]);
    in.max_row_stiffness = std::max(in.max_row_stiffness, in.row_stiffness[i]);
    in.max_row_damping = std::max(in.max_row_damping, in.row_damping[i]);
  }
  in.built = true;
}

}  // namespace detail

namespace {

// the checks of a change, before anything is touched
void check_change(const Model& model, std::span<State* const> states, const MeshChange& change) {
  const Incidence& in = model.incidence;
  for (const State* s : states) {
    if (s == nullptr) refuse("a state is null");
    if (s->topology_id != model.topology_id) refuse("a state was sized for another model or topology (reset it first)");
  }
  // vertices: added ids new and unique, sources existing and not removed, weights summing to 1
  std::unordered_set<std::uint64_t> removed_vertices(change.removed_vertices.begin(), change.removed_vertices.end());
  if (removed_vertices.size() != change.removed_vertices.size()) refuse("a removed vertex is given twice");
  for (const std::uint64_t id : change.removed_vertices)
    if (!in.vertex_slot.count(id)) refuse("removed vertex id " + std::to_string(id) + " is not in the model");
  std::unordered_map<std::uint64_t, Eigen::Vector3d> added_positions;
  for (const AddedVertex& v : change.added_vertices) {
    if (v.id == kNoId || v.id < model.next_vertex_id || in.vertex_slot.count(v.id))
      refuse("added vertex id " + std::to_string(v.id) + " is not new (ids are never reused)");
    if (!added_positions.emplace(v.id, v.rest_position).second) refuse("added vertex id " + std::to_string(v.id) + " repeats");
    if (!v.rest_position.allFinite()) refuse("added vertex " + std::to_string(v.id) + " has a non-finite rest position");
    double sum = 0.0;
    int used = 0;
    for (int a = 0; a < 4; ++a) {
      if (v.sources[static_cast<std::size_t>(a)] == kNoId) continue;
      const std::uint64_t src = v.sources[static_cast<std::size_t>(a)];
      if (!in.vertex_slot.count(src) || removed_vertices.count(src))
        refuse("added vertex " + std::to_string(v.id) + " has source " + std::to_string(src) + ", which is not a kept vertex");
      if (!std::isfinite(v.weights[static_cast<std::size_t>(a)])) refuse("added vertex " + std::to_string(v.id) + " has a non-finite weight");
      sum += v.weights[static_cast<std::size_t>(a)];
      ++used;
    }
    if (used == 0 || std::abs(sum - 1.0) > 1e-9) {
      std::ostringstream s;
      s << "the weights of added vertex " << v.id << " sum to " << sum << " over " << used << " sources (expected 1)";
      refuse(s.str());
    }
  }
  // tets: removed ones exist, added ones new, on kept or added vertices, positively oriented
  std::unordered_set<std::uint64_t> removed_tets(change.removed_tets.begin(), change.removed_tets.end());
  if (removed_tets.size() != change.removed_tets.size()) refuse("a removed tet is given twice");
  std::unordered_map<int, int> tet_count_change;  // kept vertex slot -> change of its tet count
  for (const std::uint64_t id : change.removed_tets) {
    const auto found = in.tet_slot.find(id);
    if (found == in.tet_slot.end()) refuse("removed tet id " + std::to_string(id) + " is not in the model");
    for (int a = 0; a < 4; ++a) --tet_count_change[model.tets[4 * static_cast<std::size_t>(found->second) + a]];
  }
  std::unordered_set<std::uint64_t> added_tets, used_new_vertices;
  for (const AddedTet& t : change.added_tets) {
    if (t.id == kNoId || t.id < model.next_tet_id || in.tet_slot.count(t.id) || !added_tets.insert(t.id).second)
      refuse("added tet id " + std::to_string(t.id) + " is not new (ids are never reused)");
    std::array<Eigen::Vector3d, 4> p;
    for (int a = 0; a < 4; ++a) {
      const std::uint64_t v = t.vertices[static_cast<std::size_t>(a)];
      for (int b = 0; b < a; ++b)
        if (t.vertices[static_cast<std::size_t>(b)] == v) refuse("added tet " + std::to_string(t.id) + " repeats a vertex");
      const auto kept = in.vertex_slot.find(v);
      if (kept != in.vertex_slot.end() && !removed_vertices.count(v)) {
        p[static_cast<std::size_t>(a)] = row3(model.rest_positions, kept->second);
        ++tet_count_change[kept->second];
      } else if (const auto added = added_positions.find(v); added != added_positions.end()) {
        p[static_cast<std::size_t>(a)] = added->second;
        used_new_vertices.insert(v);
      } else {
        refuse("added tet " + std::to_string(t.id) + " uses vertex " + std::to_string(v) + ", which is neither kept nor added");
      }
    }
    const double volume = signed_volume(p[0], p[1], p[2], p[3]);
    if (!(std::isfinite(volume) && volume > 0.0)) {
      std::ostringstream s;
      s << "added tet " << t.id << " has rest volume " << volume << " m^3 (it must be positive)";
      refuse(s.str());
    }
  }
  for (const AddedVertex& v : change.added_vertices)
    if (!used_new_vertices.count(v.id)) refuse("added vertex " + std::to_string(v.id) + " is in no added tet");
  // every kept vertex keeps a tet; every removed one has none left
  for (const auto& [slot, delta] : tet_count_change) {
    const auto n = static_cast<long>(in.vertex_tets[static_cast<std::size_t>(slot)].size()) + delta;
    const std::uint64_t id = model.vertex_ids[static_cast<std::size_t>(slot)];
    if (n <= 0 && !removed_vertices.count(id)) refuse("vertex " + std::to_string(id) + " would be in no tet (it would have no mass)");
  }
  for (const std::uint64_t id : change.removed_vertices) {
    const int slot = in.vertex_slot.at(id);
    const auto delta = tet_count_change.count(slot) ? tet_count_change.at(slot) : 0;
    if (static_cast<long>(in.vertex_tets[static_cast<std::size_t>(slot)].size()) + delta != 0)
      refuse("removed vertex " + std::to_string(id) + " is still in a tet after the change");
    for (const State* s : states)
      for (int c = 0; c < 3; ++c)
        if (s->external_forces[3 * static_cast<std::size_t>(slot) + c] != 0.0)
          refuse("removed vertex " + std::to_string(id) +
                 " carries an external force in a state (the force would be lost: move it to another vertex first)");
  }
}

// relaxes the free new vertices of one state to their local static equilibrium (springs, gravity),
// every other vertex held: Gauss-Seidel sweeps of 3x3 Newton steps, each step at most a quarter of
// the vertex's shortest rest length
void relax(const Model& model, State& state, const std::vector<int>& new_vertices, int sweeps) {
  const Incidence& in = model.incidence;
  double* x = state.positions.data();
  for (int sweep = 0; sweep < sweeps; ++sweep)
    for (const int v : new_vertices) {
      if (model.fixed[static_cast<std::size_t>(v)]) continue;
      const double m = model.masses[static_cast<std::size_t>(v)];
      Eigen::Vector3d g = -m * model.options.gravity;  // gradient of the energy
      Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
      double shortest = INFINITY;
      const Eigen::Vector3d xv(x[3 * v], x[3 * v + 1], x[3 * v + 2]);
      for (const int s : in.vertex_springs[static_cast<std::size_t>(v)]) {
        const int i = model.springs[2 * static_cast<std::size_t>(s)], j = model.springs[2 * static_cast<std::size_t>(s) + 1];
        const int o = i == v ? j : i;
        const Eigen::Vector3d d = xv - Eigen::Vector3d(x[3 * o], x[3 * o + 1], x[3 * o + 2]);
        const double l = d.norm(), l0 = model.rest_lengths[static_cast<std::size_t>(s)], k = model.stiffness[static_cast<std::size_t>(s)];
        shortest = std::min(shortest, l0);
        if (!(l > 0.0)) continue;
        const Eigen::Vector3d u = d / l;
        g += k * (l - l0) * u;
        h += k * (u * u.transpose() + std::max(0.0, 1.0 - l0 / l) * (Eigen::Matrix3d::Identity() - u * u.transpose()));
      }
      const Eigen::Vector3d step = h.ldlt().solve(-g);
      if (!step.allFinite()) continue;
      const double cap = 0.25 * shortest, n = step.norm();
      const Eigen::Vector3d dx = n > cap ? Eigen::Vector3d(step * (cap / n)) : step;
      for (int c = 0; c < 3; ++c) x[3 * v + c] += dx[c];
    }
}

}  // namespace

ChangeMaps apply_change(Model& model, std::span<State* const> states, const MeshChange& change,
                        const TransferOptions& options) {
  std::lock_guard model_guard(model.lock);
  std::vector<std::unique_lock<StateLock>> state_guards;
  for (State* s : states)
    if (s != nullptr && std::none_of(state_guards.begin(), state_guards.end(), [&](auto& g) { return g.mutex() == &s->lock; }))
      state_guards.emplace_back(s->lock);
  if (options.relax_sweeps < 0 || options.relax_sweeps > 1000) refuse("relax_sweeps must be in [0, 1000]");
  if (!model.incidence.built) detail::build_incidence(model);
  check_change(model, states, change);

  Incidence& in = model.incidence;
  const ModelOptions& o = model.options;
  SlotTracker vertex_slots(model.n_vertices()), tet_slots(model.n_tets()), spring_slots(model.n_springs());
  std::unordered_set<int> touched_vertices;               // slots whose tets changed (mass and springs)
  std::unordered_set<std::uint64_t> touched_edges;        // slot pairs whose tets changed

  // added vertices: appended, state interpolated in every state (in the deformed configuration)
  std::vector<int> new_vertices;
  for (const AddedVertex& v : change.added_vertices) {
    const int slot = model.n_vertices();
    bool all_fixed = true;
    std::array<int, 4> src{-1, -1, -1, -1};
    for (int a = 0; a < 4; ++a)
      if (v.sources[static_cast<std::size_t>(a)] != kNoId && v.weights[static_cast<std::size_t>(a)] != 0.0) {
        src[static_cast<std::size_t>(a)] = in.vertex_slot.at(v.sources[static_cast<std::size_t>(a)]);
        all_fixed = all_fixed && model.fixed[static_cast<std::size_t>(src[static_cast<std::size_t>(a)])];
      }
    for (int c = 0; c < 3; ++c) model.rest_positions.edit().push_back(v.rest_position[c]);
    model.masses.edit().push_back(0.0);  // set below, from the tets
    model.inverse_masses.edit().push_back(0.0);
    model.fixed.edit().push_back(all_fixed ? 1 : 0);
    model.vertex_ids.edit().push_back(v.id);
    in.vertex_tets.emplace_back();
    in.vertex_springs.emplace_back();
    in.row_stiffness.push_back(0.0);
    in.row_damping.push_back(0.0);
    in.vertex_slot[v.id] = slot;
    vertex_slots.add();
    new_vertices.push_back(slot);
    touched_vertices.insert(slot);
    for (State* s : states) {
      std::vector<double>& x = s->positions.edit();
      std::vector<double>& u = s->velocities.edit();
      double xn[3] = {0, 0, 0}, un[3] = {0, 0, 0};
      for (int a = 0; a < 4; ++a) {
        const int j = src[static_cast<std::size_t>(a)];
        if (j < 0) continue;
        const double w = v.weights[static_cast<std::size_t>(a)];
        for (int c = 0; c < 3; ++c) {
          xn[c] += w * x[3 * static_cast<std::size_t>(j) + c];
          un[c] += w * u[3 * static_cast<std::size_t>(j) + c];
        }
      }
      for (int c = 0; c < 3; ++c) {
        x.push_back(xn[c]);
        u.push_back(all_fixed ? 0.0 : un[c]);
        s->external_forces.edit().push_back(0.0);
      }
    }
    model.next_vertex_id = std::max(model.next_vertex_id, v.id + 1);
  }

  auto touch_tet = [&](int t) {
    const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
    for (int a = 0; a < 4; ++a) touched_vertices.insert(k[a]);
    for (const auto& e : kEdges) touched_edges.insert(edge_key(k[e[0]], k[e[1]]));
  };

  // removed tets: swap-removed (the last tet takes the slot)
  for (const std::uint64_t id : change.removed_tets) {
    const int t = in.tet_slot.at(id), last = model.n_tets() - 1;
    touch_tet(t);
    for (int a = 0; a < 4; ++a) erase_value(in.vertex_tets[static_cast<std::size_t>(model.tets[4 * static_cast<std::size_t>(t) + a])], t);
    if (t != last) {
      for (int a = 0; a < 4; ++a) replace_value(in.vertex_tets[static_cast<std::size_t>(model.tets[4 * static_cast<std::size_t>(last) + a])], last, t);
      in.tet_slot[model.tet_ids[static_cast<std::size_t>(last)]] = t;
    }
    swap_remove(model.tets, t, 4);
    swap_remove(model.tet_volumes, t, 1);
    swap_remove(model.tet_ids, t, 1);
    in.tet_slot.erase(id);
    tet_slots.remove(t);
  }

  // added tets: appended
  for (const AddedTet& at : change.added_tets) {
    const int t = model.n_tets();
    std::array<int, 4> k;
    for (int a = 0; a < 4; ++a) k[static_cast<std::size_t>(a)] = in.vertex_slot.at(at.vertices[static_cast<std::size_t>(a)]);
    for (int a = 0; a < 4; ++a) {
      model.tets.edit().push_back(k[static_cast<std::size_t>(a)]);
      in.vertex_tets[static_cast<std::size_t>(k[static_cast<std::size_t>(a)])].push_back(t);
    }
    model.tet_volumes.edit().push_back(signed_volume(row3(model.rest_positions, k[0]), row3(model.rest_positions, k[1]),
                                                     row3(model.rest_positions, k[2]), row3(model.rest_positions, k[3])));
    model.tet_ids.edit().push_back(at.id);
    in.tet_slot[at.id] = t;
    tet_slots.add();
    touch_tet(t);
    model.next_tet_id = std::max(model.next_tet_id, at.id + 1);
  }

  // springs on the touched edges: removed where no tet is left, added where new, and the stiffness of
  // every one recomputed from the tets around it
  auto find_spring = [&](int a, int b) {
    for (const int s : in.vertex_springs[static_cast<std::size_t>(a)]) {
      const int i = model.springs[2 * static_cast<std::size_t>(s)], j = model.springs[2 * static_cast<std::size_t>(s) + 1];
      if ((i == a && j == b) || (i == b && j == a)) return s;
    }
    return -1;
  };
  auto edge_volume = [&](int a, int b) {
    double volume = 0.0;
    bool any = false;
    for (const int t : in.vertex_tets[static_cast<std::size_t>(a)]) {
      const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
      if (k[0] == b || k[1] == b || k[2] == b || k[3] == b) {
        volume += model.tet_volumes[static_cast<std::size_t>(t)];
        any = true;
      }
    }
    return any ? volume : -1.0;
  };
  std::vector<std::uint64_t> edges(touched_edges.begin(), touched_edges.end());
  std::sort(edges.begin(), edges.end());  // a deterministic spring order
  std::vector<std::pair<int, int>> kept_edges;
  for (const std::uint64_t key : edges) {
    const int a = static_cast<int>(key >> 32), b = static_cast<int>(key & 0xffffffffu);
    const double volume = edge_volume(a, b);
    const int s = find_spring(a, b);
    if (volume < 0.0) {
      if (s < 0) continue;
      // no tet left on the edge: its spring goes, the last spring takes its slot
      const int last = model.n_springs() - 1;
      erase_value(in.vertex_springs[static_cast<std::size_t>(a)], s);
      erase_value(in.vertex_springs[static_cast<std::size_t>(b)], s);
      if (s != last)
        for (int e = 0; e < 2; ++e)
          replace_value(in.vertex_springs[static_cast<std::size_t>(model.springs[2 * static_cast<std::size_t>(last) + e])], last, s);
      swap_remove(model.springs, s, 2);
      swap_remove(model.spring_ids, s, 1);
      swap_remove(model.rest_lengths, s, 1);
      swap_remove(model.stiffness, s, 1);
      swap_remove(model.damping, s, 1);
      spring_slots.remove(s);
      continue;
    }
    if (s < 0) {
      const int slot = model.n_springs();
      model.springs.edit().push_back(std::min(a, b));
      model.springs.edit().push_back(std::max(a, b));
      model.spring_ids.edit().push_back(model.next_spring_id++);
      model.rest_lengths.edit().push_back((row3(model.rest_positions, a) - row3(model.rest_positions, b)).norm());
      model.stiffness.edit().push_back(0.0);
      model.damping.edit().push_back(0.0);
      in.vertex_springs[static_cast<std::size_t>(a)].push_back(slot);
      in.vertex_springs[static_cast<std::size_t>(b)].push_back(slot);
      spring_slots.add();
    }
    kept_edges.emplace_back(a, b);
  }
  for (const auto& [a, b] : kept_edges) {
    const int s = find_spring(a, b);
    const double volume = edge_volume(a, b);
    model.stiffness.edit()[static_cast<std::size_t>(s)] = detail::spring_stiffness(o, model.rest_lengths[static_cast<std::size_t>(s)], volume);
  }

  // masses of the touched vertices, from their tets
  std::unordered_set<int> dirty_rows;
  std::unordered_set<int> damping_springs;
  for (const auto& [a, b] : kept_edges) damping_springs.insert(find_spring(a, b));
  for (const int v : touched_vertices) {
    const auto& tets = in.vertex_tets[static_cast<std::size_t>(v)];
    if (tets.empty()) continue;  // a removed vertex
    double volume = 0.0;
    for (const int t : tets) volume += model.tet_volumes[static_cast<std::size_t>(t)];
    const double m = detail::vertex_mass(o, volume);
    model.masses.edit()[static_cast<std::size_t>(v)] = m;
    model.inverse_masses.edit()[static_cast<std::size_t>(v)] = model.fixed[static_cast<std::size_t>(v)] ? 0.0 : 1.0 / m;
    // the damping of every spring at v follows its end masses (the 2-ring of the change)
    for (const int s : in.vertex_springs[static_cast<std::size_t>(v)]) {
      damping_springs.insert(s);
      for (int e = 0; e < 2; ++e) dirty_rows.insert(model.springs[2 * static_cast<std::size_t>(s) + e]);
    }
  }
  for (const int s : damping_springs) {
    const int i = model.springs[2 * static_cast<std::size_t>(s)], j = model.springs[2 * static_cast<std::size_t>(s) + 1];
    model.damping.edit()[static_cast<std::size_t>(s)] =
        detail::spring_damping(o, model.stiffness[static_cast<std::size_t>(s)], model.masses[static_cast<std::size_t>(i)] + model.masses[static_cast<std::size_t>(j)],
                               model.rest_lengths[static_cast<std::size_t>(s)]);
    dirty_rows.insert(i);
    dirty_rows.insert(j);
  }

  // removed vertices (no tet, no spring left): swap-removed in the model and in every state
  bool removed_max_row = false;
  for (const std::uint64_t id : change.removed_vertices) {
    const int v = in.vertex_slot.at(id), last = model.n_vertices() - 1;
    dirty_rows.erase(v);
    removed_max_row = removed_max_row || in.row_stiffness[static_cast<std::size_t>(v)] == in.max_row_stiffness ||
                      in.row_damping[static_cast<std::size_t>(v)] == in.max_row_damping;
    if (v != last) {
      for (const int t : in.vertex_tets[static_cast<std::size_t>(last)])
        for (int a = 0; a < 4; ++a)
          if (model.tets[4 * static_cast<std::size_t>(t) + a] == last) model.tets.edit()[4 * static_cast<std::size_t>(t) + a] = v;
      for (const int s : in.vertex_springs[static_cast<std::size_t>(last)]) {
        std::vector<int>& sp = model.springs.edit();
        int& i = sp[2 * static_cast<std::size_t>(s)];
        int& j = sp[2 * static_cast<std::size_t>(s) + 1];
        (i == last ? i : j) = v;
        if (i > j) std::swap(i, j);
      }
      in.vertex_tets[static_cast<std::size_t>(v)] = std::move(in.vertex_tets[static_cast<std::size_t>(last)]);
      in.vertex_springs[static_cast<std::size_t>(v)] = std::move(in.vertex_springs[static_cast<std::size_t>(last)]);
      in.row_stiffness[static_cast<std::size_t>(v)] = in.row_stiffness[static_cast<std::size_t>(last)];
      in.row_damping[static_cast<std::size_t>(v)] = in.row_damping[static_cast<std::size_t>(last)];
      in.vertex_slot[model.vertex_ids[static_cast<std::size_t>(last)]] = v;
      if (dirty_rows.erase(last)) dirty_rows.insert(v);
      for (int& n : new_vertices)
        if (n == last) n = v;
    }
    in.vertex_tets.pop_back();
    in.vertex_springs.pop_back();
    in.row_stiffness.pop_back();
    in.row_damping.pop_back();
    swap_remove(model.rest_positions, v, 3);
    swap_remove(model.masses, v, 1);
    swap_remove(model.inverse_masses, v, 1);
    swap_remove(model.fixed, v, 1);
    swap_remove(model.vertex_ids, v, 1);
    for (State* s : states) {
      swap_remove(s->positions, v, 3);
      swap_remove(s->velocities, v, 3);
      swap_remove(s->external_forces, v, 3);
    }
    in.vertex_slot.erase(id);
    vertex_slots.remove(v);
  }

  // the stable steps: the Gershgorin rows around the change, then their maxima (a scan of every row
  // only when a row that held a maximum went down or went away)
  bool rescan = false;
  auto update_row = [&](int v) {
    double kb = 0.0, cb = 0.0;
    if (!model.fixed[static_cast<std::size_t>(v)]) detail::gershgorin_row(model, v, in.vertex_springs[static_cast<std::size_t>(v)], kb, cb);
    double& k_old = in.row_stiffness[static_cast<std::size_t>(v)];
    double& c_old = in.row_damping[static_cast<std::size_t>(v)];
    rescan = rescan || (k_old == in.max_row_stiffness && kb < k_old) || (c_old == in.max_row_damping && cb < c_old);
    k_old = kb;
    c_old = cb;
    in.max_row_stiffness = std::max(in.max_row_stiffness, kb);
    in.max_row_damping = std::max(in.max_row_damping, cb);
  };
  for (const int v : dirty_rows) update_row(v);
  rescan = rescan || removed_max_row;
  if (rescan) {
    in.max_row_stiffness = 0.0;
    in.max_row_damping = 0.0;
    for (std::size_t v = 0; v < in.row_stiffness.size(); ++v) {
      in.max_row_stiffness = std::max(in.max_row_stiffness, in.row_stiffness[v]);
      in.max_row_damping = std::max(in.max_row_damping, in.row_damping[v]);
    }
  }
  detail::stable_steps(in.max_row_stiffness, in.max_row_damping, model.dt_undamped, model.dt_damped);

  // the new vertices' positions relaxed, in every state
  if (options.transfer == Transfer::relax && !new_vertices.empty())
    for (State* s : states) relax(model, *s, new_vertices, options.relax_sweeps);

  // workspaces sized anew (scratch: contents need not survive), a new topology for all
  const std::size_t nv3 = 3 * static_cast<std::size_t>(model.n_vertices()), ns = static_cast<std::size_t>(model.n_springs());
  model.topology_id = TopologyId::next();
  for (State* s : states) {
    for (Buffer<double>* b : s->work.vertex_buffers()) b->edit().resize(nv3);
    s->work.spring_directions.edit().resize(3 * ns);
    s->work.spring_lengths.edit().resize(ns);
    s->topology_id = model.topology_id;
  }
  return {vertex_slots.result(), tet_slots.result(), spring_slots.result()};
}

}  // namespace viscera
