// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal: the parameter rules of eqs. 1-3 evaluated on a whole rest mesh.

#include <vector>

#include "tet_fit.hpp"
#include "tet_terms_view.hpp"
#include "viscera/model.hpp"

namespace viscera::detail {

struct Parameters {
  Eigen::VectorXd masses;        // #V [kg]
  Eigen::VectorXd tet_volumes;   // #T [m^3]
  Edges springs;                 // #S x 2
  Eigen::VectorXd rest_lengths;  // #S [m]
  Eigen::VectorXd stiffness;     // #S [N/m]
  Eigen::VectorXd damping;       // #S [N s/m]
  // under isotropic_fit, #T x 6, #T x 7, #T x 7; under isotropic_fibres #T x 6; under either #T x 9
  // and #T (empty otherwise): see Model
  Eigen::VectorXd tet_edge_stiffness, feature_stiffness, feature_lengths, fibre_stiffness, rest_frames, fit_residuals;
  double volume_modulus = 0.0;   // [Pa]
};

// Throws std::invalid_argument on absurd options (names the option).
void check_options(const ModelOptions& options);

// The per-element rules: the full computation and every local update evaluate these, so that an
// incrementally updated model equals a fresh one.
// mass, eq. 1: m = D V / 4, V the summed volume of the tets around the vertex [m^3]
inline double vertex_mass(const ModelOptions& o, double incident_volume) {
  return o.material.density * incident_volume / 4.0;
}
// stiffness [N/m] of a spring of rest length l [m] whose tets have the summed volume V [m^3] and, under
// isotropic_fit, give it the summed share `fitted` [N/m]
double spring_stiffness(const ModelOptions& o, double l, double incident_volume, double fitted);
// whether the rule gives each tet springs of its own (isotropic_fit: Model's tet_edge_stiffness and
// feature arrays), or fibres (isotropic_fibres: its fibre arrays); either fills fit_residuals
inline bool has_tet_springs(const ModelOptions& o) { return o.stiffness == StiffnessRule::isotropic_fit; }
inline bool has_tet_fibres(const ModelOptions& o) { return o.stiffness == StiffnessRule::isotropic_fibres; }
// lambda - mu [Pa] of the options' material (0 at nu = 1/4)
double volume_modulus(const ModelOptions& o);
// the isotropic_fit of the tet with corners x (rows) under the options' material
TetFit tet_springs(const ModelOptions& o, const Eigen::Matrix<double, 4, 3>& x);
// damping [N s/m] of a spring of stiffness k, end masses summing to M [kg], rest length l
double spring_damping(const ModelOptions& o, double k, double end_masses, double l);

// Every row of the block-Gershgorin bounds (see spectral_bounds) from the springs and the tets' own
// terms: #V values [1/s^2] and [1/s], 0 at fixed vertices.
void spectral_rows(const Model& model, std::vector<double>& stiffness_rows, std::vector<double>& damping_rows);
// The Gershgorin weights of tet t's own terms (tet_terms.hpp) at rest: w(c, d) = the sum over its
// terms of s |g_c| |g_d|, the norms of their Hessian blocks, for corners c <= d packed in 10 [N/m]
// (they depend on the rest geometry alone; Incidence keeps them per tet).
inline constexpr int kRowWeights = 10;
void tet_row_weights(const Model& model, int t, double w[kRowWeights]);
// the same of tet t of a view, its corners' rest positions in rest (#V x 3) [m]
void tet_row_weights(const TetTermsView& terms, int t, const double* rest, double w[kRowWeights]);
// The tet's contributions to the rows of its 4 corners: rows[c] = r_c sum_d w(c, d) r_d, with
// r = 1/sqrt(mass) of each corner, 0 for a fixed one [1/s^2].
void tet_rows(const double w[kRowWeights], const double r[4], double rows[4]);
// What the mass-proportional damping adds to every free row of the damping bounds: alpha [1/s] (the
// rows are those of M^-1/2 C M^-1/2, and alpha M adds alpha on its diagonal), 0 without it.
inline double mass_damping_row(const Model& model) { return model.options.mass_damping; }
// The stable explicit steps [s] of the largest row bounds (0 when there is no free spring).
void stable_steps(double stiffness_bound, double damping_bound, double& dt_undamped, double& dt_damped);

// The parameters of a valid mesh under the options' rules.
Parameters compute_parameters(const TetMesh& mesh, const ModelOptions& options);

// A model of mesh under options with its per-vertex/per-tet/per-spring arrays, stable steps and a new
// topology id (vertex ids left to the caller). Throws std::invalid_argument if a parameter comes out
// non-finite or not positive. Callers move it into place (the moves cannot throw).
Model build(const ModelOptions& options, const TetMesh& mesh, const std::vector<std::uint8_t>& fixed);

// Builds model.incidence from the model's arrays (O(#T)).
void build_incidence(Model& model);

// Gives the model's tets and springs ids: those whose vertices (by persistent id) a tet or spring of
// `old` had keep its id, the others get new ones after old's. For a rebuild (change_mesh).
void carry_element_ids(const Model& old, Model& model);

// The rest mesh of a model, without taking its lock (for callers that hold it).
TetMesh rest_mesh_unlocked(const Model& model);

// Block-Gershgorin bounds on the largest eigenvalues of M^-1/2 K M^-1/2 [1/s^2] and
// M^-1/2 C M^-1/2 [1/s] over the free vertices, at rest.
void spectral_bounds(const Model& model, double& stiffness_bound, double& damping_bound);

}  // namespace viscera::detail
