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
import sys
from pathlib import Path

import numpy as np

from viscera.cli import UserError, integer, number, output_file

LAYOUTS = ("bcc", "five")
MAX_BOX = 128       # the largest box the engine makes (about 2.6e7 tets)
MAX_COMBINED = 64


def mesh_file(text: str) -> Path:
    """An argparse type: a mesh file to write, its extension one the writers know."""
    from viscera.io import WRITE_FORMATS

    path = output_file(text)
    if path.suffix.lower() not in WRITE_FORMATS:
        raise argparse.ArgumentTypeError(f"cannot write {text}: unknown extension {path.suffix or '(none)'!r}; "
                                         f"use one of {', '.join(WRITE_FORMATS)}")
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the mesh sub-verbs to parser."""
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    side = number(0.0, 1e100, " m")

    box = actions.add_parser("box", help="the cube [0, side]^3 made of n^3 cubes")
    box.add_argument("--n", type=integer(1, MAX_BOX), default=4, help=f"cubes per edge, 1 to {MAX_BOX} (default 4)")
    box.add_argument("--side", type=side, default=0.1, help="edge length [m] (default 0.1)")
    box.add_argument("--layout", choices=LAYOUTS, default="bcc", help="tet layout (default bcc)")
    box.add_argument("--out", type=mesh_file, required=True, help="output file (.vtu, .msh, .mesh)")

    combined = actions.add_parser("combined", help="the cube with one half at resolution n, the other at 2n")
    combined.add_argument("--n", type=integer(2, MAX_COMBINED), default=4,
                          help=f"cubes per edge of the coarse half, even, 2 to {MAX_COMBINED} (default 4)")
    combined.add_argument("--side", type=side, default=0.1, help="edge length [m] (default 0.1)")
    combined.add_argument("--out", type=mesh_file, required=True, help="output file (.vtu, .msh, .mesh)")

    info = actions.add_parser("info", help="print the size and quality of a mesh file")
    info.add_argument("file", help="mesh file")
    info.add_argument("--json", type=output_file, metavar="FILE", help="also write the numbers as JSON to FILE")

    convert = actions.add_parser("convert", help="convert a mesh file to another format")
    convert.add_argument("input", metavar="IN", help="mesh file to read")
    convert.add_argument("output", type=mesh_file, metavar="OUT", help="mesh file to write (.vtu, .msh, .mesh)")


def mesh_info(mesh) -> dict:
    """Numbers describing a valid TetMesh: counts, volume [m^3], edge lengths [m], smallest tet [m^3].

    The edges, faces and volumes come from the engine (a few integers a tet); the edge lengths are
    measured a million at a time, so that memory stays a small multiple of the mesh's own."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    edges = np.asarray(mesh.edges())
    min_edge, max_edge = np.inf, 0.0
    for start in range(0, len(edges), 1_000_000):
        chunk = edges[start:start + 1_000_000]
        lengths = np.linalg.norm(vertices[chunk[:, 0]] - vertices[chunk[:, 1]], axis=1)
        min_edge, max_edge = min(min_edge, float(lengths.min())), max(max_edge, float(lengths.max()))
    volumes = np.asarray(mesh.tet_volumes())
    return {
        "vertices": int(len(vertices)),
        "tets": int(len(volumes)),
        "springs": int(len(edges)),
        "boundary_faces": int(len(mesh.boundary_faces())),
        "volume_m3": float(volumes.sum()),
        "min_edge_m": min_edge,
        "max_edge_m": max_edge,
        "min_tet_volume_m3": float(volumes.min()),
    }


def _warn(mesh) -> list[str]:
    """Prints the mesh's warnings (viscera.mesh_warnings) on stderr, one line each; returns them."""
    import viscera

    found = viscera.mesh_warnings(mesh)
    for message in found:
        print(f"viscera: warning: {message}", file=sys.stderr)
    return found


def run(args: argparse.Namespace) -> int:
    """Run one mesh sub-verb; user mistakes raise UserError or ValueError."""
    import viscera
    from viscera.io import read_mesh, write_mesh

    if args.action in ("box", "combined"):
        if args.action == "box":
            mesh = viscera.box(args.n, side=args.side, layout=args.layout)
        else:
            if args.n % 2:
                raise UserError(f"--n must be even for a combined mesh, got {args.n}")
            mesh = viscera.combined(args.n, side=args.side)
        write_mesh(args.out, mesh)
        print(f"wrote {args.out}: {len(mesh.vertices)} vertices, {len(mesh.tets)} tets")
        return 0

    if args.action == "info":
        mesh = read_mesh(args.file)  # validated: the check make_model makes
        info = mesh_info(mesh)
        info["warnings"] = _warn(mesh)
        if args.json:
            args.json.write_text(json.dumps({"file": str(args.file), **info}, indent=2) + "\n")
        width = max(len(key) for key in info)
        for key, value in info.items():
            if key == "warnings":
                value = len(value)
            print(f"{key:<{width}}  {value:.6g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
        return 0

    if args.action == "convert":
        mesh = read_mesh(args.input)
        _warn(mesh)
        write_mesh(args.output, mesh)
        print(f"wrote {args.output}: {len(mesh.vertices)} vertices, {len(mesh.tets)} tets")
        return 0

    raise UserError(f"unknown mesh action {args.action!r}")
