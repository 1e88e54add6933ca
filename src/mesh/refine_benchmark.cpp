// SPDX-License-Identifier: GPL-3.0-or-later
// The measurement behind `viscera bench refine` (refine_benchmark.hpp).

#include "viscera/refine_benchmark.hpp"

#include <chrono>
#include <memory>
#include <random>
#include <stdexcept>

#include "triangulation.hpp"
#include "viscera/multires.hpp"

namespace viscera {

RefineTimings time_refinement(const Model& source, int samples, int n_states, double step, std::uint64_t seed) {
  if (samples < 1 || n_states < 0 || n_states > 16 || !(step > 0.0)) throw std::invalid_argument("time_refinement: bad arguments");
  using Clock = std::chrono::steady_clock;
  auto us = [](Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::micro>(b - a).count(); };
  Model model = source;
  std::vector<std::unique_ptr<State>> owned;
  std::vector<State*> states;
  for (int i = 0; i < n_states; ++i) {
    owned.push_back(std::make_unique<State>(model));
    states.push_back(owned.back().get());
  }
  Multiresolution multires(model, states);
  std::uint64_t added = kNoId;
  multires.on_change = [&](const MeshChange& c, const ChangeMaps&) {
    if (!c.added_vertices.empty()) added = c.added_vertices.front().id;
  };
  // the bare triangulation of the same points
  mesh::Delaunay bare;
  std::vector<mesh::Point> points;
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(INFINITY), hi = -lo;
  for (int v = 0; v < model.n_vertices(); ++v) {
    const Eigen::Vector3d x(model.rest_positions[3 * static_cast<std::size_t>(v)], model.rest_positions[3 * static_cast<std::size_t>(v) + 1],
                            model.rest_positions[3 * static_cast<std::size_t>(v) + 2]);
    lo = lo.cwiseMin(x);
    hi = hi.cwiseMax(x);
    points.push_back(mesh::to_point(x));
  }
  bare.insert(points.begin(), points.end());

  RefineTimings t;
  t.tets = model.n_tets();
  t.vertices = model.n_vertices();
  t.states = n_states;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> walk(0.0, step);
  const Eigen::Vector3d margin = 0.1 * (hi - lo);
  Eigen::Vector3d x = 0.5 * (lo + hi);
  mesh::Cell_handle hint = bare.finite_cells_begin();
  for (int i = 0; i < samples; ++i) {
    x = (x + Eigen::Vector3d(walk(rng), walk(rng), walk(rng))).cwiseMax(lo + margin).cwiseMin(hi - margin);
    const std::vector<Eigen::Vector3d> p = {x};
    added = kNoId;
    const auto a = Clock::now();
    const OperationStats s = multires.insert(p);
    const auto b = Clock::now();
    if (s.inserted != 1 || added == kNoId) continue;
    const std::vector<std::uint64_t> id = {added};
    const auto c = Clock::now();
    const OperationStats r = multires.remove(id);
    const auto d = Clock::now();
    // bare: the containing cell as hint (located outside the timing), then the two operations
    hint = bare.locate(mesh::to_point(x), hint);
    const auto e = Clock::now();
    const mesh::Vertex_handle v = bare.insert(mesh::to_point(x), hint);
    const auto f = Clock::now();
    const auto g = Clock::now();
    bare.remove(v);
    const auto h = Clock::now();
    hint = bare.finite_cells_begin();
    hint = bare.locate(mesh::to_point(x), hint);
    t.insert_us.push_back(us(a, b));
    t.remove_us.push_back(us(c, d));
    t.bare_insert_us.push_back(us(e, f));
    t.bare_remove_us.push_back(us(g, h));
    t.insert_mesh_us.push_back(s.mesh_microseconds);
    t.insert_model_us.push_back(s.model_microseconds);
    t.insert_locked_us.push_back(s.locked_microseconds);
    t.insert_longest_lock_us.push_back(s.longest_lock_microseconds);
    t.remove_mesh_us.push_back(r.mesh_microseconds);
    t.remove_model_us.push_back(r.model_microseconds);
    t.remove_locked_us.push_back(r.locked_microseconds);
    t.remove_longest_lock_us.push_back(r.longest_lock_microseconds);
  }
  return t;
}

}  // namespace viscera
