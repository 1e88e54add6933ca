// SPDX-License-Identifier: GPL-3.0-or-later
// libFuzzer target: online multiresolution (Multiresolution, LiveMesh, apply_change) driven by the
// fuzzer's bytes. A small block (box2 in the bcc or five layout, or a box3 with a corner notched out,
// so that the domain is concave) under a rule from the bytes (eq. 2 or isotropic_fit, a Poisson ratio
// of 1/4 or 0.45, paloc or kelvin_voigt damping, either transfer) with two states, then a sequence of
// operations: points inserted (on the lattice, so cospherical; on and near the boundary; outside; far
// away; NaN and infinite), vertices removed (inserted ones, reference ones, unknown ids, one under an
// external force), refinement of a region, by quality and by a sizing field, with small budgets, and
// steps of the states in between. Errors the API documents (std::invalid_argument) and refusals are
// fine; a crash, a sanitizer report, another exception or a broken invariant (the live mesh's and
// the model's full checks, the domain's volume and mass, the states' sizes) is a finding (abort).

#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <memory>
#include <stdexcept>
#include <vector>

#include "viscera/multires.hpp"
#include "viscera/viscera.hpp"

namespace {

using namespace viscera;

[[noreturn]] void finding(const char* what, const std::exception* e = nullptr) {
  std::fprintf(stderr, "finding: %s%s%s\n", what, e ? ": " : "", e ? e->what() : "");
  std::abort();
}

template <class F>
void attempt(F f) {
  try {
    f();
  } catch (const std::invalid_argument&) {
  } catch (const DivergenceError&) {
  } catch (const std::exception& e) {
    finding("an undocumented exception", &e);
  }
}

constexpr double kSide = 0.1;  // [m]

// box3 without the tets of its corner cube x, y, z > 2/3 side: a concave domain
TetMesh notched() {
  const TetMesh mesh = box(3, kSide);
  std::vector<int> kept;
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t) {
    Eigen::RowVector3d c = Eigen::RowVector3d::Zero();
    for (int a = 0; a < 4; ++a) c += mesh.vertices.row(mesh.tets(t, a)) / 4.0;
    if (!(c.array() > 2.0 * kSide / 3.0).all()) kept.push_back(static_cast<int>(t));
  }
  std::vector<int> index(static_cast<std::size_t>(mesh.vertices.rows()), -1);
  std::vector<Eigen::RowVector3d> vertices;
  TetMesh out;
  out.tets.resize(static_cast<Eigen::Index>(kept.size()), 4);
  for (std::size_t k = 0; k < kept.size(); ++k)
    for (int a = 0; a < 4; ++a) {
      int& i = index[static_cast<std::size_t>(mesh.tets(kept[k], a))];
      if (i < 0) {
        i = static_cast<int>(vertices.size());
        vertices.push_back(mesh.vertices.row(mesh.tets(kept[k], a)));
      }
      out.tets(static_cast<Eigen::Index>(k), a) = i;
    }
  out.vertices.resize(static_cast<Eigen::Index>(vertices.size()), 3);
  for (std::size_t v = 0; v < vertices.size(); ++v) out.vertices.row(static_cast<Eigen::Index>(v)) = vertices[v];
  return out;
}

const TetMesh& start_mesh(int which) {
  static const TetMesh meshes[3] = {box(2, kSide, BoxLayout::bcc), box(2, kSide, BoxLayout::five), notched()};
  return meshes[which];
}

double coordinate(FuzzedDataProvider& in) {
  switch (in.ConsumeIntegralInRange(0, 9)) {
    case 0: return std::numeric_limits<double>::quiet_NaN();
    case 1: return std::numeric_limits<double>::infinity();
    case 2: return in.ConsumeFloatingPoint<double>();                         // anything
    case 3: return in.ConsumeBool() ? 0.0 : kSide;                            // on a face
    case 4: return (in.ConsumeBool() ? 1e-6 : kSide - 1e-6) * (1.0 + 1e-9 * in.ConsumeIntegral<std::uint8_t>());  // near one
    case 5: return kSide * in.ConsumeProbability<double>();                   // inside the box
    default: return kSide / 24.0 * in.ConsumeIntegralInRange(-2, 26);         // on a lattice: cospherical groups
  }
}

Eigen::Vector3d point(FuzzedDataProvider& in) { return {coordinate(in), coordinate(in), coordinate(in)}; }

Budget budget(FuzzedDataProvider& in) {
  Budget b;
  b.max_operations = in.ConsumeIntegralInRange<long>(0, 40);
  if (in.ConsumeBool()) b.max_microseconds = in.ConsumeFloatingPoint<double>();
  return b;
}

double total(const Buffer<double>& b) {
  double s = 0.0;
  for (const double x : b) s += x;
  return s;
}

void check(const Multiresolution& multires, const Model& model, const std::vector<std::unique_ptr<State>>& states,
           double volume, double density) {
  try {
    multires.validate();
    validate(model);
  } catch (const std::exception& e) {
    finding("an invariant broke", &e);
  }
  const double v = total(model.tet_volumes), m = total(model.masses);
  if (!(std::abs(v - volume) <= 1e-9 * volume)) finding("the domain's volume changed");
  if (!(std::abs(m - density * volume) <= 1e-9 * density * volume)) finding("the total mass is not D x volume");
  for (const auto& s : states)
    if (s->topology_id != model.topology_id || s->positions.size() != 3 * static_cast<std::size_t>(model.n_vertices()))
      finding("a state was not carried through a change");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  const TetMesh& mesh = start_mesh(in.ConsumeIntegralInRange(0, 2));
  ModelOptions o;
  o.stiffness = in.ConsumeBool() ? StiffnessRule::isotropic_fit : StiffnessRule::van_gelder;
  o.damping = in.ConsumeBool() ? DampingRule::kelvin_voigt : DampingRule::paloc;
  o.material.poisson = in.ConsumeBool() ? 0.45 : 0.25;
  for (int v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-9) o.fixed.push_back(v);
  Model model = make_model(mesh, o);
  std::vector<std::unique_ptr<State>> states;
  states.push_back(std::make_unique<State>(model));
  states.push_back(std::make_unique<State>(model));
  LiveMeshOptions mesh_options;
  if (in.ConsumeBool()) mesh_options.min_edge_length = kSide * in.ConsumeProbability<double>() / 8.0;
  mesh_options.max_split_depth = in.ConsumeIntegralInRange(0, 6);
  TransferOptions transfer;
  transfer.transfer = in.ConsumeBool() ? Transfer::relax : Transfer::interpolate;
  transfer.relax_sweeps = in.ConsumeIntegralInRange(0, 8);
  transfer.batch_sweeps = in.ConsumeIntegralInRange(0, 32);
  std::unique_ptr<Multiresolution> live;
  attempt([&] { live = std::make_unique<Multiresolution>(model, std::vector<State*>{states[0].get(), states[1].get()}, mesh_options, transfer); });
  if (!live) return 0;
  const double volume = total(model.tet_volumes), density = o.material.density;
  check(*live, model, states, volume, density);

  const StepOptions step_options;  // at the automatic (stable) step
  for (int op = 0; op < 24 && in.remaining_bytes() > 0; ++op) {
    switch (in.ConsumeIntegralInRange(0, 8)) {
      case 0:
      case 1: {  // insert points
        std::vector<Eigen::Vector3d> points;
        for (int k = in.ConsumeIntegralInRange(1, 4); k > 0; --k) points.push_back(point(in));
        const auto mode = in.ConsumeBool() ? LiveMesh::Mode::refinement : LiveMesh::Mode::point;
        attempt([&] { live->insert(points, budget(in), mode); });
        break;
      }
      case 2: {  // remove vertices: inserted ones, any id (reference, unknown)
        std::vector<std::uint64_t> ids;
        const std::vector<std::uint64_t> candidates = live->mesh().non_reference_vertices();
        for (int k = in.ConsumeIntegralInRange(1, 4); k > 0; --k) {
          if (!candidates.empty() && in.ConsumeBool())
            ids.push_back(candidates[in.ConsumeIntegralInRange<std::size_t>(0, candidates.size() - 1)]);
          else
            ids.push_back(in.ConsumeIntegralInRange<std::uint64_t>(0, model.next_vertex_id + 2));
        }
        attempt([&] { live->remove(ids, budget(in)); });
        break;
      }
      case 3:  // refine a region
        attempt([&] {
          live->refine_region(point(in), kSide * in.ConsumeProbability<double>(), kSide * in.ConsumeProbability<double>(), budget(in));
        });
        break;
      case 4: {  // quality
        QualityOptions q;
        q.radius_edge_bound = in.ConsumeBool() ? 2.0 : in.ConsumeFloatingPoint<double>();
        q.min_edge_fraction = in.ConsumeProbability<double>();
        attempt([&] { live->refine_quality(q, budget(in)); });
        break;
      }
      case 5: {  // a sizing field: refine and coarsen
        SizingField field;
        field.h_min = kSide * in.ConsumeProbability<double>() / 2.0;
        field.slope = in.ConsumeBool() ? 0.5 : in.ConsumeFloatingPoint<double>();
        field.points.push_back(point(in));
        AdaptOptions a;
        a.hysteresis = in.ConsumeBool() ? 0.5 : in.ConsumeFloatingPoint<double>();
        a.refine = in.ConsumeBool();
        a.coarsen = in.ConsumeBool();
        attempt([&] { live->adapt(field, a, budget(in)); });
        break;
      }
      case 6: {  // steps of both states
        const int n = in.ConsumeIntegralInRange(1, 3);
        for (auto& s : states)
          for (int k = 0; k < n; ++k) attempt([&] { step(model, *s, step_options); });
        break;
      }
      case 7: {  // an external force on a vertex (its removal is then refused)
        if (model.n_vertices() == 0) break;
        const auto v = static_cast<std::size_t>(in.ConsumeIntegralInRange(0, model.n_vertices() - 1));
        std::vector<double>& f = states[in.ConsumeIntegralInRange(0, 1)]->external_forces.edit();
        f[3 * v + 2] = in.ConsumeBool() ? 0.0 : -1e-3;
        break;
      }
      case 8: {  // room for a larger mesh (or a bad size: refused)
        const long vertices = in.ConsumeIntegralInRange<long>(-2, 4L * model.n_vertices());
        const long tets = in.ConsumeIntegralInRange<long>(-2, 8L * model.n_tets());
        attempt([&] { live->reserve(vertices, tets); });
        break;
      }
    }
    if (op % 4 == 3) check(*live, model, states, volume, density);  // (the full checks cost more than the operations)
  }
  check(*live, model, states, volume, density);
  return 0;
}
