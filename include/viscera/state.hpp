// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The mutable part of a simulation: positions, velocities, applied forces and time.
// Several states may share one model (a reference run, a haptic predictor).

#include <array>
#include <cstdint>

#include <Eigen/Core>

#include "viscera/buffer.hpp"
#include "viscera/concurrency.hpp"
#include "viscera/model.hpp"

namespace viscera {

// Scratch space of the integrators, sized once per topology so that a step allocates nothing.
// a tet's 12 x 12 block of the implicit steps' matrix (its own terms'), row-major
inline constexpr std::size_t kTetBlock = 144;

struct Workspace {
  Buffer<double> force;              // #V x 3 [N]
  Buffer<double> rhs, solution;      // #V x 3, the linear system of a Newton or implicit step
  Buffer<double> r, z, p, ap;        // #V x 3 each, conjugate gradient
  Buffer<double> diagonal;           // #V x 3, Jacobi preconditioner
  Buffer<double> velocity_iterate;   // #V x 3 [m/s], Newton iterate
  Buffer<double> trial_velocities;   // #V x 3 [m/s], line search
  Buffer<double> trial_positions;    // #V x 3 [m]
  Buffer<double> spring_directions;  // #S x 3, unit vectors at the linearisation point
  Buffer<double> spring_lengths;     // #S
  // #T x kTetBlock: the Gauss-Newton blocks of the tets' own terms (feature springs, fibres, volume
  // term) in an implicit step; empty until a state's first implicit step of a model with such terms
  Buffer<double> tet_blocks;
  int steps_since_stretch_check = 0; // symplectic Euler checks spring stretch every few steps

  // the #V x 3 buffers above (for sizing them and checking their sizes)
  std::array<Buffer<double>*, 11> vertex_buffers() {
    return {&force, &rhs, &solution, &r, &z, &p, &ap, &diagonal, &velocity_iterate, &trial_velocities, &trial_positions};
  }
  std::array<const Buffer<double>*, 11> vertex_buffers() const {
    return {&force, &rhs, &solution, &r, &z, &p, &ap, &diagonal, &velocity_iterate, &trial_velocities, &trial_positions};
  }
};

// The engine's calls synchronise through `lock` (concurrency.hpp); touch the fields directly only
// from the thread that steps the state, or while no call runs on it (copy_state gives another
// thread a consistent copy).
struct State {
  State() = default;
  // The body at rest: positions = rest positions, zero velocities and forces, time 0.
  explicit State(const Model& model);

  Buffer<double> positions;        // #V x 3 [m]
  Buffer<double> velocities;       // #V x 3 [m/s]
  Buffer<double> external_forces;  // #V x 3 [N], applied every step until changed
  double time = 0.0;               // [s]
  // Counts the writes of positions other than by a step: reset, copy_state (into this state),
  // solve_static, change_mesh and the Python bindings' setters bump it, and an Interaction refits its
  // surface tree at its next call when it changed. Code that writes `positions` directly bumps it
  // too (or calls Interaction::refit()): the tree otherwise follows only the engine's own moves.
  std::uint64_t position_writes = 0;
  TopologyId topology_id;          // the topology of the model this state was sized for
  Workspace work;
  mutable StateLock lock;

  int n_vertices() const { return static_cast<int>(positions.size() / 3); }
};

// Puts the state back at rest (positions = rest positions, zero velocities, forces, time), sized for
// the model's current topology. Arrays keep their memory when the topology is the state's own.
void reset(const Model& model, State& state);

// Copies positions, velocities, external forces, time and topology of `source` into `target`
// (resized if needed), consistently: while no step or mesh change runs on either. For a thread that
// only reads (a renderer, a logger). Throws std::invalid_argument if `source` is not sized for the
// model's current topology.
void copy_state(const Model& model, const State& source, State& target);

// How each vertex of a new mesh takes its state from the old one: new vertex v gets
// sum_a weights(v, a) * old(sources(v, a)) for the sources that are >= 0. A copied vertex is
// sources = (i, -1, -1, -1), weights = (1, 0, 0, 0); a point inserted in a tet gets the tet's
// corners and its barycentric coordinates. Copied vertices keep their persistent id.
struct VertexTransfer {
  Eigen::Matrix<int, Eigen::Dynamic, 4, Eigen::RowMajor> sources;
  Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor> weights;
};

// The one path through which the topology changes: replaces the model's mesh by new_mesh,
// recomputes every parameter, and carries positions, velocities and external forces over (added,
// removed, interpolated and compacted vertices alike). A new vertex is fixed when every source it
// is interpolated from is fixed; external forces stay on copied vertices and are zero on new ones
// (they are forces, not densities). Every array moves to new memory and the model and the state get
// a new topology_id, so views of the old arrays are stale and never alias the new ones. Checks the
// model's options, the mesh and the transfer before anything changes: on an error (std::invalid_argument)
// model and state are as they were. Other states of the model are left sized for the old topology:
// calls refuse them until reset() sizes them anew.
void change_mesh(Model& model, State& state, const TetMesh& new_mesh, const VertexTransfer& transfer);

}  // namespace viscera
