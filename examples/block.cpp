// SPDX-License-Identifier: GPL-3.0-or-later
// The default block from C++: fix its base, let it sag under gravity, print the top centre.
// Build: part of the CMake project (target viscera_example_block).

#include <cmath>
#include <cstdio>

#include "viscera/viscera.hpp"

int main() {
  using namespace viscera;
  const TetMesh mesh = box(8, 0.1);  // 0.1 m cube, 8^3 cubes

  // material, rules and the fixed base
  ModelOptions options;
  options.material = {1000.0, 3.0e4};  // D [kg/m^3], E [Pa]
  options.stiffness = StiffnessRule::van_gelder;
  options.damping = DampingRule::paloc;
  int top = 0;
  for (int v = 0; v < mesh.vertices.rows(); ++v) {
    if (mesh.vertices(v, 2) < 1e-12) options.fixed.push_back(v);
    if ((mesh.vertices.row(v) - Eigen::RowVector3d(0.05, 0.05, 0.1)).norm() < 1e-9) top = v;
  }
  const Model model = make_model(mesh, options);
  State state(model);

  // one second at the automatic step
  const StepOptions step_options;  // symplectic Euler, dt = stable_dt(model, ...)
  while (state.time < 1.0) step(model, state, step_options);
  std::printf("t = %.3f s: top centre at z = %.6f m (sag %.3f mm), dt = %.3g s, %d springs\n", state.time,
              state.positions[3 * top + 2], 1e3 * (0.1 - state.positions[3 * top + 2]),
              stable_dt(model, Integrator::symplectic_euler), model.n_springs());
  return 0;
}
