# SPDX-License-Identifier: GPL-3.0-or-later
"""How viscera.mesh_surface does on a few closed surfaces: prints a Markdown table.

    .venv/bin/python examples/surface_meshes.py [--quick]

Surfaces: the shared livers (if ../shared/data is there, scaled by 0.03 to metres), a smooth sphere,
a bumpy blob, a thin ring (a vessel of radius 3 mm), a cylinder with flat caps and a cube (sharp
creases, which Mesh_3 without feature protection cuts). For the creased ones, "crease gap" is the
largest distance [m] from a point of a crease to the tet mesh's boundary.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import viscera as vs
from viscera import shapes
from viscera.io import read_surface

DATA = Path(__file__).resolve().parents[1] / "../shared/data/meshes"


def point_triangle_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance [m] from each of points (#P, 3) to the nearest of the triangles (a, b, c), each (#T, 3)."""
    best = np.full(len(points), np.inf)
    for start in range(0, len(points), 64):
        p = points[start:start + 64, None, :]
        ab, ac, ap = b - a, c - a, p - a
        # closest point by barycentric projection, clamped onto the triangle through its edges
        n = np.cross(ab, ac)
        nn = np.einsum("ij,ij->i", n, n)
        plane = np.abs(np.einsum("pij,ij->pi", ap, n)) / np.sqrt(nn)
        # inside test of the projection
        q = p - (np.einsum("pij,ij->pi", ap, n) / nn)[..., None] * n
        inside = np.ones(plane.shape, dtype=bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("pij,ij->pi", np.cross(v - u, q - u), n) >= 0
        d = np.where(inside, plane, np.inf)
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            t = np.clip(np.einsum("pij,ij->pi", p - u, e) / np.einsum("ij,ij->i", e, e), 0, 1)
            d = np.minimum(d, np.linalg.norm(p - (u + t[..., None] * e), axis=-1))
        best[start:start + 64] = d.min(axis=1)
    return best


def crease_gap(mesh, creases: np.ndarray) -> float:
    """Largest distance [m] from the crease sample points (#P, 3) to the mesh's boundary triangles."""
    x = np.asarray(mesh.vertices)
    f = np.asarray(mesh.boundary_faces())
    return float(point_triangle_distance(creases, x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]).max())


def box_creases(side: float, n: int = 20) -> np.ndarray:
    t = np.linspace(0, side, n)
    lines = []
    for axis in range(3):
        for p in (0, side):
            for q in (0, side):
                line = np.zeros((n, 3))
                line[:, axis] = t
                line[:, (axis + 1) % 3], line[:, (axis + 2) % 3] = p, q
                lines.append(line)
    return np.vstack(lines)


def cylinder_creases(radius: float, length: float, n: int = 96) -> np.ndarray:
    u = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rim = np.stack([radius * np.cos(u), radius * np.sin(u), np.zeros(n)], axis=1)
    return np.vstack([rim, rim + [0, 0, length]])


def row(name: str, vertices, faces, h: float, facet_distance: float = 0.0, creases=None, **options) -> dict:
    surface_volume = abs(vs.enclosed_volume(vertices * options.get("scale", 1.0), faces))
    start = time.perf_counter()
    try:
        mesh = vs.mesh_surface(vertices, faces, h, facet_distance=facet_distance, **options)
    except ValueError as error:  # refused (e.g. h too coarse for a thin part): that is how it went
        return {"surface": name, "h [m]": h, "facet distance [m]": facet_distance or h / 50,
                "refused": str(error).replace("|", "/")}  # (a Markdown cell)
    seconds = time.perf_counter() - start
    q = vs.tet_quality(mesh)
    d = vs.delaunay_reproduction(mesh)
    x, e = np.asarray(mesh.vertices), np.asarray(mesh.edges())
    lengths = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    return {
        "surface": name, "h [m]": h, "facet distance [m]": facet_distance or h / 50,
        "vertices": len(x), "tets": len(mesh.tets),
        "volume error %": 100 * (mesh.volume() / surface_volume - 1),
        "min dihedral": q.min_dihedral_deg, "max dihedral": q.max_dihedral_deg, "max radius-edge": q.max_radius_edge,
        "edge / h (min, median)": f"{lengths.min() / h:.2f}, {np.median(lengths) / h:.2f}",
        "crease gap [m]": crease_gap(mesh, creases) if creases is not None else None,
        "Delaunay tets": f"{d.tets_found}/{d.tets}", "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one edge length per surface")
    quick = parser.parse_args().quick
    rows = []
    for name in ("liver-smooth.obj", "liver.obj"):
        path = DATA / name
        if not path.exists():
            print(f"(skipping {name}: {path.resolve()} not found)")
            continue
        vertices, faces = read_surface(path)
        for h in (0.02,) if quick else (0.02, 0.01):
            for distance in (0.0, h / 10):
                rows.append(row(name, vertices, faces, h, distance, scale=0.03, allow_self_intersections=True))
    surfaces = {
        "sphere r 5 cm": (shapes.icosphere(0.05, 4), None, (0.02, 0.01)),
        "blob r 5 cm": (shapes.blob(0.05), None, (0.02, 0.01)),
        "ring r 3 mm, R 3 cm": (shapes.torus(0.03, 0.003, 128, 16), None, (0.006, 0.003)),
        "cylinder r 2 cm, 8 cm": (shapes.cylinder(0.02, 0.08), cylinder_creases(0.02, 0.08), (0.02, 0.01)),
        "cube 10 cm": (shapes.box_surface(0.1, 1), box_creases(0.1), (0.03, 0.015)),
    }
    for name, ((vertices, faces), creases, sizes) in surfaces.items():
        for h in sizes[:1] if quick else sizes:
            for distance in (0.0, h / 10):
                rows.append(row(name, vertices, faces, h, distance, creases))

    keys = list(next((r for r in rows if "refused" not in r), rows[0])) + ["refused"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        cells = []
        for k in keys:
            value = r.get(k)
            if value is None:
                cells.append("")
            elif isinstance(value, float):
                cells.append(f"{value:.3g}" if k not in ("volume error %",) else f"{value:+.2f}")
            else:
                cells.append(str(value))
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
