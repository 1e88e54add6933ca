// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// A bounding-volume hierarchy (axis-aligned boxes) over the tissue's boundary triangles in the
// deformed configuration: refitted every step to the state's positions (not rebuilt), and patched
// locally when the rest mesh changes (from the change record, change.hpp), so that a tool's boxes
// find the triangles they touch in O(log F + answers).
//
// Faces are kept in a compact array (index 0..n_faces()-1; a change may move them) with their
// persistent ids and vertex slots. Queries allocate nothing beyond the output's capacity; refit
// allocates nothing. Not synchronised: one thread at a time (the one that steps the state).

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "viscera/change.hpp"
#include "viscera/id_map.hpp"
#include "viscera/model.hpp"
#include "viscera/state.hpp"
#include "viscera/tool.hpp"

namespace viscera {

class SurfaceTree {
 public:
  SurfaceTree() = default;

  // Builds the tree over the given faces (vertex ids, outward, as LiveMesh::boundary() gives them) at
  // the state's positions. Throws std::invalid_argument if a face names a vertex the model lacks, a
  // face id repeats, or the state is not sized for the model's topology.
  SurfaceTree(const Model& model, const State& state, std::span<const BoundaryFace> faces);
  // (Both read the model and the state unlocked, as every call of this class: the caller holds the
  // model's lock shared and the state's, as Interaction does.)
  // The boundary of the model's rest mesh (boundary_faces, tet_mesh.hpp), face ids 0..F-1 in its order:
  // ids of its own, which no live mesh's change record names, so update() refuses a change of faces
  // (with a live mesh, build over LiveMesh::boundary()).
  SurfaceTree(const Model& model, const State& state);

  // Recomputes every box from the positions (#V x 3, the same slots as the model's) bottom-up,
  // keeping the hierarchy. O(F); allocates nothing. Throws std::invalid_argument for positions not
  // sized for the tree's vertices.
  void refit(std::span<const double> positions);  // #V x 3 [m]
  void refit(const State& state) { refit(std::span<const double>(state.positions.data(), state.positions.size())); }

  // Follows a change applied to the model (apply_change's maps, the model after the change): removes
  // the leaves of removed faces, renames moved vertex slots, inserts the added faces at the given
  // positions (the state after the change). Local: O((faces changed + slots moved) log F), with a full
  // rebuild only when the hierarchy has grown too deep (past 2 log2 F + 16). The kept faces keep the
  // boxes of the last refit. Throws std::invalid_argument, and changes nothing, for a removed face it
  // does not hold, an added face whose id it holds or whose vertex the model lacks, a removed vertex
  // with a face the change keeps, maps and positions that do not fit the tree and the model, or a
  // change of faces for a tree of the rest boundary's own ids.
  // (Under Multiresolution::on_change: a call that relaxes the vertices it added together, at its end,
  // moves them after its last change; refit before querying.)
  void update(const Model& model, const MeshChange& change, const ChangeMaps& maps,
              std::span<const double> positions);

  // Appends to `faces` the index of every face whose triangle overlaps the box exactly (overlaps(),
  // collide.hpp), at the positions of the last refit / build / update; the index of each face once.
  void query(const Obb& box, std::vector<int>& faces) const;
  // Appends every face whose bounding box overlaps the given box (a superset of the exact answer).
  void query(const Eigen::AlignedBox3d& box, std::vector<int>& faces) const;

  // the model's topology_id at the build or the last update: the tree indexes that topology's slots
  std::uint64_t topology() const { return topology_; }
  int n_faces() const { return static_cast<int>(face_ids_.size()); }
  std::uint64_t face_id(int face) const { return face_ids_[face]; }
  const std::array<int, 3>& face_vertices(int face) const { return face_slots_[face]; }  // vertex slots
  const Eigen::AlignedBox3d& face_box(int face) const;
  Eigen::AlignedBox3d bounds() const;  // of every face (empty without faces)
  int depth() const;                   // of the deepest leaf (0: a single leaf, or no face)

  // Throws std::logic_error unless every node's box contains its children's, every face's box is
  // its triangle's at `positions`, each face is in exactly one leaf, and ids and slots are consistent.
  void validate(std::span<const double> positions) const;

 private:
  struct Node {
    Eigen::AlignedBox3d box;
    int parent = -1;
    int left = -1, right = -1;  // children; -1 for a leaf
    int face = -1;              // the face of a leaf
    int height = 0;             // of the subtree: 0 for a leaf
  };
  void init(const Model& model, std::span<const double> positions, std::span<const std::uint64_t> ids,
            std::span<const std::array<int, 3>> slots);
  void set_points(int face, std::span<const double> positions);
  void rebuild();
  int build(std::vector<int>& order, int first, int last, int parent, const std::vector<Eigen::Vector3d>& centroids);
  int allocate_node();
  void insert_leaf(int leaf);
  void remove_leaf(int leaf);
  void fix_upwards(int node);
  void remove_face(int face);
  void size_scratch();

  std::vector<Node> nodes_;
  std::vector<int> free_nodes_;
  int root_ = -1;
  std::vector<std::uint64_t> face_ids_;
  bool own_face_ids_ = false;  // the rest boundary's 0..F-1 (the two-argument constructor)
  std::uint64_t topology_ = 0;
  std::vector<std::array<int, 3>> face_slots_;
  std::vector<std::array<Eigen::Vector3d, 3>> face_points_;  // the corners at the last refit / build / update [m]
  std::vector<int> face_leaf_;
  IdMap<int> face_index_;                        // face id -> face index
  std::vector<std::vector<int>> vertex_faces_;   // #V: faces using each vertex slot
  mutable std::vector<int> stack_;               // traversal scratch, sized with the tree
};

}  // namespace viscera
