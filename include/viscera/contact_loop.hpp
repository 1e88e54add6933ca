// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The loop of a tissue and a tool (the paper's iteration): the tool's pose from a trajectory, then
// collision detection, refinement at the tool (when the mesh is live), and one relaxation step of the
// stable size the current mesh allows; each phase timed, the force on the tool recorded.

#include <vector>

#include "viscera/interaction.hpp"
#include "viscera/step.hpp"
#include "viscera/tool.hpp"
#include "viscera/tool_refinement.hpp"

namespace viscera {

struct LoopOptions {
  double until = 0.0;  // [s]: iterations run while the state's time is below this
  Integrator integrator = Integrator::symplectic_euler;  // its stable step, re-derived every iteration
  Budget refinement_budget;                              // per iteration
  InterruptCallback interrupted;                         // polled about every 50 ms
};

// One entry per iteration.
struct LoopRecord {
  std::vector<double> time;           // [s] at the iteration's start
  std::vector<double> dt;             // [s] the step taken
  std::vector<double> collision_us;   // [us] wall time of collision detection (refit, queries, points)
  std::vector<double> refinement_us;  // [us] of the refinement at the tool (0 without one)
  // [us] of refinement_us, its longest single hold of the model's lock (exclusive) or of the state's:
  // the longest a thread stepping this model beside the refinement (a haptic loop) would have waited
  // at once (OperationStats::longest_lock_microseconds)
  std::vector<double> locked_us;
  std::vector<double> relaxation_us;  // [us] of the relaxation step and the contact response
  std::vector<int> vertices, tets;    // of the mesh during the relaxation
  std::vector<double> force;          // #I x 3 [N] on the tool by the tissue
  std::vector<int> contact_faces;     // faces the tool overlapped at collision detection
  std::size_t size() const { return time.size(); }
};

// Runs iterations until the state's time reaches options.until: the tool at path.at(t) with
// path.velocity(t), Interaction::collide, ToolRefinement::update (when refinement is not null), and
// Interaction::relax with the stable step of the integrator on the current mesh. Throws what they
// throw (the record of the iterations before is then lost), Interrupted when asked to stop.
LoopRecord run_contact_loop(Interaction& interaction, const Trajectory& path, ToolRefinement* refinement,
                            const LoopOptions& options);

}  // namespace viscera
