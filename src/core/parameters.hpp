// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the parameter rules of eqs. 1-3 evaluated on a whole rest mesh.

#include <vector>

#include "viscera/model.hpp"

namespace viscera::detail {

struct Parameters {
  Eigen::VectorXd masses;        // #V [kg]
  Eigen::VectorXd tet_volumes;   // #T [m^3]
  Edges springs;                 // #S x 2
  Eigen::VectorXd rest_lengths;  // #S [m]
  Eigen::VectorXd stiffness;     // #S [N/m]
  Eigen::VectorXd damping;       // #S [N s/m]
};

// Throws std::invalid_argument on absurd options (names the option).
void check_options(const ModelOptions& options);

// The parameters of a valid mesh under the options' rules.
Parameters compute_parameters(const TetMesh& mesh, const ModelOptions& options);

// A model of mesh under options with its per-vertex/per-tet/per-spring arrays, stable steps and a new
// topology id (vertex ids left to the caller). Throws std::invalid_argument if a parameter comes out
// non-finite or not positive. Callers move it into place (the moves cannot throw).
Model build(const ModelOptions& options, const TetMesh& mesh, const std::vector<std::uint8_t>& fixed);

// The rest mesh of a model, without taking its lock (for callers that hold it).
TetMesh rest_mesh_unlocked(const Model& model);

// Block-Gershgorin bounds on the largest eigenvalues of M^-1/2 K M^-1/2 [1/s^2] and
// M^-1/2 C M^-1/2 [1/s] over the free vertices, at rest.
void spectral_bounds(const Model& model, double& stiffness_bound, double& damping_bound);

}  // namespace viscera::detail
