// SPDX-License-Identifier: GPL-3.0-or-later
// A local change of the rest mesh applied to a model and its states (see change.hpp).

#include "viscera/change.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <mutex>
#include <shared_mutex>
#include <span>
#include <sstream>
#include <stdexcept>

#include <unistd.h>

#include <Eigen/Dense>

#include "adjacency.hpp"
#include "names.hpp"
#include "parameters.hpp"
#include "stepping.hpp"
#include "tet_terms.hpp"

namespace viscera {

namespace {

// how far an added vertex's weights may stray from [0, 1], and its rest position from theirs (of
// the sources' extent): rounding, not extrapolation
constexpr double kWeightTolerance = 1e-6;
// the index in kTetEdges of the edge between corners a and b of a tet
constexpr int kLocalEdge[4][4] = {{-1, 0, 1, 2}, {0, -1, 3, 4}, {1, 3, -1, 5}, {2, 4, 5, -1}};

constexpr detail::NameTable<Transfer, 2> kTransfers{{{"interpolate", Transfer::interpolate}, {"relax", Transfer::relax}}};


[[noreturn]] void refuse(const std::string& what) { throw std::invalid_argument("apply_change: " + what); }

std::uint64_t edge_key(int a, int b) {
  if (a > b) std::swap(a, b);
  return (static_cast<std::uint64_t>(static_cast<std::uint32_t>(a)) << 32) | static_cast<std::uint32_t>(b);
}

// Per-slot marks with a generation stamp: O(1) to mark a slot, to test it, and to clear them all.
class Marks {
 public:
  void next() {
    if (++stamp_ == 0) {  // wrapped: clear for real
      std::fill(mark_.begin(), mark_.end(), 0u);
      stamp_ = 1;
    }
  }
  // marks slot i; true if it was not marked yet
  [[gnu::always_inline]] bool mark(std::size_t i) {
    if (i >= mark_.size()) [[unlikely]] grow(i);
    if (mark_[i] == stamp_) return false;
    mark_[i] = stamp_;
    return true;
  }
  [[gnu::always_inline]] bool marked(std::size_t i) const { return i < mark_.size() && mark_[i] == stamp_; }

 private:
  [[gnu::noinline]] void grow(std::size_t i) { mark_.resize(std::max<std::size_t>(2 * i + 1, 64), 0u); }
  std::vector<std::uint32_t> mark_;
  std::uint32_t stamp_ = 0;
};

// A set of 64-bit keys for the edges or tets a change touches: open addressing, cleared by a stamp,
// with the keys kept in the order they first came (a sort of random keys costs more than the change
// itself). Small, so it stays in cache where per-slot Marks over all the tets would miss on each test.
class KeySet {
 public:
  void clear() {
    keys_.clear();
    if (++stamp_ == 0) {
      std::fill(stamps_.begin(), stamps_.end(), 0u);
      stamp_ = 1;
    }
  }
  [[gnu::always_inline]] void insert(std::uint64_t key) {
    if (2 * (keys_.size() + 1) > slots_.size()) [[unlikely]] grow();
    const std::size_t mask = slots_.size() - 1;
    for (std::size_t i = hash(key) & mask;; i = (i + 1) & mask) {
      if (stamps_[i] != stamp_) {
        stamps_[i] = stamp_;
        slots_[i] = key;
        keys_.push_back(key);
        return;
      }
      if (slots_[i] == key) return;
    }
  }
  const std::vector<std::uint64_t>& keys() const { return keys_; }

 private:
  static std::size_t hash(std::uint64_t k) { return static_cast<std::size_t>((k * 0x9E3779B97F4A7C15ull) >> 17); }
  [[gnu::noinline]] void grow() {
    const std::size_t n = slots_.empty() ? 1024 : 2 * slots_.size();
    slots_.assign(n, 0);
    stamps_.assign(n, 0u);
    stamp_ = 1;
    const std::vector<std::uint64_t> keys = std::move(keys_);
    keys_.clear();
    for (const std::uint64_t k : keys) insert(k);
  }
  std::vector<std::uint64_t> slots_, keys_;
  std::vector<std::uint32_t> stamps_;
  std::uint32_t stamp_ = 0;
};

// Follows slots through swap-removes and appends, to report them as SlotChanges.
class SlotTracker {
 public:
  SlotTracker(int size, Marks& marks, std::vector<int>& origins) : size_(size), marks_(marks), origins_(origins) {
    marks_.next();
    touched_.clear();
  }
  // the element at `slot` is removed and the last one takes its place
  void remove(int slot) {
    const int last = size_ - 1;
    const int origin = origin_of(slot);
    if (origin >= 0) removed_.push_back(origin);
    if (slot != last) set(slot, origin_of(last));
    --size_;
  }
  void add() { set(size_++, -1); }
  // the element at `slot` is removed and a new one takes its place
  void replace(int slot) {
    const int origin = origin_of(slot);
    if (origin >= 0) removed_.push_back(origin);
    set(slot, -1);
  }
  SlotChanges result() const {
    SlotChanges out;
    out.removed = removed_;
    for (const int now : touched_) {
      if (now >= size_) continue;  // gone (the list shrank past it)
      const int origin = origins_[static_cast<std::size_t>(now)];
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
  int origin_of(int slot) const { return marks_.marked(static_cast<std::size_t>(slot)) ? origins_[static_cast<std::size_t>(slot)] : slot; }
  void set(int slot, int origin) {
    const auto i = static_cast<std::size_t>(slot);
    if (marks_.mark(i)) touched_.push_back(slot);
    if (i >= origins_.size()) origins_.resize(std::max<std::size_t>(2 * i + 1, 64));
    origins_[i] = origin;
  }
  int size_;
  Marks& marks_;
  std::vector<int>& origins_;  // slot now -> slot before (-1: new), valid where marked
  std::vector<int> touched_;
  std::vector<int> removed_;
};

template <class T>
void sort_unique(std::vector<T>& v) {
  std::sort(v.begin(), v.end());
  v.erase(std::unique(v.begin(), v.end()), v.end());
}

// scratch lists of apply_change, kept between calls (per thread) so that a change allocates only
// when it is larger than any before
struct Scratch {
  std::vector<int> vertices, rows, damping, new_vertices;
  std::vector<std::uint64_t> ids;
  std::vector<std::pair<int, int>> counts;
  std::vector<int> kept;                         // spring slots of the touched edges that stay
  std::vector<double> kept_volume, kept_fitted;  // with their tets' summed volumes and fitted shares
  Marks kept_marks;                              // where kept_index holds a slot's place in kept
  std::vector<int> kept_index;                   // per spring slot (-1: moved away)
  Marks vertex_marks, spring_marks, row_marks;                  // dedupe of touched slots
  Marks vertex_slots, tet_slots, spring_slots;                  // the slot trackers'
  std::vector<int> vertex_origins, tet_origins, spring_origins;
  KeySet edge_set;
  Marks count_marks;
  std::vector<long> tet_counts;  // per vertex slot, where count_marks marks it
  KeySet tet_set;                // dedupe of the tets whose own terms add to the rows or accelerations
  std::vector<double> row_sums, damping_row_sums;  // per vertex slot: a row's bounds being summed
  // resolved by check_change: the removed tets' slots, and the added tets' corners (4 each: the slot
  // of a kept vertex, or -1 - k for added vertex k)
  std::vector<int> removed_tet_slots, added_tet_corners;
  std::vector<int> holes;                    // slots of removed elements, ascending, for the added ones
  std::vector<int> gone;                     // spring slots whose edge has no tet left
  std::vector<std::uint64_t> fresh_edges;    // edges that get a spring (slot pairs, as edge_key)
  std::vector<double> fresh_volume, fresh_fitted;
  std::vector<double> saved_positions;       // a relaxation's vertices, where it found them
};
// (not inlined: inlined, the compiler recomputed the thread-local's address at each of its uses,
// a call to __tls_get_addr each: about 3 % of an insertion)
[[gnu::noinline]] Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

// row v of the block-Gershgorin bounds of the springs around v, as detail::spectral_rows, with the off-diagonal factors
// 1/sqrt(m_i m_j) as products of the kept 1/sqrt(m) (equal to rounding)
void row_bounds(const Model& model, int v, double& kb, double& cb) {
  const Incidence& in = model.incidence;
  const double* scale = in.row_scale.data();
  const int* springs = model.springs.data();
  const double* k = model.stiffness.data();
  const double* c = model.damping.data();
  const double diagonal = 1.0 / model.masses[static_cast<std::size_t>(v)];
  double ks = 0.0, cs = 0.0;
  for (const int s : in.vertex_springs[static_cast<std::size_t>(v)]) {
    const auto q = static_cast<std::size_t>(s);
    const double w = diagonal + scale[springs[2 * q]] * scale[springs[2 * q + 1]];
    ks += k[q] * w;
    cs += c[q] * w;
  }
  kb = ks;
  cb = cs;
}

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
void swap_remove(std::vector<T>& v, int slot, std::size_t width) {
  if (v.empty()) return;  // (an array the model's rule leaves empty)
  const std::size_t last = v.size() / width - 1, s = static_cast<std::size_t>(slot);
  if (s != last)
    for (std::size_t c = 0; c < width; ++c) v[width * s + c] = v[width * last + c];
  v.resize(width * last);
}
template <class T>
void swap_remove(Buffer<T>& buffer, int slot, std::size_t width) {
  swap_remove(buffer.edit(), slot, width);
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
  in.row_stiffness.clear();
  in.row_damping.clear();
  in.row_scale.assign(static_cast<std::size_t>(nv), 0.0);
  in.tet_row_weights.clear();
  if (tet_terms_view(model).any()) {
    in.tet_row_weights.resize(kRowWeights * static_cast<std::size_t>(nt));
    for (int t = 0; t < nt; ++t) tet_row_weights(model, t, in.tet_row_weights.data() + kRowWeights * static_cast<std::size_t>(t));
  }
  std::vector<double> kb, cb;
  spectral_rows(model, kb, cb);
  for (int v = 0; v < nv; ++v) {
    const auto i = static_cast<std::size_t>(v);
    if (!model.fixed[i]) in.row_scale[i] = 1.0 / std::sqrt(model.masses[i]);
    in.row_stiffness.set(i, kb[i]);
    in.row_damping.set(i, cb[i]);
  }
  in.built = true;
}

}  // namespace detail

namespace {

// whether vertex slot v carries an external force in any of the states
bool loaded(std::span<State* const> states, int v) {
  for (const State* s : states)
    for (int c = 0; c < 3; ++c)
      if (s->external_forces[3 * static_cast<std::size_t>(v) + static_cast<std::size_t>(c)] != 0.0) return true;
  return false;
}

// the checks of a change, before anything is touched
void check_change(const Model& model, std::span<State* const> states, const MeshChange& change) {
  const Incidence& in = model.incidence;
  Scratch& tmp = scratch();
  for (const State* s : states) {
    if (s == nullptr) refuse("a state is null");
    if (!detail::sized_for(model, *s)) refuse("a state was sized for another model or topology (reset it first)");
  }
  auto repeats = [&](const auto& ids) {
    tmp.ids.assign(ids.begin(), ids.end());
    std::sort(tmp.ids.begin(), tmp.ids.end());
    return std::adjacent_find(tmp.ids.begin(), tmp.ids.end()) != tmp.ids.end();
  };
  auto removed_vertex = [&](std::uint64_t id) {
    return std::find(change.removed_vertices.begin(), change.removed_vertices.end(), id) != change.removed_vertices.end();
  };
  // vertices: removed ones exist; added ids new (ids are handed out in order and never reused, so
  // an id at or above next_vertex_id is in no model), sources kept, weights summing to 1
  if (repeats(change.removed_vertices)) refuse("a removed vertex is given twice");
  for (const std::uint64_t id : change.removed_vertices)
    if (!in.vertex_slot.count(id)) refuse("removed vertex id " + std::to_string(id) + " is not in the model");
  if (change.added_vertices.size() > 1) {
    std::vector<std::uint64_t> added_ids;
    for (const AddedVertex& v : change.added_vertices) added_ids.push_back(v.id);
    if (repeats(added_ids)) refuse("an added vertex id repeats");
  }
  for (const AddedVertex& v : change.added_vertices) {
    if (v.id == kNoId || v.id < model.next_vertex_id) refuse("added vertex id " + std::to_string(v.id) + " is not new (ids are never reused)");
    if (!v.rest_position.allFinite()) refuse("added vertex " + std::to_string(v.id) + " has a non-finite rest position");
    double sum = 0.0;
    int used = 0;
    for (int a = 0; a < 4; ++a) {
      const std::uint64_t src = v.sources[static_cast<std::size_t>(a)];
      if (src == kNoId) continue;
      if (!in.vertex_slot.count(src) || removed_vertex(src))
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
    // barycentric: no weight outside [0, 1], and the sources' rest positions so weighted give the
    // vertex's (weights of 100 and -99 placed a vertex 2.5 m outside a 0.1 m body, in silence)
    Eigen::Vector3d at = Eigen::Vector3d::Zero();
    double extent = 0.0, magnitude = 0.0;
    for (int a = 0; a < 4; ++a) {
      const std::uint64_t src = v.sources[static_cast<std::size_t>(a)];
      if (src == kNoId) continue;
      const double w = v.weights[static_cast<std::size_t>(a)];
      if (w < -kWeightTolerance || w > 1.0 + kWeightTolerance) {
        std::ostringstream s;
        s << "added vertex " << v.id << " has weight " << w << " for source " << src
          << ", outside [0, 1] (its sources must be the corners of a tet around it)";
        refuse(s.str());
      }
      const Eigen::Vector3d x = row3(model.rest_positions, in.vertex_slot.find(src)->second);
      at += w * x;
      extent = std::max(extent, (x - v.rest_position).norm());
      magnitude = std::max(magnitude, x.norm());
    }
    // (and the round-off of the coordinates themselves: a body 1e8 m from the origin has 1.5e-8 m of it,
    // above 1e-6 of a 2 cm edge)
    magnitude = std::max(magnitude, v.rest_position.norm());
    const double tolerance = kWeightTolerance * extent + 64.0 * std::numeric_limits<double>::epsilon() * magnitude;
    if (!((at - v.rest_position).norm() <= tolerance)) {
      std::ostringstream s;
      s << "added vertex " << v.id << " is " << (at - v.rest_position).norm()
        << " m from where its weights place it among its sources (rest positions)";
      refuse(s.str());
    }
  }
  // tets: removed ones exist, added ones new, on kept or added vertices, positively oriented
  if (repeats(change.removed_tets)) refuse("a removed tet is given twice");
  tmp.counts.clear();  // (kept vertex slot, +-1) for each tet it loses or gains
  tmp.removed_tet_slots.clear();
  tmp.added_tet_corners.clear();
  for (const std::uint64_t id : change.removed_tets) {
    const auto found = in.tet_slot.find(id);
    if (found == in.tet_slot.end()) refuse("removed tet id " + std::to_string(id) + " is not in the model");
    tmp.removed_tet_slots.push_back(found->second);
    for (int a = 0; a < 4; ++a) tmp.counts.emplace_back(model.tets[4 * static_cast<std::size_t>(found->second) + a], -1);
  }
  {
    std::vector<std::uint64_t>& ids = tmp.ids;
    ids.clear();
    for (const AddedTet& t : change.added_tets) ids.push_back(t.id);
    std::sort(ids.begin(), ids.end());
    if (std::adjacent_find(ids.begin(), ids.end()) != ids.end()) refuse("an added tet id repeats");
  }
  std::vector<char> used_new(change.added_vertices.size(), 0);
  for (const AddedTet& t : change.added_tets) {
    if (t.id == kNoId || t.id < model.next_tet_id) refuse("added tet id " + std::to_string(t.id) + " is not new (ids are never reused)");
    std::array<Eigen::Vector3d, 4> p;
    for (int a = 0; a < 4; ++a) {
      const std::uint64_t v = t.vertices[static_cast<std::size_t>(a)];
      for (int b = 0; b < a; ++b)
        if (t.vertices[static_cast<std::size_t>(b)] == v) refuse("added tet " + std::to_string(t.id) + " repeats a vertex");
      const auto kept = in.vertex_slot.find(v);
      if (kept != in.vertex_slot.end() && !removed_vertex(v)) {
        p[static_cast<std::size_t>(a)] = row3(model.rest_positions, kept->second);
        tmp.counts.emplace_back(kept->second, +1);
        tmp.added_tet_corners.push_back(kept->second);
        continue;
      }
      std::size_t k = 0;
      while (k < change.added_vertices.size() && change.added_vertices[k].id != v) ++k;
      if (k == change.added_vertices.size())
        refuse("added tet " + std::to_string(t.id) + " uses vertex " + std::to_string(v) + ", which is neither kept nor added");
      p[static_cast<std::size_t>(a)] = change.added_vertices[k].rest_position;
      used_new[k] = 1;
      tmp.added_tet_corners.push_back(-1 - static_cast<int>(k));
    }
    const double volume = signed_volume(p[0], p[1], p[2], p[3]);
    if (!(std::isfinite(volume) && volume > 0.0)) {
      std::ostringstream s;
      s << "added tet " << t.id << " has rest volume " << volume << " m^3 (it must be positive)";
      refuse(s.str());
    }
  }
  for (std::size_t k = 0; k < used_new.size(); ++k)
    if (!used_new[k]) refuse("added vertex " + std::to_string(change.added_vertices[k].id) + " is in no added tet");
  // every kept vertex keeps a tet; every removed one has none left
  tmp.count_marks.next();
  for (const auto& [slot, delta] : tmp.counts) {
    const auto i = static_cast<std::size_t>(slot);
    if (i >= tmp.tet_counts.size()) tmp.tet_counts.resize(std::max<std::size_t>(2 * i + 1, 64));
    if (tmp.count_marks.mark(i)) tmp.tet_counts[i] = static_cast<long>(in.vertex_tets[i].size());
    tmp.tet_counts[i] += delta;
  }
  for (const auto& [slot, delta] : tmp.counts) {
    const long n = tmp.tet_counts[static_cast<std::size_t>(slot)];
    const std::uint64_t id = model.vertex_ids[static_cast<std::size_t>(slot)];
    if (n <= 0 && !removed_vertex(id)) refuse("vertex " + std::to_string(id) + " would be in no tet (it would have no mass)");
    if (n > 0 && removed_vertex(id)) refuse("removed vertex " + std::to_string(id) + " is still in a tet after the change");
  }
  for (const std::uint64_t id : change.removed_vertices) {
    const int slot = in.vertex_slot.at(id);
    const bool counted = tmp.count_marks.marked(static_cast<std::size_t>(slot));
    if (!counted && !in.vertex_tets[static_cast<std::size_t>(slot)].empty())
      refuse("removed vertex " + std::to_string(id) + " is still in a tet after the change");
    if (loaded(states, slot))
      refuse("removed vertex " + std::to_string(id) +
             " carries an external force in a state (the force would be lost: move it to another vertex first)");
  }
}

// Calls term(s, e + beta de/dt, g_v) for each own term of each tet at vertex v (tet_terms.hpp), at
// positions x and velocities u (#V x 3), g_v the term's gradient with respect to v; nothing without
// such terms. Its force on v is -s (e + beta de/dt) g_v.
template <class Term>
void for_each_term_at(const Model& model, const detail::TetTermsView& terms, int v, const double* x, const double* u,
                      Term&& term) {
  if (!terms.any()) return;
  for (const int t : model.incidence.vertex_tets[static_cast<std::size_t>(v)]) {
    const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
    const int c = k[0] == v ? 0 : k[1] == v ? 1 : k[2] == v ? 2 : 3;
    detail::for_each_tet_term(terms, t, x, [&](double s, double e, const auto& g) {
      double rate = 0.0;
      for (int d = 0; d < 4; ++d)
        for (int a = 0; a < 3; ++a) rate += g[d][a] * u[3 * static_cast<std::size_t>(k[d]) + static_cast<std::size_t>(a)];
      term(s, e + terms.retardation * rate, Eigen::Vector3d(g[c][0], g[c][1], g[c][2]));
    });
  }
}

// The forces of tet t's own terms (elastic and damping) on its 4 corners, added to f (4 x 3): the
// step's kernel (add_tet_forces) on a view of that tet alone.
void tet_term_forces(const detail::TetTermsView& terms, int t, const double* x, const double* u, double f[12]) {
  static constexpr int kCorners[4] = {0, 1, 2, 3};
  const auto i = static_cast<std::size_t>(t);
  detail::TetTermsView one = terms;
  one.nt = 1;
  one.tets = kCorners;
  one.rest_volumes = terms.rest_volumes + i;
  if (terms.feature_stiffness != nullptr) {
    one.feature_stiffness = terms.feature_stiffness + detail::kFeatureSprings * i;
    one.feature_lengths = terms.feature_lengths + detail::kFeatureSprings * i;
  }
  if (terms.fibre_stiffness != nullptr) one.fibre_stiffness = terms.fibre_stiffness + detail::kFibres * i;
  if (terms.rest_frames != nullptr) one.rest_frames = terms.rest_frames + 9 * i;
  double xl[12], ul[12];
  const int* k = terms.tets + 4 * i;
  for (int c = 0; c < 4; ++c)
    for (int a = 0; a < 3; ++a) {
      xl[3 * c + a] = x[3 * static_cast<std::size_t>(k[c]) + static_cast<std::size_t>(a)];
      ul[3 * c + a] = u[3 * static_cast<std::size_t>(k[c]) + static_cast<std::size_t>(a)];
    }
  detail::add_tet_forces(one, 0, xl, ul, true, f);
}

// The accelerations [m/s^2] of some vertices (slots, out[j] for vertices[j]) in a state: spring and
// tet-term forces (elastic and damping), gravity and external forces over the mass, and the mass
// damping; 0 for a fixed vertex. The tets around them are visited once each (a new vertex's sources
// share most of theirs).
void accelerations(const Model& model, const State& state, std::span<const int> vertices, Eigen::Vector3d* out) {
  const double* x = state.positions.data();
  const double* u = state.velocities.data();
  for (std::size_t j = 0; j < vertices.size(); ++j) {
    const auto i = static_cast<std::size_t>(vertices[j]);
    const int v = vertices[j];
    Eigen::Vector3d f(state.external_forces[3 * i], state.external_forces[3 * i + 1], state.external_forces[3 * i + 2]);
    const Eigen::Vector3d xv(x[3 * i], x[3 * i + 1], x[3 * i + 2]), uv(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    for (const int s : model.incidence.vertex_springs[i]) {
      const auto k = static_cast<std::size_t>(s);
      const auto o = static_cast<std::size_t>(model.springs[2 * k] == v ? model.springs[2 * k + 1] : model.springs[2 * k]);
      const Eigen::Vector3d d = Eigen::Vector3d(x[3 * o], x[3 * o + 1], x[3 * o + 2]) - xv;
      const double l = d.norm();
      if (!(l > 0.0)) continue;
      const Eigen::Vector3d n = d / l;
      const double rate = (Eigen::Vector3d(u[3 * o], u[3 * o + 1], u[3 * o + 2]) - uv).dot(n);
      f += (model.stiffness[k] * (l - model.rest_lengths[k]) + model.damping[k] * rate) * n;
    }
    out[j] = f;
  }
  const detail::TetTermsView terms = detail::tet_terms_view(model);
  if (terms.any()) {
    // the tets at any of the vertices, each once, in a fixed order (that of the vertices' lists)
    KeySet& around = scratch().tet_set;
    around.clear();
    for (const int v : vertices)
      for (const int t : model.incidence.vertex_tets[static_cast<std::size_t>(v)]) around.insert(static_cast<std::uint64_t>(t));
    for (const std::uint64_t key : around.keys()) {
      const int t = static_cast<int>(key);
      const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
      double f[12] = {};
      tet_term_forces(terms, t, x, u, f);
      for (int c = 0; c < 4; ++c)
        for (std::size_t j = 0; j < vertices.size(); ++j)
          if (vertices[j] == k[c]) out[j] += Eigen::Vector3d(f[3 * c], f[3 * c + 1], f[3 * c + 2]);
    }
  }
  for (std::size_t j = 0; j < vertices.size(); ++j) {
    const auto i = static_cast<std::size_t>(vertices[j]);
    const Eigen::Vector3d uv(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    out[j] = model.fixed[i] ? Eigen::Vector3d::Zero()
                            : Eigen::Vector3d(out[j] / model.masses[i] + model.options.gravity - model.options.mass_damping * uv);
  }
}

// The acceleration field [m/s^2] a removal's ring is relaxed towards: the affine field that fits the
// accelerations a of the patch's vertices (the removed tets' corners) best in the mass-weighted least
// squares, as a function of the rest position. Not the ring's own accelerations: on a finer mesh those
// carry its short modes too, and a vertex of the coarser mesh relaxed towards them moves
// (omega_fine / omega_coarse)^2 times as far, which turns that vibration into a static offset. The
// fit keeps what either mesh carries, and exactly a uniform or affine acceleration (a falling, spinning or
// uniformly accelerating body); the patch's mean acceleration where its rest positions are flat.
struct AffineField {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero(), centre = Eigen::Vector3d::Zero();
  Eigen::Matrix3d gradient_t = Eigen::Matrix3d::Zero();  // transposed
  Eigen::Vector3d operator()(const Eigen::Vector3d& rest) const { return mean + gradient_t.transpose() * (rest - centre); }
};
AffineField smooth_accelerations(const Model& model, std::span<const int> patch, std::span<const Eigen::Vector3d> a) {
  const auto rest = [&](int v) {
    const auto i = 3 * static_cast<std::size_t>(v);
    return Eigen::Vector3d(model.rest_positions[i], model.rest_positions[i + 1], model.rest_positions[i + 2]);
  };
  AffineField field;
  double mass = 0.0;
  for (std::size_t j = 0; j < patch.size(); ++j) {
    const double m = model.masses[static_cast<std::size_t>(patch[j])];
    mass += m;
    field.centre += m * rest(patch[j]);
    field.mean += m * a[j];
  }
  field.centre /= mass;
  field.mean /= mass;
  // the gradient from the weighted normal equations of the centred positions
  Eigen::Matrix3d xx = Eigen::Matrix3d::Zero(), xa = Eigen::Matrix3d::Zero();
  double extent = 0.0;
  for (std::size_t j = 0; j < patch.size(); ++j) {
    const double m = model.masses[static_cast<std::size_t>(patch[j])];
    const Eigen::Vector3d d = rest(patch[j]) - field.centre;
    xx += m * d * d.transpose();
    xa += m * d * (a[j] - field.mean).transpose();
    extent = std::max(extent, d.squaredNorm());
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(xx);
  if (eigen.eigenvalues()[0] > 1e-6 * mass * extent) field.gradient_t = xx.ldlt().solve(xa);
  return field;
}

// The potential energy [J] of the terms that the given vertices (slots) move: their springs and their
// tets' own terms (each once), their weight and external forces, at the state's positions.
double local_potential(const Model& model, const State& state, const std::vector<int>& vertices) {
  const Incidence& in = model.incidence;
  const detail::TetTermsView terms = detail::tet_terms_view(model);
  const double* x = state.positions.data();
  const double* f = state.external_forces.data();
  Scratch& tmp = scratch();
  KeySet& springs = tmp.edge_set;  // (free here: the change's own use of these sets is over)
  KeySet& tets = tmp.tet_set;
  springs.clear();
  tets.clear();
  double e = 0.0;
  for (const int v : vertices) {
    const auto i = static_cast<std::size_t>(v);
    for (int c = 0; c < 3; ++c) e -= (model.masses[i] * model.options.gravity[c] + f[3 * i + static_cast<std::size_t>(c)]) * x[3 * i + static_cast<std::size_t>(c)];
    for (const int s : in.vertex_springs[i]) springs.insert(static_cast<std::uint64_t>(s));
    if (terms.any())
      for (const int t : in.vertex_tets[i]) tets.insert(static_cast<std::uint64_t>(t));
  }
  for (const std::uint64_t key : springs.keys()) {
    const auto s = static_cast<std::size_t>(key);
    e += detail::spring_energy(x, model.springs[2 * s], model.springs[2 * s + 1], model.rest_lengths[s], model.stiffness[s]);
  }
  for (const std::uint64_t key : tets.keys()) e += detail::tet_energy(terms, static_cast<int>(key), x);
  return e;
}

// Moves the free new vertices of one state to their local dynamic equilibrium, every other vertex
// held: the spring, damping and gravity forces on each give it the acceleration `target` (the one
// interpolated from its sources, so that it moves with its surroundings; at rest, its static
// equilibrium). Gauss-Seidel sweeps of 3x3 Newton steps (elastic stiffness as the Jacobian), each at
// most a quarter of the vertex's shortest rest length. targets[k] goes with vertices[k]. Between two
// vertices it calls `pause` (if given), which may let the locks go and take them again (the arrays are
// read anew after it) and returns false to end the relaxation. With `no_energy_gain` (a removal's
// ring), a relaxation that leaves more potential energy around the vertices than it found is undone
// (they go back where they were): the target is a dynamic equilibrium, not an energy minimum, and
// rings relaxed so added energy to an oscillating body at every coarsening (an undamped block cycled
// 200 times: E/E0 1.163); so a removal never leaves more energy than the plain removal did. (Not
// where a step came in between: the state then moved as a whole.) Returns the last sweep's largest
// step relative to its vertex's shortest rest length (0 without a sweep, or undone).
double relax(const Model& model, State& state, const std::vector<int>& vertices, const Eigen::Vector3d* targets, int sweeps,
             bool no_energy_gain, const std::function<bool()>& pause = {}) {
  const Incidence& in = model.incidence;
  if (sweeps <= 0 || vertices.empty()) return 0.0;
  // where they were, and the energy there (before the first pause: the locks are held)
  std::vector<double>& saved = scratch().saved_positions;
  saved.resize(no_energy_gain ? 3 * vertices.size() : 0);
  for (std::size_t k = 0; k < saved.size() / 3; ++k)
    for (std::size_t c = 0; c < 3; ++c) saved[3 * k + c] = state.positions[3 * static_cast<std::size_t>(vertices[k]) + c];
  const double found = no_energy_gain ? local_potential(model, state, vertices) : 0.0;
  const double time = state.time;
  double moved = 0.0;  // the largest step of the sweep, relative to the vertex's shortest spring
  const auto undo_if_more = [&] {
    if (!no_energy_gain || state.time != time) return;  // (a step came in between)
    const double left = local_potential(model, state, vertices);
    if (!(left > found + 1e-12 * std::abs(found))) return;
    for (std::size_t k = 0; k < vertices.size(); ++k)
      for (std::size_t c = 0; c < 3; ++c) state.positions[3 * static_cast<std::size_t>(vertices[k]) + c] = saved[3 * k + c];
    moved = 0.0;
  };
  for (int sweep = 0; sweep < sweeps; ++sweep) {
    moved = 0.0;
    for (std::size_t k = 0; k < vertices.size(); ++k) {
      if ((sweep > 0 || k > 0) && pause && !pause()) return moved;  // (a change came in: the slots are gone)
      const detail::TetTermsView terms = detail::tet_terms_view(model);
      double* x = state.positions.data();
      const double* u = state.velocities.data();
      const int v = vertices[k];
      const auto i = static_cast<std::size_t>(v);
      if (model.fixed[i]) continue;
      const double m = model.masses[i];
      const Eigen::Vector3d xv(x[3 * i], x[3 * i + 1], x[3 * i + 2]), uv(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
      // -(the forces it lacks), the mass damping's among them
      Eigen::Vector3d r = m * (targets[k] - model.options.gravity + model.options.mass_damping * uv);
      Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
      double shortest = INFINITY;
      for (const int s : in.vertex_springs[i]) {
        const auto q = static_cast<std::size_t>(s);
        const auto o = static_cast<std::size_t>(model.springs[2 * q] == v ? model.springs[2 * q + 1] : model.springs[2 * q]);
        const Eigen::Vector3d d = xv - Eigen::Vector3d(x[3 * o], x[3 * o + 1], x[3 * o + 2]);
        const double l = d.norm(), l0 = model.rest_lengths[q], ks = model.stiffness[q];
        shortest = std::min(shortest, l0);
        if (!(l > 0.0)) continue;
        const Eigen::Vector3d n = d / l;
        const double rate = (uv - Eigen::Vector3d(u[3 * o], u[3 * o + 1], u[3 * o + 2])).dot(n);
        r += (ks * (l - l0) + model.damping[q] * rate) * n;
        h += ks * (n * n.transpose() + std::max(0.0, 1.0 - l0 / l) * (Eigen::Matrix3d::Identity() - n * n.transpose()));
      }
      // the tets' own terms on v: s e g_v, and their Gauss-Newton block s g_v g_v^T
      for_each_term_at(model, terms, v, x, u, [&](double s, double e_damped, const Eigen::Vector3d& gv) {
        r += s * e_damped * gv;
        h += s * gv * gv.transpose();
      });
      const Eigen::Vector3d step = h.ldlt().solve(-r);
      if (!step.allFinite()) continue;
      const double cap = 0.25 * shortest, length = step.norm();
      const Eigen::Vector3d dx = length > cap ? Eigen::Vector3d(step * (cap / length)) : step;
      for (int c = 0; c < 3; ++c) x[3 * i + static_cast<std::size_t>(c)] += dx[c];
      moved = std::max(moved, std::min(length, cap) / shortest);
    }
    if (moved < 1e-12) break;  // converged (Newton: a sweep or two past the last real step)
  }
  undo_if_more();
  return moved;
}

// relax() of one state in holds of about kRelaxSliceMicroseconds (see relax_vertices), with the
// model's lock held shared by `model_guard` and the state's by `state_guard`, both from topology
// `topology`: at the end of each hold a thread waiting for the state gets it (yield), or a change
// waiting for the model gets both (the topology checked again after it). Adds the holds to `holds`
// (the first from `held`, when the state's lock was taken). Returns false where a change came in
// between (the relaxation ended there, and `vertices` are no longer its slots).
bool relax_in_slices(Model& model, std::shared_lock<ModelLock>& model_guard, State& state,
                     std::unique_lock<StateLock>& state_guard, std::chrono::steady_clock::time_point held,
                     const std::vector<int>& vertices, const Eigen::Vector3d* targets, int sweeps, bool no_energy_gain,
                     std::uint64_t topology, LockHolds& holds) {
  const auto since_held = [&] {
    return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - held).count();
  };
  const auto end_hold = [&] {
    const double us = since_held();
    holds.total_microseconds += us;
    holds.longest_microseconds = std::max(holds.longest_microseconds, us);
    ++holds.count;
  };
  // A slice lasts kRelaxSliceMicroseconds, or as long as the last hand-over took (until the waiting
  // thread had the lock) if that was longer: on a machine with more busy threads than cores a waiting
  // thread may take milliseconds to be scheduled, and fixed slices of 100 us made
  // MultiresConcurrency.* about eight times as long (19 s against 2.2 s); so it keeps at least half
  // of its own time.
  bool unchanged = true;
  double slice = kRelaxSliceMicroseconds;
  const std::function<bool()> pause = [&] {
    if (since_held() < slice) return true;
    end_hold();
    double hand_over = 0.0;
    if (model.lock.writer_waiting()) {
      state_guard.unlock();
      model_guard.unlock();
      model_guard.lock();  // (model first, then state)
      state_guard = lock_ahead(state.lock);
      unchanged = model.topology_id == topology && state.topology_id == topology;
    } else {
      state.lock.yield(&hand_over);  // (nobody waits: nothing to do)
    }
    held = std::chrono::steady_clock::now();
    slice = std::max(kRelaxSliceMicroseconds, hand_over);
    return unchanged;
  };
  relax(model, state, vertices, targets, sweeps, no_energy_gain, pause);
  end_hold();
  return unchanged;
}

// The accelerations a change's new vertices are relaxed towards, and a removal's ring with its
// targets (see apply_change), from the model and the states before the change; computed before the
// change takes the model's lock exclusively (the model's lock shared and the states' held), so a
// stepping thread may step the states between this and the change: its targets are then a step old
// (accelerations, smooth in time at a stable step). Returns false, out.topology 0, where the change
// names an element the model lacks or a state is not sized for the model (check_change names the
// error). Reads the model and the states only.
struct Targets {
  std::uint64_t topology = 0;  // the model's topology id when computed; 0: not computed
  std::vector<Eigen::Vector3d> vertices;  // state s, added vertex k at s * #added + k
  std::vector<std::uint64_t> ring;        // the ring's vertex ids
  std::vector<Eigen::Vector3d> ring_targets;  // state s, ring vertex j at s * #ring + j
};
bool compute_targets(const Model& model, std::span<State* const> states, const MeshChange& change,
                     const TransferOptions& options, Targets& out) {
  out = Targets{};
  if (options.transfer != Transfer::relax) {
    out.topology = model.topology_id;
    return true;
  }
  if (!model.incidence.built) return false;
  for (const State* s : states)
    if (s == nullptr || !detail::sized_for(model, *s)) return false;
  const auto slot = [&](std::uint64_t id) {
    const auto found = model.incidence.vertex_slot.find(id);
    return found == model.incidence.vertex_slot.end() ? -1 : found->second;
  };
  // the new vertices': interpolated from their sources'
  out.vertices.reserve(states.size() * change.added_vertices.size());
  for (const State* s : states)
    for (const AddedVertex& v : change.added_vertices) {
      int sources[4];
      double weights[4];
      int n = 0;
      for (int k = 0; k < 4; ++k)
        if (v.sources[static_cast<std::size_t>(k)] != kNoId && v.weights[static_cast<std::size_t>(k)] != 0.0) {
          sources[n] = slot(v.sources[static_cast<std::size_t>(k)]);
          if (sources[n] < 0) return false;
          weights[n++] = v.weights[static_cast<std::size_t>(k)];
        }
      Eigen::Vector3d a[4];
      accelerations(model, *s, std::span<const int>(sources, static_cast<std::size_t>(n)), a);
      Eigen::Vector3d target = Eigen::Vector3d::Zero();
      for (int k = 0; k < n; ++k) target += weights[k] * a[k];
      out.vertices.push_back(target);
    }
  // a removal's ring: the kept free vertices of the removed vertices' tets, whose masses and springs
  // change, relaxed after the change towards the smoothed acceleration field around them before it.
  // Vertices under an external force stay where they are, and out of the fit. (An insertion needs
  // none: the finer mesh holds the coarser one's field, and only the new vertices must be placed.)
  if (options.ring_sweeps > 0 && !change.removed_vertices.empty()) {
    std::vector<int> patch, ring;  // the removed tets' corners but those under a force; the kept free ones
    for (const std::uint64_t id : change.removed_tets) {
      const auto found = model.incidence.tet_slot.find(id);
      if (found == model.incidence.tet_slot.end()) return false;
      const int* k = model.tets.data() + 4 * static_cast<std::size_t>(found->second);
      for (int c = 0; c < 4; ++c) {
        if (std::find(patch.begin(), patch.end(), k[c]) != patch.end() || loaded(states, k[c])) continue;
        patch.push_back(k[c]);
        const std::uint64_t vid = model.vertex_ids[static_cast<std::size_t>(k[c])];
        if (model.fixed[static_cast<std::size_t>(k[c])] ||
            std::find(change.removed_vertices.begin(), change.removed_vertices.end(), vid) != change.removed_vertices.end())
          continue;
        ring.push_back(k[c]);
        out.ring.push_back(vid);
      }
    }
    out.ring_targets.resize(states.size() * ring.size());
    std::vector<Eigen::Vector3d> a(patch.size());
    for (std::size_t s = 0; s < states.size() && !patch.empty(); ++s) {
      accelerations(model, *states[s], patch, a.data());
      const AffineField field = smooth_accelerations(model, patch, a);
      for (std::size_t j = 0; j < ring.size(); ++j) {
        const auto i = 3 * static_cast<std::size_t>(ring[j]);
        out.ring_targets[s * ring.size() + j] =
            field(Eigen::Vector3d(model.rest_positions[i], model.rest_positions[i + 1], model.rest_positions[i + 2]));
      }
    }
  }
  out.topology = model.topology_id;
  return true;
}

// What a change's new tets get from the rest geometry alone (their corners' rest positions and the
// model's rules), computed before the change takes the model's lock exclusively: under isotropic_fit
// the fit of a tet is most of an insertion's cost, and stepping threads go on meanwhile. Tet j of
// change.added_tets has entry j of each list (the widths of the model's arrays; empty where the rules
// keep no such array).
struct NewTets {
  std::uint64_t topology = 0;  // the model's topology id when computed; 0: not computed
  std::vector<double> volumes, edge_stiffness, feature_stiffness, feature_lengths, fibre_stiffness, rest_frames,
      residuals, row_weights;
};

// Computes `out` for change's new tets (false, and out.topology 0, if a corner is neither a vertex of
// the model nor one the change adds, or a tet is not positively oriented: check_change names the
// error, and no rule is evaluated on such input). Reads the model only.
bool compute_new_tets(const Model& model, const MeshChange& change, NewTets& out) {
  out = NewTets{};
  if (!model.incidence.built) return false;
  const ModelOptions& o = model.options;
  const bool tet_springs = detail::has_tet_springs(o), tet_fibres = detail::has_tet_fibres(o);
  detail::TetTermsView terms = detail::tet_terms_view(model);
  const bool tet_terms = terms.any();
  std::vector<std::pair<std::uint64_t, std::size_t>> added;  // (id, index in added_vertices), sorted
  added.reserve(change.added_vertices.size());
  for (std::size_t i = 0; i < change.added_vertices.size(); ++i) added.emplace_back(change.added_vertices[i].id, i);
  std::sort(added.begin(), added.end());
  const auto rest = [&](std::uint64_t id, double x[3]) {
    const auto slot = model.incidence.vertex_slot.find(id);
    if (slot != model.incidence.vertex_slot.end()) {
      const auto i = 3 * static_cast<std::size_t>(slot->second);
      for (std::size_t c = 0; c < 3; ++c) x[c] = model.rest_positions[i + c];
      return true;
    }
    const auto a = std::lower_bound(added.begin(), added.end(), std::pair(id, std::size_t{0}));
    if (a == added.end() || a->first != id) return false;
    for (int c = 0; c < 3; ++c) x[c] = change.added_vertices[a->second].rest_position[c];
    return true;
  };
  const std::size_t n = change.added_tets.size();
  out.volumes.reserve(n);
  if (tet_springs) out.edge_stiffness.reserve(6 * n), out.feature_stiffness.reserve(detail::kFeatureSprings * n),
      out.feature_lengths.reserve(detail::kFeatureSprings * n);
  if (tet_fibres) out.fibre_stiffness.reserve(detail::kFibres * n);
  if (tet_springs || tet_fibres) out.rest_frames.reserve(9 * n);
  if (tet_terms) out.row_weights.resize(detail::kRowWeights * n);
  for (std::size_t j = 0; j < n; ++j) {
    double p[4][3];
    for (int a = 0; a < 4; ++a)
      if (!rest(change.added_tets[j].vertices[static_cast<std::size_t>(a)], p[a])) return false;
    Eigen::Matrix<double, 4, 3> x;
    for (int a = 0; a < 4; ++a) x.row(a) << p[a][0], p[a][1], p[a][2];
    const auto r = [&](int a) { return Eigen::Vector3d(p[a][0], p[a][1], p[a][2]); };
    out.volumes.push_back(signed_volume(r(0), r(1), r(2), r(3)));
    if (!(out.volumes.back() > 0.0) || !std::isfinite(out.volumes.back())) return false;
    if (tet_springs || tet_fibres) {  // the rule's springs or fibres of the new tet
      const detail::TetFit fit = detail::tet_springs(o, x);
      if (tet_springs) {
        for (const double w : fit.edges) out.edge_stiffness.push_back(w);
        for (int f = 0; f < detail::kFeatureSprings; ++f) {
          out.feature_stiffness.push_back(fit.features[static_cast<std::size_t>(f)]);
          out.feature_lengths.push_back(detail::feature_length(x, f));
        }
      } else {
        for (const double s : fit.fibres) out.fibre_stiffness.push_back(s);
      }
      for (const double g : detail::rest_frame(x)) out.rest_frames.push_back(g);
      out.residuals.push_back(fit.residual);
    }
  }
  if (tet_terms) {  // their Gershgorin weights, from the terms just computed (each tet as a model of one)
    static constexpr int kCorners[4] = {0, 1, 2, 3};
    terms.nt = 1;
    terms.tets = kCorners;
    for (std::size_t j = 0; j < n; ++j) {
      double x[12];
      for (int a = 0; a < 4; ++a) rest(change.added_tets[j].vertices[static_cast<std::size_t>(a)], x + 3 * a);
      terms.rest_volumes = out.volumes.data() + j;
      if (tet_springs) {
        terms.feature_stiffness = out.feature_stiffness.data() + detail::kFeatureSprings * j;
        terms.feature_lengths = out.feature_lengths.data() + detail::kFeatureSprings * j;
      }
      if (tet_fibres) terms.fibre_stiffness = out.fibre_stiffness.data() + detail::kFibres * j;
      if (tet_springs || tet_fibres) terms.rest_frames = out.rest_frames.data() + 9 * j;
      detail::tet_row_weights(terms, 0, x, out.row_weights.data() + detail::kRowWeights * j);
    }
  }
  out.topology = model.topology_id;
  return true;
}

// New storage for the states' arrays that a change grows past their room, allocated and touched
// before the change takes the model's lock exclusively, to be swapped in under it (a state's values
// copied in first; its work arrays' contents need not survive a change): a growth that allocated
// and touched the pages of each under the lock was most of a growing change's hold (about 4 ms a
// state at box20's first insertion, where the model's arrays, built by appending, had room). The old
// storage goes with this, after the locks.
using detail::kStateArrays, detail::kValueArrays, detail::state_arrays, detail::state_array_size;
struct StateRoom {
  std::vector<std::vector<double>> storage;  // state s, array a at s * kStateArrays + a (empty: none)
};
// The capacities of the states' arrays (state s, array a at s * kStateArrays + a; 0 for a null
// state), read with their locks held.
std::vector<std::size_t> state_capacities(std::span<State* const> states) {
  std::vector<std::size_t> capacities(states.size() * kStateArrays, 0);
  for (std::size_t s = 0; s < states.size(); ++s)
    if (states[s] != nullptr) {
      const auto arrays = state_arrays(*states[s]);
      for (std::size_t a = 0; a < kStateArrays; ++a) capacities[s * kStateArrays + a] = arrays[a]->capacity();
    }
  return capacities;
}
// Allocates (without the states' locks) the storage of each array whose capacity is short of the change.
void prepare_state_room(const Model& model, std::span<State* const> states, const MeshChange& change,
                        const std::vector<std::size_t>& capacities, StateRoom& room) {
  // at most this many vertices and springs after the change (a new tet adds at most 6 edges)
  const std::size_t nv = static_cast<std::size_t>(model.n_vertices()) + change.added_vertices.size();
  const std::size_t ns = static_cast<std::size_t>(model.n_springs()) + 6 * change.added_tets.size();
  room.storage.resize(capacities.size());
  for (std::size_t k = 0; k < capacities.size(); ++k) {
    const std::size_t need = state_array_size(k % kStateArrays, nv, ns);
    if (states[k / kStateArrays] == nullptr || capacities[k] >= need) continue;
    std::vector<double>& v = room.storage[k];
    v.reserve(std::max(need, 2 * capacities[k]));
    v.resize(need);  // (the pages touched here)
  }
}

// f(array, elements) for each per-element array of the model and its incidence that holds values
// (those the model's rules leave empty are skipped), `elements` its size for nv vertices, nt tets and
// ns springs; not the incidence's lists, id maps and trees.
template <class F>
void for_each_model_array(Model& model, std::size_t nv, std::size_t nt, std::size_t ns, const F& f) {
  Incidence& in = model.incidence;
  const auto room = [&](auto& array, std::size_t n, std::size_t width) {
    if (array.size() != 0) f(array, n * width);
  };
  room(model.rest_positions, nv, 3), room(model.masses, nv, 1), room(model.inverse_masses, nv, 1);
  room(model.fixed, nv, 1), room(model.vertex_ids, nv, 1);
  room(model.tets, nt, 4), room(model.tet_volumes, nt, 1), room(model.tet_ids, nt, 1);
  room(model.tet_edge_stiffness, nt, 6), room(model.feature_stiffness, nt, detail::kFeatureSprings);
  room(model.feature_lengths, nt, detail::kFeatureSprings), room(model.fibre_stiffness, nt, detail::kFibres);
  room(model.rest_frames, nt, 9), room(model.fit_residuals, nt, 1);
  room(model.springs, ns, 2), room(model.spring_ids, ns, 1), room(model.rest_lengths, ns, 1);
  room(model.stiffness, ns, 1), room(model.damping, ns, 1);
  room(in.row_scale, nv, 1), room(in.tet_row_weights, nt, detail::kRowWeights);
}

// Grown copies of the model's arrays, id maps and trees that a change would grow past their room,
// made before it takes the model's lock exclusively (under it shared: no other thread writes them)
// and swapped in under it if no other change came between (the same topology, so the same values):
// a growth copied the whole array under the lock (an array doubled at once, all the tet arrays near
// the same change: 4.5 ms at once on box20). The old storage goes with this, after the locks.
struct ModelRoom {
  std::uint64_t topology = 0;
  std::vector<std::function<void()>> swaps;  // each swaps one grown copy in
};
template <class T>
std::vector<T>& storage_of(Buffer<T>& b) {
  return b.edit();
}
template <class T>
std::vector<T>& storage_of(std::vector<T>& v) {
  return v;
}
void prepare_model_room(Model& model, const MeshChange& change, ModelRoom& room) {
  room = ModelRoom{};
  if (!model.incidence.built) return;  // (the first change builds the incidence under the lock)
  Incidence& in = model.incidence;
  // at most this many elements after the change (a new tet adds at most 6 edges)
  const std::size_t nv = static_cast<std::size_t>(model.n_vertices()) + change.added_vertices.size();
  const std::size_t nt = static_cast<std::size_t>(model.n_tets()) + change.added_tets.size();
  const std::size_t ns = static_cast<std::size_t>(model.n_springs()) + 6 * change.added_tets.size();
  for_each_model_array(model, nv, nt, ns, [&](auto& array, std::size_t need) {
    if (array.capacity() >= need) return;
    using T = std::remove_cvref_t<decltype(*array.data())>;
    auto copy = std::make_shared<std::vector<T>>();
    copy->reserve(std::max(need, 2 * array.capacity()));
    copy->assign(array.begin(), array.end());
    room.swaps.push_back([&array, copy] {
      std::vector<T>& v = storage_of(array);
      if (copy->size() == v.size() && copy->capacity() > v.capacity()) v.swap(*copy);
    });
  });
  const auto grow = [&](auto& object, std::size_t need, bool has_room) {
    if (has_room) return;
    auto copy = std::make_shared<std::remove_reference_t<decltype(object)>>(object);
    copy->reserve(std::max<std::size_t>(need, 2 * object.size()));
    room.swaps.push_back([&object, copy] { std::swap(object, *copy); });
  };
  grow(in.row_stiffness, nv, in.row_stiffness.capacity() >= nv);
  grow(in.row_damping, nv, in.row_damping.capacity() >= nv);
  grow(in.vertex_slot, nv, in.vertex_slot.has_room(nv));
  grow(in.tet_slot, nt, in.tet_slot.has_room(nt));
  room.topology = model.topology_id;
}

}  // namespace

void TransferOptions::validate() const {
  detail::check_named(transfer, kTransfers, "transfer");
  if (relax_sweeps < 0 || relax_sweeps > 1000) throw std::invalid_argument("relax_sweeps must be in [0, 1000]");
  if (ring_sweeps < 0 || ring_sweeps > 1000) throw std::invalid_argument("ring_sweeps must be in [0, 1000]");
  if (batch_sweeps < 0 || batch_sweeps > 10000) throw std::invalid_argument("batch_sweeps must be in [0, 10000]");
}

ChangeMaps apply_change(Model& model, std::span<State* const> states, const MeshChange& change,
                        const TransferOptions& options) {
  for (std::size_t i = 0; i < states.size(); ++i)
    for (std::size_t j = 0; j < i; ++j)  // (it was carried twice, then refused by every step: its data lost)
      if (states[i] == states[j]) throw std::invalid_argument("apply_change: a state is given twice");
  // first, the model's lock shared (steps go on): the new tets' rest data, and with the states' locks
  // held, the accelerations the new vertices and a removal's ring are relaxed towards; both again
  // under the exclusive lock if another change came between
  NewTets fresh;
  Targets relaxed;
  StateRoom room;  // (these two before the guards: freed after them)
  ModelRoom model_room;
  double targets_microseconds = 0.0;
  {
    std::shared_lock shared_guard(model.lock);
    compute_new_tets(model, change, fresh);
    prepare_model_room(model, change, model_room);
    std::vector<std::size_t> capacities;
    {  // (one hold of the states' locks)
      const auto guards = detail::lock_states_ahead(states);
      const auto held = std::chrono::steady_clock::now();
      capacities = state_capacities(states);
      if (options.transfer == Transfer::relax) {
        compute_targets(model, states, change, options, relaxed);
        if (!guards.empty())
          targets_microseconds = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - held).count();
      }
    }
    prepare_state_room(model, states, change, capacities, room);
  }
  std::unique_lock model_guard(model.lock);
  const auto locked = std::chrono::steady_clock::now();
  auto state_guards = detail::lock_states_ahead(states);
  options.validate();
  if (!model.incidence.built) detail::build_incidence(model);
  check_change(model, states, change);
  if ((fresh.topology == 0 || fresh.topology != model.topology_id) && !compute_new_tets(model, change, fresh))
    throw std::logic_error("apply_change: the new tets' rest data failed after the change's checks passed");
  if ((relaxed.topology == 0 || relaxed.topology != model.topology_id) && !compute_targets(model, states, change, options, relaxed))
    throw std::logic_error("apply_change: the relaxation's targets failed after the change's checks passed");
  // the change goes ahead: the model's arrays that it grows past their room take their grown copies
  // (prepare_model_room), where nothing changed them since, and the states' arrays take the storage made
  // for them (prepare_state_room), with their values, before they grow
  if (model_room.topology == model.topology_id)
    for (const auto& swap : model_room.swaps) swap();
  for (std::size_t s = 0; s < states.size() && !room.storage.empty(); ++s) {
    const auto arrays = state_arrays(*states[s]);
    for (std::size_t a = 0; a < kStateArrays; ++a) {
      std::vector<double>& grown = room.storage[s * kStateArrays + a];
      if (grown.capacity() == 0) continue;
      std::vector<double>& v = arrays[a]->edit();
      if (grown.capacity() <= v.capacity()) continue;
      if (a < kValueArrays) grown.assign(v.begin(), v.end());  // (within its room: no allocation)
      v.swap(grown);  // (the old storage freed with `room`, after the locks)
    }
  }
  std::vector<Eigen::Vector3d>& targets = relaxed.vertices;
  std::vector<std::uint64_t>& ring_ids = relaxed.ring;
  std::vector<Eigen::Vector3d>& ring_targets = relaxed.ring_targets;

  Incidence& in = model.incidence;
  const ModelOptions& o = model.options;
  const bool tet_springs = detail::has_tet_springs(o), tet_fibres = detail::has_tet_fibres(o);
  const bool tet_terms = detail::tet_terms_view(model).any();  // feature springs or a volume term
  Scratch& tmp = scratch();
  SlotTracker vertex_slots(model.n_vertices(), tmp.vertex_slots, tmp.vertex_origins);
  SlotTracker tet_slots(model.n_tets(), tmp.tet_slots, tmp.tet_origins);
  SlotTracker spring_slots(model.n_springs(), tmp.spring_slots, tmp.spring_origins);
  std::vector<int>& touched = tmp.vertices;        // vertex slots whose tets changed (mass, springs)
  KeySet& edge_set = tmp.edge_set;                 // slot pairs whose tets changed
  edge_set.clear();
  std::vector<int>& new_vertices = tmp.new_vertices;
  touched.clear();
  new_vertices.clear();
  const auto u = [](int i) { return static_cast<std::size_t>(i); };

  // added vertices: appended, state interpolated in every state (in the deformed configuration)
  for (const AddedVertex& v : change.added_vertices) {
    const int slot = model.n_vertices();
    bool all_fixed = true;
    std::array<int, 4> src{-1, -1, -1, -1};
    for (int a = 0; a < 4; ++a)
      if (v.sources[u(a)] != kNoId && v.weights[u(a)] != 0.0) {
        src[u(a)] = in.vertex_slot.at(v.sources[u(a)]);
        all_fixed = all_fixed && model.fixed[u(src[u(a)])];
      }
    for (int c = 0; c < 3; ++c) model.rest_positions.edit().push_back(v.rest_position[c]);
    model.masses.edit().push_back(0.0);  // set below, from the tets
    model.inverse_masses.edit().push_back(0.0);
    model.fixed.edit().push_back(all_fixed ? 1 : 0);
    model.vertex_ids.edit().push_back(v.id);
    in.vertex_tets.emplace_back().reserve(32);  // about 24 tets and 14 springs at an inserted vertex
    in.vertex_springs.emplace_back().reserve(24);
    in.row_stiffness.set(u(slot), 0.0);
    in.row_damping.set(u(slot), 0.0);
    in.row_scale.push_back(0.0);  // set with the mass, below
    in.vertex_slot[v.id] = slot;
    vertex_slots.add();
    new_vertices.push_back(slot);
    touched.push_back(slot);
    for (State* s : states) {
      std::vector<double>& x = s->positions.edit();
      std::vector<double>& w = s->velocities.edit();
      double xn[3] = {0, 0, 0}, wn[3] = {0, 0, 0};
      for (int a = 0; a < 4; ++a) {
        const int j = src[u(a)];
        if (j < 0) continue;
        for (int c = 0; c < 3; ++c) {
          xn[c] += v.weights[u(a)] * x[3 * u(j) + u(c)];
          wn[c] += v.weights[u(a)] * w[3 * u(j) + u(c)];
        }
      }
      for (int c = 0; c < 3; ++c) {
        x.push_back(xn[c]);
        w.push_back(all_fixed ? 0.0 : wn[c]);
        s->external_forces.edit().push_back(0.0);
      }
    }
    model.next_vertex_id = std::max(model.next_vertex_id, v.id + 1);
  }

  auto touch_tet = [&](int t) {
    const int* k = model.tets.data() + 4 * u(t);
    for (int a = 0; a < 4; ++a) touched.push_back(k[a]);
    for (const auto& e : detail::kTetEdges) edge_set.insert(edge_key(k[e[0]], k[e[1]]));
  };

  // removed tets: unhooked from their corners and ids; the added tets take their slots (in place:
  // nothing else moves, and the new tets stay where the old ones lay in memory), and those left over
  // are swap-removed from the highest down (the last tet, a kept one, takes each), or the rest of the
  // added tets appended
  std::vector<int>& holes = tmp.holes;
  holes.assign(tmp.removed_tet_slots.begin(), tmp.removed_tet_slots.end());
  for (std::size_t j = 0; j < holes.size(); ++j) {
    const int t = holes[j];
    touch_tet(t);
    for (int a = 0; a < 4; ++a) erase_value(in.vertex_tets[u(model.tets[4 * u(t) + u(a)])], t);
    in.tet_slot.erase(change.removed_tets[j]);
  }
  std::sort(holes.begin(), holes.end());
  const std::size_t filled = std::min(holes.size(), change.added_tets.size());
  for (std::size_t j = holes.size(); j-- > filled;) {
    const int t = holes[j], last = model.n_tets() - 1;
    if (t != last) {
      for (int a = 0; a < 4; ++a) replace_value(in.vertex_tets[u(model.tets[4 * u(last) + u(a)])], last, t);
      in.tet_slot[model.tet_ids[u(last)]] = t;
    }
    swap_remove(model.tets, t, 4);
    swap_remove(model.tet_volumes, t, 1);
    swap_remove(model.tet_ids, t, 1);
    if (tet_springs) {
      swap_remove(model.tet_edge_stiffness, t, 6);
      swap_remove(model.feature_stiffness, t, detail::kFeatureSprings);
      swap_remove(model.feature_lengths, t, detail::kFeatureSprings);
    }
    if (tet_fibres) swap_remove(model.fibre_stiffness, t, detail::kFibres);
    if (tet_springs || tet_fibres) swap_remove(model.rest_frames, t, 9), swap_remove(model.fit_residuals, t, 1);
    if (!in.tet_row_weights.empty()) swap_remove(in.tet_row_weights, t, detail::kRowWeights);
    tet_slots.remove(t);
  }

  // added tets: in the freed slots, then appended, with their rest data (fresh)
  const int first_new_vertex = model.n_vertices() - static_cast<int>(change.added_vertices.size());
  for (std::size_t j = 0; j < change.added_tets.size(); ++j) {
    const AddedTet& at = change.added_tets[j];
    const bool reuse = j < filled;
    const int t = reuse ? holes[j] : model.n_tets();
    const int* corners = tmp.added_tet_corners.data() + 4 * j;
    std::array<int, 4> k;
    for (int a = 0; a < 4; ++a) k[u(a)] = corners[a] >= 0 ? corners[a] : first_new_vertex - 1 - corners[a];
    // entries [width t, width (t + 1)) of `to` set to `from`'s (appended where t is the end)
    const auto put = [t](auto& to, const auto* from, std::size_t width) {
      auto& v = storage_of(to);
      const std::size_t at = width * static_cast<std::size_t>(t);
      if (v.size() == at)
        v.insert(v.end(), from, from + width);
      else
        std::copy(from, from + width, v.begin() + static_cast<std::ptrdiff_t>(at));
    };
    put(model.tets, k.data(), 4);
    for (int a = 0; a < 4; ++a) in.vertex_tets[u(k[u(a)])].push_back(t);
    put(model.tet_volumes, &fresh.volumes[j], 1);
    put(model.tet_ids, &at.id, 1);
    if (tet_springs) {
      put(model.tet_edge_stiffness, fresh.edge_stiffness.data() + 6 * j, 6);
      put(model.feature_stiffness, fresh.feature_stiffness.data() + detail::kFeatureSprings * j, detail::kFeatureSprings);
      put(model.feature_lengths, fresh.feature_lengths.data() + detail::kFeatureSprings * j, detail::kFeatureSprings);
    }
    if (tet_fibres) put(model.fibre_stiffness, fresh.fibre_stiffness.data() + detail::kFibres * j, detail::kFibres);
    if (tet_springs || tet_fibres) {
      put(model.rest_frames, fresh.rest_frames.data() + 9 * j, 9);
      put(model.fit_residuals, &fresh.residuals[j], 1);
    }
    if (tet_terms) put(in.tet_row_weights, fresh.row_weights.data() + detail::kRowWeights * j, detail::kRowWeights);
    in.tet_slot[at.id] = t;
    if (reuse)
      tet_slots.replace(t);
    else
      tet_slots.add();
    touch_tet(t);
    model.next_tet_id = std::max(model.next_tet_id, at.id + 1);
  }
  tmp.vertex_marks.next();
  touched.erase(std::remove_if(touched.begin(), touched.end(), [&](int v) { return !tmp.vertex_marks.mark(u(v)); }), touched.end());

  // springs on the touched edges: removed where no tet is left, added where new, and the stiffness of
  // every one recomputed from the tets around it
  auto find_spring = [&](int a, int b) {
    if (in.vertex_springs[u(b)].size() < in.vertex_springs[u(a)].size()) std::swap(a, b);  // the shorter list
    for (const int s : in.vertex_springs[u(a)]) {
      const int i = model.springs[2 * u(s)], j = model.springs[2 * u(s) + 1];
      if ((i == a && j == b) || (i == b && j == a)) return s;
    }
    return -1;
  };
  // the summed volume of the tets on edge ab (-1 if none) and, under isotropic_fit, their summed shares
  auto edge_volume = [&](int a, int b, double& fitted) {
    if (in.vertex_tets[u(b)].size() < in.vertex_tets[u(a)].size()) std::swap(a, b);  // the shorter list
    double volume = 0.0;
    bool any = false;
    fitted = 0.0;
    for (const int t : in.vertex_tets[u(a)]) {
      const int* k = model.tets.data() + 4 * u(t);
      const int cb = k[0] == b ? 0 : k[1] == b ? 1 : k[2] == b ? 2 : k[3] == b ? 3 : -1;
      if (cb < 0) continue;
      volume += model.tet_volumes[u(t)];
      any = true;
      if (tet_springs) {
        const int ca = k[0] == a ? 0 : k[1] == a ? 1 : k[2] == a ? 2 : 3;
        fitted += model.tet_edge_stiffness[6 * u(t) + u(kLocalEdge[ca][cb])];
      }
    }
    return any ? volume : -1.0;
  };
  std::vector<int>& kept = tmp.kept;
  std::vector<double>& kept_volume = tmp.kept_volume;
  std::vector<double>& kept_fitted = tmp.kept_fitted;
  kept.clear(), kept_volume.clear(), kept_fitted.clear();
  tmp.kept_marks.next();
  const auto keep = [&](int s, std::size_t e) {  // spring slot s is kept[e]
    if (u(s) >= tmp.kept_index.size()) tmp.kept_index.resize(2 * u(s) + 1);
    tmp.kept_marks.mark(u(s));
    tmp.kept_index[u(s)] = static_cast<int>(e);
  };
  // the springs of the touched edges: kept (their stiffness recomputed), gone (no tet left on the
  // edge) or new; the new ones take the slots of the gone ones, as the tets do, and the gone ones left
  // over are swap-removed from the highest down (the last spring takes each: if it is a kept one, its
  // place in kept follows), or the rest of the new ones appended
  std::vector<int>& gone = tmp.gone;
  std::vector<std::uint64_t>& fresh_edges = tmp.fresh_edges;
  gone.clear(), fresh_edges.clear(), tmp.fresh_volume.clear(), tmp.fresh_fitted.clear();
  for (const std::uint64_t key : edge_set.keys()) {  // in a deterministic order (that of the change)
    const int a = static_cast<int>(key >> 32), b = static_cast<int>(key & 0xffffffffu);
    double fitted = 0.0;
    const double volume = edge_volume(a, b, fitted);
    const int s = find_spring(a, b);
    if (volume < 0.0) {
      if (s >= 0) gone.push_back(s);
    } else if (s < 0) {
      fresh_edges.push_back(key);
      tmp.fresh_volume.push_back(volume);
      tmp.fresh_fitted.push_back(fitted);
    } else {
      keep(s, kept.size());
      kept.push_back(s);
      kept_volume.push_back(volume);
      kept_fitted.push_back(fitted);
    }
  }
  for (const int s : gone) {
    erase_value(in.vertex_springs[u(model.springs[2 * u(s)])], s);
    erase_value(in.vertex_springs[u(model.springs[2 * u(s) + 1])], s);
  }
  std::sort(gone.begin(), gone.end());
  const std::size_t reused = std::min(gone.size(), fresh_edges.size());
  for (std::size_t j = gone.size(); j-- > reused;) {
    const int s = gone[j], last = model.n_springs() - 1;
    if (s != last) {
      for (int e = 0; e < 2; ++e) replace_value(in.vertex_springs[u(model.springs[2 * u(last) + u(e)])], last, s);
      if (tmp.kept_marks.marked(u(last)) && tmp.kept_index[u(last)] >= 0) {  // a kept spring moves to s
        const auto e = u(tmp.kept_index[u(last)]);
        kept[e] = s;
        tmp.kept_index[u(last)] = -1;
        keep(s, e);
      }
    }
    swap_remove(model.springs, s, 2);
    swap_remove(model.spring_ids, s, 1);
    swap_remove(model.rest_lengths, s, 1);
    swap_remove(model.stiffness, s, 1);
    swap_remove(model.damping, s, 1);
    spring_slots.remove(s);
  }
  for (std::size_t j = 0; j < fresh_edges.size(); ++j) {
    const int a = static_cast<int>(fresh_edges[j] >> 32), b = static_cast<int>(fresh_edges[j] & 0xffffffffu);
    const double length = (row3(model.rest_positions, a) - row3(model.rest_positions, b)).norm();
    int s;
    if (j < reused) {
      s = gone[j];
      model.springs.edit()[2 * u(s)] = std::min(a, b);
      model.springs.edit()[2 * u(s) + 1] = std::max(a, b);
      model.spring_ids.edit()[u(s)] = model.next_spring_id++;
      model.rest_lengths.edit()[u(s)] = length;
      spring_slots.replace(s);
    } else {
      s = model.n_springs();
      model.springs.edit().push_back(std::min(a, b));
      model.springs.edit().push_back(std::max(a, b));
      model.spring_ids.edit().push_back(model.next_spring_id++);
      model.rest_lengths.edit().push_back(length);
      model.stiffness.edit().push_back(0.0);
      model.damping.edit().push_back(0.0);
      spring_slots.add();
    }
    in.vertex_springs[u(a)].push_back(s);
    in.vertex_springs[u(b)].push_back(s);
    keep(s, kept.size());
    kept.push_back(s);
    kept_volume.push_back(tmp.fresh_volume[j]);
    kept_fitted.push_back(tmp.fresh_fitted[j]);
  }
  std::vector<int>& damping = tmp.damping;  // springs whose damping follows, each once
  damping.clear();
  tmp.spring_marks.next();
  for (std::size_t e = 0; e < kept.size(); ++e) {
    const int s = kept[e];
    model.stiffness.edit()[u(s)] = detail::spring_stiffness(o, model.rest_lengths[u(s)], kept_volume[e], kept_fitted[e]);
    if (tmp.spring_marks.mark(u(s))) damping.push_back(s);
  }

  // masses of the touched vertices, from their tets; the damping of every spring at them follows
  // its end masses (the 2-ring of the change)
  for (const int v : touched) {
    const auto& tets = in.vertex_tets[u(v)];
    if (tets.empty()) continue;  // a removed vertex
    double volume = 0.0;
    for (const int t : tets) volume += model.tet_volumes[u(t)];
    const double m = detail::vertex_mass(o, volume);
    model.masses.edit()[u(v)] = m;
    model.inverse_masses.edit()[u(v)] = model.fixed[u(v)] ? 0.0 : 1.0 / m;
    in.row_scale[u(v)] = model.fixed[u(v)] ? 0.0 : 1.0 / std::sqrt(m);
    for (const int s : in.vertex_springs[u(v)])
      if (tmp.spring_marks.mark(u(s))) damping.push_back(s);
  }
  std::vector<int>& rows = tmp.rows;  // Gershgorin rows to recompute, each once
  rows.clear();
  tmp.row_marks.next();
  for (const int s : damping) {
    const int i = model.springs[2 * u(s)], j = model.springs[2 * u(s) + 1];
    model.damping.edit()[u(s)] = detail::spring_damping(o, model.stiffness[u(s)], model.masses[u(i)] + model.masses[u(j)],
                                                        model.rest_lengths[u(s)]);
    if (tmp.row_marks.mark(u(i))) rows.push_back(i);
    if (tmp.row_marks.mark(u(j))) rows.push_back(j);
  }

  // removed vertices (no tet, no spring left): swap-removed in the model and in every state
  for (const std::uint64_t id : change.removed_vertices) {
    const int v = in.vertex_slot.at(id), last = model.n_vertices() - 1;
    if (v != last) {
      for (const int t : in.vertex_tets[u(last)])
        for (int a = 0; a < 4; ++a)
          if (model.tets[4 * u(t) + u(a)] == last) model.tets.edit()[4 * u(t) + u(a)] = v;
      for (const int s : in.vertex_springs[u(last)]) {
        std::vector<int>& sp = model.springs.edit();
        int& i = sp[2 * u(s)];
        int& j = sp[2 * u(s) + 1];
        (i == last ? i : j) = v;
        if (i > j) std::swap(i, j);
      }
      in.vertex_tets[u(v)] = std::move(in.vertex_tets[u(last)]);
      in.vertex_springs[u(v)] = std::move(in.vertex_springs[u(last)]);
      in.row_stiffness.set(u(v), in.row_stiffness[u(last)]);
      in.row_damping.set(u(v), in.row_damping[u(last)]);
      in.row_scale[u(v)] = in.row_scale[u(last)];
      in.vertex_slot[model.vertex_ids[u(last)]] = v;
      for (int& r : rows)
        if (r == last) r = v;
      for (int& n : new_vertices)
        if (n == last) n = v;
    }
    rows.erase(std::remove(rows.begin(), rows.end(), v == last ? v : -1), rows.end());
    in.vertex_tets.pop_back();
    in.vertex_springs.pop_back();
    in.row_stiffness.pop_back();
    in.row_damping.pop_back();
    in.row_scale.pop_back();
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

  // the stable steps: the Gershgorin rows around the change, then their maxima (the tree's root)
  // (the tets' own terms, where the model has them: each tet around the rows once, added to those of
  // its corners that are rows)
  const detail::TetTermsView terms = detail::tet_terms_view(model);
  std::vector<double>& sums = tmp.row_sums;
  std::vector<double>& damping_sums = tmp.damping_row_sums;
  if (sums.size() < u(model.n_vertices())) sums.resize(u(model.n_vertices())), damping_sums.resize(u(model.n_vertices()));
  tmp.vertex_marks.next();
  for (const int v : rows) {
    double kb = 0.0, cb = 0.0;
    if (!model.fixed[u(v)]) row_bounds(model, v, kb, cb);
    sums[u(v)] = kb;
    damping_sums[u(v)] = cb;
    tmp.vertex_marks.mark(u(v));
  }
  if (tet_terms) {
    KeySet& around = tmp.tet_set;  // the tets at the rows, each once, in the order they come
    around.clear();
    for (const int v : rows)
      for (const int t : in.vertex_tets[u(v)]) around.insert(static_cast<std::uint64_t>(t));
    double add[4], r[4];
    const std::vector<std::uint64_t>& keys = around.keys();
    for (std::size_t j = 0; j < keys.size(); ++j) {
      if (j + 8 < keys.size()) {  // the tets come in no memory order: their rows fetched ahead
        const auto ahead = static_cast<std::size_t>(keys[j + 8]);
        __builtin_prefetch(model.tets.data() + 4 * ahead);
        __builtin_prefetch(in.tet_row_weights.data() + detail::kRowWeights * ahead);
        __builtin_prefetch(in.tet_row_weights.data() + detail::kRowWeights * ahead + 8);
      }
      const int t = static_cast<int>(keys[j]);
      const int* k = model.tets.data() + 4 * u(t);
      for (int c = 0; c < 4; ++c) r[c] = in.row_scale[u(k[c])];
      detail::tet_rows(in.tet_row_weights.data() + detail::kRowWeights * u(t), r, add);
      for (int c = 0; c < 4; ++c) {
        const int corner = k[c];
        if (tmp.vertex_marks.marked(u(corner))) sums[u(corner)] += add[c], damping_sums[u(corner)] += terms.retardation * add[c];
      }
    }
  }
  for (const int v : rows) {
    in.row_stiffness.set(u(v), sums[u(v)]);
    in.row_damping.set(u(v), damping_sums[u(v)]);
  }
  detail::stable_steps(in.row_stiffness.max(), in.row_damping.max() + detail::mass_damping_row(model), model.dt_undamped,
                       model.dt_damped);

  // workspaces sized anew (scratch: contents need not survive), a new topology for all (the implicit
  // steps' tet blocks, 1.2 kB a tet, are sized by the next such step, not here, where their growth
  // was copied under this lock)
  const std::size_t nv3 = 3 * u(model.n_vertices()), ns = u(model.n_springs());
  model.topology_id = TopologyId::next();
  for (State* s : states) {
    for (Buffer<double>* b : s->work.vertex_buffers()) b->edit().resize(nv3);
    s->work.spring_directions.edit().resize(3 * ns);
    s->work.spring_lengths.edit().resize(ns);
    s->topology_id = model.topology_id;
  }
  std::vector<int> ring;
  ring.reserve(ring_ids.size());
  for (const std::uint64_t id : ring_ids) ring.push_back(in.vertex_slot.at(id));
  const std::uint64_t topology = model.topology_id;
  ChangeMaps maps{vertex_slots.result(), tet_slots.result(), spring_slots.result(), std::move(targets), std::move(ring_ids),
                  std::move(ring_targets)};
  maps.locked_microseconds = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - locked).count();
  maps.targets_microseconds = targets_microseconds;

  // last, the new vertices' positions relaxed in every state, and a removal's ring: with the model's
  // lock shared (downgraded, so no change comes in between) and each state's in turn, in slices
  // (relax_in_slices), so that a stepping thread waits for the change itself and one slice at most,
  // and may step in between (from the interpolated positions: the relaxation goes on from where it
  // went). Nobody stepping, the transfer is the same as under the exclusive lock.
  const bool relax_new = options.transfer == Transfer::relax && !new_vertices.empty() && options.relax_sweeps > 0;
  const bool relax_ring = !ring.empty() && options.ring_sweeps > 0;  // (a ring only with Transfer::relax)
  if (!relax_new && !relax_ring) return maps;
  state_guards.clear();
  model_guard.release();
  model.lock.downgrade();
  std::shared_lock shared(model.lock, std::adopt_lock);
  bool unchanged = true;
  const auto relax_states = [&](const std::vector<int>& vertices, const std::vector<Eigen::Vector3d>& to, int sweeps,
                                bool no_energy_gain) {
    for (std::size_t s = 0; s < states.size() && unchanged; ++s) {
      std::unique_lock state_guard = lock_ahead(states[s]->lock);
      unchanged = relax_in_slices(model, shared, *states[s], state_guard, std::chrono::steady_clock::now(), vertices,
                                  to.data() + s * vertices.size(), sweeps, no_energy_gain, topology, maps.relaxation);
    }
  };
  if (relax_new) relax_states(new_vertices, maps.accelerations, options.relax_sweeps, false);
  if (relax_ring) relax_states(ring, maps.ring_accelerations, options.ring_sweeps, true);  // (never more energy)
  return maps;
}

void reserve(Model& model, std::span<State* const> states, long vertices, long tets) {
  if (!(vertices >= 0 && vertices <= 100'000'000 && tets >= 0 && tets <= 1'000'000'000))
    throw std::invalid_argument("reserve: vertices must be in [0, 1e8] and tets in [0, 1e9] (got " + std::to_string(vertices) +
                                " and " + std::to_string(tets) + ")");
  for (const State* s : states)
    if (s == nullptr) throw std::invalid_argument("reserve: a state is null");
  std::lock_guard model_guard(model.lock);
  const auto state_guards = detail::lock_states_ahead(states);
  for (const State* s : states)
    if (!detail::sized_for(model, *s)) throw std::invalid_argument("reserve: a state was sized for another model or topology (reset it first)");
  if (!model.incidence.built) detail::build_incidence(model);
  Incidence& in = model.incidence;
  const auto nv = static_cast<std::size_t>(std::max<long>(vertices, model.n_vertices()));
  const auto nt = static_cast<std::size_t>(std::max<long>(tets, model.n_tets()));
  const double per_tet = model.n_tets() > 0 ? static_cast<double>(model.n_springs()) / model.n_tets() : 1.2;
  const auto ns = std::max(static_cast<std::size_t>(model.n_springs()), static_cast<std::size_t>(std::ceil(1.1 * per_tet * static_cast<double>(nt))));
  // every array with its room in elements, Buffers and the incidence's vectors alike (those the
  // model's rules leave empty stay empty): f(array, elements), first to add up the bytes (reading
  // nothing: Buffer::edit() would move an array that a view holds), then to reserve
  const auto arrays = [&](const auto& f) {
    const auto room = [&](auto& array, std::size_t n, std::size_t width) {
      if (array.size() != 0) f(array, n * width);
    };
    for_each_model_array(model, nv, nt, ns, f);
    room(in.vertex_tets, nv, 1), room(in.vertex_springs, nv, 1);
    for (State* s : states) {
      const auto arrays = state_arrays(*s);
      for (std::size_t a = 0; a < kStateArrays; ++a) room(*arrays[a], state_array_size(a, nv, ns), 1);
      room(s->work.tet_blocks, nt, kTetBlock);
    }
  };
  // refused where it cannot fit in this machine's memory (an allocation would fail part of the way,
  // or, the pages being touched later, the system run out): the arrays, and at most 64 bytes an id in
  // each id map (2 to 4 slots of 16 bytes) and a vertex in the stable step's two trees (2 to 4 values)
  double bytes = (64.0 + 64.0) * static_cast<double>(nv) + 64.0 * static_cast<double>(nt);
  arrays([&](const auto& array, std::size_t n) { bytes += static_cast<double>(n) * sizeof(*array.data()); });
  const double memory = static_cast<double>(sysconf(_SC_PHYS_PAGES)) * static_cast<double>(sysconf(_SC_PAGE_SIZE));
  if (memory > 0 && bytes > memory) {
    std::ostringstream e;
    e << "reserve: room for " << vertices << " vertices and " << tets << " tets would take " << bytes / 1e9
      << " GB, more than this machine's " << memory / 1e9 << " GB of memory";
    throw std::invalid_argument(e.str());
  }
  // the arrays may move (even if an allocation fails part of the way): views taken before go stale,
  // as after a change
  struct NewTopology {
    Model& model;
    std::span<State* const> states;
    ~NewTopology() {
      model.topology_id = TopologyId::next();
      for (State* s : states) s->topology_id = model.topology_id;
    }
  } new_topology{model, states};
  try {
    arrays([](auto& array, std::size_t n) {
      if constexpr (requires { array.edit(); })
        array.edit().reserve(n);  // (a Buffer: a view keeps the old memory)
      else
        array.reserve(n);
    });
    in.row_stiffness.reserve(nv), in.row_damping.reserve(nv);
    in.vertex_slot.reserve(nv), in.tet_slot.reserve(nt);  // (last: these touch their memory)
  } catch (const std::bad_alloc&) {
    struct OutOfMemory : std::bad_alloc {
      std::string message;
      const char* what() const noexcept override { return message.c_str(); }
    } e;
    e.message = "reserve: not enough memory for " + std::to_string(vertices) + " vertices and " + std::to_string(tets) +
                " tets (the arrays that had room reserved keep it)";
    throw e;
  }
}

LockHolds relax_vertices(Model& model, std::span<State* const> states, std::span<const std::uint64_t> vertex_ids,
                         std::span<const Eigen::Vector3d> accelerations, int sweeps, bool no_energy_gain) {
  if (sweeps < 0 || sweeps > 10000) throw std::invalid_argument("relax_vertices: sweeps must be in [0, 10000]");
  if (accelerations.size() != states.size() * vertex_ids.size())
    throw std::invalid_argument("relax_vertices: one acceleration per state and vertex");
  for (const Eigen::Vector3d& a : accelerations)  // (a NaN target left its vertex where it was, in silence)
    if (!a.allFinite()) throw std::invalid_argument("relax_vertices: an acceleration is not finite [m/s^2]");
  std::shared_lock model_guard(model.lock);
  if (!model.incidence.built) throw std::invalid_argument("relax_vertices: the model has had no local change");
  const std::uint64_t topology = model.topology_id;
  LockHolds holds;
  std::vector<int> slots;
  std::vector<Eigen::Vector3d> targets;
  for (std::size_t s = 0; s < states.size(); ++s) {
    State* state = states[s];
    if (state == nullptr) throw std::invalid_argument("relax_vertices: a state is null");
    std::unique_lock state_guard = lock_ahead(state->lock);
    const auto held = std::chrono::steady_clock::now();
    if (!detail::sized_for(model, *state)) throw std::invalid_argument("relax_vertices: a state was sized for another topology");
    slots.clear();
    targets.clear();
    for (std::size_t k = 0; k < vertex_ids.size(); ++k) {
      const auto found = model.incidence.vertex_slot.find(vertex_ids[k]);
      if (found == model.incidence.vertex_slot.end()) continue;  // removed since
      slots.push_back(found->second);
      targets.push_back(accelerations[s * vertex_ids.size() + k]);
    }
    if (!relax_in_slices(model, model_guard, *state, state_guard, held, slots, targets.data(), sweeps, no_energy_gain, topology,
                         holds))
      break;
  }
  return holds;
}

}  // namespace viscera
