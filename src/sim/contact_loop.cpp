// SPDX-License-Identifier: GPL-3.0-or-later
// The loop of a tissue and a tool (contact_loop.hpp).
#include "viscera/contact_loop.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>

namespace viscera {

LoopRecord run_contact_loop(Interaction& interaction, const Trajectory& path, ToolRefinement* refinement,
                            const LoopOptions& options) {
  if (!std::isfinite(options.until)) throw std::invalid_argument("the loop's end time must be finite [s]");
  if (path.empty()) throw std::invalid_argument("the loop's trajectory has no keyframe (it held the tool at the origin)");
  using Clock = std::chrono::steady_clock;
  const auto us = [](Clock::time_point a, Clock::time_point b) {
    return std::chrono::duration<double, std::micro>(b - a).count();
  };
  const Model& model = interaction.model();
  const State& state = interaction.state();
  LoopRecord record;
  // room for the iterations at the current step (refinement may shrink it: the vectors grow then)
  const double dt0 = stable_dt(model, options.integrator);
  const double span = options.until - state.time;
  if (span > 0 && dt0 > 0) {
    const std::size_t n = static_cast<std::size_t>(std::min(span / dt0 * 1.25 + 16, 5e7));
    for (auto* v : {&record.time, &record.dt, &record.collision_us, &record.refinement_us, &record.locked_us, &record.relaxation_us})
      v->reserve(n);
    record.vertices.reserve(n), record.tets.reserve(n), record.contact_faces.reserve(n), record.force.reserve(3 * n);
  }
  StepOptions step_options;
  step_options.integrator = options.integrator;
  auto next_poll = Clock::now() + std::chrono::milliseconds(50);
  while (state.time < options.until) {
    const double t = state.time;
    interaction.set_pose(path.at(t), path.velocity(t));
    const auto t0 = Clock::now();
    const Contacts& contacts = interaction.collide();
    const int faces = static_cast<int>(contacts.faces.size());
    const auto t1 = Clock::now();
    double locked = 0.0;
    if (refinement) {
      const ToolRefinementStats s = refinement->update(interaction, options.refinement_budget);
      locked = std::max({s.points.longest_lock_microseconds, s.released.longest_lock_microseconds,
                         s.adapted.longest_lock_microseconds});
    }
    const auto t2 = Clock::now();
    step_options.dt = stable_dt(model, options.integrator);
    const StepInfo info = interaction.relax(step_options);
    const auto t3 = Clock::now();
    if (!(state.time > t))  // (a time too large for the step to advance: the loop would not end)
      throw std::invalid_argument("the contact loop's time (" + std::to_string(t) + " s) does not advance by a step");
    record.time.push_back(t);
    record.dt.push_back(info.dt);
    record.collision_us.push_back(us(t0, t1));
    record.refinement_us.push_back(refinement ? us(t1, t2) : 0.0);
    record.locked_us.push_back(locked);
    record.relaxation_us.push_back(us(t2, t3));
    record.vertices.push_back(model.n_vertices());
    record.tets.push_back(model.n_tets());
    const Eigen::Vector3d force = interaction.force();
    record.force.insert(record.force.end(), force.data(), force.data() + 3);
    record.contact_faces.push_back(faces);
    if (options.interrupted && t3 >= next_poll) {
      next_poll = t3 + std::chrono::milliseconds(50);
      if (options.interrupted()) throw Interrupted("the contact loop was interrupted");
    }
  }
  return record;
}

}  // namespace viscera
