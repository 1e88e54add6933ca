// SPDX-License-Identifier: GPL-3.0-or-later
// The split step of a tissue and a tool (interaction.hpp).
#include "viscera/interaction.hpp"

#include <mutex>
#include <shared_mutex>
#include <stdexcept>

#include "../core/stepping.hpp"
#include "viscera/collide.hpp"

namespace viscera {

Interaction::Interaction(const Model& model, State& state, Tool tool, const ContactOptions& contact_options)
    : options(contact_options), model_(model), state_(state), tool_(std::move(tool)) {
  validate(tool_);
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
  tree_ = SurfaceTree(model, state);
  topology_ = model.topology_id;
  reserve();
}

Interaction::Interaction(const Model& model, State& state, Tool tool, std::span<const BoundaryFace> faces,
                         const ContactOptions& contact_options)
    : options(contact_options), model_(model), state_(state), tool_(std::move(tool)) {
  validate(tool_);
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
  tree_ = SurfaceTree(model, state, faces);
  topology_ = model.topology_id;
  reserve();
}

void Interaction::reserve() {
  // room for a large contact (a tool pressed into many faces), so that the loop allocates nothing
  // until a contact outgrows it
  constexpr std::size_t kFaces = 1024;
  contacts_.faces.reserve(kFaces), contacts_.face_box.reserve(kFaces);
  contacts_.points.reserve(4 * kFaces), contacts_.point_entry.reserve(4 * kFaces);
  solver_.reserve(kFaces);
}

void Interaction::set_pose(const Pose& pose, const Twist& velocity) {
  if (!pose.position.allFinite() || !pose.orientation.coeffs().allFinite() || !velocity.linear.allFinite() ||
      !velocity.angular.allFinite())
    throw std::invalid_argument("the tool's pose or velocity is not finite");
  if (!(std::abs(pose.orientation.norm() - 1.0) <= 1e-9))
    throw std::invalid_argument("the tool's orientation is not a unit quaternion");
  tool_.pose = pose;
  tool_.velocity = velocity;
}

void Interaction::check_topology() const {
  if (model_.topology_id != topology_)
    throw std::invalid_argument("the model's mesh changed since the interaction last followed it: pass every change to update()");
  detail::check_state(model_, state_);
}

const Contacts& Interaction::collide() {
  std::shared_lock model_guard(model_.lock);
  std::lock_guard state_guard(state_.lock);
  check_topology();
  tree_.refit(state_);
  contacts_.faces.clear(), contacts_.face_box.clear(), contacts_.points.clear(), contacts_.point_entry.clear();
  const double* x = state_.positions.data();
  const auto at = [x](int i) { return Eigen::Vector3d(x[3 * i], x[3 * i + 1], x[3 * i + 2]); };
  for (int b = 0; b < static_cast<int>(tool_.boxes.size()); ++b) {
    const Obb box = tool_.world_box(b);
    const std::size_t first = contacts_.faces.size();
    tree_.query(box, contacts_.faces);
    contacts_.face_box.resize(contacts_.faces.size(), b);
    for (std::size_t k = first; k < contacts_.faces.size(); ++k) {
      const auto& s = tree_.face_vertices(contacts_.faces[k]);
      const IntersectionPoints points = intersection_points(box, at(s[0]), at(s[1]), at(s[2]));
      contacts_.points.insert(contacts_.points.end(), points.points.begin(), points.points.begin() + points.count);
      contacts_.point_entry.resize(contacts_.points.size(), static_cast<int>(k));
    }
  }
  return contacts_;
}

StepInfo Interaction::relax(const StepOptions& step_options) {
  std::shared_lock model_guard(model_.lock);
  std::lock_guard state_guard(state_.lock);
  check_topology();
  const StepInfo info = detail::step_unlocked(model_, state_, step_options);
  tree_.refit(state_);
  contact_ = solver_.resolve(model_, state_, tool_, tree_, info.dt, options);
  return info;
}

void Interaction::update(const MeshChange& change, const ChangeMaps& maps) {
  std::shared_lock model_guard(model_.lock);
  std::lock_guard state_guard(state_.lock);
  detail::check_state(model_, state_);
  tree_.update(model_, change, maps, std::span<const double>(state_.positions.data(), state_.positions.size()));
  topology_ = model_.topology_id;
}

}  // namespace viscera
