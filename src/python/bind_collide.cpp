// SPDX-License-Identifier: GPL-3.0-or-later
// Bindings of tools (tool.hpp), the box-triangle queries (collide.hpp), the contact response
// (contact.hpp) and the split step of a tissue and a tool (interaction.hpp). Quaternions are
// (w, x, y, z) arrays; every length in metres.

#include "bind_collide.hpp"

#include <mutex>
#include <shared_mutex>
#include <string>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "bind_multires.hpp"
#include "convert.hpp"
#include "interrupt.hpp"
#include "viscera/contact_loop.hpp"
#include "viscera/tool_refinement.hpp"
#include "viscera/collide.hpp"
#include "viscera/contact.hpp"
#include "viscera/interaction.hpp"
#include "viscera/surface_tree.hpp"
#include "viscera/tool.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace viscera {

namespace {

using Eigen::Vector3d;
using Eigen::Vector4d;

Vector3d v3(nb::handle obj, const char* what) { return python::vector_of<3>(obj, what); }
// a point of a query (a NaN corner made a triangle overlap a box, with two intersection points)
Vector3d finite3(nb::handle obj, const char* what) {
  const Vector3d x = v3(obj, what);
  if (!x.allFinite()) throw std::invalid_argument(std::string(what) + " is not finite [m]");
  return x;
}
Eigen::Matrix3d m3(nb::handle obj, const char* what) {
  const nb::object array = python::numpy().attr("asarray")(obj, "dtype"_a = "float64");
  if (nb::cast<int>(array.attr("ndim")) != 2 || nb::cast<long long>(array.attr("size")) != 9)
    throw std::invalid_argument(std::string(what) + " must be a 3 x 3 matrix, got shape " + python::text_of(array.attr("shape")));
  Eigen::Matrix3d out;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) out(r, c) = nb::cast<double>(array[nb::make_tuple(r, c)]);
  return out;
}

Eigen::Quaterniond quaternion_of(const Vector4d& wxyz) { return {wxyz(0), wxyz(1), wxyz(2), wxyz(3)}; }
Vector4d wxyz_of(const Eigen::Quaterniond& q) { return {q.w(), q.x(), q.y(), q.z()}; }

template <class T>
nb::object array_of(const std::vector<T>& v) {
  return python::adopt(std::vector<T>(v), {v.size()});
}

nb::dict contact_dict(const ContactResult& c) {
  nb::dict d;
  d["force"] = c.force;
  d["torque"] = c.torque;
  d["impulse"] = c.impulse;
  d["vertices"] = c.vertices;
  d["faces"] = c.faces;
  d["skipped"] = c.skipped;
  d["beyond_reach"] = c.beyond_reach;
  d["max_depth"] = c.max_depth;
  return d;
}

// A SurfaceTree for Python: the tree is not synchronised, so one call at a time (the GIL is released
// in each, for the model's and the state's locks)
struct PySurfaceTree {
  SurfaceTree tree;
  mutable std::mutex mutex;
  // the model it is over (kept alive by the tree): a tree not updated after a change (a renumber's,
  // too) refitted and answered with its old slots, in silence
  const Model* model = nullptr;

  // (the mutex held, and the model's lock shared: model first, then state) ValueError unless the
  // model is at the tree's topology, and the state too
  void check(const State* state = nullptr) const {
    if (model->topology_id != tree.topology())
      throw std::invalid_argument(
          "SurfaceTree: the model's mesh changed since the tree was built or last updated: update() it with the "
          "changes (Multiresolution.take_changes())");
    if (state && state->topology_id != tree.topology())
      throw std::invalid_argument(
          "SurfaceTree: the state is not at the tree's model and topology (another model's, or not reset since a change)");
  }
};

using python::IdRows, python::Ids;
using SlotArray = nb::ndarray<const int, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

std::vector<BoundaryFace> faces_of(const Ids& ids, const IdRows& faces) {
  if (faces.shape(1) != 3 || ids.shape(0) != faces.shape(0))
    throw std::invalid_argument("SurfaceTree: faces must have shape (F, 3) and face_ids (F,)");
  std::vector<BoundaryFace> out(ids.shape(0));
  for (std::size_t f = 0; f < out.size(); ++f) out[f] = {ids(f), {faces(f, 0), faces(f, 1), faces(f, 2)}};
  return out;
}

// the vertex slot maps of a change record ((before, after) rows for moved)
SlotChanges vertex_slots_of(const SlotArray& removed, const SlotArray& moved, const SlotArray& added) {
  if (removed.shape(1) != 1 || moved.shape(1) != 2 || added.shape(1) != 1)
    throw std::invalid_argument("SurfaceTree.update: bad vertex slot maps");
  SlotChanges s;
  for (std::size_t i = 0; i < removed.shape(0); ++i) s.removed.push_back(removed(i, 0));
  for (std::size_t i = 0; i < moved.shape(0); ++i) s.moved.emplace_back(moved(i, 0), moved(i, 1));
  for (std::size_t i = 0; i < added.shape(0); ++i) s.added.push_back(added(i, 0));
  return s;
}

}  // namespace

void bind_collide(nb::module_& m) {
  nb::class_<Obb>(m, "Obb", "An oriented box: centre [m], axes (3 x 3, columns orthonormal and right-handed), "
                            "half_extents [m].")
      .def(
          "__init__",
          [](Obb* self, nb::handle centre, nb::handle axes, nb::handle half_extents) {
            new (self) Obb{v3(centre, "centre"), m3(axes, "axes"), v3(half_extents, "half_extents")};
          },
          "centre"_a, "axes"_a, "half_extents"_a)
      .def_prop_rw("centre", [](const Obb& b) { return b.centre; }, [](Obb& b, nb::handle v) { b.centre = v3(v, "centre"); },
                   "centre [m]")
      .def_prop_rw("axes", [](const Obb& b) { return b.axes; }, [](Obb& b, nb::handle v) { b.axes = m3(v, "axes"); },
                   "3 x 3, its columns the box's unit axes (orthonormal, right-handed; dimensionless)")
      .def_prop_rw("half_extents", [](const Obb& b) { return b.half_extents; },
                   [](Obb& b, nb::handle v) { b.half_extents = v3(v, "half_extents"); }, "half extents along the axes [m]")
      .def("contains", [](const Obb& b, nb::handle p) { return b.contains(v3(p, "point")); }, "point"_a,
           "Whether the closed box holds the point [m].")
      .def(
          "corner",
          [](const Obb& box, int k) {
            if (k < 0 || k > 7) throw nb::index_error(("corner " + std::to_string(k) + ": a box has corners 0 to 7").c_str());
            return box.corner(k);
          },
          "k"_a, "Corner k (0..7; bit a set: + half extent along axis a) [m]; IndexError for another k.")
      .def("validate", [](const Obb& b) { validate(b); },
           "Raises ValueError naming what is wrong with the box (a value not finite, a half extent <= 0, axes not "
           "orthonormal and right-handed).")
      .def("__repr__", [](const Obb& b) {
        return "Obb(centre=" + python::text_of(nb::cast(b.centre)) + ", half_extents=" + python::text_of(nb::cast(b.half_extents)) + ")";
      });

  nb::class_<Pose>(m, "Pose", "A rigid motion: world = orientation * tool + position; position [m], orientation a "
                              "unit quaternion (w, x, y, z).")
      .def(
          "__init__",
          [](Pose* self, nb::handle position, nb::handle orientation) {
            new (self) Pose{position.is_none() ? Vector3d::Zero() : v3(position, "position"),
                            orientation.is_none() ? Eigen::Quaterniond::Identity()
                                                  : quaternion_of(python::vector_of<4>(orientation, "orientation (w, x, y, z)"))};
          },
          "position"_a = nb::none(), "orientation"_a = nb::none())
      .def_prop_rw("position", [](const Pose& p) { return p.position; },
                   [](Pose& p, nb::handle v) { p.position = v3(v, "position"); }, "the tool frame's origin in the world [m]")
      .def_prop_rw(
          "orientation", [](const Pose& p) { return wxyz_of(p.orientation); },
          [](Pose& p, nb::handle q) { p.orientation = quaternion_of(python::vector_of<4>(q, "orientation (w, x, y, z)")); },
          "unit quaternion (w, x, y, z), tool frame to world (dimensionless)")
      .def("apply", [](const Pose& p, nb::handle x) { return p.apply(v3(x, "point")); }, "point"_a,
           "The world position [m] of a point given in the tool frame [m].");

  nb::class_<Twist>(m, "Twist", "A rigid body's velocity: linear [m/s] of its frame's origin, angular [rad/s], world axes.")
      .def(
          "__init__",
          [](Twist* self, nb::handle linear, nb::handle angular) {
            new (self) Twist{linear.is_none() ? Vector3d::Zero() : v3(linear, "linear"),
                             angular.is_none() ? Vector3d::Zero() : v3(angular, "angular")};
          },
          "linear"_a = nb::none(), "angular"_a = nb::none())
      .def_prop_rw("linear", [](const Twist& t) { return t.linear; }, [](Twist& t, nb::handle v) { t.linear = v3(v, "linear"); },
                   "velocity of the frame's origin [m/s], world axes")
      .def_prop_rw("angular", [](const Twist& t) { return t.angular; },
                   [](Twist& t, nb::handle v) { t.angular = v3(v, "angular"); }, "angular velocity [rad/s], world axes");

  nb::class_<Tool>(m, "Tool", "A rigid instrument: boxes in the tool frame, placed by pose, moving with velocity.")
      .def(nb::init<>())
      // (tuples: a list would be a fresh copy at every read, and tool.boxes.append(b) lost in silence)
      .def_prop_rw(
          "boxes",
          [](const Tool& t) { return nb::tuple(nb::cast(t.boxes)); },
          [](Tool& t, std::vector<Obb> boxes) { t.boxes = std::move(boxes); },
          "the boxes (Obb) in the tool frame [m], a tuple: assign a new sequence to change them")
      .def_prop_rw(
          "box_names",
          [](const Tool& t) { return nb::tuple(nb::cast(t.box_names)); },
          [](Tool& t, std::vector<std::string> names) { t.box_names = std::move(names); },
          "a name for each box, a tuple: assign a new sequence to change them")
      .def_rw("pose", &Tool::pose, "where the tool frame is (a Pose: position [m], orientation)")
      .def_rw("velocity", &Tool::velocity, "how the tool frame moves (a Twist: [m/s], [rad/s])")
      .def(
          "world_box",
          [](const Tool& tool, long i) {
            if (i < 0 || i >= static_cast<long>(tool.boxes.size()))
              throw nb::index_error(("box " + std::to_string(i) + ": the tool has boxes 0 to " +
                                     std::to_string(static_cast<long>(tool.boxes.size()) - 1))
                                        .c_str());
            return tool.world_box(static_cast<int>(i));
          },
          "i"_a, "Box i (0 to #boxes - 1) placed by the pose, in the world [m]; IndexError for another i.")
      .def("validate", [](const Tool& t) { validate(t); }, "Raises ValueError naming what is wrong with the tool.");
  m.def("make_probe", &make_probe, "shaft_length"_a = 0.15, "shaft_width"_a = 0.006, "tip_length"_a = 0.01,
        "tip_width"_a = 0.004,
        "A probe along the tool frame's -z axis [m]: a square shaft and a narrower square tip whose far end is at the "
        "tool origin. Boxes 'shaft' and 'tip'.");
  m.def("make_grasper", &make_grasper, "shaft_length"_a = 0.15, "shaft_width"_a = 0.008, "jaw_length"_a = 0.02,
        "jaw_width"_a = 0.003, "opening"_a = 0.006,
        "A grasper along -z [m]: a shaft and two jaws open by `opening` along x, their far ends at the origin.");

  nb::class_<Trajectory>(m, "Trajectory", "Keyframed poses: position linear, orientation slerp; held outside the keyframes.")
      .def(
          "__init__",
          [](Trajectory* self, const std::vector<double>& times, const std::vector<Pose>& poses) {
            if (times.size() != poses.size())
              throw std::invalid_argument("a trajectory needs one pose per time: got " + std::to_string(times.size()) +
                                          " times and " + std::to_string(poses.size()) + " poses");
            std::vector<Keyframe> keys;
            for (std::size_t k = 0; k < times.size(); ++k) keys.push_back({times[k], poses[k]});
            new (self) Trajectory(std::move(keys));
          },
          "times"_a, "poses"_a, "Times [s], strictly increasing, and a Pose at each.")
      .def("at", &Trajectory::at, "time"_a,
           "The pose at a time [s] (held before the first keyframe and after the last; ValueError for a time that "
           "is not finite).")
      .def("velocity", &Trajectory::velocity, "time"_a,
           "The Twist [m/s, rad/s] at a time [s] (the derivative of at(); zero outside the keyframes; ValueError for "
           "a time that is not finite).")
      .def_prop_ro("start", &Trajectory::start, "the first keyframe's time [s]")
      .def_prop_ro("end", &Trajectory::end, "the last keyframe's time [s]");

  // (the free queries check their box, tool and points, as the C++ functions, called per face in
  // the hot path, do not: a box validate() refuses gave distances, a NaN point nan or inf)
  m.def(
      "overlaps",
      [](const Obb& box, nb::handle a, nb::handle b, nb::handle c) {
        validate(box);
        return overlaps(box, finite3(a, "a"), finite3(b, "b"), finite3(c, "c"));
      },
      "box"_a, "a"_a, "b"_a, "c"_a,
      "Whether the closed box and the closed triangle (a, b, c) [m] share a point. ValueError for a box that "
      "Obb.validate refuses or a corner not finite.");
  m.def(
      "intersection_points",
      [](const Obb& box, nb::handle a, nb::handle b, nb::handle c) {
        validate(box);
        const IntersectionPoints p = intersection_points(box, finite3(a, "a"), finite3(b, "b"), finite3(c, "c"));
        Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> out(p.count, 3);
        for (int k = 0; k < p.count; ++k) out.row(k) = p.points[static_cast<std::size_t>(k)];
        return out;
      },
      "box"_a, "a"_a, "b"_a, "c"_a,
      "The points [m] (#P x 3, at most 18) where the box's surface and the triangle meet along the boundary of "
      "their intersection. ValueError as overlaps.");
  m.def(
      "distance",
      [](const Obb& box, nb::handle p) {
        validate(box);
        return distance(box, finite3(p, "point"));
      },
      "box"_a, "point"_a, "Distance [m] from a point to the closed box (0 inside). ValueError as overlaps.");
  const auto tool_distance = [](const Tool& tool, nb::handle p) {
    validate(tool);
    return distance(tool, finite3(p, "point"));
  };
  m.def("distance", tool_distance, "tool"_a, "point"_a,
        "Distance [m] from a point to the nearest of the tool's boxes (0 inside one), as C++ distance(tool, p). "
        "ValueError for a tool that validate refuses or a point not finite.");
  m.def("tool_distance", tool_distance, "tool"_a, "point"_a,
        "distance(tool, point) under its earlier name: distance [m] from a point to the nearest of the tool's boxes.");

  nb::class_<PySurfaceTree>(m, "_SurfaceTree")
      .def(
          "__init__",
          [](PySurfaceTree* self, const Model& model, const State& state, std::optional<Ids> ids,
             std::optional<IdRows> faces) {
            if (ids.has_value() != faces.has_value())
              throw std::invalid_argument("SurfaceTree: give both face_ids and faces, or neither (the rest mesh's boundary)");
            const std::optional<std::vector<BoundaryFace>> given =
                faces ? std::optional(faces_of(*ids, *faces)) : std::nullopt;
            python::ReleaseGil release;
            std::shared_lock model_guard(model.lock);
            std::lock_guard state_guard(state.lock);
            SurfaceTree tree = given ? SurfaceTree(model, state, *given) : SurfaceTree(model, state);
            new (self) PySurfaceTree();
            self->tree = std::move(tree);
            self->model = &model;
          },
          "model"_a, "state"_a, "face_ids"_a.none(), "faces"_a.none(), nb::keep_alive<1, 2>())
      .def(
          "refit",
          [](PySurfaceTree& t, const State& state) {
            python::ReleaseGil release;
            std::lock_guard guard(t.mutex);
            std::shared_lock model_guard(t.model->lock);
            std::lock_guard state_guard(state.lock);
            t.check(&state);
            t.tree.refit(state);
          },
          "state"_a)
      .def(
          "update",
          [](PySurfaceTree& t, const Model& model, const State& state, const Ids& removed_faces, const Ids& added_ids,
             const IdRows& added_faces, const SlotArray& removed, const SlotArray& moved, const SlotArray& added) {
            MeshChange change;
            change.removed_faces.assign(removed_faces.data(), removed_faces.data() + removed_faces.shape(0));
            change.added_faces = faces_of(added_ids, added_faces);
            ChangeMaps maps;
            maps.vertices = vertex_slots_of(removed, moved, added);
            python::ReleaseGil release;
            std::lock_guard guard(t.mutex);
            if (&model != t.model) throw std::invalid_argument("SurfaceTree.update: the tree is over another model");
            std::shared_lock model_guard(model.lock);
            std::lock_guard state_guard(state.lock);
            if (state.topology_id != model.topology_id)
              throw std::invalid_argument("SurfaceTree.update: the state is not sized for the model's topology (reset it first)");
            t.tree.update(model, change, maps, std::span<const double>(state.positions.data(), state.positions.size()));
          },
          "model"_a, "state"_a, "removed_faces"_a, "added_face_ids"_a, "added_faces"_a, "removed"_a, "moved"_a, "added"_a)
      .def(
          "query",
          [](const PySurfaceTree& t, const Obb& box) {
            validate(box);  // (a NaN box found nothing, in silence)
            std::vector<int> faces;
            {
              python::ReleaseGil release;
              std::lock_guard guard(t.mutex);
              std::shared_lock model_guard(t.model->lock);
              t.check();
              t.tree.query(box, faces);
            }
            return python::adopt(std::move(faces));
          },
          "box"_a)
      .def(
          "query_box",
          [](const PySurfaceTree& t, const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
            std::vector<int> faces;
            {
              python::ReleaseGil release;
              std::lock_guard guard(t.mutex);
              std::shared_lock model_guard(t.model->lock);
              t.check();
              t.tree.query(Eigen::AlignedBox3d(lo, hi), faces);
            }
            return python::adopt(std::move(faces));
          },
          "lo"_a, "hi"_a)
      .def_prop_ro("n_faces",
                   [](const PySurfaceTree& t) {
                     python::ReleaseGil release;
                     std::lock_guard guard(t.mutex);
                     return t.tree.n_faces();
                   })
      .def("faces",
           [](const PySurfaceTree& t) {
             std::vector<std::uint64_t> ids;
             std::vector<int> slots;
             {
               python::ReleaseGil release;
               std::lock_guard guard(t.mutex);
               std::shared_lock model_guard(t.model->lock);
               t.check();
               for (int f = 0; f < t.tree.n_faces(); ++f) {
                 ids.push_back(t.tree.face_id(f));
                 slots.insert(slots.end(), t.tree.face_vertices(f).begin(), t.tree.face_vertices(f).end());
               }
             }
             const std::size_t n = ids.size();
             return nb::make_tuple(python::adopt(std::move(ids), {n}), python::adopt(std::move(slots), {n, 3}));
           })
      .def("bounds",
           [](const PySurfaceTree& t) {
             Eigen::AlignedBox3d b;
             {
               python::ReleaseGil release;
               std::lock_guard guard(t.mutex);
               std::shared_lock model_guard(t.model->lock);
               t.check();
               b = t.tree.bounds();
             }
             return nb::make_tuple(Eigen::Vector3d(b.min()), Eigen::Vector3d(b.max()));
           })
      .def_prop_ro("depth",
                   [](const PySurfaceTree& t) {
                     python::ReleaseGil release;
                     std::lock_guard guard(t.mutex);
                     return t.tree.depth();
                   })
      .def(
          "validate",
          [](const PySurfaceTree& t, const State& state) {
            python::ReleaseGil release;
            std::lock_guard guard(t.mutex);
            std::shared_lock model_guard(t.model->lock);
            std::lock_guard state_guard(state.lock);
            t.check(&state);
            t.tree.validate(std::span<const double>(state.positions.data(), state.positions.size()));
          },
          "state"_a);

  nb::class_<ContactOptions>(m, "ContactOptions", "How an Interaction resolves the contact of a tool and the tissue.")
      .def(
          "__init__",
          [](ContactOptions* self, bool faces, int iterations, double max_face_depth, double refit_fraction, double rounding) {
            new (self) ContactOptions{faces, iterations, max_face_depth, refit_fraction, rounding};
          },
          "faces"_a = true, "iterations"_a = 2, "max_face_depth"_a = 0.5, "refit_fraction"_a = 0.25, "rounding"_a = 0.0)
      .def_rw("faces", &ContactOptions::faces, "Resolve box corners and edges against faces too (default True).")
      .def_rw("iterations", &ContactOptions::iterations, "Passes over the tool's boxes (default 2).")
      .def_rw("max_face_depth", &ContactOptions::max_face_depth,
              "A box reaching under a face deeper than this fraction of the face's longest edge did not come through "
              "it: the face is not pushed, its vertices are (dimensionless; default 0.5).")
      .def_rw("refit_fraction", &ContactOptions::refit_fraction,
              "The surface tree is refitted once the vertices may have moved more than this fraction of the tool's "
              "smallest half extent since its last refit (dimensionless; default 0.25).")
      .def_rw("rounding", &ContactOptions::rounding,
              "Radius [m] of the rounding of the tool's box edges and corners (default 0: sharp boxes).")
      .def("__repr__", [](const ContactOptions& o) {
        return "ContactOptions(faces=" + std::string(o.faces ? "True" : "False") + ", iterations=" + std::to_string(o.iterations) +
               ", max_face_depth=" + std::to_string(o.max_face_depth) + ", refit_fraction=" +
               std::to_string(o.refit_fraction) + ", rounding=" + std::to_string(o.rounding) + ")";
      });

  nb::class_<Interaction>(m, "_Interaction")
      .def(
          "__init__",
          [](Interaction* self, const Model& model, State& state, const Tool& tool, const ContactOptions& options) {
            new (self) Interaction(model, state, tool, options);
          },
          "model"_a, "state"_a, "tool"_a, "options"_a, nb::keep_alive<1, 2>(), nb::keep_alive<1, 3>(),
          nb::call_guard<python::ReleaseGil>())  // (it takes the model's and the state's locks)
      // (on a Multiresolution's mesh: _Multiresolution._interaction, which follows the mesh from its boundary on)
      // (every call that takes the interaction's mutex releases the GIL first: a thread's relax holds it)
      .def("set_pose", &Interaction::set_pose, "pose"_a, "velocity"_a = Twist{}, nb::call_guard<python::ReleaseGil>())
      .def_prop_ro(
          "tool",
          [](const Interaction& i) {  // a copy, taken under the interaction's mutex (set_pose writes it)
            python::ReleaseGil release;
            const auto guard = i.lock();
            return Tool(i.tool());
          },
          "the tool at its current pose (a copy: move it with set_pose)")
      .def(
          "collide",
          [](Interaction& self) {
            Contacts c;
            std::vector<std::uint64_t> face_ids;
            std::vector<int> face_vertices;
            {
              python::ReleaseGil release;
              self.collide();
              const auto guard = self.lock();  // (copied under the mutex: another thread's collide rewrites them)
              c = self.contacts();
              for (const int f : c.faces) {
                face_ids.push_back(self.tree().face_id(f));
                const std::array<int, 3>& v = self.tree().face_vertices(f);
                face_vertices.insert(face_vertices.end(), v.begin(), v.end());
              }
            }
            nb::dict d;
            d["faces"] = python::adopt(std::move(c.faces), {c.face_box.size()});
            d["face_box"] = python::adopt(std::vector<int>(c.face_box), {c.face_box.size()});
            std::vector<double> points;
            for (const Vector3d& p : c.points) points.insert(points.end(), p.data(), p.data() + 3);
            d["points"] = python::adopt(std::move(points), {c.points.size(), 3});
            d["point_entry"] = python::adopt(std::move(c.point_entry), {c.points.size()});
            d["face_ids"] = python::adopt(std::move(face_ids), {c.face_box.size()});
            d["face_vertices"] = python::adopt(std::move(face_vertices), {c.face_box.size(), 3});
            return d;
          })
      .def("relax", &Interaction::relax, "options"_a, nb::call_guard<python::ReleaseGil>())
      .def("refit", &Interaction::refit, nb::call_guard<python::ReleaseGil>())
      .def_prop_ro("options",
                   [](const Interaction& self) {
                     python::ReleaseGil release;
                     const auto guard = self.lock();  // (set_options writes them under the mutex)
                     return ContactOptions(self.options());
                   })
      .def("set_options", &Interaction::set_options, "options"_a, nb::call_guard<python::ReleaseGil>())
      .def_prop_ro("contact",
                   [](const Interaction& self) {
                     ContactResult r;
                     {
                       python::ReleaseGil release;
                       const auto guard = self.lock();  // (relax writes it under the mutex)
                       r = self.contact();
                     }
                     return contact_dict(r);
                   })
      .def_prop_ro("force", [](const Interaction& self) {
        python::ReleaseGil release;
        return self.force();
      })
      .def_prop_ro("torque", [](const Interaction& self) {
        python::ReleaseGil release;
        return self.torque();
      })
      .def_prop_ro("n_faces", [](const Interaction& self) {
        python::ReleaseGil release;
        const auto guard = self.lock();  // (update() changes the tree, in the thread that refines)
        return self.tree().n_faces();
      });

  nb::class_<ToolRefinement>(m, "_ToolRefinement")
      .def(
          "__init__",
          [](ToolRefinement* self, PyMultires& multires, double h_min, double h_max, double slope, double merge_fraction,
             int max_points, double release_distance, int adapt_interval, double hysteresis, double contact_radius,
             int ring_sweeps, double min_edge_fraction, bool refine, bool coarsen) {
            ToolRefinementOptions o;
            o.ring_sweeps = ring_sweeps;
            o.contact_radius = contact_radius;
            o.h_min = h_min, o.h_max = h_max, o.slope = slope, o.merge_fraction = merge_fraction;
            o.max_points = max_points, o.release_distance = release_distance, o.adapt_interval = adapt_interval;
            o.adapt.hysteresis = hysteresis;
            o.adapt.min_edge_fraction = min_edge_fraction;
            o.adapt.refine = refine, o.adapt.coarsen = coarsen;
            python::ReleaseGil release;  // (it reads the Multiresolution under its mutex)
            new (self) ToolRefinement(multires.multires, o);
          },
          "multires"_a, "h_min"_a, "h_max"_a, "slope"_a, "merge_fraction"_a, "max_points"_a, "release_distance"_a,
          "adapt_interval"_a, "hysteresis"_a, "contact_radius"_a, "ring_sweeps"_a, "min_edge_fraction"_a, "refine"_a,
          "coarsen"_a, nb::keep_alive<1, 2>())
      .def(
          "update",
          [](ToolRefinement& self, const Interaction& interaction, long max_operations, double max_us) {
            Budget b;
            if (max_operations >= 0) b.max_operations = max_operations;
            b.max_microseconds = max_us;
            b.interrupted = python::python_interrupt();
            ToolRefinementStats s;
            {
              python::ReleaseGil release;
              s = self.update(interaction, b);
            }
            if (s.interrupted) python::raise_interrupt();
            nb::dict d;
            d["points"] = stats_dict(s.points);
            d["released"] = stats_dict(s.released);
            d["adapted"] = stats_dict(s.adapted);
            d["adapt_ran"] = s.adapt_ran;
            d["merged"] = s.merged;
            d["microseconds"] = s.microseconds;
            return d;
          },
          "interaction"_a, "max_operations"_a, "max_microseconds"_a)
      .def_prop_ro("inserted", [](const ToolRefinement& self) {
        std::vector<std::uint64_t> ids;
        {
          python::ReleaseGil release;  // (update() holds the refinement's mutex)
          ids = self.inserted();
        }
        return array_of(ids);
      })
      .def_prop_ro("release_distance", [](const ToolRefinement& self) { return self.options().release_distance; });

  m.def(
      "_run_contact_loop",
      [](Interaction& interaction, const Trajectory& path, ToolRefinement* refinement, double until,
         const std::string& integrator, long max_operations, double max_us) {
        LoopOptions o;
        o.until = until;
        o.integrator = integrator_from_name(integrator);
        if (max_operations >= 0) o.refinement_budget.max_operations = max_operations;
        o.refinement_budget.max_microseconds = max_us;
        o.interrupted = python::python_interrupt();
        LoopRecord r;
        bool interrupted = false;
        {
          python::ReleaseGil release;
          try {
            r = run_contact_loop(interaction, path, refinement, o);
          } catch (const Interrupted&) {
            interrupted = true;
          }
        }
        if (interrupted) python::raise_interrupt();
        nb::dict d;
        d["time"] = array_of(r.time);
        d["dt"] = array_of(r.dt);
        d["collision_us"] = array_of(r.collision_us);
        d["refinement_us"] = array_of(r.refinement_us);
        d["locked_us"] = array_of(r.locked_us);
        d["relaxation_us"] = array_of(r.relaxation_us);
        d["vertices"] = array_of(r.vertices);
        d["tets"] = array_of(r.tets);
        d["force"] = python::adopt(std::vector<double>(r.force), {r.size(), 3});
        d["contact_faces"] = array_of(r.contact_faces);
        return d;
      },
      "interaction"_a, "path"_a, "refinement"_a.none(), "until"_a, "integrator"_a, "max_operations"_a,
      "max_microseconds"_a,
      "Iterations of the tool at path, collision, refinement (refinement may be None) and one stable step, until the "
      "state's time reaches until [s]; per-iteration records as arrays (times [s], phases [us], counts, forces [N]).");
}

}  // namespace viscera
