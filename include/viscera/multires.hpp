// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Online multiresolution: a model whose rest mesh is refined and coarsened while it is simulated.
//
// A Multiresolution ties a model, the states that run on it and its live rest mesh (live_mesh.hpp):
// every operation changes the live mesh, turns the change into a change record and applies it to the
// model and every attached state (apply_change, change.hpp), locally. The policies choose what to
// insert and remove: explicit points and vertices, a quality bound, a sizing field; each call takes a
// budget (operations, microseconds) so that a real-time loop can spread the work over its steps.
// Distances and sizes are those of the rest configuration.
//
// Threads: a call holds the Multiresolution's own mutex throughout, and the model's lock (exclusive)
// and the attached states' locks only while a change is applied (apply_change), one operation at a
// time, so that threads stepping the states get in between operations.

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <optional>
#include <span>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>

#include "viscera/change.hpp"
#include "viscera/concurrency.hpp"
#include "viscera/interrupt.hpp"
#include "viscera/live_mesh.hpp"
#include "viscera/model.hpp"
#include "viscera/state.hpp"

namespace viscera {

// How much work one call may do: it stops before the first operation past either limit, and then
// (under Transfer::relax) relaxes its batch (TransferOptions::batch_sweeps), which the limit does not
// bound: a hard deadline needs a smaller max_microseconds.
struct Budget {
  long max_operations = std::numeric_limits<long>::max();  // successful and refused alike
  double max_microseconds = std::numeric_limits<double>::infinity();  // [us]
  // polled about every 50 ms between two operations (under the Multiresolution's mutex: see
  // interrupt.hpp); true stops the call as a spent budget does, with OperationStats::interrupted set,
  // but without the closing relaxation of its batch (each change relaxed its own vertices)
  InterruptCallback interrupted = {};
};

// What one call did.
struct OperationStats : OperationCounts {
  long has_force = 0;         // refused removals of a vertex under an external force (in refused too)
  double microseconds = 0.0;  // wall time of the call [us]
  // of which: in the live mesh's operations (CGAL and the domain, under this object's mutex only),
  // and in applying their changes to the model and its states (apply_change) [us]
  double mesh_microseconds = 0.0;
  double model_microseconds = 0.0;
  // How long a thread stepping the model beside the call could not step [us]: the model's lock held
  // exclusively by each change (apply_change; of model_microseconds), the states' locks held before
  // it for the relaxation's targets (ChangeMaps::targets_microseconds) and after it for its relaxation
  // (ChangeMaps::relaxation, in slices), and a state's lock held by the call's final relaxation of its
  // new vertices and rings together (relax_vertices, the model's lock shared, in holds of about
  // kRelaxSliceMicroseconds). In all, and the longest single hold (a stepping thread gets in between
  // two: the longest it waits at once).
  double locked_microseconds = 0.0;
  double longest_lock_microseconds = 0.0;
  bool complete = true;       // false when the budget ran out with work left
  bool interrupted = false;   // Budget::interrupted stopped the call (complete is then false)
  std::vector<std::uint64_t> added_vertices;  // ids of the vertices the call added (inserted or split)
};

// Target edge length h(x) [m]: h_min at the regions of interest, growing in proportion to the
// distance d from the nearest of them: h(x) = min(h_max, h_min + slope * d).
struct SizingField {
  double h_min = 0.0;                                        // [m]
  double h_max = std::numeric_limits<double>::infinity();    // [m]
  double slope = 0.5;                                        // dimensionless (m of h per m of distance)
  std::vector<Eigen::Vector3d> points;                       // [m]
  struct Box { Eigen::Vector3d lo, hi; };                    // axis-aligned [m]
  std::vector<Box> boxes;
  struct Ball { Eigen::Vector3d centre; double radius; };    // [m]
  std::vector<Ball> balls;
  double distance(const Eigen::Vector3d& x) const;  // to the nearest region [m]; infinite with none
  double at(const Eigen::Vector3d& x) const;        // h(x) [m]
};

// adapt() refuses a sizing field that asks for more tets than this (a lower bound on the refined
// mesh's count, from each tet's volume and h there; refine_region too): std::invalid_argument.
inline constexpr double kMaxAdaptTets = 5e6;

struct AdaptOptions {
  // Hysteresis band eta: a tet is refined when its longest edge exceeds (1 + eta) h at its centroid;
  // a non-reference vertex is removed when its longest edge is below h / (1 + eta). With eta = 0.5 a
  // freshly split edge (>= 0.75 h) is not coarsened, and a coarsened region (edges ~ 2 h / 1.5) not
  // refined again, so a steady field does not flicker.
  double hysteresis = 0.5;
  bool refine = true;
  bool coarsen = true;
  // No insertion makes an edge shorter than this fraction of h at the tet it refines.
  double min_edge_fraction = 0.4;
  // Throws std::invalid_argument naming a value out of range (hysteresis in [0, 10], min_edge_fraction
  // in [0, 1]); adapt() and ToolRefinement check with it.
  void validate() const;
};

struct QualityOptions {
  // Circumradius-to-shortest-edge bound B: a tet above it gets its circumcentre inserted. B >= 2
  // makes Delaunay refinement terminate (with the minimum edge length as a second guard). A radius-
  // edge bound does not remove slivers: report the minimum dihedral angle (tet_quality) as well.
  double radius_edge_bound = 2.0;
  // Optional bound varying in space (e.g. with local strain), evaluated at the tet's centroid [m].
  std::function<double(const Eigen::Vector3d&)> bound_at;
  // No insertion makes an edge shorter than this fraction of the longest edge of the tet it refines
  // (its circumcentre is at least half that from every vertex).
  double min_edge_fraction = 0.4;
  // Throws std::invalid_argument naming a value out of range (radius_edge_bound finite and >= 1 unless
  // bound_at is given, min_edge_fraction in [0, 1]); refine_quality() checks with it.
  void validate() const;
};

class Multiresolution {
 public:
  // Makes the model's rest mesh live (see LiveMesh: its boundary must be Delaunay) and carries the
  // given states along every change. Non-Delaunay interior tets of the model are replaced by Delaunay
  // ones of the same region at once (an initial change).
  Multiresolution(Model& model, std::vector<State*> states = {}, const LiveMeshOptions& mesh_options = {},
                  const TransferOptions& transfer = {});

  // States carried through every change (each must be sized for the model's current topology). An
  // attached state gets the room the model's arrays have (after reserve(): no change up to that size
  // copies its arrays either), except in an array a view holds (that one's first growth copies it).
  // The model and the attached states must outlive this object, or be detached first, and stay where
  // they are (it holds pointers: an attached State destroyed, or moved by a std::vector that grows,
  // is a use-after-free at the next call).
  void attach(State& state);
  void detach(const State& state);
  std::vector<State*> states() const;

  // How changes carry the states (new vertices, removals' rings): each call takes a copy when it
  // starts. Both take the mutex (set_transfer waits for a running call to end, then checks the
  // options: std::invalid_argument on one out of range, and nothing changes).
  TransferOptions transfer() const;
  void set_transfer(const TransferOptions& options);
  // Called after every applied change (under the Multiresolution's mutex, outside the model's lock):
  // collision trees, viewers and per-element user data follow the mesh from here. It must not call
  // this Multiresolution (std::logic_error), and what it throws leaves the change applied and the
  // call ended (the exception passes through), so followers that missed it must be rebuilt. Set it
  // before calls start from other threads (each change reads it under the mutex).
  std::function<void(const MeshChange&, const ChangeMaps&)> on_change;

  // explicit operations (insert: see LiveMesh::Mode; refinement splits the boundary faces the points
  // encroach upon, as the policies do)
  // (`how`: this call's transfer instead of `transfer().transfer`; `min_edge` [m]: a point closer
  // than this to a vertex of its conflict zone, its nearest vertex included, is refused as too close,
  // above the live mesh's min_edge_length; a boundary split it causes keeps the same floor)
  OperationStats insert(std::span<const Eigen::Vector3d> points, const Budget& budget = {},
                        LiveMesh::Mode mode = LiveMesh::Mode::point, std::optional<Transfer> how = std::nullopt,
                        double min_edge = 0.0);
  // (`ring_sweeps`: this call's instead of `transfer().ring_sweeps`.) A removal refused for its
  // re-triangulated hole (across the boundary, or a flat tet) is tried again at the end of the call
  // while that removes any (a vertex removed after it may have blocked it), then together with the
  // other such refused vertices among its neighbours (LiveMesh::remove of a group); only what is still
  // refused is counted (removal_conflict, removal_flat), each vertex once. adapt's coarsening and ToolRefinement's release do the same.
  OperationStats remove(std::span<const std::uint64_t> vertex_ids, const Budget& budget = {},
                        std::optional<int> ring_sweeps = std::nullopt);
  // refines the ball (centre [m], radius [m], rest configuration) to edge length h [m] (the sizing
  // field of the ball, growing outside it with slope 0.5), no coarsening
  OperationStats refine_region(const Eigen::Vector3d& centre, double radius, double h, const Budget& budget = {});
  // policies
  OperationStats refine_quality(const QualityOptions& options = {}, const Budget& budget = {});
  OperationStats adapt(const SizingField& field, const AdaptOptions& options = {}, const Budget& budget = {},
                       std::optional<int> ring_sweeps = std::nullopt);

  // Renumbers the model's slots in a spatially coherent order (viscera::renumber) and carries every
  // attached state along; on_change is called with an empty change and the maps.
  ChangeMaps renumber();

  // Room in the model's and every attached state's arrays for a mesh of up to `vertices` vertices and
  // `tets` tets (viscera::reserve), so that no change up to that size copies an array under the
  // model's lock; for the largest mesh the simulation will reach, before its loop. A new topology, as
  // renumber(): on_change is called with an empty change and empty maps.
  void reserve(long vertices, long tets);

  // The live mesh, for a thread that no other thread's call on this Multiresolution can overlap;
  // inspect() calls f(mesh) under the Multiresolution's mutex, for any thread.
  const LiveMesh& mesh() const { return mesh_; }
  template <class F>
  auto inspect(F&& f) const {
    const Held guard(*this);
    return f(mesh_);
  }
  const Model& model() const { return model_; }
  // LiveMesh::validate, and the model's tets, vertices and ids equal the live mesh's
  void validate() const;

 private:
  class Call;
  ChangeMaps apply(const MeshChange& change, const TransferOptions& options, OperationStats* stats = nullptr);
  void refuse_out_of_step() const;
  std::string failed_;  // why the model refused a change of the live mesh (then every call is refused)
  TransferOptions transfer_;
  Model& model_;
  std::vector<State*> states_;
  LiveMesh mesh_;
  mutable Mutex mutex_;
  // the thread holding mutex_: a call from it (this object's on_change, a policy's callback) throws
  // std::logic_error, where it waited for itself for ever
  mutable std::atomic<std::thread::id> holder_{};
  class Held {
   public:
    explicit Held(const Multiresolution& m) : m_(m) {
      if (m.holder_.load(std::memory_order_relaxed) == std::this_thread::get_id())
        throw std::logic_error(
            "Multiresolution: called from its own on_change (or a policy's callback), under its mutex: call it after the call returns");
      m.mutex_.lock();
      m.holder_.store(std::this_thread::get_id(), std::memory_order_relaxed);
    }
    ~Held() {
      m_.holder_.store(std::thread::id{}, std::memory_order_relaxed);
      m_.mutex_.unlock();
    }
    Held(const Held&) = delete;
    Held& operator=(const Held&) = delete;

   private:
    const Multiresolution& m_;
  };
  std::uint64_t topology_ = 0;  // the model's topology after the last change made here
  // tets whose refinement point was refused, with the smallest minimum edge that may lift it (0: no
  // size does): the policies do not retry them until a change destroys them (else every call of a
  // real-time loop spends its budget on the same refusals)
  std::unordered_map<std::uint64_t, double> stuck_;
  void remember_refusal(std::uint64_t tet, InsertStatus status, double min_edge);
  bool stuck(std::uint64_t tet, double min_edge) const;
};

}  // namespace viscera
