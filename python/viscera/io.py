# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading and writing tetrahedral meshes, and time series of deforming bodies for ParaView.

Files go through meshio, the format taken from the file's extension:

- ``.vtu``  VTK XML unstructured grid (binary, zlib-compressed), ParaView's own format;
- ``.msh``  Gmsh, written as MSH 2.2 ASCII (meshio reads MSH 2.2 and 4.1);
- ``.mesh`` Medit (INRIA), ASCII; it stores no named point or cell data beyond ``medit:ref``.

Reading keeps only the linear tetrahedra (``tetra``; the corner nodes of ``tetra10``) and the
points they use. Tets are returned positively oriented, ``(b - a) . ((c - a) x (d - a)) > 0``,
which is the convention of VTK and Gmsh; a file whose tets are all oppositely oriented is
reoriented, a file with mixed orientations is refused.

A time series is one ``.vtu`` per frame plus a ``.pvd`` collection that ParaView opens as one
animated data set. Every frame carries a persistent ``vertex_id`` point array (the model's
``vertex_ids``), so that a point can be followed across frames when the mesh changes.
"""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

import viscera

# extension -> meshio format name used for writing
WRITE_FORMATS = {".vtu": "vtu", ".msh": "gmsh22", ".mesh": "medit"}


def _signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """#T signed volumes [m^3] of tets (#T by 4 indices) into points (#V by 3) [m]."""
    a, b, c, d = (points[tets[:, k]] for k in range(4))
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0


def _vertices_and_tets(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(#V by 3 float64, #T by 4 int32) arrays of a TetMesh or of a (vertices, tets) pair."""
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        vertices, tets = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "tets"):
        vertices, tets = mesh.vertices, mesh.tets
    else:
        raise ValueError(f"expected a viscera.TetMesh or a (vertices, tets) pair, got {type(mesh).__name__}")
    vertices = np.array(vertices, dtype=np.float64)
    tets = np.array(tets)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be #V by 3, got shape {vertices.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
        raise ValueError(f"tets must be #T by 4 integers, got shape {tets.shape} of {tets.dtype}")
    if tets.size and (tets.min() < 0 or tets.max() >= len(vertices)):
        raise ValueError(f"a tet refers to a vertex index outside 0..{len(vertices) - 1}")
    return vertices, tets.astype(np.int32)


def _meshio_read(path: Path) -> meshio.Mesh:
    """meshio.read, trying each format the extension allows, quietly; ValueError if none reads it.

    meshio prints its errors and calls sys.exit(1) when a file cannot be read: both are caught.
    """
    # candidate formats from the extension, the longest first (".vtu", ".msh", ".tar.gz", ...)
    formats, extension = [], ""
    for suffix in reversed(path.suffixes):
        extension = (suffix + extension).lower()
        formats += meshio.extension_to_filetypes.get(extension, [])
    if not formats:
        raise ValueError(f"cannot read mesh file {path}: unknown extension {path.suffix or '(none)'!r}")

    # try each, keeping the first reason of failure
    reasons = []
    for file_format in formats:
        said = io.StringIO()
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                warnings.simplefilter("ignore")
                return meshio.read(path, file_format=file_format)
        except SystemExit:
            lines = [line for line in said.getvalue().splitlines() if line.strip() and "Couldn't read" not in line]
            reasons.append(lines[0].strip() if lines else f"not a valid {file_format} file")
        except Exception as error:  # meshio's readers raise a variety of errors on malformed files
            reasons.append(f"{type(error).__name__}: {error}".strip(" :"))
    raise ValueError(f"cannot read mesh file {path}: {'; '.join(reasons)}")


def read_mesh(path: str | os.PathLike) -> viscera.TetMesh:
    """Read a tetrahedral mesh from any file meshio reads (.vtu, .msh, .mesh, ...).

    Returns a validated ``viscera.TetMesh``: vertices #V by 3 float64 [m, as stored in the file],
    tets #T by 4 int32, positively oriented.

    - Only tetra cells are kept (of tetra10 cells, their four corners); other cells (triangles,
      lines, vertices) are ignored.
    - Points used by no tet (e.g. the geometry points of a Gmsh file, the midside nodes of
      tetra10) are dropped silently and the tets renumbered; the kept points keep their order.
    - If every tet is negatively oriented (a file written with the opposite convention), all are
      reoriented by swapping their last two vertices. If orientations are mixed, ValueError
      names the first tet (in file order, with the file's point indices) whose orientation
      disagrees with the majority.

    Raises FileNotFoundError for a missing file and ValueError, naming the file, for a file meshio
    cannot read, one without tetrahedra (listing the cell types it has) or an invalid mesh.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such mesh file: {path}")
    if path.is_dir():
        raise IsADirectoryError(f"expected a mesh file, got a directory: {path}")

    data = _meshio_read(path)

    # gather the tetrahedra of every cell block
    blocks = [block.data[:, :4] for block in data.cells if block.type in ("tetra", "tetra10") and len(block.data)]
    if not blocks:
        types = sorted({block.type for block in data.cells})
        has = ", ".join(types) if types else "no cells"
        raise ValueError(f"no tetrahedra in {path}: it has {has}")
    tets = np.concatenate(blocks).astype(np.int64)
    points = np.asarray(data.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must be 3-D, got shape {points.shape}")
    if tets.min() < 0 or tets.max() >= len(points):
        raise ValueError(f"{path}: a tet refers to a point index outside 0..{len(points) - 1}")

    # orientation: all negative -> reorient, mixed -> refuse
    volumes = _signed_volumes(points, tets)
    negative, positive = volumes < 0, volumes > 0
    if negative.any() and positive.any():
        inverted = negative if negative.sum() <= positive.sum() else positive
        first = int(np.flatnonzero(inverted)[0])
        raise ValueError(
            f"{path}: mixed tet orientations: tet {first} (points {tets[first].tolist()}) is inverted "
            f"with respect to {max(negative.sum(), positive.sum())} of {len(tets)} tets"
        )
    if negative.any():
        tets = tets[:, [0, 1, 3, 2]]

    # drop points used by no tet
    used = np.unique(tets)
    if len(used) < len(points):
        remap = np.full(len(points), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        points, tets = points[used], remap[tets]

    mesh = viscera.TetMesh(np.ascontiguousarray(points), np.ascontiguousarray(tets, dtype=np.int32))
    try:
        mesh.validate()
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error
    return mesh


def _format_for(path: Path) -> str:
    """The meshio format name for writing to path, from its extension."""
    suffix = path.suffix.lower()
    if suffix not in WRITE_FORMATS:
        known = ", ".join(WRITE_FORMATS)
        raise ValueError(f"cannot write {path}: unknown extension {suffix or '(none)'!r}; use one of {known}")
    return WRITE_FORMATS[suffix]


def write_mesh(
    path: str | os.PathLike,
    mesh,
    point_data: dict[str, np.ndarray] | None = None,
    cell_data: dict[str, np.ndarray] | None = None,
) -> None:
    """Write a tetrahedral mesh, the format from the extension (.vtu, .msh as Gmsh 2.2 ASCII, .mesh).

    mesh: a ``viscera.TetMesh`` (or anything with ``.vertices`` #V by 3 [m] and ``.tets`` #T by 4),
    or a (vertices, tets) pair. point_data: name -> array with #V rows; cell_data: name -> array
    with #T rows. Medit (.mesh) files keep neither, except ``medit:ref``.
    """
    path = Path(path)
    file_format = _format_for(path)
    vertices, tets = _vertices_and_tets(mesh)

    # check the data against the mesh
    point_data = {name: np.asarray(value) for name, value in (point_data or {}).items()}
    cell_data = {name: np.asarray(value) for name, value in (cell_data or {}).items()}
    for name, value in point_data.items():
        if value.ndim == 0 or len(value) != len(vertices):
            raise ValueError(f"point data {name!r} has {value.shape[:1]} rows, expected {len(vertices)} (#V)")
    for name, value in cell_data.items():
        if value.ndim == 0 or len(value) != len(tets):
            raise ValueError(f"cell data {name!r} has {value.shape[:1]} rows, expected {len(tets)} (#T)")
    cells = {name: [value] for name, value in cell_data.items()}
    if file_format == "gmsh22":
        # gmsh wants physical and geometrical tags on every element
        for tag in ("gmsh:physical", "gmsh:geometrical"):
            cells.setdefault(tag, [np.ones(len(tets), dtype=np.int32)])

    # write
    out = meshio.Mesh(vertices, [("tetra", tets)], point_data=point_data, cell_data=cells)
    kwargs = {"binary": False} if file_format == "gmsh22" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshio.write(path, out, file_format=file_format, **kwargs)


class TimeSeriesWriter:
    """Writes a deforming body as one .vtu per frame plus a .pvd collection for ParaView.

    Frames go to ``directory/name_000000.vtu``, ``name_000001.vtu``, ...; ``close()`` (or leaving
    the ``with`` block) writes ``directory/name.pvd``, which lists each frame with its time.

    >>> with TimeSeriesWriter("out") as writer:
    ...     writer.write(0.0, mesh, point_data={"vertex_id": model.vertex_ids})
    """

    def __init__(self, directory: str | os.PathLike, name: str = "frames"):
        if not name or os.sep in name or (os.altsep and os.altsep in name):
            raise ValueError(f"time series name must be a plain file stem, got {name!r}")
        self.directory = Path(directory)
        self.name = name
        self.directory.mkdir(parents=True, exist_ok=True)
        self.frames: list[tuple[float, str]] = []  # (time [s], file name relative to directory)
        self.closed = False

    @property
    def pvd_path(self) -> Path:
        """Path of the .pvd collection written by close()."""
        return self.directory / f"{self.name}.pvd"

    def write(self, time_s: float, mesh, point_data: dict[str, np.ndarray]) -> Path:
        """Write one frame at time time_s [s] and return its path.

        mesh: a ``viscera.TetMesh`` or a (vertices #V by 3 [m], tets #T by 4) pair, the body as it is
        at this time. point_data: name -> array with #V rows; it must hold ``vertex_id``, #V
        integers (uint64 or int64) that identify each vertex across frames. Times must increase.
        """
        if self.closed:
            raise ValueError(f"time series {self.pvd_path} is closed")
        time_s = float(time_s)
        if not np.isfinite(time_s):
            raise ValueError(f"frame time must be finite, got {time_s}")
        if self.frames and time_s <= self.frames[-1][0]:
            raise ValueError(f"frame times must increase: {time_s} s after {self.frames[-1][0]} s")
        vertices, tets = _vertices_and_tets(mesh)

        # the persistent vertex ids
        point_data = dict(point_data or {})
        if "vertex_id" not in point_data:
            raise ValueError("each frame needs a 'vertex_id' point array (the model's vertex_ids)")
        ids = np.asarray(point_data["vertex_id"])
        if ids.shape != (len(vertices),):
            raise ValueError(f"'vertex_id' has shape {ids.shape}, expected ({len(vertices)},) (one per vertex)")
        if not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"'vertex_id' must be integers (uint64 or int64), got {ids.dtype}")
        point_data["vertex_id"] = ids.astype(np.uint64 if np.issubdtype(ids.dtype, np.unsignedinteger) else np.int64)

        # the frame
        file_name = f"{self.name}_{len(self.frames):06d}.vtu"
        write_mesh(self.directory / file_name, (vertices, tets), point_data=point_data)
        self.frames.append((time_s, file_name))
        return self.directory / file_name

    def close(self) -> Path:
        """Write the .pvd collection and return its path; later calls do nothing more."""
        if not self.closed:
            lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
            for time_s, file_name in self.frames:
                lines.append(f'    <DataSet timestep="{time_s!r}" group="" part="0" file={quoteattr(file_name)}/>')
            lines += ["  </Collection>", "</VTKFile>", ""]
            self.pvd_path.write_text("\n".join(lines), encoding="utf-8")
            self.closed = True
        return self.pvd_path

    def __enter__(self) -> TimeSeriesWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_state(writer: TimeSeriesWriter, model, state, point_data: dict[str, np.ndarray] | None = None) -> Path:
    """Write the state of a model as one frame of writer, at state.time [s].

    The frame holds the deformed positions and the model's tets, with point arrays ``vertex_id``
    (model.vertex_ids), ``velocity`` [m/s] and ``displacement`` [m] from the rest positions, plus
    any extra point_data (name -> #V rows).
    """
    positions = np.array(state.positions, dtype=np.float64)
    data = {
        "vertex_id": np.array(model.vertex_ids),
        "velocity": np.array(state.velocities, dtype=np.float64),
        "displacement": positions - np.asarray(model.rest_positions, dtype=np.float64),
    }
    data.update(point_data or {})
    return writer.write(state.time, (positions, np.array(model.tets)), point_data=data)
