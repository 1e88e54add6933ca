// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The measurement behind `viscera bench refine`: the latency of one insertion and one removal with
// all bookkeeping (live mesh, change record, model parameters, every state), beside the bare CGAL
// operations on the same points in the same run.

#include <cstdint>
#include <vector>

#include "viscera/model.hpp"

namespace viscera {

struct RefineTimings {
  int tets = 0, vertices = 0, states = 0;
  // per sample [us]; the full operations through Multiresolution, the bare ones on a plain CGAL
  // Delaunay_triangulation_3 of the same points (insert(p, hint) with the containing cell as hint,
  // remove(v)); samples that the live mesh refused are left out of both
  std::vector<double> insert_us, remove_us, bare_insert_us, bare_remove_us;
  // the parts of each full operation (OperationStats): in the live mesh, and in the model's update
  // (apply_change), and of the latter the locks held that a stepping thread waits for, in all and the
  // longest hold [us]
  std::vector<double> insert_mesh_us, insert_model_us, remove_mesh_us, remove_model_us, insert_locked_us, remove_locked_us,
      insert_longest_lock_us, remove_longest_lock_us;
};

// Inserts and removes `samples` points of a random walk (steps of `step` metres) inside the model's
// rest mesh, one at a time, each removed right after it was inserted, so that the mesh is the same
// for every sample. `states` states are attached (at rest).
RefineTimings time_refinement(const Model& model, int samples, int states, double step, std::uint64_t seed);

}  // namespace viscera
