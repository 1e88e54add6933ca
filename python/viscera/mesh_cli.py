# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``viscera mesh`` verb: make, convert and inspect tetrahedral meshes.

    viscera mesh box --n 4 [--side 0.1] [--layout bcc|five] --out FILE
    viscera mesh combined --n 4 [--side 0.1] --out FILE
    viscera mesh info FILE [--json FILE]
    viscera mesh convert IN OUT

Files are .vtu, .msh (Gmsh) or .mesh (Medit); see ``viscera.io``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from viscera.cli import UserError

LAYOUTS = ("bcc", "five")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the mesh sub-verbs to parser."""
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    box = actions.add_parser("box", help="the cube [0, side]^3 made of n^3 cubes")
    box.add_argument("--n", type=int, default=4, help="cubes per edge (default 4)")
    box.add_argument("--side", type=float, default=0.1, help="edge length [m] (default 0.1)")
    box.add_argument("--layout", choices=LAYOUTS, default="bcc", help="tet layout (default bcc)")
    box.add_argument("--out", required=True, help="output file (.vtu, .msh, .mesh)")

    combined = actions.add_parser("combined", help="the cube with one half at resolution n, the other at 2n")
    combined.add_argument("--n", type=int, default=4, help="cubes per edge of the coarse half (even, default 4)")
    combined.add_argument("--side", type=float, default=0.1, help="edge length [m] (default 0.1)")
    combined.add_argument("--out", required=True, help="output file (.vtu, .msh, .mesh)")

    info = actions.add_parser("info", help="print the size and quality of a mesh file")
    info.add_argument("file", help="mesh file")
    info.add_argument("--json", metavar="FILE", help="also write the numbers as JSON to FILE")

    convert = actions.add_parser("convert", help="convert a mesh file to another format")
    convert.add_argument("input", metavar="IN", help="mesh file to read")
    convert.add_argument("output", metavar="OUT", help="mesh file to write (.vtu, .msh, .mesh)")


def mesh_info(mesh) -> dict:
    """Numbers describing a TetMesh: counts, volume [m^3], edge lengths [m], smallest tet [m^3]."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    tets = np.asarray(mesh.tets, dtype=np.int64)

    # springs = unique tet edges
    pairs = tets[:, [0, 0, 0, 1, 1, 2]], tets[:, [1, 2, 3, 2, 3, 3]]
    edges = np.unique(np.sort(np.column_stack([pairs[0].ravel(), pairs[1].ravel()]), axis=1), axis=0)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)

    # tet volumes
    a, b, c, d = (vertices[tets[:, k]] for k in range(4))
    volumes = np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0

    return {
        "vertices": int(len(vertices)),
        "tets": int(len(tets)),
        "springs": int(len(edges)),
        "boundary_faces": int(len(mesh.boundary_faces())),
        "volume_m3": float(mesh.volume()),
        "min_edge_m": float(lengths.min()),
        "max_edge_m": float(lengths.max()),
        "min_tet_volume_m3": float(volumes.min()),
    }


def _check_output(path: str) -> Path:
    """The output path, refused early if its extension or folder is wrong."""
    from viscera.io import WRITE_FORMATS

    out = Path(path)
    if out.suffix.lower() not in WRITE_FORMATS:
        raise UserError(f"cannot write {out}: unknown extension {out.suffix or '(none)'!r}; use one of {', '.join(WRITE_FORMATS)}")
    if not out.parent.is_dir():
        raise UserError(f"cannot write {out}: no such directory {out.parent}")
    return out


def run(args: argparse.Namespace) -> int:
    """Run one mesh sub-verb; user mistakes raise UserError or ValueError."""
    import viscera
    from viscera.io import read_mesh, write_mesh

    if args.action in ("box", "combined"):
        out = _check_output(args.out)
        if args.n < 1:
            raise UserError(f"--n must be >= 1, got {args.n}")
        if not (np.isfinite(args.side) and args.side > 0):
            raise UserError(f"--side must be a length > 0 [m], got {args.side}")
        if args.action == "box":
            mesh = viscera.box(args.n, side=args.side, layout=args.layout)
        else:
            if args.n < 2 or args.n % 2:
                raise UserError(f"--n must be even and >= 2 for a combined mesh, got {args.n}")
            mesh = viscera.combined(args.n, side=args.side)
        write_mesh(out, mesh)
        print(f"wrote {out}: {len(mesh.vertices)} vertices, {len(mesh.tets)} tets")
        return 0

    if args.action == "info":
        info = mesh_info(read_mesh(args.file))
        if args.json:
            Path(args.json).write_text(json.dumps({"file": str(args.file), **info}, indent=2) + "\n")
        width = max(len(key) for key in info)
        for key, value in info.items():
            print(f"{key:<{width}}  {value:.6g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
        return 0

    if args.action == "convert":
        out = _check_output(args.output)
        mesh = read_mesh(args.input)
        write_mesh(out, mesh)
        print(f"wrote {out}: {len(mesh.vertices)} vertices, {len(mesh.tets)} tets")
        return 0

    raise UserError(f"unknown mesh action {args.action!r}")
