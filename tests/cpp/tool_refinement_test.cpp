// SPDX-License-Identifier: GPL-3.0-or-later
// Refinement at the instrument: points inserted where the tool touches, removed when it leaves.
#include <gtest/gtest.h>

#include <cmath>

#include "fixtures.hpp"
#include "viscera/collide.hpp"
#include "viscera/contact_loop.hpp"
#include "viscera/interaction.hpp"
#include "viscera/meshes.hpp"
#include "viscera/multires.hpp"
#include "viscera/step.hpp"
#include "viscera/tool_refinement.hpp"

namespace viscera {
namespace {

using Eigen::Vector3d;

Vector3d at(const State& s, int i) { return {s.positions[3 * i], s.positions[3 * i + 1], s.positions[3 * i + 2]}; }

// the block's invariants through online changes (as the multiresolution's property tests check them)
void expect_invariants(const Model& model, const Multiresolution& mr, const Interaction& interaction,
                       double volume) {
  mr.validate();
  validate(model);
  double mass = 0.0;
  for (int v = 0; v < model.n_vertices(); ++v) mass += model.masses[v];
  EXPECT_NEAR(mass, model.options.material.density * volume, 1e-9 * mass);
  EXPECT_NEAR(mr.mesh().volume(), volume, 1e-9 * volume);
  EXPECT_EQ(interaction.tree().n_faces(), static_cast<int>(mr.mesh().boundary().size()));
}

// An interaction that has not followed a change of the mesh (no on_change) is refused by the
// refinement before its contacts' slots index the state (they may lie past its end)
TEST(ToolRefinement, RefusesAnInteractionThatHasNotFollowedTheMesh) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  ToolRefinementOptions options;
  options.h_min = 0.008;
  ToolRefinement refinement(mr, options);
  const Vector3d top(0.0612, 0.0587, 0.1);
  interaction.set_pose({top - Vector3d(0, 0, 0.004), Eigen::Quaterniond::Identity()});
  interaction.collide();
  ASSERT_GT(interaction.contacts().points.size(), 0u);
  EXPECT_GT(mr.insert(std::vector<Vector3d>{{0.041, 0.052, 0.047}}).inserted, 0);  // not passed to the interaction
  try {
    refinement.update(interaction, Budget{});
    ADD_FAILURE() << "refined with an interaction that had not followed the mesh";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("pass every change to update()"), std::string::npos) << e.what();
  }
}

// A change between collide() and the refinement's update (a coarsening of the simulator's own)
// drops the interaction's contacts: they indexed faces of the tree as it was (past its end after a
// coarsening: ToolRefinement::update read them, inserting points made of garbage)
TEST(ToolRefinement, AChangeBetweenCollideAndUpdateLeavesNoStaleContact) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe(0.15, 0.006, 0.01, 0.02), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& c, const ChangeMaps& m) { interaction.update(c, m); };
  ToolRefinementOptions options;
  options.h_min = 0.006;
  options.max_points = 32;
  ToolRefinement refinement(mr, options);
  interaction.set_pose({Vector3d(0.05, 0.05, 0.097), Eigen::Quaterniond::Identity()});
  for (int k = 0; k < 30; ++k) {  // refined at the contact
    interaction.collide();
    refinement.update(interaction);
    interaction.relax({});
  }
  interaction.set_pose({Vector3d(0.05, 0.05, 0.093), Eigen::Quaterniond::Identity()});
  ASSERT_GT(interaction.collide().faces.size(), 0u);
  const int faces_before = interaction.tree().n_faces();
  EXPECT_GT(mr.remove(mr.mesh().non_reference_vertices()).removed, 0);
  ASSERT_LT(interaction.tree().n_faces(), faces_before);
  for (const int f : interaction.contacts().faces) EXPECT_LT(f, interaction.tree().n_faces());
  EXPECT_TRUE(interaction.contacts().faces.empty());
  const ToolRefinementStats s = refinement.update(interaction);
  EXPECT_EQ(s.points.inserted + s.points.split + s.points.refused, 0);  // no contact until the next collide()
  mr.validate();
  interaction.collide();  // found again
  EXPECT_GT(interaction.contacts().faces.size(), 0u);
}

// set_options checks what the constructor checks (options written after it went unchecked: a NaN
// rounding let the tool pass through the tissue with no force)
TEST(Interaction, SetOptionsChecksThem) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Interaction interaction(model, state, make_probe());
  ContactOptions o;
  o.rounding = std::nan("");
  EXPECT_THROW(interaction.set_options(o), std::invalid_argument);
  o = ContactOptions{};
  o.iterations = 0;
  EXPECT_THROW(interaction.set_options(o), std::invalid_argument);
  EXPECT_EQ(interaction.options().iterations, ContactOptions{}.iterations);
  o.iterations = 3;
  interaction.set_options(o);
  EXPECT_EQ(interaction.options().iterations, 3);
  Twist fast;
  fast.linear = Vector3d(1e300, 0, 0);
  EXPECT_THROW(interaction.set_pose({Vector3d(0.05, 0.05, 0.2), Eigen::Quaterniond::Identity()}, fast), std::invalid_argument);
}

TEST(ToolRefinement, RefinesWhereTheToolTouchesAndCoarsensWhenItLeaves) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Multiresolution mr(model, {&state});
  const int reference_vertices = model.n_vertices();
  const double volume = mr.mesh().volume();
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& change, const ChangeMaps& maps) { interaction.update(change, maps); };
  ToolRefinementOptions options;
  options.h_min = 0.008;
  options.adapt_interval = 8;
  ToolRefinement refinement(mr, options);

  // down 6 mm into the top, held, then up and away
  const Vector3d top(0.0612, 0.0587, 0.1);
  const Trajectory path({{0.00, {top + Vector3d(0, 0, 0.001), Eigen::Quaterniond::Identity()}},
                         {0.03, {top - Vector3d(0, 0, 0.006), Eigen::Quaterniond::Identity()}},
                         {0.05, {top - Vector3d(0, 0, 0.006), Eigen::Quaterniond::Identity()}},
                         {0.06, {top + Vector3d(0, 0, 0.04), Eigen::Quaterniond::Identity()}}});
  StepOptions step_options;
  int most_vertices = 0, most_inserted = 0, iterations = 0;
  double nearest_inserted = std::numeric_limits<double>::infinity();
  while (state.time < 0.12) {
    interaction.set_pose(path.at(state.time), path.velocity(state.time));
    interaction.collide();
    interaction.refit();  // the tree fitted exactly, for its full check
    interaction.tree().validate(std::span<const double>(state.positions.data(), state.positions.size()));
    const ToolRefinementStats stats = refinement.update(interaction, Budget{40});
    // the three steps share the call's budget of 40 operations
    const auto ops = [](const OperationStats& o) { return o.inserted + o.split + o.removed + o.refused; };
    EXPECT_LE(ops(stats.points) + ops(stats.released) + ops(stats.adapted), 40);
    step_options.dt = stable_dt(model, Integrator::symplectic_euler);
    interaction.relax(step_options);
    most_vertices = std::max(most_vertices, model.n_vertices());
    most_inserted = std::max(most_inserted, static_cast<int>(refinement.inserted().size()));
    if (state.time < 0.05)
      for (const std::uint64_t id : refinement.inserted()) {
        const int slot = model.incidence.vertex_slot.at(id);
        nearest_inserted = std::min(nearest_inserted, distance(interaction.tool(), at(state, slot)));
      }
    if (++iterations % 25 == 0) expect_invariants(model, mr, interaction, volume);
  }
  expect_invariants(model, mr, interaction, volume);
  // points went in at the contact, on the tool's surface
  EXPECT_GT(most_inserted, 0);
  EXPECT_GT(most_vertices, reference_vertices);
  EXPECT_LE(nearest_inserted, 1e-3);
  // the tool left: what it added is gone, the reference vertices stay
  EXPECT_TRUE(refinement.inserted().empty());
  EXPECT_EQ(model.n_vertices(), reference_vertices);
  EXPECT_TRUE(mr.mesh().non_reference_vertices().empty());
  // and nothing stayed inside the tool
  for (int v = 0; v < model.n_vertices(); ++v)
    for (std::size_t b = 0; b < interaction.tool().boxes.size(); ++b)
      EXPECT_LE(nearest_exit(interaction.tool().world_box(static_cast<int>(b)), at(state, v)).depth, 1e-12);
}

// The intersection points make no edge shorter than merge_fraction * h_min, to any vertex (not only
// their face's corners): such an edge set the whole body's stable step (the organ scenario's
// multires model ran at 0.57 times the step of the uniformly fine one at 6 mm)
TEST(ToolRefinement, TheIntersectionPointsMakeNoEdgeShorterThanTheMergeDistance) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& change, const ChangeMaps& maps) { interaction.update(change, maps); };
  ToolRefinementOptions options;
  options.h_min = 0.008;
  options.adapt_interval = 0;  // the points alone (the sizing field keeps its own floor)
  ToolRefinement refinement(mr, options);
  const double merge = options.merge_fraction * options.h_min;
  // down into the top near a vertex of the box (0.0667, 0.0667, 0.1), and sliding across it
  const Vector3d top(0.0612, 0.0587, 0.1);
  const Trajectory path({{0.00, {top + Vector3d(0, 0, 0.001), Eigen::Quaterniond::Identity()}},
                         {0.02, {top - Vector3d(0, 0, 0.006), Eigen::Quaterniond::Identity()}},
                         {0.06, {top + Vector3d(0.012, 0.012, -0.006), Eigen::Quaterniond::Identity()}}});
  StepOptions step_options;
  int inserted = 0;
  double shortest = std::numeric_limits<double>::infinity();
  while (state.time < 0.06) {
    interaction.set_pose(path.at(state.time), path.velocity(state.time));
    interaction.collide();
    const ToolRefinementStats stats = refinement.update(interaction, Budget{40});
    inserted += stats.points.inserted + stats.points.split;
    for (const std::uint64_t id : refinement.inserted())  // (released ones leave the list at the next call)
      if (mr.mesh().has_vertex(id)) shortest = std::min(shortest, mr.mesh().shortest_edge(id));
    step_options.dt = stable_dt(model, Integrator::symplectic_euler);
    interaction.relax(step_options);
  }
  EXPECT_GT(inserted, 4);
  EXPECT_GE(shortest, merge * (1.0 - 1e-9));
}

TEST(ToolRefinement, RefusesAbsurdOptions) {
  Model model = make_model(box(2), test::base_fixed(box(2)));
  State state(model);
  Multiresolution mr(model, {&state});
  ToolRefinementOptions options;
  EXPECT_THROW(ToolRefinement(mr, options), std::invalid_argument);  // h_min not given
  options.h_min = 0.01;
  options.h_max = 0.001;
  EXPECT_THROW(ToolRefinement(mr, options), std::invalid_argument);
  options.h_max = 1.0;
  options.max_points = -1;
  EXPECT_THROW(ToolRefinement(mr, options), std::invalid_argument);
  options.max_points = 8;
  options.release_distance = std::nan("");
  EXPECT_THROW(ToolRefinement(mr, options), std::invalid_argument);
  options.release_distance = 0;
  options.ring_sweeps = -1;
  EXPECT_THROW(ToolRefinement(mr, options), std::invalid_argument);
  options.ring_sweeps = 0;
  const std::vector<std::uint64_t> none;
  EXPECT_THROW(mr.remove(none, {}, 1001), std::invalid_argument);
  // an interaction on another model
  options.release_distance = 0;
  ToolRefinement refinement(mr, options);
  Model other = make_model(box(2), test::base_fixed(box(2)));
  State other_state(other);
  Interaction elsewhere(other, other_state, make_probe());
  EXPECT_THROW(refinement.update(elsewhere), std::invalid_argument);
}

// What a C++ caller could pass and was taken in silence (an enum cast from a bad int, a NaN time or
// hysteresis, an empty trajectory, a state of another model, a bound_at that returns NaN, a
// min_edge_fraction outside [0, 1]): refused
TEST(BadInput, ValuesTakenInSilenceAreRefused) {
  const TetMesh mesh = box(3);
  Model model = make_model(mesh, test::base_fixed(mesh));
  State state(model);
  StepOptions step_options;
  step_options.integrator = static_cast<Integrator>(7);
  EXPECT_THROW(step(model, state, step_options), std::invalid_argument);
  EXPECT_THROW(stable_dt(model, static_cast<Integrator>(7)), std::invalid_argument);
  ModelOptions model_options;
  model_options.damping = static_cast<DampingRule>(9);
  EXPECT_THROW(make_model(mesh, model_options), std::invalid_argument);
  EXPECT_THROW(box(2, 0.1, static_cast<BoxLayout>(5)), std::invalid_argument);
  TransferOptions transfer;
  transfer.transfer = static_cast<Transfer>(4);
  EXPECT_THROW(transfer.validate(), std::invalid_argument);
  State timeless(model);
  timeless.time = std::nan("");
  EXPECT_THROW(step(model, timeless, StepOptions{}), std::invalid_argument);

  const Model other = make_model(box(2), {});
  State stranger(other);
  EXPECT_THROW(Multiresolution(model, {&stranger}), std::invalid_argument);
  Multiresolution mr(model, {&state});
  QualityOptions quality;
  quality.bound_at = [](const Eigen::Vector3d&) { return std::nan(""); };
  EXPECT_THROW(mr.refine_quality(quality), std::invalid_argument);
  for (const double fraction : {std::nan(""), -0.1, 1.5}) {  // the new edges' floor, as a fraction of the size
    QualityOptions q;
    q.min_edge_fraction = fraction;
    EXPECT_THROW(mr.refine_quality(q), std::invalid_argument);
    AdaptOptions a;
    a.min_edge_fraction = fraction;
    SizingField field;
    field.h_min = 0.01;
    EXPECT_THROW(mr.adapt(field, a), std::invalid_argument);
  }
  {  // a field asking for an absurd mesh (a ball of 1 m at h just above the floor ran on for 1e8 tets)
    const int tets = model.n_tets();
    SizingField field;
    field.h_min = 2e-4;
    field.balls.push_back({Eigen::Vector3d(0.05, 0.05, 0.05), 1.0});
    EXPECT_THROW(mr.adapt(field), std::invalid_argument);
    EXPECT_THROW(mr.refine_region(Eigen::Vector3d(0.05, 0.05, 0.05), 1.0, 2e-4), std::invalid_argument);
    EXPECT_EQ(model.n_tets(), tets);
  }
  ToolRefinementOptions refinement_options;
  refinement_options.h_min = 0.008;
  refinement_options.adapt.hysteresis = std::nan("");
  EXPECT_THROW(ToolRefinement(mr, refinement_options), std::invalid_argument);
  refinement_options.adapt.hysteresis = 0.5;
  refinement_options.h_min = 1e-9;  // below the live mesh's floor
  EXPECT_THROW(ToolRefinement(mr, refinement_options), std::invalid_argument);

  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  LoopOptions loop;
  loop.until = 0.01;
  EXPECT_THROW(run_contact_loop(interaction, Trajectory{}, nullptr, loop), std::invalid_argument);
  mr.validate();
}

}  // namespace
}  // namespace viscera
