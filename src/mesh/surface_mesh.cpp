// SPDX-License-Identifier: GPL-3.0-or-later
// The initial tet mesh of a closed triangle surface: the surface's checks, CGAL Mesh_3 without
// feature protection, perturbation or exudation (every vertex keeps weight zero), and the check that
// a plain Delaunay triangulation of the output vertices reproduces the output.
// Its own translation unit: Mesh_3 takes about a minute and 3.4 GB to compile.

#include "viscera/surface_mesh.hpp"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <limits>
#include <map>
#include <mutex>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <stop_token>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

#include <CGAL/Box_intersection_d/Box_with_info_d.h>
#include <CGAL/Delaunay_triangulation_3.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Mesh_complex_3_in_triangulation_3.h>
#include <CGAL/Mesh_3/Dump_c3t3.h>
#include <CGAL/Mesh_criteria_3.h>
#include <CGAL/Mesh_error_code.h>
#include <CGAL/Mesh_triangulation_3.h>
#include <CGAL/Polygon_mesh_processing/orientation.h>
#include <CGAL/Polygon_mesh_processing/self_intersections.h>
#include <CGAL/Polyhedral_mesh_domain_3.h>
#include <CGAL/Random.h>
#include <CGAL/exceptions.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/Triangulation_vertex_base_with_info_3.h>
#include <CGAL/box_intersection_d.h>
#include <CGAL/make_mesh_3.h>
#include <CGAL/refine_mesh_3.h>

namespace viscera {

namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;
using Polyhedron = CGAL::Surface_mesh<Point>;
using Domain = CGAL::Polyhedral_mesh_domain_3<Polyhedron, Kernel>;
using Tr = CGAL::Mesh_triangulation_3<Domain, CGAL::Default, CGAL::Sequential_tag>::type;
using C3t3 = CGAL::Mesh_complex_3_in_triangulation_3<Tr>;
using Criteria = CGAL::Mesh_criteria_3<Tr>;

namespace PMP = CGAL::Polygon_mesh_processing;

}  // namespace
}  // namespace viscera

// Mesh_3 writes its complex to dump-bug.mesh and dump-bug.binary.cgal in the working folder before it
// reports some internal errors: not from a library, and not for this complex (the error is reported)
template <>
struct CGAL::Dump_c3t3<viscera::C3t3, true> {
  void dump_c3t3(const viscera::C3t3&, const std::string&) const {}
};

namespace viscera {
namespace {

// the self-intersections counted, and the pairs of overlapping face boxes examined, at most
constexpr unsigned kMaxIntersections = 1000;
constexpr double kMinBoxPairs = 1e7, kBoxPairsPerFace = 100;
// the largest coordinate check_surface takes, in any unit: beyond, a point plus a unit vector (the
// rays of CGAL's inside tests) is the point again
constexpr double kMaxCoordinate = 1e12;
// the scaled surface's largest extent and distance from the origin [m], for the mesher
constexpr double kMinExtent = 1e-6, kMaxExtent = 1e6;
// coordinates [m] the mesher takes as 0
constexpr double kTiny = 1e-100;
// tets a unit of volume / edge_length^3, and vertices a tet: the interior of a large body (measured
// at radius-edge bound 2: 4 to 9 tets); the refinement the surface needs comes on top (on the livers
// at 1-2 cm, 15 to 90 tets a unit in all), and the bound on the vertices below catches it
constexpr double kTetsPerEdgeCube = 10.0, kVerticesPerTet = 0.2;
// and at least this many tets a unit of the surface's area over edge_length^2 (the boundary's facets
// alone: measured 17 to 69 on a liver, a sphere, a cube, a torus and a plate; the volume misses a
// body thinner than the edge length, a plate of 1 m x 1 m x 0.1 mm ran for minutes)
constexpr double kTetsPerAreaEdgeSquare = 10.0;
// Mesh_3 stops at this many vertices (the estimate's margin, and a hard bound on the work)
constexpr double kMaxVerticesFactor = 10.0, kMinMaxVertices = 2e5, kHardMaxVertices = 1.5e6;
// the largest relative difference between the tet mesh's volume and the surface's enclosed volume
// (the livers at 1-2 cm: within 1 %)
constexpr double kMaxVolumeError = 0.1;
// the seed of every random choice of the mesher
constexpr unsigned kSeed = 0;

// How often the watcher below polls the interrupt callback
constexpr auto kInterruptPoll = std::chrono::milliseconds(20);

// Mesh_3 reads only an atomic flag between two refinement steps: while it runs, a thread of the
// call's own polls the callback and sets the flag (nothing without a callback).
class InterruptWatcher {
 public:
  explicit InterruptWatcher(const InterruptCallback& interrupted) {
    if (!interrupted) return;
    thread_ = std::jthread([this, &interrupted](std::stop_token done) {
      std::mutex mutex;
      std::condition_variable_any wake;  // (woken only by `done`)
      std::unique_lock lock(mutex);
      while (!done.stop_requested()) {
        if (interrupted()) {
          stop_.store(true, std::memory_order_release);
          return;
        }
        wake.wait_for(lock, done, kInterruptPoll, [] { return false; });
      }
    });
  }
  InterruptWatcher(const InterruptWatcher&) = delete;
  InterruptWatcher& operator=(const InterruptWatcher&) = delete;
  ~InterruptWatcher() = default;  // (the thread is asked to stop, and joined)
  std::atomic<bool>* flag() { return &stop_; }

 private:
  std::atomic<bool> stop_{false};
  std::jthread thread_;  // (last: it ends before the flag goes)
};

// between two phases of mesh_surface
void poll(const InterruptCallback& interrupted) {
  if (interrupted && interrupted()) throw Interrupted("mesh_surface: interrupted");
}

std::string xyz(const Eigen::Vector3d& p) {
  std::ostringstream s;
  s.precision(6);
  s << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return s.str();
}

std::string vertex_text(const Vertices& v, int i) { return "vertex " + std::to_string(i) + " " + xyz(v.row(i)); }

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument("surface: " + what); }

// one of CGAL's own checks failed (a CGAL::Failure_exception, several lines): a runtime_error, one line
[[noreturn]] void failed(const std::string& who, const CGAL::Failure_exception& e, const std::string& advice = "") {
  std::string what = e.message().empty() ? e.expression() : e.message();
  std::replace(what.begin(), what.end(), '\n', ' ');
  while (!what.empty() && what.back() == ' ') what.pop_back();
  throw std::runtime_error(who + " (" + what + ", " + e.filename().substr(e.filename().rfind('/') + 1) + ":" +
                           std::to_string(e.line_number()) + ")" + advice);
}

struct UnionFind {
  std::vector<int> parent;
  explicit UnionFind(std::size_t n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int find(int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  void unite(int a, int b) { parent[find(a)] = find(b); }
};

// a surface that passed every check, as CGAL's Surface_mesh (only the vertices that faces use),
// outward oriented
struct CheckedSurface {
  Polyhedron mesh;
  std::vector<int> original_vertex;  // mesh vertex -> input vertex
  std::vector<int> face_component;   // face -> its connected component
  int components = 0;
  double volume = 0.0;               // enclosed [m^3], > 0 once oriented outward
  std::vector<std::string> warnings;  // the self-intersections, when allowed
};

void check_finite(const SurfaceMesh& s) {
  for (Eigen::Index v = 0; v < s.vertices.rows(); ++v)
    if (!s.vertices.row(v).allFinite())
      fail(vertex_text(s.vertices, static_cast<int>(v)) + " has a non-finite coordinate");
}

// where faces f and g cross, for the message: where an edge of one passes through the other (decided
// with exact predicates on the input points, the point itself in double: no construction feeds a
// predicate), else the centre of their corners (coplanar overlaps)
Eigen::Vector3d crossing_point(const SurfaceMesh& s, int f, int g) {
  auto point = [&](int i) { return Point(s.vertices(i, 0), s.vertices(i, 1), s.vertices(i, 2)); };
  for (const auto& [a, b] : {std::pair{f, g}, std::pair{g, f}}) {
    const std::array<int, 3> t{s.faces(b, 0), s.faces(b, 1), s.faces(b, 2)};
    for (int e = 0; e < 3; ++e) {
      const int p = s.faces(a, e), q = s.faces(a, (e + 1) % 3);
      const auto op = CGAL::orientation(point(t[0]), point(t[1]), point(t[2]), point(p));
      const auto oq = CGAL::orientation(point(t[0]), point(t[1]), point(t[2]), point(q));
      if (op == CGAL::COPLANAR || oq == CGAL::COPLANAR || op == oq) continue;
      const auto s0 = CGAL::orientation(point(p), point(q), point(t[0]), point(t[1]));
      const auto s1 = CGAL::orientation(point(p), point(q), point(t[1]), point(t[2]));
      const auto s2 = CGAL::orientation(point(p), point(q), point(t[2]), point(t[0]));
      if ((s0 == -s1 && s0 != CGAL::COPLANAR) || (s1 == -s2 && s1 != CGAL::COPLANAR) ||
          (s2 == -s0 && s2 != CGAL::COPLANAR))
        continue;
      const Eigen::Vector3d x0 = s.vertices.row(t[0]), x1 = s.vertices.row(t[1]), x2 = s.vertices.row(t[2]);
      const Eigen::Vector3d xp = s.vertices.row(p), xq = s.vertices.row(q);
      const Eigen::Vector3d n = (x1 - x0).cross(x2 - x0);
      const double dp = n.dot(xp - x0), dq = n.dot(xq - x0);
      return xp + (xq - xp) * (dp / (dp - dq));
    }
  }
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (int a = 0; a < 3; ++a) centre += (s.vertices.row(s.faces(f, a)) + s.vertices.row(s.faces(g, a))).transpose() / 6.0;
  return centre;
}

// the checks of check_surface, in its order; the surface as a Surface_mesh for the mesher
CheckedSurface checked(const SurfaceMesh& s, bool allow_self_intersections) {
  const Eigen::Index nv = s.vertices.rows(), nf = s.faces.rows();
  if (nv == 0 || nf == 0)
    fail("empty (" + std::to_string(nv) + " vertices, " + std::to_string(nf) + " faces)");
  check_finite(s);
  for (Eigen::Index v = 0; v < s.vertices.rows(); ++v)
    if (s.vertices.row(v).cwiseAbs().maxCoeff() > kMaxCoordinate) {
      std::ostringstream m;
      m << vertex_text(s.vertices, static_cast<int>(v)) << " lies beyond " << kMaxCoordinate
        << " of the origin: too far for the geometry of the checks (a unit of length far too small?)";
      fail(m.str());
    }

  // indices in range, no repeated corner
  for (Eigen::Index f = 0; f < nf; ++f) {
    for (int a = 0; a < 3; ++a)
      if (s.faces(f, a) < 0 || s.faces(f, a) >= nv) {
        std::ostringstream m;
        m << "face " << f << " has vertex index " << s.faces(f, a) << " out of range [0, " << nv << ")";
        fail(m.str());
      }
    const auto r = s.faces.row(f);
    if (r[0] == r[1] || r[1] == r[2] || r[0] == r[2]) {
      std::ostringstream m;
      m << "face " << f << " (vertices " << r[0] << ", " << r[1] << ", " << r[2]
        << ") repeats a vertex: it is degenerate";
      fail(m.str());
    }
  }
  auto point = [&](int i) { return Point(s.vertices(i, 0), s.vertices(i, 1), s.vertices(i, 2)); };

  // zero area, decided exactly
  {
    Eigen::Index count = 0, first = -1;
    for (Eigen::Index f = 0; f < nf; ++f)
      if (CGAL::collinear(point(s.faces(f, 0)), point(s.faces(f, 1)), point(s.faces(f, 2))) && count++ == 0) first = f;
    if (count) {
      const auto r = s.faces.row(first);
      std::ostringstream m;
      m << count << " degenerate face" << (count > 1 ? "s" : "") << " (zero area: collinear corners), the first face "
        << first << " (vertices " << r[0] << ", " << r[1] << ", " << r[2] << ") at " << xyz(s.vertices.row(r[0]));
      fail(m.str());
    }
  }

  // the same triangle twice
  {
    std::vector<std::pair<std::array<int, 3>, int>> sorted(static_cast<std::size_t>(nf));
    for (Eigen::Index f = 0; f < nf; ++f) {
      std::array<int, 3> k{s.faces(f, 0), s.faces(f, 1), s.faces(f, 2)};
      std::sort(k.begin(), k.end());
      sorted[static_cast<std::size_t>(f)] = {k, static_cast<int>(f)};
    }
    std::sort(sorted.begin(), sorted.end());
    for (std::size_t i = 1; i < sorted.size(); ++i)
      if (sorted[i].first == sorted[i - 1].first) {
        const auto& k = sorted[i].first;
        std::ostringstream m;
        m << "faces " << sorted[i - 1].second << " and " << sorted[i].second << " are the same triangle (vertices "
          << k[0] << ", " << k[1] << ", " << k[2] << "): not manifold";
        fail(m.str());
      }
  }

  // edges: each of exactly two faces, traversed in opposite directions
  struct HalfEdge {
    int lo, hi, face;
    bool forward;  // traversed lo -> hi
    bool operator<(const HalfEdge& o) const { return std::tie(lo, hi, face) < std::tie(o.lo, o.hi, o.face); }
  };
  std::vector<HalfEdge> half(3 * static_cast<std::size_t>(nf));
  for (Eigen::Index f = 0; f < nf; ++f)
    for (int a = 0; a < 3; ++a) {
      const int u = s.faces(f, a), w = s.faces(f, (a + 1) % 3);
      half[3 * static_cast<std::size_t>(f) + a] = {std::min(u, w), std::max(u, w), static_cast<int>(f), u < w};
    }
  std::sort(half.begin(), half.end());
  std::size_t open = 0, crowded = 0, flipped = 0;
  const HalfEdge *first_open = nullptr, *first_crowded = nullptr, *first_flipped = nullptr;
  std::size_t first_crowded_faces = 0;
  UnionFind faces(static_cast<std::size_t>(nf));
  std::vector<std::pair<int, int>> pairs;  // the two faces of each edge (for the fans)
  std::vector<std::pair<int, int>> pair_edges;
  for (std::size_t i = 0; i < half.size();) {
    std::size_t j = i;
    while (j < half.size() && half[j].lo == half[i].lo && half[j].hi == half[i].hi) ++j;
    const std::size_t k = j - i;
    if (k == 1) {
      if (open++ == 0) first_open = &half[i];
    } else if (k > 2) {
      if (crowded++ == 0) first_crowded = &half[i], first_crowded_faces = k;
    } else {
      if (half[i].forward == half[i + 1].forward && flipped++ == 0) first_flipped = &half[i];
      faces.unite(half[i].face, half[i + 1].face);
      pairs.emplace_back(half[i].face, half[i + 1].face);
      pair_edges.emplace_back(half[i].lo, half[i].hi);
    }
    i = j;
  }
  if (open) {
    std::ostringstream m;
    m << "not closed: " << open << " boundary edge" << (open > 1 ? "s" : "")
      << " (edges of one face only), the first between " << vertex_text(s.vertices, first_open->lo) << " and "
      << vertex_text(s.vertices, first_open->hi) << " (face " << first_open->face << ")";
    fail(m.str());
  }
  if (crowded) {
    std::ostringstream m;
    m << "not manifold: " << crowded << " edge" << (crowded > 1 ? "s" : "") << " shared by more than two faces, the first ("
      << first_crowded_faces << " faces) between " << vertex_text(s.vertices, first_crowded->lo) << " and "
      << vertex_text(s.vertices, first_crowded->hi);
    fail(m.str());
  }
  if (flipped) {
    const HalfEdge& e = *first_flipped;
    const int other = (&e + 1)->face;
    std::ostringstream m;
    m << "not consistently oriented: " << flipped << " edge" << (flipped > 1 ? "s" : "")
      << " traversed the same way by both faces, the first between " << vertex_text(s.vertices, e.lo) << " and "
      << vertex_text(s.vertices, e.hi) << " (faces " << e.face << " and " << other << ")";
    fail(m.str());
  }

  // vertices: the faces around each form one fan (corners joined across the edges they share)
  {
    auto corner = [&](int f, int v) {
      for (int a = 0; a < 3; ++a)
        if (s.faces(f, a) == v) return 3 * f + a;
      return -1;  // not reached: v is a corner of f
    };
    UnionFind corners(3 * static_cast<std::size_t>(nf));
    for (std::size_t e = 0; e < pairs.size(); ++e)
      for (const int v : {pair_edges[e].first, pair_edges[e].second})
        corners.unite(corner(pairs[e].first, v), corner(pairs[e].second, v));
    std::vector<std::pair<int, int>> fans;  // (vertex, fan) of every corner
    fans.reserve(3 * static_cast<std::size_t>(nf));
    for (Eigen::Index f = 0; f < nf; ++f)
      for (int a = 0; a < 3; ++a) fans.emplace_back(s.faces(f, a), corners.find(3 * static_cast<int>(f) + a));
    std::sort(fans.begin(), fans.end());
    fans.erase(std::unique(fans.begin(), fans.end()), fans.end());
    std::size_t pinched = 0;
    int first = -1;
    for (std::size_t i = 1; i < fans.size(); ++i)
      if (fans[i].first == fans[i - 1].first && (i < 2 || fans[i - 2].first != fans[i].first) && pinched++ == 0)
        first = fans[i].first;
    if (pinched) {
      std::ostringstream m;
      m << "not manifold: " << pinched << " vertex" << (pinched > 1 ? "es" : "")
        << " where separate fans of faces meet (the surface touches itself at a point), the first "
        << vertex_text(s.vertices, first);
      fail(m.str());
    }
  }

  // the Surface_mesh of the used vertices
  CheckedSurface out;
  std::vector<int> index(static_cast<std::size_t>(nv), -1);
  for (Eigen::Index f = 0; f < nf; ++f)
    for (int a = 0; a < 3; ++a) {
      int& i = index[static_cast<std::size_t>(s.faces(f, a))];
      if (i < 0) {
        i = static_cast<int>(out.original_vertex.size());
        out.original_vertex.push_back(s.faces(f, a));
        out.mesh.add_vertex(point(s.faces(f, a)));
      }
    }
  for (Eigen::Index f = 0; f < nf; ++f) {
    const auto face = out.mesh.add_face(Polyhedron::Vertex_index(index[s.faces(f, 0)]),
                                        Polyhedron::Vertex_index(index[s.faces(f, 1)]),
                                        Polyhedron::Vertex_index(index[s.faces(f, 2)]));
    if (face == Polyhedron::null_face() || static_cast<Eigen::Index>(face.idx()) != f)
      fail("face " + std::to_string(f) + " cannot be added to a manifold surface (not manifold)");
  }

  // self-intersections: first the pairs of overlapping face boxes, bounded, then the exact tests
  {
    using Box = CGAL::Box_intersection_d::Box_with_info_d<double, 3, int, CGAL::Box_intersection_d::ID_EXPLICIT>;
    std::vector<Box> boxes;
    boxes.reserve(static_cast<std::size_t>(nf));
    for (Eigen::Index f = 0; f < nf; ++f) {
      const auto r = s.faces.row(f);
      boxes.emplace_back(point(r[0]).bbox() + point(r[1]).bbox() + point(r[2]).bbox(), static_cast<int>(f));
    }
    const double cap = std::max(kMinBoxPairs, kBoxPairsPerFace * static_cast<double>(nf));
    struct TooMany {};
    double box_pairs = 0;
    try {
      CGAL::box_self_intersection_d(boxes.begin(), boxes.end(), [&](const Box&, const Box&) {
        if (++box_pairs > cap) throw TooMany{};
      });
    } catch (const TooMany&) {
      std::ostringstream m;
      m << "too tangled to check for self-intersections: more than " << cap
        << " pairs of faces with overlapping bounding boxes (long, thin faces laid across each other?)";
      fail(m.str());
    }
    std::vector<std::pair<Polyhedron::Face_index, Polyhedron::Face_index>> crossing;
    PMP::self_intersections(out.mesh, std::back_inserter(crossing),
                            CGAL::parameters::maximum_number(kMaxIntersections));
    if (!crossing.empty()) {
      const auto [f, g] = crossing.front();
      const Eigen::Vector3d at = crossing_point(s, static_cast<int>(f.idx()), static_cast<int>(g.idx()));
      std::ostringstream m;
      m << "self-intersecting: " << crossing.size() << (crossing.size() >= kMaxIntersections ? " or more" : "")
        << " pair" << (crossing.size() > 1 ? "s" : "") << " of faces cross, the first faces " << f.idx() << " and "
        << g.idx() << " near " << xyz(at);
      if (!allow_self_intersections) fail(m.str());
      out.warnings.push_back("surface: " + m.str());
    }
  }

  // the enclosed volume, the orientation of the components against their nesting
  out.volume = enclosed_volume(s.vertices, s.faces);
  if (!(std::isfinite(out.volume) && out.volume != 0.0)) {
    std::ostringstream m;
    m << "encloses no volume (" << out.volume << " m^3 by the divergence theorem: flat, or too small for double)";
    fail(m.str());
  }
  if (out.volume < 0.0) {
    PMP::reverse_face_orientations(out.mesh);
    out.volume = -out.volume;
  }
  out.face_component.resize(static_cast<std::size_t>(nf));
  std::vector<int> label(static_cast<std::size_t>(nf), -1);
  for (Eigen::Index f = 0; f < nf; ++f) {
    int& l = label[static_cast<std::size_t>(faces.find(static_cast<int>(f)))];
    if (l < 0) l = out.components++;
    out.face_component[static_cast<std::size_t>(f)] = l;
  }
  // (a question for surfaces without self-intersections only)
  if (out.components > 1 && out.warnings.empty() && !PMP::does_bound_a_volume(out.mesh)) {
    std::ostringstream m;
    m << "its " << out.components << " pieces are not oriented as the boundary of one solid (a piece inside another "
      << "must face the other way, as a cavity does; pieces side by side the same way)";
    fail(m.str());
  }
  return out;
}

// up to 14 vertices of each component: the extremes along the axes and the cube diagonals (on a box,
// its corners), each with a face it belongs to; with them every piece of the surface is found
std::vector<std::pair<int, int>> extreme_vertices(const CheckedSurface& s) {
  static const double kDirections[14][3] = {{1, 0, 0},  {-1, 0, 0}, {0, 1, 0},   {0, -1, 0},  {0, 0, 1},
                                            {0, 0, -1}, {1, 1, 1},  {1, 1, -1},  {1, -1, 1},  {1, -1, -1},
                                            {-1, 1, 1}, {-1, 1, -1}, {-1, -1, 1}, {-1, -1, -1}};
  const int nc = s.components;
  std::vector<std::array<std::pair<double, int>, 14>> best(static_cast<std::size_t>(nc));
  std::vector<std::array<int, 14>> best_face(static_cast<std::size_t>(nc));
  for (auto& b : best) b.fill({-std::numeric_limits<double>::infinity(), -1});
  for (const auto f : s.mesh.faces()) {
    const int c = s.face_component[f.idx()];
    for (const auto v : CGAL::vertices_around_face(s.mesh.halfedge(f), s.mesh)) {
      const Point& p = s.mesh.point(v);
      for (int d = 0; d < 14; ++d) {
        const double along = kDirections[d][0] * p.x() + kDirections[d][1] * p.y() + kDirections[d][2] * p.z();
        if (along > best[c][d].first) {
          best[c][d] = {along, static_cast<int>(v.idx())};
          best_face[c][d] = static_cast<int>(f.idx());
        }
      }
    }
  }
  std::vector<std::pair<int, int>> out;
  for (int c = 0; c < nc; ++c)
    for (int d = 0; d < 14; ++d) out.emplace_back(best[c][d].second, best_face[c][d]);
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end(), [](auto& a, auto& b) { return a.first == b.first; }), out.end());
  return out;
}

void check_options(const SurfaceMeshOptions& o) {
  auto bad = [](const std::string& what, double value, const std::string& rule) {
    std::ostringstream m;
    m << what << " must be " << rule << ", got " << value;
    throw std::invalid_argument(m.str());
  };
  if (!(std::isfinite(o.edge_length) && o.edge_length > 0.0)) bad("edge_length", o.edge_length, "finite and positive [m]");
  if (!(std::isfinite(o.radius_edge_bound) && o.radius_edge_bound >= 2.0))
    bad("radius_edge_bound", o.radius_edge_bound, "finite and at least 2 (below, Delaunay refinement may not end)");
  if (!(std::isfinite(o.facet_distance) && (o.facet_distance == 0.0 || o.facet_distance >= o.edge_length / 1000.0))) {
    std::ostringstream rule;
    rule << "0 (edge_length / 50) or at least edge_length / 1000 = " << o.edge_length / 1000.0 << " m";
    bad("facet_distance", o.facet_distance, rule.str());
  }
  if (!(std::isfinite(o.facet_angle_deg) && o.facet_angle_deg > 0.0 && o.facet_angle_deg <= 30.0))
    bad("facet_angle_deg", o.facet_angle_deg, "in (0, 30] degrees (above 30, refinement may not end)");
  if (!(std::isfinite(o.scale) && o.scale > 0.0)) bad("scale", o.scale, "finite and positive");
}

// sets CGAL's default random generator (which Mesh_3 uses for its far points) for a scope
struct SeededDefaultRandom {
  CGAL::Random saved = CGAL::get_default_random();
  explicit SeededDefaultRandom(unsigned seed) { CGAL::get_default_random() = CGAL::Random(seed); }
  ~SeededDefaultRandom() { CGAL::get_default_random() = saved; }
};

}  // namespace

std::vector<std::string> check_surface(const SurfaceMesh& surface, bool allow_self_intersections) {
  try {
    return checked(surface, allow_self_intersections).warnings;
  } catch (const CGAL::Failure_exception& e) {
    failed("check_surface: a CGAL check failed", e);
  }
}

double enclosed_volume(const SurfaceMesh& surface) { return enclosed_volume(surface.vertices, surface.faces); }

TetMesh mesh_surface(const SurfaceMesh& input, const SurfaceMeshOptions& options, const InterruptCallback& interrupted) {
  check_options(options);
  const double h = options.edge_length;
  const double distance = options.facet_distance == 0.0 ? h / 50.0 : options.facet_distance;

  // the surface, scaled and checked
  check_finite(input);
  SurfaceMesh surface{input.vertices * options.scale, input.faces};
  for (Eigen::Index v = 0; v < surface.vertices.rows(); ++v)
    if (!surface.vertices.row(v).allFinite()) {
      std::ostringstream m;
      m << "scale " << options.scale << " makes " << vertex_text(input.vertices, static_cast<int>(v))
        << " overflow";
      throw std::invalid_argument(m.str());
    }
  if (surface.faces.rows() > 0 && surface.vertices.rows() > 0) {
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (Eigen::Index f = 0; f < surface.faces.rows(); ++f)
      for (int a = 0; a < 3; ++a) {
        const int i = surface.faces(f, a);
        if (i < 0 || i >= surface.vertices.rows()) continue;  // check_surface reports it
        lo = lo.cwiseMin(surface.vertices.row(i).transpose());
        hi = hi.cwiseMax(surface.vertices.row(i).transpose());
      }
    const double extent = (hi - lo).maxCoeff(), reach = std::max(lo.cwiseAbs().maxCoeff(), hi.cwiseAbs().maxCoeff());
    if (extent > 0.0 && !(extent >= kMinExtent && extent <= kMaxExtent)) {
      std::ostringstream m;
      m << "scale " << options.scale << " makes the surface " << extent << " m across: outside [" << kMinExtent
        << ", " << kMaxExtent << "] m";
      throw std::invalid_argument(m.str());
    }
    if (reach > kMaxExtent) {
      std::ostringstream m;
      m << "the surface lies up to " << reach << " m from the origin (scale " << options.scale
        << "): the mesher takes coordinates within " << kMaxExtent << " m of it";
      throw std::invalid_argument(m.str());
    }
  }
  // (after the extent's check, which a scale that flushes every coordinate to 0 passed)
  // coordinates below 1e-100 m are 0 (subnormal ones made Mesh_3's AABB queries meet NaN and abort)
  surface.vertices = surface.vertices.unaryExpr([](double x) { return std::abs(x) < kTiny ? 0.0 : x; });
  CheckedSurface checked_surface = checked(surface, options.allow_self_intersections);
  poll(interrupted);

  // the size of the mesh, estimated up front
  double area = 0.0;
  for (Eigen::Index f = 0; f < surface.faces.rows(); ++f) {
    const Eigen::Vector3d a = surface.vertices.row(surface.faces(f, 0)), b = surface.vertices.row(surface.faces(f, 1)),
                          c = surface.vertices.row(surface.faces(f, 2));
    area += 0.5 * (b - a).cross(c - a).norm();
  }
  const double by_volume = kTetsPerEdgeCube * checked_surface.volume / (h * h * h),
               by_area = kTetsPerAreaEdgeSquare * area / (h * h), estimate = std::max(by_volume, by_area);
  if (estimate > kMaxSurfaceMeshTets) {
    std::ostringstream m;
    m << "edge_length " << h << " m is too small for this surface: its ";
    if (by_area > by_volume)
      m << "area " << area << " m^2";
    else
      m << "volume " << checked_surface.volume << " m^3";
    m << " would make ";
    if (std::isfinite(estimate))
      m << "about " << estimate << " tets, more than " << kMaxSurfaceMeshTets;
    else  // (h^3 underflows below about 1e-103 m)
      m << "more than " << kMaxSurfaceMeshTets << " tets";
    m << "; use at least "
      << std::max(std::cbrt(kTetsPerEdgeCube * checked_surface.volume / kMaxSurfaceMeshTets),
                  std::sqrt(kTetsPerAreaEdgeSquare * area / kMaxSurfaceMeshTets))
      << " m";
    throw std::invalid_argument(m.str());
  }
  const auto max_vertices = static_cast<std::size_t>(
      std::min(kHardMaxVertices, std::max(kMinMaxVertices, kMaxVerticesFactor * kVerticesPerTet * estimate)));

  // the domain and the criteria
  CGAL::Random random(kSeed);
  const Domain domain(checked_surface.mesh, &random);
  namespace params = CGAL::parameters;
  const Criteria criteria(params::facet_angle = options.facet_angle_deg, params::facet_size = h,
                          params::facet_distance = distance, params::cell_radius_edge_ratio = options.radius_edge_bound,
                          params::cell_size = h);

  // initial points: the domain's own (rays from the centre of its box) and the extreme vertices of
  // every component
  const SeededDefaultRandom seeded(kSeed);
  C3t3 c3t3;
  {
    std::vector<std::pair<Domain::Point_3, Domain::Index>> initial;
    domain.construct_initial_points_object()(std::back_inserter(initial));
    for (const auto& [v, f] : extreme_vertices(checked_surface)) {
      const auto face = Polyhedron::Face_index(static_cast<Polyhedron::size_type>(f));
      initial.emplace_back(checked_surface.mesh.point(Polyhedron::Vertex_index(static_cast<Polyhedron::size_type>(v))),
                           domain.index_from_surface_patch_index(
                               domain.make_surface_index(std::make_pair(face, &checked_surface.mesh))));
    }
    auto weighted = c3t3.triangulation().geom_traits().construct_weighted_point_3_object();
    for (const auto& [p, index] : initial) {
      const auto v = c3t3.triangulation().insert(weighted(p));
      if (v != Tr::Vertex_handle()) {
        c3t3.set_dimension(v, 2);
        c3t3.set_index(v, index);
      }
    }
  }

  // refinement: no perturbation, exudation or smoothing (vertex weights stay zero)
  CGAL::Mesh_error_code error = CGAL::CGAL_MESH_3_NO_ERROR;
  try {
    InterruptWatcher watcher(interrupted);
    CGAL::refine_mesh_3(c3t3, domain, criteria, params::no_perturb(), params::no_exude(), params::no_odt(),
                        params::no_lloyd(), params::no_reset_c3t3(),
                        params::mesh_3_options(params::maximal_number_of_vertices = max_vertices,
                                               params::pointer_to_error_code = &error,
                                               params::pointer_to_stop_atomic_boolean = watcher.flag()));
  } catch (const CGAL::Failure_exception& e) {
    failed("mesh_surface: CGAL Mesh_3 failed on this surface", e, ": try another edge_length or facet_distance");
  }
  if (error == CGAL::CGAL_MESH_3_STOPPED) throw Interrupted("mesh_surface: interrupted");
  if (error == CGAL::CGAL_MESH_3_MAXIMAL_NUMBER_OF_VERTICES_REACHED) {
    std::ostringstream m;
    m << "meshing stopped at " << max_vertices << " vertices (about " << estimate
      << " tets were expected): parts of the surface need far finer facets than edge_length " << h
      << " m (thin or sharply curved parts, or a facet_distance of " << distance << " m too small for them)";
    throw std::invalid_argument(m.str());
  }
  if (error != CGAL::CGAL_MESH_3_NO_ERROR)
    throw std::runtime_error("mesh_surface: Mesh_3 stopped: " + CGAL::mesh_error_string(error));

  // the cells inside, their vertices numbered in order of first use
  const Tr& tr = c3t3.triangulation();
  std::vector<std::array<Tr::Vertex_handle, 4>> cells;
  cells.reserve(c3t3.number_of_cells_in_complex());
  for (auto c = c3t3.cells_in_complex_begin(); c != c3t3.cells_in_complex_end(); ++c)
    cells.push_back({c->vertex(0), c->vertex(1), c->vertex(2), c->vertex(3)});
  if (cells.empty()) {
    std::ostringstream m;
    m << "the mesher found no tet inside the surface at edge_length " << h << " m (is it far larger than the body?)";
    throw std::invalid_argument(m.str());
  }
  std::map<Tr::Vertex_handle, int> number;  // (ordered by CGAL's time stamps: deterministic)
  TetMesh out;
  out.tets.resize(static_cast<Eigen::Index>(cells.size()), 4);
  std::vector<Eigen::Vector3d> points;
  for (std::size_t t = 0; t < cells.size(); ++t)
    for (int a = 0; a < 4; ++a) {
      const auto v = cells[t][a];
      auto [it, added] = number.emplace(v, static_cast<int>(points.size()));
      if (added) {
        const auto& wp = tr.point(v);
        if (wp.weight() != 0.0)
          throw std::runtime_error("mesh_surface: a mesh vertex has a non-zero weight (" + std::to_string(wp.weight()) +
                                   "): the output is not a Delaunay triangulation of its vertices");
        points.emplace_back(wp.x(), wp.y(), wp.z());
      }
      out.tets(static_cast<Eigen::Index>(t), a) = it->second;
    }
  out.vertices.resize(static_cast<Eigen::Index>(points.size()), 3);
  for (std::size_t i = 0; i < points.size(); ++i) out.vertices.row(static_cast<Eigen::Index>(i)) = points[i];
  // (the cells are positively oriented, decided exactly: as ours, (b - a) . ((c - a) x (d - a)) > 0)

  // the output must be a valid mesh and a Delaunay tetrahedralisation of its vertices
  poll(interrupted);
  try {
    validate(out);
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(std::string("mesh_surface: the mesher's output does not validate: ") + e.what() +
                             " (a tet too flat for double precision): try another edge_length or facet_distance");
  }
  // a mesh far smaller than the body is a wrong answer, not a coarse one: the edge length misses parts
  // thinner than it (Mesh_3 keeps the cells whose circumcentre is inside)
  const double held = tet_volumes(out).sum();
  if (!(std::abs(held - checked_surface.volume) <= kMaxVolumeError * checked_surface.volume)) {
    std::ostringstream m;
    m.precision(3);
    m << "the tet mesh holds " << 100.0 * held / checked_surface.volume << " % of the " << checked_surface.volume
      << " m^3 the surface encloses (more than " << 100.0 * kMaxVolumeError << " % off): edge_length " << h
      << " m is too coarse for this surface's thinner parts; use a smaller edge_length";
    if (options.facet_distance > h)  // (a facet distance past the edge length lets the boundary stray that far)
      m << ", or a facet_distance (" << options.facet_distance << " m) below it";
    throw std::invalid_argument(m.str());
  }
  poll(interrupted);
  const DelaunayReproduction d = delaunay_reproduction(out);
  if (!d.all_tets()) {
    std::ostringstream m;
    m << "mesh_surface: the Delaunay triangulation of the output's " << out.vertices.rows() << " vertices lacks "
      << d.tets - d.tets_found << " of its " << d.tets << " tets and " << d.boundary_faces - d.boundary_faces_found
      << " of its " << d.boundary_faces << " boundary triangles";
    throw std::runtime_error(m.str());
  }
  return out;
}

DelaunayReproduction delaunay_reproduction(const TetMesh& mesh) {
  using VertexBase = CGAL::Triangulation_vertex_base_with_info_3<int, Kernel>;
  using Tds = CGAL::Triangulation_data_structure_3<VertexBase>;
  using Delaunay = CGAL::Delaunay_triangulation_3<Kernel, Tds>;
  const Eigen::Index nv = mesh.vertices.rows();
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    for (int a = 0; a < 4; ++a)
      if (mesh.tets(t, a) < 0 || mesh.tets(t, a) >= nv)
        throw std::invalid_argument("tet " + std::to_string(t) + " has vertex index " + std::to_string(mesh.tets(t, a)) +
                                    " out of range [0, " + std::to_string(nv) + ")");
  std::vector<std::pair<Point, int>> input;
  input.reserve(static_cast<std::size_t>(nv));
  for (Eigen::Index i = 0; i < nv; ++i)
    input.emplace_back(Point(mesh.vertices(i, 0), mesh.vertices(i, 1), mesh.vertices(i, 2)), static_cast<int>(i));
  const Delaunay dt(input.begin(), input.end());
  // (a vertex that coincides with another is not a vertex of its own there: its tets are not found)

  // the tets and the Delaunay cells as sorted corner lists, compared sorted
  auto sorted = [](auto corners) {
    std::sort(corners.begin(), corners.end());
    return corners;
  };
  std::vector<std::array<int, 4>> tets, cells;
  tets.reserve(static_cast<std::size_t>(mesh.tets.rows()));
  for (Eigen::Index t = 0; t < mesh.tets.rows(); ++t)
    tets.push_back(sorted(std::array<int, 4>{mesh.tets(t, 0), mesh.tets(t, 1), mesh.tets(t, 2), mesh.tets(t, 3)}));
  cells.reserve(dt.number_of_finite_cells());
  for (auto c = dt.finite_cells_begin(); c != dt.finite_cells_end(); ++c)
    cells.push_back(sorted(std::array<int, 4>{c->vertex(0)->info(), c->vertex(1)->info(), c->vertex(2)->info(),
                                              c->vertex(3)->info()}));
  std::sort(cells.begin(), cells.end());
  DelaunayReproduction out;
  out.tets = tets.size();
  for (const auto& t : tets) out.tets_found += std::binary_search(cells.begin(), cells.end(), t);

  // the boundary triangles and the Delaunay facets likewise
  const Faces boundary = boundary_faces(mesh);
  std::vector<std::array<int, 3>> facets;
  facets.reserve(2 * cells.size() + 8);
  for (auto f = dt.finite_facets_begin(); f != dt.finite_facets_end(); ++f) {
    std::array<int, 3> k{};
    for (int a = 0, j = 0; a < 4; ++a)
      if (a != f->second) k[j++] = f->first->vertex(a)->info();
    facets.push_back(sorted(k));
  }
  std::sort(facets.begin(), facets.end());
  out.boundary_faces = static_cast<std::size_t>(boundary.rows());
  for (Eigen::Index f = 0; f < boundary.rows(); ++f)
    out.boundary_faces_found += std::binary_search(
        facets.begin(), facets.end(), sorted(std::array<int, 3>{boundary(f, 0), boundary(f, 1), boundary(f, 2)}));
  return out;
}

}  // namespace viscera
