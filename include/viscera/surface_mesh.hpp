// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The initial (coarse) tetrahedral mesh of a body given by its closed boundary surface.

#include <cstddef>
#include <string>
#include <vector>

#include "viscera/interrupt.hpp"
#include "viscera/tet_mesh.hpp"

namespace viscera {

// A triangle surface: #V by 3 vertex coordinates [m] and #F by 3 vertex indices, one row a triangle.
// Vertices that no face uses are allowed (and ignored).
struct SurfaceMesh {
  Vertices vertices;
  Faces faces;
};

// Throws std::invalid_argument with a one-line message saying what is wrong with the surface as the
// boundary of a solid, the first of: empty (no vertex or no face); a non-finite coordinate (which
// vertex); a face index out of range; a degenerate face (a repeated index, or three collinear corners:
// zero area, decided exactly); the same triangle twice; not closed (how many boundary edges, the first
// one's endpoints); not manifold (edges of more than two faces, vertices whose faces form more than
// one fan); not consistently oriented (two faces traversing their shared edge the same way);
// self-intersecting (how many pairs of faces cross, counted up to 1000, and where the first pair
// crosses); zero enclosed volume; pieces oriented against their nesting (an outer piece inward while
// another faces out, a cavity oriented like its container). A consistently inward-oriented surface
// passes (mesh_surface flips it).
// With allow_self_intersections, crossing faces are no error: the sentence about them is returned
// (the only warning there is; empty when the faces do not cross).
// Work and memory are O(#F log #F); a surface so tangled that the pairs of faces with overlapping
// bounding boxes exceed max(1e7, 100 #F) is refused as such rather than checked pair by pair.
std::vector<std::string> check_surface(const SurfaceMesh& surface, bool allow_self_intersections = false);

// Signed volume [m^3] enclosed by the faces (divergence theorem): positive for outward-oriented
// closed surfaces, negative for inward-oriented ones; a cavity oriented inward subtracts.
// Checks the indices (std::invalid_argument), nothing more.
double enclosed_volume(const SurfaceMesh& surface);

struct SurfaceMeshOptions {
  // The size bound [m] given to the mesher: the largest circumradius of a tet (Mesh_3's cell_size)
  // and the largest radius of a boundary facet's surface Delaunay ball (facet_size). Where
  // facet_distance asks for no more, edges come out near it (a median of 0.9 to 1.4 times it on the
  // bodies tried, at facet_distance = edge_length / 10); curved parts and creases get shorter ones
  // (at the default facet_distance a median of 0.2 to 0.6 times it, the shortest about 0.03 times).
  double edge_length = 0.0;
  // The largest circumradius / shortest edge ratio of a tet (cell_radius_edge_ratio); at least 2,
  // where Delaunay refinement is guaranteed to end.
  double radius_edge_bound = 2.0;
  // The largest distance [m] between a boundary facet's circumcentre and the input surface
  // (facet_distance); 0 for the default, edge_length / 50 (which keeps the volume within about 1% on
  // smooth organs). At least edge_length / 1000.
  double facet_distance = 0.0;
  // The smallest angle [degrees] of a boundary facet (facet_angle), in (0, 30].
  double facet_angle_deg = 25.0;
  // A factor applied to the surface's coordinates before meshing (e.g. 0.01 for a file in cm).
  double scale = 1.0;
  // Mesh a surface whose faces cross (check_surface's warning) instead of refusing it. Mesh_3 decides
  // inside and outside by counting crossings of rays, so a small fold of the surface becomes a small
  // defect of the mesh's boundary there; every other check still applies.
  bool allow_self_intersections = false;
};

// The largest number of tets mesh_surface makes: an edge_length that the surface's volume or area says
// would give more is refused up front (std::invalid_argument).
inline constexpr double kMaxSurfaceMeshTets = 5e6;

// Tetrahedralises the solid bounded by a closed surface with CGAL's Mesh_3 (Delaunay refinement):
// checks the options (std::invalid_argument naming the option) and the surface (check_surface, after
// scaling), then meshes it with the criteria above, without sliver perturbation, exudation, Lloyd or
// ODT smoothing and without protection of sharp features, so that every vertex keeps weight zero and
// the result is a plain Delaunay tetrahedralisation of its vertices (checked: std::runtime_error if a
// tet is not a cell of the Delaunay triangulation of the output vertices). Sharp creases are not kept
// exactly: they are cut within about facet_distance. Returns the tets inside the surface, positively
// oriented, and the vertices they use. Deterministic: the same input gives the same mesh.
// The scaled surface must lie within 1e6 m of the origin and measure 1e-6 to 1e6 m across;
// coordinates below 1e-100 m are taken as 0.
// `interrupted` (if given) stops the call with Interrupted, nothing returned: Mesh_3 takes no
// callback, only a flag it reads between two of its refinement steps, so while it runs a thread of the
// call's own polls the callback every 20 ms and sets that flag (the callback must be safe to call
// from another thread; the Python bindings' reads an atomic); it is polled in the call's thread
// between the other phases (the surface's checks, the output's).
TetMesh mesh_surface(const SurfaceMesh& surface, const SurfaceMeshOptions& options,
                     const InterruptCallback& interrupted = {});

// How much of a tet mesh the Delaunay triangulation of its vertices (CGAL, exact predicates)
// reproduces: the tets that are cells of it and the boundary triangles that are facets of it.
struct DelaunayReproduction {
  std::size_t tets = 0, tets_found = 0;
  std::size_t boundary_faces = 0, boundary_faces_found = 0;
  bool all_tets() const { return tets_found == tets; }
  bool boundary() const { return boundary_faces_found == boundary_faces; }
};
// Indices are checked (std::invalid_argument); mesh should validate.
DelaunayReproduction delaunay_reproduction(const TetMesh& mesh);

}  // namespace viscera
