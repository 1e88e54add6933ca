// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The split step of a tissue and a tool, for a device loop (as MuJoCo's mj_step1 / mj_step2):
//
//   collide()       finds the faces each tool box overlaps and the points where the tool's surface
//                   crosses the tissue's (refinement inserts points there), from the surface tree,
//                   refitted when the vertices have moved enough since its last refit;
//   set_pose()      the device (or a trajectory) moves the tool, between the halves or at any time;
//   relax(options)  one step of the tissue (any integrator), then the contact response at the tool's
//                   pose: tissue inside the tool goes back to its surface, its velocity towards the
//                   tool is removed, and the impulse of those corrections over the step is the force
//                   on the tool (force(), the haptic force).
// Both widen the tree's boxes by a bound on how far the vertices have moved since its last refit
// (each step's dt times its largest speed, and the contact's corrections). Positions set otherwise
// are not in that bound: the engine's calls that set them (reset, copy_state, solve_static, the Python
// setters) bump State::position_writes, and the next collide() or relax() refits the tree; code that
// writes positions directly bumps it too, or calls refit().
//
// The tissue's mesh may change between calls (Multiresolution): pass each change to update()
// (e.g. from Multiresolution::on_change), which patches the surface tree locally.
//
// Threads: every call takes the Interaction's own mutex, then the model's lock shared and the
// state's lock (as step() does), so calls from several threads are serialised, never torn. The
// references that tool(), contacts(), contact() and tree() return are for the thread that makes the
// calls (the next call changes them). Run the loop that changes the mesh (and so calls update())
// in the thread that steps the tissue: a step between a change and its update() is refused (the
// interaction has not followed the mesh yet). lock() holds the mutex for a reader of those references
// (ToolRefinement reads the contacts so, and lets go before it changes the mesh).

#include <chrono>
#include <condition_variable>
#include <mutex>
#include <shared_mutex>
#include <optional>
#include <span>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "viscera/change.hpp"
#include "viscera/concurrency.hpp"
#include "viscera/contact.hpp"
#include "viscera/model.hpp"
#include "viscera/state.hpp"
#include "viscera/step.hpp"
#include "viscera/surface_tree.hpp"
#include "viscera/tool.hpp"

namespace viscera {

// What collide() found, for each tool box: the faces it overlaps and the intersection points of
// the tool's surface and the tissue's (world positions at the state's positions).
struct Contacts {
  std::vector<int> faces;                // face indices of the surface tree (box of each in face_box)
  std::vector<int> face_box;             // the tool box of each entry of faces
  std::vector<Eigen::Vector3d> points;   // [m], intersection points of all boxes and faces
  std::vector<int> point_entry;          // the entry of faces (and face_box) each point lies on
  bool empty() const { return faces.empty(); }
  void clear() { faces.clear(), face_box.clear(), points.clear(), point_entry.clear(); }  // (keeps the room)
};

class Interaction {
 public:
  // The tissue's surface is the boundary of the model's rest mesh (or, with a live mesh, the given
  // faces: LiveMesh::boundary(); update() refuses a change of faces for the first). Throws
  // std::invalid_argument for an invalid tool (validate, its pose and velocity included) or a state
  // not sized for the model's topology.
  Interaction(const Model& model, State& state, Tool tool, const ContactOptions& options = {});
  Interaction(const Model& model, State& state, Tool tool, std::span<const BoundaryFace> faces,
              const ContactOptions& options = {});

  // Moves the tool (pose and velocity, see Tool). Throws std::invalid_argument for what
  // validate(pose, velocity) refuses (tool.hpp); allocates nothing.
  void set_pose(const Pose& pose, const Twist& velocity = {});
  static constexpr double kMaxToolSpeed = viscera::kMaxToolSpeed;  // [m/s], [rad/s] (tool.hpp's)
  const Tool& tool() const { return tool_; }

  // The first half: collision detection at the state's positions. The tree is refitted when the
  // vertices may have moved more than ContactOptions::refit_fraction of the tool's smallest half
  // extent since its last refit (its queries are widened by that bound), or the state's
  // position_writes changed since then. Allocates nothing while
  // the contact stays within the room reserved at construction (1024 faces); a larger one grows it once.
  const Contacts& collide();
  const Contacts& contacts() const { return contacts_; }

  // The second half: step() with these options, then the contact response. Returns step()'s info;
  // contact() holds the response's. Throws as step() does (the contact is then not applied), and
  // DivergenceError where a vertex moved farther in the step, against the body's mean (mass-weighted)
  // velocity, than the tissue's rest extent (its rest bounding box's diagonal): a run gone unstable,
  // whose positions the next collide() and refinement would otherwise take (finite values up to
  // 1e150 pass the step's own checks between its stretch checks, and overflowed there).
  // Allocates nothing (as step() and collide()).
  StepInfo relax(const StepOptions& options);
  const ContactResult& contact() const { return contact_; }
  // [N] on the tool, over the last relax; [N m] about the tool origin (both under the mutex: a
  // device thread may read them while another steps)
  Eigen::Vector3d force() const {
    std::lock_guard guard(mutex_);
    return contact_.force;
  }
  Eigen::Vector3d torque() const {
    std::lock_guard guard(mutex_);
    return contact_.torque;
  }

  // Refits the surface tree to the state now: after positions were written by hand (collide() and
  // relax() track only the engine's own moves). The next contact response then pushes faces however
  // deep they are pierced (it otherwise skips a face pierced deeper than the tool and the tissue
  // moved since the last response: see ContactSolver::resolve).
  void refit();

  // Follows a change applied to the model and the state (apply_change's maps): patches the tree, and
  // drops the contacts (they index the tree and the state as they were: collide() again).
  // collide(), relax() and refit() that find the model changed and not yet followed (a change made in
  // another thread, between its end and its on_change) wait for update() up to kFollowWait, with
  // this object's mutex and the locks let go, then go on; past it they throw (check_topology).
  void update(const MeshChange& change, const ChangeMaps& maps);
  static constexpr std::chrono::milliseconds kFollowWait{100};

  const SurfaceTree& tree() const { return tree_; }
  // (taken ahead of the calls that step, as a state's lock by a refinement thread: a thread that calls
  // collide() and relax() without pause starved a refinement thread that read the contacts)
  std::unique_lock<StateLock> lock() const { return viscera::lock_ahead(mutex_); }
  const Model& model() const { return model_; }
  const State& state() const { return state_; }
  // Throws std::invalid_argument if the model's mesh changed since update() last followed it, or the
  // state is not sized for the model: before the tree's or the contacts' slots index the state. For a
  // caller holding lock(), the model's lock shared and the state's lock.
  void check_topology() const;
  // The contact options: set_options() checks them against the tool (std::invalid_argument) under
  // the mutex, between two calls of another thread. options() is for the thread that sets them.
  const ContactOptions& options() const { return options_; }
  void set_options(const ContactOptions& options);

 private:
  void reserve();
  ContactOptions options_;
  const Model& model_;
  State& state_;
  Tool tool_;
  SurfaceTree tree_;
  ContactSolver solver_;
  Contacts contacts_;
  ContactResult contact_;
  // (the caller holds the three locks: waits while the model has changed and update() has not followed)
  void await_update(std::unique_lock<StateLock>& guard, std::shared_lock<ModelLock>& model_guard,
                    std::unique_lock<StateLock>& state_guard);
  mutable StateLock mutex_;  // (update() and lock() take it ahead of the others)
  std::condition_variable_any followed_;  // update() has followed a change
  bool changed_ = true;         // the mesh changed since the tree's last refit
  double slack_ = 0.0;          // [m] how far any vertex may have moved since the tree's last refit
  std::uint64_t fitted_writes_ = 0;  // the state's position_writes at the tree's last refit
  Eigen::AlignedBox3d rest_box_;  // [m] of the rest positions (the added ones too)
  std::optional<Pose> resolved_pose_;  // the tool's pose at the last contact response
  std::vector<int> candidates_;
  void refit_unlocked();
  double refit_slack() const;
  [[gnu::cold]] void check_not_diverged_unlocked(double dt, double extent, const StepOptions& step_options);
};

}  // namespace viscera
