// SPDX-License-Identifier: GPL-3.0-or-later
// libFuzzer target: every entry point that takes a mesh, options or a transfer (make_model, the
// mesh functions, check_mesh, change_mesh, step, solve_static) on meshes made from the fuzzer's
// bytes. Errors the API documents (std::invalid_argument, DivergenceError) are fine; a crash, a
// sanitizer report, another exception or a broken invariant is a finding (abort).
//
// The meshes start from a valid body (two cubes of five tets each) that the input mutates: moved,
// non-finite or huge coordinates, indices out of range, swapped corners, repeated or extra tets,
// extra vertices; so that both the checks and the code behind them are reached.

#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <stdexcept>

#include "viscera/viscera.hpp"

namespace {

using namespace viscera;

[[noreturn]] void finding(const char* what, const std::exception* e = nullptr) {
  std::fprintf(stderr, "finding: %s%s%s\n", what, e ? ": " : "", e ? e->what() : "");
  std::abort();
}

// two unit cubes side by side, five tets each (the split alternating), positively oriented
TetMesh two_cubes() {
  TetMesh m;
  m.vertices.resize(12, 3);
  for (int x = 0; x < 3; ++x)
    for (int y = 0; y < 2; ++y)
      for (int z = 0; z < 2; ++z) m.vertices.row(x + 3 * (y + 2 * z)) << x, y, z;
  auto id = [](int x, int y, int z) { return x + 3 * (y + 2 * z); };
  static constexpr int kEven[5][4] = {{1, 2, 4, 7}, {0, 1, 2, 4}, {3, 1, 2, 7}, {5, 1, 4, 7}, {6, 2, 4, 7}};
  static constexpr int kOdd[5][4] = {{0, 3, 5, 6}, {1, 0, 3, 5}, {2, 0, 3, 6}, {4, 0, 5, 6}, {7, 3, 5, 6}};
  m.tets.resize(10, 4);
  for (int cube = 0; cube < 2; ++cube)
    for (int k = 0; k < 5; ++k) {
      const auto& split = cube == 0 ? kEven : kOdd;
      for (int a = 0; a < 4; ++a) {
        const int c = split[k][a];
        m.tets(5 * cube + k, a) = id(cube + (c & 1), (c >> 1) & 1, (c >> 2) & 1);
      }
      const auto r = m.tets.row(5 * cube + k);
      if (signed_volume(m.vertices.row(r[0]), m.vertices.row(r[1]), m.vertices.row(r[2]), m.vertices.row(r[3])) < 0)
        std::swap(m.tets(5 * cube + k, 2), m.tets(5 * cube + k, 3));
    }
  return m;
}

double coordinate(FuzzedDataProvider& in) {
  switch (in.ConsumeIntegralInRange(0, 7)) {
    case 0: return std::numeric_limits<double>::quiet_NaN();
    case 1: return std::numeric_limits<double>::infinity();
    case 2: return in.ConsumeFloatingPoint<double>();  // anything, huge ones included
    default: return in.ConsumeIntegralInRange(-4, 8) * 0.5;
  }
}

TetMesh mutate(TetMesh m, FuzzedDataProvider& in) {
  const int edits = in.ConsumeIntegralInRange(0, 6);
  for (int e = 0; e < edits && in.remaining_bytes() > 0; ++e) {
    const auto nv = static_cast<int>(m.vertices.rows()), nt = static_cast<int>(m.tets.rows());
    switch (in.ConsumeIntegralInRange(0, 6)) {
      case 0:  // move a vertex
        m.vertices(in.ConsumeIntegralInRange(0, nv - 1), in.ConsumeIntegralInRange(0, 2)) = coordinate(in);
        break;
      case 1:  // an index anywhere, out of range included
        if (nt > 0) m.tets(in.ConsumeIntegralInRange(0, nt - 1), in.ConsumeIntegralInRange(0, 3)) = in.ConsumeIntegralInRange(-2, nv + 2);
        break;
      case 2:  // swap two corners (inverts)
        if (nt > 0) std::swap(m.tets(in.ConsumeIntegralInRange(0, nt - 1), 0), m.tets(in.ConsumeIntegralInRange(0, nt - 1), 1));
        break;
      case 3: {  // repeat a tet
        if (nt == 0 || nt > 40) break;
        m.tets.conservativeResize(nt + 1, 4);
        m.tets.row(nt) = m.tets.row(in.ConsumeIntegralInRange(0, nt - 1));
        break;
      }
      case 4: {  // a new vertex and a tet on it
        if (nv > 40) break;
        m.vertices.conservativeResize(nv + 1, 3);
        for (int a = 0; a < 3; ++a) m.vertices(nv, a) = coordinate(in);
        m.tets.conservativeResize(nt + 1, 4);
        for (int a = 0; a < 3; ++a) m.tets(nt, a) = in.ConsumeIntegralInRange(0, nv - 1);
        m.tets(nt, 3) = nv;
        break;
      }
      case 5:  // drop the last tet
        if (nt > 1) m.tets.conservativeResize(nt - 1, 4);
        break;
      case 6:  // scale the whole body
        m.vertices *= std::ldexp(1.0, in.ConsumeIntegralInRange(-1100, 1100));
        break;
    }
  }
  return m;
}

ModelOptions options(FuzzedDataProvider& in, int nv) {
  ModelOptions o;
  o.stiffness = static_cast<StiffnessRule>(in.ConsumeIntegralInRange(0, 3));
  if (in.ConsumeBool()) o.material.poisson = in.ConsumeBool() ? 0.45 : in.ConsumeFloatingPoint<double>();
  o.damping = static_cast<DampingRule>(in.ConsumeIntegralInRange(0, 5));
  o.constant_stiffness = in.ConsumeBool() ? 100.0 : in.ConsumeFloatingPoint<double>();
  o.inverse_length_coefficient = in.ConsumeBool() ? 10.0 : in.ConsumeFloatingPoint<double>();
  o.constant_damping = in.ConsumeBool() ? 0.1 : in.ConsumeFloatingPoint<double>();
  if (in.ConsumeBool()) o.material.young = in.ConsumeFloatingPoint<double>();
  if (in.ConsumeBool()) o.material.density = in.ConsumeFloatingPoint<double>();
  const int fixed = in.ConsumeIntegralInRange(0, 4);
  for (int k = 0; k < fixed; ++k) o.fixed.push_back(in.ConsumeIntegralInRange(-1, nv));
  return o;
}

StepOptions step_options(FuzzedDataProvider& in) {
  StepOptions o;
  o.integrator = static_cast<Integrator>(in.ConsumeIntegralInRange(0, 2));
  if (in.ConsumeBool()) o.dt = in.ConsumeBool() ? std::ldexp(1.0, in.ConsumeIntegralInRange(-30, 4)) : in.ConsumeFloatingPoint<double>();
  o.max_cg_iterations = in.ConsumeIntegralInRange(0, 50);
  o.max_newton_iterations = in.ConsumeIntegralInRange(0, 4);
  if (in.ConsumeBool()) o.cg_tolerance = in.ConsumeFloatingPoint<double>();
  return o;
}

// the documented outcomes of a call: fine, or one of the errors the API names
template <class F>
bool attempt(F f) {
  try {
    f();
    return true;
  } catch (const std::invalid_argument&) {
  } catch (const DivergenceError&) {
  } catch (const std::exception& e) {
    finding("an undocumented exception", &e);
  }
  return false;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  const TetMesh mesh = mutate(two_cubes(), in);

  // the mesh functions check what they read
  attempt([&] { tet_volumes(mesh); });
  attempt([&] { unique_edges(mesh); });
  attempt([&] { boundary_faces(mesh); });
  attempt([&] { check_mesh(mesh); });
  attempt([&] {
    Faces faces(2, 3);
    for (int k = 0; k < 6; ++k) faces(k / 3, k % 3) = in.ConsumeIntegralInRange(-1, static_cast<int>(mesh.vertices.rows()));
    enclosed_volume(mesh.vertices, faces);
  });

  // a model, its state, steps, a static solve
  Model model;
  if (!attempt([&] { model = make_model(mesh, options(in, static_cast<int>(mesh.vertices.rows()))); })) return 0;
  try {
    validate(model);
  } catch (const std::exception& e) {
    finding("make_model accepted what validate(model) refuses", &e);
  }
  State state(model);
  for (int k = in.ConsumeIntegralInRange(0, 3); k > 0; --k) attempt([&] { step(model, state, step_options(in)); });
  if (in.ConsumeBool()) attempt([&] { solve_static(model, state); });

  // a mesh change to a mutated mesh, with a transfer from the bytes
  const TetMesh next = mutate(mesh, in);
  VertexTransfer transfer;
  transfer.sources.setConstant(next.vertices.rows(), 4, -1);
  transfer.weights.setZero(next.vertices.rows(), 4);
  for (Eigen::Index v = 0; v < next.vertices.rows(); ++v) {
    const bool copy = v < model.n_vertices() && in.ConsumeIntegralInRange(0, 3) > 0;
    transfer.sources(v, 0) = copy ? static_cast<int>(v) : in.ConsumeIntegralInRange(-1, model.n_vertices());
    transfer.weights(v, 0) = copy ? 1.0 : in.ConsumeBool() ? 1.0 : in.ConsumeFloatingPoint<double>();
  }
  const std::uint64_t before = model.topology_id;
  if (attempt([&] { change_mesh(model, state, next, transfer); })) {
    try {
      validate(model);
    } catch (const std::exception& e) {
      finding("change_mesh left a model that validate(model) refuses", &e);
    }
    if (state.topology_id != model.topology_id) finding("change_mesh left the state behind");
    attempt([&] { step(model, state, StepOptions{}); });
  } else if (model.topology_id != before || state.topology_id != before) {
    finding("a refused change_mesh changed the model or the state");
  }
  return 0;
}
