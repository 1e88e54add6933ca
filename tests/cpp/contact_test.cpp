// SPDX-License-Identifier: GPL-3.0-or-later
// Tools, trajectories, the contact response and the split step of a tissue and a tool.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <thread>
#include <limits>
#include <set>

#include "allocations.hpp"
#include "fixtures.hpp"
#include "viscera/collide.hpp"
#include "viscera/contact_loop.hpp"
#include "viscera/contact.hpp"
#include "viscera/interaction.hpp"
#include "viscera/meshes.hpp"
#include "viscera/multires.hpp"
#include "viscera/step.hpp"
#include "viscera/tool.hpp"

namespace viscera {
namespace {

using Eigen::Vector3d;

Vector3d at(const State& s, int i) { return {s.positions[3 * i], s.positions[3 * i + 1], s.positions[3 * i + 2]}; }
Vector3d velocity(const State& s, int i) {
  return {s.velocities[3 * i], s.velocities[3 * i + 1], s.velocities[3 * i + 2]};
}

// --- tools and trajectories

TEST(Tool, TheProbesTipEndsAtTheToolOrigin) {
  const Tool probe = make_probe(0.1, 0.006, 0.01, 0.004);
  validate(probe);
  ASSERT_EQ(probe.boxes.size(), 2u);
  const Obb tip = probe.world_box(1);
  EXPECT_NEAR(tip.centre.z() - tip.half_extents.z(), 0.0, 1e-15);
  EXPECT_NEAR(tip.half_extents.x(), 0.002, 1e-15);
  const Obb shaft = probe.world_box(0);
  EXPECT_NEAR(shaft.centre.z() - shaft.half_extents.z(), 0.01, 1e-15);  // on the tip
  const Tool grasper = make_grasper();
  validate(grasper);
  EXPECT_EQ(grasper.box_names.at(2), "jaw_right");
}

TEST(Tool, APoseMovesAndTurnsItsBoxes) {
  Tool probe = make_probe();
  probe.pose.position = {1, 2, 3};
  probe.pose.orientation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Vector3d::UnitX()));
  const Obb tip = probe.world_box(1);
  // the tool's +z turns to -y
  EXPECT_TRUE(tip.centre.isApprox(Vector3d(1, 2 - 0.005, 3), 1e-12));
  EXPECT_TRUE(tip.axes.col(2).isApprox(Vector3d(0, -1, 0), 1e-12));
  EXPECT_TRUE(tip.contains(Vector3d(1, 2 - 0.009, 3)));
  EXPECT_FALSE(tip.contains(Vector3d(1, 2 + 0.001, 3)));
}

TEST(Tool, AnInvalidToolIsRefusedWithItsProblem) {
  const auto message = [](const auto& thing) {  // a tool or one box
    try {
      validate(thing);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_EQ(message(Tool{}), "the tool has no box");
  Tool flat = make_probe();
  flat.boxes[1].half_extents.z() = 0;
  EXPECT_NE(message(flat).find("box 1 (tip)"), std::string::npos);
  Tool nan = make_probe();
  nan.boxes[0].centre.x() = std::nan("");
  EXPECT_NE(message(nan).find("not finite"), std::string::npos);
  Tool skew = make_probe();
  skew.boxes[0].axes(0, 1) = 0.1;
  EXPECT_NE(message(skew).find("orthonormal"), std::string::npos);
  Tool mirrored = make_probe();
  mirrored.boxes[0].axes.col(2) *= -1;
  EXPECT_NE(message(mirrored).find("right-handed"), std::string::npos);
  Tool turned = make_probe();
  turned.pose.orientation.coeffs() *= 2;
  EXPECT_NE(message(turned).find("unit quaternion"), std::string::npos);
  EXPECT_THROW(make_probe(-1), std::invalid_argument);
  EXPECT_THROW(make_grasper(0.1, 0.01, 0.02, 0.003, std::nan("")), std::invalid_argument);
  // one box alone: the same checks, named as the box's
  EXPECT_EQ(message(make_probe().boxes[0]), "accepted");
  EXPECT_EQ(message(flat.boxes[1]), "the box has a half extent <= 0");
  EXPECT_EQ(message(nan.boxes[0]), "the box has a value that is not finite");
  EXPECT_EQ(message(mirrored.boxes[0]), "the box has axes that are not orthonormal and right-handed");
}

TEST(Trajectory, InterpolatesPositionsLinearlyAndOrientationsBySlerp) {
  const Eigen::Quaterniond quarter(Eigen::AngleAxisd(M_PI / 2, Vector3d::UnitZ()));
  const Trajectory path({{0.0, {Vector3d(0, 0, 0), Eigen::Quaterniond::Identity()}},
                         {2.0, {Vector3d(2, 0, 0), quarter}},
                         {3.0, {Vector3d(2, 1, 0), quarter}}});
  EXPECT_TRUE(path.at(1.0).position.isApprox(Vector3d(1, 0, 0)));
  EXPECT_NEAR(Eigen::AngleAxisd(path.at(1.0).orientation).angle(), M_PI / 4, 1e-12);
  EXPECT_TRUE(path.at(2.5).position.isApprox(Vector3d(2, 0.5, 0)));
  // held outside the keyframes
  EXPECT_TRUE(path.at(-1.0).position.isApprox(Vector3d(0, 0, 0)));
  EXPECT_TRUE(path.at(9.0).position.isApprox(Vector3d(2, 1, 0)));
  EXPECT_EQ(path.velocity(9.0).linear, Vector3d::Zero());
  // the velocity is the derivative of the pose
  for (double t : {0.3, 1.7, 2.2}) {
    const double h = 1e-6;
    const Twist twist = path.velocity(t);
    const Vector3d linear = (path.at(t + h).position - path.at(t - h).position) / (2 * h);
    EXPECT_TRUE(twist.linear.isApprox(linear, 1e-8)) << t;
    const Eigen::AngleAxisd turn(path.at(t + h).orientation * path.at(t - h).orientation.conjugate());
    EXPECT_NEAR((twist.angular - turn.angle() / (2 * h) * turn.axis()).norm(), 0.0, 1e-6) << t;
  }
  EXPECT_NEAR(path.velocity(1.0).angular.z(), M_PI / 4, 1e-12);
}

TEST(Trajectory, RefusesKeyframesOutOfOrderOrNotFinite) {
  const Pose pose;
  EXPECT_THROW(Trajectory(std::vector<Keyframe>{}), std::invalid_argument);
  EXPECT_THROW(Trajectory({{1.0, pose}, {1.0, pose}}), std::invalid_argument);
  EXPECT_THROW(Trajectory({{std::nan(""), pose}}), std::invalid_argument);
  Pose zero;
  zero.orientation.coeffs().setZero();
  EXPECT_THROW(Trajectory({{0.0, zero}}), std::invalid_argument);
  Pose far;
  far.position.x() = std::numeric_limits<double>::infinity();
  EXPECT_THROW(Trajectory({{0.0, far}}), std::invalid_argument);
}

// --- contact

// the block (0.1 m cube, base fixed) and a probe over its top, between the lattice's vertices
struct Pressed {
  explicit Pressed(int n = 4, const ContactOptions& options = {}) : model(make_model(box(n), test::base_fixed(box(n)))),
                                                                    state(model),
                                                                    interaction(model, state, make_probe(), options) {}
  // the tip's end from 1 mm above the top to `depth` under it, over `seconds`
  Trajectory press(double depth, double seconds) const {
    const Vector3d above(0.0612, 0.0587, 0.101), under(0.0612, 0.0587, 0.1 - depth);
    return Trajectory({{0.0, {above, Eigen::Quaterniond::Identity()}}, {seconds, {under, Eigen::Quaterniond::Identity()}}});
  }
  Model model;
  State state;
  Interaction interaction;
};

// the height of the tissue's top surface over (x, y): its upward faces at the state's positions
double top_height(const State& state, const SurfaceTree& tree, double x, double y) {
  double height = -std::numeric_limits<double>::infinity();
  for (int f = 0; f < tree.n_faces(); ++f) {
    const auto& s = tree.face_vertices(f);
    const Vector3d a = at(state, s[0]), b = at(state, s[1]), c = at(state, s[2]);
    const Vector3d n = (b - a).cross(c - a);
    if (!(n.z() > 0.5 * n.norm())) continue;
    // barycentric coordinates in the xy plane
    const double d = (b.x() - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (b.y() - a.y());
    const double wb = ((x - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (y - a.y())) / d;
    const double wc = ((b.x() - a.x()) * (y - a.y()) - (x - a.x()) * (b.y() - a.y())) / d;
    if (wb < -1e-12 || wc < -1e-12 || wb + wc > 1 + 1e-12) continue;
    height = std::max(height, a.z() + wb * (b.z() - a.z()) + wc * (c.z() - a.z()));
  }
  return height;
}

// how far the tip's bottom face reaches under the top surface [m] (sampled on a 5 x 5 grid)
double tip_penetration(const Pressed& p) {
  const Obb tip = p.interaction.tool().world_box(1);
  double worst = -std::numeric_limits<double>::infinity();
  for (int i = 0; i <= 4; ++i)
    for (int j = 0; j <= 4; ++j) {
      const Vector3d q = tip.centre + (i / 2.0 - 1) * tip.half_extents.x() * tip.axes.col(0) +
                         (j / 2.0 - 1) * tip.half_extents.y() * tip.axes.col(1) - tip.half_extents.z() * tip.axes.col(2);
      worst = std::max(worst, top_height(p.state, p.interaction.tree(), q.x(), q.y()) - q.z());
    }
  return worst;
}

// runs the press for `steps` explicit steps; returns the largest vertex depth inside the tool after a relax
double run_press(Pressed& p, int steps, double depth, std::vector<double>* penetration = nullptr) {
  const double dt = stable_dt(p.model, Integrator::symplectic_euler);
  const Trajectory path = p.press(depth, steps * dt);
  StepOptions options;
  options.dt = dt;
  double deepest = 0.0;
  for (int k = 0; k < steps; ++k) {
    p.interaction.set_pose(path.at(p.state.time), path.velocity(p.state.time));
    p.interaction.collide();
    p.interaction.relax(options);
    // inside the boxes, rounded as the contact rounds them
    for (std::size_t b = 0; b < p.interaction.tool().boxes.size(); ++b) {
      const RoundedBox box = rounded(p.interaction.tool().world_box(static_cast<int>(b)), p.interaction.options().rounding);
      for (int v = 0; v < p.model.n_vertices(); ++v) deepest = std::max(deepest, nearest_exit(box, at(p.state, v)).depth);
    }
    if (penetration) penetration->push_back(tip_penetration(p));
  }
  return deepest;
}

TEST(Contact, AfterARelaxNoVertexIsInsideTheToolAndNoFaceIsPierced) {
  Pressed p;
  std::vector<double> penetration;
  EXPECT_LE(run_press(p, 300, 0.008, &penetration), 1e-12);
  // the tip (4 mm) is narrower than the coarse faces (25 mm): it sits on them, not between vertices
  EXPECT_LE(*std::max_element(penetration.begin(), penetration.end()), 1e-9);
  EXPECT_GT(p.interaction.contact().faces, 0);
  // the tissue pushes the tool back, upwards (frictionless: along the normals of the faces under the
  // tip, which the 8 mm indentation of a 25 mm face tilts by about 20 degrees)
  const Vector3d force = p.interaction.force();
  EXPECT_GT(force.z(), 0.0);
  EXPECT_LT(std::hypot(force.x(), force.y()), 0.5 * force.z());
}

TEST(Contact, WithoutFacesTheTipSlipsBetweenCoarseVertices) {
  ContactOptions vertices_only;
  vertices_only.faces = false;
  Pressed p(4, vertices_only);
  std::vector<double> penetration;
  run_press(p, 300, 0.008, &penetration);
  EXPECT_GT(penetration.back(), 0.005);  // the tip went through the surface
}

TEST(Contact, MomentumBalance) {
  // tool force + support reaction + gravity = the rate of change of the body's momentum, each step
  Pressed p;
  const double dt = stable_dt(p.model, Integrator::symplectic_euler);
  const Trajectory path = p.press(0.006, 200 * dt);
  StepOptions options;
  options.dt = dt;
  const Model& m = p.model;
  int checked = 0;
  for (int k = 0; k < 200; ++k) {
    p.interaction.set_pose(path.at(p.state.time), path.velocity(p.state.time));
    p.interaction.collide();
    // before the step: momentum, gravity on the free vertices, the springs' pull on the fixed ones
    Vector3d momentum = Vector3d::Zero(), gravity = Vector3d::Zero(), support = Vector3d::Zero();
    for (int v = 0; v < m.n_vertices(); ++v)
      if (!m.fixed[v]) momentum += m.masses[v] * velocity(p.state, v), gravity += m.masses[v] * m.options.gravity;
    for (int s = 0; s < m.n_springs(); ++s) {
      const int i = m.springs[2 * s], j = m.springs[2 * s + 1];
      if (m.fixed[i] == m.fixed[j]) continue;
      const int fixed = m.fixed[i] ? i : j, free = m.fixed[i] ? j : i;
      const Vector3d d = at(p.state, fixed) - at(p.state, free);
      const Vector3d u = d.normalized();
      const double tension = m.stiffness[s] * (d.norm() - m.rest_lengths[s]) +
                             m.damping[s] * (velocity(p.state, fixed) - velocity(p.state, free)).dot(u);
      support += tension * u;  // the spring pulls its free end towards the fixed one: the support, through it
    }
    p.interaction.relax(options);
    Vector3d after = Vector3d::Zero();
    for (int v = 0; v < m.n_vertices(); ++v)
      if (!m.fixed[v]) after += m.masses[v] * velocity(p.state, v);
    const Vector3d tool_on_body = -p.interaction.force();
    const Vector3d residual = (after - momentum) / dt - (tool_on_body + support + gravity);
    EXPECT_LE(residual.norm(), 1e-9 * (gravity.norm() + support.norm() + tool_on_body.norm())) << k;
    checked += p.interaction.contact().faces + p.interaction.contact().vertices > 0;
  }
  EXPECT_GT(checked, 50);  // steps in contact
}

TEST(Contact, ImplicitIntegratorsKeepTheToolOut) {
  for (Integrator integrator : {Integrator::implicit_euler, Integrator::implicit_damping}) {
    Pressed p;
    StepOptions options;
    options.integrator = integrator;
    options.dt = 1e-3;
    const Trajectory path = p.press(0.01, 0.1);
    double deepest = 0.0, penetration = 0.0;
    for (int k = 0; k < 150; ++k) {
      p.interaction.set_pose(path.at(p.state.time), path.velocity(p.state.time));
      p.interaction.collide();
      p.interaction.relax(options);
      penetration = std::max(penetration, tip_penetration(p));
      for (int v = 0; v < p.model.n_vertices(); ++v)
        deepest = std::max(deepest, nearest_exit(p.interaction.tool().world_box(1), at(p.state, v)).depth);
      for (int v = 0; v < p.model.n_vertices(); ++v) ASSERT_TRUE(at(p.state, v).allFinite());
    }
    EXPECT_LE(deepest, 1e-12) << name(integrator);
    EXPECT_LE(penetration, 1e-9) << name(integrator);
    EXPECT_GT(p.interaction.force().z(), 0.0) << name(integrator);
  }
}

TEST(Pierce, FindsTheDeepestPointOfABoxUnderAFace) {
  // a unit box centred 0.3 under a big horizontal face: its top corners reach 0.2 above, the bottom 0.8 under
  Obb box{Vector3d(0, 0, -0.3), Eigen::Matrix3d::Identity(), Vector3d(0.5, 0.5, 0.5)};
  const Vector3d a(-5, -5, 0), b(5, -5, 0), c(0, 5, 0);
  Pierce deep = pierce(box, a, b, c);
  EXPECT_NEAR(deep.depth, 0.8, 1e-12);
  EXPECT_NEAR(deep.weights.sum(), 1.0, 1e-12);
  // a small face over the middle of the box's top: the prism's lines reach the bottom
  deep = pierce(box, Vector3d(-0.1, -0.1, 0), Vector3d(0.1, -0.1, 0), Vector3d(0, 0.1, 0));
  EXPECT_NEAR(deep.depth, 0.8, 1e-12);
  // turned 45 degrees about x: the edge along x is the lowest, under a face across it
  box.axes = Eigen::AngleAxisd(M_PI / 4, Vector3d::UnitX()).toRotationMatrix();
  box.centre = Vector3d(0, 0, 0.5);  // its lowest edge at 0.5 - sqrt(0.5) under the plane z = 0
  deep = pierce(box, Vector3d(-0.1, -0.1, 0), Vector3d(0.1, -0.1, 0), Vector3d(0, 0.1, 0));
  EXPECT_NEAR(deep.depth, std::sqrt(0.5) - 0.5, 1e-12);
  // a face the box does not reach under
  EXPECT_EQ(pierce(box, Vector3d(3, 3, 0), Vector3d(4, 3, 0), Vector3d(3, 4, 0)).depth, 0.0);
  // the face turned over: the box is on its inner side, its deepest point is measured the other way
  deep = pierce(box, Vector3d(-0.1, -0.1, 0), Vector3d(0, 0.1, 0), Vector3d(0.1, -0.1, 0));
  EXPECT_NEAR(deep.depth, 0.5 + std::sqrt(0.5), 1e-12);
}

TEST(Pierce, ARoundedBoxReachesItsCoresDeepestPointPlusTheRadius) {
  // a unit box (half extents 1) under a face whose plane cuts off its corner (1, 1, 1): the face's
  // outward normal points to -(1, 1, 1), its plane through (0.9, 0.9, 0.9)
  const Obb box{Vector3d::Zero(), Eigen::Matrix3d::Identity(), Vector3d(1, 1, 1)};
  const Vector3d u = Vector3d(1, 1, 1).normalized(), e1 = Vector3d(1, -1, 0).normalized(), e2 = u.cross(e1);
  const Vector3d o(0.9, 0.9, 0.9);
  // counter-clockwise seen from -u: (b - a) x (c - a) points to -u
  const Vector3d a = o + 5 * e1, b = o - 2.5 * e1 - 4.33 * e2, c = o - 2.5 * e1 + 4.33 * e2;
  ASSERT_GT((b - a).cross(c - a).dot(-u), 0.0);
  EXPECT_NEAR(pierce(box, a, b, c).depth, 0.3 / std::sqrt(3.0), 1e-12);
  // rounded by 0.05: the core's corner (0.95, 0.95, 0.95) is 0.15 / sqrt(3) under the plane, and the
  // ball round it reaches 0.05 further
  const double r = 0.05;
  const RoundedBox round = rounded(box, r);
  EXPECT_NEAR(round.core.half_extents.maxCoeff(), 0.95, 1e-15);
  const Pierce deep = pierce(round, a, b, c);
  EXPECT_NEAR(deep.depth, 0.15 / std::sqrt(3.0) + r, 1e-12);
  EXPECT_NEAR((deep.point - (Vector3d(0.95, 0.95, 0.95) + r * u)).norm(), 0.0, 1e-12);
  // under the middle of a face of the box the rounding changes nothing
  const Vector3d f(0, 0, 0.9);
  EXPECT_NEAR(pierce(round, f + Vector3d(-0.1, -0.1, 0), f + Vector3d(0, 0.1, 0), f + Vector3d(0.1, -0.1, 0)).depth,
              pierce(box, f + Vector3d(-0.1, -0.1, 0), f + Vector3d(0, 0.1, 0), f + Vector3d(0.1, -0.1, 0)).depth, 1e-12);
  // a plane that only the cut-off corner of the sharp box reaches: not pierced once rounded
  const Vector3d g(0.99, 0.99, 0.99);
  EXPECT_GT(pierce(box, g + 5 * e1, g - 2.5 * e1 - 4.33 * e2, g - 2.5 * e1 + 4.33 * e2).depth, 0.0);
  EXPECT_EQ(pierce(round, g + 5 * e1, g - 2.5 * e1 - 4.33 * e2, g - 2.5 * e1 + 4.33 * e2).depth, 0.0);
}

TEST(NearestExit, ARoundedBoxPushesOutAlongTheNormalOfItsRounding) {
  const double r = 0.1;
  const RoundedBox core = rounded(Obb{Vector3d::Zero(), Eigen::Matrix3d::Identity(), Vector3d(1, 1, 1)}, r);
  // near the edge along y at x = z = 1 of the sharp box: out along the bisector of its two faces
  Exit exit = nearest_exit(core, Vector3d(0.95, 0.3, 0.95));
  EXPECT_NEAR(exit.depth, r - std::sqrt(2.0) * 0.05, 1e-12);
  EXPECT_NEAR((exit.normal - Vector3d(1, 0, 1).normalized()).norm(), 0.0, 1e-12);
  EXPECT_NEAR((exit.point - (Vector3d(0.9, 0.3, 0.9) + r * Vector3d(1, 0, 1).normalized())).norm(), 0.0, 1e-12);
  // on the sharp box's edge: outside the rounded box
  EXPECT_LE(nearest_exit(core, Vector3d(1, 0.3, 1)).depth, 0.0);
  // inside the core: through its nearest face, to the rounded box's flat face
  exit = nearest_exit(core, Vector3d(0.2, 0.1, 0.85));
  EXPECT_NEAR(exit.depth, 0.05 + r, 1e-12);
  EXPECT_NEAR((exit.point - Vector3d(0.2, 0.1, 1.0)).norm(), 0.0, 1e-12);
  EXPECT_NEAR((exit.normal - Vector3d::UnitZ()).norm(), 0.0, 1e-12);
}

TEST(Contact, ARoundedToolKeepsTheVerticesOutOfItsRoundedBoxes) {
  ContactOptions rounded;
  rounded.rounding = 0.001;  // the tip is 4 mm wide
  Pressed p(4, rounded);
  EXPECT_LE(run_press(p, 300, 0.008), 1e-12);
  EXPECT_GT(p.interaction.contact().faces, 0);
  EXPECT_GT(p.interaction.force().z(), 0.0);
}

TEST(Contact, AFacePiercedDeeperThanTheReachIsSkippedNotFlung) {
  // a small box whose bottom is 3 mm under the middle of a top face of box(2) (its faces 50 mm): the
  // face's vertices are outside the box, the face is pierced between them
  const Model model = make_model(box(2), test::base_fixed(box(2)));
  State state(model);
  const SurfaceTree tree(model, state);
  Tool tool;
  tool.boxes.push_back(Obb{Vector3d(0.0612, 0.0587, 0.1 + 0.005 - 0.003), Eigen::Matrix3d::Identity(), Vector3d(0.002, 0.002, 0.005)});
  const std::vector<double> rest(state.positions.begin(), state.positions.end());
  ContactSolver solver;
  const double dt = 1e-5;
  // 3 mm in one step, when the tool and the tissue moved 0.1 mm since the last response: it came
  // round the face (or was put there), not through it; the face stays and is counted
  ContactResult r = solver.resolve(model, state, tool, tree, dt, 1e-3, 1e-4);
  EXPECT_GE(r.beyond_reach, 1);
  EXPECT_EQ(r.skipped, 0);  // not deeper than half its longest edge
  EXPECT_EQ(r.faces, 0);
  EXPECT_EQ(std::vector<double>(state.positions.begin(), state.positions.end()), rest);
  // with no bound the face goes down to the box's bottom
  r = solver.resolve(model, state, tool, tree, dt, 1e-3);
  EXPECT_EQ(r.beyond_reach, 0);
  EXPECT_GE(r.faces, 1);
  EXPECT_NEAR(r.max_depth, 0.003, 1e-9);
  EXPECT_NE(std::vector<double>(state.positions.begin(), state.positions.end()), rest);
}

TEST(Contact, AFacePiercedNearAFixedCornerIsNotFlung) {
  // the default probe at its default pose: its tip's corner at the block's fixed base corner (0, 0, 0),
  // its shaft up the block's edge; the faces there have fixed corners, their free ones weighing little
  // at the pierce points (a push moved one 1.6 m, 34 times the depth, and the body diverged next step)
  const TetMesh mesh = box(4);
  const Model model = make_model(mesh, test::base_fixed(mesh));
  State state(model);
  Interaction interaction(model, state, make_probe());
  const std::vector<double> rest(state.positions.begin(), state.positions.end());
  for (int k = 0; k < 50; ++k) {
    interaction.collide();
    EXPECT_NO_THROW(interaction.relax(StepOptions{})) << "step " << k;
    const ContactResult& c = interaction.contact();
    double moved = 0.0;
    for (std::size_t i = 0; i < rest.size(); i += 3)
      moved = std::max(moved, Vector3d(state.positions[i] - rest[i], state.positions[i + 1] - rest[i + 1],
                                       state.positions[i + 2] - rest[i + 2]).norm());
    ASSERT_LT(moved, kMaxPushRatio * 0.05) << "step " << k << ": max depth " << c.max_depth;  // (the tip's depth at most)
    if (k == 0) {
      EXPECT_GT(c.faces, 0);
    }
  }
}

TEST(Contact, OptionsOutOfRangeAreRefusedByName) {
  for (const double bad : {-0.001, std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity()}) {
    ContactOptions options;
    options.rounding = bad;
    try {
      Pressed p(2, options);
      ADD_FAILURE() << "rounding " << bad << " accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("rounding"), std::string::npos) << e.what();
    }
  }
  ContactOptions none;
  none.iterations = 0;
  EXPECT_THROW(Pressed(2, none), std::invalid_argument);
  // a rounding beyond a box's smallest half extent (the probe's tip: 2 mm) names the box
  ContactOptions round;
  round.rounding = 0.0025;
  try {
    Pressed p(2, round);
    ADD_FAILURE() << "a rounding of 2.5 mm accepted on a 4 mm tip";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("smallest half extent of box 'tip'"), std::string::npos) << e.what();
  }
  round.rounding = 0.002;
  EXPECT_NO_THROW(Pressed(2, round));
}

TEST(Contact, TheSplitStepAllocatesNothingOnceWarm) {
  if (!VISCERA_COUNTS_ALLOCATIONS) GTEST_SKIP() << "the sanitizer owns malloc: allocations are not counted";
  Pressed p;
  const double dt = stable_dt(p.model, Integrator::symplectic_euler);
  const Trajectory path = p.press(0.008, 300 * dt);
  StepOptions options;
  options.dt = dt;
  const auto iterate = [&](int from, int to) {
    for (int k = from; k < to; ++k) {
      const double t = k * dt;
      p.interaction.set_pose(path.at(t), path.velocity(t));
      p.interaction.collide();
      p.interaction.relax(options);
    }
  };
  iterate(0, 200);  // into contact: the buffers grow to the contact's size
  const long before = test::g_allocations.load();
  iterate(200, 300);
  EXPECT_EQ(test::g_allocations.load() - before, 0);
  EXPECT_GT(p.interaction.contact().faces + p.interaction.contact().vertices, 0);
}

TEST(Contact, TheSplitStepAllocatesNothingAfterTheMeshGrew) {
  // the contact's per-vertex scratch was sized by the first relax after a change, not by the change
  if (!VISCERA_COUNTS_ALLOCATIONS) GTEST_SKIP() << "the sanitizer owns malloc: allocations are not counted";
  Model model = make_model(box(4), test::base_fixed(box(4)));
  State state(model);
  Multiresolution mr(model, {&state});
  mr.reserve(4 * model.n_vertices(), 4 * model.n_tets());
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& c, const ChangeMaps& m) { interaction.update(c, m); };
  interaction.set_pose({Vector3d(0.05, 0.05, 0.095), Eigen::Quaterniond::Identity()});
  for (int k = 0; k < 5; ++k) interaction.collide(), interaction.relax(StepOptions{});
  ASSERT_GT(mr.refine_region(Vector3d(0.05, 0.05, 0.1), 0.02, 0.01).inserted, 0);
  const long before = test::g_allocations.load();
  for (int k = 0; k < 20; ++k) interaction.collide(), interaction.relax(StepOptions{});
  EXPECT_EQ(test::g_allocations.load() - before, 0);
}

// The implicit steps' tet blocks (isotropic_fit) get the room the model's arrays have at the state's first
// implicit step: the first step after each growing change allocated them again, reserve() or not
TEST(Contact, TheImplicitSplitStepAllocatesNothingAfterEachGrowingChange) {
  if (!VISCERA_COUNTS_ALLOCATIONS) GTEST_SKIP() << "the sanitizer owns malloc: allocations are not counted";
  ModelOptions o = test::base_fixed(box(4));
  o.stiffness = StiffnessRule::isotropic_fit;
  Model model = make_model(box(4), o);
  State state(model);
  Multiresolution mr(model, {&state});
  mr.reserve(4 * model.n_vertices(), 4 * model.n_tets());
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& c, const ChangeMaps& m) { interaction.update(c, m); };
  interaction.set_pose({Vector3d(0.05, 0.05, 0.2), Eigen::Quaterniond::Identity()});
  StepOptions implicit;
  implicit.integrator = Integrator::implicit_euler;
  for (int k = 0; k < 3; ++k) interaction.collide(), interaction.relax(implicit);  // (the first sizes the blocks)
  std::mt19937 random(1);
  std::uniform_real_distribution<double> inside(0.01, 0.09);
  long inserted = 0, allocations = 0;
  for (int k = 0; k < 30; ++k) {
    const Vector3d x(inside(random), inside(random), inside(random));
    inserted += mr.insert(std::span<const Vector3d>(&x, 1)).inserted;
    const long before = test::g_allocations.load();
    interaction.collide(), interaction.relax(implicit);
    allocations += test::g_allocations.load() - before;
  }
  ASSERT_GT(inserted, 20);
  EXPECT_EQ(allocations, 0);
}

// --- the split step on a live mesh

// collide()'s faces, box by box, are those whose triangle at the state's positions overlaps the box
// (its tree is refitted only now and then, its queries widened by how far the vertices have moved)
void expect_contacts_as_brute_force(const Interaction& interaction, const State& state) {
  const Contacts& contacts = interaction.contacts();
  const SurfaceTree& tree = interaction.tree();
  for (int b = 0; b < static_cast<int>(interaction.tool().boxes.size()); ++b) {
    const Obb box = interaction.tool().world_box(b);
    std::set<std::uint64_t> expected, found;
    for (int f = 0; f < tree.n_faces(); ++f) {
      const auto& s = tree.face_vertices(f);
      if (overlaps(box, at(state, s[0]), at(state, s[1]), at(state, s[2]))) expected.insert(tree.face_id(f));
    }
    for (std::size_t k = 0; k < contacts.faces.size(); ++k)
      if (contacts.face_box[k] == b) found.insert(tree.face_id(contacts.faces[k]));
    EXPECT_EQ(found, expected) << "box " << b;
  }
}

TEST(Interaction, CollisionBetweenRefitsFindsWhatARefittedTreeFinds) {
  Pressed p;
  const double dt = stable_dt(p.model, Integrator::symplectic_euler);
  const Trajectory path = p.press(0.008, 300 * dt);
  StepOptions options;
  options.dt = dt;
  int touching = 0;
  for (int k = 0; k < 300; ++k) {
    p.interaction.set_pose(path.at(p.state.time), path.velocity(p.state.time));
    touching += !p.interaction.collide().empty();
    expect_contacts_as_brute_force(p.interaction, p.state);
    p.interaction.relax(options);
  }
  EXPECT_GT(touching, 100);
}

TEST(Interaction, RefitsAfterTheEngineSetsThePositions) {
  // reset, copy_state and solve_static set positions the tree's bound on the steps' moves does not
  // cover: they bump State::position_writes, and the next collide() refits
  Pressed p;
  p.interaction.set_pose({Vector3d(0.05, 0.05, 0.13), Eigen::Quaterniond::Identity()});  // 3 cm above the top
  StepOptions options;
  for (int k = 0; k < 3; ++k) p.interaction.relax(options);
  EXPECT_TRUE(p.interaction.collide().empty());
  State lifted(p.model);
  for (std::size_t i = 2; i < lifted.positions.size(); i += 3) lifted.positions[i] += 0.035;  // the top 5 mm into the tip
  ++lifted.position_writes;
  copy_state(p.model, lifted, p.state);
  EXPECT_FALSE(p.interaction.collide().empty());
  expect_contacts_as_brute_force(p.interaction, p.state);
  reset(p.model, p.state);
  EXPECT_TRUE(p.interaction.collide().empty());
  copy_state(p.model, lifted, p.state);
  EXPECT_FALSE(p.interaction.collide().empty());
  solve_static(p.model, p.state, StaticOptions{});  // (sags from the lifted body back under the tool)
  expect_contacts_as_brute_force(p.interaction, p.state);
}

TEST(Interaction, FollowsTheLiveMeshThroughItsChanges) {
  Model model = make_model(box(3), test::base_fixed(box(3)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& change, const ChangeMaps& maps) { interaction.update(change, maps); };
  const double dt = stable_dt(model, Integrator::symplectic_euler);
  StepOptions options;
  options.dt = dt;
  const Vector3d tip(0.0612, 0.0587, 0.1);
  for (int k = 0; k < 40; ++k) {
    interaction.set_pose({tip - Vector3d(0, 0, 0.0001 * k), Eigen::Quaterniond::Identity()});
    const Contacts& contacts = interaction.collide();
    expect_contacts_as_brute_force(interaction, state);
    interaction.refit();  // the tree fitted exactly, for its full check
    interaction.tree().validate(std::span<const double>(state.positions.data(), state.positions.size()));
    if (k % 10 == 5 && !contacts.points.empty()) {
      const OperationStats stats = mr.refine_region(contacts.points.front(), 0.02, 0.01, Budget{20});
      EXPECT_GT(stats.inserted + stats.split, 0);
    }
    options.dt = stable_dt(model, Integrator::symplectic_euler);
    interaction.relax(options);
  }
  EXPECT_GT(model.n_vertices(), box(3).vertices.rows());
  EXPECT_EQ(interaction.tree().n_faces(), static_cast<int>(mr.mesh().boundary().size()));
  // a change the interaction did not follow is refused
  mr.on_change = nullptr;
  mr.refine_region(tip, 0.03, 0.008, Budget{5});
  EXPECT_THROW(interaction.relax(options), std::invalid_argument);
  EXPECT_THROW(interaction.collide(), std::invalid_argument);
}

TEST(Interaction, OverTheRestBoundaryItRefusesALiveMeshsChangeOfFaces) {
  // its tree numbers the rest boundary's faces 0..F-1, the live mesh its own: an update removed other
  // faces by those ids, in silence (29 surface triangles gone after one refinement and coarsening)
  Model model = make_model(box(4), test::base_fixed(box(4)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe());
  bool refused = false;
  mr.on_change = [&](const MeshChange& c, const ChangeMaps& m) {
    try {
      interaction.update(c, m);
    } catch (const std::invalid_argument& e) {
      refused = refused || std::string(e.what()).find("numbers the rest mesh's boundary faces itself") != std::string::npos;
    }
  };
  mr.refine_region(Vector3d(0.05, 0.05, 0.1), 0.02, 0.01);
  EXPECT_TRUE(refused);
  EXPECT_THROW(interaction.collide(), std::invalid_argument);  // (it has not followed the mesh)
}

TEST(Interaction, ATooFastToolIsRefusedAtConstructionToo) {
  // set_pose refused it; the constructor took it (the force came out at 1e301 N)
  const Model model = make_model(box(2), test::base_fixed(box(2)));
  State state(model);
  Tool tool = make_probe();
  tool.velocity.linear = Vector3d(0, 0, -1e300);
  EXPECT_THROW(Interaction(model, state, tool), std::invalid_argument);
  tool.velocity.linear = Vector3d(0, 0, -1.0);
  tool.pose.orientation.coeffs() *= 2.0;  // not a unit quaternion
  EXPECT_THROW(Interaction(model, state, tool), std::invalid_argument);
}

}  // namespace
}  // namespace viscera

namespace viscera {
namespace {

TEST(InteractionConcurrency, CallsFromTwoThreadsAreSerialised) {
  // a device thread moving the tool and reading the force beside a thread stepping the tissue
  Pressed p;
  const double dt = stable_dt(p.model, Integrator::symplectic_euler);
  const Trajectory path = p.press(0.006, 400 * dt);
  StepOptions options;
  options.dt = dt;
  p.interaction.set_pose(path.at(0.0));  // over the block before either thread runs
  std::atomic<bool> done{false};
  std::atomic<int> step{0};
  std::atomic<long> poses{0};
  std::thread device([&] {
    while (!done) {
      const double t = step * dt;
      p.interaction.set_pose(path.at(t), path.velocity(t));
      p.interaction.collide();
      EXPECT_TRUE(p.interaction.force().allFinite());  // the haptic force, read beside the steps
      ++poses;
    }
  });
  try {
    for (int k = 0; k < 400; ++k) {
      step = k;
      p.interaction.collide();
      p.interaction.relax(options);
    }
  } catch (...) {
    done = true;
    device.join();
    throw;
  }
  done = true;
  device.join();
  EXPECT_GT(poses.load(), 0);
  for (int v = 0; v < p.model.n_vertices(); ++v) EXPECT_TRUE(at(p.state, v).allFinite());
}

// A haptic thread stepping the interaction beside a thread that refines and coarsens the mesh: a step
// that came between a change and the change's update() was refused (17 % of the frames at 1 kHz);
// now it waits for the update, and none fails
TEST(InteractionConcurrency, AStepBesideARefiningThreadWaitsForTheUpdate) {
  Model model = make_model(box(4), test::base_fixed(box(4)));
  State state(model);
  Multiresolution mr(model, {&state});
  Interaction interaction(model, state, make_probe(), mr.mesh().boundary());
  mr.on_change = [&](const MeshChange& c, const ChangeMaps& m) { interaction.update(c, m); };
  interaction.set_pose({Vector3d(0.05, 0.05, 0.2), Eigen::Quaterniond::Identity()});
  std::atomic<bool> done{false};
  std::atomic<long> frames{0}, failures{0};
  std::thread haptic([&] {
    while (!done) {
      try {
        interaction.collide();
        interaction.relax(StepOptions{});
        ++frames;
      } catch (const std::exception&) {
        ++failures;
      }
    }
  });
  long changes = 0;
  std::mt19937 random(3);
  std::uniform_real_distribution<double> inside(0.01, 0.09);
  for (int k = 0; k < 150; ++k) {
    const Vector3d x(inside(random), inside(random), inside(random));
    const OperationStats in = mr.insert(std::span<const Vector3d>(&x, 1));
    changes += in.inserted + in.split;
    changes += mr.remove(in.added_vertices).removed;
  }
  done = true;
  haptic.join();
  EXPECT_GT(changes, 100);
  EXPECT_GT(frames.load(), 0);
  EXPECT_EQ(failures.load(), 0);
  mr.validate();
}

// At a time a step cannot advance (1e17 s against a step of about 1e-4 s) the loop ran for ever.
TEST(ContactLoop, ATimeAStepCannotAdvanceIsRefused) {
  Model model = make_model(box(2), test::base_fixed(box(2)));
  State state(model);
  Interaction interaction(model, state, make_probe());
  const Trajectory path({{0.0, {Vector3d(0.05, 0.05, 0.2), Eigen::Quaterniond::Identity()}},
                         {1.0, {Vector3d(0.05, 0.05, 0.2), Eigen::Quaterniond::Identity()}}});
  state.time = 1e17;
  LoopOptions options;
  options.until = 1e17 + 1e3;
  EXPECT_THROW(run_contact_loop(interaction, path, nullptr, options), std::invalid_argument);
}

TEST(Interaction, AStepThatMovesAVertexFartherThanTheBodyIsADivergence) {
  // a run gone unstable whose values are still finite (velocities of 1e148 m/s passed the step's
  // checks between its stretch checks): the collision's products of such positions overflowed, and
  // the tool refinement then refused a non-finite point as if it were the user's mistake
  Model model = make_model(box(2), test::base_fixed(box(2)));
  State state(model);
  Interaction interaction(model, state, make_probe());
  const double dt = 0.5 * stable_dt(model, Integrator::symplectic_euler);
  StepOptions options;
  options.dt = dt;
  interaction.collide();
  interaction.relax(options);  // (an ordinary step passes)
  int top = -1;
  for (int v = 0; v < model.n_vertices(); ++v)
    if (!model.fixed[v]) top = v;
  state.velocities[3 * top + 1] = 0.2 / dt;  // 0.2 m in a step: more than the 0.17 m the box spans
  try {
    interaction.relax(options);
    ADD_FAILURE() << "no DivergenceError";
  } catch (const DivergenceError& e) {
    EXPECT_EQ(e.vertex, top);
    EXPECT_NE(std::string(e.what()).find("more than the tissue's rest extent 0.173205 m"), std::string::npos) << e.what();
  }
  // a free body flying as a whole, however fast, has not diverged (the motion is against its mean)
  Model free_model = make_model(box(2), ModelOptions{});
  State flying(free_model);
  Interaction free_interaction(free_model, flying, make_probe());
  for (std::size_t k = 0; k < flying.velocities.size(); k += 3) flying.velocities[k + 2] = 1.0 / dt;  // 1 m a step
  free_interaction.collide();
  EXPECT_NO_THROW(free_interaction.relax(options));
}

}  // namespace
}  // namespace viscera
