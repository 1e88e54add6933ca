// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The live rest mesh: a Delaunay tetrahedralisation kept alive by CGAL (in src/mesh/ only), whose
// simulated tets (the domain) are refined by point insertion (Bowyer-Watson, through the conflict
// zone) and coarsened by vertex removal (Delaunay re-triangulation of the hole), each operation
// turned into a change record (change.hpp).
//
// The triangulation covers the convex hull of the points; its cells are inside the domain or outside
// (in the concavities, or infinite), and only the inside ones are simulated. Every operation keeps
// the domain exactly (its volume to rounding): an insertion whose conflict zone would destroy a
// boundary face splits that face instead (Shewchuk's Delaunay refinement), and a removal whose new
// cells would straddle the boundary is rolled back. The vertices the mesh started with are reference
// vertices, never removed.

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "viscera/change.hpp"
#include "viscera/model.hpp"
#include "viscera/tet_mesh.hpp"

namespace viscera {

struct LiveMeshOptions {
  // No insertion creates an edge shorter than this [m]; the stable explicit step shrinks with the
  // shortest edge (as h^2 with the paper's damping), so this bounds how small the step can get.
  // 0 means 1e-3 of the diagonal of the mesh's bounding box.
  double min_edge_length = 0.0;
  // A boundary split that would itself destroy another boundary face splits that one instead, up to
  // this depth; deeper, the insertion is refused.
  int max_split_depth = 4;
};

enum class InsertStatus {
  inserted,          // at the point given
  split,             // the point would have destroyed a boundary face: that face was split instead
  outside,           // refused: the point is outside the domain
  duplicate,         // refused: a vertex is there already
  too_close,         // refused: an edge would be shorter than min_edge_length
  boundary_conflict,  // refused: no split keeps the boundary (deeper than max_split_depth, or degenerate)
  flat,               // refused: a new tet would be (nearly) flat: volume below kFlatness l^3, l its longest
                      // edge (nearly coplanar points: the orientation of such a tet is rounding)
};
enum class RemoveStatus {
  removed,
  reference,         // refused: a reference vertex (of the initial mesh) is never removed
  unknown,           // refused: no vertex with that id
  boundary_conflict,  // refused (rolled back): the re-triangulated hole would not keep the domain
  flat,               // refused (rolled back): a new tet would be (nearly) flat (see InsertStatus::flat)
};

// The flatness bound of a new tet: volume >= kFlatness * (longest edge)^3 (a regular tet has 0.118).
inline constexpr double kFlatness = 1e-9;
const char* name(InsertStatus status);
const char* name(RemoveStatus status);

struct InsertResult {
  InsertStatus status = InsertStatus::outside;
  std::uint64_t vertex = kNoId;    // the new vertex's id when inserted or split
  Eigen::Vector3d point{0, 0, 0};  // where it went [m], rest configuration
  MeshChange change;               // empty when refused
  bool ok() const { return status == InsertStatus::inserted || status == InsertStatus::split; }
};
struct RemoveResult {
  RemoveStatus status = RemoveStatus::unknown;
  MeshChange change;
  bool ok() const { return status == RemoveStatus::removed; }
};

// Operations by outcome: what was done, and what was refused, by reason.
struct OperationCounts {
  long inserted = 0;  // points inserted where asked (or at a tet's circumcentre)
  long split = 0;     // boundary faces split instead
  long removed = 0;   // vertices removed
  long refused = 0;   // operations refused, by the reasons below
  long outside = 0, duplicate = 0, too_close = 0, boundary_conflict = 0, flat = 0;  // refused insertions
  long reference = 0, unknown = 0, removal_conflict = 0, removal_flat = 0;        // refused removals
  void add(InsertStatus status);
  void add(RemoveStatus status);
};

// One simulated tet as the policies see it.
struct LiveTet {
  std::uint64_t id;
  std::array<std::uint64_t, 4> vertices;
  std::array<Eigen::Vector3d, 4> points;  // rest positions [m]
};

class LiveMesh {
 public:
  // The live mesh of a model's rest mesh, with the model's vertex and tet ids; every vertex is a
  // reference vertex. The rest mesh must be Delaunay-conforming: every boundary triangle a face of the
  // Delaunay tetrahedralisation of its vertices (the meshes of `viscera mesh surface` and the box
  // meshes are). Its interior may be any tetrahedralisation: tets that are not Delaunay are replaced
  // by the Delaunay ones of the same region, in initial_change(). Throws std::invalid_argument when
  // the boundary is not Delaunay or vertices coincide.
  explicit LiveMesh(const Model& model, const LiveMeshOptions& options = {});
  ~LiveMesh();
  LiveMesh(LiveMesh&&) noexcept;
  LiveMesh& operator=(LiveMesh&&) noexcept;
  LiveMesh(const LiveMesh&) = delete;
  LiveMesh& operator=(const LiveMesh&) = delete;

  const LiveMeshOptions& options() const;

  // The change that turns the model's tets into this mesh's (empty if they were Delaunay already).
  // Take it once, right after construction, and apply it to the model.
  MeshChange initial_change();

  // How insert treats a point outside the domain.
  enum class Mode {
    point,       // refused (InsertStatus::outside)
    refinement,  // Delaunay refinement's circumcentres: a point outside whose conflict zone reaches a
                 // boundary face splits that face; otherwise refused
  };
  // Inserts a point of the rest configuration [m] (see InsertStatus). The new vertex's state is
  // interpolated from its containing tet (barycentric sources in the change). Throws
  // std::invalid_argument for a point that is not finite. min_edge [m] raises the shortest new edge
  // allowed above options().min_edge_length for this insertion (and the face splits it leads to): the
  // policies pass a fraction of the local target size, so that a split point near a vertex is
  // refused rather than inserted.
  InsertResult insert(const Eigen::Vector3d& point, Mode mode = Mode::point, double min_edge = 0.0);
  // Removes a non-reference vertex; the hole is re-triangulated (Delaunay).
  RemoveResult remove(std::uint64_t vertex_id);
  // Removes non-reference vertices together, as one operation whose domain is checked once, after the
  // last: all go, or none (rolled back). Two boundary vertices near each other may each block the
  // other's removal (the hole of one alone re-triangulated across the boundary) and go together.
  // A refusal names the first unknown or reference id's reason, else the group's. Throws
  // std::invalid_argument for an empty group or an id given twice.
  RemoveResult remove(std::span<const std::uint64_t> vertex_ids);

  // queries
  int n_vertices() const;  // vertices of the domain
  int n_tets() const;      // simulated tets
  double volume() const;   // of the domain [m^3]
  bool has_vertex(std::uint64_t id) const;
  bool is_reference(std::uint64_t id) const;  // false for an unknown id
  Eigen::Vector3d position(std::uint64_t id) const;  // rest position [m]; throws std::out_of_range
  double shortest_edge(std::uint64_t id) const;      // of the domain's edges at the vertex [m]
  double longest_edge(std::uint64_t id) const;       // of the domain's edges at the vertex [m]
  std::vector<std::uint64_t> neighbours(std::uint64_t id) const;  // the other ends of its domain edges, ascending
  bool find_tet(std::uint64_t id, LiveTet& tet) const;  // false if no simulated tet has that id
  std::vector<std::uint64_t> vertices() const;       // ids of the domain's vertices
  std::vector<std::uint64_t> non_reference_vertices() const;
  void for_each_tet(const std::function<void(const LiveTet&)>& visit) const;
  std::vector<BoundaryFace> boundary() const;
  // The simulated mesh, with the ids of its rows.
  TetMesh mesh(std::vector<std::uint64_t>* vertex_ids = nullptr, std::vector<std::uint64_t>* tet_ids = nullptr) const;

  // Throws std::logic_error unless: CGAL's validity check of the triangulation passes; every inside
  // cell is finite, positively oriented with positive volume and carries a unique id; the boundary
  // faces are exactly the faces between inside and outside cells; every vertex is in an inside cell.
  void validate() const;

  // what it did and refused since construction
  using Counters = OperationCounts;
  const Counters& counters() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace viscera
