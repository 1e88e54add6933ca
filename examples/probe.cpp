// SPDX-License-Identifier: GPL-3.0-or-later
// A probe pressed into the block while the mesh refines under it, from C++: the live mesh
// (Multiresolution), the split step of tissue and tool (Interaction), the refinement at the tool
// (ToolRefinement) and the loop over them (run_contact_loop), with a device thread reading the
// force on the tool meanwhile, as a haptic loop would. Prints what the loop did and what it cost.
// Build: part of the CMake project (target viscera_example_probe). Units: SI (m, s, kg, N).

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <thread>
#include <vector>

#include "viscera/contact_loop.hpp"
#include "viscera/viscera.hpp"

namespace {

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<std::size_t>(p * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

int main() {
  using namespace viscera;
  // a 0.1 m block of 4^3 cubes, its base fixed, under the rule that matches linear elasticity
  const TetMesh mesh = box(4, 0.1);
  ModelOptions options;
  options.stiffness = StiffnessRule::isotropic_fit;
  options.damping = DampingRule::paloc;
  for (int v = 0; v < mesh.vertices.rows(); ++v)
    if (mesh.vertices(v, 2) < 1e-12) options.fixed.push_back(v);
  Model model = make_model(mesh, options);
  State state(model);

  // the live mesh, and the tissue-tool interaction on its boundary, following its changes
  Multiresolution multires(model, {&state});
  // room for the finest mesh the loop reaches (about 750 vertices and 3500 tets), so that no change
  // copies a grown array while it holds the model's lock
  multires.reserve(4 * model.n_vertices(), 4 * model.n_tets());
  const std::vector<BoundaryFace> faces = multires.mesh().boundary();
  Interaction interaction(model, state, make_probe(0.15, 0.006, 0.01, 0.02), faces);
  multires.on_change = [&](const MeshChange& change, const ChangeMaps& maps) { interaction.update(change, maps); };
  ToolRefinementOptions refine;
  refine.h_min = 0.008;  // [m] at the contact, growing by 0.5 m per m away from it
  ToolRefinement refinement(multires, refine);

  // the probe's tip from 5 mm above the top centre to 10 mm into it in 0.2 s, then held
  Pose above, pressed;
  above.position = {0.05, 0.05, 0.105};
  pressed.position = {0.05, 0.05, 0.09};
  const Trajectory path({{0.0, above}, {0.2, pressed}, {1.0, pressed}});

  // a device thread reading the force at about 1 kHz while the loop steps and refines
  std::atomic<bool> done = false;
  double strongest = 0.0;  // [N]
  std::thread device([&] {
    while (!done) {
      strongest = std::max(strongest, interaction.force().norm());
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  });

  LoopOptions loop;
  loop.until = 0.3;                                // [s] of simulated time
  loop.refinement_budget.max_operations = 16;      // per iteration
  const LoopRecord record = run_contact_loop(interaction, path, &refinement, loop);
  done = true;
  device.join();
  if (record.size() == 0) {
    std::fprintf(stderr, "the loop ran no iteration\n");
    return 1;
  }

  const auto [fewest, most] = std::minmax_element(record.vertices.begin(), record.vertices.end());
  const std::size_t last = record.size() - 1;
  std::printf("%zu iterations to t = %.3f s (dt %.3g-%.3g s); vertices %d-%d\n", record.size(), state.time,
              *std::min_element(record.dt.begin(), record.dt.end()), *std::max_element(record.dt.begin(), record.dt.end()),
              *fewest, *most);
  std::printf("force on the tool at the end: %.3f N up (the device thread saw at most %.3f N)\n",
              record.force[3 * last + 2], strongest);
  std::printf("per iteration [us], median / p99: collision %.1f / %.1f, refinement %.1f / %.1f, relaxation %.1f / %.1f\n",
              percentile(record.collision_us, 0.5), percentile(record.collision_us, 0.99), percentile(record.refinement_us, 0.5),
              percentile(record.refinement_us, 0.99), percentile(record.relaxation_us, 0.5), percentile(record.relaxation_us, 0.99));
  std::printf("of the refinement, the longest hold of the model's or the state's lock (what a thread stepping beside it "
              "would wait at once) [us]: p99 %.1f, max %.1f\n",
              percentile(record.locked_us, 0.99), *std::max_element(record.locked_us.begin(), record.locked_us.end()));
  // the points the tool left behind go once it is lifted: one call, its time split in two
  const OperationStats back = multires.remove(multires.mesh().non_reference_vertices());
  std::printf("coarsened back: %ld removed (%ld refused) in %.0f us, of which %.0f in the live mesh and %.0f in the model's "
              "updates; a stepping thread could not step for %.0f us in all, %.0f at most at once\n",
              back.removed, back.refused, back.microseconds, back.mesh_microseconds, back.model_microseconds,
              back.locked_microseconds, back.longest_lock_microseconds);
  multires.validate();
  validate(model);
  return 0;
}
