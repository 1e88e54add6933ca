# SPDX-License-Identifier: GPL-3.0-or-later
"""Soak: an undamped block refined and coarsened again and again while it oscillates; its total energy.

box4 (base fixed, gravity, damping none), released from rest. Each cycle refines a ball at a
travelling centre to 6 mm (Multiresolution.refine_region), takes steps at a tenth of the stable step
(so that the steps' own energy error is small), removes every added vertex, and steps again.

Found 2026-12-25: with the default transfer (relax, ring_sweeps 2) the energy climbed, E/E0 1.169
by cycle 200 on 3d16adb's build (+4.5e-4 J a removal call on average), faster and faster; with
``interpolate``, or relax with ring sweeps 0, it stays within 0.995-1.004 at the printed cycles: the
removals' ring relaxation (each ring moved to its local dynamic equilibrium towards the smoothed
accelerations) added energy to an oscillating body. Since a ring relaxation that leaves more
energy than the plain removal is undone: E/E0 0.991 at cycle 200 (-1.8e-4 J a removal call).

Usage: python tests/soak/ring_energy.py [CYCLES] [RULE] [TRANSFER] [RING_SWEEPS]
       (defaults 200 van_gelder relax 2; about 40 s at 200 cycles)
"""
import sys

import numpy as np

import viscera as vs

cycles = int(sys.argv[1]) if len(sys.argv) > 1 else 200
rule = sys.argv[2] if len(sys.argv) > 2 else "van_gelder"
transfer = sys.argv[3] if len(sys.argv) > 3 else "relax"
ring_sweeps = int(sys.argv[4]) if len(sys.argv) > 4 else 2
fraction = 0.1  # of the stable step
steps = int(round(40 / fraction))
model = vs.make_model(vs.box(4, side=0.1), material=vs.Material(density=1000.0, young=3e4), stiffness=rule,
                      damping="none", gravity=(0, 0, -9.81), fixed=lambda x: x[:, 2] < 1e-9)
state = vs.State(model)
multires = vs.Multiresolution(model, [state], transfer=transfer)
e0 = vs.energy(model, state).total
print(f"{rule}, transfer {transfer}, ring sweeps {ring_sweeps}: E0 {e0:.6e} J")
removals = []
for c in range(cycles):
    phase = (c % 40) / 20.0
    s = phase if phase <= 1 else 2 - phase
    multires.refine_region(centre=[0.02 + 0.06 * s, 0.05, 0.1 - 0.02 * s], radius=0.02, h=0.006)
    vs.step(model, state, vs.StepOptions(dt=fraction * vs.stable_dt(model)), n=steps)
    before = vs.energy(model, state).total
    while len(multires.non_reference_vertices()):
        if multires.remove(multires.non_reference_vertices(), ring_sweeps=ring_sweeps)["removed"] == 0:
            break
    removals.append(vs.energy(model, state).total - before)
    vs.step(model, state, vs.StepOptions(dt=fraction * vs.stable_dt(model)), n=steps)
    if c % max(1, cycles // 10) == 0 or c == cycles - 1:
        print(f"  cycle {c}: t {state.time:.2f} s, E/E0 {vs.energy(model, state).total / e0:.4f}", flush=True)
print(f"removal batches: mean energy change {np.mean(removals):+.3e} J over {len(removals)}")
