# SPDX-License-Identifier: GPL-3.0-or-later
"""Small mesh edits shared by the tests, and the marker of the runs left to the unsanitized suite."""

import os

import numpy as np
import pytest

import viscera as vs

# make test-asan runs the Python tests against the sanitized module with VISCERA_SANITIZED set
SANITIZED = bool(os.environ.get("VISCERA_SANITIZED"))


def unsanitized_only(reason):
    """Skips a test under a sanitizer, for `reason` (a run whose C++ the sanitized C++ tests cover)."""
    return pytest.mark.skipif(SANITIZED, reason=reason)


def split_tet_at_centroid(mesh, t):
    """The mesh with tet t split in four at its centroid (the new, last vertex)."""
    n = len(mesh.vertices)
    vertices = np.vstack([mesh.vertices, mesh.vertices[mesh.tets[t]].mean(axis=0)])
    tets = [row for k, row in enumerate(mesh.tets) if k != t]
    for a in range(4):
        row = mesh.tets[t].copy()
        row[a] = n  # replacing a corner keeps the orientation
        tets.append(row)
    return vs.TetMesh(vertices, np.array(tets, dtype=np.int32))


def insert_centroid(model, state, t):
    """Refines the model's mesh at the centroid of tet t through vs.change_mesh (state interpolated)."""
    mesh = model.rest_mesh()
    n = len(mesh.vertices)
    sources = np.full((n + 1, 4), -1, dtype=np.int32)
    weights = np.zeros((n + 1, 4))
    sources[:n, 0], weights[:n, 0] = np.arange(n), 1.0
    sources[n], weights[n] = mesh.tets[t], 0.25
    vs.change_mesh(model, state, split_tet_at_centroid(mesh, t), sources, weights)


def run_python(code, timeout=120):
    """Runs code in a fresh interpreter (so that a crash cannot take the test suite down with it)."""
    import os
    import subprocess
    import sys
    import textwrap

    env = dict(os.environ)
    here = os.path.dirname(os.path.abspath(__file__))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def split_edge_at_midpoint(mesh, i, j):
    """The mesh with edge (i, j) split at its midpoint (the new, last vertex): every tet on the edge
    becomes two."""
    n = len(mesh.vertices)
    vertices = np.vstack([mesh.vertices, (mesh.vertices[i] + mesh.vertices[j]) / 2])
    tets = []
    for row in mesh.tets:
        if i in row and j in row:
            for old in (i, j):
                new = row.copy()
                new[list(row).index(old)] = n  # replacing a corner keeps the orientation
                tets.append(new)
        else:
            tets.append(row)
    return vs.TetMesh(vertices, np.array(tets, dtype=np.int32))


def organ_sweep(trial, surface):
    """The organ scenario's body (``surface``: its vertices and faces, viscera.scenario.organ's
    organ_surface()) meshed at 25 mm and made live, then a sizing field (h_min 6 mm) swept along its
    surface between two boundary vertices in 40 adapt calls, with up to 4 points inserted on the
    boundary faces within 15 mm before each (as the tool's intersection points are), seeded by
    (2, trial). Returns the Multiresolution and its domain volume [m^3] before the sweep; the field is
    still there (a coarsening call moves it away)."""
    vertices, faces = surface
    rng = np.random.default_rng([2, trial])
    model = vs.make_model(vs.mesh_surface(vertices, faces, edge_length=0.025))
    mr = vs.Multiresolution(model, [vs.State(model)], transfer="interpolate", min_edge_length=0.0018)
    volume = mr.volume
    x = np.asarray(model.rest_positions)
    boundary_vertices = np.unique(np.asarray(mr.boundary()[1]).ravel())
    a, b = x[rng.choice(boundary_vertices)], x[rng.choice(boundary_vertices)]
    for s in np.linspace(0, 1, 40):
        p = (1 - s) * a + s * b
        faces_now = np.asarray(mr.boundary()[1])
        corners = np.asarray(model.rest_positions)[np.asarray(mr.vertex_slots(faces_now.ravel()))].reshape(-1, 3, 3)
        near = np.nonzero(np.linalg.norm(corners.mean(axis=1) - p, axis=1) < 0.015)[0]
        if len(near):
            f = rng.choice(near, size=min(4, len(near)), replace=False)
            w = rng.dirichlet([1, 1, 1], size=len(f))
            mr.insert(np.einsum("fk,fkc->fc", w, corners[f]), min_edge=0.002)
        mr.adapt(0.006, points=[p], slope=0.5)
    return mr, volume


def live_liver():
    """The shared liver.obj meshed at 20 mm (x 0.03), base fixed, made live with one state: (rest
    positions of its reference vertices (#V, 3), model, state, Multiresolution), or None without the
    shared data (the reason printed)."""
    from pathlib import Path

    from viscera.io import read_surface

    path = Path(__file__).parents[2] / "../shared/data/meshes/liver.obj"
    if not path.is_file():
        print(f"the shared data is missing: {path.resolve()} not found")
        return None
    vertices, faces = read_surface(path)
    mesh = vs.mesh_surface(vertices, faces, edge_length=0.02, scale=0.03, facet_distance=0.002)
    x = np.asarray(mesh.vertices)
    model = vs.make_model(mesh, fixed=lambda p: p[:, 2] < x[:, 2].min() + 0.01)
    state = vs.State(model)
    return x, model, state, vs.Multiresolution(model, [state])


def refine_liver_balls(mr, x, h, balls=6, seed=0):
    """Refines balls of radius 0.03 m around `balls` random reference vertices x to edge length h [m]."""
    rng = np.random.default_rng(seed)
    for _ in range(balls):
        mr.refine_region(x[rng.integers(len(x))], 0.03, h)
