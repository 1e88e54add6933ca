# SPDX-License-Identifier: GPL-3.0-or-later
"""``viscera view``: a picture of a tet mesh or of a time series, where a person would rather look
than read: the boundary surface, coloured by the magnitude of a point array (the displacement when
the file has one), in a window or written to an image file (``--out``, no display needed).

    viscera view out/organ/low/frame_deepest.vtu --warp --out deepest.png
    viscera view out/frames.pvd                     # a window, a slider over the frames

A .pvd is a collection of .vtu frames (``viscera.io.TimeSeriesWriter``); ``--time`` picks the frame
at or before that time (the last by default). The file is read as ``viscera.io.read_mesh`` reads it,
its tets' indices and shapes checked, but not their orientation or overlap: a deformed frame may
hold inverted tets, and is drawn as it is."""

from __future__ import annotations

import argparse
import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from viscera.cli import UserError, output_file
from viscera.io import _check_file, _read_cells, _shown, write_file

# the units of the arrays the engine writes (viscera.io.write_state, the organ's frames)
_UNITS = {"displacement": "m", "velocity": "m/s"}

# a tet's faces, each ordered outward for a positively oriented tet (b - a) . ((c - a) x (d - a)) > 0
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


@dataclass
class Frame:
    """What is drawn: the points [m], the boundary faces (#F, 3), the colour per point (or None),
    its label, and the frame's time [s] (NaN for a single mesh)."""

    points: np.ndarray
    faces: np.ndarray
    colour: np.ndarray | None
    label: str
    time: float = math.nan


def boundary(tets: np.ndarray) -> np.ndarray:
    """The faces of the tets that no other tet shares (#F, 3), outward for positive tets."""
    faces = tets[:, _TET_FACES].reshape(-1, 3)
    keys = np.sort(faces, axis=1)
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    return faces[np.sort(first[counts == 1])]


def read_frame(path: Path, field: str | None, warp: bool, time: float = math.nan) -> Frame:
    """One mesh file as a Frame; ValueError naming the file for a mesh that cannot be drawn."""
    points, tets, types, point_data = _read_cells(path)
    if not len(tets):
        raise ValueError(f"{_shown(path)}: no tetrahedra to draw (it has {', '.join(types) or 'no cells'})")
    arrays = {name: np.asarray(value, dtype=np.float64) for name, value in point_data.items()
              if np.asarray(value).dtype.kind in "iuf" and len(value) == len(points)}
    if warp:
        if "displacement" not in arrays or arrays["displacement"].shape != points.shape:
            raise ValueError(f"{_shown(path)}: --warp needs a point array 'displacement' of 3 components, and the file "
                             f"has {', '.join(sorted(arrays)) or 'none'}")
        points = points + arrays["displacement"]
    used = np.unique(tets)
    bad = used[~np.isfinite(points[used]).all(axis=1)]
    if len(bad):
        raise ValueError(f"{_shown(path)}: point {int(bad[0])} is not finite {tuple(points[bad[0]].tolist())}: "
                         f"nothing to draw there (a diverged frame?)")
    name = field if field is not None else ("displacement" if "displacement" in arrays else None)
    colour, label = None, ""
    if name is not None:
        if name not in arrays:
            raise ValueError(f"{_shown(path)}: it has no point array {name!r} (it has {', '.join(sorted(arrays)) or 'none'})")
        values = arrays[name].reshape(len(points), -1)
        colour = np.linalg.norm(values, axis=1) if values.shape[1] > 1 else values[:, 0]
        label = (f"|{name}|" if values.shape[1] > 1 else name) + (f" [{_UNITS[name]}]" if name in _UNITS else "")
    return Frame(points, boundary(tets), colour, label, time)


def read_collection(path: Path) -> list[tuple[float, Path]]:
    """The (time [s], file) of each frame of a .pvd, in time order."""
    _check_file(path)
    try:
        root = ElementTree.parse(path).getroot()
    except ElementTree.ParseError as error:
        raise ValueError(f"{_shown(path)}: not a valid .pvd collection ({error})") from None
    frames = []
    for k, item in enumerate(root.iter("DataSet")):
        try:
            time = float(item.attrib["timestep"])
            file = item.attrib["file"]
        except (KeyError, ValueError):
            raise ValueError(f"{_shown(path)}: its DataSet {k} lacks a timestep or a file") from None
        frames.append((time, path.parent / file))
    if not frames:
        raise ValueError(f"{_shown(path)}: the collection has no frames")
    return sorted(frames, key=lambda f: f[0])


def figure():
    """A figure with the axes draw() fills: the 3-d view and the colour bar's."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7.0, 5.6))
    return fig, fig.add_axes((0.0, 0.08, 0.85, 0.85), projection="3d"), fig.add_axes((0.87, 0.2, 0.02, 0.6))


def draw(ax, cax, frame: Frame, title: str) -> None:
    """Draws the frame's surface into the 3-d axes (cleared first), its colour scale into cax."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.cla()
    cax.cla()
    triangles = frame.points[frame.faces]
    if frame.colour is None:
        facecolors = (0.8, 0.8, 0.8, 1.0)
        cax.set_axis_off()
    else:
        top = float(np.max(frame.colour[np.unique(frame.faces)]))
        norm = matplotlib.colors.Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
        cmap = matplotlib.colormaps["viridis"]
        facecolors = cmap(norm(frame.colour[frame.faces].mean(axis=1)))
        cax.set_axis_on()
        cax.figure.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax, label=frame.label)
    ax.add_collection3d(Poly3DCollection(triangles, facecolors=facecolors, edgecolors=(0, 0, 0, 0.3), linewidths=0.2))
    used = frame.points[np.unique(frame.faces)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-12)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.view_init(elev=24, azim=-60)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(title, fontsize=9)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a tet mesh (.vtu .msh .mesh .vtk .inp ...) or a time series (.pvd)")
    parser.add_argument("--out", type=output_file,
                        help="write the picture here (.png, .pdf or .svg) instead of opening a window")
    parser.add_argument("--field", help="the point array to colour by, its magnitude (default: displacement when the "
                                        "file has it)")
    parser.add_argument("--warp", action="store_true",
                        help="draw the points moved by their 'displacement' array (frames that hold the rest mesh, as "
                             "the organ scenario's do)")
    parser.add_argument("--time", type=float, default=None,
                        help="of a .pvd: the frame at or before this time [s] (default: the last)")


def run(args: argparse.Namespace) -> int:
    import matplotlib

    path = Path(args.file)
    if args.out is not None and args.out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise UserError(f"--out {_shown(args.out)}: give a .png, .pdf or .svg file")
    if args.time is not None and not math.isfinite(args.time):
        raise UserError(f"--time must be a finite time [s], got {args.time}")
    if args.out is None:
        interactive = matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo", "template")
        if not interactive:
            raise UserError("no display to show the picture on: give --out FILE.png")
    else:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if path.suffix.lower() == ".pvd":
        series = read_collection(path)
        if args.time is not None and args.time < series[0][0]:
            raise UserError(f"--time {args.time:g} s is before the first frame ({series[0][0]:g} s)")
        at = len(series) - 1 if args.time is None else max(k for k, (t, _) in enumerate(series) if t <= args.time)
    else:
        if args.time is not None:
            raise UserError("--time applies to a time series (.pvd)")
        series, at = [(math.nan, path)], 0

    def frame(k: int) -> Frame:
        time, file = series[k]
        return read_frame(file, args.field, args.warp, time)

    def title(f: Frame, k: int) -> str:
        where = _shown(series[k][1])
        when = f", t = {f.time:.6g} s (frame {k + 1} of {len(series)})" if math.isfinite(f.time) else ""
        return f"{where}{when}: {len(f.points)} points, {len(f.faces)} boundary faces"

    shown = frame(at)
    fig, ax, cax = figure()
    draw(ax, cax, shown, title(shown, at))
    if args.out is not None:
        # (the format from the name given: the temporary one keeps its suffix)
        write_file(args.out, lambda p: fig.savefig(p, dpi=110, format=args.out.suffix.lower()[1:]))
        plt.close(fig)
        print(f"wrote {_shown(args.out)}")
        return 0
    if len(series) > 1:  # a slider over the frames (each read when shown)
        from matplotlib.widgets import Slider

        def show(value):
            k = int(round(value))
            f = frame(k)
            draw(ax, cax, f, title(f, k))
            fig.canvas.draw_idle()

        slider = Slider(fig.add_axes((0.15, 0.02, 0.6, 0.03)), "frame", 0, len(series) - 1, valinit=at, valstep=1)
        slider.on_changed(show)
    plt.show()
    return 0
