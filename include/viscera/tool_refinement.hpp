// SPDX-License-Identifier: GPL-3.0-or-later
#pragma once
// Refinement at the instrument (the paper's section 2.3): the live mesh is refined where the tool
// touches the tissue and coarsened where it has left.
//
// Each update(), after Interaction::collide():
//   1. the intersection points of the tool's surface and the tissue's are mapped to the rest
//      configuration through the face they lie on (barycentric coordinates on the deformed face,
//      applied to its rest corners), merged within merge_fraction * h_min of each other and of the
//      face's corners, capped at max_points, and inserted (a point on the boundary splits the face);
//   2. points inserted so are removed once farther than release_distance from the tool (in the
//      deformed configuration): they were inserted at distance 0, so the band between is the
//      hysteresis that keeps a tool resting on the surface from making them flicker;
//   3. every adapt_interval calls, the sizing field h(x) = min(h_max, h_min + slope d), with d the
//      rest distance to balls of radius contact_radius around the contact (its points and the
//      inserted points not yet released, merged within h_min), grades the mesh around it and coarsens
//      the rest (Multiresolution::adapt, with its hysteresis band); with no contact left, every
//      point refinement added is removed, budget permitting.
// The live mesh's min_edge_length stays the floor: no edge gets shorter, whatever the points.
//
// Threads: update() holds the refinement's own mutex throughout (then the Interaction's and the
// Multiresolution's, each in turn, as their calls do), so updates from several threads are
// serialised and inserted() may be read from any thread.

#include <cstdint>
#include <limits>
#include <mutex>
#include <vector>

#include <Eigen/Core>

#include "viscera/interaction.hpp"
#include "viscera/multires.hpp"

namespace viscera {

struct ToolRefinementOptions {
  double h_min = 0.0;  // [m] target edge length at the contact; required, > 0
  double h_max = std::numeric_limits<double>::infinity();  // [m] the sizing field's cap
  double slope = 0.5;  // growth of h with the rest distance from the contact [m per m]
  // [m] h is h_min within this rest distance of the contact (balls around its points), growing
  // beyond; 0 means 3 h_min (a tool's tip and the tissue it drags along)
  double contact_radius = 0.0;
  // intersection points within merge_fraction * h_min of a point already taken this call, or of a
  // corner of their face, are not inserted, and one closer than that to any other vertex is refused
  // (too_close): no insertion makes an edge shorter than that, which would shorten the stable step
  double merge_fraction = 0.5;
  int max_points = 8;  // intersection points inserted per call
  // [m] a point inserted at the contact is removed once farther than this from the tool; 0 means 2 h_min
  double release_distance = 0.0;
  int adapt_interval = 16;  // calls between the sizing field's passes (each scans every tet); 0: never
  // Gauss-Seidel sweeps over the ring of each removal (TransferOptions::ring_sweeps) in the release
  // and the sizing field's pass. 0: none. A ring relaxed with the contact ignored moves towards the
  // smoothed accelerations of a region the tool deforms: on the make-demo organ (9 mm) 2 sweeps
  // raised the multires model's force error from 6.0 % to 7.1 % and its inverted tets from 7 to 30
  // (`viscera scenario organ --compare --seconds 0.5 --h-min 0.009 --ring-sweeps 2`, and without it).
  int ring_sweeps = 0;
  AdaptOptions adapt;       // the sizing field's pass: hysteresis, refine, coarsen
};

// What one update did.
struct ToolRefinementStats {
  OperationStats points;    // insertions at the intersection points
  OperationStats released;  // removals of inserted points the tool has left
  OperationStats adapted;   // the sizing field's pass (zeros when none ran)
  bool adapt_ran = false;
  int merged = 0;           // intersection points not inserted: merged with a point or a face corner
  bool interrupted = false;  // Budget::interrupted stopped one of the three (the later ones did not run)
  double microseconds = 0.0;  // wall time of the update [us]
};

class ToolRefinement {
 public:
  // Refines the multiresolution's mesh at the interaction's tool. The interaction must follow the
  // multiresolution's changes (Interaction::update from Multiresolution::on_change), on the same model.
  // Throws std::invalid_argument for options that are not finite or out of range.
  ToolRefinement(Multiresolution& multires, const ToolRefinementOptions& options);

  // One pass after interaction.collide() (its contacts are read; call it before the next relax). The
  // budget is shared by the three steps, in order (points, release, sizing field).
  ToolRefinementStats update(const Interaction& interaction, const Budget& budget = {});

  // Ids of the points inserted at the contact and not yet released (a copy: update() changes them).
  std::vector<std::uint64_t> inserted() const {
    std::lock_guard guard(mutex_);
    return inserted_;
  }
  const ToolRefinementOptions& options() const { return options_; }  // (constant)

 private:
  // held by update() throughout and by inserted(): calls from several threads are serialised
  mutable Mutex mutex_;
  Multiresolution& multires_;
  ToolRefinementOptions options_;
  std::vector<std::uint64_t> inserted_;
  std::vector<Eigen::Vector3d> refused_;  // rest points of calls with refusals since the last sizing-field pass
  long calls_ = 0;
};

}  // namespace viscera
