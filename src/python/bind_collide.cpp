// SPDX-License-Identifier: GPL-3.0-or-later
// Bindings of tools (tool.hpp), the box-triangle queries (collide.hpp), the contact response
// (contact.hpp) and the split step of a tissue and a tool (interaction.hpp). Quaternions are
// (w, x, y, z) arrays; every length in metres.

#include "bind_collide.hpp"

#include <string>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "convert.hpp"
#include "viscera/collide.hpp"
#include "viscera/contact.hpp"
#include "viscera/interaction.hpp"
#include "viscera/tool.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace viscera {

namespace {

using Eigen::Vector3d;
using Eigen::Vector4d;

Eigen::Quaterniond quaternion_of(const Vector4d& wxyz) { return {wxyz(0), wxyz(1), wxyz(2), wxyz(3)}; }
Vector4d wxyz_of(const Eigen::Quaterniond& q) { return {q.w(), q.x(), q.y(), q.z()}; }

nb::dict contact_dict(const ContactResult& c) {
  nb::dict d;
  d["force"] = c.force;
  d["torque"] = c.torque;
  d["impulse"] = c.impulse;
  d["vertices"] = c.vertices;
  d["faces"] = c.faces;
  d["max_depth"] = c.max_depth;
  return d;
}

}  // namespace

void bind_collide(nb::module_& m) {
  nb::class_<Obb>(m, "Obb", "An oriented box: centre [m], axes (3 x 3, columns orthonormal and right-handed), "
                            "half_extents [m].")
      .def(
          "__init__",
          [](Obb* self, const Vector3d& centre, const Eigen::Matrix3d& axes, const Vector3d& half_extents) {
            new (self) Obb{centre, axes, half_extents};
          },
          "centre"_a = Vector3d::Zero(), "axes"_a = Eigen::Matrix3d::Identity(), "half_extents"_a = Vector3d::Zero())
      .def_rw("centre", &Obb::centre)
      .def_rw("axes", &Obb::axes)
      .def_rw("half_extents", &Obb::half_extents)
      .def("contains", &Obb::contains, "point"_a, "Whether the closed box holds the point [m].")
      .def("corner", &Obb::corner, "k"_a, "Corner k (0..7; bit a set: + half extent along axis a) [m].")
      .def("__repr__", [](const Obb& b) {
        return "Obb(centre=" + python::text_of(nb::cast(b.centre)) + ", half_extents=" + python::text_of(nb::cast(b.half_extents)) + ")";
      });

  nb::class_<Pose>(m, "Pose", "A rigid motion: world = orientation * tool + position; position [m], orientation a "
                              "unit quaternion (w, x, y, z).")
      .def(
          "__init__",
          [](Pose* self, const Vector3d& position, const Vector4d& orientation) {
            new (self) Pose{position, quaternion_of(orientation)};
          },
          "position"_a = Vector3d::Zero(), "orientation"_a = Vector4d(1, 0, 0, 0))
      .def_rw("position", &Pose::position)
      .def_prop_rw(
          "orientation", [](const Pose& p) { return wxyz_of(p.orientation); },
          [](Pose& p, const Vector4d& q) { p.orientation = quaternion_of(q); })
      .def("apply", &Pose::apply, "point"_a, "The world position [m] of a point given in the tool frame [m].");

  nb::class_<Twist>(m, "Twist", "A rigid body's velocity: linear [m/s] of its frame's origin, angular [rad/s], world axes.")
      .def(
          "__init__", [](Twist* self, const Vector3d& linear, const Vector3d& angular) { new (self) Twist{linear, angular}; },
          "linear"_a = Vector3d::Zero(), "angular"_a = Vector3d::Zero())
      .def_rw("linear", &Twist::linear)
      .def_rw("angular", &Twist::angular);

  nb::class_<Tool>(m, "Tool", "A rigid instrument: boxes in the tool frame, placed by pose, moving with velocity.")
      .def(nb::init<>())
      .def_rw("boxes", &Tool::boxes)
      .def_rw("box_names", &Tool::box_names)
      .def_rw("pose", &Tool::pose)
      .def_rw("velocity", &Tool::velocity)
      .def("world_box", &Tool::world_box, "i"_a, "Box i placed by the pose.")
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
      .def("at", &Trajectory::at, "time"_a, "The pose at a time [s].")
      .def("velocity", &Trajectory::velocity, "time"_a, "The Twist at a time [s] (the derivative of at()).")
      .def_prop_ro("start", &Trajectory::start)
      .def_prop_ro("end", &Trajectory::end);

  m.def("overlaps", nb::overload_cast<const Obb&, const Vector3d&, const Vector3d&, const Vector3d&>(&overlaps), "box"_a,
        "a"_a, "b"_a, "c"_a, "Whether the closed box and the closed triangle (a, b, c) [m] share a point.");
  m.def(
      "intersection_points",
      [](const Obb& box, const Vector3d& a, const Vector3d& b, const Vector3d& c) {
        const IntersectionPoints p = intersection_points(box, a, b, c);
        Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> out(p.count, 3);
        for (int k = 0; k < p.count; ++k) out.row(k) = p.points[static_cast<std::size_t>(k)];
        return out;
      },
      "box"_a, "a"_a, "b"_a, "c"_a,
      "The points [m] (#P x 3, at most 18) where the box's surface and the triangle meet along the boundary of "
      "their intersection.");
  m.def("distance", nb::overload_cast<const Obb&, const Vector3d&>(&distance), "box"_a, "point"_a,
        "Distance [m] from a point to the closed box (0 inside).");
  m.def("tool_distance", nb::overload_cast<const Tool&, const Vector3d&>(&distance), "tool"_a, "point"_a,
        "Distance [m] from a point to the nearest of the tool's boxes (0 inside one).");

  nb::class_<ContactOptions>(m, "ContactOptions")
      .def(nb::init<>())
      .def_rw("faces", &ContactOptions::faces, "Resolve box corners and edges against faces too (default True).")
      .def_rw("iterations", &ContactOptions::iterations, "Passes over the tool's boxes (default 2).");

  nb::class_<Interaction>(m, "_Interaction")
      .def(
          "__init__",
          [](Interaction* self, const Model& model, State& state, const Tool& tool, const ContactOptions& options) {
            new (self) Interaction(model, state, tool, options);
          },
          "model"_a, "state"_a, "tool"_a, "options"_a, nb::keep_alive<1, 2>(), nb::keep_alive<1, 3>())
      .def(
          "__init__",
          [](Interaction* self, const Model& model, State& state, const Tool& tool, const ContactOptions& options,
             const nb::ndarray<const std::uint64_t, nb::ndim<1>, nb::c_contig>& ids,
             const nb::ndarray<const std::uint64_t, nb::ndim<2>, nb::c_contig>& vertices) {
            if (vertices.shape(0) != ids.shape(0) || vertices.shape(1) != 3)
              throw std::invalid_argument("faces: one row of 3 vertex ids per face id");
            std::vector<BoundaryFace> faces(ids.shape(0));
            for (std::size_t f = 0; f < faces.size(); ++f)
              faces[f] = {ids(f), {vertices(f, 0), vertices(f, 1), vertices(f, 2)}};
            new (self) Interaction(model, state, tool, faces, options);
          },
          "model"_a, "state"_a, "tool"_a, "options"_a, "face_ids"_a, "face_vertices"_a, nb::keep_alive<1, 2>(),
          nb::keep_alive<1, 3>())
      .def("set_pose", &Interaction::set_pose, "pose"_a, "velocity"_a = Twist{})
      .def_prop_ro("tool", &Interaction::tool)
      .def(
          "collide",
          [](Interaction& self) {
            Contacts c;
            {
              nb::gil_scoped_release release;
              c = self.collide();
            }
            nb::dict d;
            d["faces"] = python::adopt(std::move(c.faces), {c.face_box.size()});
            d["face_box"] = python::adopt(std::vector<int>(c.face_box), {c.face_box.size()});
            std::vector<double> points;
            for (const Vector3d& p : c.points) points.insert(points.end(), p.data(), p.data() + 3);
            d["points"] = python::adopt(std::move(points), {c.points.size(), 3});
            return d;
          })
      .def("relax", &Interaction::relax, "options"_a, nb::call_guard<nb::gil_scoped_release>())
      .def_prop_ro("contact", [](const Interaction& self) { return contact_dict(self.contact()); })
      .def_prop_ro("force", &Interaction::force)
      .def_prop_ro("torque", &Interaction::torque)
      .def_prop_ro("n_faces", [](const Interaction& self) { return self.tree().n_faces(); });
}

}  // namespace viscera
