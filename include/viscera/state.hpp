// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The mutable part of a simulation: positions, velocities, applied forces and time.
// Several states may share one model (a reference run, a haptic predictor).

#include <cstdint>

#include <Eigen/Core>

#include "viscera/buffer.hpp"
#include "viscera/model.hpp"

namespace viscera {

// Scratch space of the integrators, sized once per topology so that a step allocates nothing.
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
};

struct State {
  State() = default;
  // The body at rest: positions = rest positions, zero velocities and forces, time 0.
  explicit State(const Model& model);

  Buffer<double> positions;        // #V x 3 [m]
  Buffer<double> velocities;       // #V x 3 [m/s]
  Buffer<double> external_forces;  // #V x 3 [N], applied every step until changed
  double time = 0.0;               // [s]
  std::uint64_t topology_version = 0;  // the model's topology this state was sized for
  Workspace work;

  int n_vertices() const { return static_cast<int>(positions.size() / 3); }
};

// Puts the state back at rest (positions = rest positions, zero velocities, forces, time).
void reset(const Model& model, State& state);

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
// (they are forces, not densities). Bumps topology_version: views of the old arrays are stale.
void change_mesh(Model& model, State& state, const TetMesh& new_mesh, const VertexTransfer& transfer);

}  // namespace viscera
