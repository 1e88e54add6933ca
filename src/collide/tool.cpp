// SPDX-License-Identifier: GPL-3.0-or-later
// Tools, poses and trajectories (tool.hpp).
#include "viscera/tool.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace viscera {

namespace {

bool finite(const Eigen::Vector3d& v) { return v.allFinite(); }

std::string box_label(const Tool& tool, int i) {
  std::string label = "box " + std::to_string(i);
  if (i < static_cast<int>(tool.box_names.size())) label += " (" + tool.box_names[i] + ")";
  return label;
}

}  // namespace

bool Obb::contains(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d q = to_local(p);
  return (q.array().abs() <= half_extents.array()).all();
}

Eigen::Vector3d Obb::corner(int k) const {
  Eigen::Vector3d p = centre;
  for (int a = 0; a < 3; ++a) p += ((k >> a) & 1 ? half_extents(a) : -half_extents(a)) * axes.col(a);
  return p;
}

Obb transformed(const Obb& box, const Pose& pose) {
  const Eigen::Matrix3d rotation = pose.orientation.toRotationMatrix();
  return Obb{pose.apply(box.centre), rotation * box.axes, box.half_extents};
}

namespace {

// what is wrong with the box, as a predicate ("has ..."), or nothing
const char* box_fault(const Obb& box) {
  if (!finite(box.centre) || !box.axes.allFinite() || !finite(box.half_extents)) return "has a value that is not finite";
  if (!(box.half_extents.array() > 0).all()) return "has a half extent <= 0";
  const double orthonormal = (box.axes.transpose() * box.axes - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (!(orthonormal <= 1e-9) || !(box.axes.determinant() > 0)) return "has axes that are not orthonormal and right-handed";
  return nullptr;
}

}  // namespace

void validate(const Obb& box) {
  if (const char* fault = box_fault(box)) throw std::invalid_argument(std::string("the box ") + fault);
}

void validate(const Tool& tool) {
  if (tool.boxes.empty()) throw std::invalid_argument("the tool has no box");
  if (!tool.box_names.empty() && tool.box_names.size() != tool.boxes.size())
    throw std::invalid_argument("the tool has " + std::to_string(tool.boxes.size()) + " boxes but " +
                                std::to_string(tool.box_names.size()) + " box names");
  for (int i = 0; i < static_cast<int>(tool.boxes.size()); ++i)
    if (const char* fault = box_fault(tool.boxes[i])) throw std::invalid_argument(box_label(tool, i) + " of the tool " + fault);
  validate(tool.pose, tool.velocity);
}

void validate(const Pose& pose, const Twist& velocity) {
  if (!finite(pose.position) || !pose.orientation.coeffs().allFinite()) throw std::invalid_argument("the tool's pose is not finite");
  if (!(std::abs(pose.orientation.norm() - 1.0) <= 1e-9))
    throw std::invalid_argument("the tool's orientation is not a unit quaternion");
  if (!finite(velocity.linear) || !finite(velocity.angular)) throw std::invalid_argument("the tool's velocity is not finite");
  if (!(velocity.linear.norm() <= kMaxToolSpeed && velocity.angular.norm() <= kMaxToolSpeed))
    throw std::invalid_argument("the tool's velocity is absurd: above 1e6 m/s or rad/s (a 1e300 m/s one made the force infinite)");
}

namespace {

void check_sizes(std::initializer_list<std::pair<const char*, double>> sizes, const char* what) {
  for (const auto& [name, value] : sizes)
    if (!(std::isfinite(value) && value > 0))
      throw std::invalid_argument(std::string(what) + ": " + name + " must be finite and > 0 [m], not " +
                                  std::to_string(value));
}

}  // namespace

Tool make_probe(double shaft_length, double shaft_width, double tip_length, double tip_width) {
  check_sizes({{"shaft_length", shaft_length}, {"shaft_width", shaft_width}, {"tip_length", tip_length},
               {"tip_width", tip_width}},
              "make_probe");
  Tool tool;
  // the tip from z = 0 to tip_length, the shaft above it
  tool.boxes.push_back(Obb{{0, 0, tip_length + shaft_length / 2}, Eigen::Matrix3d::Identity(),
                           {shaft_width / 2, shaft_width / 2, shaft_length / 2}});
  tool.boxes.push_back(Obb{{0, 0, tip_length / 2}, Eigen::Matrix3d::Identity(),
                           {tip_width / 2, tip_width / 2, tip_length / 2}});
  tool.box_names = {"shaft", "tip"};
  return tool;
}

Tool make_grasper(double shaft_length, double shaft_width, double jaw_length, double jaw_width, double opening) {
  check_sizes({{"shaft_length", shaft_length}, {"shaft_width", shaft_width}, {"jaw_length", jaw_length},
               {"jaw_width", jaw_width}, {"opening", opening}},
              "make_grasper");
  Tool tool;
  tool.boxes.push_back(Obb{{0, 0, jaw_length + shaft_length / 2}, Eigen::Matrix3d::Identity(),
                           {shaft_width / 2, shaft_width / 2, shaft_length / 2}});
  const double x = (opening + jaw_width) / 2;
  for (double side : {-1.0, 1.0})
    tool.boxes.push_back(Obb{{side * x, 0, jaw_length / 2}, Eigen::Matrix3d::Identity(),
                             {jaw_width / 2, jaw_width / 2, jaw_length / 2}});
  tool.box_names = {"shaft", "jaw_left", "jaw_right"};
  return tool;
}

Trajectory::Trajectory(std::vector<Keyframe> keyframes) : keyframes_(std::move(keyframes)) {
  if (keyframes_.empty()) throw std::invalid_argument("a trajectory needs at least one keyframe");
  for (std::size_t k = 0; k < keyframes_.size(); ++k) {
    Keyframe& key = keyframes_[k];
    const std::string at = "keyframe " + std::to_string(k);
    if (!std::isfinite(key.time)) throw std::invalid_argument(at + ": the time is not finite");
    if (k > 0 && !(key.time > keyframes_[k - 1].time))
      throw std::invalid_argument(at + ": times must increase strictly (" + std::to_string(key.time) +
                                  " s after " + std::to_string(keyframes_[k - 1].time) + " s)");
    if (!finite(key.pose.position)) throw std::invalid_argument(at + ": the position is not finite");
    const double norm = key.pose.orientation.norm();
    if (!std::isfinite(norm) || !(norm > 0))
      throw std::invalid_argument(at + ": the orientation is not a finite, non-zero quaternion");
    key.pose.orientation.normalize();
    // the shorter way round from the previous keyframe
    if (k > 0 && key.pose.orientation.dot(keyframes_[k - 1].pose.orientation) < 0)
      key.pose.orientation.coeffs() *= -1.0;
  }
}

Pose Trajectory::at(double time) const {
  if (!std::isfinite(time)) throw std::invalid_argument("Trajectory: the time is not finite");
  if (keyframes_.empty()) return {};
  if (!(time > keyframes_.front().time)) return keyframes_.front().pose;
  if (!(time < keyframes_.back().time)) return keyframes_.back().pose;
  const auto next = std::upper_bound(keyframes_.begin(), keyframes_.end(), time,
                                     [](double t, const Keyframe& key) { return t < key.time; });
  const Keyframe& b = *next;
  const Keyframe& a = *(next - 1);
  const double s = (time - a.time) / (b.time - a.time);
  return Pose{a.pose.position + s * (b.pose.position - a.pose.position), a.pose.orientation.slerp(s, b.pose.orientation)};
}

Twist Trajectory::velocity(double time) const {
  if (!std::isfinite(time)) throw std::invalid_argument("Trajectory: the time is not finite");
  if (keyframes_.size() < 2 || !(time >= keyframes_.front().time) || !(time < keyframes_.back().time)) return {};
  const auto next = std::upper_bound(keyframes_.begin(), keyframes_.end(), time,
                                     [](double t, const Keyframe& key) { return t < key.time; });
  const Keyframe& b = *next;
  const Keyframe& a = *(next - 1);
  const double span = b.time - a.time;
  Twist twist;
  twist.linear = (b.pose.position - a.pose.position) / span;
  // slerp turns at a constant rate about a fixed axis: the relative rotation's angle-axis over the span
  const Eigen::AngleAxisd turn(b.pose.orientation * a.pose.orientation.conjugate());
  twist.angular = turn.angle() / span * turn.axis();
  if (!twist.angular.allFinite()) twist.angular.setZero();
  return twist;
}

}  // namespace viscera
