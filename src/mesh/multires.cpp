// SPDX-License-Identifier: GPL-3.0-or-later
// Online multiresolution (multires.hpp): the policies that choose what to insert and remove, and the
// path of every change from the live mesh to the model and its states.

#include "viscera/multires.hpp"

#include "viscera/quality.hpp"

#include "../core/adjacency.hpp"
#include "../core/stepping.hpp"

#include <algorithm>
#include <cmath>
#include <iomanip>
#include <map>
#include <queue>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>
#include <utility>

#include <Eigen/Dense>

namespace viscera {

namespace {


// circumcentre of a tet (not finite for a flat one)
Eigen::Vector3d circumcentre(const std::array<Eigen::Vector3d, 4>& p) { return viscera::circumcentre(p[0], p[1], p[2], p[3]); }

double longest_edge(const std::array<Eigen::Vector3d, 4>& p) {
  double l = 0.0;
  for (const auto& e : detail::kTetEdges) l = std::max(l, (p[static_cast<std::size_t>(e[0])] - p[static_cast<std::size_t>(e[1])]).norm());
  return l;
}

Eigen::Vector3d centroid(const std::array<Eigen::Vector3d, 4>& p) { return (p[0] + p[1] + p[2] + p[3]) / 4.0; }



void check_budget(const Budget& b) {
  if (b.max_operations < 0) throw std::invalid_argument("budget: max_operations must be >= 0");
  if (!(b.max_microseconds >= 0.0)) throw std::invalid_argument("budget: max_microseconds must be >= 0");
}

// Every state must be sized for the model's topology (the caller holds the model's lock), before
// the live mesh changes: apply_change would refuse the change after it.
void refuse_unsized(const Model& model, const std::vector<State*>& states) {
  for (const State* s : states) {
    const auto state_guard = lock_ahead(s->lock);
    if (!detail::sized_for(model, *s))
      throw std::invalid_argument("Multiresolution: an attached state was sized for another model or topology (reset it first)");
  }
}

// the floor of an insertion's new edges as a fraction of the local size (NaN or a negative value
// failed at the first insertion, as a bad min_edge the caller never gave; above 1 nothing is inserted)
void check_min_edge_fraction(double f) {
  if (!(std::isfinite(f) && f >= 0.0 && f <= 1.0))
    throw std::invalid_argument("min_edge_fraction must be in [0, 1] (got " + std::to_string(f) + ")");
}

}  // namespace

void AdaptOptions::validate() const {
  if (!(std::isfinite(hysteresis) && hysteresis >= 0.0 && hysteresis <= 10.0))
    throw std::invalid_argument("hysteresis must be in [0, 10]");
  check_min_edge_fraction(min_edge_fraction);
}

void QualityOptions::validate() const {
  if (!bound_at && !(std::isfinite(radius_edge_bound) && radius_edge_bound >= 1.0))
    throw std::invalid_argument("radius_edge_bound must be finite and >= 1 (>= 2 to be sure refinement ends)");
  check_min_edge_fraction(min_edge_fraction);
}

double SizingField::distance(const Eigen::Vector3d& x) const {
  double d = INFINITY;
  for (const Eigen::Vector3d& p : points) d = std::min(d, (x - p).norm());
  for (const Box& b : boxes) d = std::min(d, (x - x.cwiseMax(b.lo).cwiseMin(b.hi)).norm());
  for (const Ball& b : balls) d = std::min(d, std::max(0.0, (x - b.centre).norm() - b.radius));
  return d;
}

double SizingField::at(const Eigen::Vector3d& x) const {
  const double d = distance(x);
  return std::min(h_max, std::isfinite(d) ? h_min + slope * d : h_max);
}

// One call: the mutex, the clock and the budget, the call's transfer options (the Multiresolution's,
// taken under the mutex, with the call's own transfer and ring sweeps where given), and the stats.
class Multiresolution::Call {
 public:
  Call(Multiresolution& m, const Budget& budget, std::optional<Transfer> how = std::nullopt,
       std::optional<int> ring_sweeps = std::nullopt)
      : m_(m), guard_(m), budget_(budget), start_(Clock::now()), transfer_(m.transfer_) {
    check_budget(budget);
    if (how) transfer_.transfer = *how;
    if (ring_sweeps) transfer_.ring_sweeps = *ring_sweeps;
    transfer_.validate();
    std::shared_lock model_guard(m.model_.lock);
    m.refuse_out_of_step();
    refuse_unsized(m.model_, m.states_);
  }
  // whether another operation fits the budget (marks the call incomplete when not)
  bool more() {
    if (stats.interrupted || operations_ >= budget_.max_operations || elapsed() >= budget_.max_microseconds) {
      stats.complete = false;
      return false;
    }
    if (budget_.interrupted && Clock::now() >= next_poll_) {
      next_poll_ = Clock::now() + std::chrono::milliseconds(50);
      if (budget_.interrupted()) {
        stats.interrupted = true;
        stats.complete = false;
        return false;
      }
    }
    return true;
  }
  InsertResult insert(const Eigen::Vector3d& x, LiveMesh::Mode mode, double min_edge = 0.0) {
    ++operations_;
    const Clock::time_point start = Clock::now();
    InsertResult r = m_.mesh_.insert(x, mode, min_edge);
    stats.mesh_microseconds += since(start);
    stats.add(r.status);
    if (r.ok()) {
      const ChangeMaps maps = m_.apply(r.change, transfer_, &stats);
      added_.push_back(r.vertex);
      relaxed_.insert(r.vertex);  // (a new id)
      relax_ids_.push_back(r.vertex);
      targets_.push_back(maps.accelerations);
    }
    return r;
  }
  // Removes vertices together (one, or a group: LiveMesh::remove). A removal refused for the shape of
  // its re-triangulated hole (across the boundary, or a flat tet) waits for the end of the call
  // (retry_blocked), where it is counted if still refused: a later removal of the call may take the
  // vertex that blocks it away.
  // (uncounted: a refusal is the caller's to count)
  enum class Refusal { hole_deferred, uncounted };
  RemoveResult remove(std::span<const std::uint64_t> ids, Refusal refusal = Refusal::hole_deferred) {
    ++operations_;
    // a vertex under an external force keeps it: refused (the force would be lost)
    for (const std::uint64_t id : ids)
      if (m_.mesh_.has_vertex(id) && !m_.mesh_.is_reference(id) && carries_force(id)) {
        if (refusal != Refusal::uncounted) {
          ++stats.has_force;
          ++stats.refused;
        }
        return {};
      }
    const Clock::time_point start = Clock::now();
    RemoveResult r = m_.mesh_.remove(ids);
    stats.mesh_microseconds += since(start);
    const bool hole = r.status == RemoveStatus::boundary_conflict || r.status == RemoveStatus::flat;
    if (r.ok()) {
      stats.removed += static_cast<long>(ids.size());
      collect_ring(m_.apply(r.change, transfer_, &stats));
    } else if (hole && refusal == Refusal::hole_deferred) {
      for (const std::uint64_t id : ids) blocked_.push_back({id, stats.removed, r.status});
    } else if (refusal != Refusal::uncounted) {
      stats.add(r.status);
    }
    return r;
  }
  RemoveResult remove(std::uint64_t id) { return remove(std::span<const std::uint64_t>(&id, 1)); }
  // The call's removals refused for their hole, tried again while that removes any: alone once a
  // removal has come after its last try (before, the mesh around it is the same), then each with the
  // others left among its neighbours, as one group (two boundary vertices near each other can each
  // block the other's removal, and go together). What is still refused is counted, each vertex once,
  // by its last refusal alone.
  void retry_blocked() {
    for (bool progress = true; progress && !blocked_.empty();) {
      progress = false;
      std::vector<Blocked> again = std::exchange(blocked_, {});
      for (std::size_t k = 0; k < again.size(); ++k) {
        if (!m_.mesh_.has_vertex(again[k].id)) continue;  // gone with a group
        if (again[k].removed == stats.removed) {
          blocked_.push_back(again[k]);
        } else if (!more()) {
          blocked_.insert(blocked_.end(), again.begin() + static_cast<std::ptrdiff_t>(k), again.end());
          break;
        } else {
          progress = remove(again[k].id).ok() || progress;
        }
      }
      if (progress) continue;
      if (!more()) break;
      again = std::exchange(blocked_, {});
      std::vector<std::uint64_t> left;
      for (const Blocked& b : again) left.push_back(b.id);
      std::sort(left.begin(), left.end());
      for (const Blocked& b : again) {
        if (!m_.mesh_.has_vertex(b.id)) continue;  // gone with an earlier group
        std::vector<std::uint64_t> group{b.id};
        for (const std::uint64_t n : m_.mesh_.neighbours(b.id))
          if (std::binary_search(left.begin(), left.end(), n)) group.push_back(n);
        if (group.size() > 1 && more() && remove(group, Refusal::uncounted).ok()) {
          progress = true;
          continue;
        }
        blocked_.push_back({b.id, stats.removed, b.status});
      }
    }
    std::map<std::uint64_t, RemoveStatus> refused;
    for (const Blocked& b : blocked_)
      if (m_.mesh_.has_vertex(b.id)) refused[b.id] = b.status;
    blocked_.clear();
    for (const auto& [id, status] : refused) stats.add(status);
  }
  // a removal's ring, each vertex with the acceleration of its first change in this call
  void collect_ring(const ChangeMaps& maps) {
    const std::size_t nr = maps.ring.size();
    rings_ = rings_ || nr > 0;
    for (std::size_t k = 0; k < nr; ++k) {
      if (!relaxed_.insert(maps.ring[k]).second) continue;
      relax_ids_.push_back(maps.ring[k]);
      std::vector<Eigen::Vector3d> per_state;
      for (std::size_t s = 0; s < m_.states_.size() && s * nr + k < maps.ring_accelerations.size(); ++s)
        per_state.push_back(maps.ring_accelerations[s * nr + k]);
      targets_.push_back(std::move(per_state));
    }
  }
  OperationStats finish() {
    retry_blocked();
    // the vertices this call added and the rings of its removals, relaxed together (each change relaxed
    // its own alone); not after an interrupt, which asks to stop now (that relaxation grows with the
    // call's work: after seconds of insertions it would keep Ctrl-C waiting)
    const long changes = stats.inserted + stats.split + stats.removed;
    if (transfer_.transfer == Transfer::relax && changes > 1 && transfer_.batch_sweeps > 0 && !stats.interrupted) {
      const std::size_t ns = m_.states_.size(), nv = relax_ids_.size();
      std::vector<Eigen::Vector3d> accelerations(ns * nv, Eigen::Vector3d::Zero());
      for (std::size_t k = 0; k < nv; ++k)
        for (std::size_t s = 0; s < ns && s < targets_[k].size(); ++s) accelerations[s * nv + k] = targets_[k][s];
      // (a batch that holds rings never leaves more energy than the changes did, as a ring's own
      // relaxation: each change's relaxation stays where the batch is undone)
      const LockHolds held = relax_vertices(m_.model_, m_.states_, relax_ids_, accelerations, transfer_.batch_sweeps, rings_);
      stats.locked_microseconds += held.total_microseconds;
      stats.longest_lock_microseconds = std::max(stats.longest_lock_microseconds, held.longest_microseconds);
    }
    stats.added_vertices = added_;
    stats.microseconds = elapsed();
    return stats;
  }
  OperationStats stats;

 private:
  using Clock = std::chrono::steady_clock;
  static double since(Clock::time_point t) { return std::chrono::duration<double, std::micro>(Clock::now() - t).count(); }
  double elapsed() const { return since(start_); }
  bool carries_force(std::uint64_t id) {
    std::shared_lock model_guard(m_.model_.lock);
    const auto slot = m_.model_.incidence.vertex_slot.find(id);
    if (slot == m_.model_.incidence.vertex_slot.end()) return false;
    for (State* s : m_.states_) {
      const auto state_guard = lock_ahead(s->lock);
      if (!detail::sized_for(m_.model_, *s)) return false;  // (apply_change refuses it, and says why)
      for (int c = 0; c < 3; ++c)
        if (s->external_forces[3 * static_cast<std::size_t>(slot->second) + c] != 0.0) return true;
    }
    return false;
  }
  Multiresolution& m_;
  Held guard_;
  Budget budget_;
  Clock::time_point start_;
  Clock::time_point next_poll_ = start_ + std::chrono::milliseconds(50);
  TransferOptions transfer_;
  long operations_ = 0;
  std::vector<std::uint64_t> added_;                  // vertices inserted by this call
  // its removals refused for their hole, not counted yet: with stats.removed then, and the reason
  struct Blocked {
    std::uint64_t id;
    long removed;
    RemoveStatus status;
  };
  std::vector<Blocked> blocked_;
  // the vertices its changes relaxed (inserted ones, removals' rings), each once, and the accelerations
  // they were first relaxed to, per state
  std::vector<std::uint64_t> relax_ids_;
  std::vector<std::vector<Eigen::Vector3d>> targets_;
  std::unordered_set<std::uint64_t> relaxed_;
  bool rings_ = false;  // relax_ids_ holds a removal's ring
};

Multiresolution::Multiresolution(Model& model, std::vector<State*> states, const LiveMeshOptions& mesh_options,
                                 const TransferOptions& transfer_options)
    : transfer_(transfer_options), model_(model), states_(std::move(states)), mesh_(model, mesh_options) {
  for (std::size_t i = 0; i < states_.size(); ++i) {
    if (states_[i] == nullptr) throw std::invalid_argument("Multiresolution: a state is null");
    for (std::size_t j = 0; j < i; ++j)  // (a change would carry it twice)
      if (states_[j] == states_[i]) throw std::invalid_argument("Multiresolution: a state is given twice");
  }
  transfer_.validate();
  {  // (as attach: one of another model was taken, and refused only by the first call)
    std::shared_lock model_guard(model_.lock);
    refuse_unsized(model_, states_);
  }
  {
    std::shared_lock model_guard(model_.lock);
    topology_ = model_.topology_id;
  }
  const MeshChange initial = mesh_.initial_change();
  if (!initial.empty()) apply(initial, transfer_);
}

TransferOptions Multiresolution::transfer() const {
  const Held guard(*this);
  return transfer_;
}

void Multiresolution::set_transfer(const TransferOptions& options) {
  options.validate();
  const Held guard(*this);
  transfer_ = options;
}

// A tet whose refinement point was refused is not retried until a change destroys it: for a reason
// no size lifts (flat, outside, boundary conflict, duplicate) whatever the minimum edge asked, for a
// vertex too close while the minimum edge asked is not below the refused one.
void Multiresolution::remember_refusal(std::uint64_t tet, InsertStatus status, double min_edge) {
  stuck_[tet] = status == InsertStatus::too_close ? min_edge : 0.0;
}

bool Multiresolution::stuck(std::uint64_t tet, double min_edge) const {
  const auto found = stuck_.find(tet);
  return found != stuck_.end() && min_edge >= found->second;
}

// A Multiresolution's calls go on only from the topology its last change left, and with its live mesh
// in step with the model (the caller holds the model's lock).
void Multiresolution::refuse_out_of_step() const {
  if (!failed_.empty())
    throw std::logic_error("Multiresolution: its live mesh made a change that the model refused (" + failed_ +
                           "), so the two differ; the model is as before that change: make a new Multiresolution");
  if (model_.topology_id != topology_)
    throw std::logic_error("Multiresolution: the model's mesh was changed elsewhere (change_mesh, or apply_change or renumber outside this Multiresolution); make a new Multiresolution");
}

ChangeMaps Multiresolution::apply(const MeshChange& change, const TransferOptions& options, OperationStats* stats) {
  const auto start = std::chrono::steady_clock::now();
  {  // (changed during this call, by a callback of the caller's: apply_change refused its ids as not new)
    std::shared_lock model_guard(model_.lock);
    refuse_out_of_step();
  }
  ChangeMaps maps;
  try {
    maps = apply_change(model_, states_, change, options);
  } catch (const std::exception& error) {
    // the live mesh has made the change (a refusal of apply_change's checks, which come before it changes
    // anything, or memory): every later call is refused, where it went on with the two out of step
    failed_ = error.what();
    throw;
  }
  if (stats) {
    stats->model_microseconds += std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();
    stats->locked_microseconds += maps.locked_microseconds + maps.targets_microseconds + maps.relaxation.total_microseconds;
    stats->longest_lock_microseconds = std::max({stats->longest_lock_microseconds, maps.locked_microseconds,
                                                 maps.targets_microseconds, maps.relaxation.longest_microseconds});
  }
  for (const std::uint64_t id : change.removed_tets) stuck_.erase(id);
  topology_ = model_.topology_id;
  if (on_change) on_change(change, maps);
  return maps;
}

ChangeMaps Multiresolution::renumber() {
  const Held guard(*this);
  {
    std::shared_lock model_guard(model_.lock);
    refuse_out_of_step();
  }
  ChangeMaps maps = viscera::renumber(model_, states_);
  topology_ = model_.topology_id;
  if (on_change) on_change(MeshChange{}, maps);
  return maps;
}

void Multiresolution::reserve(long vertices, long tets) {
  const Held guard(*this);
  {
    std::shared_lock model_guard(model_.lock);
    refuse_out_of_step();
  }
  const auto follow = [&] {  // the new topology (also of a reserve that failed part of the way)
    if (model_.topology_id == topology_) return;
    topology_ = model_.topology_id;
    if (on_change) on_change(MeshChange{}, ChangeMaps{});
  };
  try {
    viscera::reserve(model_, states_, vertices, tets);
  } catch (...) {
    follow();
    throw;
  }
  follow();
}

void Multiresolution::attach(State& state) {
  const Held guard(*this);
  if (std::find(states_.begin(), states_.end(), &state) == states_.end()) {
    {
      std::shared_lock model_guard(model_.lock);
      const auto state_guard = lock_ahead(state.lock);
      if (!detail::sized_for(model_, state))
        throw std::invalid_argument("attach: the state was sized for another model or topology (reset it first)");
      // the room the model's arrays have (a reserve() before), so that the first change does not copy
      // this state's arrays under the model's lock; not for an array a view holds (it would move under
      // the view, in the same topology: that one's first growth copies it, as before)
      const std::size_t nv = model_.rest_positions.capacity() / 3, ns = model_.stiffness.capacity();
      const auto arrays = detail::state_arrays(state);
      for (std::size_t a = 0; a < detail::kStateArrays; ++a) arrays[a]->reserve_unviewed(detail::state_array_size(a, nv, ns));
    }
    states_.push_back(&state);
  }
}

void Multiresolution::detach(const State& state) {
  const Held guard(*this);
  states_.erase(std::remove(states_.begin(), states_.end(), &state), states_.end());
}

std::vector<State*> Multiresolution::states() const {
  const Held guard(*this);
  return states_;
}

OperationStats Multiresolution::insert(std::span<const Eigen::Vector3d> points, const Budget& budget, LiveMesh::Mode mode,
                                       std::optional<Transfer> how, double min_edge) {
  for (const Eigen::Vector3d& p : points)
    if (!p.allFinite()) throw std::invalid_argument("insert: a point is not finite");
  if (!(std::isfinite(min_edge) && min_edge >= 0.0)) throw std::invalid_argument("insert: min_edge must be finite and >= 0 [m]");
  Call call(*this, budget, how);
  for (const Eigen::Vector3d& p : points) {
    if (!call.more()) break;
    call.insert(p, mode, min_edge);
  }
  return call.finish();
}

OperationStats Multiresolution::remove(std::span<const std::uint64_t> ids, const Budget& budget,
                                       std::optional<int> ring_sweeps) {
  Call call(*this, budget, std::nullopt, ring_sweeps);
  for (const std::uint64_t id : ids) {
    if (!call.more()) break;
    call.remove(id);
  }
  return call.finish();
}

OperationStats Multiresolution::refine_region(const Eigen::Vector3d& centre, double radius, double h, const Budget& budget) {
  if (!centre.allFinite()) throw std::invalid_argument("refine_region: the centre is not finite");
  if (!(std::isfinite(radius) && radius >= 0.0)) throw std::invalid_argument("refine_region: radius must be finite and >= 0 [m]");
  if (!(std::isfinite(h) && h > 0.0)) throw std::invalid_argument("refine_region: h must be finite and positive [m]");
  SizingField field;
  field.h_min = h;
  field.balls.push_back({centre, radius});
  AdaptOptions options;
  options.coarsen = false;
  return adapt(field, options, budget);
}

OperationStats Multiresolution::refine_quality(const QualityOptions& options, const Budget& budget) {
  options.validate();
  auto bound = [&](const Eigen::Vector3d& x) {
    if (!options.bound_at) return options.radius_edge_bound;
    const double b = options.bound_at(x);  // (NaN refined nothing in silence; 0 refined until the budget ran out)
    if (!(std::isfinite(b) && b >= 1.0))
      throw std::invalid_argument("refine_quality: bound_at returned " + std::to_string(b) + ", not a finite bound >= 1");
    return b;
  };
  Call call(*this, budget);
  // the worst tets first
  std::priority_queue<std::pair<double, std::uint64_t>> queue;
  auto consider = [&](const LiveTet& t) {
    const double r = radius_edge_ratio(t.points[0], t.points[1], t.points[2], t.points[3]), b = bound(centroid(t.points));
    if (std::isfinite(r) && r > b && !stuck(t.id, options.min_edge_fraction * longest_edge(t.points)))
      queue.push({r / b, t.id});
  };
  mesh_.for_each_tet(consider);
  while (!queue.empty()) {
    if (!call.more()) break;
    const std::uint64_t id = queue.top().second;
    queue.pop();
    LiveTet t;
    if (!mesh_.find_tet(id, t)) continue;  // gone meanwhile
    const Eigen::Vector3d c = circumcentre(t.points);
    if (!c.allFinite()) continue;
    // no new edge shorter than a fraction of the tet's longest (its circumcentre is at least half
    // the longest edge from every vertex; a face split near a vertex is refused)
    const double min_edge = options.min_edge_fraction * longest_edge(t.points);
    const InsertResult r = call.insert(c, LiveMesh::Mode::refinement, min_edge);
    if (!r.ok()) remember_refusal(id, r.status, min_edge);
    for (const AddedTet& added : r.change.added_tets)
      if (mesh_.find_tet(added.id, t)) consider(t);
  }
  return call.finish();
}

OperationStats Multiresolution::adapt(const SizingField& field, const AdaptOptions& options, const Budget& budget,
                                      std::optional<int> ring_sweeps) {
  if (!(std::isfinite(field.h_min) && field.h_min > 0.0)) throw std::invalid_argument("sizing field: h_min must be finite and positive [m]");
  if (!(field.h_max >= field.h_min)) throw std::invalid_argument("sizing field: h_max must be >= h_min [m]");
  if (field.h_min < mesh_.options().min_edge_length) {  // (it refined towards edges it cannot make: 1e8 vertices)
    std::ostringstream m;
    m << "sizing field: h_min " << field.h_min << " m is below the live mesh's min_edge_length "
      << mesh_.options().min_edge_length << " m, which no edge gets shorter than";
    throw std::invalid_argument(m.str());
  }
  if (!(std::isfinite(field.slope) && field.slope >= 0.0)) throw std::invalid_argument("sizing field: slope must be finite and >= 0");
  for (const auto& p : field.points)
    if (!p.allFinite()) throw std::invalid_argument("sizing field: a point is not finite");
  for (const auto& b : field.boxes)
    if (!b.lo.allFinite() || !b.hi.allFinite() || (b.lo.array() > b.hi.array()).any())
      throw std::invalid_argument("sizing field: a box needs finite corners lo <= hi");
  for (const auto& b : field.balls)
    if (!b.centre.allFinite() || !(std::isfinite(b.radius) && b.radius >= 0.0))
      throw std::invalid_argument("sizing field: a ball needs a finite centre and radius >= 0");
  options.validate();
  const double up = 1.0 + options.hysteresis;
  Call call(*this, budget, std::nullopt, ring_sweeps);
  if (options.refine) {
    // tets whose longest edge is above (1 + eta) h: their circumcentres, the most oversized first
    std::priority_queue<std::pair<double, std::uint64_t>> queue;
    auto consider = [&](const LiveTet& t) {
      const double h = field.at(centroid(t.points));
      const double ratio = longest_edge(t.points) / h;
      if (ratio > up && !stuck(t.id, options.min_edge_fraction * h)) queue.push({ratio, t.id});
    };
    // The tets the field asks for, about, refused above kMaxAdaptTets before anything changes (a ball
    // of 1 m at h just above the floor ran on for 1e8 tets, its memory growing): a refined tet has its
    // longest edge within (1 + eta) h, so at most the volume of the regular tet of that edge,
    // (1 + eta)^3 h^3 / (6 sqrt 2); over each tet to refine now, with h the largest at its corners and
    // centroid (so an estimate from below where h is smaller in between).
    double asked = 0.0;
    mesh_.for_each_tet([&](const LiveTet& t) {
      const Eigen::Vector3d c = centroid(t.points);
      const double h = field.at(c), ratio = longest_edge(t.points) / h;
      if (!(ratio > up) || stuck(t.id, options.min_edge_fraction * h)) return;
      queue.push({ratio, t.id});
      double most = h;
      for (const Eigen::Vector3d& p : t.points) most = std::max(most, field.at(p));
      most *= up;
      asked += std::abs(signed_volume(t.points[0], t.points[1], t.points[2], t.points[3])) * 6.0 * std::sqrt(2.0) / (most * most * most);
    });
    if (asked > kMaxAdaptTets) {
      std::ostringstream m;
      m << "sizing field: it asks for about " << std::setprecision(3) << asked << " tets, more than " << kMaxAdaptTets
        << ": raise h_min (" << field.h_min << " m) or the slope, or shrink its regions";
      throw std::invalid_argument(m.str());
    }
    while (!queue.empty()) {
      if (!call.more()) break;
      const std::uint64_t id = queue.top().second;
      queue.pop();
      LiveTet t;
      if (!mesh_.find_tet(id, t)) continue;
      Eigen::Vector3d c = circumcentre(t.points);
      InsertResult r;
      // no new edge shorter than a fraction of the target size there (a circumcentre is at least
      // (1 + eta) h / 2 from every vertex; a face split near a vertex is refused)
      const double min_edge = options.min_edge_fraction * field.at(centroid(t.points));
      if (c.allFinite()) r = call.insert(c, LiveMesh::Mode::refinement, min_edge);
      // a boundary tet whose circumcentre lies outside: its centroid, by the same rule (a centroid
      // in a boundary face's diametral ball splits the face: inserted as a plain point, it made flat
      // tets under the boundary, 71 with min height / longest edge < 0.01 in the organ's 9 mm high
      // mesh, against 31)
      if (!r.ok() && r.status == InsertStatus::outside && call.more())
        r = call.insert(centroid(t.points), LiveMesh::Mode::refinement, min_edge);
      if (!r.ok()) remember_refusal(id, r.status, min_edge);
      for (const AddedTet& added : r.change.added_tets)
        if (mesh_.find_tet(added.id, t)) consider(t);
    }
  }
  if (options.coarsen && call.stats.complete) {
    // non-reference vertices whose longest edge is below h / (1 + eta), the finest first
    std::vector<std::pair<double, std::uint64_t>> candidates;
    for (const std::uint64_t id : mesh_.non_reference_vertices()) {
      const double ratio = mesh_.longest_edge(id) / field.at(mesh_.position(id));
      if (ratio < 1.0 / up) candidates.push_back({ratio, id});
    }
    std::sort(candidates.begin(), candidates.end());
    for (const auto& [ratio, id] : candidates) {
      if (!call.more()) break;
      if (!mesh_.has_vertex(id) || mesh_.longest_edge(id) / field.at(mesh_.position(id)) >= 1.0 / up) continue;
      call.remove(id);
    }
  }
  return call.finish();
}

void Multiresolution::validate() const {
  const Held guard(*this);
  mesh_.validate();
  std::shared_lock model_guard(model_.lock);
  auto fail = [](const std::string& what) { throw std::logic_error("multiresolution invalid: " + what); };
  if (model_.n_vertices() != mesh_.n_vertices() || model_.n_tets() != mesh_.n_tets())
    fail("the model's counts differ from the live mesh's");
  std::unordered_map<std::uint64_t, int> slot;
  for (int v = 0; v < model_.n_vertices(); ++v) {
    const std::uint64_t id = model_.vertex_ids[static_cast<std::size_t>(v)];
    slot[id] = v;
    if (!mesh_.has_vertex(id)) fail("model vertex " + std::to_string(id) + " is not in the live mesh");
    const Eigen::Vector3d x = mesh_.position(id);
    for (int c = 0; c < 3; ++c)
      if (model_.rest_positions[3 * static_cast<std::size_t>(v) + static_cast<std::size_t>(c)] != x[c]) fail("rest position of vertex " + std::to_string(id));
  }
  for (int t = 0; t < model_.n_tets(); ++t) {
    LiveTet live;
    if (!mesh_.find_tet(model_.tet_ids[static_cast<std::size_t>(t)], live)) fail("model tet is not in the live mesh");
    std::array<std::uint64_t, 4> a, b;
    for (int k = 0; k < 4; ++k) {
      a[static_cast<std::size_t>(k)] = model_.vertex_ids[static_cast<std::size_t>(model_.tets[4 * static_cast<std::size_t>(t) + static_cast<std::size_t>(k)])];
      b[static_cast<std::size_t>(k)] = live.vertices[static_cast<std::size_t>(k)];
    }
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    if (a != b) fail("model tet " + std::to_string(model_.tet_ids[static_cast<std::size_t>(t)]) + " has other vertices than the live one");
  }
}

}  // namespace viscera
