# SPDX-License-Identifier: GPL-3.0-or-later
"""Closed triangle surfaces of simple bodies, for tests and examples of :func:`viscera.mesh_surface`.

Each function returns ``(vertices, faces)``: (#V, 3) float64 coordinates [m] and (#F, 3) int32 vertex
indices, closed, manifold and oriented outward (counter-clockwise seen from outside).
"""

from __future__ import annotations

import numpy as np


def _check(lengths: dict, counts: dict) -> None:
    """ValueError naming a length [m] that is not finite and > 0, or a count that is not an integer
    at least its least (a negative radius made the sphere of radius 1, along=0 a double cone)."""
    for name, value in lengths.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or \
                not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite length > 0 [m], got {value!r}")
    for name, (value, least) in counts.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")


def _grid_faces(rows: int, columns: int, wrap_rows: bool, wrap_columns: bool) -> np.ndarray:
    """Two triangles per cell of a rows x columns vertex grid (vertex i * columns + j), wrapped as asked."""
    faces = []
    for i in range(rows if wrap_rows else rows - 1):
        for j in range(columns if wrap_columns else columns - 1):
            a, b = i * columns + j, i * columns + (j + 1) % columns
            c, d = ((i + 1) % rows) * columns + j, ((i + 1) % rows) * columns + (j + 1) % columns
            faces += [(a, b, d), (a, d, c)]
    return np.array(faces, dtype=np.int32)


def _outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """faces, all reversed if they enclose a negative volume."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        faces = faces[:, [0, 2, 1]]
    return np.ascontiguousarray(faces, dtype=np.int32)


def icosphere(radius: float = 0.05, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A sphere of radius [m]: the icosahedron with each triangle split in four, subdivisions times."""
    _check({"radius": radius}, {"subdivisions": (subdivisions, 0)})
    t = (1 + 5 ** 0.5) / 2
    vertices = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
                (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
             (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    points = [np.array(p, dtype=float) / np.linalg.norm(p) for p in vertices]
    for _ in range(subdivisions):
        middle: dict[tuple[int, int], int] = {}

        def mid(i: int, j: int) -> int:
            key = (min(i, j), max(i, j))
            if key not in middle:
                p = points[i] + points[j]
                points.append(p / np.linalg.norm(p))
                middle[key] = len(points) - 1
            return middle[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    vertices = radius * np.array(points)
    return vertices, _outward(vertices, np.array(faces, dtype=np.int32))


def blob(radius: float = 0.05, bumps: float = 0.2, subdivisions: int = 4, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy, bunny-like blob about radius [m] across: an icosphere moved radially by a smooth random
    field (a sum of 8 random low-order waves, largest relative height ``bumps``, in [0, 1))."""
    _check({"radius": radius}, {"subdivisions": (subdivisions, 0)})
    if isinstance(bumps, bool) or not (isinstance(bumps, (int, float, np.integer, np.floating)) and 0 <= bumps < 1):
        raise ValueError(f"bumps must be a number in [0, 1), got {bumps!r}")
    vertices, faces = icosphere(1.0, subdivisions)
    rng = np.random.default_rng(seed)
    field = np.zeros(len(vertices))
    for _ in range(8):
        direction = rng.normal(size=3)
        frequency = rng.uniform(1.5, 4.0)
        field += np.sin(frequency * vertices @ (direction / np.linalg.norm(direction)) + rng.uniform(0, 2 * np.pi))
    field *= bumps / np.abs(field).max()
    vertices = radius * vertices * (1.0 + field)[:, None]
    return vertices, _outward(vertices, faces)


def torus(major: float = 0.03, minor: float = 0.003, around: int = 96, across: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A thin ring, like a vessel bent into a circle: centre-line radius ``major`` [m], tube radius
    ``minor`` [m], below ``major``; ``around`` x ``across`` vertices."""
    _check({"major": major, "minor": minor}, {"around": (around, 3), "across": (across, 3)})
    if not minor < major:
        raise ValueError(f"minor ({minor} m) must be below major ({major} m): the tube would cross itself")
    u = np.linspace(0, 2 * np.pi, around, endpoint=False)
    v = np.linspace(0, 2 * np.pi, across, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ring = major + minor * np.cos(vv)
    vertices = np.stack([ring * np.cos(uu), ring * np.sin(uu), minor * np.sin(vv)], axis=-1).reshape(-1, 3)
    return vertices, _outward(vertices, _grid_faces(around, across, True, True))


def cylinder(radius: float = 0.02, length: float = 0.08, around: int = 48, along: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder with flat caps (sharp circular rims) along z from 0 to ``length`` [m]; the caps are
    fans around their centres."""
    _check({"radius": radius, "length": length}, {"around": (around, 3), "along": (along, 1)})
    u = np.linspace(0, 2 * np.pi, around, endpoint=False)
    z = np.linspace(0, length, along + 1)
    zz, uu = np.meshgrid(z, u, indexing="ij")
    side = np.stack([radius * np.cos(uu), radius * np.sin(uu), zz], axis=-1).reshape(-1, 3)
    faces = list(_grid_faces(along + 1, around, False, True))
    bottom, top = len(side), len(side) + 1
    vertices = np.vstack([side, [[0, 0, 0], [0, 0, length]]])
    last = along * around
    for j in range(around):
        k = (j + 1) % around
        faces.append((bottom, k, j))
        faces.append((top, last + j, last + k))
    return vertices, _outward(vertices, np.array(faces, dtype=np.int32))


def box_surface(side: float = 0.1, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The boundary of the cube [0, side]^3 [m], each face an n x n grid of squares split in two."""
    _check({"side": side}, {"n": (n, 1)})
    vertices, faces, index = [], [], {}

    def vertex(p) -> int:
        key = tuple(p)
        if key not in index:
            index[key] = len(vertices)
            vertices.append(key)
        return index[key]

    for axis in range(3):
        for level in (0, n):
            u, w = [a for a in range(3) if a != axis]
            for i in range(n):
                for j in range(n):
                    corners = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        p = [0, 0, 0]
                        p[axis], p[u], p[w] = level, i + di, j + dj
                        corners.append(vertex(p))
                    a, b, c, d = corners
                    faces += [(a, b, c), (a, c, d)]
    v = side / n * np.array(vertices, dtype=float)
    f = np.array(faces, dtype=np.int32)
    # orient every face outward: its normal must point away from the cube's centre
    a, b, c = (v[f[:, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", normal, (a + b + c) / 3 - side / 2) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return v, np.ascontiguousarray(f)
