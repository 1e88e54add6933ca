// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Rigid instruments: oriented boxes (OBBs), a tool made of several of them in its own frame, its pose
// in the world, and keyframed trajectories of poses. Lengths in metres, times in seconds.

#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace viscera {

// An oriented box: centre, three orthonormal right-handed axes (the columns of `axes`) and the half
// extents along them. A closed set: points on its faces are inside.
struct Obb {
  Eigen::Vector3d centre{0, 0, 0};                       // [m]
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();    // columns: unit axes
  Eigen::Vector3d half_extents{0, 0, 0};                 // [m], each > 0
  // coordinates of a world point in the box's frame (origin at the centre) [m]
  Eigen::Vector3d to_local(const Eigen::Vector3d& p) const { return axes.transpose() * (p - centre); }
  bool contains(const Eigen::Vector3d& p) const;
  Eigen::Vector3d corner(int k) const;  // k in 0..7, bit a of k set: + half_extents(a) along axis a
};

// A rigid motion: world = orientation * tool + position.
struct Pose {
  Eigen::Vector3d position{0, 0, 0};                              // [m]
  Eigen::Quaterniond orientation = Eigen::Quaterniond::Identity();  // unit
  Eigen::Vector3d apply(const Eigen::Vector3d& p) const { return orientation * p + position; }
};

// The velocity of a rigid body: of its frame's origin [m/s] and angular [rad/s], in world axes.
struct Twist {
  Eigen::Vector3d linear{0, 0, 0};
  Eigen::Vector3d angular{0, 0, 0};
  // velocity [m/s] of the body's point now at world position p, its frame's origin now at `origin`
  Eigen::Vector3d at(const Eigen::Vector3d& p, const Eigen::Vector3d& origin) const {
    return linear + angular.cross(p - origin);
  }
};

// The box moved by a pose.
Obb transformed(const Obb& box, const Pose& pose);

// A rigid instrument: boxes given in the tool's frame, placed in the world by `pose`, moving with
// `velocity` (used by the contact response: tissue in contact moves with the tool).
struct Tool {
  std::vector<Obb> boxes;  // in the tool frame
  std::vector<std::string> box_names;  // one per box (e.g. "shaft", "tip"), or empty
  Pose pose;
  Twist velocity;
  Obb world_box(int i) const { return transformed(boxes.at(i), pose); }
};

// A tool faster than this is absurd (a 1e300 m/s one made the contact's force infinite) [m/s], [rad/s].
inline constexpr double kMaxToolSpeed = 1e6;

// Throws std::invalid_argument naming the problem: no box, a box with a non-finite value, a half
// extent <= 0, axes that are not orthonormal and right-handed (to 1e-9), box_names neither empty nor
// one per box, or a pose and velocity that validate(pose, velocity) refuses.
void validate(const Tool& tool);
// A pose that is not finite or whose orientation is not a unit quaternion (to 1e-9), a velocity that
// is not finite or above kMaxToolSpeed.
void validate(const Pose& pose, const Twist& velocity);
// The same of one box ("the box has ...").
void validate(const Obb& box);

// A probe along the tool frame's -z axis: a square shaft of the given length and width [m] ending in
// a shorter, square tip, both centred on the axis; the tip's far end is at the tool frame's origin
// (the pose positions the tip). Boxes named "shaft" and "tip".
Tool make_probe(double shaft_length = 0.15, double shaft_width = 0.006, double tip_length = 0.01,
                double tip_width = 0.004);

// A grasper along -z: a shaft and two jaws, open by `opening` [m] between them (along x), the jaws'
// far ends at the origin. Boxes named "shaft", "jaw_left", "jaw_right".
Tool make_grasper(double shaft_length = 0.15, double shaft_width = 0.008, double jaw_length = 0.02,
                  double jaw_width = 0.003, double opening = 0.006);

// A pose at a time.
struct Keyframe {
  double time = 0.0;  // [s]
  Pose pose;
};

// A trajectory through keyframes: position linear, orientation spherical-linear (slerp) between
// consecutive keyframes; before the first keyframe and after the last the pose holds.
class Trajectory {
 public:
  Trajectory() = default;
  // Throws std::invalid_argument for no keyframe, times not finite or not strictly increasing,
  // positions not finite, or an orientation that is not finite or zero (others are normalised).
  explicit Trajectory(std::vector<Keyframe> keyframes);
  // The pose at a time [s] (held outside the keyframes) and its derivative [m/s, rad/s] (zero outside
  // them); std::invalid_argument for a time that is not finite. Allocate nothing.
  Pose at(double time) const;
  Twist velocity(double time) const;
  const std::vector<Keyframe>& keyframes() const { return keyframes_; }
  // (a default-constructed trajectory has no keyframe: at() is the identity pose, start() and end() 0)
  bool empty() const { return keyframes_.empty(); }
  double start() const { return keyframes_.empty() ? 0.0 : keyframes_.front().time; }
  double end() const { return keyframes_.empty() ? 0.0 : keyframes_.back().time; }

 private:
  std::vector<Keyframe> keyframes_;
};

}  // namespace viscera
