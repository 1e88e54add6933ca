// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// The contact response between the tissue and a rigid tool: tissue inside a tool box goes back to
// the box's surface (a position constraint) and its velocity towards the tool is removed (velocity
// correction), on surface vertices and on surface faces (a box corner or edge that pierces a face
// between its vertices pushes the face off), so a tool cannot slip between coarse vertices. The
// velocity corrections are the impulse the tool gives the tissue: their negative over the step is
// the force the tissue exerts on the tool, the haptic force. Frictionless: tangential velocities stay.

#include <cstdint>
#include <limits>
#include <vector>

#include <Eigen/Core>

#include "viscera/collide.hpp"
#include "viscera/model.hpp"
#include "viscera/state.hpp"
#include "viscera/surface_tree.hpp"
#include "viscera/tool.hpp"

namespace viscera {

struct ContactOptions {
  bool faces = true;    // resolve box corners and edges against faces, not only vertices against boxes
  int iterations = 2;   // passes over the tool's boxes (several boxes can push one vertex)
  // A box that reaches under a face deeper than this fraction of the face's longest edge did not
  // come through that face (it came round it, or through elsewhere, as a long shaft beside a tilted
  // face does): the face is not pushed, its vertices are resolved against the box as usual.
  double max_face_depth = 0.5;
  // Interaction: the surface tree is refitted once the vertices may have moved more than this
  // fraction of the tool's smallest half extent since its last refit (its queries widen by that)
  double refit_fraction = 0.25;
  // [m] the tool's boxes are rounded boxes: each box's edges and corners are rounded with this radius
  // (the box shrunk by it, swept by a ball of it: see rounded(); at most each box's smallest half
  // extent, which an Interaction checks). A sharp
  // edge holds a surface vertex that sits on it in any push within its normal cone (and drags it
  // along a slide); a rounded one has one normal at each point, so the tissue slides round it. 0:
  // sharp boxes.
  double rounding = 0.0;
};

// Throws std::invalid_argument naming the option that is out of range (the rounding: for every box
// of the tool, at most its smallest half extent).
void validate(const ContactOptions& options, const Tool& tool);

// How deep a box pierces a face between its vertices: the deepest point of the box under the face's
// plane (the side its outward normal, (b - a) x (c - a), points away from) within the face's prism
// (the face swept along its normal). It is the minimum of n . (p - a) over the polytope box ∩ prism,
// found among its vertices: box corners inside the prism, box edges crossing the prism's sides, and
// the lines through the face's vertices along n entering the box. Depth 0 when the box does not reach
// under the face there or the face is degenerate.
struct Pierce {
  double depth = 0.0;                // [m] of the deepest point under the plane (> 0: pierced)
  Eigen::Vector3d point{0, 0, 0};    // the deepest point [m]
  Eigen::Vector3d weights{0, 0, 0};  // barycentric coordinates of its projection onto the face
};
Pierce pierce(const Obb& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c);
// The same for a rounded box: its core's deepest point within the prism, moved by the radius along -n.
Pierce pierce(const RoundedBox& box, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c);

// What one contact response did.
struct ContactResult {
  Eigen::Vector3d force{0, 0, 0};   // [N] on the tool by the tissue, averaged over the step
  Eigen::Vector3d torque{0, 0, 0};  // [N m] on the tool about its pose's position (the tool origin)
  Eigen::Vector3d impulse{0, 0, 0}; // [N s] given to the tissue by the tool (= -force * dt)
  int vertices = 0;       // vertex projections done (a vertex counts once per box and pass)
  int faces = 0;          // face pushes done
  int skipped = 0;        // faces pierced deeper than max_face_depth allows, left to their vertices
  int beyond_reach = 0;   // faces pierced deeper than the reach (see resolve), left to their vertices
  double max_depth = 0.0; // [m] the deepest penetration resolved
};

// Resolves the contact between the tool (its pose and velocity) and the state's tissue. The faces
// it considers are those whose boxes in `tree` come within `margin` [m] of a tool box: the tree may
// have been fitted before the step, margin then bounds how far any vertex has moved since (the step's
// dt times the largest speed); each is then tested at the state's current positions. dt [s] is the
// step the tissue just took (the force is the impulse over it). `reach` [m] bounds how deep a face
// can have been pierced through its interior since the last response (how far the tool and the
// tissue moved, plus what that response left): a face pierced deeper did not meet the box there, the
// box came round it (as past a vertex it had held on an edge), and pushing it that far in one step
// would fling its vertices; it is not pushed (counted in beyond_reach), its vertices resolved as usual. Fixed vertices do
// not move: a face whose vertices are all fixed is not pushed, and no corner of a pushed face moves
// more than kMaxPushRatio times the depth (a point pierced near a fixed corner: the push is scaled
// down and the rest of the depth left, as the fixed corner holds the face). A reusable scratch (sized
// to the model and the contact: reserve) keeps the call free of allocation once warm.
inline constexpr double kMaxPushRatio = 4.0;
class ContactSolver {
 public:
  ContactResult resolve(const Model& model, State& state, const Tool& tool, const SurfaceTree& tree, double dt,
                        double margin, double reach = std::numeric_limits<double>::infinity(),
                        const ContactOptions& options = {});
  void reserve(std::size_t faces) { faces_.reserve(faces), candidates_.reserve(4 * faces); }
  // the per-vertex scratch for a model of this many vertices (resolve sizes it itself otherwise, an
  // allocation where the mesh grew: Interaction::update calls this after each change)
  void size_for(int vertices) {
    if (static_cast<int>(stamp_.size()) != vertices) stamp_.assign(static_cast<std::size_t>(vertices), -1), visit_ = 0;
  }

 private:
  std::vector<int> faces_;       // faces a box overlaps
  std::vector<int> candidates_;  // faces near each box, box i's from reach_[i] to reach_[i + 1]
  std::vector<int> reach_;
  std::vector<int> stamp_;       // #V: the last (box, pass) visit of each vertex
  int visit_ = 0;
};

}  // namespace viscera
