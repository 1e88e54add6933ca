// SPDX-License-Identifier: GPL-3.0-or-later
// The surface tree (surface_tree.hpp): a dynamic AABB tree in the manner of Box2D's b2DynamicTree, a
// leaf per boundary face, built top-down, refitted bottom-up and patched leaf by leaf.

#include "viscera/surface_tree.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <string>

#include "../core/parameters.hpp"
#include "viscera/collide.hpp"

namespace viscera {

namespace {

using Eigen::AlignedBox3d;
using Eigen::Vector3d;

// half the surface area of a box: the cost of a node, the chance that a random query reaches it
double half_area(const AlignedBox3d& box) {
  const Vector3d e = box.sizes();
  return e.x() * e.y() + e.y() * e.z() + e.z() * e.x();
}

AlignedBox3d triangle_box(const std::array<Vector3d, 3>& p) {
  return AlignedBox3d(p[0].cwiseMin(p[1]).cwiseMin(p[2]), p[0].cwiseMax(p[1]).cwiseMax(p[2]));
}

std::string face_label(std::uint64_t id) { return "face " + std::to_string(id); }

// the tree is rebuilt past this depth: twice a balanced tree's, and some
int depth_limit(int faces) { return static_cast<int>(2.0 * std::log2(std::max(faces, 1)) + 16.0); }

// vertex id -> slot: the model's incidence map once a change has built it, otherwise one made here
// on the first look-up
class SlotLookup {
 public:
  explicit SlotLookup(const Model& model) : model_(model) {}
  int find(std::uint64_t id) {
    if (!model_.incidence.built && own_.empty())
      for (int v = 0; v < model_.n_vertices(); ++v) own_[model_.vertex_ids[v]] = v;
    const IdMap<int>& map = model_.incidence.built ? model_.incidence.vertex_slot : own_;
    const auto it = map.find(id);
    return it == map.end() ? -1 : it->second;
  }

 private:
  const Model& model_;
  IdMap<int> own_;
};

}  // namespace

// construction

SurfaceTree::SurfaceTree(const Model& model, const State& state, std::span<const BoundaryFace> faces) {
  if (state.topology_id != model.topology_id || state.n_vertices() != model.n_vertices() ||
      state.positions.size() != 3 * static_cast<std::size_t>(model.n_vertices()))
    throw std::invalid_argument("SurfaceTree: the state is not sized for the model's topology (reset it first)");
  SlotLookup lookup(model);
  std::vector<std::uint64_t> ids;
  std::vector<std::array<int, 3>> slots;
  ids.reserve(faces.size());
  slots.reserve(faces.size());
  for (const BoundaryFace& f : faces) {
    std::array<int, 3> s{};
    for (int k = 0; k < 3; ++k) {
      s[k] = lookup.find(f.vertices[k]);
      if (s[k] < 0)
        throw std::invalid_argument("SurfaceTree: " + face_label(f.id) + " names vertex " + std::to_string(f.vertices[k]) +
                                    ", which the model lacks");
    }
    ids.push_back(f.id);
    slots.push_back(s);
  }
  init(model, std::span<const double>(state.positions.data(), state.positions.size()), ids, slots);
}

SurfaceTree::SurfaceTree(const Model& model, const State& state) {
  if (state.topology_id != model.topology_id || state.n_vertices() != model.n_vertices() ||
      state.positions.size() != 3 * static_cast<std::size_t>(model.n_vertices()))
    throw std::invalid_argument("SurfaceTree: the state is not sized for the model's topology (reset it first)");
  // (the caller holds the model's lock: rest_mesh would take it again, and a change queued between the two
  // shared holds would wait for the first while the second waits for it)
  const Faces faces = boundary_faces(detail::rest_mesh_unlocked(model));
  own_face_ids_ = true;
  std::vector<std::uint64_t> ids(static_cast<std::size_t>(faces.rows()));
  std::vector<std::array<int, 3>> slots(ids.size());
  for (Eigen::Index f = 0; f < faces.rows(); ++f) {
    ids[static_cast<std::size_t>(f)] = static_cast<std::uint64_t>(f);
    slots[static_cast<std::size_t>(f)] = {faces(f, 0), faces(f, 1), faces(f, 2)};
  }
  init(model, std::span<const double>(state.positions.data(), state.positions.size()), ids, slots);
}

void SurfaceTree::init(const Model& model, std::span<const double> positions, std::span<const std::uint64_t> ids,
                       std::span<const std::array<int, 3>> slots) {
  const int nv = model.n_vertices();
  topology_ = model.topology_id;
  face_index_.reserve(ids.size());
  for (std::size_t f = 0; f < ids.size(); ++f) {
    if (face_index_.count(ids[f])) throw std::invalid_argument("SurfaceTree: " + face_label(ids[f]) + " is given twice");
    face_index_[ids[f]] = static_cast<int>(f);
  }
  face_ids_.assign(ids.begin(), ids.end());
  face_slots_.assign(slots.begin(), slots.end());
  face_points_.resize(ids.size());
  vertex_faces_.assign(static_cast<std::size_t>(nv), {});
  for (int f = 0; f < n_faces(); ++f) {
    for (const int s : face_slots_[f]) vertex_faces_[s].push_back(f);
    set_points(f, positions);
  }
  rebuild();
}

void SurfaceTree::set_points(int face, std::span<const double> positions) {
  for (int k = 0; k < 3; ++k) {
    const std::size_t s = 3 * static_cast<std::size_t>(face_slots_[face][k]);
    face_points_[face][k] = Vector3d(positions[s], positions[s + 1], positions[s + 2]);
  }
}

// top-down build: each node splits its faces at the median of their centroids along the longest
// axis of the centroids' bounds (nodes laid out in depth-first order)
void SurfaceTree::rebuild() {
  nodes_.clear();
  free_nodes_.clear();
  root_ = -1;
  const int nf = n_faces();
  face_leaf_.assign(static_cast<std::size_t>(nf), -1);
  if (nf > 0) {
    nodes_.reserve(2 * static_cast<std::size_t>(nf) - 1);
    std::vector<int> order(static_cast<std::size_t>(nf));
    std::iota(order.begin(), order.end(), 0);
    std::vector<Vector3d> centroids(static_cast<std::size_t>(nf));
    for (int f = 0; f < nf; ++f) {
      const auto& p = face_points_[f];
      centroids[f] = (p[0] + p[1] + p[2]) / 3.0;
    }
    root_ = build(order, 0, nf, -1, centroids);
  }
  size_scratch();
}

int SurfaceTree::build(std::vector<int>& order, int first, int last, int parent, const std::vector<Vector3d>& centroids) {
  const int node = static_cast<int>(nodes_.size());
  nodes_.emplace_back();
  nodes_[node].parent = parent;
  if (last - first == 1) {
    const int face = order[first];
    nodes_[node].face = face;
    nodes_[node].box = triangle_box(face_points_[face]);
    face_leaf_[face] = node;
    return node;
  }
  AlignedBox3d bounds;
  bounds.setEmpty();
  for (int i = first; i < last; ++i) bounds.extend(centroids[order[i]]);
  int axis = 0;
  bounds.sizes().maxCoeff(&axis);
  const int middle = first + (last - first) / 2;
  std::nth_element(order.begin() + first, order.begin() + middle, order.begin() + last,
                   [&](int a, int b) { return centroids[a][axis] < centroids[b][axis]; });
  const int left = build(order, first, middle, node, centroids);
  const int right = build(order, middle, last, node, centroids);
  Node& n = nodes_[node];
  n.left = left;
  n.right = right;
  n.box = nodes_[left].box.merged(nodes_[right].box);
  n.height = 1 + std::max(nodes_[left].height, nodes_[right].height);
  return node;
}

void SurfaceTree::size_scratch() {
  // a depth-first traversal holds at most one pending sibling per level, and the node it is at
  const std::size_t need = static_cast<std::size_t>(depth()) + 2;
  if (stack_.size() < need) stack_.resize(std::max(need, 2 * stack_.size()));
}

// refit

void SurfaceTree::refit(std::span<const double> positions) {
  if (positions.size() != 3 * vertex_faces_.size())
    throw std::invalid_argument("SurfaceTree::refit: " + std::to_string(positions.size()) + " coordinates for " +
                                std::to_string(vertex_faces_.size()) + " vertices");
  // the leaves, in face order
  for (int f = 0; f < n_faces(); ++f) {
    set_points(f, positions);
    nodes_[face_leaf_[f]].box = triangle_box(face_points_[f]);
  }
  // the inner nodes in post-order, walking the parent links (no stack): coming down from the parent
  // goes on to the left child, back from the left child to the right one, back from the right one
  // the node is done
  int node = root_, from = -1;
  while (node >= 0) {
    Node& n = nodes_[node];
    int next = n.parent;
    if (n.left >= 0) {
      if (from == n.parent) next = n.left;
      else if (from == n.left) next = n.right;
      else n.box = nodes_[n.left].box.merged(nodes_[n.right].box);
    }
    from = node;
    node = next;
  }
}

// local changes

int SurfaceTree::allocate_node() {
  if (!free_nodes_.empty()) {
    const int node = free_nodes_.back();
    free_nodes_.pop_back();
    nodes_[node] = Node{};
    return node;
  }
  nodes_.emplace_back();
  return static_cast<int>(nodes_.size()) - 1;
}

void SurfaceTree::fix_upwards(int node) {
  for (; node >= 0; node = nodes_[node].parent) {
    Node& n = nodes_[node];
    n.box = nodes_[n.left].box.merged(nodes_[n.right].box);
    n.height = 1 + std::max(nodes_[n.left].height, nodes_[n.right].height);
  }
}

// descends from the root to the node whose pairing with the leaf costs least (the new parent's area
// and the growth of every ancestor), and gives the two a new parent there
void SurfaceTree::insert_leaf(int leaf) {
  if (root_ < 0) {
    root_ = leaf;
    nodes_[leaf].parent = -1;
    return;
  }
  const AlignedBox3d box = nodes_[leaf].box;
  int sibling = root_;
  while (nodes_[sibling].left >= 0) {
    const Node& n = nodes_[sibling];
    const double area = half_area(n.box);
    const double combined = half_area(n.box.merged(box));
    const double here = 2.0 * combined;                 // a new parent of this node and the leaf
    const double inherited = 2.0 * (combined - area);  // what going lower adds to this node
    const auto below = [&](int child) {
      const Node& c = nodes_[child];
      const double grown = half_area(c.box.merged(box));
      return (c.left < 0 ? grown : grown - half_area(c.box)) + inherited;
    };
    const double left = below(n.left), right = below(n.right);
    if (here < left && here < right) break;
    sibling = left < right ? n.left : n.right;
  }
  const int old_parent = nodes_[sibling].parent;
  const int parent = allocate_node();
  Node& p = nodes_[parent];
  p.parent = old_parent;
  p.left = sibling;
  p.right = leaf;
  p.box = box.merged(nodes_[sibling].box);
  p.height = 1 + std::max(nodes_[sibling].height, nodes_[leaf].height);
  if (old_parent < 0) root_ = parent;
  else if (nodes_[old_parent].left == sibling) nodes_[old_parent].left = parent;
  else nodes_[old_parent].right = parent;
  nodes_[sibling].parent = parent;
  nodes_[leaf].parent = parent;
  fix_upwards(old_parent);
}

// unlinks the leaf: its sibling takes its parent's place (the parent is freed, the leaf is not)
void SurfaceTree::remove_leaf(int leaf) {
  if (leaf == root_) {
    root_ = -1;
    return;
  }
  const int parent = nodes_[leaf].parent;
  const int grandparent = nodes_[parent].parent;
  const int sibling = nodes_[parent].left == leaf ? nodes_[parent].right : nodes_[parent].left;
  if (grandparent < 0) {
    root_ = sibling;
  } else if (nodes_[grandparent].left == parent) {
    nodes_[grandparent].left = sibling;
  } else {
    nodes_[grandparent].right = sibling;
  }
  nodes_[sibling].parent = grandparent;
  nodes_[parent] = Node{};
  free_nodes_.push_back(parent);
  fix_upwards(grandparent);
}

// the face's leaf and entries gone, the last face moved into its index
void SurfaceTree::remove_face(int face) {
  const int leaf = face_leaf_[face];
  remove_leaf(leaf);
  nodes_[leaf] = Node{};
  free_nodes_.push_back(leaf);
  for (const int s : face_slots_[face]) {
    std::vector<int>& list = vertex_faces_[s];
    const auto it = std::find(list.begin(), list.end(), face);
    if (it != list.end()) *it = list.back(), list.pop_back();
  }
  face_index_.erase(face_ids_[face]);
  const int last = n_faces() - 1;
  if (face != last) {
    face_ids_[face] = face_ids_[last];
    face_slots_[face] = face_slots_[last];
    face_points_[face] = face_points_[last];
    face_leaf_[face] = face_leaf_[last];
    nodes_[face_leaf_[face]].face = face;
    face_index_[face_ids_[face]] = face;
    for (const int s : face_slots_[face]) std::replace(vertex_faces_[s].begin(), vertex_faces_[s].end(), last, face);
  }
  face_ids_.pop_back();
  face_slots_.pop_back();
  face_points_.pop_back();
  face_leaf_.pop_back();
}

void SurfaceTree::update(const Model& model, const MeshChange& change, const ChangeMaps& maps,
                         std::span<const double> positions) {
  const int nv = model.n_vertices();
  SlotLookup lookup(model);

  // everything checked before anything changes
  if (own_face_ids_ && (!change.removed_faces.empty() || !change.added_faces.empty()))
    throw std::invalid_argument(
        "SurfaceTree::update: the tree numbers the rest mesh's boundary faces itself (0..F-1), not as the live mesh "
        "does: a change of faces would remove others by their ids; build it over LiveMesh::boundary() to follow one");
  if (positions.size() != 3 * static_cast<std::size_t>(nv))
    throw std::invalid_argument("SurfaceTree::update: " + std::to_string(positions.size()) + " coordinates for " +
                                std::to_string(nv) + " vertices");
  if (vertex_faces_.size() + maps.vertices.added.size() != static_cast<std::size_t>(nv) + maps.vertices.removed.size())
    throw std::invalid_argument("SurfaceTree::update: the change maps do not lead from the tree's " +
                                std::to_string(vertex_faces_.size()) + " vertices to the model's " + std::to_string(nv));
  std::vector<int> removed;  // face indices
  removed.reserve(change.removed_faces.size());
  for (const std::uint64_t id : change.removed_faces) {
    const auto it = face_index_.find(id);
    if (it == face_index_.end())
      throw std::invalid_argument("SurfaceTree::update: removed " + face_label(id) + " is not in the tree");
    removed.push_back(it->second);
  }
  std::sort(removed.begin(), removed.end());
  if (std::adjacent_find(removed.begin(), removed.end()) != removed.end())
    throw std::invalid_argument("SurfaceTree::update: a face is removed twice");
  const auto is_removed = [&](int face) { return std::binary_search(removed.begin(), removed.end(), face); };
  for (const int s : maps.vertices.removed) {
    if (s < 0 || s >= static_cast<int>(vertex_faces_.size()))
      throw std::invalid_argument("SurfaceTree::update: removed vertex slot " + std::to_string(s) + " is out of range");
    for (const int f : vertex_faces_[s])
      if (!is_removed(f))
        throw std::invalid_argument("SurfaceTree::update: a removed vertex keeps " + face_label(face_ids_[f]));
  }
  for (const auto& [before, after] : maps.vertices.moved)
    if (before < 0 || before >= static_cast<int>(vertex_faces_.size()) || after < 0 || after >= nv)
      throw std::invalid_argument("SurfaceTree::update: a moved vertex slot is out of range");
  // a slot whose kept faces stay must be kept by the maps: within the model's vertices unless it moves
  // (its faces otherwise named a slot past the positions, which a refit then read), and not taken by a
  // vertex moved onto it unless it was removed or moved itself (its faces' list was overwritten)
  std::vector<int> vacated(maps.vertices.removed.begin(), maps.vertices.removed.end());
  for (const auto& [before, after] : maps.vertices.moved) vacated.push_back(before);
  std::sort(vacated.begin(), vacated.end());
  const auto keeps_faces = [&](int slot) {
    return slot < static_cast<int>(vertex_faces_.size()) &&
           std::any_of(vertex_faces_[slot].begin(), vertex_faces_[slot].end(), [&](int f) { return !is_removed(f); });
  };
  for (int slot = nv; slot < static_cast<int>(vertex_faces_.size()); ++slot)
    if (!std::binary_search(vacated.begin(), vacated.end(), slot) && keeps_faces(slot))
      throw std::invalid_argument("SurfaceTree::update: vertex slot " + std::to_string(slot) + " keeps its faces, but the model has " +
                                  std::to_string(nv) + " vertices and the maps move it nowhere");
  for (const auto& [before, after] : maps.vertices.moved)
    if (!std::binary_search(vacated.begin(), vacated.end(), after) && keeps_faces(after))
      throw std::invalid_argument("SurfaceTree::update: vertex slot " + std::to_string(before) + " moves onto slot " +
                                  std::to_string(after) + ", whose vertex keeps its faces");
  for (const int slot : maps.vertices.added)
    if (slot < 0 || slot >= nv || (!std::binary_search(vacated.begin(), vacated.end(), slot) && keeps_faces(slot)))
      throw std::invalid_argument("SurfaceTree::update: added vertex slot " + std::to_string(slot) +
                                  " is out of range or held by a vertex that keeps its faces");
  std::vector<std::array<int, 3>> added(change.added_faces.size());
  IdMap<int> added_ids;
  for (std::size_t a = 0; a < added.size(); ++a) {
    const BoundaryFace& f = change.added_faces[a];
    const auto held = face_index_.find(f.id);
    if ((held != face_index_.end() && !is_removed(held->second)) || added_ids.count(f.id))
      throw std::invalid_argument("SurfaceTree::update: added " + face_label(f.id) + " is already in the tree");
    added_ids[f.id] = 1;
    for (int k = 0; k < 3; ++k) {
      added[a][k] = lookup.find(f.vertices[k]);
      if (added[a][k] < 0)
        throw std::invalid_argument("SurfaceTree::update: added " + face_label(f.id) + " names vertex " +
                                    std::to_string(f.vertices[k]) + ", which the model lacks");
    }
  }

  // the removed faces, from the highest index down (a swap-removal moves only faces not yet visited)
  for (auto it = removed.rbegin(); it != removed.rend(); ++it) remove_face(*it);

  // the moved vertex slots, all at once (chains a -> b, c -> a): the corners to rename are found
  // before any is renamed, the faces' lists taken out before any is put back
  if (!maps.vertices.moved.empty() || vertex_faces_.size() != static_cast<std::size_t>(nv)) {
    struct Rename {
      int face, corner, slot;
    };
    std::vector<Rename> renames;
    std::vector<std::vector<int>> lists(maps.vertices.moved.size());
    for (std::size_t m = 0; m < lists.size(); ++m) {
      const auto [before, after] = maps.vertices.moved[m];
      for (const int f : vertex_faces_[before])
        for (int k = 0; k < 3; ++k)
          if (face_slots_[f][k] == before) renames.push_back({f, k, after});
    }
    for (std::size_t m = 0; m < lists.size(); ++m) {
      lists[m] = std::move(vertex_faces_[maps.vertices.moved[m].first]);
      vertex_faces_[maps.vertices.moved[m].first].clear();
    }
    vertex_faces_.resize(static_cast<std::size_t>(nv));
    for (std::size_t m = 0; m < lists.size(); ++m) vertex_faces_[maps.vertices.moved[m].second] = std::move(lists[m]);
    for (const Rename& r : renames) face_slots_[r.face][r.corner] = r.slot;
  }
  for (const int s : maps.vertices.added) vertex_faces_[s].clear();

  // the added faces, each a new leaf
  for (std::size_t a = 0; a < added.size(); ++a) {
    const int face = n_faces();
    face_ids_.push_back(change.added_faces[a].id);
    face_slots_.push_back(added[a]);
    face_points_.emplace_back();
    set_points(face, positions);
    face_index_[face_ids_[face]] = face;
    for (const int s : added[a]) vertex_faces_[s].push_back(face);
    const int leaf = allocate_node();
    nodes_[leaf].face = face;
    nodes_[leaf].box = triangle_box(face_points_[face]);
    face_leaf_.push_back(leaf);
    insert_leaf(leaf);
  }

  if (depth() > depth_limit(n_faces())) rebuild();
  else size_scratch();
  topology_ = model.topology_id;
}

// queries

void SurfaceTree::query(const Obb& box, std::vector<int>& faces) const {
  if (root_ < 0) return;
  const AlignedBox3d reach = bounding_box(box);
  int top = 0;
  stack_[top++] = root_;
  while (top > 0) {
    const Node& n = nodes_[stack_[--top]];
    if (!n.box.intersects(reach)) continue;
    if (n.left < 0) {
      const auto& p = face_points_[n.face];
      if (overlaps(box, p[0], p[1], p[2])) faces.push_back(n.face);
    } else if (overlaps(box, n.box)) {
      stack_[top++] = n.right;
      stack_[top++] = n.left;
    }
  }
}

void SurfaceTree::query(const Eigen::AlignedBox3d& box, std::vector<int>& faces) const {
  if (root_ < 0 || box.isEmpty()) return;
  int top = 0;
  stack_[top++] = root_;
  while (top > 0) {
    const Node& n = nodes_[stack_[--top]];
    if (!n.box.intersects(box)) continue;
    if (n.left < 0) {
      faces.push_back(n.face);
    } else {
      stack_[top++] = n.right;
      stack_[top++] = n.left;
    }
  }
}

const Eigen::AlignedBox3d& SurfaceTree::face_box(int face) const { return nodes_[face_leaf_[face]].box; }

Eigen::AlignedBox3d SurfaceTree::bounds() const {
  if (root_ < 0) {
    AlignedBox3d empty;
    empty.setEmpty();
    return empty;
  }
  return nodes_[root_].box;
}

int SurfaceTree::depth() const { return root_ < 0 ? 0 : nodes_[root_].height; }

// validation

void SurfaceTree::validate(std::span<const double> positions) const {
  const auto fail = [](const std::string& what) { throw std::logic_error("SurfaceTree::validate: " + what); };
  const int nf = n_faces();
  const std::size_t nv = vertex_faces_.size();
  if (face_slots_.size() != face_ids_.size() || face_points_.size() != face_ids_.size() ||
      face_leaf_.size() != face_ids_.size())
    fail("the per-face arrays differ in size");
  if (face_index_.size() != face_ids_.size()) fail("the id map holds " + std::to_string(face_index_.size()) + " ids for " + std::to_string(nf) + " faces");
  if (positions.size() != 3 * nv) fail(std::to_string(positions.size()) + " coordinates for " + std::to_string(nv) + " vertices");

  // faces: ids, slots, the lists of their vertices, corners and boxes
  std::size_t entries = 0;
  for (int f = 0; f < nf; ++f) {
    const auto id = face_index_.find(face_ids_[f]);
    if (id == face_index_.end() || id->second != f) fail(face_label(face_ids_[f]) + " is not mapped to its index");
    const std::array<int, 3>& s = face_slots_[f];
    for (int k = 0; k < 3; ++k) {
      if (s[k] < 0 || static_cast<std::size_t>(s[k]) >= nv) fail(face_label(face_ids_[f]) + " has a slot out of range");
      if (std::count(vertex_faces_[s[k]].begin(), vertex_faces_[s[k]].end(), f) != 1)
        fail(face_label(face_ids_[f]) + " is not listed once at its vertex slot " + std::to_string(s[k]));
      for (int c = 0; c < 3; ++c)
        if (face_points_[f][k][c] != positions[3 * static_cast<std::size_t>(s[k]) + c])
          fail(face_label(face_ids_[f]) + " has a corner away from its vertex's position");
    }
    if (s[0] == s[1] || s[1] == s[2] || s[0] == s[2]) fail(face_label(face_ids_[f]) + " repeats a vertex");
    entries += 3;
    const int leaf = face_leaf_[f];
    if (leaf < 0 || static_cast<std::size_t>(leaf) >= nodes_.size() || nodes_[leaf].face != f || nodes_[leaf].left >= 0)
      fail(face_label(face_ids_[f]) + " is not in its leaf");
    const AlignedBox3d box = triangle_box(face_points_[f]);
    if (box.min() != nodes_[leaf].box.min() || box.max() != nodes_[leaf].box.max())
      fail(face_label(face_ids_[f]) + "'s box is not its triangle's");
  }
  std::size_t listed = 0;
  for (std::size_t v = 0; v < nv; ++v) {
    listed += vertex_faces_[v].size();
    for (const int f : vertex_faces_[v])
      if (f < 0 || f >= nf || std::count(face_slots_[f].begin(), face_slots_[f].end(), static_cast<int>(v)) != 1)
        fail("vertex slot " + std::to_string(v) + " lists a face that does not use it");
  }
  if (listed != entries) fail("the vertices list " + std::to_string(listed) + " face corners, not " + std::to_string(entries));

  // the hierarchy: links, heights, boxes containing their children's, each face in one leaf
  if (nf == 0) {
    if (root_ != -1) fail("a tree without faces has a root");
  } else {
    if (root_ < 0 || static_cast<std::size_t>(root_) >= nodes_.size() || nodes_[root_].parent != -1) fail("the root is not a root");
    std::vector<char> seen(static_cast<std::size_t>(nf), 0);
    std::vector<int> stack{root_};
    std::size_t reached = 0;
    while (!stack.empty()) {
      const int node = stack.back();
      stack.pop_back();
      if (++reached > nodes_.size()) fail("the links make a cycle");
      const Node& n = nodes_[node];
      if (n.left < 0) {
        if (n.right >= 0 || n.height != 0 || n.face < 0 || n.face >= nf) fail("a leaf is malformed");
        if (seen[n.face]++) fail(face_label(face_ids_[n.face]) + " is in two leaves");
        if (face_leaf_[n.face] != node) fail(face_label(face_ids_[n.face]) + "'s leaf is not the one that holds it");
        continue;
      }
      if (n.right < 0 || n.face != -1) fail("an inner node is malformed");
      for (const int child : {n.left, n.right}) {
        if (child < 0 || static_cast<std::size_t>(child) >= nodes_.size() || nodes_[child].parent != node)
          fail("a child does not link back to its parent");
        if (!n.box.contains(nodes_[child].box)) fail("a node's box does not contain its child's");
        stack.push_back(child);
      }
      if (n.height != 1 + std::max(nodes_[n.left].height, nodes_[n.right].height)) fail("a node's height is wrong");
    }
    if (reached != 2 * static_cast<std::size_t>(nf) - 1) fail("the tree has " + std::to_string(reached) + " nodes for " + std::to_string(nf) + " faces");
    if (nodes_.size() - free_nodes_.size() != reached) fail("nodes are neither in the tree nor free");
    if (stack_.size() < static_cast<std::size_t>(depth()) + 2) fail("the traversal scratch is too small for the depth");
  }
}

}  // namespace viscera
