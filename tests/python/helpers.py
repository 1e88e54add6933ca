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
