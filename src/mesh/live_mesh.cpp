// SPDX-License-Identifier: GPL-3.0-or-later
// The live rest mesh (live_mesh.hpp): a CGAL Delaunay tetrahedralisation whose inside cells are the
// simulated tets, refined and coarsened with the domain kept exactly.

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>
#include <string>

#include <Eigen/Geometry>

#include "../core/adjacency.hpp"
#include "../core/names.hpp"
#include "../core/parameters.hpp"
#include "triangulation.hpp"

namespace viscera {

using namespace mesh;

namespace {


constexpr detail::NameTable<InsertStatus, 7> kInsertStatus{{{"inserted", InsertStatus::inserted},
                                                            {"split", InsertStatus::split},
                                                            {"outside", InsertStatus::outside},
                                                            {"duplicate", InsertStatus::duplicate},
                                                            {"too_close", InsertStatus::too_close},
                                                            {"boundary_conflict", InsertStatus::boundary_conflict},
                                                            {"flat", InsertStatus::flat}}};
constexpr detail::NameTable<RemoveStatus, 5> kRemoveStatus{{{"removed", RemoveStatus::removed},
                                                            {"reference", RemoveStatus::reference},
                                                            {"unknown", RemoveStatus::unknown},
                                                            {"boundary_conflict", RemoveStatus::boundary_conflict},
                                                            {"flat", RemoveStatus::flat}}};

FaceKey sorted(FaceKey k) {
  std::sort(k.begin(), k.end());
  return k;
}

Eigen::Vector3d xyz(Vertex_handle v) { return to_eigen(v->point()); }

// whether a tet of volume v on these corners is too flat to trust (see kFlatness)
bool too_flat(double v, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c, const Eigen::Vector3d& d) {
  // the longest edge: sqrt is monotonic and correctly rounded, so the root of the largest square is
  // exactly the largest root (one sqrt instead of six)
  const double l = std::sqrt(std::max({(a - b).squaredNorm(), (a - c).squaredNorm(), (a - d).squaredNorm(), (b - c).squaredNorm(),
                                       (b - d).squaredNorm(), (c - d).squaredNorm()}));
  return !(v >= kFlatness * l * l * l);
}

double cell_volume(Cell_handle c) {
  return signed_volume(xyz(c->vertex(0)), xyz(c->vertex(1)), xyz(c->vertex(2)), xyz(c->vertex(3)));
}

// the boundary face of inside cell c opposite its corner f, outward
BoundaryFace outward_face(Cell_handle c, int f) {
  BoundaryFace face;
  for (int a = 0; a < 3; ++a) face.vertices[static_cast<std::size_t>(a)] = c->vertex(detail::kFaceCorners[f][a])->info().id;
  return face;
}

}  // namespace

const char* name(InsertStatus status) { return detail::name_of(status, kInsertStatus); }

void OperationCounts::add(InsertStatus status) {
  switch (status) {
    case InsertStatus::inserted: ++inserted; return;
    case InsertStatus::split: ++split; return;
    case InsertStatus::outside: ++outside; break;
    case InsertStatus::duplicate: ++duplicate; break;
    case InsertStatus::too_close: ++too_close; break;
    case InsertStatus::boundary_conflict: ++boundary_conflict; break;
    case InsertStatus::flat: ++flat; break;
  }
  ++refused;
}

void OperationCounts::add(RemoveStatus status) {
  switch (status) {
    case RemoveStatus::removed: ++removed; return;
    case RemoveStatus::reference: ++reference; break;
    case RemoveStatus::unknown: ++unknown; break;
    case RemoveStatus::boundary_conflict: ++removal_conflict; break;
    case RemoveStatus::flat: ++removal_flat; break;
  }
  ++refused;
}
const char* name(RemoveStatus status) { return detail::name_of(status, kRemoveStatus); }

namespace {

// the boundary faces among the facets of some cells, sorted by key (each once: the first found)
void boundary_of(const LiveMesh::Impl& m, const std::vector<Cell_handle>& cells, FaceList& out) {
  out.clear();
  for (const Cell_handle c : cells) {
    if (!m.inside(c)) continue;
    for (int f = 0; f < 4; ++f)
      if (!m.inside(c->neighbor(f))) {
        BoundaryFace face = outward_face(c, f);
        out.emplace_back(sorted(face.vertices), face);
      }
  }
  std::stable_sort(out.begin(), out.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  out.erase(std::unique(out.begin(), out.end(), [](const auto& a, const auto& b) { return a.first == b.first; }), out.end());
}
FaceList boundary_of(const LiveMesh::Impl& m, const std::vector<Cell_handle>& cells) {
  FaceList out;
  boundary_of(m, cells, out);
  return out;
}

bool has_face(const FaceList& faces, const FaceKey& key) {
  return std::binary_search(faces.begin(), faces.end(), std::pair<FaceKey, BoundaryFace>{key, {}},
                            [](const auto& a, const auto& b) { return a.first < b.first; });
}

// records the boundary faces that went and came between `before` and `after`, and updates the map
void change_faces(LiveMesh::Impl& m, const FaceList& before, const FaceList& after, MeshChange& change) {
  for (const auto& [key, face] : before)
    if (!has_face(after, key)) {
      const auto found = m.faces.find(key);
      if (found == m.faces.end()) throw std::logic_error("live mesh: a boundary face without id");
      change.removed_faces.push_back(found->second);
      m.faces.erase(found);
    }
  for (const auto& [key, face] : after)
    if (!has_face(before, key)) {
      BoundaryFace added = face;
      added.id = m.next_face_id++;
      m.faces[key] = added.id;
      change.added_faces.push_back(added);
    }
}

// A new tet's corners, listed from its smallest vertex id by an even permutation (the orientation
// kept): the same list whatever order CGAL holds the cell's vertices in.
AddedTet added_tet(Cell_handle c) {
  AddedTet t;
  t.id = c->info().id;
  std::array<std::uint64_t, 4> v;
  for (int a = 0; a < 4; ++a) v[static_cast<std::size_t>(a)] = c->vertex(a)->info().id;
  const auto lowest = static_cast<std::size_t>(std::min_element(v.begin(), v.end()) - v.begin());
  // the even permutation that brings the lowest to the front: (01)(23), (02)(13), (03)(12)
  static constexpr std::array<std::array<std::size_t, 4>, 4> front{{{0, 1, 2, 3}, {1, 0, 3, 2}, {2, 3, 0, 1}, {3, 2, 1, 0}}};
  for (std::size_t a = 0; a < 4; ++a) t.vertices[a] = v[front[lowest][a]];
  // then rotate the other three (a cyclic rotation is even) to start from their lowest
  std::rotate(t.vertices.begin() + 1, std::min_element(t.vertices.begin() + 1, t.vertices.end()), t.vertices.end());
  return t;
}

// Cells in the order of their sorted vertex ids (the infinite vertex last). CGAL's removal grows the
// re-triangulation of a hole from an unordered map keyed by vertex handles, so the order of the cells
// it gives, and of every walk after it, follows where the allocator put them: new tets are numbered
// and listed in this order instead, so that the model's arrays (and their rounding) repeat exactly.
void sort_cells(const Delaunay& dt, std::vector<Cell_handle>& cells, Scratch& tmp) {
  auto& keyed = tmp.keyed;  // each key computed once (kept between calls: no allocation once warm)
  keyed.clear();
  for (const Cell_handle c : cells) {
    std::array<std::uint64_t, 4> k;
    for (int a = 0; a < 4; ++a) k[static_cast<std::size_t>(a)] = dt.is_infinite(c->vertex(a)) ? kNoId : c->vertex(a)->info().id;
    std::sort(k.begin(), k.end());
    keyed.emplace_back(k, c);
  }
  std::sort(keyed.begin(), keyed.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  for (std::size_t i = 0; i < cells.size(); ++i) cells[i] = keyed[i].second;
}

// The corners of a finite facet in the order of their vertex ids, and its key: the same numbers
// whichever of its two cells names it (so that what is computed from a face, and the choice between
// faces at equal distance, do not depend on the order CGAL's walks visit them in).
struct Corners {
  std::array<Eigen::Vector3d, 3> p;
  FaceKey key;
};
Corners corners(const Facet& f) {
  std::array<Vertex_handle, 3> v = {f.first->vertex((f.second + 1) & 3), f.first->vertex((f.second + 2) & 3),
                                    f.first->vertex((f.second + 3) & 3)};
  std::sort(v.begin(), v.end(), [](Vertex_handle a, Vertex_handle b) { return a->info().id < b->info().id; });
  return {{xyz(v[0]), xyz(v[1]), xyz(v[2])}, {v[0]->info().id, v[1]->info().id, v[2]->info().id}};
}

// distance of x from the plane of a finite facet, relative to the facet's longest edge
double plane_distance(const Facet& f, const Eigen::Vector3d& x) {
  const Corners k = corners(f);
  const Eigen::Vector3d &a = k.p[0], &b = k.p[1], &c = k.p[2];
  const Eigen::Vector3d n = (b - a).cross(c - a);
  const double size = std::max({(b - a).norm(), (c - a).norm(), (c - b).norm()});
  return std::abs(n.normalized().dot(x - a)) / size;
}

// where a boundary face is split: its circumcentre when well inside it, else the midpoint of its
// longest edge (which lies on the neighbouring face too: a crease stays a crease)
Eigen::Vector3d split_point(const Facet& f) {
  const Corners k = corners(f);
  const auto& p = k.p;
  const Eigen::Vector3d ab = p[1] - p[0], ac = p[2] - p[0], n = ab.cross(ac);
  const Eigen::Vector3d centre = p[0] + (ac.squaredNorm() * n.cross(ab) + ab.squaredNorm() * ac.cross(n)) / (2.0 * n.squaredNorm());
  // barycentric coordinates of the circumcentre
  const double area = n.norm();
  double lowest = 1.0;
  for (int a = 0; a < 3; ++a) {
    const Eigen::Vector3d u = p[(a + 1) % 3] - centre, w = p[(a + 2) % 3] - centre;
    lowest = std::min(lowest, u.cross(w).dot(n) / (area * area));
  }
  if (std::isfinite(lowest) && lowest >= 0.1) return centre;
  int longest = 0;
  double length = -1.0;
  for (int a = 0; a < 3; ++a) {
    const double l = (p[(a + 1) % 3] - p[a]).norm();
    if (l > length) {
      length = l;
      longest = a;
    }
  }
  return 0.5 * (p[longest] + p[(longest + 1) % 3]);
}

}  // namespace

InsertResult LiveMesh::Impl::insert(const Eigen::Vector3d& x, int depth, Cell_handle split_cell, bool refinement,
                                    double min_edge) {
  InsertResult result;
  result.point = x;
  auto refuse = [&](InsertStatus status) {
    result.status = status;
    return result;
  };
  const Point p = to_point(x);
  Delaunay::Locate_type lt;
  int li = 0, lj = 0;
  const Cell_handle c = dt.locate(p, lt, li, lj, hint);
  if (lt == Delaunay::VERTEX) return refuse(InsertStatus::duplicate);
  if (lt == Delaunay::OUTSIDE_AFFINE_HULL || (lt == Delaunay::OUTSIDE_CONVEX_HULL && !refinement))
    return refuse(InsertStatus::outside);
  // the inside cell whose corners the new vertex is interpolated from
  Cell_handle container;
  if (inside(c)) container = c;
  else if (lt == Delaunay::FACET && inside(c->neighbor(li))) container = c->neighbor(li);
  else if (lt == Delaunay::EDGE) {
    Delaunay::Cell_circulator around = dt.incident_cells(c, li, lj), done = around;
    do {
      if (inside(around)) {
        container = around;
        break;
      }
    } while (++around != done);
  }
  if (container == Cell_handle() && split_cell != Cell_handle()) container = split_cell;  // a split point, on the boundary
  if (container == Cell_handle() && !refinement) return refuse(InsertStatus::outside);

  // the conflict zone, and the boundary faces inside it (those it would destroy)
  Scratch& tmp = scratch[static_cast<std::size_t>(depth)];
  std::vector<Cell_handle>& cells = tmp.cells;
  std::vector<Facet>&hole = tmp.hole, &internal = tmp.internal;
  cells.clear();
  hole.clear();
  internal.clear();
  dt.find_conflicts(p, c, std::back_inserter(hole), std::back_inserter(cells), std::back_inserter(internal));
  const Facet* destroyed = nullptr;
  double nearest = INFINITY;
  FaceKey nearest_key{};
  for (const Facet& f : internal) {
    if (inside(f.first) == inside(f.first->neighbor(f.second))) continue;
    // a point in the plane of a face keeps the face's part of the boundary in that plane: exactly
    // coplanar for a point given (a vertex on a flat side of the body), to rounding for a split point
    // (computed on its face, and on coplanar neighbours)
    if (split_cell != Cell_handle() ? plane_distance(f, x) <= 1e-9
                                    : CGAL::orientation(f.first->vertex((f.second + 1) & 3)->point(),
                                                        f.first->vertex((f.second + 2) & 3)->point(),
                                                        f.first->vertex((f.second + 3) & 3)->point(), p) == CGAL::COPLANAR)
      continue;
    const Corners k = corners(f);
    const double d = ((k.p[0] + k.p[1] + k.p[2]) / 3.0 - x).norm();
    if (d < nearest || (d == nearest && k.key < nearest_key)) {
      nearest = d;
      nearest_key = k.key;
      destroyed = &f;
    }
  }
  // Delaunay refinement (Shewchuk): a point inside the diametral ball of a boundary face encroaches
  // on it, and that face is split instead (else such a point makes a short edge to the face's later
  // split); the boundary faces on the hole's boundary are the ones near enough to check
  Facet encroached;
  if (destroyed == nullptr && refinement && depth == 0) {
    double deepest = 1.0 - 1e-9;  // strictly inside the ball
    FaceKey deepest_key{};
    for (const Facet& f : hole) {
      const Cell_handle o = f.first->neighbor(f.second);
      if (inside(f.first) == inside(o)) continue;
      const Corners k = corners(f);
      const Eigen::Vector3d &a = k.p[0], &b = k.p[1], &c = k.p[2];
      const Eigen::Vector3d ab = b - a, ac = c - a, n = ab.cross(ac);
      const Eigen::Vector3d centre = a + (ac.squaredNorm() * n.cross(ab) + ab.squaredNorm() * ac.cross(n)) / (2.0 * n.squaredNorm());
      const double depth_in = (x - centre).norm() / (a - centre).norm();
      if (depth_in < deepest || (depth_in == deepest && destroyed != nullptr && k.key < deepest_key)) {
        deepest = depth_in;
        deepest_key = k.key;
        encroached = f;
        destroyed = &encroached;
      }
    }
  }
  if (destroyed != nullptr) {
    // split the nearest destroyed (or encroached) face instead (Shewchuk: a point that encroaches on a boundary face)
    if (depth >= options.max_split_depth) return refuse(InsertStatus::boundary_conflict);
    const Facet f = *destroyed;
    const Cell_handle in = inside(f.first) ? f.first : f.first->neighbor(f.second);
    // a split point (on one face) that destroys a face in another plane is near their common crease:
    // split the edge of that face nearest to it at its midpoint, which lies on every face of the edge
    // (Shewchuk splits the subsegment a subfacet's split point encroaches upon); else the face itself
    Eigen::Vector3d target = split_point(f);
    if (split_cell != Cell_handle()) {
      double nearest_edge = INFINITY;
      const Corners k = corners(f);
      for (int a = 0; a < 3; ++a) {
        const Eigen::Vector3d mid = 0.5 * (k.p[static_cast<std::size_t>(a)] + k.p[static_cast<std::size_t>((a + 1) % 3)]);
        if ((mid - x).norm() < nearest_edge) {
          nearest_edge = (mid - x).norm();
          target = mid;
        }
      }
    }
    InsertResult split = insert(target, depth + 1, in, false, min_edge);
    if (split.ok()) split.status = InsertStatus::split;
    return split;
  }

  if (container == Cell_handle()) return refuse(InsertStatus::outside);  // outside, and no face to split

  // the new cells, predicted: one per facet of the hole, inside when the conflict cell there was
  double before = 0.0, after = 0.0;
  for (const Cell_handle k : cells)
    if (inside(k)) before += cell_volume(k);
  const double shortest = std::max(options.min_edge_length, min_edge);
  const double clearly_far = 1.01 * shortest * (1.01 * shortest);  // beyond it no vertex needs its distance's root
  for (const Facet& f : hole) {
    for (int a = 1; a < 4; ++a) {
      const Vertex_handle v = f.first->vertex((f.second + a) & 3);
      if (dt.is_infinite(v)) continue;
      const double squared = (xyz(v) - x).squaredNorm();
      if (!(squared > clearly_far) && std::sqrt(squared) < shortest) return refuse(InsertStatus::too_close);
    }
    if (!inside(f.first)) continue;
    std::array<Eigen::Vector3d, 4> q;
    for (int a = 0; a < 4; ++a) q[static_cast<std::size_t>(a)] = a == f.second ? x : xyz(f.first->vertex(a));
    const double v = signed_volume(q[0], q[1], q[2], q[3]);
    if (too_flat(v, q[0], q[1], q[2], q[3])) return refuse(InsertStatus::flat);
    after += v;
  }
  if (!(std::abs(after - before) <= 1e-9 * before)) return refuse(InsertStatus::boundary_conflict);

  // the sources: the containing tet's corners, with the point's barycentric coordinates in it
  AddedVertex added;
  {
    // the corners in the order of their ids (the weights, and the sums over them, then repeat
    // exactly whatever order CGAL holds the cell's vertices in)
    std::array<Vertex_handle, 4> corner;
    for (int a = 0; a < 4; ++a) corner[static_cast<std::size_t>(a)] = container->vertex(a);
    std::sort(corner.begin(), corner.end(), [](Vertex_handle a, Vertex_handle b) { return a->info().id < b->info().id; });
    std::array<Eigen::Vector3d, 4> q;
    for (std::size_t a = 0; a < 4; ++a) q[a] = xyz(corner[a]);
    const double whole = signed_volume(q[0], q[1], q[2], q[3]);
    double sum = 0.0;
    for (int a = 0; a < 4; ++a) {
      std::array<Eigen::Vector3d, 4> r = q;
      r[static_cast<std::size_t>(a)] = x;
      const double w = a < 3 ? signed_volume(r[0], r[1], r[2], r[3]) / whole : 1.0 - sum;
      sum += w;
      added.sources[static_cast<std::size_t>(a)] = corner[static_cast<std::size_t>(a)]->info().id;
      added.weights[static_cast<std::size_t>(a)] = w;
    }
    // a point on a face or an edge of its tet: the weights of the corners off it are rounding
    for (double& w : added.weights)
      if (std::abs(w) < 1e-12) w = 0.0;
  }

  // commit: the hole re-triangulated around the new vertex (Bowyer-Watson)
  MeshChange& change = result.change;
  change.removed_tets.reserve(cells.size());
  change.added_tets.reserve(hole.size());
  FaceList& faces_before = tmp.before;
  boundary_of(*this, cells, faces_before);
  for (const Cell_handle k : cells)
    if (inside(k)) {
      change.removed_tets.push_back(k->info().id);
      tets.erase(k->info().id);
    }
  std::vector<Outer>& outer = tmp.outer;
  outer.clear();
  for (const Facet& f : hole) {
    const Cell_handle o = f.first->neighbor(f.second);
    outer.push_back({o, o->index(f.first), inside(f.first)});
  }
  const Vertex_handle v = dt.insert_in_hole(p, cells.begin(), cells.end(), hole.front().first, hole.front().second);
  v->info() = {next_vertex_id++, false};
  vertices[v->info().id] = v;
  std::vector<Cell_handle>& created = tmp.created;
  created.clear();
  for (const Outer& o : outer) {
    const Cell_handle k = o.cell->neighbor(o.index);
    k->info() = {kNoId, o.inside};
    created.push_back(k);
  }
  sort_cells(dt, created, tmp);
  for (const Cell_handle k : created)
    if (k->info().inside) {
      k->info().id = next_tet_id++;
      change.added_tets.push_back(added_tet(k));
      tets[k->info().id] = k;
    }
  std::sort(change.removed_tets.begin(), change.removed_tets.end());
  boundary_of(*this, created, tmp.after);
  change_faces(*this, faces_before, tmp.after, change);
  added.id = v->info().id;
  added.rest_position = x;
  change.added_vertices.push_back(added);
  hint = v->cell();
  n_inside += static_cast<int>(change.added_tets.size()) - static_cast<int>(change.removed_tets.size());
  volume += after - before;
  result.vertex = added.id;
  result.status = InsertStatus::inserted;
  return result;
}

RemoveResult LiveMesh::Impl::remove(std::span<const std::uint64_t> ids) {
  RemoveResult result;
  Scratch& tmp = scratch.front();
  std::vector<Vertex_handle>& group = tmp.group;
  group.clear();
  for (const std::uint64_t id : ids) {
    const auto found = vertices.find(id);
    if (found == vertices.end()) {
      result.status = RemoveStatus::unknown;
      return result;
    }
    if (found->second->info().reference) {
      result.status = RemoveStatus::reference;
      return result;
    }
    if (std::find(group.begin(), group.end(), found->second) != group.end())
      throw std::invalid_argument("remove: vertex " + std::to_string(id) + " is given twice");
    group.push_back(found->second);
  }
  if (group.empty()) throw std::invalid_argument("remove: no vertex given");
  // the union of the group's stars, saved (for the flags of the new cells, and a rollback): every
  // cell a removal destroys is in it, an earlier removal's new cells lying in that one's star
  std::vector<Cell_handle>& star = tmp.cells;
  star.clear();
  for (const Vertex_handle v : group) dt.incident_cells(v, std::back_inserter(star));
  if (group.size() > 1) {
    std::sort(star.begin(), star.end());
    star.erase(std::unique(star.begin(), star.end()), star.end());
  }
  sort_cells(dt, star, tmp);
  std::vector<Saved>& saved = tmp.saved;
  saved.clear();
  bool any_in = false, any_out = false;
  for (const Cell_handle c : star) {
    const bool in = inside(c);
    any_in = any_in || in;
    any_out = any_out || !in;
  }
  double before = 0.0;
  for (const Cell_handle c : star) {
    Saved s{{}, c->info(), {}, !dt.is_infinite(c)};
    for (int a = 0; a < 4; ++a) {
      s.key[static_cast<std::size_t>(a)] = dt.is_infinite(c->vertex(a)) ? kNoId : c->vertex(a)->info().id;
      if (s.finite && any_out) s.corners[static_cast<std::size_t>(a)] = xyz(c->vertex(a));  // for the flags below
    }
    std::sort(s.key.begin(), s.key.end());
    if (inside(c)) before += cell_volume(c);
    saved.push_back(s);
  }
  FaceList& faces_before = tmp.before;
  boundary_of(*this, star, faces_before);
  std::vector<std::pair<Point, VertexInfo>>& removed = tmp.removed;
  removed.clear();

  // the new cells that are left once the whole group is out (a later removal destroys some of an
  // earlier one's)
  std::vector<Cell_handle>& created = tmp.created;
  created.clear();
  for (const Vertex_handle v : group) {
    if (!created.empty()) {
      std::vector<Cell_handle>& gone = tmp.gone;
      gone.clear();
      dt.incident_cells(v, std::back_inserter(gone));
      std::sort(gone.begin(), gone.end());
      created.erase(std::remove_if(created.begin(), created.end(),
                                   [&](Cell_handle c) { return std::binary_search(gone.begin(), gone.end(), c); }),
                    created.end());
    }
    removed.emplace_back(v->point(), v->info());
    vertices.erase(v->info().id);
    dt.remove_and_give_new_cells(v, std::back_inserter(created));
  }
  sort_cells(dt, created, tmp);

  // flags of the new cells: inside when in the inside part of the old stars (by their centroid)
  double after = 0.0;
  bool flat = false;
  for (const Cell_handle c : created) {
    bool in = false;
    if (!dt.is_infinite(c)) {
      if (!any_out) {
        in = true;
      } else {
        const Eigen::Vector3d centroid =
            (xyz(c->vertex(0)) + xyz(c->vertex(1)) + xyz(c->vertex(2)) + xyz(c->vertex(3))) / 4.0;
        double best = -INFINITY;
        for (const Saved& s : saved) {
          if (!s.finite) continue;
          const auto& q = s.corners;
          const double whole = signed_volume(q[0], q[1], q[2], q[3]);
          double lowest = INFINITY;
          for (int a = 0; a < 4; ++a) {
            std::array<Eigen::Vector3d, 4> r = q;
            r[static_cast<std::size_t>(a)] = centroid;
            lowest = std::min(lowest, signed_volume(r[0], r[1], r[2], r[3]) / whole);
          }
          if (lowest > best) {
            best = lowest;
            in = s.info.inside;
          }
        }
      }
    }
    c->info() = {kNoId, in};
    if (in) {
      const double vol = cell_volume(c);
      flat = flat || too_flat(vol, xyz(c->vertex(0)), xyz(c->vertex(1)), xyz(c->vertex(2)), xyz(c->vertex(3)));
      after += vol;
    }
  }
  if (flat || !any_in || !(std::abs(after - before) <= 1e-9 * before)) {
    // roll back: the Delaunay tetrahedralisation of a point set is unique (CGAL breaks ties by a
    // symbolic perturbation), so inserting the points again gives back the old stars, and leaves every
    // other cell as it was (its circumsphere holds none of them)
    Cell_handle near = created.front();
    std::vector<Cell_handle>& again = tmp.gone;
    again.clear();
    for (auto k = removed.size(); k-- > 0;) {
      const Vertex_handle w = dt.insert(removed[k].first, near);
      w->info() = removed[k].second;
      vertices[w->info().id] = w;
      near = w->cell();
      group[k] = w;
    }
    for (const Vertex_handle w : group) dt.incident_cells(w, std::back_inserter(again));
    std::sort(again.begin(), again.end());
    again.erase(std::unique(again.begin(), again.end()), again.end());
    for (const Cell_handle c : again) {
      std::array<std::uint64_t, 4> key;
      for (int a = 0; a < 4; ++a) key[static_cast<std::size_t>(a)] = dt.is_infinite(c->vertex(a)) ? kNoId : c->vertex(a)->info().id;
      std::sort(key.begin(), key.end());
      const auto match = std::find_if(saved.begin(), saved.end(), [&](const Saved& s) { return s.key == key; });
      if (match == saved.end()) throw std::logic_error("live mesh: a removal could not be rolled back");
      c->info() = match->info;
      if (c->info().inside) tets[c->info().id] = c;  // the same tet in a new cell
    }
    hint = near;
    result.status = flat ? RemoveStatus::flat : RemoveStatus::boundary_conflict;
    return result;
  }

  MeshChange& change = result.change;
  change.removed_tets.reserve(saved.size());
  change.added_tets.reserve(created.size());
  for (const Saved& s : saved)
    if (s.info.inside) {
      change.removed_tets.push_back(s.info.id);
      tets.erase(s.info.id);
    }
  for (const Cell_handle c : created)
    if (c->info().inside) {
      c->info().id = next_tet_id++;
      change.added_tets.push_back(added_tet(c));
      tets[c->info().id] = c;
    }
  std::sort(change.removed_tets.begin(), change.removed_tets.end());
  for (const auto& [point, info] : removed) change.removed_vertices.push_back(info.id);
  boundary_of(*this, created, tmp.after);
  change_faces(*this, faces_before, tmp.after, change);
  hint = created.front();
  n_inside += static_cast<int>(change.added_tets.size()) - static_cast<int>(change.removed_tets.size());
  volume += after - before;
  result.status = RemoveStatus::removed;
  return result;
}

LiveMesh::LiveMesh(const Model& model, const LiveMeshOptions& options) : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  m.options = options;
  if (!(std::isfinite(options.min_edge_length) && options.min_edge_length >= 0.0))
    throw std::invalid_argument("min_edge_length must be finite and >= 0 [m]");
  if (options.max_split_depth < 0 || options.max_split_depth > 64) throw std::invalid_argument("max_split_depth must be in [0, 64]");
  m.scratch.resize(static_cast<std::size_t>(options.max_split_depth) + 1);  // never resized (insert recurses holding its own)
  std::shared_lock guard(model.lock);
  const int nv = model.n_vertices(), nt = model.n_tets();
  if (nt == 0) throw std::invalid_argument("live mesh: the model has no tets");
  // the Delaunay tetrahedralisation of the vertices, each with its id
  std::vector<std::pair<Point, VertexInfo>> points;
  points.reserve(static_cast<std::size_t>(nv));
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(INFINITY), hi = -lo;
  for (int v = 0; v < nv; ++v) {
    const Eigen::Vector3d x(model.rest_positions[3 * static_cast<std::size_t>(v)], model.rest_positions[3 * static_cast<std::size_t>(v) + 1],
                            model.rest_positions[3 * static_cast<std::size_t>(v) + 2]);
    lo = lo.cwiseMin(x);
    hi = hi.cwiseMax(x);
    points.emplace_back(to_point(x), VertexInfo{model.vertex_ids[static_cast<std::size_t>(v)], true});
  }
  if (m.options.min_edge_length == 0.0) m.options.min_edge_length = 1e-3 * (hi - lo).norm();
  m.dt.insert(points.begin(), points.end());
  if (static_cast<int>(m.dt.number_of_vertices()) != nv)
    throw std::invalid_argument("live mesh: " + std::to_string(nv - static_cast<int>(m.dt.number_of_vertices())) +
                                " vertices coincide with others (a cracked body cannot be kept as one Delaunay mesh)");
  IdMap<Vertex_handle> by_id;
  by_id.reserve(static_cast<std::size_t>(nv));
  for (auto v = m.dt.finite_vertices_begin(); v != m.dt.finite_vertices_end(); ++v) by_id[v->info().id] = v;
  auto handle = [&](int slot) { return by_id.at(model.vertex_ids[static_cast<std::size_t>(slot)]); };

  // the model's tets that are Delaunay cells keep their ids
  std::vector<int> unmatched;
  for (int t = 0; t < nt; ++t) {
    Cell_handle c;
    const int* k = model.tets.data() + 4 * static_cast<std::size_t>(t);
    if (m.dt.is_cell(handle(k[0]), handle(k[1]), handle(k[2]), handle(k[3]), c))
      c->info() = {model.tet_ids[static_cast<std::size_t>(t)], true};
    else
      unmatched.push_back(t);
  }
  if (!unmatched.empty()) {
    // the domain by its boundary: each boundary triangle must be a Delaunay face; the cells behind
    // them are inside, and so is every cell reached from those without crossing the boundary
    for (auto c = m.dt.all_cells_begin(); c != m.dt.all_cells_end(); ++c) c->info() = {};
    double model_volume = 0.0, hull_volume = 0.0;
    for (int t = 0; t < nt; ++t) model_volume += model.tet_volumes[static_cast<std::size_t>(t)];
    for (auto c = m.dt.finite_cells_begin(); c != m.dt.finite_cells_end(); ++c) hull_volume += cell_volume(c);
    if (std::abs(hull_volume - model_volume) <= 1e-9 * model_volume) {
      // a convex body: the domain is the hull, whatever the triangulation of its faces
      for (auto c = m.dt.finite_cells_begin(); c != m.dt.finite_cells_end(); ++c) c->info().inside = true;
    } else {
      const TetMesh rest = detail::rest_mesh_unlocked(model);
      const Faces boundary = boundary_faces(rest);
      std::set<std::pair<Cell_handle, int>> walls;
      std::vector<Cell_handle> todo;
      for (Eigen::Index f = 0; f < boundary.rows(); ++f) {
        Cell_handle c;
        int i = 0, j = 0, k = 0;
        const Vertex_handle a = handle(boundary(f, 0)), b = handle(boundary(f, 1)), d = handle(boundary(f, 2));
        if (!m.dt.is_facet(a, b, d, c, i, j, k)) {
          std::ostringstream s;
          s << "live mesh: boundary triangle (" << boundary(f, 0) << ", " << boundary(f, 1) << ", " << boundary(f, 2)
            << ") is not a face of the Delaunay tetrahedralisation of the vertices: the live mesh needs a Delaunay boundary "
               "(mesh the surface with `viscera mesh surface`)";
          throw std::invalid_argument(s.str());
        }
        const int opposite = 6 - i - j - k;
        const Cell_handle n = c->neighbor(opposite);
        walls.insert({c, opposite});
        walls.insert({n, n->index(c)});
        // the inside cell has its fourth vertex behind the outward face
        const Cell_handle in = !m.dt.is_infinite(c->vertex(opposite)) &&
                                       CGAL::orientation(a->point(), b->point(), d->point(), c->vertex(opposite)->point()) == CGAL::NEGATIVE
                                   ? c
                                   : n;
        todo.push_back(in);
      }
      while (!todo.empty()) {
        const Cell_handle c = todo.back();
        todo.pop_back();
        if (c->info().inside) continue;
        if (m.dt.is_infinite(c)) throw std::invalid_argument("live mesh: the mesh's boundary is not closed");
        c->info().inside = true;
        for (int f = 0; f < 4; ++f)
          if (!walls.count({c, f}) && !c->neighbor(f)->info().inside) todo.push_back(c->neighbor(f));
      }
    }
    // ids: the model's tets that are cells keep theirs
    std::map<std::array<std::uint64_t, 4>, std::uint64_t> model_tets;
    for (int t = 0; t < nt; ++t) {
      std::array<std::uint64_t, 4> key;
      for (int a = 0; a < 4; ++a) key[static_cast<std::size_t>(a)] = model.vertex_ids[static_cast<std::size_t>(model.tets[4 * static_cast<std::size_t>(t) + a])];
      std::sort(key.begin(), key.end());
      model_tets[key] = model.tet_ids[static_cast<std::size_t>(t)];
    }
    m.next_tet_id = model.next_tet_id;
    std::set<std::uint64_t> kept;
    for (auto c = m.dt.finite_cells_begin(); c != m.dt.finite_cells_end(); ++c) {
      if (!c->info().inside) continue;
      std::array<std::uint64_t, 4> key;
      for (int a = 0; a < 4; ++a) key[static_cast<std::size_t>(a)] = c->vertex(a)->info().id;
      std::sort(key.begin(), key.end());
      const auto found = model_tets.find(key);
      if (found != model_tets.end()) {
        c->info().id = found->second;
        kept.insert(found->second);
      } else {
        c->info().id = m.next_tet_id++;
        m.initial.added_tets.push_back(added_tet(c));
      }
    }
    for (int t = 0; t < nt; ++t)
      if (!kept.count(model.tet_ids[static_cast<std::size_t>(t)])) m.initial.removed_tets.push_back(model.tet_ids[static_cast<std::size_t>(t)]);
  }
  m.next_vertex_id = model.next_vertex_id;
  m.next_tet_id = std::max(m.next_tet_id, model.next_tet_id);
  // the domain's volume, vertices and boundary faces
  double model_volume = 0.0;
  for (int t = 0; t < nt; ++t) model_volume += model.tet_volumes[static_cast<std::size_t>(t)];
  std::vector<Cell_handle> all;
  for (auto c = m.dt.finite_cells_begin(); c != m.dt.finite_cells_end(); ++c)
    if (c->info().inside) {
      m.tets[c->info().id] = c;
      ++m.n_inside;
      m.volume += cell_volume(c);
      all.push_back(c);
    }
  if (!(std::abs(m.volume - model_volume) <= 1e-9 * model_volume)) {
    std::ostringstream s;
    s << "live mesh: the Delaunay cells inside the boundary have volume " << m.volume << " m^3, the mesh " << model_volume
      << " m^3 (its tets overlap, or its boundary is not Delaunay)";
    throw std::invalid_argument(s.str());
  }
  m.vertices = std::move(by_id);
  for (const auto& [key, face] : boundary_of(m, all)) m.faces[key] = m.next_face_id++;
  m.hint = all.front();
}

LiveMesh::~LiveMesh() = default;
LiveMesh::LiveMesh(LiveMesh&&) noexcept = default;
LiveMesh& LiveMesh::operator=(LiveMesh&&) noexcept = default;

const LiveMeshOptions& LiveMesh::options() const { return impl_->options; }

MeshChange LiveMesh::initial_change() { return std::exchange(impl_->initial, MeshChange{}); }

InsertResult LiveMesh::insert(const Eigen::Vector3d& point, Mode mode, double min_edge) {
  if (!point.allFinite()) throw std::invalid_argument("insert: the point is not finite");
  if (!(min_edge >= 0.0)) throw std::invalid_argument("insert: min_edge must be >= 0 [m]");
  if (mode != Mode::point && mode != Mode::refinement) throw std::invalid_argument("insert: mode out of range");
  InsertResult r = impl_->insert(point, 0, Cell_handle(), mode == Mode::refinement, min_edge);
  impl_->counters.add(r.status);
  return r;
}

RemoveResult LiveMesh::remove(std::uint64_t id) { return remove(std::span<const std::uint64_t>(&id, 1)); }

RemoveResult LiveMesh::remove(std::span<const std::uint64_t> ids) {
  RemoveResult r = impl_->remove(ids);
  if (r.ok())
    impl_->counters.removed += static_cast<long>(ids.size());
  else
    impl_->counters.add(r.status);
  return r;
}

int LiveMesh::n_vertices() const { return static_cast<int>(impl_->vertices.size()); }
int LiveMesh::n_tets() const { return impl_->n_inside; }
double LiveMesh::volume() const { return impl_->volume; }
bool LiveMesh::has_vertex(std::uint64_t id) const { return impl_->vertices.count(id) != 0; }
bool LiveMesh::is_reference(std::uint64_t id) const {
  const auto found = impl_->vertices.find(id);
  return found != impl_->vertices.end() && found->second->info().reference;
}
Eigen::Vector3d LiveMesh::position(std::uint64_t id) const {
  const auto found = impl_->vertices.find(id);
  if (found == impl_->vertices.end()) throw std::out_of_range("live mesh: no vertex " + std::to_string(id));
  return mesh::to_eigen(found->second->point());
}
namespace {

// calls f(v, w) for vertex id's handle v and the other end w of each domain edge at it, once per inside
// cell holding the edge
template <class F>
void for_each_neighbour(const LiveMesh::Impl& m, std::uint64_t id, F&& f) {
  const auto found = m.vertices.find(id);
  if (found == m.vertices.end()) throw std::out_of_range("live mesh: no vertex " + std::to_string(id));
  std::vector<Cell_handle> star;
  m.dt.incident_cells(found->second, std::back_inserter(star));
  for (const Cell_handle c : star)
    if (m.inside(c))
      for (int a = 0; a < 4; ++a)
        if (c->vertex(a) != found->second) f(found->second, c->vertex(a));
}

// the shortest and longest domain edge at a vertex [m]
std::pair<double, double> edge_range(const LiveMesh::Impl& m, std::uint64_t id) {
  double shortest = INFINITY, longest = 0.0;
  for_each_neighbour(m, id, [&](Vertex_handle v, Vertex_handle w) {
    const double l = (xyz(w) - xyz(v)).norm();
    shortest = std::min(shortest, l);
    longest = std::max(longest, l);
  });
  return {shortest, longest};
}

}  // namespace

double LiveMesh::shortest_edge(std::uint64_t id) const { return edge_range(*impl_, id).first; }
double LiveMesh::longest_edge(std::uint64_t id) const { return edge_range(*impl_, id).second; }
std::vector<std::uint64_t> LiveMesh::neighbours(std::uint64_t id) const {
  std::vector<std::uint64_t> out;
  for_each_neighbour(*impl_, id, [&](Vertex_handle, Vertex_handle w) { out.push_back(w->info().id); });
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

bool LiveMesh::find_tet(std::uint64_t id, LiveTet& t) const {
  const auto found = impl_->tets.find(id);
  if (found == impl_->tets.end()) return false;
  t.id = id;
  for (int a = 0; a < 4; ++a) {
    t.vertices[static_cast<std::size_t>(a)] = found->second->vertex(a)->info().id;
    t.points[static_cast<std::size_t>(a)] = xyz(found->second->vertex(a));
  }
  return true;
}

std::vector<std::uint64_t> LiveMesh::vertices() const {
  std::vector<std::uint64_t> out;
  out.reserve(impl_->vertices.size());
  for (const auto& [id, v] : impl_->vertices) out.push_back(id);
  std::sort(out.begin(), out.end());
  return out;
}
std::vector<std::uint64_t> LiveMesh::non_reference_vertices() const {
  std::vector<std::uint64_t> out;
  for (const auto& [id, v] : impl_->vertices)
    if (!v->info().reference) out.push_back(id);
  std::sort(out.begin(), out.end());
  return out;
}
void LiveMesh::for_each_tet(const std::function<void(const LiveTet&)>& visit) const {
  for (auto c = impl_->dt.finite_cells_begin(); c != impl_->dt.finite_cells_end(); ++c) {
    if (!c->info().inside) continue;
    LiveTet t{c->info().id, {}, {}};
    for (int a = 0; a < 4; ++a) {
      t.vertices[static_cast<std::size_t>(a)] = c->vertex(a)->info().id;
      t.points[static_cast<std::size_t>(a)] = mesh::to_eigen(c->vertex(a)->point());
    }
    visit(t);
  }
}
std::vector<BoundaryFace> LiveMesh::boundary() const {
  std::vector<Cell_handle> all;
  for (auto c = impl_->dt.finite_cells_begin(); c != impl_->dt.finite_cells_end(); ++c) all.push_back(c);
  std::vector<BoundaryFace> out;
  for (auto& [key, face] : boundary_of(*impl_, all)) {
    face.id = impl_->faces.at(key);
    out.push_back(face);
  }
  std::sort(out.begin(), out.end(), [](const BoundaryFace& a, const BoundaryFace& b) { return a.id < b.id; });
  return out;
}
TetMesh LiveMesh::mesh(std::vector<std::uint64_t>* vertex_ids, std::vector<std::uint64_t>* tet_ids) const {
  const std::vector<std::uint64_t> ids = vertices();
  std::unordered_map<std::uint64_t, int> row;
  TetMesh out;
  out.vertices.resize(static_cast<Eigen::Index>(ids.size()), 3);
  for (std::size_t i = 0; i < ids.size(); ++i) {
    row[ids[i]] = static_cast<int>(i);
    out.vertices.row(static_cast<Eigen::Index>(i)) = position(ids[i]).transpose();
  }
  std::vector<std::pair<std::uint64_t, std::array<int, 4>>> tets;
  for_each_tet([&](const LiveTet& t) {
    tets.push_back({t.id, {row.at(t.vertices[0]), row.at(t.vertices[1]), row.at(t.vertices[2]), row.at(t.vertices[3])}});
  });
  std::sort(tets.begin(), tets.end());
  out.tets.resize(static_cast<Eigen::Index>(tets.size()), 4);
  for (std::size_t t = 0; t < tets.size(); ++t)
    for (int a = 0; a < 4; ++a) out.tets(static_cast<Eigen::Index>(t), a) = tets[t].second[static_cast<std::size_t>(a)];
  if (vertex_ids) *vertex_ids = ids;
  if (tet_ids) {
    tet_ids->clear();
    for (const auto& t : tets) tet_ids->push_back(t.first);
  }
  return out;
}

void LiveMesh::validate() const {
  const Impl& m = *impl_;
  auto fail = [](const std::string& what) { throw std::logic_error("live mesh invalid: " + what); };
  if (!m.dt.is_valid(false)) fail("CGAL's validity check of the triangulation fails");
  std::set<std::uint64_t> ids;
  std::set<std::uint64_t> in_domain;
  std::vector<Cell_handle> all;
  int n = 0;
  for (auto c = m.dt.all_cells_begin(); c != m.dt.all_cells_end(); ++c) {
    all.push_back(c);
    if (!c->info().inside) continue;
    if (m.dt.is_infinite(c)) fail("an infinite cell is inside");
    if (!(cell_volume(c) > 0.0)) fail("inside cell " + std::to_string(c->info().id) + " has no positive volume");
    if (c->info().id == kNoId || !ids.insert(c->info().id).second) fail("inside cell ids missing or repeated");
    for (int a = 0; a < 4; ++a) in_domain.insert(c->vertex(a)->info().id);
    ++n;
  }
  if (n != m.n_inside || m.tets.size() != static_cast<std::size_t>(n)) fail("the count of inside cells");
  for (const auto& [id, c] : m.tets)
    if (c->info().id != id || !c->info().inside) fail("the tet id map");
  if (in_domain.size() != m.vertices.size() || m.vertices.size() != m.dt.number_of_vertices())
    fail("every vertex must be in an inside cell, and in the id map");
  for (const auto& [id, v] : m.vertices)
    if (v->info().id != id) fail("the vertex id map");
  const auto faces = boundary_of(m, all);
  if (faces.size() != m.faces.size()) fail("the boundary faces differ from those between inside and outside cells");
  for (const auto& [key, face] : faces)
    if (!m.faces.count(key)) fail("a boundary face has no id");
}

const LiveMesh::Counters& LiveMesh::counters() const { return impl_->counters; }

}  // namespace viscera
