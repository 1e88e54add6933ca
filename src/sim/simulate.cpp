// SPDX-License-Identifier: GPL-3.0-or-later
// Runs of many steps with recorded probes.

#include "viscera/simulate.hpp"

#include <chrono>
#include <cmath>
#include <mutex>
#include <shared_mutex>
#include <stdexcept>
#include <string>

#include "../core/stepping.hpp"

namespace viscera {

Recording simulate(const Model& model, State& state, const StepOptions& options, double duration,
                    const std::vector<int>& probes, double sample_interval) {
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);  // before the first record reads the state
  if (!(std::isfinite(duration) && duration >= 0.0))
    throw std::invalid_argument("duration must be finite and non-negative, got " + std::to_string(duration) + " s");
  if (!(std::isfinite(sample_interval) && sample_interval > 0.0))
    throw std::invalid_argument("sample_interval must be finite and positive, got " + std::to_string(sample_interval) +
                                " s");
  for (const int p : probes)
    if (p < 0 || p >= model.n_vertices())
      throw std::invalid_argument("probe vertex " + std::to_string(p) + " out of range [0, " +
                                  std::to_string(model.n_vertices()) + ")");
  // allocate the whole record up front
  const double dt = detail::step_size_unlocked(model, options);
  const double steps = std::round(duration / dt), sample_count = std::floor(duration / sample_interval) + 2;
  if (steps > 1e10 || sample_count * static_cast<double>(probes.size() + 1) > 1e9)
    throw std::invalid_argument("simulate: " + std::to_string(steps) + " steps and " + std::to_string(sample_count) +
                                " samples are too many (raise dt or sample_interval)");
  const auto samples = static_cast<std::size_t>(sample_count);
  Recording out;
  out.times.reserve(samples);
  out.positions.reserve(samples * probes.size() * 3);
  auto record = [&] {
    out.times.push_back(state.time);
    for (const int p : probes)
      for (int a = 0; a < 3; ++a) out.positions.push_back(state.positions[3 * static_cast<std::size_t>(p) + a]);
  };
  // round(duration / dt) steps of a fixed size; a sample at the first step on or after each sample time;
  // the interrupt callback about every 50 ms, between steps
  StepOptions fixed = options;
  fixed.dt = dt;
  // the time must advance by a step and a sample interval at the start and at the end (past where it no
  // longer did, the sum of sample intervals stopped growing and the loop that passes them ran for ever)
  const double start = state.time, end = start + steps * dt;
  const auto advances = [&](double t) { return std::isfinite(t) && t + dt > t && t + sample_interval > t; };
  if (!advances(start) || !advances(end))
    throw std::invalid_argument("simulate: the state's time (" + std::to_string(start) + " s, " +
                                std::to_string(end) +
                                " s at the end) does not advance by a step or a sample interval (set it nearer 0)");
  double next_sample = start + sample_interval;
  auto next_poll = std::chrono::steady_clock::now() + std::chrono::milliseconds(50);
  record();
  for (long k = 0, n = static_cast<long>(steps); k < n; ++k) {
    detail::step_unlocked(model, state, fixed);
    if (state.time >= next_sample - 1e-12 * sample_interval) {
      record();
      while (next_sample <= state.time + 1e-12 * sample_interval) next_sample += sample_interval;
    }
    if (options.interrupted && std::chrono::steady_clock::now() >= next_poll) {
      next_poll = std::chrono::steady_clock::now() + std::chrono::milliseconds(50);
      if (options.interrupted()) throw Interrupted("simulate interrupted");
    }
  }
  if (out.times.back() < state.time) record();  // the end state too
  return out;
}

}  // namespace viscera
