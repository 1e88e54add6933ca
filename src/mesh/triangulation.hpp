// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Internal to src/mesh/: the CGAL triangulation behind LiveMesh, shared by the live mesh and the
// refinement policies (which walk its cells).

#include <array>
#include <cstdint>
#include <span>
#include <unordered_map>
#include <vector>

#include <CGAL/Delaunay_triangulation_3.h>
#include <CGAL/Delaunay_triangulation_cell_base_3.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Triangulation_cell_base_with_info_3.h>
#include <CGAL/Triangulation_vertex_base_with_info_3.h>

#include "viscera/id_map.hpp"
#include "viscera/live_mesh.hpp"

namespace viscera::mesh {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;

struct VertexInfo {
  std::uint64_t id = kNoId;
  bool reference = false;
};
struct CellInfo {
  std::uint64_t id = kNoId;  // the simulated tet's id; kNoId outside
  bool inside = false;       // simulated (in the domain)
};

using VertexBase = CGAL::Triangulation_vertex_base_with_info_3<VertexInfo, Kernel>;
using CellBase = CGAL::Triangulation_cell_base_with_info_3<CellInfo, Kernel, CGAL::Delaunay_triangulation_cell_base_3<Kernel>>;
using Tds = CGAL::Triangulation_data_structure_3<VertexBase, CellBase>;
using Delaunay = CGAL::Delaunay_triangulation_3<Kernel, Tds>;
using Vertex_handle = Delaunay::Vertex_handle;
using Cell_handle = Delaunay::Cell_handle;
using Facet = Delaunay::Facet;

// a face by its sorted vertex ids
using FaceKey = std::array<std::uint64_t, 3>;
struct FaceKeyHash {
  std::size_t operator()(const FaceKey& k) const {
    std::uint64_t h = k[0] * 0x9E3779B97F4A7C15ull;
    h ^= k[1] + 0x9E3779B97F4A7C15ull + (h << 6) + (h >> 2);
    h ^= k[2] + 0x9E3779B97F4A7C15ull + (h << 6) + (h >> 2);
    return static_cast<std::size_t>(h);
  }
};

// boundary faces by key (sorted, each once) -> outward face (vertex ids)
using FaceList = std::vector<std::pair<FaceKey, BoundaryFace>>;

// what an insertion and a removal keep between calls (so that one allocates only when it is larger
// than any before): the conflict zone, the cells made, the boundary faces before and after
struct Outer {  // a cell outside a hole, and its facet on the hole's boundary
  Cell_handle cell;
  int index;
  bool inside;
};
struct Saved {  // a cell of a removed vertex's star
  std::array<std::uint64_t, 4> key;  // sorted vertex ids (kNoId for the infinite vertex)
  CellInfo info;
  std::array<Eigen::Vector3d, 4> corners;
  bool finite;
};
struct Scratch {
  std::vector<Cell_handle> cells, created, gone;
  std::vector<Vertex_handle> group;                   // a removal's vertices
  std::vector<std::pair<Point, VertexInfo>> removed;  // and what it takes out, for a rollback
  std::vector<Facet> hole, internal;
  std::vector<Outer> outer;
  std::vector<Saved> saved;
  FaceList before, after;
  std::vector<std::pair<std::array<std::uint64_t, 4>, Cell_handle>> keyed;  // cells by their sorted vertex ids
};

inline Eigen::Vector3d to_eigen(const Point& p) { return {p.x(), p.y(), p.z()}; }
inline Point to_point(const Eigen::Vector3d& x) { return {x[0], x[1], x[2]}; }

}  // namespace viscera::mesh

namespace viscera {

struct LiveMesh::Impl {
  mesh::Delaunay dt;
  LiveMeshOptions options;
  IdMap<mesh::Vertex_handle> vertices;                                        // id -> vertex, domain vertices
  IdMap<mesh::Cell_handle> tets;                                              // id -> inside cell
  std::unordered_map<mesh::FaceKey, std::uint64_t, mesh::FaceKeyHash> faces;  // boundary faces -> id
  std::uint64_t next_vertex_id = 0, next_tet_id = 0, next_face_id = 0;
  mesh::Cell_handle hint;
  Counters counters;
  int n_inside = 0;
  double volume = 0.0;
  MeshChange initial;
  std::vector<mesh::Scratch> scratch;  // one per split depth (0 .. options.max_split_depth), for insert and remove

  bool inside(mesh::Cell_handle c) const { return !dt.is_infinite(c) && c->info().inside; }
  // inserts x; a split point (depth > 0) lies on the boundary face of split_cell. In refinement mode
  // (Delaunay refinement's circumcentres) a point that encroaches on a boundary face (lies in its
  // diametral ball), or lies outside the domain with a conflict zone that reaches a boundary face,
  // splits that face instead; otherwise a point outside is refused
  // (min_edge: the shortest new edge allowed [m], above options.min_edge_length)
  InsertResult insert(const Eigen::Vector3d& x, int depth, mesh::Cell_handle split_cell, bool refinement, double min_edge);
  RemoveResult remove(std::span<const std::uint64_t> ids);  // together: one check of the domain, after the last
};

}  // namespace viscera
