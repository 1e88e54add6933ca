// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The constant part of a simulation: topology and parameters of a volumetric mass-spring body.
//
// Masses sit at the vertices of a tetrahedral mesh and damped springs along its unique edges.
// Parameters are computed from the rest geometry by the rules of the paper (eqs. 1-3), so that
// the body behaves alike at any resolution. Every array is flat and indexed by vertex or spring.

#include <algorithm>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "viscera/buffer.hpp"
#include "viscera/concurrency.hpp"
#include "viscera/id_map.hpp"
#include "viscera/tet_mesh.hpp"

namespace viscera {

// How spring stiffness k [N/m] follows from the rest geometry.
enum class StiffnessRule {
  constant,        // k = ModelOptions::constant_stiffness
  inverse_length,  // k = a / l, a = ModelOptions::inverse_length_coefficient [N]
  van_gelder,      // eq. 2: k = E * sum_j V_j / l^2 over the tets sharing the edge
  isotropic_fit,   // beyond the paper: each tet's 6 edge springs and 7 feature springs (its 4 heights
                   // and the 3 distances between its opposite edges) fitted to the isotropic tensor of
                   // E (see Model::feature_stiffness); a spring's k is the sum of its tets' shares
  isotropic_fibres,  // beyond the paper: no edge springs (k = 0); each tet's stiffness is carried by 6
                     // fibres along the axes of an icosahedron (see Model::fibre_stiffness), exactly
                     // the isotropic tensor of E on every tet, and one nonlinear material everywhere.
                     // Damped by kelvin_voigt (or none, or constant on the edges)
};

// How spring damping c [N s/m] follows from stiffness and masses.
enum class DampingRule {
  none,           // c = 0
  constant,       // c = ModelOptions::constant_damping
  critical,       // c = 2 sqrt(k M), M = m_i + m_j: the paper's "d_i = 1"; this is NOT the critical
                  // damping of an isolated spring between m_i and m_j (that is 2 sqrt(k m_i m_j / M))
  paloc,          // eq. 3 made dimensionally sound: c = 2 sqrt(k M) * l_ref / l
  paloc_literal,  // eq. 3 as printed, lengths in metres: c = 2 sqrt(k M) / l  [units kg/(s m)]
  kelvin_voigt,   // c = beta * k, beta = ModelOptions::retardation_time [s]
};

StiffnessRule stiffness_rule_from_name(std::string_view name);  // throws std::invalid_argument
DampingRule damping_rule_from_name(std::string_view name);      // throws std::invalid_argument
const char* name(StiffnessRule rule);
const char* name(DampingRule rule);

struct Material {
  double density = 1000.0;  // D [kg/m^3]
  double young = 3.0e4;     // E [Pa]
  // Poisson ratio nu [-], in [0.25, 0.495], for the van_gelder and isotropic_fit rules. Springs alone
  // make nu = 1/4; above it they take the shear modulus mu = E / (2 (1 + nu)) (their stiffness scaled
  // by 1.25 / (1 + nu)) and each tet adds a volume term of modulus lambda - mu (see
  // Model::volume_modulus). The constant and inverse_length rules take only 1/4.
  double poisson = 0.25;
};

// Default reference length l_ref [m] of the paloc rule. Chosen so that the default block (0.1 m
// cube, D = 1000 kg/m^3, E = 3e4 Pa, base fixed, van_gelder stiffness) has a fundamental-mode
// damping ratio of about 0.1; `viscera study consistency` measures the ratio it gives.
inline constexpr double kDefaultReferenceLength = 4.3e-3;
// Default retardation time beta [s] of the kelvin_voigt rule, chosen the same way.
inline constexpr double kDefaultRetardationTime = 2.4e-3;

struct ModelOptions {
  Material material;
  StiffnessRule stiffness = StiffnessRule::van_gelder;
  DampingRule damping = DampingRule::paloc;
  // scales of the rules that need one; 0 means "not given" (an error if the rule needs it).
  // reference_scales() computes the documented defaults from a reference mesh.
  double constant_stiffness = 0.0;          // [N/m]
  double inverse_length_coefficient = 0.0;  // a [N]
  double constant_damping = 0.0;            // [N s/m]
  double reference_length = kDefaultReferenceLength;  // l_ref [m], paloc
  double retardation_time = kDefaultRetardationTime;  // beta [s], kelvin_voigt
  // alpha [1/s] of a mass-proportional (Rayleigh) damping, beside the springs' rule: each free
  // vertex feels -alpha m_i v_i. It damps a mode of frequency w [rad/s] by the ratio alpha / (2 w) on
  // every mesh (the masses are the body's), and unlike the springs' damping it does not shorten the
  // stable explicit step as the mesh is refined; it also damps a free body's rigid motion. 0: none.
  double mass_damping = 0.0;
  Eigen::Vector3d gravity{0.0, 0.0, -9.81};           // [m/s^2]
  std::vector<int> fixed;                             // indices of vertices held at rest, each once
};

// The scales of the constant and inverse_length rules, taken on a reference mesh:
// constant_stiffness = mean eq. 2 stiffness, inverse_length_coefficient = a such that the mean of
// a / l equals that mean stiffness, constant_damping = mean paloc (eq. 3, with l_ref) damping.
// The documented reference is the n = 4 box filling the body's bounding cube (see meshes.hpp).
struct Scales {
  double constant_stiffness = 0.0;          // [N/m]
  double inverse_length_coefficient = 0.0;  // [N]
  double constant_damping = 0.0;            // [N s/m]
};
Scales reference_scales(const TetMesh& reference, const ModelOptions& options);

// The maximum of a growable array of values >= 0 (a binary tournament tree): O(log n) to set one.
class MaxTree {
 public:
  std::size_t size() const { return size_; }
  std::size_t capacity() const { return capacity_; }
  double operator[](std::size_t i) const { return tree_[capacity_ + i]; }
  double max() const { return size_ ? tree_[1] : 0.0; }
  void clear() { tree_.clear(), capacity_ = 0, size_ = 0; }
  // sets entry i; i == size() appends
  void set(std::size_t i, double value) {
    if (i == size_) {
      if (size_ == capacity_) grow();
      ++size_;
    }
    std::size_t k = capacity_ + i;
    tree_[k] = value;
    // up to the first ancestor whose maximum stays what it was (those above it stay too)
    for (k /= 2; k >= 1; k /= 2) {
      const double m = std::max(tree_[2 * k], tree_[2 * k + 1]);
      if (m == tree_[k]) break;
      tree_[k] = m;
    }
  }
  void pop_back() {
    set(size_ - 1, 0.0);
    --size_;
  }
  // room for n entries without growing
  void reserve(std::size_t n) {
    while (capacity_ < n) grow();
  }

 private:
  void grow() {
    const std::size_t capacity = capacity_ ? 2 * capacity_ : 64;
    std::vector<double> tree(2 * capacity, 0.0);
    for (std::size_t i = 0; i < size_; ++i) tree[capacity + i] = tree_[capacity_ + i];
    for (std::size_t k = capacity - 1; k >= 1; --k) tree[k] = std::max(tree[2 * k], tree[2 * k + 1]);
    tree_ = std::move(tree);
    capacity_ = capacity;
  }
  std::vector<double> tree_;
  std::size_t capacity_ = 0, size_ = 0;
};

// What a local change of the mesh needs to find the elements around a vertex: built on the first
// apply_change (change.hpp), kept up to date by every later one, dropped by change_mesh. Slots are
// array indices into the model's per-tet and per-spring arrays.
struct Incidence {
  bool built = false;
  std::vector<std::vector<int>> vertex_tets;     // #V lists of tet slots
  std::vector<std::vector<int>> vertex_springs;  // #V lists of spring slots
  IdMap<int> vertex_slot;  // persistent vertex id -> slot
  IdMap<int> tet_slot;     // persistent tet id -> slot
  // rows of the block-Gershgorin bounds behind dt_undamped and dt_damped (see spectral_bounds), with
  // their maxima: #V [1/s^2] and [1/s], 0 for fixed vertices
  MaxTree row_stiffness, row_damping;
  // #V: 1/sqrt(mass) of each free vertex, 0 for fixed ones (the factors of the rows' off-diagonal
  // blocks, 1/sqrt(m_i m_j), so that recomputing a row takes no square root)
  std::vector<double> row_scale;
  // #T x 10: the Gershgorin weights of each tet's own terms at rest (they depend on its rest geometry
  // alone, so a change recomputes a row from them without re-evaluating the tets around it); empty
  // for a model without such terms
  std::vector<double> tet_row_weights;
};

// Topology and parameters. Change it only through make_model(), change_mesh() (state.hpp) or
// apply_change() (change.hpp), which check what they are given, update the parameters and give it a
// new topology_id. The engine's calls synchronise through `lock` (concurrency.hpp); reading the
// fields directly is safe only while no other thread can change the mesh.
//
// Vertices, tets and springs have persistent ids (never reused in a model's life, carried through
// every change) beside their slots (array indices, which a change may move): per-element data of a
// user follows an element through its id.
struct Model {
  ModelOptions options;
  // unique in the process to a topology; new on every topology change. A copy of a model has its
  // topology, and the states of one fit the other (equal arrays) until either changes.
  TopologyId topology_id;
  std::uint64_t next_vertex_id = 0, next_tet_id = 0, next_spring_id = 0;  // the next ids to hand out
  mutable ModelLock lock;

  // per vertex (#V)
  Buffer<double> rest_positions;       // #V x 3 [m]
  Buffer<double> masses;               // #V [kg], eq. 1
  Buffer<double> inverse_masses;       // #V [1/kg], 0 for fixed vertices
  Buffer<std::uint8_t> fixed;          // #V, 1 = held at rest (each step sets its velocity to 0)
  Buffer<std::uint64_t> vertex_ids;    // #V, persistent: survive mesh changes
  // per tet (#T)
  Buffer<int> tets;                    // #T x 4 vertex slots, positively oriented
  Buffer<double> tet_volumes;          // #T [m^3]
  Buffer<std::uint64_t> tet_ids;       // #T, persistent
  // per tet, each rule's own (empty under the other rules): isotropic_fit's springs, isotropic_fibres'
  // fibres, and the residual of either
  Buffer<double> tet_edge_stiffness;   // #T x 6 [N/m]: the tet's share of the springs on its edges (k sums them)
  Buffer<double> feature_stiffness;    // #T x 7 [N/m]: its feature springs, the heights of corners 0-3 over
                                       // their faces, q = 6 V / |a x b| for two edge vectors of the face,
                                       // then the distances between the opposite edges 01|23, 02|13, 03|12,
                                       // each along its material line: q = |F n|, n the rest common
                                       // perpendicular of length q0 (feature_edges.hpp)
  Buffer<double> feature_lengths;      // #T x 7 [m]: their rest lengths q0
  Buffer<double> fibre_stiffness;      // #T x 6 [J]: its fibres (isotropic_fibres), energy s (|F n| - 1)^2 / 2
                                       // along 6 fixed axes n (an icosahedron's), F the tet's deformation
                                       // gradient
  Buffer<double> rest_frames;          // #T x 9 [1/m]: the inverse G of its rest edge matrix (row-major), F = Ds G
                                       // (isotropic_fit and isotropic_fibres)
  Buffer<double> fit_residuals;        // #T: |C_T - C| / |C| of the tet's tensor against the isotropic one
                                       // (isotropic_fit and isotropic_fibres)
  // per spring (#S): the unique edges of the tets, in no particular order
  Buffer<int> springs;                 // #S x 2 vertex slots, i < j
  Buffer<std::uint64_t> spring_ids;    // #S, persistent
  Buffer<double> rest_lengths;         // #S [m]
  Buffer<double> stiffness;            // #S [N/m]
  Buffer<double> damping;              // #S [N s/m]

  // the modulus lambda - mu [Pa] of the tets' volume term (energy (lambda - mu) V0 / 2 (V / V0 - 1)^2
  // a tet), 0 at a Poisson ratio of 1/4
  double volume_modulus = 0.0;

  // stable explicit steps [s] of this model (see stable_dt in step.hpp), computed on every change.
  double dt_undamped = 0.0;
  double dt_damped = 0.0;

  Incidence incidence;

  int n_vertices() const { return static_cast<int>(masses.size()); }
  int n_tets() const { return static_cast<int>(tet_volumes.size()); }
  int n_springs() const { return static_cast<int>(rest_lengths.size()); }
};

// Builds the model of a mesh. Throws std::invalid_argument on an invalid mesh (see validate), absurd
// options (D or E not finite and positive, a needed scale missing, a fixed index out of range or
// repeated), or parameters that come out non-finite (a mesh at the edge of double's range).
Model make_model(const TetMesh& mesh, const ModelOptions& options);

// The current rest mesh (a copy), taken under the model's lock.
TetMesh rest_mesh(const Model& model);

// Throws std::logic_error if the model is inconsistent: sizes, ids, finite positive parameters,
// and parameters equal to a fresh recomputation from the rest mesh.
void validate(const Model& model);

}  // namespace viscera
