// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Runs of many steps with recorded probes (the study's and the benchmarks' loop).

#include <vector>

#include "viscera/step.hpp"

namespace viscera {

// The probes' positions a run recorded.
struct Recording {
  std::vector<double> times;      // #K [s]
  std::vector<double> positions;  // #K x #P x 3 [m], the probes' positions at those times
};

// Steps the state for `duration` seconds, recording the probe vertices' positions at the start and
// then every `sample_interval` seconds (at the first step on or after each sample time), and at the end.
// Holds the model's lock shared and the state's exclusive for the whole run (a mesh change waits for
// its end). Throws what step() throws; options.interrupted is polled between steps.
Recording simulate(const Model& model, State& state, const StepOptions& options, double duration,
                    const std::vector<int>& probes, double sample_interval);

}  // namespace viscera
