# SPDX-License-Identifier: GPL-3.0-or-later
"""Soak: the organ scenario's loop (as run_contact_loop runs it) stepped here, recording each
iteration's fastest vertex and the force on the tool.

Found 2026-12-25 (open; see the README's faults): under isotropic_fit (the scenario's default) the
multires run (0.5 s, h_min 6 mm) kicks single vertices to tens of m/s near the tool, where low's stay
under 1 m/s: flattened tets' feature springs stiffen past the stable step. Narrowed since the
distances between opposite edges are measured along material lines (README): above 10 m/s in 28
iterations where it was 243, but still up to 44.4 m/s (72.1 before) and 240.3 N.

Usage: python tests/soak/organ_speeds.py [SECONDS] [MODEL] [H_MIN]   (defaults 0.5 multires 0.006;
       about 40 s; MODEL low for the comparison)
"""
import sys

import numpy as np

import viscera as vs
from viscera.scenario import organ

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 0.5
kind = sys.argv[2] if len(sys.argv) > 2 else "multires"
h_min = float(sys.argv[3]) if len(sys.argv) > 3 else 0.006
options = organ.ScenarioOptions(seconds=seconds, h_min=h_min)
o = organ.Organ(kind, options, organ.plan(options))
step = vs.StepOptions(dt="auto")
speeds, forces = [], []
while o.state.time < seconds:
    t = o.state.time
    o.interaction.set_pose(o.path.at(t), o.path.velocity(t))
    o.interaction.collide()
    if o.refinement is not None:
        o.refinement.update(o.interaction, max_operations=options.budget)
    o.interaction.relax(step)
    speeds.append(float(np.linalg.norm(np.asarray(o.state.velocities), axis=1).max()))
    forces.append(float(np.linalg.norm(o.interaction.force)))
speeds, forces = np.array(speeds), np.array(forces)
tool = max(np.linalg.norm(o.path.velocity(t).linear) for t in np.linspace(0, seconds, 2001))
print(f"{kind}, {seconds} s, h_min {h_min} m: {len(speeds)} iterations; the tool at most {tool:.2f} m/s")
print(f"fastest vertex: at most {speeds.max():.1f} m/s; above 1 m/s in {(speeds > 1).sum()} iterations, above 3 m/s "
      f"in {(speeds > 3).sum()}, above 10 m/s in {(speeds > 10).sum()}")
print(f"force on the tool per iteration: at most {forces.max():.1f} N")
