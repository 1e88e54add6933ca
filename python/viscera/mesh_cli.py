# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``viscera mesh`` verb: make, convert and inspect tetrahedral meshes.

    viscera mesh box --n 4 [--side 0.1] [--layout bcc|five] --out FILE
    viscera mesh combined --n 4 [--side 0.1] --out FILE
    viscera mesh info FILE [--json FILE]
    viscera mesh convert IN OUT
    viscera mesh surface IN --edge-length H [--scale S] [--radius-edge B] [--facet-distance D]
                            [--allow-self-intersections] --out OUT [--json FILE]

Files are .vtu, .msh (Gmsh) or .mesh (Medit); see ``viscera.io``.

``mesh surface`` makes the initial tet mesh of the solid bounded by a closed triangle surface IN
(.obj, .off, .ply, .stl; its coordinates times S are metres) with CGAL's Mesh_3 (see
``viscera.mesh_surface``): tets of circumradius at most H [m], circumradius / shortest edge at most B
(default 2, at least 2), boundary facets within D [m] of the surface (default H / 50). It prints the
counts, the tet mesh's volume against the volume the (scaled) surface encloses, the range of dihedral
angles, the largest radius-edge ratio and the time taken; ``--json FILE`` writes the same numbers
(keys vertices, tets, volume and surface_volume [m^3], min_dihedral_deg, max_dihedral_deg,
max_radius_edge, seconds). A surface that is not closed, not manifold, inconsistently oriented,
self-intersecting (unless ``--allow-self-intersections``: then a warning), empty or not finite is a
user error: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
from pathlib import Path

import numpy as np

from viscera.cli import UserError, integer, number, output_file
from viscera.io import write_text

LAYOUTS = ("bcc", "five")
MAX_BOX = 128       # the largest box the engine makes (about 2.6e7 tets)
MAX_COMBINED = 64
# mesh_surface's options -> the flags of `viscera mesh surface`
OPTION_FLAGS = {"edge_length": "--edge-length", "radius_edge_bound": "--radius-edge",
                "facet_distance": "--facet-distance", "scale": "--scale"}


def mesh_file(text: str) -> Path:
    """An argparse type: a mesh file to write, its extension one the writers know."""
    from viscera.io import WRITE_FORMATS

    path = output_file(text)
    if path.suffix.lower() not in WRITE_FORMATS:
        raise argparse.ArgumentTypeError(f"cannot write {text}: unknown extension {path.suffix or '(none)'!r}; "
                                         f"use one of {', '.join(WRITE_FORMATS)}")
    return path


def radius_edge(text: str) -> float:
    """An argparse type: a radius-edge bound, a finite number of at least 2."""
    value = number(0.0, 1e6)(text)
    if value < 2.0:
        raise argparse.ArgumentTypeError(f"must be at least 2 (below, Delaunay refinement may not end), got {text}")
    return value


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

    surface = actions.add_parser("surface", help="the tet mesh of the solid a closed triangle surface bounds (CGAL Mesh_3)")
    surface.add_argument("input", metavar="IN", help="closed triangle surface (.obj, .off, .ply, .stl)")
    surface.add_argument("--edge-length", type=number(0.0, 1e6, " m"), required=True, metavar="H",
                         help="mesh size [m]: the largest tet circumradius and boundary facet radius")
    surface.add_argument("--scale", type=number(0.0, 1e12), default=1.0, metavar="S",
                         help="factor from the file's coordinates to metres (default 1; 0.03 for the shared livers)")
    surface.add_argument("--radius-edge", type=radius_edge, default=2.0, metavar="B",
                         help="largest tet circumradius / shortest edge, at least 2 (default 2)")
    surface.add_argument("--facet-distance", type=number(0.0, 1e6, " m"), default=None, metavar="D",
                         help="largest distance [m] of a boundary facet from the surface (default H / 50)")
    surface.add_argument("--allow-self-intersections", action="store_true",
                         help="mesh a surface whose faces cross (with a warning) instead of refusing it")
    surface.add_argument("--out", type=mesh_file, required=True, help="output file (.vtu, .msh, .mesh)")
    surface.add_argument("--json", type=output_file, metavar="FILE", help="also write the numbers as JSON to FILE")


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
            write_text(args.json, json.dumps({"file": str(args.file), **info}, indent=2) + "\n")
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

    if args.action == "surface":
        return _surface(args)

    raise UserError(f"unknown mesh action {args.action!r}")


@contextlib.contextmanager
def _elapsed(what: str):
    """The seconds spent in the block, on stderr while it runs (a terminal only): Mesh_3 says nothing
    of its progress, and a fine mesh takes minutes. The engine's call releases the GIL, so a thread
    can update the line meanwhile."""
    from tqdm import tqdm

    # (the seconds first: tqdm cuts the line at the terminal's width, a long path last)
    bar = tqdm(desc=what, bar_format="{elapsed} {desc}", file=sys.stderr, disable=None, leave=False)
    done = threading.Event()

    def tick():
        while not done.wait(0.5):
            bar.refresh()

    ticker = threading.Thread(target=tick, daemon=True)
    if not bar.disable:
        ticker.start()
    try:
        yield
    finally:
        done.set()
        if ticker.is_alive():
            ticker.join()
        bar.close()


def _surface(args: argparse.Namespace) -> int:
    """viscera mesh surface: read, check, mesh, report, write."""
    import time

    import viscera
    from viscera.io import _shown, read_surface, write_mesh

    vertices, faces = read_surface(args.input)
    shown = _shown(Path(args.input))
    try:
        start = time.perf_counter()
        with _elapsed(f"meshing (Ctrl-C stops it): {shown}"):
            mesh = viscera.mesh_surface(vertices, faces, args.edge_length, radius_edge_bound=args.radius_edge,
                                        facet_distance=args.facet_distance or 0.0, scale=args.scale,
                                        allow_self_intersections=args.allow_self_intersections)
        seconds = time.perf_counter() - start
        scaled = vertices * args.scale
        if args.allow_self_intersections:  # what was allowed
            for message in viscera.check_surface(scaled, faces, allow_self_intersections=True):
                print(f"viscera: warning: {shown}: {message} (meshed anyway)", file=sys.stderr)
        surface_volume = abs(viscera.enclosed_volume(scaled, faces))
    except ValueError as error:
        message = str(error)
        for option, flag in OPTION_FLAGS.items():  # the engine's option names as the command's flags
            if message.startswith(option + " "):
                message = flag + message[len(option):]
        raise UserError(f"{shown}: {message}") from None
    except RuntimeError as error:  # the mesher's own failure (its output checked): not the user's mistake
        print(f"viscera: error: {shown}: {str(error).strip().splitlines()[0]}", file=sys.stderr)
        return 1
    quality = viscera.tet_quality(mesh)
    figures = {
        "vertices": int(len(mesh.vertices)),
        "tets": int(len(mesh.tets)),
        "volume": float(mesh.volume()),
        "surface_volume": float(surface_volume),
        "min_dihedral_deg": float(quality.min_dihedral_deg),
        "max_dihedral_deg": float(quality.max_dihedral_deg),
        "max_radius_edge": float(quality.max_radius_edge),
        "seconds": float(seconds),
    }
    _warn(mesh)
    write_mesh(args.out, mesh)
    if args.json:
        write_text(args.json, json.dumps(figures, indent=2) + "\n")
    error = 100.0 * (figures["volume"] / surface_volume - 1.0)
    print(f"wrote {args.out}: {figures['vertices']} vertices, {figures['tets']} tets")
    print(f"volume {figures['volume']:.6g} m^3, {error:+.2f}% of the {surface_volume:.6g} m^3 the surface encloses")
    print(f"dihedral angles {figures['min_dihedral_deg']:.3g} to {figures['max_dihedral_deg']:.4g} degrees, "
          f"largest radius-edge ratio {figures['max_radius_edge']:.3g}")
    print(f"meshed in {seconds:.3g} s")
    return 0
