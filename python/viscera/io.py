# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading and writing tetrahedral meshes, and time series of deforming bodies for ParaView.

The format is taken from the file's extension:

- ``.vtu``  VTK XML unstructured grid (binary, zlib-compressed), ParaView's own format;
- ``.msh``  Gmsh: MSH 2.2 and 4.1, ASCII or binary, read through meshio; the legacy MSH 1
  (``$NOD`` ... ``$ENDELM``) by a small strict reader of its own; written as MSH 2.2 ASCII.
  A ``.msh`` beginning with ``(`` is read as ANSYS Fluent, through meshio;
- ``.mesh`` Medit (INRIA), ASCII; it stores no named point or cell data beyond ``medit:ref``;
- ``.vtk`` (legacy VTK), ``.meshb`` (Medit binary) and ``.inp`` (Abaqus; every file its
  ``*INCLUDE`` lines name must be a regular file), through meshio, for reading. meshio reads other
  formats too, but its readers of some of them loop for ever on a truncated file: read_mesh refuses
  them by name (convert such a file to .vtu first).

Triangle surfaces (``.obj``, ``.off``, ``.ply``, ``.stl``), the input of ``viscera.mesh_surface``, are
read by ``read_surface``.

Reading keeps only the linear tetrahedra (``tetra``; the corner nodes of ``tetra10``) and the
points they use; other volume cells beside them are refused. Tets are returned positively oriented, ``(b - a) . ((c - a) x (d - a)) > 0``,
which is the convention of VTK and Gmsh; a file whose tets are all oppositely oriented is
reoriented, a file with mixed orientations is refused. A file that cannot be read raises one
exception with a one-line message that names the file and says what is wrong with it.

Writing goes to a temporary file beside the destination, renamed over it only once complete, so
that a failed write never destroys an existing file (not even when converting a file onto itself).

A time series is one ``.vtu`` per frame plus a ``.pvd`` collection that ParaView opens as one
animated data set. Every frame carries a persistent ``vertex_id`` point array (the model's
``vertex_ids``), so that a point can be followed across frames when the mesh changes.
"""

from __future__ import annotations

import binascii
import contextlib
import io
import lzma
import math
import mmap
import re
import os
import secrets
import shutil
import struct
import threading
import warnings
import xml.parsers.expat
import zlib
from array import array
from pathlib import Path
from xml.etree.ElementTree import ParseError
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

import viscera
from viscera import surface_readers
from viscera._text import one_line as _one_line

# extension -> meshio format name used for writing
WRITE_FORMATS = {".vtu": "vtu", ".msh": "gmsh22", ".mesh": "medit"}

# extension -> meshio's reader, for the volume formats read_mesh reads besides .msh. meshio reads
# more, but its readers of the others loop for ever on a truncated file (.mdpa, .nas, .dat, found by
# an adversarial review), so they are refused by name
VOLUME_FORMATS = {".vtu": "vtu", ".vtk": "vtk", ".mesh": "medit", ".meshb": "medit", ".inp": "abaqus"}

# volume cells other than tetrahedra (meshio's names, and their higher-order kinds), refused beside tets
OTHER_VOLUME_CELLS = ("hexahedron", "wedge", "pyramid", "voxel", "polyhedron")

# extensions of surface formats, which cannot hold a tetrahedron
SURFACE_EXTENSIONS = (".obj", ".off", ".ply", ".stl")

# tets per chunk when computing orientations (bounds the temporaries to a few MB)
CHUNK = 1 << 16

# Gmsh element type -> (meshio name, nodes per element), as numbered by MSH 1 and 2
GMSH_TYPES = {
    1: ("line", 2), 2: ("triangle", 3), 3: ("quad", 4), 4: ("tetra", 4), 5: ("hexahedron", 8),
    6: ("wedge", 6), 7: ("pyramid", 5), 8: ("line3", 3), 9: ("triangle6", 6), 10: ("quad9", 9),
    11: ("tetra10", 10), 12: ("hexahedron27", 27), 13: ("wedge18", 18), 14: ("pyramid14", 14),
    15: ("vertex", 1), 16: ("quad8", 8), 17: ("hexahedron20", 20), 18: ("wedge15", 15), 19: ("pyramid13", 13),
}

# meshio's format names as people write them
FORMAT_NAMES = {"gmsh": "Gmsh", "vtu": "VTU", "vtk": "VTK", "medit": "Medit", "ansys": "ANSYS", "abaqus": "Abaqus",
                "off": "OFF", "ply": "PLY", "stl": "STL"}

# meshio's ValueErrors, by a phrase of their message -> what they say about the file
VALUE_ERRORS = (
    ("Need mesh format", "a Gmsh format version that cannot be read"),
    ("invalid literal", "a number was expected but something else was found"),
    ("could not convert", "a number was expected but something else was found"),
    ("could not be read to its end", "the file is truncated, or a list of numbers holds something that is not a number"),
    ("need at least one array to concatenate", "it holds no points or no cells (an empty mesh)"),
)


def _shown(path: Path) -> str:
    """The path as a message shows it: as given, escaped if it holds unprintable characters."""
    text = str(path)
    return text if text.isprintable() else repr(text)[1:-1]


def _signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """#T signed volumes [m^3] of tets (#T by 4 indices) into points (#V by 3) [m]."""
    a = points[tets[:, 0]]
    ab, ac, ad = (points[tets[:, k]] - a for k in (1, 2, 3))
    return np.einsum("ij,ij->i", ab, np.cross(ac, ad)) / 6.0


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


# reading


def _check_file(path: Path) -> None:
    """Raise the error a user should see if path is not a readable, non-empty regular file."""
    if not path.exists():
        if path.is_symlink():  # (exists() follows the link)
            raise FileNotFoundError(f"{_shown(path)}: a symbolic link that leads to no file (to a missing one, or in a loop)")
        raise FileNotFoundError(f"{_shown(path)}: no such file")
    if path.is_dir():
        raise IsADirectoryError(f"{_shown(path)}: a directory, not a mesh file")
    if not path.is_file():
        raise ValueError(f"{_shown(path)}: not a regular file")
    try:
        with open(path, "rb") as f:
            empty = not f.read(1)
    except PermissionError:
        raise PermissionError(f"{_shown(path)}: permission denied (the file cannot be read)") from None
    if empty:
        raise ValueError(f"{_shown(path)}: the file is empty")


def _first_line(path: Path) -> bytes:
    """The first non-blank line of a file, stripped (at most 1 KB of it); b'' if there is none."""
    with open(path, "rb") as f:
        for line in iter(lambda: f.readline(1024), b""):
            if line.strip():
                return line.strip()
    return b""


def _format_of(path: Path) -> str:
    """The reader for path: 'msh1' (our own) or a meshio format name, from extension and content."""
    shown = _shown(path)
    extension = path.suffix.lower()
    if extension in SURFACE_EXTENSIONS:
        raise ValueError(
            f"{shown}: {extension} is a surface format: the file holds a surface, not a volume mesh; "
            f"read_mesh wants a tetrahedral mesh (.vtu, .msh, .mesh); read_surface reads surfaces"
        )

    # gmsh: the legacy format 1 begins with $NOD, formats 2 and 4 with $MeshFormat; ANSYS with "("
    if extension == ".msh":
        first = _first_line(path)
        if first == b"$NOD":
            return "msh1"
        if first in (b"$MeshFormat", b"$Comments"):
            return "gmsh"
        if first.startswith(b"("):
            return "ansys"
        begins = f"begins with {_one_line(first[:40].decode('utf-8', 'backslashreplace'))!r}" if first else "is blank"
        raise ValueError(f"{shown}: not a Gmsh file: it {begins}, not $MeshFormat (or $NOD, the legacy format 1)")

    # the others from the extension
    if extension in VOLUME_FORMATS:
        return VOLUME_FORMATS[extension]
    known = extension in meshio.extension_to_filetypes or "".join(path.suffixes[-2:]).lower() in meshio.extension_to_filetypes
    raise ValueError(
        f"{shown}: {'a format read_mesh does not read' if known else 'unknown extension'} {path.suffix or '(none)'!r}; "
        f"read_mesh reads {', '.join(['.msh (Gmsh 1, 2.2, 4.1)', *VOLUME_FORMATS])}"
        + (" (convert it to .vtu, e.g. with meshio)" if known else "")
    )


class _Lines:
    """The non-blank lines of a text file as lists of tokens, counting lines for error messages."""

    def __init__(self, path: Path, f, text_only: bool = True):
        self.shown, self.f = _shown(path), f
        self.number, self.offset = 0, 0  # line number, byte offset of the next line
        # (False: bytes that are not ASCII pass, as in the names and comments of a Gmsh file)
        self.errors = "strict" if text_only else "replace"

    def fail(self, what: str):
        """Raise ValueError naming the file, the current line and what is wrong."""
        raise ValueError(f"{self.shown}: line {self.number}: {what}")

    def next(self, inside: str) -> list[str]:
        """The tokens of the next non-blank line; failing at the end of the file, inside the section named."""
        tokens = self.next_or_none()
        if tokens is None:
            self.fail(f"the file ends inside {inside}: it is truncated")
        return tokens

    def next_or_none(self) -> list[str] | None:
        """The tokens of the next non-blank line, or None at the end of the file."""
        for line in self.f:
            self.number += 1
            try:
                tokens = line.decode("ascii", self.errors).split()
            except UnicodeDecodeError as error:
                self.fail(f"binary data where text was expected at byte {self.offset + error.start}")
            self.offset += len(line)
            if tokens:
                return tokens
        return None

    def integers(self, tokens: list[str], what: str) -> list[int]:
        """tokens as integers, failing with what they should be."""
        try:
            return list(map(int, tokens))
        except ValueError:
            self.fail(f"{what} must be integers, got {_one_line(' '.join(tokens), 60)!r}")

    def count(self, inside: str, what: str) -> int:
        """The one non-negative integer of the next line, the number of what."""
        tokens = self.next(inside)
        if len(tokens) != 1 or not tokens[0].isdigit():
            self.fail(f"expected the number of {what}, got {_one_line(' '.join(tokens), 60)!r}")
        return int(tokens[0])

    def keyword(self, keyword: str, inside: str, after: str = "") -> None:
        """The next line must be keyword alone."""
        tokens = self.next(inside)
        if tokens != [keyword]:
            self.fail(f"expected {keyword}{after}, got {_one_line(' '.join(tokens), 60)!r}")


def _read_msh1(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Points (#V by 3 [m]), tets (#T by 4 int32, into points) and element types of a Gmsh MSH 1 file.

    The format: ``$NOD``, the number of nodes, one ``label x y z`` line per node, ``$ENDNOD``;
    ``$ELM``, the number of elements, one ``number type reg-phys reg-elem n label_1 ... label_n``
    line per element, ``$ENDELM``, nothing after. Labels are arbitrary integers. Tets are types 4
    (4 nodes) and 11 (10 nodes, of which the first 4 are the corners). Every deviation is a
    ValueError naming the file and the line.
    """
    with open(path, "rb") as f:
        lines = _Lines(path, f)
        lines.keyword("$NOD", "the header")

        # nodes: label -> index, and the line that defined it
        n_nodes = lines.count("the $NOD section", "nodes")
        index, defined, coordinates = {}, {}, array("d")
        for k in range(n_nodes):
            tokens = lines.next("the $NOD section")
            if tokens == ["$ENDNOD"]:
                lines.fail(f"$ENDNOD after {k} nodes, but the section says it has {n_nodes}")
            if len(tokens) != 4:
                lines.fail(f"a node is 'label x y z', got {len(tokens)} fields")
            label = lines.integers(tokens[:1], "a node label")[0]
            if label in index:
                lines.fail(f"node {label} is defined twice (first at line {defined[label]})")
            try:
                xyz = list(map(float, tokens[1:]))
            except ValueError:
                lines.fail(f"coordinates must be numbers, got {_one_line(' '.join(tokens[1:]), 60)!r}")
            if not all(map(math.isfinite, xyz)):
                lines.fail(f"node {label} has a non-finite coordinate {tuple(xyz)}")
            index[label], defined[label] = k, lines.number
            coordinates.extend(xyz)
        lines.keyword("$ENDNOD", "the $NOD section", f" after {n_nodes} nodes (the count disagrees with the data)")

        # elements: keep the corners of the tets
        lines.keyword("$ELM", "the file, before $ELM")
        n_elements = lines.count("the $ELM section", "elements")
        corners, types = array("i"), set()
        for k in range(n_elements):
            tokens = lines.next("the $ELM section")
            if tokens == ["$ENDELM"]:
                lines.fail(f"$ENDELM after {k} elements, but the section says it has {n_elements}")
            if len(tokens) < 5:
                lines.fail(f"an element is 'number type reg-phys reg-elem n node...', got {len(tokens)} fields")
            values = lines.integers(tokens, "element fields")
            element, kind, n = values[0], values[1], values[4]
            if kind not in GMSH_TYPES:
                lines.fail(f"element {element} has unknown type {kind}")
            name, nodes = GMSH_TYPES[kind]
            if n != nodes:
                lines.fail(f"element {element} of type {kind} ({name}) has {nodes} nodes, the line says {n}")
            if len(values) != 5 + n:
                lines.fail(f"element {element} says it has {n} nodes but lists {len(values) - 5}")
            try:
                nodes = [index[label] for label in values[5:]]
            except KeyError as error:
                lines.fail(f"element {element} refers to node {error.args[0]}, which $NOD does not define")
            types.add(name)
            if name in ("tetra", "tetra10"):
                corners.extend(nodes[:4])
        lines.keyword("$ENDELM", "the $ELM section", f" after {n_elements} elements (the count disagrees with the data)")

        # nothing may follow
        for line in f:
            lines.number += 1
            if line.strip():
                lines.fail("unexpected content after $ENDELM")
    points = np.frombuffer(coordinates, dtype=np.float64).reshape(-1, 3)
    return points, np.frombuffer(corners, dtype=np.int32).reshape(-1, 4), sorted(types)


def _check_node_tags(path: Path) -> None:
    """Refuse a Gmsh 2 or 4 file whose node tags, or (binary) declared counts of nodes and elements,
    would make meshio fill gigabytes.

    meshio maps node tags to indices through an array as long as the largest tag, so one corrupt
    tag in a small file would cost 8 bytes per unit of it: the tags are read first, as meshio
    reads them, and may reach 64 times the number of nodes (at least 2^24). A file whose tags
    cannot be read passes, for meshio to say what is wrong with it.
    """
    n = largest = 0
    try:
        with open(path, "rb") as f:
            version = None
            for line in f:
                if line.strip() == b"$MeshFormat":
                    version, mode, size = f.readline().split()[:3]
                    binary, size = mode == b"1", int(size)
                elif line.strip() == b"$Nodes" and version:
                    n, largest, tags = _node_tags(f, version, binary, size)
                    if largest > max(64 * n, 1 << 24):
                        break  # (refused below, for its tags)
                elif line.strip() == b"$Elements" and version and binary:
                    start = f.tell()
                    _check_element_count(f, version, size)
                    f.seek(start)
                    if version.startswith(b"2"):
                        _check_binary_references(f, n)
                    elif version.startswith(b"4.1"):
                        _check_binary_references_41(f, size, tags)
                    break
    except _Corrupt as error:
        raise ValueError(f"{_shown(path)}: {error}; the file is probably corrupt or truncated") from None
    except Exception:  # a malformed file
        pass
    if largest > max(64 * n, 1 << 24):
        raise ValueError(
            f"{_shown(path)}: node tags reach {largest} for {n} nodes: reading it would take "
            f"{largest * 8 / 2**30:.3g} GiB for meshio's map of tags; the file is probably corrupt"
        )


def _check_gmsh_ascii(path: Path) -> None:
    """Refuses an ASCII MSH 2.2 or 4.1 file that meshio would misread in silence (an adversarial
    review): an element referring to a node that is not defined (tag 0 or a negative one took the
    last node, a huge one wrapped around), a node tag defined twice (the last won) or not positive,
    an element line longer or shorter than its type and tags say (meshio took its last numbers), a
    fractional number where an integer belongs (truncated), a section with fewer or more lines than
    its count, or one that is not closed. Binary files and MSH 4.0 are left to meshio; so are the
    sections that hold no nodes or elements."""
    with open(path, "rb") as f:
        lines = _Lines(path, f, text_only=False)  # (UTF-8 names of physical groups, comments)
        version, tags = None, set()
        while (tokens := lines.next_or_none()) is not None:
            if not tokens[0].startswith("$") or tokens[0].startswith("$End"):
                lines.fail(f"expected a section ($Name), got {_one_line(' '.join(tokens), 60)!r}")
            name = tokens[0][1:]
            if name == "MeshFormat":
                fields = lines.next("$MeshFormat")
                if len(fields) < 2 or fields[1] != "0" or not fields[0].startswith(("2.2", "4.1")):
                    return  # (binary, another version, or malformed: meshio says what is wrong)
                version = fields[0]
            elif name == "Nodes" and version is not None:
                (_nodes_22 if version.startswith("2") else _nodes_41)(lines, tags)
            elif name == "Elements" and version is not None:
                (_elements_22 if version.startswith("2") else _elements_41)(lines, tags)
            else:  # a section of no concern here, up to its end
                while lines.next(f"${name}") != [f"$End{name}"]:
                    pass
                continue
            lines.keyword(f"$End{name}", f"${name}", f" after the lines its count declares")


def _gmsh_nodes() -> dict[int, tuple[str, int]]:
    """Gmsh element type -> (name, nodes), for every type meshio reads (GMSH_TYPES where it has no table)."""
    try:
        from meshio._common import num_nodes_per_cell
        from meshio.gmsh.common import _gmsh_to_meshio_type
        return {t: (name, num_nodes_per_cell[name]) for t, name in _gmsh_to_meshio_type.items() if name in num_nodes_per_cell}
    except (ImportError, AttributeError, KeyError):  # pragma: no cover (another meshio)
        return dict(GMSH_TYPES)


_GMSH_NODES = _gmsh_nodes()


def _gmsh_line(lines: "_Lines", section: str, done: int, count: int, what: str) -> list[str]:
    """The next line of a section that declares count entries, done of them read."""
    tokens = lines.next(f"${section}")
    if tokens[0].startswith("$"):
        lines.fail(f"${section} ends after {done} of the {count} {what} its count declares")
    return tokens


def _gmsh_tag(lines: "_Lines", token: str, what: str) -> int:
    if not token.isdigit() or int(token) == 0:
        lines.fail(f"{what} must be a positive integer, got {_one_line(token, 30)!r}")
    return int(token)


def _add_node(lines: "_Lines", token: str, tags: set, first: int = 1, last: float = math.inf) -> None:
    """A node tag, new and within [first, last], to tags."""
    tag = _gmsh_tag(lines, token, "a node tag")
    if tag in tags:
        lines.fail(f"node {tag} is defined twice")
    if not first <= tag <= last:
        lines.fail(f"node tag {tag} outside the range [{first}, {last}] the $Nodes header declares")
    tags.add(tag)


def _header_41(lines: "_Lines", section: str, what: str) -> list[int]:
    """The 4 numbers of an MSH 4.1 section's first line: blocks, entries, smallest and largest tag."""
    header = lines.integers(lines.next(f"${section}"), f"the ${section} header (blocks, {what}, smallest and largest tag)")
    if len(header) != 4:
        lines.fail(f"the ${section} header is 'blocks {what} smallest_tag largest_tag'")
    return header


def _nodes_22(lines: "_Lines", tags: set) -> None:
    count = lines.count("$Nodes", "nodes")
    for done in range(count):
        tokens = _gmsh_line(lines, "Nodes", done, count, "nodes")
        if len(tokens) != 4:
            lines.fail(f"a node is 'tag x y z', got {_one_line(' '.join(tokens), 60)!r}")
        _add_node(lines, tokens[0], tags)


def _elements_22(lines: "_Lines", tags: set) -> None:
    count = lines.count("$Elements", "elements")
    for done in range(count):
        tokens = _gmsh_line(lines, "Elements", done, count, "elements")
        numbers = lines.integers(tokens, "an element's numbers")  # (refuses 1.5)
        if len(numbers) < 3 or numbers[2] < 0:
            lines.fail(f"an element is 'tag type ntags tags... nodes...', got {_one_line(' '.join(tokens), 60)!r}")
        if numbers[1] not in _GMSH_NODES:
            continue  # (a type meshio does not know: it says so, and no tet is made of it)
        kind, nodes = _GMSH_NODES[numbers[1]]
        if len(numbers) != 3 + numbers[2] + nodes:
            lines.fail(f"element {numbers[0]} ({kind}, {numbers[2]} tags) has {len(numbers)} numbers, "
                       f"not {3 + numbers[2] + nodes}")
        _check_refs(lines, numbers[0], numbers[len(numbers) - nodes:], tags)


def _check_refs(lines: "_Lines", element: int, nodes: list[int], tags: set) -> None:
    for node in nodes:
        if node not in tags:
            lines.fail(f"element {element} refers to node {node}, which the $Nodes before it do not define")


def _blocks_41(lines: "_Lines", section: str, what: str, fields: str):
    """(the section's header, a block's header) for each block of an MSH 4.1 section, whose block
    headers are 4 integers (fields) ending in the block's count; then the counts must add up to the
    header's."""
    header = _header_41(lines, section, what)
    total = 0
    for _ in range(header[0]):
        block = lines.integers(lines.next(f"${section}"), f"a block's header ({fields})")
        if len(block) != 4 or block[3] < 0:
            lines.fail(f"a block's header in ${section} is '{fields}'")
        yield header, block
        total += block[3]
    if total != header[1]:
        lines.fail(f"the ${section} header declares {header[1]} {what}, its blocks hold {total}")


def _nodes_41(lines: "_Lines", tags: set) -> None:
    for header, block in _blocks_41(lines, "Nodes", "nodes", "dim entity parametric nodes"):
        if block[2] not in (0, 1):
            lines.fail("a node block's header is 'dim entity parametric nodes', parametric 0 or 1")
        count = block[3]
        for done in range(count):
            tokens = _gmsh_line(lines, "Nodes", done, count, "nodes of its block")
            if len(tokens) != 1:
                lines.fail(f"expected one node tag, got {_one_line(' '.join(tokens), 60)!r}")
            _add_node(lines, tokens[0], tags, header[2], header[3])
        width = 3 + (block[0] if block[2] else 0)
        for done in range(count):
            if len(_gmsh_line(lines, "Nodes", done, count, "coordinates of its block")) != width:
                lines.fail(f"a node's coordinates are {width} numbers in this block")


def _elements_41(lines: "_Lines", tags: set) -> None:
    for _, block in _blocks_41(lines, "Elements", "elements", "dim entity type elements"):
        kind, nodes = _GMSH_NODES.get(block[2], (None, None))  # (a type meshio does not know: read past)
        for done in range(block[3]):
            numbers = lines.integers(_gmsh_line(lines, "Elements", done, block[3], "elements of its block"),
                                     "an element's numbers")
            if nodes is None:
                continue
            if len(numbers) != 1 + nodes:
                lines.fail(f"a {kind} is its tag and {nodes} node tags, got {len(numbers)} numbers")
            _check_refs(lines, numbers[0], numbers[1:], tags)


def _check_vtk_cell_count(path: Path, read: int) -> None:
    """A legacy VTK file's CELLS and CELL_TYPES lines must declare as many cells (in format 5, CELLS
    counts the offsets: one more), and meshio must have read them all: with a CELL_TYPES count
    below the CELLS count it read that many cells in silence (an adversarial review)."""
    cells = types = None
    with open(path, "rb") as f:
        version = f.readline()
        for line in f:
            if line.startswith(b"CELLS "):
                cells = line.split()[1:2]
            elif line.startswith(b"CELL_TYPES "):
                types = line.split()[1:2]
                break
    if not (cells and types and cells[0].isdigit() and types[0].isdigit()):
        return  # (meshio read it without: nothing to compare)
    n_cells, n_types = int(cells[0]) - (b"Version 5" in version), int(types[0])
    if n_cells != n_types or read != n_types:
        raise ValueError(f"{_shown(path)}: its CELLS line declares {n_cells} cells, its CELL_TYPES line {n_types}, and "
                         f"{read} were read: the counts disagree with the data")


def _check_includes(path: Path, seen: tuple[Path, ...] = ()) -> None:
    """The files an Abaqus file's *INCLUDE lines name, and theirs, must be readable regular files that
    include none of the files before them: meshio reads whatever an *INCLUDE names (/dev/zero until
    memory ran out, /dev/stdin for ever) and recurses into an include of itself. A file that does not
    exist is left to meshio, which names it. Each name is found as meshio finds it: as given, else
    beside the file that includes it."""
    with open(path, "rb") as f:
        for number, line in enumerate(f, start=1):
            if not line.lstrip().upper().startswith(b"*INCLUDE"):
                continue
            name = Path(line.decode("utf-8", "replace").split("=")[-1].strip())
            included = name if name.exists() else path.parent / name
            if not included.exists():
                continue
            if not included.is_file():
                raise ValueError(f"{_shown(path)}: line {number}: *INCLUDE names {_shown(included)}, which is not a "
                                 f"regular file")
            if included.resolve() in (path.resolve(), *seen):
                raise ValueError(f"{_shown(path)}: line {number}: *INCLUDE names {_shown(included)}, one of the files "
                                 f"that include it (a loop)")
            _check_file(included)
            _check_includes(included, (*seen, path.resolve()))


def _check_element_count(f, version: bytes, size: int) -> None:
    """Raises _Corrupt when a binary $Elements section whose first line f is at declares more
    elements than the rest of the file can hold (each takes at least a tag and a node: 2 numbers)."""
    left = os.fstat(f.fileno()).st_size - f.tell()
    if version.startswith(b"2"):
        declared, least = int(f.readline()), 16  # a header of 3 int32 per group, then a tag and a node
    else:
        unsigned = np.dtype("L") if version.startswith(b"4.0") else np.dtype(f"u{size}")
        header = np.frombuffer(f.read(2 * unsigned.itemsize), unsigned)
        if len(header) < 2:
            return
        declared, least = int(header[1]), 2 * unsigned.itemsize
    if declared * least > left:
        raise _Corrupt(f"$Elements declares {declared} elements of at least {least} bytes, but only {left} bytes follow")


def _check_binary_references(f, n: int) -> None:
    """Raises _Corrupt (with its own message) when an element of a binary MSH 2.2 $Elements section,
    whose count line f is at, refers to a node outside 1..n (meshio requires the binary node tags to
    be 1..n): meshio took node 0 for the last one. Groups of elements: a header (type, count, number
    of tags), then each element's tag, tags and nodes, all int32."""
    declared, done = int(f.readline()), 0
    while done < declared:
        header = np.frombuffer(f.read(12), "<i4")
        if len(header) < 3 or header[0] not in _GMSH_NODES or header[1] <= 0 or header[2] < 0:
            return  # (malformed, or a type meshio does not know: it says what is wrong)
        nodes = _GMSH_NODES[int(header[0])][1]
        width = 1 + int(header[2]) + nodes
        data = np.frombuffer(f.read(4 * width * int(header[1])), "<i4")
        if len(data) < width * int(header[1]):
            return
        rows = data.reshape(-1, width)
        refs = rows[:, width - nodes:]
        _refuse_undefined(rows[:, 0], refs, (refs >= 1) & (refs <= n), f"but the nodes are 1..{n}")
        done += int(header[1])


def _check_binary_references_41(f, size: int, tags: np.ndarray) -> None:
    """Raises _Corrupt when an element of a binary MSH 4.1 $Elements section, whose first line f is at,
    refers to a node that no node block defines: meshio took node 0 for the last one. Blocks of
    elements: a header (dimension, entity, type: int32; count: size_t), then each element's tag and
    nodes (size_t)."""
    unsigned = np.dtype(f"<u{size}")
    header = np.frombuffer(f.read(4 * size), unsigned)
    if len(header) < 4:
        return
    for _ in range(int(header[0])):
        block = f.read(12 + size)
        if len(block) < 12 + size:
            return
        kind, count = int(np.frombuffer(block, "<i4", 3)[2]), int(np.frombuffer(block, unsigned, 1, 12)[0])
        if kind not in _GMSH_NODES:
            return  # (meshio says what it does not know)
        width = 1 + _GMSH_NODES[kind][1]
        data = np.frombuffer(f.read(size * width * count), unsigned)
        if len(data) < width * count:
            return
        rows = data.reshape(-1, width)
        _refuse_undefined(rows[:, 0], rows[:, 1:], np.isin(rows[:, 1:], tags), "which no node block defines")


def _refuse_undefined(elements: np.ndarray, nodes: np.ndarray, defined: np.ndarray, which: str) -> None:
    """Raises _Corrupt naming the first element (tags `elements`, node tags `nodes` a row each)
    whose nodes are not all `defined` (a mask like nodes), and that node, which `which`."""
    bad = np.flatnonzero(~defined.all(axis=1))
    if len(bad):
        row = bad[0]
        raise _Corrupt(f"element {int(elements[row])} refers to node {int(nodes[row][~defined[row]][0])}, {which}")


class _Corrupt(Exception):
    """A binary count that the rest of the file cannot hold, or a reference to no node."""


def _node_tags(f, version: bytes, binary: bool, size: int) -> tuple[int, int, np.ndarray | None]:
    """(number, largest, the tags themselves in a binary 4.1 file, else None) of the node tags of the
    $Nodes section whose first line f is at.
    Raises _Corrupt for a binary block that declares more than the rest of the file holds (meshio
    would allocate for the count it declares)."""
    end = os.fstat(f.fileno()).st_size

    def read(dtype, n: int) -> np.ndarray:
        """n binary numbers of dtype (fewer at the end of the file)."""
        dtype = np.dtype(dtype)
        left = end - f.tell()
        if n * dtype.itemsize > left:
            raise _Corrupt(f"a $Nodes block declares {n} numbers of {dtype.itemsize} bytes, but only {left} bytes follow")
        data = f.read(n * dtype.itemsize)
        return np.frombuffer(data, dtype, len(data) // dtype.itemsize)

    def first_numbers(n: int) -> list[float]:
        """The first number of each of the next n lines."""
        return [float(f.readline().split(None, 1)[0]) for _ in range(n)]

    # MSH 2: a count, then "tag x y z" lines (binary: meshio insists on the tags 1..n)
    if version.startswith(b"2"):
        n = int(f.readline())
        if binary and n * 28 > end - f.tell():
            raise _Corrupt(f"$Nodes declares {n} nodes of 28 bytes, but only {end - f.tell()} bytes follow")
        return n, (n if binary else int(np.max(first_numbers(n), initial=0))), None

    # MSH 4: blocks of nodes; 4.0 has a "tag x y z" per node, 4.1 all the block's tags, then its coordinates
    legacy = version.startswith(b"4.0")
    unsigned = np.dtype("L") if legacy else np.dtype(f"u{size}")
    if binary:
        header = read(unsigned, 2 if legacy else 4)
        blocks, declared = int(header[0]), int(header[1])
        # every node takes its coordinates (3 doubles) and, in 4.1, its tag
        per_node = 24 + (4 if legacy else size)
        if declared * per_node > end - f.tell():
            raise _Corrupt(f"$Nodes declares {declared} nodes of {per_node} bytes, but only {end - f.tell()} bytes follow")
    else:
        blocks = int(f.readline().split()[0])
    n, largest, every = 0, 0, []
    for _ in range(blocks):
        if binary:
            read(np.int32, 3)
            count = int(read(unsigned, 1)[0])
            tags = read([("tag", np.int32), ("x", np.float64, 3)], count)["tag"] if legacy else read(unsigned, count)
            if not legacy:
                f.seek(24 * count, os.SEEK_CUR)
                every.append(tags)
        else:
            count = int(f.readline().split()[3])
            tags = first_numbers(count)
            if not legacy:
                first_numbers(count)
        n, largest = n + count, max(largest, int(np.max(tags, initial=0)))
    return n, largest, (np.concatenate(every) if every else np.zeros(0, unsigned)) if binary and not legacy else None


def _byte_offset(path: Path, error: UnicodeDecodeError) -> str:
    """' at byte N' where the undecodable bytes of error lie in the file, '' if unknown."""
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        found = data.find(bytes(error.object))
    return f" at byte {found + error.start}" if found >= 0 else ""


def _xml_problem(path: Path) -> str | None:
    """Where and how the file is not well-formed XML, None if it is well-formed."""
    parser = xml.parsers.expat.ParserCreate()
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except xml.parsers.expat.ExpatError as error:
        return f"not well-formed XML at line {error.lineno}, column {error.offset + 1} ({xml.parsers.expat.ErrorString(error.code)})"
    return None


def _reason(path: Path, file_format: str, error: Exception) -> str:
    """What a meshio reader's exception says about the file, as a sentence, its words in brackets."""
    detail = _one_line(f"{type(error).__name__}: {error}".strip(" :"))
    if isinstance(error, UnicodeDecodeError):
        return f"binary data where text was expected{_byte_offset(path, error)}"
    if isinstance(error, meshio.ReadError):  # raised, not printed, when meshio reads a stream
        words = _one_line(error).rstrip(".")
        return f"not a valid {FORMAT_NAMES.get(file_format, file_format)} file" + (f": {words}" if words else "")
    if isinstance(error, ParseError):
        return _xml_problem(path) or f"not well-formed XML ({detail})"
    if isinstance(error, (zlib.error, lzma.LZMAError, binascii.Error)):
        return f"its compressed or base64-encoded data is corrupt ({detail})"
    if isinstance(error, (MemoryError, OverflowError)):
        return f"a count in the file asks for more memory than there is: the file is probably corrupt ({detail})"
    if isinstance(error, ValueError):
        for phrase, meaning in VALUE_ERRORS:
            if phrase in str(error):
                return f"{meaning} ({detail})"
    if isinstance(error, (ValueError, IndexError, EOFError, struct.error)):
        return f"the file is truncated or its counts disagree with its data ({detail})"
    if isinstance(error, KeyError) and file_format == "abaqus" and isinstance(error.args[0], (int, np.integer)):
        # (its reader maps node ids to points: an id it lacks, or one given twice, which it drops)
        return f"an element refers to node {int(error.args[0])}, which no *NODE defines once ({detail})"
    if isinstance(error, KeyError):
        return f"it names a type, keyword or section the reader does not know ({detail})"
    return f"the {FORMAT_NAMES.get(file_format, file_format)} reader cannot make sense of it ({detail})"


class _Misread(ValueError):
    """What meshio would have misread in silence, found by the checks below: its message is the
    reason, as a sentence."""


# meshio's VTU reader misreads in silence (an adversarial review): an ASCII integer past its type's
# range wraps (260 as UInt8 is 4), offsets that disagree with the cell types shift the cells (a tet
# made of another's nodes), and a cell of a type it does not know is dropped. read_mesh checks the
# raw arrays it reads, through two of its functions wrapped at import; they check only inside
# read_mesh (a flag of the thread), so that other code's meshio.read is as meshio makes it. A meshio
# without these functions is read as it is (tests/python/test_io.py would then fail).
_STRICT = threading.local()


def _strict_vtu() -> None:
    try:
        from meshio._common import num_nodes_per_cell
        from meshio._vtk_common import vtk_to_meshio_type
        from meshio.vtu import _vtu
        read_data, organize = _vtu.VtuReader.read_data, _vtu._organize_cells
    except (ImportError, AttributeError):  # pragma: no cover (another meshio)
        return

    def checked_read_data(self, c):
        if getattr(_STRICT, "on", False) and c.attrib.get("format", "ascii") == "ascii" and not (c.text or "").strip():
            # (meshio's reader failed on it with "'NoneType' object has no attribute 'strip'")
            raise _Misread(f"a DataArray{' ' + repr(c.attrib['Name']) if 'Name' in c.attrib else ''} is empty: it holds no points or no cells "
                           f"(an empty mesh)")
        data = read_data(self, c)
        if getattr(_STRICT, "on", False) and c.attrib.get("format", "ascii") == "ascii" and data.dtype.kind in "iu" \
                and c.text and c.text.strip():
            exact = np.array(c.text.split(), dtype=np.float64)
            wrong = np.flatnonzero(data.astype(np.float64) != exact) if len(exact) == len(data) else [0]
            if len(wrong):
                value = c.text.split()[int(wrong[0])]
                raise _Misread(f"DataArray {c.attrib.get('Name', '?')!r} holds {value!r}, which its type "
                               f"{c.attrib.get('type')} cannot hold")
        return data

    def checked_organize(point_offsets, cells, cell_data_raw):
        if getattr(_STRICT, "on", False):
            if len(cells) > 1:  # (meshio kept the last piece's tets, or joined corners of two pieces)
                raise _Misread(f"it has {len(cells)} pieces, and read_mesh reads a .vtu of one (merge them first, "
                               f"e.g. with ParaView's Merge Blocks)")
            for piece, arrays in enumerate(cells):
                if not {"connectivity", "offsets", "types"} <= set(arrays):
                    continue  # (meshio says what is missing)
                connectivity, offsets, types = (np.asarray(arrays[k]).ravel() for k in ("connectivity", "offsets", "types"))
                unknown = [int(t) for t in np.unique(types) if int(t) not in vtk_to_meshio_type]
                if unknown:
                    raise _Misread(f"piece {piece}: cell type {unknown[0]} is not a VTK cell type")
                sizes = np.diff(np.concatenate([[0], offsets.astype(np.int64)]))
                if len(offsets) and (sizes.min() <= 0 or offsets[-1] != len(connectivity)):
                    raise _Misread(f"piece {piece}: its offsets do not rise from 0 to the {len(connectivity)} entries of "
                                   f"its connectivity")
                expected = np.array([num_nodes_per_cell.get(vtk_to_meshio_type[int(t)]) or -1 for t in types])
                wrong = np.flatnonzero((expected > 0) & (sizes != expected))
                if len(wrong):
                    k = int(wrong[0])
                    raise _Misread(f"piece {piece}: cell {k} ({vtk_to_meshio_type[int(types[k])]}) has {int(sizes[k])} "
                                   f"nodes by its offsets, not {int(expected[k])}")
        return organize(point_offsets, cells, cell_data_raw)

    _vtu.VtuReader.read_data = checked_read_data
    _vtu._organize_cells = checked_organize


_strict_vtu()


class _CheckedNumpy:
    """numpy, as meshio's legacy VTK readers see it inside read_mesh: an ASCII integer array of fewer
    than 64 bits that np.fromfile reads is read as int64 and checked against its type's range, since
    np.fromfile wraps a value past it in silence (4294967300 as a tet's node in int32 is node 4: an
    adversarial review); 64-bit text past the range is clamped, not wrapped (check_mesh names it)."""

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def fromfile(file, dtype=float, count=-1, sep="", **kwargs):
        wanted = np.dtype(dtype)
        if not (getattr(_STRICT, "on", False) and sep and wanted.kind in "iu" and wanted.itemsize < 8):
            return np.fromfile(file, dtype=dtype, count=count, sep=sep, **kwargs)
        wide = np.fromfile(file, dtype=np.int64, count=count, sep=sep, **kwargs)
        limits = np.iinfo(wanted)
        wrong = np.flatnonzero((wide < limits.min) | (wide > limits.max))
        if len(wrong):
            value = int(wide[wrong[0]])
            raise _Misread(f"it holds {value} where an integer of type {wanted.name} is expected (meshio would read "
                           f"{np.array(value).astype(wanted)})")
        return wide.astype(wanted)


def _strict_vtk() -> None:
    try:
        from meshio.vtk import _vtk_42, _vtk_51
    except ImportError:  # pragma: no cover (another meshio)
        return
    for module in (_vtk_42, _vtk_51):
        if getattr(module, "np", None) is np:
            module.np = _CheckedNumpy()


_strict_vtk()


class _EndGuard(io.BufferedReader):
    """A binary file that raises EOFError when read again at its end, where meshio's ANSYS reader
    would loop forever (looking for a closing bracket, a line of data)."""

    ended = False

    def read(self, size: int = -1) -> bytes:
        return self._checked(super().read(size), size)

    def readline(self, size: int = -1) -> bytes:
        return self._checked(super().readline(size), size)

    def _checked(self, data: bytes, size: int) -> bytes:
        if size and not data:
            if self.ended:
                raise EOFError("read again at the end of the file")
            self.ended = True
        return data


_MESHIO_LOCK = threading.Lock()  # one meshio read at a time (see _meshio_read)


def _meshio_read(path: Path, file_format: str) -> meshio.Mesh:
    """meshio.read in one format, quietly; ValueError with one line saying what is wrong.

    meshio prints a ReadError to stdout, its warnings to stderr, then calls sys.exit(1): all is
    caught, and every other exception of its readers is translated by _reason.
    """
    said, warned = io.StringIO(), io.StringIO()
    try:
        # (sys.stdout, sys.stderr and the warnings filters are the process's: two threads swapping them
        # at once left sys.stdout pointing at a dead buffer, and every later print was lost)
        with _MESHIO_LOCK, warnings.catch_warnings(), contextlib.redirect_stdout(said), contextlib.redirect_stderr(warned):
            warnings.simplefilter("ignore")
            if file_format == "ansys":
                with _EndGuard(io.FileIO(path)) as f:
                    return meshio.read(f, file_format=file_format)
            _STRICT.on = True
            try:
                return meshio.read(path, file_format=file_format)
            finally:
                _STRICT.on = False
    except _Misread as error:
        raise ValueError(f"{_shown(path)}: {error}") from None
    except SystemExit:
        # meshio printed its ReadError (stdout) and warnings (stderr, "Warning: ...", wrapped at 80 columns)
        notes = [said.getvalue()] + re.split(r"^(?:Warning|Error):", warned.getvalue(), flags=re.MULTILINE)
        notes = [_one_line(note).rstrip(".") for note in notes if note.strip() and "Couldn't read" not in note]
        name = FORMAT_NAMES.get(file_format, file_format)
        if notes:
            reason = f"not a valid {name} file: {notes[0]}"
        elif file_format == "vtu":  # its reader gives no reason, and turns an XML error into none
            reason = _xml_problem(path) or (
                "well-formed XML, but not a valid VTU unstructured grid "
                "(a missing or unexpected element, or counts that disagree)"
            )
        else:
            reason = f"not a valid {name} file"
    except Exception as error:  # meshio's readers raise a variety of errors on malformed files
        if isinstance(error, OSError) and error.filename:
            # a file it refers to (an Abaqus *INCLUDE, the .node beside a TetGen .ele)
            message = f"cannot read {_one_line(error.filename)}, which it refers to ({error.strerror or error})"
            raise type(error)(f"{_shown(path)}: {message}") from error
        reason = _reason(path, file_format, error)
    raise ValueError(f"{_shown(path)}: {reason}")


def _check_points(path: Path, points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{_shown(path)}: its points are not 3-D (shape {points.shape}); read_mesh wants 3-D coordinates")


def _tets_of(path: Path, data: meshio.Mesh) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Points (#V by 3 float64), tets (#T by 4 int32, the corners of tetra and tetra10) and cell types."""
    points = np.asarray(data.points, dtype=np.float64)
    _check_points(path, points)  # before its length is taken (a reader can give a 0-d array)
    blocks = []
    for block in data.cells:
        nodes = {"tetra": 4, "tetra10": 10}.get(block.type)
        if nodes and (block.data.ndim != 2 or block.data.shape[1] != nodes):
            raise ValueError(
                f"{_shown(path)}: its {block.type} cells have shape {block.data.shape}, not (n, {nodes}): "
                f"the file is truncated or its counts disagree with its data"
            )
        if nodes:
            blocks.append(block.data[:, :4])
    tets = np.empty((sum(len(block) for block in blocks), 4), dtype=np.int32)
    start = 0
    for block in blocks:
        # indices in range before they are narrowed to int32
        if len(block) and (block.min() < 0 or block.max() >= len(points)):
            t = int(np.flatnonzero(((block < 0) | (block >= len(points))).any(axis=1))[0])
            raise ValueError(
                f"{_shown(path)}: tet {start + t} refers to point {block[t].tolist()}, but the file has "
                f"{len(points)} points (indices 0..{len(points) - 1})"
            )
        tets[start : start + len(block)] = block
        start += len(block)
    return points, tets, sorted({block.type for block in data.cells})


def _checked_mesh(path: Path, points: np.ndarray, tets: np.ndarray) -> viscera.TetMesh:
    """The TetMesh of points and tets (int32, changed in place) as read_mesh describes it."""
    shown = _shown(path)
    _check_points(path, points)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        v = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{shown}: point {v} has a non-finite coordinate {tuple(points[v].tolist())}")

    # orientation and degeneracy, a chunk of tets at a time; which points are used
    counts, first = {-1: 0, 1: 0}, {}
    used = np.zeros(len(points), dtype=bool)
    for start in range(0, len(tets), CHUNK):
        chunk = tets[start : start + CHUNK]
        used[chunk] = True
        with np.errstate(over="ignore", invalid="ignore"):
            volumes = _signed_volumes(points, chunk)
        repeats = (chunk[:, [0, 0, 0, 1, 1, 2]] == chunk[:, [1, 2, 3, 2, 3, 3]]).any(axis=1)
        bad = repeats | (volumes == 0) | ~np.isfinite(volumes)
        if bad.any():
            t = int(np.flatnonzero(bad)[0])
            if repeats[t]:
                what = "repeats a point"
            elif volumes[t] == 0:
                what = "has volume 0 m^3: it is degenerate"
            else:
                what = "has a volume too large to compute (its coordinates overflow)"
            raise ValueError(f"{shown}: tet {start + t} (points {chunk[t].tolist()}) {what}")
        for sign in (-1, 1):
            where = np.flatnonzero(np.sign(volumes) == sign)
            counts[sign] += len(where)
            if len(where) and sign not in first:
                first[sign] = start + int(where[0])
    if counts[-1] and counts[1]:
        minority = -1 if counts[-1] <= counts[1] else 1
        t = first[minority]
        raise ValueError(
            f"{shown}: mixed tet orientations: tet {t} (points {tets[t].tolist()}) is inverted "
            f"with respect to {counts[-minority]} of {len(tets)} tets"
        )
    if counts[-1]:
        tets[:, [2, 3]] = tets[:, [3, 2]]

    # drop points used by no tet, renumbering the tets in place
    if not used.all():
        remap = np.cumsum(used, dtype=np.int32) - 1
        for start in range(0, len(tets), CHUNK):
            tets[start : start + CHUNK] = remap[tets[start : start + CHUNK]]
        points = points[used]

    mesh = viscera.TetMesh(np.ascontiguousarray(points), tets)
    try:
        mesh.validate()
    except ValueError as error:
        raise ValueError(f"{shown}: {_one_line(error)}") from error
    return mesh


def _read_cells(path: Path) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, np.ndarray]]:
    """The points, tets (indices and shapes checked), cell types and point arrays of a mesh file, as
    read_mesh reads them before it checks the mesh (``viscera view`` draws them so)."""
    _check_file(path)
    file_format = _format_of(path)
    if file_format == "gmsh":
        _check_node_tags(path)
        _check_gmsh_ascii(path)
    if file_format == "abaqus":
        _check_includes(path)
    if file_format == "msh1":
        return (*_read_msh1(path), {})
    data = _meshio_read(path, file_format)
    if file_format == "vtk":
        _check_vtk_cell_count(path, sum(len(block) for block in data.cells))
    return (*_tets_of(path, data), dict(data.point_data))


def read_mesh(path: str | os.PathLike) -> viscera.TetMesh:
    """Read a tetrahedral mesh: .vtu, .msh (Gmsh 1, 2.2, 4.1), .mesh, .meshb, .vtk or .inp (see the module's list).

    Returns a validated ``viscera.TetMesh``: vertices #V by 3 float64 [m, as stored in the file],
    tets #T by 4 int32, positively oriented.

    - Only tetra cells are kept (of tetra10 cells, their four corners); lower-dimensional cells
      (triangles, lines, vertices) are ignored, and other volume cells (hexahedra, wedges, pyramids)
      beside the tets raise ValueError (the body would lose them). A .vtu holds one piece.
    - Points used by no tet (e.g. the geometry points of a Gmsh file, the midside nodes of
      tetra10) are dropped silently and the tets renumbered; the kept points keep their order.
    - If every tet is negatively oriented (a file written with the opposite convention), all are
      reoriented by swapping their last two vertices. If orientations are mixed, ValueError
      names the first tet (in file order, with the file's point indices) whose orientation
      disagrees with the majority.

    Every failure is one exception with a one-line message naming the file and what is wrong:
    FileNotFoundError (no such file), IsADirectoryError, PermissionError (not readable), and
    ValueError for everything else: an empty file, an unknown extension or a surface format
    (.obj, .off, .ply, .stl), a malformed file (binary data where text was expected, a truncated
    file, counts that disagree with the data, corrupt compressed data, ...; the reader's own
    words in brackets), a file without tetrahedra (listing the cell types it has), a non-finite
    coordinate, an index out of range, a degenerate tet or mixed orientations. The memory it
    needs beyond meshio's own is about that of the arrays it returns.
    """
    path = Path(path)
    points, tets, types, _ = _read_cells(path)
    if not len(tets):
        has = ", ".join(types) if types else "no cells"
        raise ValueError(f"{_shown(path)}: no tetrahedra (it has {has}); read_mesh wants a tetrahedral mesh")
    others = [t for t in types if t.startswith(OTHER_VOLUME_CELLS)]
    if others:  # (the tets alone were read: the body without its hexahedra, in silence)
        raise ValueError(f"{_shown(path)}: it has {', '.join(others)} cells beside its tetrahedra; read_mesh reads "
                         f"tetrahedra only (split the other cells into tets first)")
    return _checked_mesh(path, points, tets)


# surfaces

# extension -> the reader of that surface format (viscera.surface_readers)
SURFACE_READERS = {".obj": surface_readers.read_obj, ".off": surface_readers.read_off,
                   ".ply": surface_readers.read_ply, ".stl": surface_readers.read_stl}


def read_surface(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle surface: .obj, .off, .ply (ASCII or binary) or .stl (ASCII or binary), by strict
    readers of our own (``viscera.surface_readers``).

    Returns (vertices, faces): #V by 3 float64 coordinates [as stored in the file, which are often
    not metres: see ``scale`` of :func:`viscera.mesh_surface`] and #F by 3 int32 vertex indices.
    Vertices that no face uses are kept (the mesher ignores them); an STL's repeated corners are
    merged (exactly equal coordinates), in the order they first appear. Whether the triangles bound a solid is :func:`viscera.check_surface`'s question.

    Every failure is one exception with a one-line message naming the file: FileNotFoundError,
    IsADirectoryError, PermissionError, and ValueError for an empty or malformed file, an unknown
    extension, faces that are not triangles, no faces, an index out of range or a non-finite
    coordinate.
    """
    path = Path(path)
    _check_file(path)
    shown = _shown(path)
    extension = path.suffix.lower()
    if extension not in SURFACE_READERS:
        raise ValueError(f"{shown}: unknown extension {path.suffix or '(none)'!r}; read_surface reads "
                         f"{', '.join(SURFACE_EXTENSIONS)}")
    points, faces = SURFACE_READERS[extension](path, shown)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(points)):
        t = int(np.flatnonzero(((faces < 0) | (faces >= len(points))).any(axis=1))[0])
        raise ValueError(f"{shown}: triangle {t} refers to point {faces[t].tolist()}, but the file has "
                         f"{len(points)} points (indices 0..{len(points) - 1})")
    faces = faces.astype(np.int32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{shown}: its points are not 3-D (shape {points.shape})")
    if not len(faces):
        raise ValueError(f"{shown}: no triangles ({len(points)} points)")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        v = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{shown}: vertex {v} has a non-finite coordinate {tuple(points[v].tolist())}")
    return np.ascontiguousarray(points), np.ascontiguousarray(faces)


# writing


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
    or a (vertices, tets) pair. point_data: name -> array of real numbers with #V rows; cell_data:
    name -> array of real numbers with #T rows. Medit (.mesh) files keep neither, except
    ``medit:ref``.

    The file is written to a temporary file in the destination folder and renamed over path only
    once complete: if writing fails (ValueError for data the format cannot hold, OSError), an
    existing file at path is left as it was. A symbolic link at path is written through.
    """
    path = Path(path)
    file_format = _format_for(path)

    def refuse(what: str):
        raise ValueError(f"cannot write {path}: {what}")

    try:
        vertices, tets = _vertices_and_tets(mesh)
    except ValueError as error:
        refuse(str(error))

    # what read_mesh could not read back (an adversarial review found each written in silence)
    if not len(tets):
        refuse("the mesh has no tets")
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        v = int(np.flatnonzero(~finite)[0])
        refuse(f"vertex {v} has a non-finite coordinate {tuple(vertices[v].tolist())}")

    # check the data against the mesh and the format
    point_data = {name: np.asarray(value) for name, value in (point_data or {}).items()}
    cell_data = {name: np.asarray(value) for name, value in (cell_data or {}).items()}
    for kind, data, rows, n in (("point", point_data, len(vertices), "#V"), ("cell", cell_data, len(tets), "#T")):
        for name, value in list(data.items()):
            # (a Gmsh name is a quoted word; meshio writes a VTU name into an XML attribute unescaped)
            forbidden = (lambda c: c.isspace() or c in '"\'') if file_format == "gmsh22" else (lambda c: c in '"\'<>&')
            if not isinstance(name, str) or not name or not name.isprintable() or any(map(forbidden, name)):
                refuse(f"{kind} data name {name!r}: a name is printable, without quotes"
                       + (" or spaces" if file_format == "gmsh22" else " or <>&"))
            if value.ndim == 0 or len(value) != rows:
                refuse(f"{kind} data {name!r} has {value.shape[:1]} rows, expected {rows} ({n})")
            if value.ndim > 2:
                refuse(f"{kind} data {name!r} has shape {value.shape}: one value or one row of values a "
                       f"{kind} (reshape it to ({rows}, {int(np.prod(value.shape[1:]))}))")
            if not (np.issubdtype(value.dtype, np.number) or value.dtype == bool) or np.iscomplexobj(value):
                refuse(f"{kind} data {name!r} must be real numbers, got {value.dtype}")
            if value.dtype == np.longdouble and np.longdouble != np.float64:
                refuse(f"{kind} data {name!r} is {value.dtype}: the formats hold float64 at most")
            if value.dtype == bool or value.dtype == np.float16:  # (meshio has no such types)
                data[name] = value = value.astype(np.uint8 if value.dtype == bool else np.float32)
            if file_format == "gmsh22" and value.dtype == np.uint64 and len(value) and value.max() > np.iinfo(np.int64).max:
                refuse(f"{kind} data {name!r} holds {int(value.max())}, past the int64 a Gmsh file holds")
    for tag in ("gmsh:physical", "gmsh:geometrical"):
        if tag in cell_data and (cell_data[tag].ndim != 1 or not np.issubdtype(cell_data[tag].dtype, np.integer)):
            refuse(f"cell data {tag!r} must be one integer a tet, got {cell_data[tag].dtype} of shape {cell_data[tag].shape}")
    if file_format == "gmsh22":
        # meshio writes each value of a Gmsh data section with repr(): under numpy 2 "np.float64(0.0)",
        # which no reader reads; Python numbers write as numbers
        for data in (point_data, cell_data):
            for name in [n for n in data if not n.startswith("gmsh:")]:
                data[name] = np.array(data[name].tolist(), dtype=object)
    cells = {name: [value] for name, value in cell_data.items()}
    if file_format == "gmsh22":
        # gmsh wants physical and geometrical tags on every element
        for tag in ("gmsh:physical", "gmsh:geometrical"):
            cells.setdefault(tag, [np.ones(len(tets), dtype=np.int32)])

    # the destination: through a symbolic link, into an existing folder
    target = Path(os.path.realpath(path))
    if not target.parent.is_dir():
        raise FileNotFoundError(f"cannot write {path}: no such directory {target.parent}")  # (a link's, where it points)
    if target.is_dir():
        raise IsADirectoryError(f"cannot write {path}: it is a directory")
    if target.exists() and not target.is_file():
        raise ValueError(f"cannot write {path}: not a regular file")

    # write beside it, then rename (write_file)
    def write(temporary: Path) -> None:
        out = meshio.Mesh(vertices, [("tetra", tets)], point_data=point_data, cell_data=cells)
        kwargs = {"binary": False} if file_format == "gmsh22" else {}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                meshio.write(temporary, out, file_format=file_format, **kwargs)
        except meshio.WriteError as error:
            raise ValueError(f"cannot write {path}: {_one_line(error)}") from error

    write_file(path, write)


def write_file(path: str | os.PathLike, write) -> None:
    """Writes a file (write_mesh's, write_text's, viscera view's pictures): ``write(temporary)`` makes
    a temporary file beside it, renamed over it once complete, so that a failed write (a full disk) keeps the file that was
    there; a device or a pipe (such as /dev/stdout) is given to ``write`` itself, never replaced.
    OSError names the file given, not the temporary one."""
    given = Path(path)
    try:
        if given.exists() and not given.is_file():
            write(given)
            return
    except OSError as error:
        raise OSError(error.errno, error.strerror, str(path)) from error
    target = Path(os.path.realpath(path))  # (through a symbolic link: the link stays)
    # (a short name of its own: one built from the target's name could pass the 255-byte limit)
    temporary = target.with_name(f".viscera-{secrets.token_hex(6)}.tmp{target.suffix}")
    try:
        write(temporary)
        if target.exists():  # (after writing: a read-only file's mode made the write fail)
            shutil.copymode(target, temporary)
        os.replace(temporary, target)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise OSError(error.errno, error.strerror, str(path)) from error
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Writes text to a file through write_file (a failed write keeps the file that was there)."""
    write_file(path, lambda p: Path(p).write_text(text))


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
    ours = {"vertex_id", "velocity", "displacement"}.intersection(point_data or {})
    if ours:  # (a vertex_id given replaced the model's persistent ids, in silence)
        raise ValueError(f"write_state writes point_data {', '.join(sorted(ours))} itself: give your arrays other names")
    positions = np.array(state.positions, dtype=np.float64)
    data = {
        "vertex_id": np.array(model.vertex_ids),
        "velocity": np.array(state.velocities, dtype=np.float64),
        "displacement": positions - np.asarray(model.rest_positions, dtype=np.float64),
    }
    data.update(point_data or {})
    return writer.write(state.time, (positions, np.array(model.tets)), point_data=data)
