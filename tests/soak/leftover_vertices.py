# SPDX-License-Identifier: GPL-3.0-or-later
"""Soak: the organ scenario's multires run over two passes of its tool path (shifted 1 cm in y between
them), each followed by a rest away from the tissue; which added vertices are left afterwards.

Fault found 2026-12-25, fixed the same day: two non-reference vertices stayed (772 vertices instead
of the 770 reference ones, the tool 4 cm away), and an explicit Multiresolution.remove refused both
(removal_conflict; both on the boundary, 6 mm apart, each refused alone too), on the builds before
c72bc93. A call now tries its refused removals again, and mutually blocking neighbours together. Since
the feature springs' change of 2026-12-25 (c72bc93) this path leaves none even on the build before
the fix; tests/python/test_multires.py's
test_coarsening_leaves_no_added_vertex_on_a_curved_body_with_concavities holds sweeps that did.

Usage: python tests/soak/leftover_vertices.py   (about 45 s)
"""
import numpy as np

import viscera as vs
from viscera.scenario import organ

seconds, passes = 0.5, 2
options = organ.ScenarioOptions(seconds=seconds)
plan = organ.plan(options)
o = organ.Organ("multires", options, plan)
keys = [k * seconds for k in organ._KEYS]
positions = np.array([plan.path.at(t).position for t in keys])
times, poses, end = [], [], 0.0
for i in range(passes):
    dy = 0.01 * ((i % 3) - 1)
    for k, t in enumerate(keys):
        times.append(end + t)
        poses.append(vs.Pose(positions[k] + [0, dy, 0]))
    end += seconds
    times.append(end + 0.25 * seconds)
    poses.append(vs.Pose(positions[-1] + [0, dy, 0]))
    end += 0.3 * seconds
o.path = vs.Trajectory(times, poses)
for stop in np.linspace(0, end, 20 * passes + 1)[1:]:
    o.run_until(stop)
left = o.multires.non_reference_vertices()
print(f"t {o.state.time:.3f} s: {o.model.n_vertices} vertices, non-reference left: {list(left)}")
if len(left):
    r = o.multires.remove(left)
    print(f"an explicit remove: {r['removed']} removed, refused {r['refused_by_reason']}")
