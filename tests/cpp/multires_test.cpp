// SPDX-License-Identifier: GPL-3.0-or-later
// The live mesh and online multiresolution: single operations by hand, and random sequences of
// operations checked against the invariants (validity, conservation, fresh recomputation, ids).

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <numeric>
#include <random>
#include <atomic>
#include <chrono>
#include <set>
#include <thread>

#include "viscera/change.hpp"
#include "viscera/live_mesh.hpp"
#include "viscera/meshes.hpp"
#include "viscera/multires.hpp"
#include "viscera/step.hpp"

namespace viscera {
namespace {

double total_mass(const Model& m) {
  double sum = 0.0;
  for (const double x : m.masses) sum += x;
  return sum;
}

double total_volume(const Model& m) {
  double sum = 0.0;
  for (const double x : m.tet_volumes) sum += x;
  return sum;
}

ModelOptions base_fixed(const TetMesh& mesh) {
  ModelOptions o;
  for (int v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) == 0.0) o.fixed.push_back(v);
  return o;
}

TEST(LiveMesh, BoxIsLiveAndItsTetsBecomeDelaunay) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, base_fixed(mesh));
  const double volume = total_volume(model);
  Multiresolution multires(model);
  multires.validate();
  validate(model);
  EXPECT_NEAR(multires.mesh().volume(), volume, 1e-15);
  EXPECT_EQ(multires.mesh().n_vertices(), model.n_vertices());
  // every boundary face is on the cube's faces
  for (const BoundaryFace& f : multires.mesh().boundary()) {
    bool on_a_face = false;
    for (int axis = 0; axis < 3; ++axis)
      for (const double plane : {0.0, 0.1}) {
        bool all = true;
        for (const std::uint64_t v : f.vertices) all = all && multires.mesh().position(v)[axis] == plane;
        on_a_face = on_a_face || all;
      }
    EXPECT_TRUE(on_a_face);
  }
}

TEST(LiveMesh, InsertionInsideKeepsMassAndInterpolatesAffinely) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, {});
  State state(model);
  // an affine deformation of the rest shape
  Eigen::Matrix3d a;
  a << 1.1, 0.05, 0.0, -0.02, 0.9, 0.1, 0.03, 0.0, 1.2;
  const Eigen::Vector3d b(0.01, -0.02, 0.005);
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Eigen::Vector3d x(model.rest_positions[3 * v], model.rest_positions[3 * v + 1], model.rest_positions[3 * v + 2]);
    const Eigen::Vector3d y = a * x + b;
    for (int c = 0; c < 3; ++c) state.positions[3 * v + c] = y[c];
  }
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state}, {}, interpolate);
  const double mass = total_mass(model);
  const std::vector<Eigen::Vector3d> points = {{0.031, 0.047, 0.052}, {0.07, 0.02, 0.09}};
  const OperationStats stats = multires.insert(points);
  EXPECT_EQ(stats.inserted, 2);
  validate(model);
  multires.validate();
  EXPECT_NEAR(total_mass(model), mass, 1e-12 * mass);
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Eigen::Vector3d x(model.rest_positions[3 * v], model.rest_positions[3 * v + 1], model.rest_positions[3 * v + 2]);
    const Eigen::Vector3d y = a * x + b;
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(state.positions[3 * v + c], y[c], 1e-12);
  }
  EXPECT_EQ(state.topology_id, model.topology_id);
  StepOptions o;
  o.dt = 1e-5;
  EXPECT_NO_THROW(step(model, state, o));
}

TEST(LiveMesh, APointOnTheBoundarySplitsAFaceAndAPointOutsideIsRefused) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, {});
  Multiresolution multires(model);
  const double volume = total_volume(model);
  const std::vector<Eigen::Vector3d> on_face = {{0.03, 0.04, 0.0}};
  OperationStats s = multires.insert(on_face);
  EXPECT_EQ(s.inserted + s.split, 1);
  const std::vector<Eigen::Vector3d> outside = {{0.2, 0.05, 0.05}};
  s = multires.insert(outside);
  EXPECT_EQ(s.outside, 1);
  validate(model);
  multires.validate();
  EXPECT_NEAR(total_volume(model), volume, 1e-12 * volume);
}

// With a state and the relaxing transfer, a change holds the state's lock twice: for the relaxation's
// targets (the model's lock shared), then with the model's exclusively; a stepping thread gets in
// between, so the longest hold is less than their sum. With plain interpolation there is one.
TEST(LiveMesh, AChangeHoldsTheStatesLockForItsTargetsApart) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
  const OperationStats inserted = multires.insert(p);
  ASSERT_EQ(inserted.inserted, 1);
  EXPECT_LT(inserted.longest_lock_microseconds, inserted.locked_microseconds);
  const OperationStats removed = multires.remove(multires.mesh().non_reference_vertices());
  ASSERT_EQ(removed.removed, 1);
  EXPECT_LT(removed.longest_lock_microseconds, removed.locked_microseconds);
  const OperationStats plain = multires.insert(p, {}, LiveMesh::Mode::point, Transfer::interpolate);
  ASSERT_EQ(plain.inserted, 1);
  EXPECT_EQ(plain.longest_lock_microseconds, plain.locked_microseconds);
  validate(model);
}

TEST(Multires, ABudgetsInterruptStopsTheCallBetweenTwoOperations) {
  const TetMesh mesh = box(4);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  Budget budget;
  int polls = 0;
  budget.interrupted = [&] { return ++polls == 3; };  // polled about every 50 ms
  // (to 3 mm everywhere: some 4e4 insertions, seconds; stopped after about 150 ms)
  const OperationStats s = multires.refine_region(Eigen::Vector3d(0.05, 0.05, 0.05), 1.0, 0.003, budget);
  EXPECT_TRUE(s.interrupted);
  EXPECT_FALSE(s.complete);
  EXPECT_EQ(polls, 3);
  EXPECT_GT(s.inserted + s.split, 0);
  multires.validate();
  EXPECT_EQ(state.n_vertices(), model.n_vertices());
  // a callback that says no does not stop it
  budget.interrupted = [] { return false; };
  budget.max_operations = 50;
  const OperationStats t = multires.refine_region(Eigen::Vector3d(0.05, 0.05, 0.05), 1.0, 0.003, budget);
  EXPECT_FALSE(t.interrupted);
  EXPECT_EQ(t.inserted + t.split + t.refused, 50);
}

// A call from the Multiresolution's own on_change (under its mutex) throws, where it waited for
// itself for ever (inspect, states, validate, insert alike)
TEST(Multires, ACallFromItsOwnOnChangeThrowsInsteadOfHanging) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
  for (int k = 0; k < 3; ++k) {
    multires.on_change = [&](const MeshChange&, const ChangeMaps&) {
      if (k == 0) multires.inspect([](const LiveMesh& l) { return l.n_vertices(); });
      if (k == 1) multires.validate();
      if (k == 2) multires.insert(p);
    };
    EXPECT_THROW(multires.insert(std::vector<Eigen::Vector3d>{{0.021 + 0.013 * k, 0.047, 0.033}}), std::logic_error) << k;
  }
  multires.on_change = nullptr;
  multires.validate();  // (the changes were applied; the mutex is free again)
  EXPECT_EQ(multires.insert(p).inserted, 1);
}

TEST(LiveMesh, RemovalRestoresAndReferenceVerticesStay) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, {});
  Multiresolution multires(model);
  const int nv = model.n_vertices(), nt = model.n_tets();
  const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
  multires.insert(p);
  const std::vector<std::uint64_t> added = multires.mesh().non_reference_vertices();
  ASSERT_EQ(added.size(), 1u);
  const OperationStats s = multires.remove(added);
  EXPECT_EQ(s.removed, 1);
  // the call's time and its two parts: the live mesh's removal, the model's update
  EXPECT_GT(s.mesh_microseconds, 0.0);
  EXPECT_GT(s.model_microseconds, 0.0);
  EXPECT_LE(s.mesh_microseconds + s.model_microseconds, s.microseconds);
  // of the model's update, the time its lock was held exclusively (one change: no batch relaxation),
  // and the states' locks for the targets (none here)
  EXPECT_GT(s.locked_microseconds, 0.0);
  EXPECT_LE(s.locked_microseconds, s.model_microseconds);
  EXPECT_EQ(s.longest_lock_microseconds, s.locked_microseconds);
  EXPECT_EQ(model.n_vertices(), nv);
  EXPECT_EQ(model.n_tets(), nt);
  validate(model);
  const std::vector<std::uint64_t> reference = {0, 1};
  EXPECT_EQ(multires.remove(reference).reference, 2);
}

// The accelerations [m/s^2] of the given slots from rest: one symplectic Euler step of 1e-8 s gives
// v = a dt (a copy of the state is stepped).
std::vector<double> accelerations_from_rest(const Model& model, const State& state, const std::vector<int>& slots) {
  State probe(model);
  copy_state(model, state, probe);
  StepOptions o;
  o.integrator = Integrator::symplectic_euler;
  o.dt = 1e-8;
  step(model, probe, o);
  std::vector<double> out;
  for (const int v : slots) {
    const auto i = 3 * static_cast<std::size_t>(v);
    out.push_back(std::hypot(probe.velocities[i], probe.velocities[i + 1], probe.velocities[i + 2]) / *o.dt);
  }
  return out;
}

// A removal with Transfer::relax relaxes its ring (the kept neighbours, whose masses and springs
// change) to the coarser mesh's equilibrium; plain interpolation leaves them where they were, out of
// it. And a ring vertex under an external force is left where it is.
TEST(LiveMesh, RemovalRelaxesItsRingAndLeavesALoadedVertex) {
  const TetMesh mesh = box(2);
  // (the third: relax, with this call's ring_sweeps 0)
  for (const int run : {0, 1, 2}) {
    const Transfer transfer = run == 1 ? Transfer::interpolate : Transfer::relax;
    Model model = make_model(mesh, base_fixed(mesh));
    State state(model);
    TransferOptions t;
    t.transfer = transfer;
    t.ring_sweeps = 200;
    Multiresolution multires(model, {&state}, {}, t);
    const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
    ASSERT_EQ(multires.insert(p).inserted, 1);
    solve_static(model, state);  // the refined mesh at rest
    std::map<std::uint64_t, Eigen::Vector3d> before;
    for (int v = 0; v < model.n_vertices(); ++v)
      before[model.vertex_ids[static_cast<std::size_t>(v)]] = {state.positions[3 * v], state.positions[3 * v + 1], state.positions[3 * v + 2]};
    const std::optional<int> sweeps = run == 2 ? std::optional<int>(0) : std::nullopt;
    ASSERT_EQ(multires.remove(multires.mesh().non_reference_vertices(), {}, sweeps).removed, 1);
    EXPECT_EQ(multires.transfer().ring_sweeps, 200);  // the call's own; the Multiresolution's unchanged
    std::vector<int> moved;
    for (int v = 0; v < model.n_vertices(); ++v) {
      const Eigen::Vector3d x(state.positions[3 * v], state.positions[3 * v + 1], state.positions[3 * v + 2]);
      if ((x - before.at(model.vertex_ids[static_cast<std::size_t>(v)])).norm() > 1e-12) moved.push_back(v);
    }
    if (run > 0) {
      EXPECT_TRUE(moved.empty());
      continue;
    }
    ASSERT_GE(moved.size(), 4u);  // the ring
    for (const double a : accelerations_from_rest(model, state, moved)) EXPECT_LT(a, 1e-4 * 9.81);
  }
  // the same removal with an external force on one vertex of the ring: that vertex stays
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
  ASSERT_EQ(multires.insert(p).inserted, 1);
  const std::uint64_t added = multires.mesh().non_reference_vertices().at(0);
  const int slot = model.incidence.vertex_slot.at(added);
  int loaded = -1;  // a free neighbour of the new vertex
  for (const int s : model.incidence.vertex_springs[static_cast<std::size_t>(slot)]) {
    const int o = model.springs[2 * s] == slot ? model.springs[2 * s + 1] : model.springs[2 * s];
    if (!model.fixed[static_cast<std::size_t>(o)]) loaded = o;
  }
  ASSERT_GE(loaded, 0);
  const std::uint64_t loaded_id = model.vertex_ids[static_cast<std::size_t>(loaded)];
  state.external_forces[3 * loaded + 2] = -0.5;
  solve_static(model, state);
  const Eigen::Vector3d x0(state.positions[3 * loaded], state.positions[3 * loaded + 1], state.positions[3 * loaded + 2]);
  ASSERT_EQ(multires.remove(std::vector<std::uint64_t>{added}).removed, 1);
  const int after = model.incidence.vertex_slot.at(loaded_id);
  const Eigen::Vector3d x1(state.positions[3 * after], state.positions[3 * after + 1], state.positions[3 * after + 2]);
  EXPECT_EQ(x0, x1);
}

// The property test of the issue: random sequences of operations (random points, points near and on
// the boundary, cospherical lattice points, removals) keep every invariant.
struct Property {
  long inserted = 0, split = 0, removed = 0, refused = 0;
};

// The box (2 n)^3 of side 0.1 m with its octant x, y, z > 0.05 m cut away: a body with a re-entrant
// corner, whose concave faces are Delaunay faces of its vertices (those of the Delaunay box's tets).
TetMesh notched_box(int n) {
  Model whole = make_model(box(n), {});
  Multiresolution live(whole);
  const TetMesh mesh = rest_mesh(whole);
  std::vector<Eigen::RowVector4i> kept;
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t) {
    Eigen::RowVector3d c = Eigen::RowVector3d::Zero();
    for (int a = 0; a < 4; ++a) c += mesh.vertices.row(mesh.tets(t, a)) / 4.0;
    if (!(c.array() > 0.05).all()) kept.push_back(mesh.tets.row(t));
  }
  // the vertices still used, renumbered
  std::vector<int> index(static_cast<std::size_t>(mesh.vertices.rows()), -1);
  TetMesh out;
  out.tets.resize(static_cast<Eigen::Index>(kept.size()), 4);
  std::vector<Eigen::RowVector3d> vertices;
  for (std::size_t t = 0; t < kept.size(); ++t)
    for (int a = 0; a < 4; ++a) {
      int& i = index[static_cast<std::size_t>(kept[t][a])];
      if (i < 0) {
        i = static_cast<int>(vertices.size());
        vertices.push_back(mesh.vertices.row(kept[t][a]));
      }
      out.tets(static_cast<Eigen::Index>(t), a) = i;
    }
  out.vertices.resize(static_cast<Eigen::Index>(vertices.size()), 3);
  for (std::size_t v = 0; v < vertices.size(); ++v) out.vertices.row(static_cast<Eigen::Index>(v)) = vertices[v];
  return out;
}

// Vertices removed together: the domain is checked once, after the last. On a body with a re-entrant
// corner, two boundary vertices near each other can each block the other's removal (the hole of one
// alone re-triangulated across the boundary); together they go. A refused group leaves every tet as
// it was (the rollback puts the points back, and the Delaunay tetrahedralisation is unique).
TEST(LiveMesh, AGroupOfVerticesGoesTogetherOrNotAtAll) {
  Model model = make_model(notched_box(2), {});
  LiveMesh live(model);
  (void)live.initial_change();
  const double volume = live.volume();
  auto tets = [&] {
    std::map<std::uint64_t, std::array<std::uint64_t, 4>> out;
    live.for_each_tet([&](const LiveTet& t) {
      std::array<std::uint64_t, 4> v = t.vertices;
      std::sort(v.begin(), v.end());
      out[t.id] = v;
    });
    return out;
  };
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(0.0, 0.1), near(0.05 - 2e-3, 0.05 + 2e-3);
  std::uniform_int_distribution<int> axis(0, 2);
  long together = 0, rolled_back = 0, unblocked = 0, alone = 0;
  // removes a group and checks it: the domain kept, and all of it gone, or none (every tet as before)
  auto remove_group = [&](const std::vector<std::uint64_t>& group) {
    const auto before = tets();
    const RemoveResult r = live.remove(group);
    live.validate();
    EXPECT_NEAR(live.volume(), volume, 1e-9 * volume);
    if (r.ok()) {
      EXPECT_EQ(r.change.removed_vertices, group);
      for (const std::uint64_t g : group) EXPECT_FALSE(live.has_vertex(g));
    } else {
      ++rolled_back;
      EXPECT_EQ(tets(), before) << "a refused group changed the mesh";
      for (const std::uint64_t g : group) EXPECT_TRUE(live.has_vertex(g));
    }
    return r.ok();
  };
  constexpr int kPoints = 150;  // per round (at 40, no removal was refused alone)
  for (int round = 0; round < 30; ++round) {
    // points near the concave faces (the planes x, y or z = 0.05 around the notch), refinement mode
    for (int k = 0; k < kPoints; ++k) {
      Eigen::Vector3d x(u(rng), u(rng), u(rng));
      const int a = axis(rng);
      x[a] = near(rng);
      for (int b = 0; b < 3; ++b)
        if (b != a) x[b] = 0.05 + 0.5 * (x[b] - 0.05);  // (0.025-0.075: across the notch's faces, and into the body)
      (void)live.insert(x, LiveMesh::Mode::refinement);
    }
    // groups of three at once
    std::vector<std::uint64_t> extra = live.non_reference_vertices();
    std::shuffle(extra.begin(), extra.end(), rng);
    for (std::size_t k = 0; k + 2 < extra.size() && k < 12; k += 3)
      if (remove_group({extra[k], extra[k + 1], extra[k + 2]})) ++together;
    // then the others one by one, and those refused alone with their neighbours refused alone too
    extra = live.non_reference_vertices();
    std::shuffle(extra.begin(), extra.end(), rng);
    std::vector<std::uint64_t> refused;
    for (const std::uint64_t id : extra) {
      const auto before = tets();
      if (live.remove(id).ok()) continue;
      refused.push_back(id);
      ++alone;
      EXPECT_EQ(tets(), before) << "a refused removal changed the mesh";
    }
    std::sort(refused.begin(), refused.end());
    for (const std::uint64_t id : refused) {
      if (!live.has_vertex(id)) continue;
      for (const std::uint64_t n : live.neighbours(id))
        if (std::binary_search(refused.begin(), refused.end(), n) && remove_group({id, n})) {
          ++unblocked;
          break;
        }
    }
  }
  std::printf("[ groups ] notched box2: %ld refused alone, %ld pairs refused alone removed together, %ld groups of 3 removed, %ld groups rolled back\n",
              alone, unblocked, together, rolled_back);
  EXPECT_GE(unblocked, 1);
  EXPECT_GE(together, 10);
  EXPECT_GE(rolled_back, 1);
  // the bad groups
  ASSERT_TRUE(live.insert(Eigen::Vector3d(0.03, 0.03, 0.03)).ok());
  const std::uint64_t some = live.non_reference_vertices().front(), reference = live.vertices().front();
  EXPECT_EQ(live.remove(std::vector<std::uint64_t>{some, reference}).status, RemoveStatus::reference);
  EXPECT_EQ(live.remove(std::vector<std::uint64_t>{some, 1u << 30}).status, RemoveStatus::unknown);
  EXPECT_THROW(live.remove(std::vector<std::uint64_t>{some, some}), std::invalid_argument);
  EXPECT_THROW(live.remove(std::span<const std::uint64_t>()), std::invalid_argument);
  EXPECT_TRUE(live.has_vertex(some));
  live.validate();
}

#ifdef VISCERA_SANITIZED
// under a sanitizer the operations are what is checked; the invariants' full recomputation, 5 times
// less often (the 10,000 operations took 4 minutes of the CI's sanitizer run, checked every 25)
constexpr int kSanitizedCheckScale = 5;
#else
constexpr int kSanitizedCheckScale = 1;
#endif

// The slots a change reports (ChangeMaps) against the element ids before and after it: a kept
// element is where its move says, or where it was; a removed slot held a removed id and an added one
// holds a new id (a slot may be both: a new element in a removed one's place).
void expect_slot_changes(const std::vector<std::uint64_t>& before, const Buffer<std::uint64_t>& now, const SlotChanges& c,
                         const std::set<std::uint64_t>& removed_ids, const std::set<std::uint64_t>& added_ids, const char* what) {
  std::vector<int> origin(now.size(), -2);  // slot now -> slot before (-1: new)
  for (std::size_t i = 0; i < origin.size(); ++i) origin[i] = static_cast<int>(i);
  for (const int a : c.added) origin.at(static_cast<std::size_t>(a)) = -1;
  for (const auto& [b, n] : c.moved) origin.at(static_cast<std::size_t>(n)) = b;
  std::set<std::uint64_t> removed, added;
  for (const int r : c.removed) removed.insert(before.at(static_cast<std::size_t>(r)));
  for (std::size_t i = 0; i < origin.size(); ++i) {
    if (origin[i] < 0)
      added.insert(now[i]);
    else
      ASSERT_EQ(now[i], before.at(static_cast<std::size_t>(origin[i]))) << what << " slot " << i << " holds another element";
  }
  EXPECT_EQ(now.size() + c.removed.size(), before.size() + c.added.size()) << what;
  if (!removed_ids.empty() || !added_ids.empty()) {
    EXPECT_EQ(removed, removed_ids) << what << " removed";
    EXPECT_EQ(added, added_ids) << what << " added";
  }
  // (ids are handed out in order: a new one is above every id before)
  const std::uint64_t highest = before.empty() ? 0 : *std::max_element(before.begin(), before.end());
  for (const std::uint64_t id : added) EXPECT_GT(id, highest) << what << " id not new";
}

// Checks every check_every operations (VISCERA_CHECK_EVERY=1 in the environment: after each one;
// 5 times less often under a sanitizer).
Property run_random(const TetMesh& mesh, std::uint64_t seed, long successes, int check_every,
                    StiffnessRule rule = StiffnessRule::van_gelder, double poisson = 0.25) {
  check_every *= kSanitizedCheckScale;
  if (const char* every = std::getenv("VISCERA_CHECK_EVERY")) check_every = std::max(1, std::atoi(every));
  ModelOptions options = base_fixed(mesh);
  options.stiffness = rule;
  options.material.poisson = poisson;
  if (rule == StiffnessRule::isotropic_fibres) options.damping = DampingRule::kelvin_voigt;  // (its only damping)
  Model model = make_model(mesh, options);
  State state(model), affine(model);
  Eigen::Matrix3d a;
  a << 1.05, 0.1, 0.0, 0.0, 0.95, -0.05, 0.02, 0.0, 1.1;
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Eigen::Vector3d x(model.rest_positions[3 * v], model.rest_positions[3 * v + 1], model.rest_positions[3 * v + 2]);
    const Eigen::Vector3d y = a * x;
    for (int c = 0; c < 3; ++c) affine.positions[3 * v + c] = y[c];
  }
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state, &affine}, {}, interpolate);
  const double volume = total_volume(model), density = model.options.material.density;
  std::set<std::uint64_t> seen_vertices(model.vertex_ids.begin(), model.vertex_ids.end());
  std::set<std::uint64_t> seen_tets(model.tet_ids.begin(), model.tet_ids.end());
  std::set<std::uint64_t> reference(model.vertex_ids.begin(), model.vertex_ids.end());
  // the ids before each change, for its maps
  std::vector<std::uint64_t> vertex_ids(model.vertex_ids.begin(), model.vertex_ids.end());
  std::vector<std::uint64_t> tet_ids(model.tet_ids.begin(), model.tet_ids.end());
  std::vector<std::uint64_t> spring_ids(model.spring_ids.begin(), model.spring_ids.end());
  multires.on_change = [&](const MeshChange& change, const ChangeMaps& maps) {
    for (const AddedVertex& v : change.added_vertices) EXPECT_TRUE(seen_vertices.insert(v.id).second) << "vertex id reused";
    for (const AddedTet& t : change.added_tets) EXPECT_TRUE(seen_tets.insert(t.id).second) << "tet id reused";
    for (const std::uint64_t v : change.removed_vertices) EXPECT_FALSE(reference.count(v)) << "reference vertex removed";
    std::set<std::uint64_t> added_vertices, added_tets;
    for (const AddedVertex& v : change.added_vertices) added_vertices.insert(v.id);
    for (const AddedTet& t : change.added_tets) added_tets.insert(t.id);
    expect_slot_changes(vertex_ids, model.vertex_ids, maps.vertices, {change.removed_vertices.begin(), change.removed_vertices.end()},
                        added_vertices, "vertex");
    expect_slot_changes(tet_ids, model.tet_ids, maps.tets, {change.removed_tets.begin(), change.removed_tets.end()}, added_tets, "tet");
    expect_slot_changes(spring_ids, model.spring_ids, maps.springs, {}, {}, "spring");
    vertex_ids.assign(model.vertex_ids.begin(), model.vertex_ids.end());
    tet_ids.assign(model.tet_ids.begin(), model.tet_ids.end());
    spring_ids.assign(model.spring_ids.begin(), model.spring_ids.end());
  };
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 0.1);
  std::uniform_int_distribution<int> kind(0, 9), axis(0, 2), side(0, 1), lattice(0, 16);
  Property p;
  long ops = 0;
  while (p.inserted + p.split + p.removed < successes) {
    ++ops;
    const std::vector<std::uint64_t> extra = multires.mesh().non_reference_vertices();
    const int k = kind(rng);
    OperationStats s;
    if (k < 4 && !extra.empty() && (extra.size() > 60 || k < 2)) {
      const std::vector<std::uint64_t> id = {extra[std::uniform_int_distribution<std::size_t>(0, extra.size() - 1)(rng)]};
      s = multires.remove(id);
    } else {
      Eigen::Vector3d x(u(rng), u(rng), u(rng));
      LiveMesh::Mode mode = LiveMesh::Mode::point;
      if (k == 4) x[axis(rng)] = side(rng) ? 0.1 : 0.0;                                    // on the boundary
      if (k == 5) x[axis(rng)] = side(rng) ? 0.05 : 0.0;                                   // on it, notched
      if (k == 6) {                                                                        // near it: splits
        x[axis(rng)] = side(rng) ? 0.1 - 1e-4 * u(rng) : 1e-4 * u(rng);
        mode = LiveMesh::Mode::refinement;
      }
      if (k == 7) x = Eigen::Vector3d(lattice(rng), lattice(rng), lattice(rng)) * (0.1 / 16);  // cospherical
      if (k == 8) mode = LiveMesh::Mode::refinement;
      const std::vector<Eigen::Vector3d> pts = {x};
      s = multires.insert(pts, {}, mode);
    }
    p.inserted += s.inserted;
    p.split += s.split;
    p.removed += s.removed;
    p.refused += s.refused;
    if (ops % check_every == 0) {
      multires.validate();
      validate(model);
      EXPECT_NEAR(total_volume(model), volume, 1e-9 * volume);
      EXPECT_NEAR(total_mass(model), density * volume, 1e-9 * density * volume);
      for (const double v : model.tet_volumes) EXPECT_GT(v, 0.0);
      // the affine state: every vertex where the affine map puts it
      for (int v = 0; v < model.n_vertices(); ++v) {
        const Eigen::Vector3d x(model.rest_positions[3 * v], model.rest_positions[3 * v + 1], model.rest_positions[3 * v + 2]);
        const Eigen::Vector3d y = a * x;
        for (int c = 0; c < 3; ++c) EXPECT_NEAR(affine.positions[3 * v + c], y[c], 1e-12);
      }
      EXPECT_EQ(state.topology_id, model.topology_id);
      EXPECT_EQ(affine.topology_id, model.topology_id);
      if (testing::Test::HasFailure()) break;
    }
  }
  multires.validate();
  validate(model);
  return p;
}

TEST(MultiresProperty, TenThousandRandomOperationsKeepEveryInvariant) {
  const Property p = run_random(box(2), 1, 10000, 25);
  std::printf("[ property ] bcc box2: %ld inserted, %ld boundary splits, %ld removed, %ld refused\n", p.inserted, p.split,
              p.removed, p.refused);
  EXPECT_GE(p.inserted, 2000);
  EXPECT_GE(p.split, 500);
  EXPECT_GE(p.removed, 2500);
}

TEST(MultiresProperty, FiveTetLayout) {
  const Property p = run_random(box(2, 0.1, BoxLayout::five), 2, 2000, 10);
  std::printf("[ property ] five box2: %ld inserted, %ld boundary splits, %ld removed, %ld refused\n", p.inserted, p.split,
              p.removed, p.refused);
  EXPECT_GE(p.split, 50);
}

// the tets' own springs (isotropic_fit) and the volume term follow every change too: validate()
// compares them, the springs' shares and the stable steps with a fresh recomputation
TEST(MultiresProperty, IsotropicFitAndAVolumeTermFollowEveryChange) {
  // (checked every 50 operations: validate() refits every tet, which costs minutes under ASan every 10)
  const Property p = run_random(box(2), 4, 2000, 50, StiffnessRule::isotropic_fit, 0.45);
  std::printf("[ property ] bcc box2, isotropic_fit, nu = 0.45: %ld inserted, %ld boundary splits, %ld removed, %ld refused\n",
              p.inserted, p.split, p.removed, p.refused);
  EXPECT_GE(p.inserted, 400);
  EXPECT_GE(p.removed, 400);
}

TEST(MultiresProperty, IsotropicFibresFollowEveryChange) {
  const Property p = run_random(box(2), 6, 1000, 50, StiffnessRule::isotropic_fibres, 0.25);
  std::printf("[ property ] bcc box2, isotropic_fibres: %ld inserted, %ld boundary splits, %ld removed, %ld refused\n",
              p.inserted, p.split, p.removed, p.refused);
  EXPECT_GE(p.inserted, 200);
  EXPECT_GE(p.removed, 200);
}

TEST(MultiresProperty, ANotchedBodyKeepsItsConcaveBoundary) {
  const Property p = run_random(notched_box(2), 3, 3000, 10);
  std::printf("[ property ] notched box2: %ld inserted, %ld boundary splits, %ld removed, %ld refused\n", p.inserted,
              p.split, p.removed, p.refused);
  EXPECT_GE(p.split, 100);
  EXPECT_GE(p.removed, 800);
}

}  // namespace
}  // namespace viscera

namespace viscera {
namespace {

// A refinement thread beside two stepping threads and a reader (the haptic loop, a predictor, a
// renderer): every call serialises through the locks, no step is lost, everything stays valid.
// (isotropic_fit: the new tets' fits are computed under the model's lock shared, beside the steps;
// another thread switches the transfer between calls)
TEST(MultiresConcurrency, RefineAndCoarsenWhileOthersStepAndRead) {
  const TetMesh mesh = box(3);
  ModelOptions options = base_fixed(mesh);
  options.stiffness = StiffnessRule::isotropic_fit;
  Model model = make_model(mesh, options);
  State a(model), b(model), view;
  Multiresolution multires(model, {&a, &b});
  std::atomic<bool> stop{false};
  std::atomic<long> steps_a{0}, steps_b{0}, reads{0}, switches{0};
  auto stepper = [&](State& s, std::atomic<long>& count) {
    StepOptions o;
    o.dt = 2e-6;
    while (!stop) {
      step(model, s, o);
      ++count;
    }
  };
  std::thread ta(stepper, std::ref(a), std::ref(steps_a)), tb(stepper, std::ref(b), std::ref(steps_b));
  std::thread reader([&] {
    while (!stop) {
      copy_state(model, a, view);
      ++reads;
    }
  });
  std::thread switcher([&] {
    while (!stop) {
      TransferOptions t = multires.transfer();
      t.transfer = t.transfer == Transfer::relax ? Transfer::interpolate : Transfer::relax;
      multires.set_transfer(t);
      ++switches;
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
  });
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0.02, 0.08);
  long changes = 0;
  for (int i = 0; i < 60; ++i) {
    SizingField field;
    field.h_min = 0.012;
    field.points.push_back({u(rng), u(rng), u(rng)});
    Budget budget;
    budget.max_operations = 20;
    const OperationStats s = multires.adapt(field, {}, budget);
    changes += s.inserted + s.split + s.removed;
  }
  stop = true;
  ta.join();
  tb.join();
  reader.join();
  switcher.join();
  std::printf("[ stress ] %ld mesh changes, %ld + %ld steps, %ld reads, %ld transfer switches\n", changes, steps_a.load(),
              steps_b.load(), reads.load(), switches.load());
  EXPECT_GT(changes, 50);
  EXPECT_GT(steps_a.load(), 0);
  EXPECT_GT(steps_b.load(), 0);
  multires.validate();
  validate(model);
  EXPECT_EQ(a.topology_id, model.topology_id);
  EXPECT_EQ(b.topology_id, model.topology_id);
  EXPECT_EQ(a.n_vertices(), model.n_vertices());
}

}  // namespace
}  // namespace viscera


namespace viscera {
namespace {

// renumber: every element keeps its values under its id, only its slot moves, and neighbours end up
// near each other in the arrays; a model under it steps as before, and a live mesh goes on over it
TEST(Renumber, KeepsEveryValueAndMakesTheArraysLocal) {
  // box4 with its vertices shuffled (as after many changes), under a rule with every per-tet array
  TetMesh mesh = box(4);
  std::mt19937 rng(3);
  std::vector<int> order(static_cast<std::size_t>(mesh.vertices.rows()));
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  TetMesh shuffled = mesh;
  for (std::size_t k = 0; k < order.size(); ++k) shuffled.vertices.row(order[k]) = mesh.vertices.row(static_cast<Eigen::Index>(k));
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (int a = 0; a < 4; ++a) shuffled.tets(t, a) = order[static_cast<std::size_t>(mesh.tets(t, a))];
  ModelOptions o;
  o.stiffness = StiffnessRule::isotropic_fit;
  o.damping = DampingRule::kelvin_voigt;
  o.material.poisson = 0.45;
  for (int v = 0; v < shuffled.vertices.rows(); ++v)
    if (shuffled.vertices(v, 2) < 1e-9) o.fixed.push_back(v);
  Model model = make_model(shuffled, o);
  Model reference = model;
  State state(model), twice(model), stepped(reference);
  std::uniform_real_distribution<double> jitter(-1e-3, 1e-3);
  for (std::size_t i = 0; i < state.positions.size(); ++i) {
    state.positions[i] += jitter(rng);
    state.velocities[i] = 10 * jitter(rng);
  }
  state.external_forces[3 * 5 + 2] = -0.01;
  copy_state(model, state, stepped);
  auto bandwidth = [](const Model& m) {  // mean |i - j| over the springs
    double sum = 0.0;
    for (int s = 0; s < m.n_springs(); ++s) sum += m.springs[2 * s + 1] - m.springs[2 * s];
    return sum / m.n_springs();
  };
  const double before = bandwidth(model);
  const Energy e0 = energy(model, state);
  std::vector<State*> states = {&state, &twice, &state};  // a state given twice is renumbered once
  const ChangeMaps maps = renumber(model, states);
  validate(model);
  const double generated = bandwidth(make_model(mesh, {}));  // the generator's own (lattice) order
  std::printf("[ renumber ] mean |i - j| of the springs: shuffled %.1f, renumbered %.1f, as generated %.1f\n", before,
              bandwidth(model), generated);
  EXPECT_LT(bandwidth(model), 0.5 * before);
  EXPECT_LT(bandwidth(model), 1.2 * generated);
  EXPECT_TRUE(maps.vertices.removed.empty() && maps.vertices.added.empty());
  EXPECT_GT(maps.vertices.moved.size(), 0.9 * model.n_vertices());
  for (const auto& [from, to] : maps.vertices.moved) {
    ASSERT_EQ(model.vertex_ids[to], reference.vertex_ids[from]);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(state.positions[3 * to + c], stepped.positions[3 * from + c]);
      EXPECT_EQ(model.rest_positions[3 * to + c], reference.rest_positions[3 * from + c]);
    }
    EXPECT_EQ(model.masses[to], reference.masses[from]);
  }
  for (const auto& [from, to] : maps.tets.moved) {
    ASSERT_EQ(model.tet_ids[to], reference.tet_ids[from]);
    for (int f = 0; f < 7; ++f) EXPECT_EQ(model.feature_stiffness[7 * to + f], reference.feature_stiffness[7 * from + f]);
  }
  for (const auto& [from, to] : maps.springs.moved) {
    ASSERT_EQ(model.spring_ids[to], reference.spring_ids[from]);
    EXPECT_EQ(model.stiffness[to], reference.stiffness[from]);
  }
  EXPECT_EQ(model.dt_damped, reference.dt_damped);
  const Energy e1 = energy(model, state);
  EXPECT_NEAR(e1.total(), e0.total(), 1e-12 * std::abs(e0.total()));
  // a step after it is the step before it (the sums in another order: to rounding)
  StepOptions so;
  step(model, state, so);
  step(reference, stepped, so);
  std::vector<int> slot(static_cast<std::size_t>(model.n_vertices()));
  for (int v = 0; v < model.n_vertices(); ++v) slot[static_cast<std::size_t>(v)] = v;
  for (const auto& [from, to] : maps.vertices.moved) slot[static_cast<std::size_t>(from)] = to;
  for (int v = 0; v < reference.n_vertices(); ++v)
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(state.positions[3 * slot[v] + c], stepped.positions[3 * v + c], 1e-15);
  // an unattached state is refused until reset
  State other(reference);
  EXPECT_THROW(step(model, other, so), std::invalid_argument);
}

TEST(Renumber, ALiveMeshGoesOnOverIt) {
  Model model = make_model(box(3), {});
  State state(model);
  Multiresolution multires(model, {&state});
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> inside(0.01, 0.09);
  int calls = 0;
  multires.on_change = [&](const MeshChange&, const ChangeMaps&) { ++calls; };
  for (int round = 0; round < 3; ++round) {
    std::vector<Eigen::Vector3d> points;
    for (int k = 0; k < 30; ++k) points.emplace_back(inside(rng), inside(rng), inside(rng));
    multires.insert(points);
    const std::vector<std::uint64_t> some = multires.mesh().non_reference_vertices();
    multires.remove(std::span(some.data(), some.size() / 2));
    const int before = calls;
    multires.renumber();
    EXPECT_EQ(calls, before + 1);
    multires.validate();
    validate(model);
    EXPECT_EQ(state.topology_id, model.topology_id);
    step(model, state, StepOptions{});
  }
}

}  // namespace
}  // namespace viscera

namespace viscera {
namespace {

// apply_change on a change that is wrong (a tet inside out, a vertex that exists nowhere, a NaN rest
// position, a tet that is not in the model): std::invalid_argument that names the problem, and the
// model and its state as they were; the same change made right then applies (isotropic_fit: the new
// tets' fits are computed before the checks run, and must not be evaluated on such input either)
TEST(ApplyChange, RefusesAWrongChangeAndLeavesTheModelAsItWas) {
  const TetMesh mesh = box(2);
  ModelOptions options;
  options.stiffness = StiffnessRule::isotropic_fit;
  Model model = make_model(mesh, options);
  State state(model);
  LiveMesh live(model);
  const MeshChange initial = live.initial_change();
  std::vector<State*> states = {&state};
  if (!initial.empty()) apply_change(model, states, initial);
  const InsertResult r = live.insert({0.031, 0.047, 0.052});
  ASSERT_TRUE(r.ok());
  ASSERT_FALSE(r.change.added_tets.empty());
  const std::uint64_t topology = model.topology_id;
  const int nv = model.n_vertices(), nt = model.n_tets();
  const auto refused = [&](const MeshChange& wrong, const std::string& says) {
    try {
      apply_change(model, states, wrong);
      ADD_FAILURE() << "accepted a change that should say: " << says;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
      std::printf("[ refused ] %s\n", e.what());
    }
    EXPECT_EQ(model.topology_id, topology);
    EXPECT_EQ(model.n_vertices(), nv);
    EXPECT_EQ(model.n_tets(), nt);
    EXPECT_EQ(state.topology_id, topology);
  };
  MeshChange inverted = r.change;
  std::swap(inverted.added_tets.front().vertices[0], inverted.added_tets.front().vertices[1]);
  refused(inverted, "must be positive");
  MeshChange unknown = r.change;
  unknown.added_tets.front().vertices[2] = 1u << 30;
  refused(unknown, "neither kept nor added");
  MeshChange nan = r.change;
  nan.added_vertices.front().rest_position.x() = std::nan("");
  refused(nan, "rest");
  MeshChange missing = r.change;
  missing.removed_tets.front() = 1u << 30;
  refused(missing, "is not in the model");
  // extrapolated: weights outside [0, 1] summing to 1 (100 and -99 put a vertex 2.5 m outside a 0.1 m
  // body), and a rest position the weights do not give
  MeshChange extrapolated = r.change;
  extrapolated.added_vertices.front().weights = {100.0, -99.0, 0.0, 0.0};
  refused(extrapolated, "outside [0, 1]");
  MeshChange moved = r.change;
  moved.added_vertices.front().rest_position.x() += 0.01;
  refused(moved, "from where its weights place it");
  validate(model);
  apply_change(model, states, r.change);
  EXPECT_EQ(model.n_vertices(), nv + 1);
  validate(model);
}

}  // namespace
}  // namespace viscera

namespace viscera {
namespace {

// A state whose arrays a C++ caller resized by hand (its topology id unchanged) is refused by every
// call that would index it, before anything changes (a Multiresolution's live mesh included)
TEST(ApplyChange, EveryCallRefusesAStateResizedByHand) {
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  State good(model), copy(model);
  const int vertices = multires.mesh().n_vertices();
  state.external_forces = Buffer<double>(3);
  const std::vector<Eigen::Vector3d> point = {{0.03, 0.04, 0.05}};
  EXPECT_THROW(multires.insert(point), std::invalid_argument);
  EXPECT_EQ(multires.mesh().n_vertices(), vertices);
  std::vector<State*> states = {&state};
  const std::vector<Eigen::Vector3d> none(1, Eigen::Vector3d::Zero());
  const std::vector<std::uint64_t> ids = {model.vertex_ids[0]};
  EXPECT_THROW(relax_vertices(model, states, ids, none, 1), std::invalid_argument);
  EXPECT_THROW(renumber(model, states), std::invalid_argument);
  EXPECT_THROW(copy_state(model, state, copy), std::invalid_argument);
  EXPECT_THROW(step(model, state, StepOptions{}), std::invalid_argument);
  Model other_model = make_model(mesh, base_fixed(mesh));
  State other_state(other_model);
  Multiresolution other_multires(other_model, {});
  reset(other_model, other_state);  // (sized for the model as the Multiresolution left it)
  other_state.velocities = Buffer<double>(3);
  EXPECT_THROW(other_multires.attach(other_state), std::invalid_argument);
  // a copy into a state resized by hand sizes it anew
  copy.positions = Buffer<double>(6);
  copy_state(model, good, copy);
  EXPECT_EQ(copy.positions.size(), good.positions.size());
  EXPECT_EQ(copy.external_forces.size(), good.external_forces.size());
  // reset sizes it anew too, and the change then applies
  reset(model, state);
  EXPECT_EQ(multires.insert(point).inserted, 1);
  validate(model);
}

// n points uniformly random in the cube [lo, hi]^3, inserted in one call
OperationStats insert_random(Multiresolution& multires, int n, double lo, double hi, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(lo, hi);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < n; ++i) points.push_back({u(rng), u(rng), u(rng)});
  return multires.insert(points);
}

// relax_vertices holds each state's lock in turn, and reports each hold: with two states, the longest
// is a part of the whole, and both states' new vertices move
TEST(RelaxVertices, ReportsEachStatesHold) {
  const TetMesh mesh = box(3);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model), other(model);
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state, &other}, {}, interpolate);
  const OperationStats s = insert_random(multires, 150, 0.01, 0.09, 11);
  ASSERT_GE(s.added_vertices.size(), 100u);
  const std::vector<Eigen::Vector3d> at_rest(2 * s.added_vertices.size(), Eigen::Vector3d::Zero());
  std::vector<State*> states = {&state, &other};
  const std::vector<double> before(state.positions.begin(), state.positions.end());
  const std::vector<double> other_before(other.positions.begin(), other.positions.end());
  const LockHolds holds = relax_vertices(model, states, s.added_vertices, at_rest, 4);
  EXPECT_GT(holds.longest_microseconds, 0.0);
  EXPECT_GE(holds.count, 2);
  EXPECT_LT(holds.longest_microseconds, holds.total_microseconds);
  EXPECT_NE(std::vector<double>(state.positions.begin(), state.positions.end()), before);
  EXPECT_NE(std::vector<double>(other.positions.begin(), other.positions.end()), other_before);
  validate(model);
}

// reserve makes room in every array for the mesh it is given: insertions up to that size move no
// array (a grown array is copied under the model's lock), where without it they do; bad sizes are
// refused, and a smaller size shrinks nothing.
TEST(Reserve, ChangesUpToTheReservedSizeMoveNoArray) {
  const TetMesh mesh = box(3);
  ModelOptions o = base_fixed(mesh);
  o.stiffness = StiffnessRule::isotropic_fit;  // (its per-tet arrays and rows too)
  struct Run {
    Model model;
    State state, other;
    Multiresolution multires;
    explicit Run(const TetMesh& mesh, const ModelOptions& o) : model(make_model(mesh, o)), state(model), other(model), multires(model, {&state, &other}) {}
    std::vector<const void*> arrays() const {
      return {model.rest_positions.data(), model.masses.data(), model.vertex_ids.data(), model.tets.data(),
              model.tet_volumes.data(), model.tet_ids.data(), model.feature_stiffness.data(), model.tet_edge_stiffness.data(),
              model.springs.data(), model.stiffness.data(), model.damping.data(), model.incidence.tet_row_weights.data(),
              model.incidence.vertex_tets.data(), model.incidence.row_scale.data(), state.positions.data(),
              state.velocities.data(), other.external_forces.data(), state.work.force.data(), state.work.spring_lengths.data()};
    }
  };
  Run reserved(mesh, o), plain(mesh, o);
  const int nv = reserved.model.n_vertices(), nt = reserved.model.n_tets();
  reserved.multires.reserve(3L * nv, 6L * nt);
  plain.multires.insert(std::vector<Eigen::Vector3d>{{0.05, 0.05, 0.05}});  // (builds the incidence, as reserve did)
  const std::vector<const void*> before = reserved.arrays(), plain_before = plain.arrays();
  for (Run* r : {&reserved, &plain}) {
    const OperationStats s = insert_random(r->multires, 3 * nv / 2, 0.005, 0.095, 21);
    ASSERT_GE(s.inserted + s.split, nv);
  }
  ASSERT_LE(reserved.model.n_vertices(), 3 * nv);
  ASSERT_LE(reserved.model.n_tets(), 6 * nt);
  const std::vector<const void*> after = reserved.arrays(), plain_after = plain.arrays();
  for (std::size_t k = 0; k < before.size(); ++k) {
    EXPECT_EQ(after[k], before[k]) << "array " << k << " moved";
    EXPECT_NE(plain_after[k], plain_before[k]) << "array " << k << " stayed without reserve";
  }
  validate(reserved.model);
  reserved.multires.validate();
  reserved.multires.reserve(0, 0);  // shrinks nothing
  EXPECT_EQ(reserved.arrays(), after);
  EXPECT_THROW(reserved.multires.reserve(-1, 10), std::invalid_argument);
  EXPECT_THROW(reserved.multires.reserve(10, 2'000'000'000L), std::invalid_argument);
  State stale(reserved.model);
  reserved.multires.insert(std::vector<Eigen::Vector3d>{{0.051, 0.052, 0.053}});
  std::vector<State*> states = {&stale};
  EXPECT_THROW(reserve(reserved.model, states, 10, 10), std::invalid_argument);
}

// A state attached after reserve() gets the room too: changes up to the reserved size move none of
// its arrays; one that a view holds is left as it is (reserving it would move it under the view).
TEST(Reserve, AStateAttachedLaterGetsTheRoom) {
  const TetMesh mesh = box(3);
  Model model = make_model(mesh, base_fixed(mesh));
  State first(model);
  Multiresolution multires(model, {&first});
  const int nv = model.n_vertices();
  multires.reserve(3L * nv, 20L * model.n_tets());
  State later(model), viewed(model);
  const std::shared_ptr<const void> view = viewed.velocities.keep_alive();
  const std::size_t viewed_room = viewed.velocities.capacity();
  multires.attach(later);
  multires.attach(viewed);
  EXPECT_EQ(viewed.velocities.capacity(), viewed_room);
  const auto arrays = [&] {
    return std::vector<const void*>{later.positions.data(), later.velocities.data(), later.external_forces.data(),
                                    later.work.force.data(), later.work.spring_directions.data(), later.work.spring_lengths.data(),
                                    viewed.positions.data()};
  };
  const std::vector<const void*> before = arrays();
  const OperationStats s = insert_random(multires, 3 * nv / 2, 0.005, 0.095, 23);
  ASSERT_GE(s.inserted + s.split, nv);
  ASSERT_LE(model.n_vertices(), 3 * nv);
  EXPECT_EQ(arrays(), before);
  EXPECT_EQ(later.topology_id, model.topology_id);
  validate(model);
}

// A reserve that cannot fit in the machine's memory is refused before any array moves (it would
// fail part of the way, or leave pages to run the system out of memory later): the model and the
// state keep their topology, and the live mesh goes on.
TEST(Reserve, RefusesWhatCannotFitInMemory) {
  const TetMesh mesh = box(3);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  Multiresolution multires(model, {&state});
  const std::uint64_t before = model.topology_id;
  try {
    multires.reserve(100'000'000L, 1'000'000'000L);  // about 150 GB
    FAIL() << "reserved room for 1e9 tets";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("GB of memory"), std::string::npos) << e.what();
  }
  EXPECT_EQ(model.topology_id, before);
  EXPECT_EQ(state.topology_id, before);
  const OperationStats s = insert_random(multires, 20, 0.01, 0.09, 9);
  EXPECT_GT(s.inserted + s.split, 5);
  multires.validate();
  validate(model);
  step(model, state, StepOptions{});
}

// A change leaves the implicit steps' tet blocks (1.2 kB a tet, scratch) to the next such step, which
// sizes them itself: an implicit step after a change gives what a fresh state's does, to the bit.
TEST(ApplyChange, LeavesTheImplicitStepsTetBlocksToTheNextStep) {
  const TetMesh mesh = box(3);
  ModelOptions o = base_fixed(mesh);
  o.stiffness = StiffnessRule::isotropic_fit;  // (tet terms: the implicit steps use tet blocks)
  Model model = make_model(mesh, o);
  State state(model);
  Multiresolution multires(model, {&state});
  StepOptions implicit;
  implicit.integrator = Integrator::implicit_euler;
  implicit.dt = 1e-3;
  step(model, state, implicit);
  const std::size_t blocks = state.work.tet_blocks.size();
  ASSERT_GT(blocks, 0u);
  const OperationStats s = insert_random(multires, 30, 0.01, 0.09, 5);
  ASSERT_GT(s.inserted + s.split, 10);
  EXPECT_EQ(state.work.tet_blocks.size(), blocks);  // not resized under the change's lock
  State fresh(model);
  copy_state(model, state, fresh);
  step(model, state, implicit);
  step(model, fresh, implicit);
  EXPECT_EQ(std::vector<double>(state.positions.begin(), state.positions.end()),
            std::vector<double>(fresh.positions.begin(), fresh.positions.end()));
  EXPECT_EQ(std::vector<double>(state.velocities.begin(), state.velocities.end()),
            std::vector<double>(fresh.velocities.begin(), fresh.velocities.end()));
}

// A change relaxes its new vertices after its exclusive part, in holds of the states' locks (with
// the model's lock shared): each state's at least once, none with plain interpolation; and nobody
// stepping in between, that is the relaxation relax_vertices makes of the interpolated state (the
// same sweeps towards the accelerations the change reports), to the bit.
TEST(ApplyChange, RelaxesItsNewVerticesAfterTheChangeInTheStatesHolds) {
  const TetMesh mesh = box(3);
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  const TransferOptions relax;
  struct Run {
    Model model;
    State state, other;
    Multiresolution multires;
    ChangeMaps maps;
    Run(const TetMesh& mesh, const TransferOptions& transfer)
        : model(make_model(mesh, base_fixed(mesh))), state(model), other(model), multires(model, {&state, &other}, {}, transfer) {
      for (State* s : {&state, &other})  // a deformed state (the relaxation moves the new vertices)
        for (std::size_t i = 0; i < s->positions.size(); i += 3)
          if (!model.fixed[i / 3]) s->positions.edit()[i + 2] -= 0.004 * std::sin(40.0 * model.rest_positions[i]) + (s == &other ? 0.001 : 0.0);
      multires.on_change = [this](const MeshChange&, const ChangeMaps& m) { maps = m; };
    }
  };
  Run relaxed(mesh, relax), plain(mesh, interpolate);
  const std::vector<Eigen::Vector3d> p = {{0.031, 0.047, 0.052}};
  const OperationStats r = relaxed.multires.insert(p), i = plain.multires.insert(p);
  ASSERT_EQ(r.inserted, 1);
  ASSERT_EQ(i.inserted, 1);
  EXPECT_GE(relaxed.maps.relaxation.count, 2);
  EXPECT_GT(relaxed.maps.relaxation.total_microseconds, 0.0);
  EXPECT_GE(r.longest_lock_microseconds, relaxed.maps.relaxation.longest_microseconds);
  EXPECT_EQ(plain.maps.relaxation.count, 0);
  ASSERT_EQ(relaxed.maps.accelerations.size(), 2u);
  std::vector<State*> states = {&plain.state, &plain.other};
  const std::vector<double> interpolated(plain.state.positions.begin(), plain.state.positions.end());
  relax_vertices(plain.model, states, r.added_vertices, relaxed.maps.accelerations, relax.relax_sweeps);
  EXPECT_NE(std::vector<double>(plain.state.positions.begin(), plain.state.positions.end()), interpolated);
  EXPECT_EQ(std::vector<double>(plain.state.positions.begin(), plain.state.positions.end()),
            std::vector<double>(relaxed.state.positions.begin(), relaxed.state.positions.end()));
  EXPECT_EQ(std::vector<double>(plain.other.positions.begin(), plain.other.positions.end()),
            std::vector<double>(relaxed.other.positions.begin(), relaxed.other.positions.end()));
  validate(relaxed.model);
}

// relax_vertices lets the state's lock go after each hold of about kRelaxSliceMicroseconds, and a
// thread that steps the state without pause gets in between: it steps during the relaxation (which it
// could not while the whole relaxation held the lock), and the relaxation still ends (that it moves
// the vertices: ReportsEachStatesHold).
TEST(RelaxVertices, LetsAWaitingStepInBetween) {
  const TetMesh mesh = box(4);
  Model model = make_model(mesh, base_fixed(mesh));
  State state(model);
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state}, {}, interpolate);
  const OperationStats s = insert_random(multires, 600, 0.005, 0.095, 12);
  ASSERT_GE(s.added_vertices.size(), 300u);
  std::vector<State*> states = {&state};
  const std::vector<Eigen::Vector3d> at_rest(s.added_vertices.size(), Eigen::Vector3d::Zero());
  std::atomic<bool> stop{false};
  std::atomic<long> steps{0};
  std::thread stepper([&] {
    StepOptions o;
    o.dt = 1e-6;
    while (!stop) {
      step(model, state, o);
      ++steps;
    }
  });
  while (steps == 0) std::this_thread::yield();
  // (a whole relaxation takes milliseconds, so the stepper comes to wait in it; tried a few times in
  // case the scheduler kept it off the processor throughout, or took so long to hand the lock over that
  // the slices, which last at least as long as the last hand-over, were few: 2 holds of 3.8 ms in all
  // in 3 of 8 runs here while a build kept both cores busy)
  LockHolds holds;
  long beside = 0;
  for (int attempt = 0; attempt < 10 && (beside < 3 || holds.count <= 2); ++attempt) {
    const long start = steps;
    holds = relax_vertices(model, states, s.added_vertices, at_rest, 8);
    beside = steps - start;
  }
  stop = true;
  stepper.join();
  std::printf("[ holds ] %d holds, %.0f us in all, longest %.0f us; %ld steps beside\n", holds.count, holds.total_microseconds,
              holds.longest_microseconds, beside);
  EXPECT_GE(beside, 3);
  EXPECT_GT(holds.count, 2);
  EXPECT_LT(holds.longest_microseconds, holds.total_microseconds);
  EXPECT_EQ(state.topology_id, model.topology_id);
  validate(model);
}

}  // namespace
}  // namespace viscera
