// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/model.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/state.hpp"

namespace viscera {
namespace {

using test::corner_tet;

ModelOptions options(StiffnessRule k, DampingRule c) {
  ModelOptions o;
  o.material = {1200.0, 5.0e4};
  o.stiffness = k;
  o.damping = c;
  o.constant_stiffness = 7.0;
  o.inverse_length_coefficient = 0.3;
  o.constant_damping = 0.02;
  o.reference_length = 4e-3;
  o.retardation_time = 2e-3;
  return o;
}

int spring_of(const Model& m, int i, int j) {
  for (int s = 0; s < m.n_springs(); ++s)
    if (m.springs[2 * s] == i && m.springs[2 * s + 1] == j) return s;
  return -1;
}

// A view keeps the memory it reads: an edit moves the values to new storage, and that storage keeps
// the room the old one had (a reserve() stays made, and the change that follows does not copy again).
TEST(Buffer, AnEditUnderAViewCopiesAndKeepsTheRoom) {
  Buffer<double> b(std::vector<double>{1.0, 2.0, 3.0});
  b.edit().reserve(1000);
  const double* reserved = b.data();
  const std::shared_ptr<const void> view = b.keep_alive();
  b.edit().push_back(4.0);
  EXPECT_NE(b.data(), reserved);  // (moved away from the view's memory)
  EXPECT_EQ(static_cast<const std::vector<double>*>(view.get())->size(), 3u);
  EXPECT_GE(b.edit().capacity(), 1000u);
  const double* moved = b.data();
  for (int i = 0; i < 900; ++i) b.edit().push_back(i);
  EXPECT_EQ(b.data(), moved);  // no copy for the growth the room holds
  EXPECT_EQ(b[3], 4.0);
}

TEST(Model, RulesOnOneTetByHand) {
  const double a = 0.01, D = 1200.0, E = 5.0e4, V = a * a * a / 6.0;
  const TetMesh mesh = corner_tet(a);
  // eq. 1: each vertex a quarter of the tet's mass
  const Model vg = make_model(mesh, options(StiffnessRule::van_gelder, DampingRule::none));
  for (int v = 0; v < 4; ++v) EXPECT_DOUBLE_EQ(vg.masses[v], D * V / 4.0);
  ASSERT_EQ(vg.n_springs(), 6);
  // eq. 2: k = E V / l^2: E a / 6 on axis edges, E a / 12 on diagonals
  EXPECT_NEAR(vg.stiffness[spring_of(vg, 0, 1)], E * a / 6.0, 1e-12);
  EXPECT_NEAR(vg.stiffness[spring_of(vg, 1, 2)], E * a / 12.0, 1e-12);
  EXPECT_NEAR(vg.rest_lengths[spring_of(vg, 1, 2)], a * std::sqrt(2.0), 1e-15);
  EXPECT_EQ(vg.damping[0], 0.0);

  const Model il = make_model(mesh, options(StiffnessRule::inverse_length, DampingRule::constant));
  EXPECT_NEAR(il.stiffness[spring_of(il, 0, 2)], 0.3 / a, 1e-9);
  EXPECT_NEAR(il.stiffness[spring_of(il, 2, 3)], 0.3 / (a * std::sqrt(2.0)), 1e-9);
  EXPECT_DOUBLE_EQ(il.damping[3], 0.02);

  const Model k0 = make_model(mesh, options(StiffnessRule::constant, DampingRule::none));
  EXPECT_DOUBLE_EQ(k0.stiffness[5], 7.0);

  // damping from k and M = m_i + m_j = D V / 2
  const double k_axis = E * a / 6.0, k_diag = E * a / 12.0, M = D * V / 2.0;
  const int axis = spring_of(vg, 0, 3), diag = spring_of(vg, 1, 3);
  const Model crit = make_model(mesh, options(StiffnessRule::van_gelder, DampingRule::critical));
  EXPECT_NEAR(crit.damping[axis], 2.0 * std::sqrt(k_axis * M), 1e-15);
  const Model paloc = make_model(mesh, options(StiffnessRule::van_gelder, DampingRule::paloc));
  EXPECT_NEAR(paloc.damping[diag], 2.0 * std::sqrt(k_diag * M) * 4e-3 / (a * std::sqrt(2.0)), 1e-15);
  const Model literal = make_model(mesh, options(StiffnessRule::van_gelder, DampingRule::paloc_literal));
  EXPECT_NEAR(literal.damping[diag], 2.0 * std::sqrt(k_diag * M) / (a * std::sqrt(2.0)), 1e-13);
  const Model kv = make_model(mesh, options(StiffnessRule::van_gelder, DampingRule::kelvin_voigt));
  EXPECT_NEAR(kv.damping[axis], 2e-3 * k_axis, 1e-15);
  EXPECT_NO_THROW(validate(kv));
}

TEST(Model, VanGelderSumsTheTetsSharingAnEdge) {
  // two tets on the face (1, 2, 3); the second has volume 1/3
  TetMesh m;
  m.vertices.resize(5, 3);
  m.vertices << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1;
  m.tets.resize(2, 4);
  m.tets << 0, 1, 2, 3, 1, 2, 3, 4;
  ModelOptions o = options(StiffnessRule::van_gelder, DampingRule::none);
  const Model model = make_model(m, o);
  EXPECT_EQ(model.n_springs(), 9);
  EXPECT_NEAR(model.stiffness[spring_of(model, 1, 2)], o.material.young * (1.0 / 6.0 + 1.0 / 3.0) / 2.0, 1e-9);
  EXPECT_NEAR(model.stiffness[spring_of(model, 0, 1)], o.material.young * (1.0 / 6.0) / 1.0, 1e-9);
  EXPECT_NEAR(model.masses[1], o.material.density * (1.0 / 6.0 + 1.0 / 3.0) / 4.0, 1e-9);
  EXPECT_NEAR(model.masses[4], o.material.density * (1.0 / 3.0) / 4.0, 1e-9);
  // damping with unequal end masses: M = m_0 + m_1 (not 2 m_0)
  o.damping = DampingRule::critical;
  const Model crit = make_model(m, o);
  const int s01 = spring_of(crit, 0, 1);
  EXPECT_NEAR(crit.damping[s01], 2.0 * std::sqrt(crit.stiffness[s01] * (crit.masses[0] + crit.masses[1])), 1e-12);
  EXPECT_NE(crit.masses[0], crit.masses[1]);
  EXPECT_NEAR(crit.masses[0] + crit.masses[1], o.material.density * (1.0 / 6.0 + (1.0 / 6.0 + 1.0 / 3.0)) / 4.0, 1e-9);
}

TEST(Model, TotalMassIsDensityTimesTheVolumeOfTheBoundary) {
  for (const TetMesh& mesh : {box(2), box(8), box(4, 0.1, BoxLayout::five), combined(2), combined(4), combined(8)}) {
    const Model model = make_model(mesh, ModelOptions{});
    double mass = 0.0;
    for (const double m : model.masses) mass += m;
    const double volume = enclosed_volume(mesh.vertices, boundary_faces(mesh));
    EXPECT_NEAR(mass, model.options.material.density * volume, 1e-12 * mass);
  }
}

TEST(Model, ReferenceScalesAreMeansOnTheReferenceMesh) {
  const TetMesh reference = box(4);
  ModelOptions o;
  const Scales s = reference_scales(reference, o);
  const Model vg = make_model(reference, o);  // van_gelder + paloc
  double k = 0.0, inv_l = 0.0, c = 0.0;
  for (int i = 0; i < vg.n_springs(); ++i) {
    k += vg.stiffness[i];
    inv_l += 1.0 / vg.rest_lengths[i];
    c += vg.damping[i];
  }
  EXPECT_NEAR(s.constant_stiffness, k / vg.n_springs(), 1e-9 * s.constant_stiffness);
  EXPECT_NEAR(s.inverse_length_coefficient * inv_l / vg.n_springs(), s.constant_stiffness, 1e-9 * s.constant_stiffness);
  EXPECT_NEAR(s.constant_damping, c / vg.n_springs(), 1e-9 * s.constant_damping);
}

TEST(Model, BadInputNamesTheProblem) {
  const TetMesh mesh = corner_tet(0.01);
  auto message = [&](ModelOptions o, const TetMesh& m) -> std::string {
    try {
      make_model(m, o);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  ModelOptions o;
  o.material.density = 0.0;
  EXPECT_NE(message(o, mesh).find("density"), std::string::npos);
  o = {};
  o.material.young = -1.0;
  EXPECT_NE(message(o, mesh).find("Young"), std::string::npos);
  o = {};
  o.material.young = std::nan("");
  EXPECT_NE(message(o, mesh).find("Young"), std::string::npos);
  o = {};
  o.stiffness = StiffnessRule::constant;  // no scale given
  EXPECT_NE(message(o, mesh).find("constant_stiffness"), std::string::npos);
  o = {};
  o.fixed = {4};
  EXPECT_NE(message(o, mesh).find("fixed vertex index 4"), std::string::npos);
  TetMesh inverted = mesh;
  std::swap(inverted.tets(0, 1), inverted.tets(0, 2));
  EXPECT_NE(message({}, inverted).find("inverted"), std::string::npos);
  EXPECT_THROW(stiffness_rule_from_name("hooke"), std::invalid_argument);
  EXPECT_THROW(damping_rule_from_name("paloc3"), std::invalid_argument);
  EXPECT_EQ(damping_rule_from_name("kelvin_voigt"), DampingRule::kelvin_voigt);
  o = {};
  o.fixed = {1, 2, 1};
  EXPECT_NE(message(o, mesh).find("repeats"), std::string::npos);
  o = {};
  o.material.density = 1e300;  // masses and stiffness fit in a double, k M in the critical damping does not
  o.material.young = 1e300;
  o.damping = DampingRule::critical;
  EXPECT_NE(message(o, mesh).find("beyond the range of double"), std::string::npos);
}

TEST(Model, ChangeMeshChecksOptionsChangedBehindItsBack) {
  const TetMesh mesh = corner_tet(0.01);
  Model model = make_model(mesh, {});
  State state(model);
  const std::uint64_t id = model.topology_id;
  model.options.material.young = -5.0;  // the fields are public
  EXPECT_THROW(change_mesh(model, state, mesh, test::copy_all(4)), std::invalid_argument);
  EXPECT_EQ(model.topology_id, id);
  model.options.material.young = 3e4;
  EXPECT_NO_THROW(change_mesh(model, state, mesh, test::copy_all(4)));
  EXPECT_NE(model.topology_id, id);
  EXPECT_EQ(state.topology_id, model.topology_id);
}

}  // namespace
}  // namespace viscera
