# SPDX-License-Identifier: GPL-3.0-or-later
"""Small mesh edits shared by the tests."""

import numpy as np

import viscera as vs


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
