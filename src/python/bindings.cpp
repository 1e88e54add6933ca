// SPDX-License-Identifier: GPL-3.0-or-later
// Thin, mechanical Python bindings of the viscera core (module viscera._viscera).
//
// Three rules keep them safe:
// - arrays cross the boundary checked: index arrays must be integers within int32 and of the right
//   shape (never truncated or wrapped), coordinates real numbers (to_indices, to_reals);
// - a thread never waits for an engine lock while holding the GIL, and never takes the GIL while
//   waiting for one: every call that locks a model or a state releases the GIL first (and takes it
//   back only between steps, or from the interrupt callback, which holds no lock it waits for);
// - arrays of a model and a state come out as _ArrayView objects: they keep the memory they show
//   alive, export it through the buffer protocol, and raise StaleViewError on every access once the
//   owner's topology changed (python/viscera/__init__.py wraps them as numpy-like View objects).

#include <chrono>
#include <csignal>
#include <cstring>
#include <limits>
#include <memory>
#include <mutex>
#include <shared_mutex>
#include <string>
#include <string_view>
#include <cstdlib>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "bind_surface.hpp"
#include "convert.hpp"
#include "interrupt.hpp"
#include "viscera/viscera.hpp"
#include "bind_multires.hpp"
#include "bind_collide.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace viscera;
using namespace viscera::python;

namespace {

using IndexRows4 = Eigen::Matrix<int, Eigen::Dynamic, 4, Eigen::RowMajor>;
using RealRows4 = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;

std::vector<int> to_index_list(nb::handle obj, const std::string& what) {
  const auto v = to_indices<0>(obj, what);
  return std::vector<int>(v.data(), v.data() + v.size());
}

TetMesh to_mesh(nb::handle vertices, nb::handle tets) {
  return TetMesh{to_reals<3>(vertices, "vertices"), to_indices<4>(tets, "tets")};
}

// -- locked access from Python (the GIL released while waiting)

template <class F>
auto with_model(const Model& model, F f) {
  python::ReleaseGil release;
  std::shared_lock guard(model.lock);
  return f();
}

template <class F>
auto with_state(const State& state, F f) {
  python::ReleaseGil release;
  std::lock_guard guard(state.lock);
  return f();
}

// -- array views

struct StaleView : std::runtime_error {
  using std::runtime_error::runtime_error;
};
PyObject* stale_view_type = nullptr;
PyObject* divergence_type = nullptr;

// a view of one array of a model or a state (see the file's comment)
struct ArrayView {
  nb::object owner;                   // the Model or State: keeps it (and its topology id) alive
  const Model* model = nullptr;       // the owner, one of the two (for its lock)
  const State* state = nullptr;
  const TopologyId* id = nullptr;     // the owner's topology id
  std::uint64_t taken_at = 0;         // its value when the view was taken
  std::shared_ptr<const void> keep;   // the storage
  const char* base = nullptr;         // its first byte
  std::size_t bytes = 0;              // its size
  char* data = nullptr;               // the view's first element (inside the storage)
  std::vector<Py_ssize_t> shape, strides;  // strides in bytes
  Py_ssize_t itemsize = 0;
  const char* format = "";
  bool writable = false;
  std::string what;

  bool stale() const { return id->get() != taken_at; }
  std::string stale_message() const {
    return "this view of " + what + " was taken before the mesh changed (topology " + std::to_string(taken_at) +
           ", now " + std::to_string(id->get()) + "): read the attribute again";
  }
  void check() const {
    if (stale()) throw StaleView(stale_message());
  }

  // the viewed elements copied (C order) into out, under the owner's lock: a consistent copy even
  // while another thread steps the state (false if the view went stale meanwhile)
  bool copy_to(char* out) const {
    auto copy = [&] {
      if (stale()) return false;
      std::vector<Py_ssize_t> index(shape.size(), 0);
      Py_ssize_t count = 1;
      for (const Py_ssize_t n : shape) count *= n;
      for (Py_ssize_t k = 0; k < count; ++k) {
        Py_ssize_t offset = 0;
        for (std::size_t a = 0; a < shape.size(); ++a) offset += index[a] * strides[a];
        std::memcpy(out + k * itemsize, data + offset, static_cast<std::size_t>(itemsize));
        for (std::size_t a = shape.size(); a-- > 0;) {  // the next index, last dimension fastest
          if (++index[a] < shape[a]) break;
          index[a] = 0;
        }
      }
      return true;
    };
    return model ? with_model(*model, copy) : with_state(*state, copy);
  }
};

template <class T>
const char* format_of() {
  if constexpr (std::is_same_v<T, double>) return "d";
  if constexpr (std::is_same_v<T, int>) return "i";
  if constexpr (std::is_same_v<T, std::uint8_t>) return "B";
  if constexpr (std::is_same_v<T, std::uint64_t>) return "Q";
}

// fills a view from a buffer (the caller holds the owner's lock; no Python object is touched)
template <class T>
void take(ArrayView& v, const Buffer<T>& buffer, std::size_t columns) {
  v.keep = buffer.keep_alive();
  v.data = reinterpret_cast<char*>(const_cast<T*>(buffer.data()));
  v.base = v.data;
  v.bytes = buffer.size() * sizeof(T);
  v.itemsize = sizeof(T);
  v.format = format_of<T>();
  const auto rows = static_cast<Py_ssize_t>(columns ? buffer.size() / columns : buffer.size());
  if (columns) {
    v.shape = {rows, static_cast<Py_ssize_t>(columns)};
    v.strides = {static_cast<Py_ssize_t>(columns * sizeof(T)), static_cast<Py_ssize_t>(sizeof(T))};
  } else {
    v.shape = {rows};
    v.strides = {static_cast<Py_ssize_t>(sizeof(T))};
  }
}

void take_model_array(ArrayView& v, const Model& m, const std::string& what) {
  if (what == "rest_positions") return take(v, m.rest_positions, 3);
  if (what == "masses") return take(v, m.masses, 0);
  if (what == "inverse_masses") return take(v, m.inverse_masses, 0);
  if (what == "fixed") return take(v, m.fixed, 0);
  if (what == "vertex_ids") return take(v, m.vertex_ids, 0);
  if (what == "tets") return take(v, m.tets, 4);
  if (what == "tet_ids") return take(v, m.tet_ids, 0);
  if (what == "spring_ids") return take(v, m.spring_ids, 0);
  if (what == "tet_volumes") return take(v, m.tet_volumes, 0);
  if (what == "springs") return take(v, m.springs, 2);
  if (what == "rest_lengths") return take(v, m.rest_lengths, 0);
  if (what == "stiffness") return take(v, m.stiffness, 0);
  if (what == "damping") return take(v, m.damping, 0);
  if (what == "tet_edge_stiffness") return take(v, m.tet_edge_stiffness, 6);
  if (what == "feature_stiffness") return take(v, m.feature_stiffness, 7);
  if (what == "feature_lengths") return take(v, m.feature_lengths, 7);
  if (what == "fibre_stiffness") return take(v, m.fibre_stiffness, 6);
  if (what == "rest_frames") return take(v, m.rest_frames, 9);
  if (what == "fit_residuals") return take(v, m.fit_residuals, 0);
  throw std::invalid_argument("no model array '" + what + "'");
}

void take_state_array(ArrayView& v, const State& s, const std::string& what) {
  if (what == "positions") return take(v, s.positions, 3);
  if (what == "velocities") return take(v, s.velocities, 3);
  if (what == "external_forces") return take(v, s.external_forces, 3);
  throw std::invalid_argument("no state array '" + what + "'");
}

// the buffer protocol: checked on every export
int view_getbuffer(PyObject* exporter, Py_buffer* buffer, int flags) {
  buffer->obj = nullptr;
  if (!nb::inst_ready(exporter)) {
    PyErr_SetString(PyExc_BufferError, "the view is not initialised");
    return -1;
  }
  const ArrayView& v = *nb::inst_ptr<ArrayView>(exporter);
  if (v.stale()) {
    PyErr_SetString(stale_view_type, v.stale_message().c_str());
    return -1;
  }
  if ((flags & PyBUF_WRITABLE) == PyBUF_WRITABLE && !v.writable) {
    PyErr_SetString(PyExc_BufferError, ("the " + v.what + " of a model are read-only").c_str());
    return -1;
  }
  Py_ssize_t count = 1;
  for (const Py_ssize_t n : v.shape) count *= n;
  bool contiguous = true;
  for (std::size_t a = v.shape.size(), expected = static_cast<std::size_t>(v.itemsize); a-- > 0;) {
    contiguous = contiguous && (v.shape[a] <= 1 || v.strides[a] == static_cast<Py_ssize_t>(expected));
    expected *= static_cast<std::size_t>(v.shape[a]);
  }
  // a consumer that asks for contiguous memory (C, Fortran or either: those requests carry the
  // strides bit too) or for no strides at all gets it only if the view is C-contiguous (a vector is
  // Fortran-contiguous as well)
  const bool wants_contiguous = (flags & PyBUF_C_CONTIGUOUS) == PyBUF_C_CONTIGUOUS ||
                                (flags & PyBUF_F_CONTIGUOUS) == PyBUF_F_CONTIGUOUS ||
                                (flags & PyBUF_ANY_CONTIGUOUS) == PyBUF_ANY_CONTIGUOUS ||
                                (flags & PyBUF_STRIDES) != PyBUF_STRIDES;
  const bool fortran_only = (flags & PyBUF_F_CONTIGUOUS) == PyBUF_F_CONTIGUOUS &&
                            (flags & PyBUF_ANY_CONTIGUOUS) != PyBUF_ANY_CONTIGUOUS && v.shape.size() > 1;
  if (wants_contiguous && (!contiguous || fortran_only)) {
    PyErr_SetString(PyExc_BufferError, "this view is not contiguous in the order asked for: ask for a strided buffer");
    return -1;
  }
  buffer->buf = v.data;
  buffer->obj = exporter;
  Py_INCREF(exporter);
  buffer->len = count * v.itemsize;
  buffer->readonly = v.writable ? 0 : 1;
  buffer->itemsize = v.itemsize;
  buffer->format = (flags & PyBUF_FORMAT) ? const_cast<char*>(v.format) : nullptr;
  buffer->ndim = static_cast<int>(v.shape.size());
  buffer->shape = (flags & PyBUF_ND) == PyBUF_ND ? const_cast<Py_ssize_t*>(v.shape.data()) : nullptr;
  buffer->strides = (flags & PyBUF_STRIDES) == PyBUF_STRIDES ? const_cast<Py_ssize_t*>(v.strides.data()) : nullptr;
  buffer->suboffsets = nullptr;
  buffer->internal = nullptr;
  return 0;
}

PyType_Slot view_slots[] = {{Py_bf_getbuffer, reinterpret_cast<void*>(view_getbuffer)}, {0, nullptr}};

std::optional<double> dt_from_object(const nb::handle& dt) {
  if (dt.is_none()) return std::nullopt;
  if (nb::isinstance<nb::str>(dt)) {
    const std::string s = nb::cast<std::string>(dt);
    if (s == "auto") return std::nullopt;
    throw std::invalid_argument("dt must be a number of seconds or 'auto', got '" + s + "'");
  }
  double value = 0.0;
  if (nb::isinstance<nb::bool_>(dt) || !nb::try_cast(dt, value))
    throw std::invalid_argument("dt must be a number of seconds or 'auto'");
  return value;
}

}  // namespace

NB_MODULE(_viscera, m) {
  // the package adds Python properties to Model and State (the views); the interpreter then tears
  // down the module before some of its functions, which nanobind would report as leaks at exit
  nb::set_leak_warnings(false);
  m.doc() = "viscera core: volumetric mass-spring tissue with parameters from rest geometry (SI units)";
  viscera::python::init_interrupts(m);  // (Ctrl-C reaches only the main thread's calls, as Python's handlers)
  // daemon threads in engine calls at exit wait for the process to end (gil.hpp)
  nb::module_::import_("atexit").attr("register")(nb::cpp_function([] { viscera::python::on_exit(); }));
  // VISCERA_CHECK_GIL=1 (the tests set it): an engine lock taken with the GIL held raises, where it could
  // stall every Python thread behind a long call, or deadlock with a callback that takes the GIL under
  // that lock. (A check for the tests, not on by default: a lock taken in a destructor would terminate.)
  if (const char* check = std::getenv("VISCERA_CHECK_GIL"); check && std::string_view(check) == "1")
    viscera::detail::before_lock.store(+[] {
      if (PyGILState_Check())
        throw std::logic_error("internal error: an engine lock taken with the GIL held (VISCERA_CHECK_GIL)");
    });

  // errors
  nb::exception<StaleView> stale(m, "StaleViewError", PyExc_RuntimeError);  // the module keeps it alive
  stale_view_type = stale.ptr();
  stale.attr("__doc__") =
      "A View (an array of a model or a state) read or written after the topology it belongs to changed "
      "(a mesh change, renumber, reserve): take the array again from the model or the state.";
  divergence_type = PyErr_NewExceptionWithDoc(
      "viscera._viscera.DivergenceError",
      "A step or a static solve met values that are not finite, or stretched a spring beyond StepOptions.max_stretch. "
      "Attributes: vertex (the first bad vertex, -1 if none can be named), time [s]. The state holds the failed step's values.",
      PyExc_RuntimeError, nullptr);
  m.attr("DivergenceError") = nb::handle(divergence_type);
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const DivergenceError& e) {
      nb::object error = nb::handle(divergence_type)(e.what());
      error.attr("vertex") = e.vertex;
      error.attr("time") = e.time;
      PyErr_SetObject(divergence_type, error.ptr());
    }
  });

  // meshes
  nb::class_<TetMesh>(m, "TetMesh", "A tetrahedral mesh at rest: vertices (#V, 3) [m], tets (#T, 4) vertex indices.")
      .def(nb::init<>())
      .def(
          "__init__", [](TetMesh* self, nb::handle vertices, nb::handle tets) { new (self) TetMesh(to_mesh(vertices, tets)); },
          "vertices"_a, "tets"_a,
          "Copies (#V, 3) coordinates [m] and (#T, 4) integer vertex indices (positively oriented); ValueError "
          "on arrays of another shape or kind, or indices beyond int32.")
      .def_prop_rw(
          "vertices", [](const TetMesh& t) { return Vertices(t.vertices); },
          [](TetMesh& t, nb::handle v) { t.vertices = to_reals<3>(v, "vertices"); },
          "(#V, 3) vertex coordinates [m] (a copy)")
      .def_prop_rw(
          "tets", [](const TetMesh& t) { return Tets(t.tets); },
          [](TetMesh& t, nb::handle v) { t.tets = to_indices<4>(v, "tets"); },
          "(#T, 4) vertex indices, positively oriented (a copy)")
      .def_prop_ro("n_vertices", [](const TetMesh& t) { return t.vertices.rows(); })
      .def_prop_ro("n_tets", [](const TetMesh& t) { return t.tets.rows(); })
      .def("validate", [](const TetMesh& t) { validate(t); },
           "Raises ValueError naming the first problem: see viscera.check_mesh.")
      .def("tet_volumes", [](const TetMesh& t) { return Eigen::VectorXd(tet_volumes(t)); },
           "(#T,) signed tet volumes [m^3].")
      .def("volume", [](const TetMesh& t) { return tet_volumes(t).sum(); }, "Total volume [m^3] (sum over tets).")
      .def("edges", [](const TetMesh& t) { return unique_edges(t); }, "(#S, 2) unique edges, i < j.")
      .def("boundary_faces", [](const TetMesh& t) { return boundary_faces(t); },
           "(#F, 3) triangles used by one tet, outward oriented; ValueError if the mesh is not manifold.")
      .def("__repr__", [](const TetMesh& t) {
        return "TetMesh(" + std::to_string(t.vertices.rows()) + " vertices, " + std::to_string(t.tets.rows()) + " tets)";
      });
  m.def(
      "enclosed_volume",
      [](nb::handle vertices, nb::handle faces) {
        return enclosed_volume(to_reals<3>(vertices, "vertices"), to_indices<3>(faces, "faces"));
      },
      "vertices"_a, "faces"_a,
      "Signed volume [m^3] enclosed by closed triangles (divergence theorem): positive for outward faces, negative "
      "for inward ones. ValueError for an index out of range, a coordinate that is not finite, or faces that do not "
      "close a volume (an open or inconsistently oriented surface).");
  m.def(
      "check_mesh",
      [](const TetMesh& mesh, nb::handle fixed) {
        const std::vector<int> indices = fixed.is_none() ? std::vector<int>{} : to_index_list(fixed, "fixed");
        return check_mesh(mesh, indices);
      },
      "mesh"_a, "fixed"_a = nb::none(),
      "The mesh check that make_model and `viscera mesh` share: raises ValueError naming the first error (empty, "
      "non-finite, index out of range, inverted or degenerate tet, unused vertex, a tet given twice, a face of three "
      "tets, a fold, overlapping tets) and returns the warnings (coincident vertices; with fixed vertex indices, "
      "pieces that no fixed vertex holds), one sentence each.");
  m.def(
      "mesh_warnings",
      [](const TetMesh& mesh, nb::handle fixed) {
        return mesh_warnings(mesh, fixed.is_none() ? std::vector<int>{} : to_index_list(fixed, "fixed"));
      },
      "mesh"_a, "fixed"_a = nb::none(),
      "The warnings of check_mesh alone (for a mesh known to validate), one sentence each.");
  m.def(
      "box", [](int n, double side, const std::string& layout) { return box(n, side, box_layout_from_name(layout)); },
      "n"_a, "side"_a = 0.1, "layout"_a = "bcc",
      "The cube [0, side]^3 [m] of n^3 cubes; layout 'bcc' (cube corners and centres; Delaunay: every "
      "circumsphere empty, the cospherical ties at the boundary split mirrored, so that no diagonal is preferred, "
      "where CGAL's Delaunay triangulation of the same points splits them one way) or 'five' (5 tets a cube, "
      "alternating).");
  m.def("combined", &combined, "n"_a, "side"_a = 0.1,
        "The cube [0, side]^3 [m] (side in metres), half x < side/2 at resolution n, half x > side/2 at 2n, "
        "conforming.");
  bind_surface(m);  // surface meshes (Mesh_3) and tet quality: bind_surface.cpp

  // model
  nb::class_<Material>(m, "Material", "Tissue material: density D [kg/m^3], Young's modulus E [Pa], Poisson ratio nu [-].")
      .def(
          "__init__",
          [](Material* self, double density, double young, double poisson) { new (self) Material{density, young, poisson}; },
          "density"_a = 1000.0, "young"_a = 3.0e4, "poisson"_a = 0.25)
      .def_rw("density", &Material::density, "D [kg/m^3]")
      .def_rw("young", &Material::young, "E [Pa]")
      .def_rw("poisson", &Material::poisson,
              "nu [-] in [0.25, 0.495] (van_gelder and isotropic_fit): springs make 1/4; above it they take the shear "
              "modulus E / (2 (1 + nu)) and each tet adds a volume term of modulus lambda - mu")
      .def("__repr__", [](const Material& x) {
        return "Material(density=" + std::to_string(x.density) + ", young=" + std::to_string(x.young) +
               ", poisson=" + std::to_string(x.poisson) + ")";
      });

  nb::class_<ModelOptions>(m, "ModelOptions",
                           "Material, parameter rules (by name), their scales, gravity, fixed vertices (make_model takes "
                           "them as keywords: make_model(mesh, stiffness='isotropic_fit', gravity=[0, 0, -9.81]))")
      .def(nb::init<>())
      .def(nb::init<const ModelOptions&>(), "other"_a, "A copy.")
      .def_rw("material", &ModelOptions::material)
      .def_prop_rw(
          "stiffness", [](const ModelOptions& o) { return std::string(name(o.stiffness)); },
          [](ModelOptions& o, const std::string& s) { o.stiffness = stiffness_rule_from_name(s); },
          "stiffness rule: 'constant', 'inverse_length', 'van_gelder' (eq. 2), 'isotropic_fit' (each tet's 6 edge "
          "springs and 7 feature springs fitted to the isotropic tensor of E) or 'isotropic_fibres' (no edge springs: "
          "each tet's 6 fibres along an icosahedron's axes, exactly isotropic on every tet; damping kelvin_voigt, "
          "constant or none)")
      .def_prop_rw(
          "damping", [](const ModelOptions& o) { return std::string(name(o.damping)); },
          [](ModelOptions& o, const std::string& s) { o.damping = damping_rule_from_name(s); },
          "damping rule: 'none', 'constant', 'critical', 'paloc' (eq. 3 with l_ref), 'paloc_literal', 'kelvin_voigt'")
      .def_rw("constant_stiffness", &ModelOptions::constant_stiffness, "k of the constant rule [N/m]")
      .def_rw("inverse_length_coefficient", &ModelOptions::inverse_length_coefficient, "a of k = a / l [N]")
      .def_rw("constant_damping", &ModelOptions::constant_damping, "c of the constant rule [N s/m]")
      .def_rw("reference_length", &ModelOptions::reference_length, "l_ref of the paloc rule [m]")
      .def_rw("retardation_time", &ModelOptions::retardation_time, "beta of the kelvin_voigt rule [s]")
      .def_rw("mass_damping", &ModelOptions::mass_damping,
              "alpha [1/s] of a mass-proportional (Rayleigh) damping beside the springs' rule: -alpha m v on "
              "each free vertex; it damps a mode of frequency w [rad/s] by the ratio alpha / (2 w) on every "
              "mesh and does not shorten the stable explicit step as the mesh is refined (it also damps a "
              "free body's rigid motion); 0, the default: none")
      .def_prop_rw(
          "gravity", [](const ModelOptions& o) { return o.gravity; },
          [](ModelOptions& o, nb::handle g) { o.gravity = python::vector_of<3>(g, "gravity [m/s^2]"); },
          "gravity [m/s^2], 3 real numbers (a list, a tuple or an array); a copy: assign the whole vector "
          "(o.gravity[2] = ... changes the copy)")
      .def_prop_rw(
          "fixed", [](const ModelOptions& o) { return o.fixed; },
          [](ModelOptions& o, nb::handle v) { o.fixed = to_index_list(v, "fixed"); },
          "indices of the vertices held at rest, each once (integers); a copy: assign the whole list "
          "(o.fixed.append(...) changes the copy)");

  nb::class_<Scales>(m, "Scales", "Scales of the constant and inverse_length rules from a reference mesh.")
      .def_ro("constant_stiffness", &Scales::constant_stiffness, "[N/m]")
      .def_ro("inverse_length_coefficient", &Scales::inverse_length_coefficient, "[N]")
      .def_ro("constant_damping", &Scales::constant_damping, "[N s/m]");
  m.def("reference_scales", &reference_scales, "reference"_a, "options"_a,
        "Mean eq. 2 stiffness [N/m], the a [N] whose mean a/l equals it, and the mean paloc damping [N s/m] on a "
        "reference mesh.");

  nb::class_<Model>(m, "Model", "Topology and parameters of a mass-spring body (constant during a step).")
      .def(
          "__init__",
          [](Model* self, const TetMesh& mesh, const ModelOptions& o) {
            const TetMesh copy = mesh;  // the Python object may change while the GIL is released
            const ModelOptions options = o;
            python::ReleaseGil release;
            new (self) Model(make_model(copy, options));
          },
          "mesh"_a, "options"_a)
      .def_prop_ro("options",
                   [](const Model& x) {
                     return with_model(x, [&] {
                       // (the C++ model keeps its fixed vertices in its mask, not in options.fixed, which
                       // came back empty: a model made again from these options fell for ever)
                       ModelOptions o = x.options;
                       o.fixed.clear();
                       for (int v = 0; v < x.n_vertices(); ++v)
                         if (x.fixed[static_cast<std::size_t>(v)]) o.fixed.push_back(v);
                       return o;
                     });
                   },
                   "the model's options (a copy: a model changes only through change_mesh), fixed the vertices "
                   "held now (their slots): make_model(model.rest_mesh(), model.options) makes the model again")
      .def_prop_ro("topology_id", [](const Model& x) { return x.topology_id.get(); },
                   "unique in the process, new on every topology change")
      .def_prop_ro("dt_undamped", [](const Model& x) { return with_model(x, [&] { return x.dt_undamped; }); },
                   "stable explicit step without damping [s]")
      .def_prop_ro("dt_damped", [](const Model& x) { return with_model(x, [&] { return x.dt_damped; }); },
                   "stable symplectic Euler step with damping [s]")
      .def_prop_ro("volume_modulus", [](const Model& x) { return with_model(x, [&] { return x.volume_modulus; }); },
                   "modulus lambda - mu [Pa] of the tets' volume term (0 at a Poisson ratio of 1/4)")
      .def_prop_ro("n_vertices", [](const Model& x) { return with_model(x, [&] { return x.n_vertices(); }); })
      .def_prop_ro("n_tets", [](const Model& x) { return with_model(x, [&] { return x.n_tets(); }); })
      .def_prop_ro("n_springs", [](const Model& x) { return with_model(x, [&] { return x.n_springs(); }); })
      .def("rest_mesh", &rest_mesh, nb::call_guard<python::ReleaseGil>(), "The current rest mesh (a copy).")
      .def("validate", [](const Model& x) { validate(x); }, nb::call_guard<python::ReleaseGil>(),
           "Raises if sizes, ids or parameters are inconsistent with a fresh recomputation.");
  m.def(
      "make_model",
      [](const TetMesh& mesh, const ModelOptions& o) {
        const TetMesh copy = mesh;
        const ModelOptions options = o;
        python::ReleaseGil release;
        return make_model(copy, options);
      },
      "mesh"_a, "options"_a, "Builds the model of a mesh (ValueError on bad input).");

  // state
  nb::class_<State>(m, "State", "Positions, velocities, external forces [N] and time [s] of a model's body.")
      .def(nb::init<const Model&>(), "model"_a, nb::call_guard<python::ReleaseGil>(), "The body at rest.")
      .def_prop_rw(
          "time", [](const State& s) { return with_state(s, [&] { return s.time; }); },
          [](State& s, double t) {
            // (a time past about 1e14 s no longer advances by a step: loops over steps would not end)
            if (!(std::isfinite(t) && std::abs(t) <= 1e12)) throw std::invalid_argument("time must be finite, within 1e12 s");
            with_state(s, [&] { s.time = t; });
          },
          "[s] (finite, within 1e12 s)")
      .def_prop_ro("topology_id", [](const State& s) { return s.topology_id.get(); },
                   "the topology of the model this state was sized for")
      .def_prop_ro("n_vertices", [](const State& s) { return with_state(s, [&] { return s.n_vertices(); }); })
      .def(
          "_assign",
          [](State& s, const std::string& what, nb::ndarray<const double, nb::c_contig, nb::device::cpu> values) {
            const double* source = values.data();
            const std::size_t n = values.size();
            with_state(s, [&] {
              Buffer<double>* target = what == "positions"         ? &s.positions
                                       : what == "velocities"      ? &s.velocities
                                       : what == "external_forces" ? &s.external_forces
                                                                   : nullptr;
              if (!target) throw std::invalid_argument("no state array '" + what + "'");
              if (target->size() != n)
                throw std::invalid_argument(what + " has shape (" + std::to_string(target->size() / 3) +
                                            ", 3): cannot assign " + std::to_string(n) + " values");
              std::memmove(target->data(), source, n * sizeof(double));
              if (target == &s.positions) ++s.position_writes;  // (interactions refit their trees)
            });
          },
          "what"_a, "values"_a, "Copies values into a state array (under the state's lock).");
  m.def("reset", &reset, "model"_a, "state"_a, nb::call_guard<python::ReleaseGil>(), "Puts the state back at rest.");
  m.def("copy_state", &copy_state, "model"_a, "source"_a, "target"_a, nb::call_guard<python::ReleaseGil>(),
        "Copies positions, velocities, external forces, time and topology of source into target, consistently "
        "(while no call runs on either).");
  m.def(
      "_change_mesh",
      [](Model& model, State& state, const TetMesh& mesh, nb::handle sources, nb::handle weights) {
        const TetMesh copy = mesh;
        const VertexTransfer transfer{to_indices<4>(sources, "sources"), to_reals<4>(weights, "weights")};
        python::ReleaseGil release;
        change_mesh(model, state, copy, transfer);
      },
      "model"_a, "state"_a, "mesh"_a, "sources"_a, "weights"_a,
      "Replaces the mesh; new vertex v takes sum_a weights[v, a] * old[sources[v, a]] (sources < 0 unused). "
      "Every earlier array view of the model and state becomes stale.");

  // array views
  nb::class_<ArrayView>(m, "_ArrayView", nb::type_slots(view_slots),
                        "Engine memory of one model or state array; raises StaleViewError once its topology is gone.")
      .def(
          "__init__",
          [](ArrayView* self, nb::object owner, const std::string& what) {
            new (self) ArrayView();
            if (nb::isinstance<Model>(owner)) {
              const Model& model = nb::cast<const Model&>(owner);
              with_model(model, [&] {
                take_model_array(*self, model, what);
                self->taken_at = model.topology_id.get();
              });
              self->id = &model.topology_id;
              self->model = &model;
            } else if (nb::isinstance<State>(owner)) {
              const State& state = nb::cast<const State&>(owner);
              with_state(state, [&] {
                take_state_array(*self, state, what);
                self->taken_at = state.topology_id.get();
              });
              self->id = &state.topology_id;
              self->state = &state;
              self->writable = true;
            } else {
              throw std::invalid_argument("a view needs a Model or a State");
            }
            self->owner = std::move(owner);
            self->what = what;
          },
          "owner"_a, "what"_a)
      .def(
          "__init__",
          [](ArrayView* self, const ArrayView& parent, Py_ssize_t offset, const std::vector<Py_ssize_t>& shape,
             const std::vector<Py_ssize_t>& strides) {
            parent.check();
            // every element of the slice must lie inside the storage (offset: bytes from the parent's first element)
            if (shape.size() != strides.size()) throw std::invalid_argument("a slice needs one stride a dimension");
            // in 128-bit arithmetic, which no offset, extent or stride a caller gives can overflow
            const auto bytes = static_cast<__int128>(parent.bytes);
            const __int128 start = static_cast<__int128>(parent.data - parent.base) + offset;
            __int128 first = start, last = start;
            bool empty = false;
            for (std::size_t a = 0; a < shape.size(); ++a) {
              if (shape[a] < 0) throw std::invalid_argument("a slice of negative extent");
              empty = empty || shape[a] == 0;
              if (shape[a] > 1 && (strides[a] > bytes || -strides[a] > bytes))
                throw std::invalid_argument("a slice outside its array");
              const __int128 reach = static_cast<__int128>(shape[a] - (shape[a] > 0)) * strides[a];
              (reach < 0 ? first : last) += reach;
            }
            __int128 count = 1;  // a slice has no more elements than its array
            for (const Py_ssize_t n : shape) count = std::min<__int128>(count * n, bytes + 1);
            if (!empty && (first < 0 || last + parent.itemsize > bytes || start % parent.itemsize != 0 ||
                           count * parent.itemsize > bytes))
              throw std::invalid_argument("a slice outside its array");
            new (self) ArrayView(parent);
            self->data = empty ? parent.data : parent.data + offset;
            self->shape = shape;
            self->strides = strides;
          },
          "parent"_a, "offset"_a, "shape"_a, "strides"_a)
      .def_prop_ro("stale", &ArrayView::stale, "True once the owner's topology changed")
      .def(
          "_copy",
          [](const ArrayView& v) {
            v.check();
            const nb::object out = numpy().attr("empty")(nb::tuple(nb::cast(v.shape)),
                                                        "dtype"_a = std::string(v.format));
            const auto target = nb::cast<nb::ndarray<nb::c_contig, nb::device::cpu>>(out);
            if (!v.copy_to(static_cast<char*>(target.data()))) v.check();
            return out;
          },
          "A copy of the viewed elements, taken under the owner's lock (consistent while other threads step).")
      .def_prop_ro("_what", [](const ArrayView& v) { return v.what; })
      .def_prop_ro("_address", [](const ArrayView& v) { return reinterpret_cast<std::uintptr_t>(v.data); });

  // stepping
  nb::class_<StepOptions>(m, "StepOptions", "Integrator (by name), time step dt [s] or 'auto', solver limits.")
      .def(
          "__init__",
          [](StepOptions* self, const std::string& integrator, nb::handle dt, int max_newton_iterations,
             double newton_tolerance, int max_cg_iterations, double cg_tolerance, double max_stretch) {
            new (self) StepOptions{integrator_from_name(integrator), dt_from_object(dt), max_newton_iterations,
                                   newton_tolerance, max_cg_iterations, cg_tolerance, max_stretch, {}};
          },
          "integrator"_a = "symplectic_euler", "dt"_a = "auto", "max_newton_iterations"_a = 8,
          "newton_tolerance"_a = 1e-8, "max_cg_iterations"_a = 500, "cg_tolerance"_a = 1e-10, "max_stretch"_a = 10.0)
      .def_prop_rw(
          "integrator", [](const StepOptions& o) { return std::string(name(o.integrator)); },
          [](StepOptions& o, const std::string& s) { o.integrator = integrator_from_name(s); },
          "'symplectic_euler', 'implicit_euler' or 'implicit_damping'")
      .def_prop_rw(
          "dt", [](const StepOptions& o) -> nb::object { return o.dt ? nb::cast(*o.dt) : nb::cast("auto"); },
          [](StepOptions& o, nb::handle dt) { o.dt = dt_from_object(dt); }, "time step [s] or 'auto'")
      .def_rw("max_newton_iterations", &StepOptions::max_newton_iterations, "implicit_euler's Newton iterations per step, at most")
      .def_rw("newton_tolerance", &StepOptions::newton_tolerance,
              "implicit_euler: on the residual, relative to the step's impulse scale (dimensionless)")
      .def_rw("max_cg_iterations", &StepOptions::max_cg_iterations, "conjugate-gradient iterations per linear solve, at most")
      .def_rw("cg_tolerance", &StepOptions::cg_tolerance, "relative residual of each linear solve (dimensionless)")
      .def_rw("max_stretch", &StepOptions::max_stretch,
              "a spring longer than this many times its rest length raises DivergenceError");
  nb::class_<StepInfo>(m, "StepInfo", "What a step did.")
      .def_ro("dt", &StepInfo::dt, "[s]")
      .def_ro("newton_iterations", &StepInfo::newton_iterations)
      .def_ro("cg_iterations", &StepInfo::cg_iterations)
      .def_ro("converged", &StepInfo::converged, "the implicit solves reached their tolerances");
  m.def(
      "step",
      [](const Model& model, State& state, const StepOptions& options, long long n) {
        if (n < 1) throw std::invalid_argument("n must be at least 1, got " + std::to_string(n));
        StepOptions o = options;
        o.interrupted = python_interrupt();
        return interruptible([&] {
          StepInfo info;
          auto next_poll = std::chrono::steady_clock::now() + std::chrono::milliseconds(50);
          for (long long i = 0; i < n; ++i) {
            info = step(model, state, o);
            if (std::chrono::steady_clock::now() >= next_poll) {  // Ctrl-C, between two whole steps (no lock held)
              if (o.interrupted && o.interrupted()) throw Interrupted("interrupted");  // (as the other calls)
              python::AcquireGil gil;  // the other signals' handlers
              if (PyErr_CheckSignals() != 0) throw nb::python_error();
              next_poll = std::chrono::steady_clock::now() + std::chrono::milliseconds(50);
            }
          }
          return info;
        });
      },
      "model"_a, "state"_a, "options"_a, "n"_a = 1,
      "Advances the state by n steps (the GIL released, each step under the locks); returns the last step's "
      "StepInfo. Raises DivergenceError on a step whose result is not finite, or that stretches a spring beyond "
      "max_stretch (checked on every implicit step, and on one explicit step in 16 up to 1.5 times the stable "
      "step, every one beyond: the positions before each checked step, so the state a call hands back is checked "
      "by the next step), KeyboardInterrupt on Ctrl-C (within about 50 "
      "ms, after a whole step).");
  m.def(
      "stable_dt", [](const Model& model, const std::string& integrator) {
        const Integrator i = integrator_from_name(integrator);
        python::ReleaseGil release;
        return stable_dt(model, i);
      },
      "model"_a, "integrator"_a = "symplectic_euler", "The automatic time step [s] of an integrator.");

  nb::class_<Energy>(m, "Energy", "Energies [J].")
      .def_ro("kinetic", &Energy::kinetic, "[J]")
      .def_ro("elastic", &Energy::elastic, "[J] of the springs and the tets' own terms")
      .def_ro("gravitational", &Energy::gravitational, "[J] -m g . x summed over the vertices (0 at the origin)")
      .def_prop_ro("total", &Energy::total, "kinetic + elastic + gravitational [J]");
  m.def("energy", &energy, "model"_a, "state"_a, nb::call_guard<python::ReleaseGil>(),
        "Kinetic, elastic and gravitational energy [J].");

  nb::class_<StaticOptions>(m, "StaticOptions",
                            "Limits of solve_static's Newton iterations and of their conjugate gradient solves.")
      .def(
          "__init__",
          [](StaticOptions* self, int max_iterations, double tolerance, int max_cg_iterations, double cg_tolerance) {
            new (self) StaticOptions{max_iterations, tolerance, max_cg_iterations, cg_tolerance, {}};
          },
          "max_iterations"_a = 100, "tolerance"_a = 1e-9, "max_cg_iterations"_a = 2000, "cg_tolerance"_a = 1e-10)
      .def_rw("max_iterations", &StaticOptions::max_iterations, "Newton iterations at most")
      .def_rw("tolerance", &StaticOptions::tolerance,
              "largest free-vertex force relative to the largest vertex weight m |g| (dimensionless)")
      .def_rw("max_cg_iterations", &StaticOptions::max_cg_iterations, "conjugate gradient iterations at most, per solve")
      .def_rw("cg_tolerance", &StaticOptions::cg_tolerance, "the conjugate gradient's relative residual (dimensionless)");
  nb::class_<StaticInfo>(m, "StaticInfo", "What solve_static did.")
      .def_ro("iterations", &StaticInfo::iterations, "Newton iterations made")
      .def_ro("residual", &StaticInfo::residual, "largest free-vertex force [N]")
      .def_ro("converged", &StaticInfo::converged, "the residual reached the tolerance");
  m.def(
      "solve_static",
      [](const Model& model, State& state, const StaticOptions& options) {
        StaticOptions o = options;
        o.interrupted = python_interrupt();
        return interruptible([&] { return solve_static(model, state, o); });
      },
      "model"_a, "state"_a, "options"_a = StaticOptions{},
      "Moves the state to its static equilibrium (velocities zero); DivergenceError on a non-finite state, "
      "KeyboardInterrupt on Ctrl-C.");

  m.def(
      "simulate",
      [](const Model& model, State& state, const StepOptions& options, double duration, nb::handle probes_obj,
         double sample_interval) {
        const std::vector<int> probes = to_index_list(probes_obj, "probes");
        StepOptions o = options;
        o.interrupted = python_interrupt();
        Recording t = interruptible([&] { return simulate(model, state, o, duration, probes, sample_interval); });
        const std::size_t k = t.times.size();
        return nb::make_tuple(adopt(std::move(t.times), {k}), adopt(std::move(t.positions), {k, probes.size(), 3}));
      },
      "model"_a, "state"_a, "options"_a, "duration"_a, "probes"_a, "sample_interval"_a,
      "Steps for duration [s], in round(duration / dt) whole steps of the options' dt (the end time may differ from "
      "time + duration by up to half a step), sampling the probes at the start, at the first step at or past each "
      "multiple of sample_interval [s], and at the end (so the last interval may be shorter, and the times are those "
      "of steps); returns times (#K,) [s] and probe positions (#K, #P, 3) [m]. Raises what step raises.");

  // online multiresolution (bind_multires.cpp)
  bind_multires(m);
  // tools, box-triangle queries, the split step of a tissue and a tool (bind_collide.cpp)
  bind_collide(m);
}
