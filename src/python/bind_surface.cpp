// SPDX-License-Identifier: GPL-3.0-or-later
// Python bindings of the surface mesher and of tet quality (module viscera._viscera).

#include "bind_surface.hpp"

#include <string>

#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "convert.hpp"
#include "interrupt.hpp"
#include "viscera/quality.hpp"
#include "viscera/surface_mesh.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace viscera;
using namespace viscera::python;

namespace {

SurfaceMesh to_surface(nb::handle vertices, nb::handle faces) {
  return SurfaceMesh{to_reals<3>(vertices, "vertices"), to_indices<3>(faces, "faces")};
}

// a checked 3-vector of real numbers [m]
Eigen::Vector3d to_point(nb::handle obj, const std::string& what) {
  const nb::object array = as_array(obj, 0, what, "3 real numbers");
  if (nb::cast<long long>(array.attr("size")) != 3)
    throw std::invalid_argument(what + " must be 3 real numbers (a point), got shape " + text_of(array.attr("shape")));
  const auto rows = to_reals<3>(array.attr("reshape")(1, 3), what);
  if (!rows.allFinite()) throw std::invalid_argument(what + " is not finite (a point [m])");
  return rows.row(0).transpose();
}

}  // namespace

void bind_surface(nb::module_& m) {
  m.def(
      "check_surface",
      [](nb::handle vertices, nb::handle faces, bool allow_self_intersections) {
        const SurfaceMesh surface = to_surface(vertices, faces);
        python::ReleaseGil release;
        return check_surface(surface, allow_self_intersections);
      },
      "vertices"_a, "faces"_a, "allow_self_intersections"_a = false,
      "Raises ValueError with one line saying what keeps a triangle surface ((#V, 3) coordinates [m], (#F, 3) "
      "integer vertex indices) from bounding a solid: empty, a non-finite coordinate, an index out of range, a "
      "degenerate face, a triangle given twice, not closed (open edges), not manifold (edges of three or more "
      "faces, vertices where fans of faces meet), not consistently oriented, self-intersecting, no enclosed "
      "volume, or pieces oriented against their nesting. Inward-oriented surfaces pass. Returns the warnings: "
      "with allow_self_intersections, the sentence about crossing faces instead of the error.");

  m.def(
      "mesh_surface",
      [](nb::handle vertices, nb::handle faces, double edge_length, double radius_edge_bound, double facet_distance,
         double facet_angle_deg, double scale, bool allow_self_intersections) {
        const SurfaceMesh surface = to_surface(vertices, faces);
        const SurfaceMeshOptions options{edge_length,     radius_edge_bound, facet_distance,
                                         facet_angle_deg, scale,             allow_self_intersections};
        const InterruptCallback interrupted = python_interrupt();
        return interruptible([&] { return mesh_surface(surface, options, interrupted); });
      },
      "vertices"_a, "faces"_a, "edge_length"_a, "radius_edge_bound"_a = 2.0, "facet_distance"_a = 0.0,
      "facet_angle_deg"_a = 25.0, "scale"_a = 1.0, "allow_self_intersections"_a = false,
      "The TetMesh of the solid that a closed triangle surface bounds (CGAL Mesh_3 Delaunay refinement; the GIL "
      "released). vertices (#V, 3) are scaled by scale first; edge_length [m] bounds the tets' circumradii and the "
      "boundary facets' surface Delaunay balls (where facet_distance asks for no more, edges come out near it: a "
      "median of 0.9 to 1.4 times it at facet_distance = edge_length / 10; curved parts and creases get shorter ones, "
      "a median of 0.2 to 0.6 times it at the default facet_distance); radius_edge_bound "
      "(>= 2) bounds circumradius / shortest edge; facet_distance [m] bounds the distance from a boundary facet to "
      "the surface (0: edge_length / 50); facet_angle_deg (<= 30) is the smallest boundary facet angle. Sharp "
      "creases are not protected: they are cut within about facet_distance. Every vertex has weight zero, and the "
      "result is checked to be the Delaunay tetrahedralisation of its vertices (RuntimeError otherwise). "
      "With allow_self_intersections, a surface whose faces cross is meshed anyway (a small fold becomes a small "
      "defect of the boundary). Deterministic. ValueError on bad options (naming the option), a bad surface (see check_surface), or an "
      "edge_length that would make more than 5e6 tets. Ctrl-C stops it within about 50 ms (KeyboardInterrupt).");

  nb::class_<DelaunayReproduction>(m, "DelaunayReproduction",
                                   "What the Delaunay triangulation of a tet mesh's vertices reproduces of it.")
      .def_ro("tets", &DelaunayReproduction::tets, "tets of the mesh")
      .def_ro("tets_found", &DelaunayReproduction::tets_found, "of them, cells of the Delaunay triangulation")
      .def_ro("boundary_faces", &DelaunayReproduction::boundary_faces, "boundary triangles of the mesh")
      .def_ro("boundary_faces_found", &DelaunayReproduction::boundary_faces_found,
              "of them, facets of the Delaunay triangulation")
      .def_prop_ro("all_tets", &DelaunayReproduction::all_tets, "every tet is a Delaunay cell")
      .def_prop_ro("boundary", &DelaunayReproduction::boundary, "every boundary triangle is a Delaunay facet")
      .def("__repr__", [](const DelaunayReproduction& d) {
        return "DelaunayReproduction(tets " + std::to_string(d.tets_found) + "/" + std::to_string(d.tets) +
               ", boundary faces " + std::to_string(d.boundary_faces_found) + "/" + std::to_string(d.boundary_faces) +
               ")";
      });
  m.def("delaunay_reproduction", &delaunay_reproduction, "mesh"_a, nb::call_guard<python::ReleaseGil>(),
        "How many tets and boundary triangles of a (valid) TetMesh are cells and facets of the Delaunay "
        "triangulation of its vertices (CGAL, exact predicates). Where points are cospherical several "
        "tetrahedralisations are Delaunay and CGAL's symbolic perturbation picks one: a mesh that split such ties "
        "otherwise (box's mirrored lattice) reproduces only in part.");

  nb::class_<TetQuality>(m, "TetQuality", "Shape quality of a mesh's tets.")
      .def_ro("min_dihedral_deg", &TetQuality::min_dihedral_deg, "smallest dihedral angle [degrees]")
      .def_ro("max_dihedral_deg", &TetQuality::max_dihedral_deg, "largest dihedral angle [degrees]")
      .def_ro("max_radius_edge", &TetQuality::max_radius_edge, "largest circumradius / shortest edge (dimensionless)")
      .def("as_dict", [](const TetQuality& q) {
        nb::dict d;
        d["min_dihedral_deg"] = q.min_dihedral_deg;
        d["max_dihedral_deg"] = q.max_dihedral_deg;
        d["max_radius_edge"] = q.max_radius_edge;
        return d;
      }, "The three figures as a dict.")
      .def("__repr__", [](const TetQuality& q) {
        return "TetQuality(min_dihedral_deg=" + std::to_string(q.min_dihedral_deg) +
               ", max_dihedral_deg=" + std::to_string(q.max_dihedral_deg) +
               ", max_radius_edge=" + std::to_string(q.max_radius_edge) + ")";
      });
  m.def("tet_quality", &tet_quality, "mesh"_a, nb::call_guard<python::ReleaseGil>(),
        "Smallest and largest dihedral angle [degrees] and largest circumradius / shortest edge over a TetMesh's "
        "tets (ValueError without tets or with an index out of range).");
  // a function of one tet's corners, taking them as Python points (each refused, by name, unless 3 finite reals)
  const auto of_corners = [](auto f) {
    return [f](nb::handle a, nb::handle b, nb::handle c, nb::handle d) {
      return f(to_point(a, "a"), to_point(b, "b"), to_point(c, "c"), to_point(d, "d"));
    };
  };
  m.def(
      "radius_edge_ratio", of_corners(radius_edge_ratio),
      "a"_a, "b"_a, "c"_a, "d"_a,
      "Circumradius / shortest edge of the tet (a, b, c, d), four 3-vectors [m]: sqrt(6)/4 for a regular tet, inf "
      "for a flat one.");
  m.def(
      "dihedral_angles_deg", of_corners(dihedral_angles_deg),
      "a"_a, "b"_a, "c"_a, "d"_a,
      "The six interior dihedral angles [degrees] of the tet (a, b, c, d), four 3-vectors [m], at its edges (a,b), "
      "(a,c), (a,d), (b,c), (b,d), (c,d): acos(1/3) = 70.53 each for a regular tet, near 0 or 180 for slivers.");
  m.def(
      "circumcentre", of_corners(circumcentre),
      "a"_a, "b"_a, "c"_a, "d"_a,
      "The centre [m] of the sphere through a, b, c, d (four 3-vectors [m]); not finite for a flat tet.");
}
