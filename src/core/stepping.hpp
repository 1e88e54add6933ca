// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the step without its locks, for callers that hold them over many steps (simulate).

#include <array>
#include <cstddef>
#include <mutex>
#include <span>
#include <vector>

#include "viscera/step.hpp"

namespace viscera::detail {

// step(), stable_dt() and step_size() for a caller holding the model's lock shared (and, for
// step_unlocked, the state's lock).
StepInfo step_unlocked(const Model& model, State& state, const StepOptions& options);
double stable_dt_unlocked(const Model& model, Integrator integrator);
double step_size_unlocked(const Model& model, const StepOptions& options);
// Whether the state is sized for the model's topology: its id and the sizes of every array (a C++
// caller can resize them by hand). Every call checks it before it touches a state's arrays;
// check_state throws std::invalid_argument unless it holds.
bool sized_for(const Model& model, const State& state);
void check_state(const Model& model, const State& state);
// What is wrong with the sizes of the model's arrays (null if nothing): every per-vertex, per-tet
// and per-spring array sized for the counts (n_vertices, n_tets, n_springs), each rule's per-tet
// arrays for every tet or empty as a whole, and the rest frames wherever feature springs or fibres
// read them (a C++ caller can resize the arrays by hand; the step's batched kernels index them
// unchecked). check_state and validate check it.
const char* model_size_error(const Model& model);
// The locks of the given states for a refinement-side call (StateLock::lock_ahead), each state once,
// in the order given; null entries are skipped (the caller refuses them).
std::vector<std::unique_lock<StateLock>> lock_states_ahead(std::span<State* const> states);
// A state's per-element arrays: positions, velocities and external forces (kValueArrays: their values
// matter), then its 11 per-vertex work arrays and its 2 per-spring ones (scratch: their contents need
// not survive a change); state_array_size gives array a's size for nv vertices and ns springs.
inline constexpr std::size_t kStateArrays = 16, kValueArrays = 3;
std::array<Buffer<double>*, kStateArrays> state_arrays(State& state);
std::size_t state_array_size(std::size_t array, std::size_t nv, std::size_t ns);

}  // namespace viscera::detail
