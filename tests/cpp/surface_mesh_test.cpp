// SPDX-License-Identifier: GPL-3.0-or-later
#include "viscera/surface_mesh.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <thread>

#include "viscera/quality.hpp"

namespace viscera {
namespace {

// the regular octahedron of circumradius r [m], outward oriented
SurfaceMesh octahedron(double r = 0.05, Eigen::Vector3d centre = Eigen::Vector3d::Zero()) {
  SurfaceMesh s;
  s.vertices.resize(6, 3);
  s.vertices << r, 0, 0, -r, 0, 0, 0, r, 0, 0, -r, 0, 0, 0, r, 0, 0, -r;
  s.vertices.rowwise() += centre.transpose();
  s.faces.resize(8, 3);
  s.faces << 0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5;
  return s;
}

// the boundary of the tet (a, b, c, d) given positively oriented, outward
void add_tet_surface(SurfaceMesh& s, const std::array<Eigen::Vector3d, 4>& p) {
  const auto v0 = static_cast<int>(s.vertices.rows());
  s.vertices.conservativeResize(v0 + 4, 3);
  for (int a = 0; a < 4; ++a) s.vertices.row(v0 + a) = p[a];
  const auto f0 = s.faces.rows();
  s.faces.conservativeResize(f0 + 4, 3);
  s.faces.row(f0) << v0 + 1, v0 + 2, v0 + 3;
  s.faces.row(f0 + 1) << v0 + 0, v0 + 3, v0 + 2;
  s.faces.row(f0 + 2) << v0 + 0, v0 + 1, v0 + 3;
  s.faces.row(f0 + 3) << v0 + 0, v0 + 2, v0 + 1;
}

std::array<Eigen::Vector3d, 4> corner(double a, Eigen::Vector3d o = Eigen::Vector3d::Zero()) {
  return {o, o + Eigen::Vector3d(a, 0, 0), o + Eigen::Vector3d(0, a, 0), o + Eigen::Vector3d(0, 0, a)};
}

std::string surface_error(const SurfaceMesh& s) {
  try {
    check_surface(s);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

std::string mesh_error(const SurfaceMesh& s, const SurfaceMeshOptions& o) {
  try {
    mesh_surface(s, o);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

#define EXPECT_HAS(text, part) EXPECT_NE(std::string(text).find(part), std::string::npos) << (text)

// --- meshing

TEST(SurfaceMesh, OctahedronIsMeshedAsADelaunayTetrahedralisation) {
  const SurfaceMesh s = octahedron();
  EXPECT_TRUE(check_surface(s).empty());
  const double volume = enclosed_volume(s);
  EXPECT_NEAR(volume, 4.0 / 3.0 * std::pow(0.05, 3), 1e-15);
  SurfaceMeshOptions o;
  o.edge_length = 0.03;  // the default facet distance, 0.6 mm: the creases cut within 2%
  const TetMesh m = mesh_surface(s, o);
  EXPECT_NO_THROW(validate(m));
  EXPECT_GT(m.tets.rows(), 10);
  EXPECT_NEAR(tet_volumes(m).sum() / volume, 1.0, 0.02);
  const DelaunayReproduction d = delaunay_reproduction(m);
  EXPECT_TRUE(d.all_tets());
  EXPECT_TRUE(d.boundary());
  const TetQuality q = tet_quality(m);
  EXPECT_LE(q.max_radius_edge, 2.0 + 1e-9);
  EXPECT_GT(q.min_dihedral_deg, 0.0);
  // every vertex inside or on the octahedron |x| + |y| + |z| <= r
  for (Eigen::Index v = 0; v < m.vertices.rows(); ++v) EXPECT_LE(m.vertices.row(v).cwiseAbs().sum(), 0.05 * (1 + 1e-9));

  // deterministic; an inward surface and a scaled one mesh as well
  const TetMesh again = mesh_surface(s, o);
  EXPECT_EQ(again.vertices, m.vertices);
  EXPECT_EQ(again.tets, m.tets);
  SurfaceMesh inward = s;
  inward.faces.col(1).swap(inward.faces.col(2));
  EXPECT_LT(enclosed_volume(inward), 0.0);
  EXPECT_NEAR(tet_volumes(mesh_surface(inward, o)).sum() / volume, 1.0, 0.02);  // (not the same tets)
  SurfaceMesh small = s;
  small.vertices /= 100.0;
  SurfaceMeshOptions scaled = o;
  scaled.scale = 100.0;
  EXPECT_NEAR(tet_volumes(mesh_surface(small, scaled)).sum() / volume, 1.0, 0.02);
}

TEST(SurfaceMesh, AnInterruptSeenByTheWatcherThreadStopsTheMesherInsideItsRefinement) {
  const SurfaceMesh s = octahedron();
  SurfaceMeshOptions o;
  o.edge_length = 0.03;
  // a callback that never fires changes nothing
  const TetMesh plain = mesh_surface(s, o);
  const TetMesh polled = mesh_surface(s, o, [] { return false; });
  EXPECT_EQ(polled.vertices, plain.vertices);
  EXPECT_EQ(polled.tets, plain.tets);

  // fired by the call's watcher thread after 5 of its polls (about 0.1 s), inside Mesh_3 (about 3 s
  // for this mesh of 2e5 tets): the call stops there, with Interrupted
  o.edge_length = 0.0015;
  const std::thread::id caller = std::this_thread::get_id();
  std::atomic<int> watcher_polls{0};
  const auto interrupted = [&] { return std::this_thread::get_id() != caller && ++watcher_polls >= 5; };
  EXPECT_THROW(mesh_surface(s, o, interrupted), Interrupted);
  EXPECT_EQ(watcher_polls.load(), 5);  // (the watcher ended at the first true)
  // fired from the start: the call stops after the surface's checks
  int calls = 0;
  EXPECT_THROW(mesh_surface(s, o, [&] { return ++calls > 0; }), Interrupted);
  EXPECT_EQ(calls, 1);
}

TEST(SurfaceMesh, TwoPiecesAndACavity) {
  SurfaceMesh two = octahedron(0.05);
  const SurfaceMesh other = octahedron(0.05, Eigen::Vector3d(0.2, 0, 0));
  two.vertices.conservativeResize(12, 3);
  two.vertices.bottomRows(6) = other.vertices;
  two.faces.conservativeResize(16, 3);
  two.faces.bottomRows(8) = other.faces.array() + 6;
  SurfaceMeshOptions o;
  o.edge_length = 0.03;  // the default facet distance, 0.6 mm: the creases cut within 2%
  EXPECT_TRUE(check_surface(two).empty());
  EXPECT_NEAR(tet_volumes(mesh_surface(two, o)).sum() / enclosed_volume(two), 1.0, 0.02);

  // a small octahedron inside a large one: a cavity if it faces inward, an error if outward
  SurfaceMesh hollow = octahedron(0.05);
  const SurfaceMesh inner = octahedron(0.02);
  hollow.vertices.conservativeResize(12, 3);
  hollow.vertices.bottomRows(6) = inner.vertices;
  hollow.faces.conservativeResize(16, 3);
  hollow.faces.bottomRows(8) = inner.faces.array() + 6;
  EXPECT_HAS(surface_error(hollow), "not oriented as the boundary of one solid");
  hollow.faces.bottomRows(8).col(1).swap(hollow.faces.bottomRows(8).col(2));
  EXPECT_TRUE(check_surface(hollow).empty());
  const double volume = enclosed_volume(hollow);
  EXPECT_NEAR(volume, 4.0 / 3.0 * (std::pow(0.05, 3) - std::pow(0.02, 3)), 1e-15);
  o.edge_length = 0.015;
  EXPECT_NEAR(tet_volumes(mesh_surface(hollow, o)).sum() / volume, 1.0, 0.02);
}

// --- what is wrong with a surface, in one line

TEST(SurfaceMesh, ErrorsSayWhatIsWrong) {
  EXPECT_HAS(surface_error(SurfaceMesh{}), "empty");

  SurfaceMesh nan = octahedron();
  nan.vertices(2, 1) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_HAS(surface_error(nan), "vertex 2");
  EXPECT_HAS(surface_error(nan), "non-finite");

  SurfaceMesh far = octahedron();
  far.vertices(4, 2) = 1e234;  // (CGAL's inside tests would shoot degenerate rays from it)
  EXPECT_HAS(surface_error(far), "vertex 4 (0, 0, 1e+234) lies beyond 1e+12 of the origin");

  SurfaceMesh range = octahedron();
  range.faces(3, 1) = 6;
  EXPECT_HAS(surface_error(range), "face 3 has vertex index 6 out of range");

  SurfaceMesh repeated = octahedron();
  repeated.faces(1, 2) = repeated.faces(1, 0);
  EXPECT_HAS(surface_error(repeated), "repeats a vertex");

  SurfaceMesh open = octahedron();
  open.faces.conservativeResize(7, 3);
  EXPECT_HAS(surface_error(open), "not closed: 3 boundary edges");

  SurfaceMesh flipped = octahedron();
  std::swap(flipped.faces(0, 1), flipped.faces(0, 2));
  EXPECT_HAS(surface_error(flipped), "not consistently oriented: 3 edges");

  SurfaceMesh twice = octahedron();
  twice.faces.conservativeResize(9, 3);
  twice.faces.row(8) = twice.faces.row(0);
  EXPECT_HAS(surface_error(twice), "the same triangle");

  SurfaceMesh flat = octahedron();
  flat.vertices.conservativeResize(7, 3);
  flat.vertices.row(6) << 0.025, 0.025, 0.0;  // the midpoint of vertices 0 and 2
  flat.faces.conservativeResize(9, 3);
  flat.faces.row(8) << 0, 6, 2;
  EXPECT_HAS(surface_error(flat), "degenerate face");
  EXPECT_HAS(surface_error(flat), "collinear");

  // two tets sharing an edge: an edge of four faces; sharing a vertex: a pinched vertex
  SurfaceMesh edge;
  add_tet_surface(edge, corner(1.0));
  add_tet_surface(edge, {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0, -1, 0),
                         Eigen::Vector3d(0, 0, -1)});
  edge.faces = edge.faces.unaryExpr([](int i) { return i == 4 ? 0 : i == 5 ? 1 : i; }).eval();
  EXPECT_HAS(surface_error(edge), "not manifold: 1 edge shared by more than two faces");
  SurfaceMesh point;
  add_tet_surface(point, corner(1.0));
  add_tet_surface(point, corner(-1.0));
  point.faces.bottomRows(4).col(1).swap(point.faces.bottomRows(4).col(2));  // corner(-1) is inverted
  point.faces = point.faces.unaryExpr([](int i) { return i == 4 ? 0 : i; }).eval();
  EXPECT_HAS(surface_error(point), "not manifold: 1 vertex where separate fans");

  // two tets through each other
  SurfaceMesh crossing;
  add_tet_surface(crossing, corner(1.0));
  add_tet_surface(crossing, corner(1.0, Eigen::Vector3d(0.2, 0.2, 0.2)));
  const std::string message = surface_error(crossing);
  EXPECT_HAS(message, "self-intersecting");
  EXPECT_HAS(message, "pairs of faces cross, the first faces");
  const auto warnings = check_surface(crossing, true);
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_HAS(warnings[0], "self-intersecting");
  for (const std::string& m : {message}) EXPECT_EQ(m.find('\n'), std::string::npos);
}

TEST(SurfaceMesh, OptionsAreChecked) {
  const SurfaceMesh s = octahedron();
  SurfaceMeshOptions o;
  EXPECT_HAS(mesh_error(s, o), "edge_length must be finite and positive");
  o.edge_length = 0.03;
  o.radius_edge_bound = 1.5;
  EXPECT_HAS(mesh_error(s, o), "radius_edge_bound");
  o.radius_edge_bound = 2.0;
  o.facet_angle_deg = 40;
  EXPECT_HAS(mesh_error(s, o), "facet_angle_deg");
  o.facet_angle_deg = 25;
  o.facet_distance = 1e-9;
  EXPECT_HAS(mesh_error(s, o), "facet_distance");
  o.facet_distance = 0.0;
  o.scale = -1;
  EXPECT_HAS(mesh_error(s, o), "scale");
  o.scale = 1e300;
  EXPECT_HAS(mesh_error(s, o), "scale");
  o.scale = 1.0;
  SurfaceMesh away = s;
  away.vertices.col(0).array() += 2e6;
  EXPECT_HAS(mesh_error(away, o), "from the origin");
  o.edge_length = 1e-5;  // 0.1 m across: about 1e9 tets
  EXPECT_HAS(mesh_error(s, o), "edge_length 1e-05 m is too small");
  o.edge_length = 0.03;
  SurfaceMesh open = s;
  open.faces.conservativeResize(7, 3);
  EXPECT_HAS(mesh_error(open, o), "not closed");
}

TEST(SurfaceMesh, SubnormalCoordinatesAreZero) {
  // a subnormal coordinate made Mesh_3 meet a NaN (GMP then raised SIGFPE): the mesher takes it as 0
  SurfaceMesh s = octahedron();
  s.vertices(4, 0) = 1e-320;
  SurfaceMeshOptions o;
  o.edge_length = 0.03;
  const TetMesh m = mesh_surface(s, o);
  EXPECT_NO_THROW(validate(m));
}

TEST(SurfaceMesh, DelaunayReproductionOfANonDelaunayPair) {
  // two tets on a flat triangle: the Delaunay triangulation of the five points has three tets around
  // the edge between the apexes instead; its boundary is the same
  TetMesh m;
  m.vertices.resize(5, 3);
  m.vertices << 1, 0, 0, -0.5, 0.866, 0, -0.5, -0.866, 0, 0, 0, 0.2, 0, 0, -0.2;
  m.tets.resize(2, 4);
  m.tets << 0, 1, 2, 3, 0, 2, 1, 4;
  ASSERT_NO_THROW(validate(m));
  const DelaunayReproduction d = delaunay_reproduction(m);
  EXPECT_EQ(d.tets, 2u);
  EXPECT_EQ(d.tets_found, 0u);
  EXPECT_EQ(d.boundary_faces, 6u);
  EXPECT_EQ(d.boundary_faces_found, 6u);
  EXPECT_FALSE(d.all_tets());
  EXPECT_TRUE(d.boundary());
}

}  // namespace
}  // namespace viscera
