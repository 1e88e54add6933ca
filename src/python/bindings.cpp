// SPDX-License-Identifier: GPL-3.0-or-later
// Thin, mechanical Python bindings of the viscera core (module viscera._viscera).
//
// Arrays of the model and the state come out as zero-copy numpy arrays that keep their memory
// alive; python/viscera/__init__.py wraps them so that a view used after a topology change raises.

#include <memory>
#include <string>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "viscera/viscera.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace viscera;

namespace {

// a numpy array over a Buffer, owning a handle that keeps the buffer's memory alive
template <class T>
nb::object view(const Buffer<T>& buffer, std::size_t columns, bool writable) {
  auto* keep = new std::shared_ptr<const void>(buffer.keep_alive());
  nb::capsule owner(keep, [](void* p) noexcept { delete static_cast<std::shared_ptr<const void>*>(p); });
  const std::size_t rows = columns ? buffer.size() / columns : buffer.size();
  const std::size_t shape[2] = {rows, columns};
  const std::size_t ndim = columns ? 2 : 1;
  auto* data = const_cast<T*>(buffer.data());
  if (writable) return nb::cast(nb::ndarray<nb::numpy, T>(data, ndim, shape, owner));
  return nb::cast(nb::ndarray<nb::numpy, const T>(data, ndim, shape, owner));
}

// a numpy array taking over a vector
template <class T>
nb::object adopt(std::vector<T>&& values, std::initializer_list<std::size_t> shape) {
  auto* heap = new std::vector<T>(std::move(values));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::cast(nb::ndarray<nb::numpy, T>(heap->data(), shape, owner));
}

std::optional<double> dt_from_object(const nb::handle& dt) {
  if (dt.is_none()) return std::nullopt;
  if (nb::isinstance<nb::str>(dt)) {
    const std::string s = nb::cast<std::string>(dt);
    if (s == "auto") return std::nullopt;
    throw std::invalid_argument("dt must be a number of seconds or 'auto', got '" + s + "'");
  }
  double value = 0.0;
  if (!nb::try_cast(dt, value)) throw std::invalid_argument("dt must be a number of seconds or 'auto'");
  return value;
}

}  // namespace

NB_MODULE(_viscera, m) {
  // the package adds Python properties to Model and State (the views); the interpreter then tears
  // down the module before some of its functions, which nanobind would report as leaks at exit
  nb::set_leak_warnings(false);
  m.doc() = "viscera core: volumetric mass-spring tissue with parameters from rest geometry (SI units)";

  // meshes
  nb::class_<TetMesh>(m, "TetMesh", "A tetrahedral mesh at rest: vertices (#V, 3) [m], tets (#T, 4) vertex indices.")
      .def(nb::init<>())
      .def(
          "__init__",
          [](TetMesh* self, const Vertices& vertices, const Tets& tets) { new (self) TetMesh{vertices, tets}; },
          "vertices"_a, "tets"_a, "Copies (#V, 3) coordinates [m] and (#T, 4) vertex indices (positively oriented).")
      .def_rw("vertices", &TetMesh::vertices, "(#V, 3) vertex coordinates [m] (a copy)")
      .def_rw("tets", &TetMesh::tets, "(#T, 4) vertex indices, positively oriented (a copy)")
      .def_prop_ro("n_vertices", [](const TetMesh& t) { return t.vertices.rows(); })
      .def_prop_ro("n_tets", [](const TetMesh& t) { return t.tets.rows(); })
      .def("validate", [](const TetMesh& t) { validate(t); },
           "Raises ValueError naming the first bad element: non-finite coordinate, index out of range, "
           "repeated vertex, or a tet of zero or negative volume.")
      .def("tet_volumes", [](const TetMesh& t) { return Eigen::VectorXd(tet_volumes(t)); },
           "(#T,) signed tet volumes [m^3].")
      .def("volume", [](const TetMesh& t) { return tet_volumes(t).sum(); }, "Total volume [m^3] (sum over tets).")
      .def("edges", [](const TetMesh& t) { return unique_edges(t); }, "(#S, 2) unique edges, i < j.")
      .def("boundary_faces", [](const TetMesh& t) { return boundary_faces(t); },
           "(#F, 3) triangles used by one tet, outward oriented; ValueError if the mesh is not manifold.")
      .def("__repr__", [](const TetMesh& t) {
        return "TetMesh(" + std::to_string(t.vertices.rows()) + " vertices, " + std::to_string(t.tets.rows()) + " tets)";
      });
  m.def("enclosed_volume", &enclosed_volume, "vertices"_a, "faces"_a,
        "Volume [m^3] enclosed by closed outward triangles (divergence theorem).");
  m.def(
      "box", [](int n, double side, const std::string& layout) { return box(n, side, box_layout_from_name(layout)); },
      "n"_a, "side"_a = 0.1, "layout"_a = "bcc",
      "The cube [0, side]^3 [m] of n^3 cubes; layout 'bcc' (cube corners and centres, Delaunay) or 'five' "
      "(5 tets a cube, alternating).");
  m.def("combined", &combined, "n"_a, "side"_a = 0.1,
        "The cube [0, side]^3 [m], half x < side/2 at resolution n, half x > side/2 at 2n, conforming.");

  // model
  nb::class_<Material>(m, "Material", "Tissue material: density D [kg/m^3] and Young's modulus E [Pa].")
      .def(
          "__init__", [](Material* self, double density, double young) { new (self) Material{density, young}; },
          "density"_a = 1000.0, "young"_a = 3.0e4)
      .def_rw("density", &Material::density, "D [kg/m^3]")
      .def_rw("young", &Material::young, "E [Pa]")
      .def("__repr__", [](const Material& x) {
        return "Material(density=" + std::to_string(x.density) + ", young=" + std::to_string(x.young) + ")";
      });

  nb::class_<ModelOptions>(m, "ModelOptions", "Material, parameter rules (by name), their scales, gravity, fixed vertices.")
      .def(nb::init<>())
      .def(nb::init<const ModelOptions&>(), "other"_a, "A copy.")
      .def_rw("material", &ModelOptions::material)
      .def_prop_rw(
          "stiffness", [](const ModelOptions& o) { return std::string(name(o.stiffness)); },
          [](ModelOptions& o, const std::string& s) { o.stiffness = stiffness_rule_from_name(s); },
          "stiffness rule: 'constant', 'inverse_length' or 'van_gelder' (eq. 2)")
      .def_prop_rw(
          "damping", [](const ModelOptions& o) { return std::string(name(o.damping)); },
          [](ModelOptions& o, const std::string& s) { o.damping = damping_rule_from_name(s); },
          "damping rule: 'none', 'constant', 'critical', 'paloc' (eq. 3 with l_ref), 'paloc_literal', 'kelvin_voigt'")
      .def_rw("constant_stiffness", &ModelOptions::constant_stiffness, "k of the constant rule [N/m]")
      .def_rw("inverse_length_coefficient", &ModelOptions::inverse_length_coefficient, "a of k = a / l [N]")
      .def_rw("constant_damping", &ModelOptions::constant_damping, "c of the constant rule [N s/m]")
      .def_rw("reference_length", &ModelOptions::reference_length, "l_ref of the paloc rule [m]")
      .def_rw("retardation_time", &ModelOptions::retardation_time, "beta of the kelvin_voigt rule [s]")
      .def_rw("gravity", &ModelOptions::gravity, "gravity [m/s^2], a 3-vector")
      .def_rw("fixed", &ModelOptions::fixed, "indices of the vertices held at rest");

  nb::class_<Scales>(m, "Scales", "Scales of the constant and inverse_length rules from a reference mesh.")
      .def_ro("constant_stiffness", &Scales::constant_stiffness, "[N/m]")
      .def_ro("inverse_length_coefficient", &Scales::inverse_length_coefficient, "[N]")
      .def_ro("constant_damping", &Scales::constant_damping, "[N s/m]");
  m.def("reference_scales", &reference_scales, "reference"_a, "options"_a,
        "Mean eq. 2 stiffness, the a whose mean a/l equals it, and the mean paloc damping on a reference mesh.");

  nb::class_<Model>(m, "Model", "Topology and parameters of a mass-spring body (constant during a step).")
      .def("__init__", [](Model* self, const TetMesh& mesh, const ModelOptions& o) { new (self) Model(make_model(mesh, o)); },
           "mesh"_a, "options"_a)
      .def_ro("options", &Model::options)
      .def_ro("topology_version", &Model::topology_version)
      .def_ro("dt_undamped", &Model::dt_undamped, "stable explicit step without damping [s]")
      .def_ro("dt_damped", &Model::dt_damped, "stable symplectic Euler step with damping [s]")
      .def_prop_ro("n_vertices", &Model::n_vertices)
      .def_prop_ro("n_tets", &Model::n_tets)
      .def_prop_ro("n_springs", &Model::n_springs)
      .def("rest_mesh", &Model::rest_mesh, "The current rest mesh (a copy).")
      .def("validate", [](const Model& x) { validate(x); },
           "Raises if sizes, ids or parameters are inconsistent with a fresh recomputation.")
      .def("_view", [](const Model& x, const std::string& what) -> nb::object {
        if (what == "rest_positions") return view(x.rest_positions, 3, false);
        if (what == "masses") return view(x.masses, 0, false);
        if (what == "inverse_masses") return view(x.inverse_masses, 0, false);
        if (what == "fixed") return view(x.fixed, 0, false);
        if (what == "vertex_ids") return view(x.vertex_ids, 0, false);
        if (what == "tets") return view(x.tets, 4, false);
        if (what == "tet_volumes") return view(x.tet_volumes, 0, false);
        if (what == "springs") return view(x.springs, 2, false);
        if (what == "rest_lengths") return view(x.rest_lengths, 0, false);
        if (what == "stiffness") return view(x.stiffness, 0, false);
        if (what == "damping") return view(x.damping, 0, false);
        throw std::invalid_argument("no model array '" + what + "'");
      });
  m.def("make_model", &make_model, "mesh"_a, "options"_a, "Builds the model of a mesh (ValueError on bad input).");

  // state
  nb::class_<State>(m, "State", "Positions, velocities, external forces [N] and time [s] of a model's body.")
      .def(nb::init<const Model&>(), "model"_a, "The body at rest.")
      .def_rw("time", &State::time, "[s]")
      .def_ro("topology_version", &State::topology_version)
      .def_prop_ro("n_vertices", &State::n_vertices)
      .def("_view", [](const State& s, const std::string& what) -> nb::object {
        if (what == "positions") return view(s.positions, 3, true);
        if (what == "velocities") return view(s.velocities, 3, true);
        if (what == "external_forces") return view(s.external_forces, 3, true);
        throw std::invalid_argument("no state array '" + what + "'");
      });
  m.def("reset", &reset, "model"_a, "state"_a, "Puts the state back at rest.");
  m.def(
      "change_mesh",
      [](Model& model, State& state, const TetMesh& mesh, const Eigen::Matrix<int, -1, 4, Eigen::RowMajor>& sources,
         const Eigen::Matrix<double, -1, 4, Eigen::RowMajor>& weights) {
        change_mesh(model, state, mesh, VertexTransfer{sources, weights});
      },
      "model"_a, "state"_a, "mesh"_a, "sources"_a, "weights"_a,
      "Replaces the mesh; new vertex v takes sum_a weights[v, a] * old[sources[v, a]] (sources < 0 unused). "
      "Every earlier array view of the model and state becomes stale.");

  // stepping
  nb::class_<StepOptions>(m, "StepOptions", "Integrator (by name), time step dt [s] or 'auto', solver limits.")
      .def(
          "__init__",
          [](StepOptions* self, const std::string& integrator, nb::handle dt, int max_newton_iterations,
             double newton_tolerance, int max_cg_iterations, double cg_tolerance) {
            new (self) StepOptions{integrator_from_name(integrator), dt_from_object(dt), max_newton_iterations,
                                   newton_tolerance, max_cg_iterations, cg_tolerance};
          },
          "integrator"_a = "symplectic_euler", "dt"_a = "auto", "max_newton_iterations"_a = 8,
          "newton_tolerance"_a = 1e-8, "max_cg_iterations"_a = 500, "cg_tolerance"_a = 1e-10)
      .def_prop_rw(
          "integrator", [](const StepOptions& o) { return std::string(name(o.integrator)); },
          [](StepOptions& o, const std::string& s) { o.integrator = integrator_from_name(s); },
          "'symplectic_euler', 'implicit_euler' or 'implicit_damping'")
      .def_prop_rw(
          "dt", [](const StepOptions& o) -> nb::object { return o.dt ? nb::cast(*o.dt) : nb::cast("auto"); },
          [](StepOptions& o, nb::handle dt) { o.dt = dt_from_object(dt); }, "time step [s] or 'auto'")
      .def_rw("max_newton_iterations", &StepOptions::max_newton_iterations)
      .def_rw("newton_tolerance", &StepOptions::newton_tolerance)
      .def_rw("max_cg_iterations", &StepOptions::max_cg_iterations)
      .def_rw("cg_tolerance", &StepOptions::cg_tolerance);
  nb::class_<StepInfo>(m, "StepInfo")
      .def_ro("dt", &StepInfo::dt, "[s]")
      .def_ro("newton_iterations", &StepInfo::newton_iterations)
      .def_ro("cg_iterations", &StepInfo::cg_iterations);
  m.def(
      "step",
      [](const Model& model, State& state, const StepOptions& options, int n) {
        if (n < 1) throw std::invalid_argument("n must be at least 1, got " + std::to_string(n));
        StepInfo info;
        for (int i = 0; i < n; ++i) info = step(model, state, options);
        return info;
      },
      "model"_a, "state"_a, "options"_a, "n"_a = 1, nb::call_guard<nb::gil_scoped_release>(),
      "Advances the state by n steps (the GIL is released); returns the last step's StepInfo.");
  m.def(
      "stable_dt", [](const Model& model, const std::string& integrator) { return stable_dt(model, integrator_from_name(integrator)); },
      "model"_a, "integrator"_a = "symplectic_euler", "The automatic time step [s] of an integrator.");

  nb::class_<Energy>(m, "Energy", "Energies [J].")
      .def_ro("kinetic", &Energy::kinetic)
      .def_ro("elastic", &Energy::elastic)
      .def_ro("gravitational", &Energy::gravitational)
      .def_prop_ro("total", &Energy::total);
  m.def("energy", &energy, "model"_a, "state"_a, "Kinetic, elastic and gravitational energy [J].");

  nb::class_<StaticOptions>(m, "StaticOptions")
      .def(nb::init<>())
      .def_rw("max_iterations", &StaticOptions::max_iterations)
      .def_rw("tolerance", &StaticOptions::tolerance, "largest free force relative to the largest vertex weight")
      .def_rw("max_cg_iterations", &StaticOptions::max_cg_iterations)
      .def_rw("cg_tolerance", &StaticOptions::cg_tolerance);
  nb::class_<StaticInfo>(m, "StaticInfo")
      .def_ro("iterations", &StaticInfo::iterations)
      .def_ro("residual", &StaticInfo::residual, "largest free-vertex force [N]")
      .def_ro("converged", &StaticInfo::converged);
  m.def("solve_static", &solve_static, "model"_a, "state"_a, "options"_a = StaticOptions{},
        nb::call_guard<nb::gil_scoped_release>(), "Moves the state to its static equilibrium (velocities zero).");

  m.def(
      "simulate",
      [](const Model& model, State& state, const StepOptions& options, double duration, const std::vector<int>& probes,
         double sample_interval) {
        Trajectory t;
        {
          nb::gil_scoped_release release;
          t = simulate(model, state, options, duration, probes, sample_interval);
        }
        const std::size_t k = t.times.size();
        return nb::make_tuple(adopt(std::move(t.times), {k}), adopt(std::move(t.positions), {k, probes.size(), 3}));
      },
      "model"_a, "state"_a, "options"_a, "duration"_a, "probes"_a, "sample_interval"_a,
      "Steps for duration [s]; returns times (#K,) [s] and probe positions (#K, #P, 3) [m].");
}
