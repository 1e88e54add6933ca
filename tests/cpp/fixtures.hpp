// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Tiny meshes and mesh edits shared by the tests.

#include <cstdint>
#include <random>

#include "viscera/model.hpp"
#include "viscera/state.hpp"
#include "viscera/tet_mesh.hpp"

namespace viscera::test {

// every vertex of a mesh moved by a uniform random amount in [-amount, amount] per coordinate [m]
inline TetMesh jittered(TetMesh mesh, double amount, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> jitter(-amount, amount);
  for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
    for (int c = 0; c < 3; ++c) mesh.vertices(v, c) += jitter(rng);
  return mesh;
}

// the corner tet of edge a [m]: three axis edges of length a, three face diagonals of length a sqrt(2)
inline TetMesh corner_tet(double a) {
  TetMesh m;
  m.vertices.resize(4, 3);
  m.vertices << 0, 0, 0, a, 0, 0, 0, a, 0, 0, 0, a;
  m.tets.resize(1, 4);
  m.tets << 0, 1, 2, 3;
  return m;
}

// tet t split in four at its centroid: the new vertex is the last one
inline TetMesh split_at_centroid(const TetMesh& mesh, int t) {
  TetMesh out;
  const Eigen::Index nv = mesh.vertices.rows();
  out.vertices.resize(nv + 1, 3);
  out.vertices.topRows(nv) = mesh.vertices;
  out.vertices.row(nv).setZero();
  for (int a = 0; a < 4; ++a) out.vertices.row(nv) += mesh.vertices.row(mesh.tets(t, a)) / 4.0;
  out.tets.resize(mesh.tets.rows() + 3, 4);
  Eigen::Index row = 0;
  for (Eigen::Index k = 0; k < mesh.tets.rows(); ++k)
    if (k != t) out.tets.row(row++) = mesh.tets.row(k);
  for (int a = 0; a < 4; ++a) {
    out.tets.row(row) = mesh.tets.row(t);
    out.tets(row++, a) = static_cast<int>(nv);  // replacing a corner keeps the orientation
  }
  return out;
}

// the transfer that copies the first n vertices, with extra_rows rows left empty after them
inline VertexTransfer copy_all(int n, int extra_rows = 0) {
  VertexTransfer x;
  x.sources.setConstant(n + extra_rows, 4, -1);
  x.weights.setZero(n + extra_rows, 4);
  for (int v = 0; v < n; ++v) {
    x.sources(v, 0) = v;
    x.weights(v, 0) = 1.0;
  }
  return x;
}

// refines the model at the centroid of tet t (the new vertex interpolated from the tet's corners)
inline void insert_centroid(Model& model, State& state, int t) {
  const TetMesh mesh = rest_mesh(model);
  const int nv = static_cast<int>(mesh.vertices.rows());
  VertexTransfer x = copy_all(nv, 1);
  for (int a = 0; a < 4; ++a) {
    x.sources(nv, a) = mesh.tets(t, a);
    x.weights(nv, a) = 0.25;
  }
  change_mesh(model, state, split_at_centroid(mesh, t), x);
}

// the block: the 0.1 m cube of a mesh with its base (z = 0) fixed, default material
inline ModelOptions base_fixed(const TetMesh& mesh, ModelOptions o = {}) {
  for (Eigen::Index v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-12) o.fixed.push_back(static_cast<int>(v));
  return o;
}

}  // namespace viscera::test
