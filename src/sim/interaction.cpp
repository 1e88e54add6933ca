// SPDX-License-Identifier: GPL-3.0-or-later
// The split step of a tissue and a tool (interaction.hpp).
#include "viscera/interaction.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>
#include <shared_mutex>
#include <sstream>
#include <stdexcept>

#include "../core/stepping.hpp"
#include "viscera/collide.hpp"

namespace viscera {

namespace {

Eigen::AlignedBox3d rest_box(const Model& model) {
  Eigen::AlignedBox3d box;
  for (std::size_t k = 0; k + 2 < model.rest_positions.size(); k += 3)
    box.extend(Eigen::Vector3d(model.rest_positions[k], model.rest_positions[k + 1], model.rest_positions[k + 2]));
  return box;
}

}  // namespace

Interaction::Interaction(const Model& model, State& state, Tool tool, const ContactOptions& contact_options)
    : options_(contact_options), model_(model), state_(state), tool_(std::move(tool)) {
  validate(tool_);
  validate(options_, tool_);
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
  tree_ = SurfaceTree(model, state);
  rest_box_ = rest_box(model);
  reserve();
}

Interaction::Interaction(const Model& model, State& state, Tool tool, std::span<const BoundaryFace> faces,
                         const ContactOptions& contact_options)
    : options_(contact_options), model_(model), state_(state), tool_(std::move(tool)) {
  validate(tool_);
  validate(options_, tool_);
  std::shared_lock model_guard(model.lock);
  std::lock_guard state_guard(state.lock);
  detail::check_state(model, state);
  tree_ = SurfaceTree(model, state, faces);
  rest_box_ = rest_box(model);
  reserve();
}

void Interaction::reserve() {
  // room for a large contact (a tool pressed into many faces), so that the loop allocates nothing
  // until a contact outgrows it
  constexpr std::size_t kFaces = 1024;
  contacts_.faces.reserve(kFaces), contacts_.face_box.reserve(kFaces);
  contacts_.points.reserve(4 * kFaces), contacts_.point_entry.reserve(4 * kFaces);
  candidates_.reserve(4 * kFaces);
  solver_.reserve(kFaces);
  solver_.size_for(model_.n_vertices());
}

void Interaction::set_pose(const Pose& pose, const Twist& velocity) {
  validate(pose, velocity);
  std::lock_guard guard(mutex_);
  tool_.pose = pose;
  tool_.velocity = velocity;
}

void Interaction::set_options(const ContactOptions& contact_options) {
  std::lock_guard guard(mutex_);
  validate(contact_options, tool_);
  options_ = contact_options;
}

void Interaction::check_topology() const {
  if (model_.topology_id != tree_.topology())
    throw std::invalid_argument("the model's mesh changed since the interaction last followed it: pass every change to update() (from "
        "Multiresolution::on_change; from Python, make it with multires=); collide(), relax() and refit() wait up to 0.1 s "
        "for it");
  detail::check_state(model_, state_);
}

void Interaction::refit() {
  std::unique_lock guard(mutex_);
  std::shared_lock model_guard(model_.lock);
  std::unique_lock state_guard(state_.lock);
  await_update(guard, model_guard, state_guard);
  check_topology();
  refit_unlocked();
  resolved_pose_.reset();
}

void Interaction::await_update(std::unique_lock<StateLock>& guard, std::shared_lock<ModelLock>& model_guard,
                               std::unique_lock<StateLock>& state_guard) {
  if (model_.topology_id == tree_.topology()) [[likely]]
    return;
  // a change made in another thread comes in before that thread passes it to update(): a stepping thread
  // beside a refining one had 17 % of its frames refused. Wait for it, letting the locks go (update()
  // takes them), model and state again in their order after each wake.
  const auto deadline = std::chrono::steady_clock::now() + kFollowWait;
  while (model_.topology_id != tree_.topology()) {
    state_guard.unlock();
    model_guard.unlock();
    const bool woken = followed_.wait_until(guard, deadline) == std::cv_status::no_timeout;
    model_guard.lock();
    state_guard.lock();
    if (!woken) break;  // (check_topology refuses it)
  }
}

void Interaction::refit_unlocked() {
  tree_.refit(state_);
  slack_ = 0.0;
  changed_ = false;
  fitted_writes_ = state_.position_writes;
}

double Interaction::refit_slack() const {
  double smallest = std::numeric_limits<double>::infinity();
  for (const Obb& box : tool_.boxes) smallest = std::min(smallest, box.half_extents.minCoeff());
  return options_.refit_fraction * smallest;
}

const Contacts& Interaction::collide() {
  std::unique_lock guard(mutex_);
  std::shared_lock model_guard(model_.lock);
  std::unique_lock state_guard(state_.lock);
  await_update(guard, model_guard, state_guard);
  check_topology();
  // the tree's boxes are kept while the vertices have moved less than a fraction of the tool's
  // smallest half extent since they were fitted (the queries widen them by that much)
  if (changed_ || state_.position_writes != fitted_writes_ || !(slack_ <= refit_slack())) refit_unlocked();
  contacts_.clear();
  const double* x = state_.positions.data();
  const auto at = [x](int i) { return Eigen::Vector3d(x[3 * i], x[3 * i + 1], x[3 * i + 2]); };
  for (int b = 0; b < static_cast<int>(tool_.boxes.size()); ++b) {
    const Obb box = tool_.world_box(b);
    // the faces whose boxes come within the slack of the box, then those that overlap it now
    candidates_.clear();
    Eigen::AlignedBox3d wide = bounding_box(box);
    wide.min().array() -= slack_, wide.max().array() += slack_;
    tree_.query(wide, candidates_);
    for (const int f : candidates_) {
      const auto& s = tree_.face_vertices(f);
      const Eigen::Vector3d p0 = at(s[0]), p1 = at(s[1]), p2 = at(s[2]);
      if (!overlaps(box, p0, p1, p2)) continue;
      contacts_.faces.push_back(f);
      contacts_.face_box.push_back(b);
      const IntersectionPoints points = intersection_points(box, p0, p1, p2);
      contacts_.points.insert(contacts_.points.end(), points.points.begin(), points.points.begin() + points.count);
      contacts_.point_entry.resize(contacts_.points.size(), static_cast<int>(contacts_.faces.size() - 1));
    }
  }
  return contacts_;
}

StepInfo Interaction::relax(const StepOptions& step_options) {
  std::unique_lock guard(mutex_);
  std::shared_lock model_guard(model_.lock);
  std::unique_lock state_guard(state_.lock);
  await_update(guard, model_guard, state_guard);
  check_topology();
  const StepInfo info = detail::step_unlocked(model_, state_, step_options);
  // the contact from the tree's boxes, widened by how far the vertices may have moved since they
  // were fitted: the slack before, and this step (x gains dt v in every integrator); refitted first
  // when the mesh changed (its new vertices may have been relaxed after the tree took them)
  if (changed_ || state_.position_writes != fitted_writes_) refit_unlocked();
  double fastest = 0.0;
  const double* v = state_.velocities.data();
  for (std::size_t k = 0; k < state_.velocities.size(); k += 3)
    fastest = std::max(fastest, v[k] * v[k] + v[k + 1] * v[k + 1] + v[k + 2] * v[k + 2]);
  // a vertex's speed against the body's mean velocity is at most twice the fastest speed (the mean is
  // a convex combination): only a step that may have gone that far looks at the mean
  const double extent = rest_box_.isEmpty() ? 0.0 : rest_box_.diagonal().norm();
  if (!(2.0 * info.dt * std::sqrt(fastest) <= extent)) [[unlikely]]
    check_not_diverged_unlocked(info.dt, extent, step_options);
  const double moved = info.dt * std::sqrt(fastest) * (1 + 1e-9) + 1e-12 * tree_.bounds().diagonal().norm();
  slack_ += moved;
  // how deep a face can have been pierced since the last response: the tool's corners' and the
  // tissue's motion since then, twice, and twice what that response left (no bound at the first)
  double reach = std::numeric_limits<double>::infinity();
  if (resolved_pose_) {
    double corners = 0.0;
    for (const Obb& box : tool_.boxes)
      for (int k = 0; k < 8; ++k)
        corners = std::max(corners, (tool_.pose.apply(box.corner(k)) - resolved_pose_->apply(box.corner(k))).norm());
    reach = 2.0 * (corners + moved + contact_.max_depth) + 1e-9 * tree_.bounds().diagonal().norm();
  }
  contact_ = solver_.resolve(model_, state_, tool_, tree_, info.dt, slack_, reach, options_);
  resolved_pose_ = tool_.pose;
  // the corrections moved vertices too (by at most the deepest penetration, plus rounding)
  slack_ += contact_.max_depth * (1 + 1e-9);
  return info;
}

void Interaction::check_not_diverged_unlocked(double dt, double extent, const StepOptions& step_options) {
  // a vertex that crossed more than the whole body in one step, against the body's mean motion (a
  // free body may fall or fly fast): the run has gone unstable (its values may still be finite, but
  // the collision's products of them overflow)
  const double* v = state_.velocities.data();
  const double* m = model_.masses.data();
  Eigen::Vector3d momentum = Eigen::Vector3d::Zero();
  double mass = 0.0;
  for (std::size_t k = 0, i = 0; k < state_.velocities.size(); k += 3, ++i) {
    momentum += m[i] * Eigen::Vector3d(v[k], v[k + 1], v[k + 2]);
    mass += m[i];
  }
  const Eigen::Vector3d mean = mass > 0.0 ? Eigen::Vector3d(momentum / mass) : Eigen::Vector3d::Zero();
  double apart = 0.0;
  std::size_t vertex = 0;
  for (std::size_t k = 0; k < state_.velocities.size(); k += 3) {
    const double speed = (Eigen::Vector3d(v[k], v[k + 1], v[k + 2]) - mean).squaredNorm();
    if (!(speed <= apart)) apart = speed, vertex = k / 3;  // (an overflowed speed is taken too)
  }
  const double moved = dt * std::sqrt(apart);
  if (moved <= extent) return;
  changed_ = true;  // (refitted at the next collide(), should a caller go on)
  const double* x = state_.positions.data() + 3 * vertex;
  const double* u = v + 3 * vertex;
  std::ostringstream s;
  s << "the step to t = " << state_.time << " s diverged at vertex " << vertex << ": it moved " << moved
    << " m in the step against the body's mean motion, more than the tissue's rest extent " << extent << " m (position ("
    << x[0] << ", " << x[1] << ", " << x[2] << ") m, velocity (" << u[0] << ", " << u[1] << ", " << u[2] << ") m/s); ";
  if (step_options.integrator == Integrator::symplectic_euler)
    s << "the stable step is " << detail::stable_dt_unlocked(model_, step_options.integrator) << " s; ";
  s << "the state holds the step's values";
  throw DivergenceError(s.str(), static_cast<int>(vertex), state_.time);
}

void Interaction::update(const MeshChange& change, const ChangeMaps& maps) {
  const auto guard = viscera::lock_ahead(mutex_);  // (ahead of a thread that steps without pause)
  std::shared_lock model_guard(model_.lock);
  std::lock_guard state_guard(state_.lock);
  detail::check_state(model_, state_);
  tree_.update(model_, change, maps, std::span<const double>(state_.positions.data(), state_.positions.size()));
  changed_ = true;
  solver_.size_for(model_.n_vertices());  // (here, not in relax(): the first relax after a growth allocated)
  for (const AddedVertex& a : change.added_vertices) rest_box_.extend(a.rest_position);  // (inside it, as the live mesh makes them)
  // the contacts index the tree's faces and the state's slots as they were: gone until the next
  // collide() (ToolRefinement::update read faces past the tree's end after a coarsening)
  contacts_.clear();
  followed_.notify_all();
}

}  // namespace viscera
