// SPDX-License-Identifier: GPL-3.0-or-later
// The surface tree: a refitted tree answers as a fresh one and as brute force does, a patched one
// follows a live mesh through every kind of change, and refit and query allocate nothing.

#include "viscera/surface_tree.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <stdexcept>
#include <vector>

#include "allocations.hpp"
#include "viscera/collide.hpp"
#include "viscera/meshes.hpp"
#include "viscera/multires.hpp"

namespace viscera {
namespace {

using Eigen::Vector3d;

std::span<const double> positions_of(const State& state) { return {state.positions.data(), state.positions.size()}; }

Vector3d position(const State& state, int slot) {
  return {state.positions[3 * slot], state.positions[3 * slot + 1], state.positions[3 * slot + 2]};
}

// every vertex moved by a smooth random field (a few sine waves, up to `amplitude` [m]) and noise
void deform(const Model& model, State& state, std::mt19937_64& rng, double amplitude, double noise) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  struct Wave {
    Vector3d k, a;
    double phase;
  };
  std::vector<Wave> waves(4);
  for (Wave& w : waves) {
    w.k = Vector3d(u(rng), u(rng), u(rng)) * 60.0;  // wavelengths of about 0.1 m
    w.a = Vector3d(u(rng), u(rng), u(rng)) * amplitude / 2;
    w.phase = 3.0 * u(rng);
  }
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Vector3d x(model.rest_positions[3 * v], model.rest_positions[3 * v + 1], model.rest_positions[3 * v + 2]);
    Vector3d y = x;
    for (const Wave& w : waves) y += w.a * std::sin(w.k.dot(x) + w.phase);
    for (int c = 0; c < 3; ++c) state.positions[3 * v + c] = y[c] + noise * u(rng);
  }
}

Obb random_obb(std::mt19937_64& rng, const Eigen::AlignedBox3d& around) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> n;
  Eigen::Quaterniond q(n(rng), n(rng), n(rng), n(rng));
  q.normalize();
  Obb box;
  box.axes = q.toRotationMatrix();
  const Vector3d margin = Vector3d::Constant(0.01);
  const Vector3d lo = around.min() - margin, hi = around.max() + margin;
  box.centre = lo + (hi - lo).cwiseProduct(Vector3d(u(rng), u(rng), u(rng)));
  // from a needle to a slab
  for (int k = 0; k < 3; ++k) box.half_extents[k] = std::exp(std::log(0.001) + u(rng) * std::log(30.0));
  return box;
}

Eigen::AlignedBox3d random_aabb(std::mt19937_64& rng, const Eigen::AlignedBox3d& around) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const Vector3d lo = around.min() - Vector3d::Constant(0.01), hi = around.max() + Vector3d::Constant(0.01);
  const Vector3d c = lo + (hi - lo).cwiseProduct(Vector3d(u(rng), u(rng), u(rng)));
  const Vector3d h = Vector3d(u(rng), u(rng), u(rng)) * 0.02;
  return {c - h, c + h};
}

// the persistent ids of the faces a query returned, sorted (each face once)
std::vector<std::uint64_t> ids_of(const SurfaceTree& tree, const std::vector<int>& faces) {
  std::vector<std::uint64_t> ids;
  for (const int f : faces) ids.push_back(tree.face_id(f));
  std::sort(ids.begin(), ids.end());
  EXPECT_EQ(std::adjacent_find(ids.begin(), ids.end()), ids.end()) << "a face returned twice";
  return ids;
}

// queries of the tree against a fresh tree and (OBBs) brute force over every face; the number of
// faces found in all
long compare_queries(const SurfaceTree& tree, const SurfaceTree& fresh, const State& state, std::mt19937_64& rng,
                     int queries) {
  long found = 0;
  std::vector<int> a, b;
  for (int i = 0; i < queries; ++i) {
    const Obb box = random_obb(rng, fresh.bounds());
    a.clear(), b.clear();
    tree.query(box, a);
    fresh.query(box, b);
    const std::vector<std::uint64_t> got = ids_of(tree, a);
    EXPECT_EQ(got, ids_of(fresh, b)) << "OBB query " << i;
    std::vector<std::uint64_t> brute;
    for (int f = 0; f < fresh.n_faces(); ++f) {
      const auto& s = fresh.face_vertices(f);
      if (overlaps(box, position(state, s[0]), position(state, s[1]), position(state, s[2]))) brute.push_back(fresh.face_id(f));
    }
    std::sort(brute.begin(), brute.end());
    EXPECT_EQ(got, brute) << "OBB query " << i << " against brute force";
    found += static_cast<long>(got.size());

    const Eigen::AlignedBox3d aabb = random_aabb(rng, fresh.bounds());
    a.clear(), b.clear();
    tree.query(aabb, a);
    fresh.query(aabb, b);
    EXPECT_EQ(ids_of(tree, a), ids_of(fresh, b)) << "AABB query " << i;
    for (const int f : a) EXPECT_TRUE(tree.face_box(f).intersects(aabb));
    if (testing::Test::HasFailure()) break;
  }
  return found;
}

TEST(SurfaceTree, BuildCoversTheRestBoundary) {
  const Model model = make_model(box(4), {});
  const State state(model);
  const SurfaceTree tree(model, state);
  EXPECT_NO_THROW(tree.validate(positions_of(state)));
  const Faces faces = boundary_faces(rest_mesh(model));
  ASSERT_EQ(tree.n_faces(), faces.rows());
  for (int f = 0; f < tree.n_faces(); ++f) {
    EXPECT_EQ(tree.face_id(f), static_cast<std::uint64_t>(f));
    EXPECT_EQ(tree.face_vertices(f), (std::array<int, 3>{faces(f, 0), faces(f, 1), faces(f, 2)}));
  }
  EXPECT_TRUE(tree.bounds().isApprox(Eigen::AlignedBox3d(Vector3d::Zero(), Vector3d::Constant(0.1))));
  // balanced: the median split gives ceil(log2 F)
  EXPECT_EQ(tree.depth(), static_cast<int>(std::ceil(std::log2(tree.n_faces()))));
  // an empty tree answers nothing
  const SurfaceTree empty(model, state, std::span<const BoundaryFace>{});
  std::vector<int> out;
  empty.query(Obb{{0.05, 0.05, 0.05}, Eigen::Matrix3d::Identity(), {1, 1, 1}}, out);
  EXPECT_TRUE(out.empty());
  EXPECT_TRUE(empty.bounds().isEmpty());
  EXPECT_NO_THROW(empty.validate(positions_of(state)));
}

TEST(SurfaceTree, RefitAnswersAsAFreshTreeAndAsBruteForce) {
  const Model model = make_model(box(6), {});
  State state(model);
  SurfaceTree tree(model, state);
  std::mt19937_64 rng(17);
  long found = 0;
  for (int round = 0; round < 6; ++round) {
    deform(model, state, rng, 0.02 * (round + 1) / 6.0, 0.002);
    tree.refit(state);
    EXPECT_NO_THROW(tree.validate(positions_of(state)));
    const SurfaceTree fresh(model, state);
    EXPECT_EQ(tree.bounds().min(), fresh.bounds().min());
    EXPECT_EQ(tree.bounds().max(), fresh.bounds().max());
    found += compare_queries(tree, fresh, state, rng, 150);
  }
  std::printf("[ tree     ] %d faces, %ld faces found by 900 OBB queries\n", tree.n_faces(), found);
  EXPECT_GT(found, 2000);  // the queries are not all empty
  // a stale tree does not answer as a fresh one (so that the comparison above can fail)
  deform(model, state, rng, 0.02, 0.002);
  const SurfaceTree fresh(model, state);
  EXPECT_THROW(tree.validate(positions_of(state)), std::logic_error);
  std::vector<int> a, b;
  int differ = 0;
  for (int i = 0; i < 50; ++i) {
    const Obb box = random_obb(rng, fresh.bounds());
    a.clear(), b.clear();
    tree.query(box, a);
    fresh.query(box, b);
    differ += ids_of(tree, a) != ids_of(fresh, b);
  }
  EXPECT_GT(differ, 0);
}

TEST(SurfaceTree, BadInputRaises) {
  const Model model = make_model(box(2), {});
  const State state(model);
  std::vector<BoundaryFace> faces = {{7, {model.vertex_ids[0], model.vertex_ids[1], model.vertex_ids[2]}}};
  faces.push_back(faces.front());
  EXPECT_THROW(SurfaceTree(model, state, faces), std::invalid_argument);  // an id twice
  faces = {{7, {model.vertex_ids[0], model.vertex_ids[1], 1u << 30}}};
  EXPECT_THROW(SurfaceTree(model, state, faces), std::invalid_argument);  // no such vertex
  State other;
  EXPECT_THROW(SurfaceTree(model, other), std::invalid_argument);  // not sized
  SurfaceTree tree(model, state);
  EXPECT_THROW(tree.refit(std::span<const double>(state.positions.data(), 6)), std::invalid_argument);
  // update: a removed face it does not hold, an added face it holds; nothing changes
  MeshChange change;
  change.removed_faces = {0, 12345};
  EXPECT_THROW(tree.update(model, change, {}, positions_of(state)), std::invalid_argument);
  change.removed_faces.clear();
  change.added_faces = {{3, {model.vertex_ids[0], model.vertex_ids[1], model.vertex_ids[2]}}};
  EXPECT_THROW(tree.update(model, change, {}, positions_of(state)), std::invalid_argument);
  change.added_faces = {{1000, {model.vertex_ids[0], model.vertex_ids[1], 1u << 30}}};
  EXPECT_THROW(tree.update(model, change, {}, positions_of(state)), std::invalid_argument);
  EXPECT_EQ(tree.n_faces(), static_cast<int>(boundary_faces(rest_mesh(model)).rows()));
  EXPECT_NO_THROW(tree.validate(positions_of(state)));
}

// the tree's faces are the live mesh's boundary (ids, and vertices by id in the same cyclic order),
// and its queries a fresh tree's
void check_follows(const SurfaceTree& tree, const Multiresolution& multires, const Model& model, const State& state,
                   std::mt19937_64& rng, const char* after) {
  SCOPED_TRACE(after);
  EXPECT_NO_THROW(tree.validate(positions_of(state)));
  const std::vector<BoundaryFace> boundary = multires.mesh().boundary();
  ASSERT_EQ(tree.n_faces(), static_cast<int>(boundary.size()));
  IdMap<int> index;
  for (int f = 0; f < tree.n_faces(); ++f) index[tree.face_id(f)] = f;
  for (const BoundaryFace& face : boundary) {
    const auto it = index.find(face.id);
    ASSERT_NE(it, index.end()) << "face " << face.id << " is missing";
    std::array<std::uint64_t, 3> ids;
    for (int k = 0; k < 3; ++k) ids[k] = model.vertex_ids[tree.face_vertices(it->second)[k]];
    const bool same = ids == face.vertices || ids == std::array{face.vertices[1], face.vertices[2], face.vertices[0]} ||
                      ids == std::array{face.vertices[2], face.vertices[0], face.vertices[1]};
    EXPECT_TRUE(same) << "face " << face.id << " has other vertices";
  }
  EXPECT_LE(tree.depth(), 2 * std::log2(tree.n_faces()) + 16);
  const SurfaceTree fresh(model, state, boundary);
  compare_queries(tree, fresh, state, rng, 40);
}

TEST(SurfaceTree, UpdateFollowsAMultiresolution) {
  const TetMesh mesh = box(3);
  Model model = make_model(mesh, {});
  State state(model);
  std::mt19937_64 rng(23);
  deform(model, state, rng, 0.01, 0.001);
  TransferOptions interpolate;  // (relaxing a call's vertices together after its changes would move them)
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state}, {}, interpolate);
  SurfaceTree tree(model, state, multires.mesh().boundary());
  long changes = 0, added = 0, removed = 0, moved = 0;
  int deepest = 0;
  multires.on_change = [&](const MeshChange& change, const ChangeMaps& maps) {
    tree.update(model, change, maps, positions_of(state));
    ++changes;
    added += static_cast<long>(change.added_faces.size());
    removed += static_cast<long>(change.removed_faces.size());
    moved += static_cast<long>(maps.vertices.moved.size());
    deepest = std::max(deepest, tree.depth());
  };
  check_follows(tree, multires, model, state, rng, "the start");

  multires.refine_region({0.05, 0.05, 0.1}, 0.03, 0.012);  // at the top face: boundary splits
  check_follows(tree, multires, model, state, rng, "refine_region");
  std::uniform_real_distribution<double> u(0.0, 0.1);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 40; ++i) {
    Eigen::Vector3d x(u(rng), u(rng), u(rng));
    if (i % 2) x[i % 3] = i % 4 == 1 ? 0.1 - 1e-4 : 1e-4;  // near the boundary: splits faces
    points.push_back(x);
  }
  multires.insert(points, {}, LiveMesh::Mode::refinement);
  check_follows(tree, multires, model, state, rng, "insert");
  std::vector<std::uint64_t> extra = multires.mesh().non_reference_vertices();
  std::shuffle(extra.begin(), extra.end(), rng);
  extra.resize(extra.size() / 2);
  multires.remove(extra);
  check_follows(tree, multires, model, state, rng, "remove");
  for (int i = 0; i < 3; ++i) {
    SizingField field;
    field.h_min = 0.012;
    field.points.push_back({u(rng), u(rng), i % 2 ? 0.0 : 0.1});
    multires.adapt(field);
    check_follows(tree, multires, model, state, rng, "adapt");
  }
  multires.renumber();
  check_follows(tree, multires, model, state, rng, "renumber");
  std::printf("[ tree     ] %ld changes: %ld faces added, %ld removed, %ld vertex slots moved; %d faces, depth %d (at most %d)\n",
              changes, added, removed, moved, tree.n_faces(), tree.depth(), deepest);
  EXPECT_GT(added, 200);
  EXPECT_GT(removed, 200);
  EXPECT_GT(moved, 50);

  // a change removing a face it holds and one it does not: refused, nothing changes
  MeshChange stale;
  stale.removed_faces = {multires.mesh().boundary().front().id, 1u << 31};
  EXPECT_THROW(tree.update(model, stale, {}, positions_of(state)), std::invalid_argument);
  check_follows(tree, multires, model, state, rng, "a refused update");
}

TEST(SurfaceTree, ManyLocalInsertionsStayShallow) {
  // refining one spot again and again inserts leaves where the tree is already dense
  const TetMesh mesh = box(2);
  Model model = make_model(mesh, {});
  State state(model);
  TransferOptions interpolate;
  interpolate.transfer = Transfer::interpolate;
  Multiresolution multires(model, {&state}, {}, interpolate);
  SurfaceTree tree(model, state, multires.mesh().boundary());
  int deepest = 0;
  multires.on_change = [&](const MeshChange& change, const ChangeMaps& maps) {
    tree.update(model, change, maps, positions_of(state));
    deepest = std::max(deepest, tree.depth());
    EXPECT_LE(tree.depth(), 2 * std::log2(std::max(tree.n_faces(), 1)) + 16);
  };
  for (const double h : {0.03, 0.015, 0.008}) multires.refine_region({0.0, 0.0, 0.1}, 0.02, h);
  EXPECT_NO_THROW(tree.validate(positions_of(state)));
  std::printf("[ tree     ] a refined corner: %d faces, depth %d (deepest %d, balanced %d)\n", tree.n_faces(),
              tree.depth(), deepest, static_cast<int>(std::ceil(std::log2(tree.n_faces()))));
}

TEST(SurfaceTree, RefitAndQueryAllocateNothing) {
  if (!VISCERA_COUNTS_ALLOCATIONS) GTEST_SKIP() << "the sanitizer owns malloc: allocations are not counted";
  const Model model = make_model(box(10), {});
  State state(model);
  std::mt19937_64 rng(31);
  deform(model, state, rng, 0.01, 0.001);
  SurfaceTree tree(model, state);
  std::vector<Obb> boxes;
  std::vector<Eigen::AlignedBox3d> aabbs;
  for (int i = 0; i < 100; ++i) boxes.push_back(random_obb(rng, tree.bounds()));
  for (int i = 0; i < 100; ++i) aabbs.push_back(random_aabb(rng, tree.bounds()));
  std::vector<int> out;
  out.reserve(static_cast<std::size_t>(tree.n_faces()));
  const int rounds = 50;
  long found = 0;
  double refit_seconds = 0.0;
  const long before = test::g_allocations.load();
  for (int r = 0; r < rounds; ++r) {
    const auto start = std::chrono::steady_clock::now();
    tree.refit(state);
    refit_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    for (const Obb& b : boxes) {
      out.clear();
      tree.query(b, out);
      found += static_cast<long>(out.size());
    }
    for (const Eigen::AlignedBox3d& b : aabbs) {
      out.clear();
      tree.query(b, out);
    }
  }
  EXPECT_EQ(test::g_allocations.load() - before, 0);
  EXPECT_GT(found, 0);
  std::printf("[ tree     ] refit of %d faces: %.1f ns a face\n", tree.n_faces(),
              1e9 * refit_seconds / rounds / tree.n_faces());
}

}  // namespace
}  // namespace viscera
