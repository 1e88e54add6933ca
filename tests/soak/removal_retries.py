# SPDX-License-Identifier: GPL-3.0-or-later
"""Soak: how many added vertices one coarsening call leaves, on two curved bodies with concavities.

- the liver (../shared/data/meshes/liver.obj at scale 0.03, 2 cm edges) refined to 6 mm in a ball at
  its top, stepped, coarsened, then refined in six more balls: one Multiresolution.remove of every
  added vertex, its removed and refused counts;
- the organ scenario's body: a sizing field swept along its surface with points inserted on the
  boundary faces near it (as the tool's intersection points are), then moved away (one adapt call
  coarsens, and a remove call of what it left follows): over SWEEPS seeded sweeps, those that leave
  added vertices, and how many.

Runs on any build since the live mesh (for the comparison of the removal retries, 2026-12-25):
5eac798's left 127 of 1211 on the liver (126 boundary conflicts, 1 flat); its coarsening adapt call
left 98 vertices in 56 of 150 sweeps, and the remove call after it 8 in 5 (3, 6, 123, 124, 132:
tests/python/test_multires.py holds them). With the retries: 0 of 1197, and none after the adapt call.

Usage: python tests/soak/removal_retries.py [SWEEPS]   (default 150; about 40 s)
"""
import sys
from pathlib import Path

import numpy as np

import viscera as vs
from viscera.scenario.organ import organ_surface

sys.path.insert(0, str(Path(__file__).parents[1] / "python"))
from helpers import live_liver, organ_sweep, refine_liver_balls  # noqa: E402  (the tests' meshes and sweep)

sweeps = int(sys.argv[1]) if len(sys.argv) > 1 else 150

liver = live_liver()
if liver is not None:  # the liver test's path: one ball, a removal, then six balls
    x, model, state, mr = liver
    mr.refine_region(x[np.argmax(x[:, 2])], 0.03, 0.006)
    vs.step(model, state, vs.StepOptions(dt="auto"), n=20)
    mr.remove(mr.non_reference_vertices())
    refine_liver_balls(mr, x, 0.006)
    added = mr.non_reference_vertices()
    stats = mr.remove(added)
    reasons = {k: v for k, v in stats["refused_by_reason"].items() if v}
    print(f"liver: {len(added)} added, one remove call: {stats['removed']} removed, {stats['refused']} refused "
          f"{reasons}, {len(mr.non_reference_vertices())} left")
else:
    print("liver skipped")

surface = organ_surface()
leaving, left, still, still_left = [], 0, [], 0
for trial in range(sweeps):
    mr, _ = organ_sweep(trial, surface)
    mr.adapt(0.006, points=[[10.0, 10.0, 10.0]], slope=0.5)
    n = len(mr.non_reference_vertices())
    if n:
        leaving.append(trial)
        left += n
        mr.remove(mr.non_reference_vertices())  # a second call
        n = len(mr.non_reference_vertices())
        if n:
            still.append(trial)
            still_left += n
print(f"organ sweeps: the coarsening adapt call leaves added vertices in {len(leaving)} of {sweeps} ({left} in all); "
      f"a remove call after it leaves {still_left} in {len(still)}: {still}")
