// SPDX-License-Identifier: GPL-3.0-or-later
// Renumbering a model's slots in a spatially coherent order (see renumber in change.hpp).

#include <algorithm>
#include <array>
#include <cstdint>
#include <mutex>
#include <numeric>
#include <stdexcept>

#include "parameters.hpp"
#include "stepping.hpp"
#include "tet_fit.hpp"
#include "viscera/change.hpp"

namespace viscera {

namespace {

// the 21 low bits of x spread to every third bit
std::uint64_t spread(std::uint64_t x) {
  x &= 0x1fffff;
  x = (x | x << 32) & 0x1f00000000ffffULL;
  x = (x | x << 16) & 0x1f0000ff0000ffULL;
  x = (x | x << 8) & 0x100f00f00f00f00fULL;
  x = (x | x << 4) & 0x10c30c30c30c30c3ULL;
  x = (x | x << 2) & 0x1249249249249249ULL;
  return x;
}

// rows of `width` values reordered: row k of the result is row order[k] of v
template <class T>
void permute(Buffer<T>& buffer, const std::vector<int>& order, std::size_t width) {
  std::vector<T>& v = buffer.edit();
  if (v.empty()) return;
  std::vector<T> out(v.size());
  for (std::size_t k = 0; k < order.size(); ++k)
    for (std::size_t c = 0; c < width; ++c) out[width * k + c] = v[width * static_cast<std::size_t>(order[k]) + c];
  v.swap(out);
}

// the order (new slot -> old slot) that sorts by key, ties by old slot; and its inverse
template <class Key>
std::vector<int> sorted_order(int n, Key key, std::vector<int>& inverse) {
  std::vector<int> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return key(a) < key(b); });
  inverse.assign(static_cast<std::size_t>(n), 0);
  for (int k = 0; k < n; ++k) inverse[static_cast<std::size_t>(order[static_cast<std::size_t>(k)])] = k;
  return order;
}

SlotChanges moves(const std::vector<int>& inverse) {
  SlotChanges s;
  for (std::size_t i = 0; i < inverse.size(); ++i)
    if (inverse[i] != static_cast<int>(i)) s.moved.emplace_back(static_cast<int>(i), inverse[i]);
  return s;
}

}  // namespace

ChangeMaps renumber(Model& model, std::span<State* const> states) {
  std::lock_guard model_guard(model.lock);
  std::vector<State*> unique;  // each state once (one given twice is renumbered once)
  for (State* s : states) {
    if (s == nullptr) throw std::invalid_argument("renumber: a state is null");
    if (std::find(unique.begin(), unique.end(), s) == unique.end()) unique.push_back(s);
  }
  const auto state_guards = detail::lock_states_ahead(unique);
  for (const State* s : unique)
    if (!detail::sized_for(model, *s)) throw std::invalid_argument("renumber: a state was sized for another model or topology (reset it first)");
  const auto u = [](int i) { return static_cast<std::size_t>(i); };
  const int nv = model.n_vertices(), nt = model.n_tets(), ns = model.n_springs();

  // vertices by the Morton code of their rest position in the bounding box
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(INFINITY), hi = -lo;
  for (int v = 0; v < nv; ++v)
    for (int c = 0; c < 3; ++c) {
      lo[c] = std::min(lo[c], model.rest_positions[3 * u(v) + u(c)]);
      hi[c] = std::max(hi[c], model.rest_positions[3 * u(v) + u(c)]);
    }
  const double extent = (hi - lo).maxCoeff(), scale = extent > 0.0 ? 2097151.0 / extent : 0.0;
  std::vector<std::uint64_t> code(u(nv));
  for (int v = 0; v < nv; ++v) {
    std::uint64_t m = 0;
    for (int c = 0; c < 3; ++c)
      m |= spread(static_cast<std::uint64_t>((model.rest_positions[3 * u(v) + u(c)] - lo[c]) * scale)) << c;
    code[u(v)] = m;
  }
  std::vector<int> vertex_new, tet_new, spring_new;
  const std::vector<int> vertex_order = sorted_order(nv, [&](int v) { return code[u(v)]; }, vertex_new);
  // tets and springs by their first vertex in the new order (then the other corners, for a fixed order)
  for (int& k : model.tets.edit()) k = vertex_new[u(k)];
  const std::vector<int> tet_order = sorted_order(nt, [&](int t) {
    std::array<int, 4> k{};
    for (int a = 0; a < 4; ++a) k[u(a)] = model.tets[4 * u(t) + u(a)];
    std::sort(k.begin(), k.end());
    return k;
  }, tet_new);
  std::vector<int>& springs = model.springs.edit();
  for (int s = 0; s < ns; ++s) {
    int& i = springs[2 * u(s)];
    int& j = springs[2 * u(s) + 1];
    i = vertex_new[u(i)], j = vertex_new[u(j)];
    if (i > j) std::swap(i, j);
  }
  const std::vector<int> spring_order =
      sorted_order(ns, [&](int s) { return std::pair(model.springs[2 * u(s)], model.springs[2 * u(s) + 1]); }, spring_new);

  permute(model.rest_positions, vertex_order, 3);
  permute(model.masses, vertex_order, 1);
  permute(model.inverse_masses, vertex_order, 1);
  permute(model.fixed, vertex_order, 1);
  permute(model.vertex_ids, vertex_order, 1);
  permute(model.tets, tet_order, 4);
  permute(model.tet_volumes, tet_order, 1);
  permute(model.tet_ids, tet_order, 1);
  permute(model.tet_edge_stiffness, tet_order, 6);
  permute(model.feature_stiffness, tet_order, detail::kFeatureSprings);
  permute(model.feature_lengths, tet_order, detail::kFeatureSprings);
  permute(model.fibre_stiffness, tet_order, detail::kFibres);
  permute(model.rest_frames, tet_order, 9);
  permute(model.fit_residuals, tet_order, 1);
  permute(model.springs, spring_order, 2);
  permute(model.spring_ids, spring_order, 1);
  permute(model.rest_lengths, spring_order, 1);
  permute(model.stiffness, spring_order, 1);
  permute(model.damping, spring_order, 1);
  if (model.incidence.built) detail::build_incidence(model);  // (the same rows and weights, in the new slots)
  model.topology_id = TopologyId::next();
  for (State* s : unique) {
    permute(s->positions, vertex_order, 3);
    permute(s->velocities, vertex_order, 3);
    permute(s->external_forces, vertex_order, 3);
    s->topology_id = model.topology_id;  // (the workspace is scratch of the same sizes)
  }
  return {moves(vertex_new), moves(tet_new), moves(spring_new), {}, {}, {}};
}

}  // namespace viscera
