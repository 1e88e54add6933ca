# SPDX-License-Identifier: GPL-3.0-or-later
"""Faults found and not yet fixed, each as the test it must pass (strict xfail: once the fault is
fixed the test passes, and the strict mark fails the suite until it is removed)."""

import numpy as np
import pytest

import viscera as vs


@pytest.mark.xfail(strict=True, reason="isotropic_fit's edge-edge feature springs stiffen as 1 / |e1 x e2| when two "
                   "opposite edges turn parallel: the explicit step at the rest-based stable step creates energy")
def test_a_step_at_the_stable_step_does_not_multiply_a_flattened_tets_energy():
    # one tet at rest, no damping or gravity, deformed so that two opposite edges (0-2 and 1-3) are nearly
    # parallel (V / V0 = 0.0085, not inverted). van_gelder: one step at stable_dt changes the energy by
    # x1.17 (symplectic Euler's error at the limit, from a large deformation); isotropic_fit: x13.8,
    # vertices at 22 m/s, while 1000 steps of dt / 1000 keep the energy
    side = 0.01
    rest = np.array([[0, 0, 0], [side, 0, 0], [side / 2, side * np.sqrt(3) / 2, 0],
                     [side / 2, side * np.sqrt(3) / 6, side * np.sqrt(2 / 3)]])
    mesh = vs.TetMesh(rest, np.array([[0, 1, 2, 3]]))
    h = 0.6 * side
    x = np.array([[0, 0, 0], [0, h, 0.2 * side], [side, 0, 0], [side, h, 0.19 * side]])
    for rule in ("van_gelder", "isotropic_fit"):
        model = vs.make_model(mesh, material=vs.Material(density=1000.0, young=3e4), stiffness=rule,
                              damping="none", gravity=(0, 0, 0))
        state = vs.State(model)
        state.positions = x
        before = vs.energy(model, state).total
        vs.step(model, state, vs.StepOptions(dt=vs.stable_dt(model)))
        assert vs.energy(model, state).total < 2.0 * before, rule
