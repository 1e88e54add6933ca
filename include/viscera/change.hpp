// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// A local change of the rest mesh (a change record), and its application to a model and its states.
//
// The mesh layer (live_mesh.hpp) turns each insertion or removal into a MeshChange: the tets it
// destroyed and created and the vertices it added (with the barycentric sources their state is
// interpolated from) or removed, all named by persistent id. apply_change updates the model locally:
// only the elements around the change are touched, each affected parameter recomputed from its
// incident tets by the same rules as a fresh model (no running sums), and the stable steps re-derived.
// It returns which slots were removed, moved and added, so that anything indexed by slot (a collision
// tree, a viewer, user arrays) can follow.

#include <array>
#include <cstdint>
#include <span>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "viscera/model.hpp"
#include "viscera/state.hpp"

namespace viscera {

inline constexpr std::uint64_t kNoId = ~std::uint64_t{0};  // an unused source

struct AddedVertex {
  std::uint64_t id = kNoId;                  // new, never used before in the model
  Eigen::Vector3d rest_position{0, 0, 0};    // [m]
  std::array<std::uint64_t, 4> sources{kNoId, kNoId, kNoId, kNoId};  // existing vertex ids, kNoId if unused
  std::array<double, 4> weights{0, 0, 0, 0};  // barycentric weights of the sources, in [0, 1] summing to 1
};

struct AddedTet {
  std::uint64_t id = kNoId;                   // new, never used before in the model
  std::array<std::uint64_t, 4> vertices{};    // vertex ids, positively oriented at rest
};

// A triangle of the domain's boundary, oriented with its normal pointing out of the body.
struct BoundaryFace {
  std::uint64_t id = kNoId;                  // persistent
  std::array<std::uint64_t, 3> vertices{};  // vertex ids
};

struct MeshChange {
  std::vector<AddedVertex> added_vertices;
  std::vector<std::uint64_t> removed_vertices;  // ids; no tet may use them after the change
  std::vector<std::uint64_t> removed_tets;      // ids
  std::vector<AddedTet> added_tets;
  // the boundary surface (for collision trees and viewers; apply_change does not need them)
  std::vector<std::uint64_t> removed_faces;  // ids
  std::vector<BoundaryFace> added_faces;
  bool empty() const {
    return added_vertices.empty() && removed_vertices.empty() && removed_tets.empty() && added_tets.empty();
  }
};

// How the state of a new vertex is made.
enum class Transfer {
  interpolate,  // position and velocity interpolated from the sources (barycentric, in the deformed
                // configuration): what the paper does; reproduces an affine deformation exactly
  relax,        // interpolated, then the new vertices' positions relaxed to their local dynamic
                // equilibrium with every other vertex held: the forces on each (springs, damping,
                // gravity) give it the acceleration interpolated from its sources, so that it moves
                // with its surroundings (at rest: its static equilibrium). An interpolated vertex is
                // not where the finer mesh wants it: its springs would start stretched. A removal's
                // ring (the kept free vertices of the removed vertex's tets), whose masses and
                // springs change, is relaxed the same way towards the acceleration field around it
                // before the change (the affine least-squares fit over those tets' corners: the
                // finer mesh's short modes left out). The coarser mesh cannot hold the finer one's
                // field, so its kept vertices must be placed anew; an insertion needs no such step,
                // the finer mesh holding the coarser one's field. A vertex under an external force
                // is not moved. A ring relaxation that would leave more potential energy around the
                // ring than the removal did is undone, and so is a Multiresolution call's closing
                // batch that holds rings (it added energy to an oscillating body at every removal: an
                // undamped block refined and coarsened 200 times, E/E0 1.169; 0.991 with the check).
};
Transfer transfer_from_name(std::string_view name);  // throws std::invalid_argument
const char* name(Transfer transfer);

struct TransferOptions {
  Transfer transfer = Transfer::relax;
  int relax_sweeps = 8;   // Newton sweeps over the new vertices of one change (a 3x3 solve per vertex)
  // Newton sweeps over a removal's ring (each costs about what the model update of a removal does
  // under eq. 2, several times that under isotropic_fit: `viscera bench refine`); 0: no ring
  int ring_sweeps = 2;
  // A call that makes many changes (Multiresolution) relaxes their new vertices and rings together at
  // its end, each with the others free: the relaxation of one change is stale once its neighbours change.
  int batch_sweeps = 32;
  // throws std::invalid_argument for sweeps out of range (relax and ring [0, 1000], batch [0, 10000])
  void validate() const;
};

// Makes room in every array of the model, its incidence and the given states for a mesh of up to
// `vertices` vertices and `tets` tets (springs: as many per tet as now, and a tenth more), so that
// changes up to that size never grow an array. Without it, a change that grows arrays past their room
// makes their new memory before its exclusive part (grown copies of the model's arrays, touched
// storage for the states'), but copies the states' positions, velocities and forces into it inside
// that part, and a stepping thread waits for that: 1.3-1.4 ms at the first insertion into box20's
// 103655 tets with 2 states on this project's machine, against 0.1-0.3 ms with reserve (viscera bench
// refine, its growth; 9-12 ms when the whole growth was inside). Call it before the loop, for
// the largest mesh the simulation will reach; it never shrinks an array (sizes below the current
// ones change nothing). Builds the incidence if no change has yet. Takes the model's lock and each
// state's exclusively. The arrays may move, so the model and the given states get a new topology_id,
// as after a change: views taken before go stale, and other states of the model must be reset.
// std::invalid_argument for a negative size or one above 1e8 vertices or 1e9 tets, room that would
// not fit in the machine's physical memory (nothing changes then), or a state sized for another
// topology; std::bad_alloc, with a message, if memory runs out part of the way (nothing is lost).
void reserve(Model& model, std::span<State* const> states, long vertices, long tets);

struct LockHolds {  // how long a call held a state's lock [us]: in all, the longest single hold, how many
  double total_microseconds = 0.0;
  double longest_microseconds = 0.0;
  int count = 0;
};

// Slots before and after a change, for one kind of element.
struct SlotChanges {
  std::vector<int> removed;               // slots before the change of the elements it removed
  std::vector<std::pair<int, int>> moved;  // (slot before, slot after) of kept elements that moved
  std::vector<int> added;                 // slots after the change of the elements it created
};

struct ChangeMaps {
  SlotChanges vertices, tets, springs;
  // with Transfer::relax: the acceleration [m/s^2] each new vertex was relaxed towards, per state
  // (state s, added vertex k at s * #added + k), for relax_vertices
  std::vector<Eigen::Vector3d> accelerations;
  // with Transfer::relax: a removal's ring (ids; see Transfer::relax) and the accelerations it was
  // relaxed towards (state s, ring vertex k at s * #ring + k)
  std::vector<std::uint64_t> ring;
  std::vector<Eigen::Vector3d> ring_accelerations;
  // how long the call held the model's lock exclusively [us] (a stepping thread waits that long; the
  // new tets' rest data were computed before, under the lock shared)
  double locked_microseconds = 0.0;
  // how long it held the states' locks before that, the model's shared, for the relaxation's targets
  // [us] (a thread stepping one of the states waits that long; 0 without Transfer::relax)
  double targets_microseconds = 0.0;
  // with Transfer::relax: its holds of the states' locks after that, the model's shared, for the
  // relaxation of the new vertices and the ring (in slices: see apply_change)
  LockHolds relaxation{};
};

// Applies a change to the model and carries every state in `states` through it: new vertices get
// interpolated (and, by default, relaxed) positions and velocities and zero external force, and are
// fixed when every source is; the other vertices keep their state. New tets and springs take the
// slots of the removed ones (in place: the arrays keep their order, so a tool that refines where it goes
// and coarsens behind it does not scatter them), the rest of the removed ones are swap-removed (the last
// element takes the slot) and the rest of the new ones appended; removed vertices are swap-removed and
// new ones appended. Arrays so stay compact, and a slot may be both removed and added. The model and the
// given states get a new topology_id; other states of the model are refused by every call until
// reset() sizes them anew. Checks the whole change first (ids exist or are new, weights in [0, 1] summing to 1 that
// place each new vertex at its rest position among its sources, orientation
// and volume of the new tets, every remaining vertex still in a tet, no external force on a removed
// vertex, states sized for the model): on an error, std::invalid_argument and nothing changes. It does
// not check how the new tets lie among the others (O(n)): a change must keep the mesh conforming, as a
// LiveMesh's changes do, and a change of one's own that adds a tet over others is applied as given
// (check_mesh(rest_mesh(model)) or validate(model) finds it; Python's apply_change checks it first). Takes
// the model's lock and each state's lock exclusively for the change itself, after computing the new
// tets' rest data (volumes, the rule's springs or fibres, stable-step weights) under the model's lock
// shared, so that steps go on meanwhile, and the relaxation's targets with the states' locks held too.
// With Transfer::relax, the relaxation comes last, with the model's lock shared (downgraded: no other
// change comes in between) and each state's in holds of about kRelaxSliceMicroseconds, as in
// relax_vertices: a thread stepping a state may step between the change and the relaxation, or
// between two slices, and the relaxation goes on from there (nobody stepping, the transfer is that of
// a relaxation under the exclusive lock); a change waiting for the model's lock ends it early. A
// reader may so see a state interpolated but not yet relaxed. O(size of the change) after the first
// call, which builds the model's incidence (O(#T)).
ChangeMaps apply_change(Model& model, std::span<State* const> states, const MeshChange& change,
                        const TransferOptions& options = {});

// Renumbers the model's slots in a spatially coherent order: vertices by the Morton (Z-order) code of
// their rest positions, tets and springs by their vertices in that order. Refinement appends vertices
// and removals swap-remove, so after many changes neighbours lie far apart in the arrays and the step
// loses speed to cache misses; call this now and then (O(#T log #T)). Ids, parameters and every given
// state's values stay with their elements (only slots change: ChangeMaps lists each moved element);
// the model and the given states get a new topology_id (other states must be reset). Takes the
// model's lock and each state's lock exclusively. With a Multiresolution, call its renumber().
ChangeMaps renumber(Model& model, std::span<State* const> states);

// Relaxes the given vertices (persistent ids; ones removed since are skipped) of every state to
// their local dynamic equilibrium (see Transfer::relax) towards the given accelerations (state s,
// vertex k at s * #ids + k: those apply_change returned), every other vertex held: Gauss-Seidel
// sweeps of 3x3 Newton steps, each at most a quarter of the vertex's shortest spring. For the
// vertices a batch of changes added together. Takes the model's lock shared and each state's lock in
// turn, in holds of about kRelaxSliceMicroseconds (or as long as the last hand-over to a waiting
// thread took, if longer: on a loaded machine it so keeps at least half of its time). At the end of
// each, a thread waiting for the state gets it (StateLock::yield: this call takes it back right after
// that step), and a change waiting for the model gets both. A stepping thread so waits about that long
// at most, where a whole relaxation of hundreds of vertices takes tens of milliseconds; a state
// stepped in between is relaxed on from where it went (a smoother then, not the exact transfer of an
// undisturbed relaxation, which it stays when nobody steps). A mesh change made in between ends it,
// and what was relaxed stays. With `no_energy_gain`, a state's relaxation that leaves more potential
// energy around the vertices (their springs, tets' own terms, weight and external forces) than it
// found is undone, unless a step came in between (as apply_change does for a removal's ring: a
// ring relaxed to its dynamic equilibrium can add energy to an oscillating body at every removal).
// Returns its holds of the states' locks (one per slice, waited for or not). std::invalid_argument
// for sweeps outside [0, 10000], an acceleration not finite or not one per state and vertex.
inline constexpr double kRelaxSliceMicroseconds = 100.0;
LockHolds relax_vertices(Model& model, std::span<State* const> states, std::span<const std::uint64_t> vertex_ids,
                         std::span<const Eigen::Vector3d> accelerations, int sweeps, bool no_energy_gain = false);

}  // namespace viscera
