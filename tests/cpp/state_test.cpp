// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/state.hpp"

#include <gtest/gtest.h>

#include <stdexcept>

#include "fixtures.hpp"
#include "viscera/meshes.hpp"
#include "viscera/step.hpp"

namespace viscera {
namespace {

using test::copy_all;
using test::split_at_centroid;

// A moved-from state or model is empty and refused, never a crash (its arrays dereferenced null, and
// the topology id it kept let them past the checks)
TEST(State, AMovedFromStateOrModelIsRefusedAndAResetStateSteps) {
  Model model = make_model(box(2), {});
  State state(model);
  State moved = std::move(state);
  EXPECT_THROW(step(model, state, StepOptions{}), std::invalid_argument);
  reset(model, state);
  step(model, state, StepOptions{});
  step(model, moved, StepOptions{});
  Model other = std::move(model);
  EXPECT_THROW(step(model, moved, StepOptions{}), std::invalid_argument);
  step(other, moved, StepOptions{});
  State empty(model);  // (of a model with no mesh: it stepped no vertices, in silence)
  EXPECT_EQ(empty.n_vertices(), 0);
  EXPECT_THROW(step(model, empty, StepOptions{}), std::invalid_argument);
}

TEST(ChangeMesh, InsertInterpolatesAndRemoveCompacts) {
  const TetMesh mesh = box(2);
  ModelOptions o;
  for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
  Model model = make_model(mesh, o);
  State state(model);
  for (int i = 0; i < 200; ++i) step(model, state, StepOptions{});  // deform it
  const State before = state;
  const int nv = model.n_vertices();
  const std::uint64_t version = model.topology_id;

  // insert the centroid of tet 3: its state is the mean of the corners' deformed state
  const TetMesh refined = split_at_centroid(mesh, 3);
  VertexTransfer insert = copy_all(nv, 1);
  for (int a = 0; a < 4; ++a) {
    insert.sources(nv, a) = mesh.tets(3, a);
    insert.weights(nv, a) = 0.25;
  }
  change_mesh(model, state, refined, insert);
  EXPECT_GT(model.topology_id, version);
  EXPECT_EQ(state.topology_id, model.topology_id);
  ASSERT_EQ(model.n_vertices(), nv + 1);
  EXPECT_NO_THROW(validate(model));
  for (int c = 0; c < 3; ++c) {
    double mean = 0.0, mean_v = 0.0;
    for (int a = 0; a < 4; ++a) {
      mean += before.positions[3 * mesh.tets(3, a) + c] / 4.0;
      mean_v += before.velocities[3 * mesh.tets(3, a) + c] / 4.0;
    }
    EXPECT_NEAR(state.positions[3 * nv + c], mean, 1e-15);
    EXPECT_NEAR(state.velocities[3 * nv + c], mean_v, 1e-15);
  }
  EXPECT_EQ(model.vertex_ids[nv], static_cast<std::uint64_t>(nv));  // a new id
  for (int v = 0; v < nv; ++v) EXPECT_EQ(model.vertex_ids[v], static_cast<std::uint64_t>(v));
  double mass = 0.0;
  for (const double m : model.masses) mass += m;
  EXPECT_NEAR(mass, 1000.0 * 1e-3, 1e-15);
  for (int i = 0; i < 50; ++i) step(model, state, StepOptions{});  // it steps

  // remove it again, and compact the others in reverse order
  VertexTransfer remove;
  remove.sources.setConstant(nv, 4, -1);
  remove.weights.setZero(nv, 4);
  TetMesh reversed = mesh;
  for (int v = 0; v < nv; ++v) {
    remove.sources(v, 0) = nv - 1 - v;
    remove.weights(v, 0) = 1.0;
    reversed.vertices.row(v) = mesh.vertices.row(nv - 1 - v);
  }
  for (Eigen::Index t = 0; t < reversed.tets.rows(); ++t)
    for (int a = 0; a < 4; ++a) reversed.tets(t, a) = nv - 1 - mesh.tets(t, a);
  const State refined_state = state;
  change_mesh(model, state, reversed, remove);
  EXPECT_NO_THROW(validate(model));
  ASSERT_EQ(model.n_vertices(), nv);
  for (int v = 0; v < nv; ++v) {
    EXPECT_EQ(model.vertex_ids[v], static_cast<std::uint64_t>(nv - 1 - v));  // ids follow their vertices
    EXPECT_EQ(model.fixed[v], mesh.vertices(nv - 1 - v, 2) < 1e-12 ? 1 : 0);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(state.positions[3 * v + c], refined_state.positions[3 * (nv - 1 - v) + c]);
  }
}

TEST(ChangeMesh, RejectsABadTransferAndKeepsTheModel) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, ModelOptions{});
  State state(model);
  const std::uint64_t version = model.topology_id;
  VertexTransfer bad = copy_all(model.n_vertices());
  bad.weights(0, 0) = 0.5;  // weights must sum to 1
  EXPECT_THROW(change_mesh(model, state, mesh, bad), std::invalid_argument);
  bad = copy_all(model.n_vertices());
  bad.sources(1, 0) = 10000;
  EXPECT_THROW(change_mesh(model, state, mesh, bad), std::invalid_argument);
  EXPECT_THROW(change_mesh(model, state, mesh, copy_all(3)), std::invalid_argument);
  EXPECT_EQ(model.topology_id, version);
  EXPECT_NO_THROW(validate(model));
}

}  // namespace
}  // namespace viscera
