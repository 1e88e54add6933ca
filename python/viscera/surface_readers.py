# SPDX-License-Identifier: GPL-3.0-or-later
"""Strict readers of triangle surfaces (.obj, .off, .ply, .stl), behind :func:`viscera.io.read_surface`.

Each returns (points #V by 3 float64, triangles #F by 3 int32 into points) or raises ValueError with
one line that names the file (``shown``) and what is wrong, and where. They are our own, not meshio's:
on malformed files meshio's loop for ever at the end of a truncated OFF or PLY header, allocate for a
count the file does not hold, read an STL facet of four vertices as garbage triangles (normals taken
for vertices), and take or drop data past the counts an OFF or PLY file declares. Here every count is
checked against the data (and, in binary files, against the bytes left before anything is allocated),
every record against its declared shape, and anything left after the last declared record is an
error. What the formats allow that a surface does not need (colours, normals, texture coordinates,
other properties, comments) is read past.
"""

from __future__ import annotations

import os
from array import array
from pathlib import Path

import numpy as np

from viscera._text import one_line as _one_line


# bytes that text does not hold (tab, line feed and carriage return aside)
_BINARY = bytes(range(9)) + bytes(range(14, 32)) + b"\x0b\x0c\x7f"


def _text_lines(path: Path, shown: str, comments: bool = True, continuation: bool = False):
    """(line number, tokens before any '#' when comments) of each non-blank line of a text file, lines
    ending in LF, CRLF or CR. A line is UTF-8 (a leading byte-order mark skipped), else 8-bit text
    (Latin-1: a name or comment written in a legacy code page); ValueError for control characters,
    which no text holds. continuation: a line ending in a backslash goes on on the next (OBJ)."""
    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    binary = len(data.translate(None, _BINARY)) != len(data)
    pending, start = "", 0
    for number, raw in enumerate(data.splitlines(), start=1):
        if binary and len(raw.translate(None, _BINARY)) != len(raw):
            raise ValueError(f"{shown}: line {number}: binary data where text was expected")
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            line = raw.decode("latin-1")
        if continuation and line.rstrip().endswith("\\"):
            pending, start = pending + line.rstrip()[:-1] + " ", start or number
            continue
        line, first, pending, start = pending + line, start or number, "", 0
        tokens = (line.split("#", 1)[0] if comments else line).split()
        if tokens:
            yield first, tokens
    if pending.split():
        yield start, (pending.split("#", 1)[0] if comments else pending).split()


def _number(token: str, shown: str, number: int, what: str) -> float:
    try:
        return float(token)
    except ValueError:
        raise ValueError(f"{shown}: line {number}: {what} must be a number, got {_one_line(token, 40)!r}") from None


def _index(token: str, shown: str, number: int, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise ValueError(f"{shown}: line {number}: {what} must be an integer, got {_one_line(token, 40)!r}") from None


def _not_triangle(shown: str, where: str, corners: int) -> ValueError:
    return ValueError(f"{shown}: {where}: a face of {corners} vertices; read_surface wants triangles only "
                      f"(triangulate the surface first)")


def _arrays(coordinates: array, corners: array) -> tuple[np.ndarray, np.ndarray]:
    return (np.frombuffer(coordinates, dtype=np.float64).reshape(-1, 3).copy(),
            np.frombuffer(corners, dtype=np.int64).reshape(-1, 3).copy())


# --- Wavefront OBJ


def read_obj(path: Path, shown: str) -> tuple[np.ndarray, np.ndarray]:
    """``v x y z [w]`` (or ``v x y z r g b``: the first three numbers) and ``f`` lines whose corners
    are ``i``, ``i/t``, ``i//n`` or ``i/t/n``, 1-based or negative (relative to the last vertex);
    other statements (``vn``, ``vt``, ``o``, ``g``, ``s``, ``usemtl``, ``l``) are ignored. meshio's
    reader mistakes negative indices and sorts faces by their number of corners."""
    coordinates, corners = array("d"), array("q")
    n = 0
    for number, tokens in _text_lines(path, shown, continuation=True):
        if tokens[0] == "v":
            xyz = [_number(t, shown, number, "a vertex coordinate") for t in tokens[1:4]]
            if len(xyz) != 3:
                raise ValueError(f"{shown}: line {number}: a vertex needs 3 coordinates, got {len(xyz)}")
            coordinates.extend(xyz)
            n += 1
        elif tokens[0] == "f":
            if len(tokens) != 4:
                raise _not_triangle(shown, f"line {number}", len(tokens) - 1)
            for token in tokens[1:]:
                try:
                    index = int(token.split("/", 1)[0])
                except ValueError:
                    raise ValueError(f"{shown}: line {number}: a face corner must be a vertex number "
                                     f"(i, i/t, i//n or i/t/n), got {_one_line(token, 40)!r}") from None
                index = index - 1 if index > 0 else n + index  # 1-based, or relative to the last vertex
                if not 0 <= index < n:
                    raise ValueError(f"{shown}: line {number}: face corner {token} refers to a vertex that is not "
                                     f"defined before it ({n} are)")
                corners.append(index)
    return _arrays(coordinates, corners)


# --- Object File Format (OFF)

# an OFF face may end with a colour: a colour-map index, RGB or RGBA
_OFF_COLOUR_VALUES = (0, 1, 3, 4)


def read_off(path: Path, shown: str) -> tuple[np.ndarray, np.ndarray]:
    """``OFF`` (or ``COFF``: vertices with a colour), a counts line ``#V #F [#E]`` (it may follow the
    keyword on its line), 3 #V vertex coordinates, any number on a line (a COFF vertex ``x y z r g b [a]``
    on a line of its own), #F face lines
    ``3 i j k`` with 0-based indices and an optional colour (1, 3 or 4 values); comments after ``#``.
    The other variants (normals, texture coordinates, 4-D, homogeneous, another dimension) are refused
    by name, as are a count that disagrees with the lines and lines after the last face."""
    lines = _text_lines(path, shown)
    header = next(lines, None)
    if header is None:
        raise ValueError(f"{shown}: empty: an OFF file begins with OFF")
    number, tokens = header
    keyword = tokens[0]
    if keyword not in ("OFF", "COFF"):
        if keyword.endswith("OFF"):
            raise ValueError(f"{shown}: line {number}: {keyword} files (with normals, texture coordinates or other "
                             f"dimensions) are not read; read_surface reads OFF and COFF")
        raise ValueError(f"{shown}: line {number}: not an OFF file: it begins with {_one_line(keyword, 40)!r}, not OFF")
    counts = tokens[1:]
    if not counts:
        found = next(lines, None)
        if found is None:
            raise ValueError(f"{shown}: it ends after its header, with no counts line (#vertices #faces #edges)")
        number, counts = found
    if len(counts) not in (2, 3):  # (#edges is often left out)
        raise ValueError(f"{shown}: line {number}: the counts line must be '#vertices #faces #edges', got "
                         f"{_one_line(' '.join(counts), 60)!r}")
    nv, nf = (_index(t, shown, number, "a count") for t in counts[:2])
    if nv < 0 or nf < 0:
        raise ValueError(f"{shown}: line {number}: negative counts {nv} vertices, {nf} faces")
    coordinates, corners = array("d"), array("q")
    widths = set()  # the numbers on each vertex line
    if keyword == "OFF":  # the spec's "3 x #V numbers": a line may hold several vertices, or part of one
        wanted = 3 * nv
        while len(coordinates) < wanted:
            found = next(lines, None)
            if found is None:
                raise ValueError(f"{shown}: truncated: it ends after {len(coordinates) // 3} of the {nv} vertices "
                                 f"its counts line declares")
            number, tokens = found
            if len(coordinates) + len(tokens) > wanted:
                raise ValueError(f"{shown}: line {number}: {len(coordinates) + len(tokens) - wanted} numbers past the "
                                 f"{nv} vertices' {wanted} coordinates (a face begins on a line of its own)")
            coordinates.extend(_number(t, shown, number, "a coordinate") for t in tokens)
            widths.add(len(tokens))
    else:  # COFF: a vertex line x y z r g b [a] (its alpha is optional, so lines count)
        for v in range(nv):
            found = next(lines, None)
            if found is None:
                raise ValueError(f"{shown}: truncated: it ends after {v} of the {nv} vertices its counts line declares")
            number, tokens = found
            if len(tokens) not in (6, 7):
                raise ValueError(f"{shown}: line {number}: vertex {v} has {len(tokens)} numbers; a COFF vertex has 6 or 7")
            coordinates.extend(_number(t, shown, number, "a coordinate") for t in tokens[:3])
    for f in range(nf):
        found = next(lines, None)
        if found is None:
            raise ValueError(f"{shown}: truncated: it ends after {f} of the {nf} faces its counts line declares")
        number, tokens = found
        try:
            k = _index(tokens[0], shown, number, "a face's vertex count")
            if k != 3:
                raise _not_triangle(shown, f"line {number}", k)
        except ValueError as error:
            if f == 0 and widths - {3}:  # (vertex lines of another width read as several vertices a line)
                raise ValueError(f"{error}; its vertex lines hold {'/'.join(map(str, sorted(widths)))} numbers, "
                                 f"read as 3 #V coordinates: vertices with colours need COFF (NOFF, with "
                                 f"normals, is not read)") from None
            raise
        if len(tokens) - 4 not in _OFF_COLOUR_VALUES:
            raise ValueError(f"{shown}: line {number}: face {f} has {len(tokens) - 4} numbers after its 3 vertices; "
                             f"a face's colour has 1, 3 or 4")
        for token in tokens[1:4]:
            i = _index(token, shown, number, "a vertex index")
            if not 0 <= i < nv:
                raise ValueError(f"{shown}: line {number}: face {f} refers to vertex {i}, but the file has {nv} "
                                 f"(indices 0..{nv - 1})")
            corners.append(i)
        for token in tokens[4:]:
            _number(token, shown, number, "a colour value")
    extra = next(lines, None)
    if extra is not None:
        raise ValueError(f"{shown}: line {extra[0]}: more data after the {nf} faces its counts line declares")
    return _arrays(coordinates, corners)


# --- STL


def _merged(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """STL repeats each corner in every facet at it: the distinct points (in the order they first
    appear) and the triangles into them."""
    flat = corners.reshape(-1, 3)
    unique, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique row order[k] is the k-th to appear
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return unique[order], rank[inverse.reshape(-1)].reshape(-1, 3)


def read_stl(path: Path, shown: str) -> tuple[np.ndarray, np.ndarray]:
    """Binary STL (an 80-byte header, a facet count, 50 bytes a facet: the file's size must be
    exactly that) or ASCII STL (``solid``, then ``facet [normal nx ny nz]``, ``outer loop``, three
    ``vertex x y z``, ``endloop``, ``endfacet`` for each facet, ``endsolid``; several solids may
    follow each other). Repeated corners are merged exactly."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(1024)
    declared = int.from_bytes(head[80:84], "little") if len(head) >= 84 else -1
    # binary: 84 + 50 bytes a facet (fewer than a facet's more at the end, padding some writers add, are read past)
    if declared >= 0 and 0 <= size - (84 + 50 * declared) < 50 and (b"\x00" in head[80:] or size == 84 + 50 * declared
                                                                   or not head.lstrip()[:5].lower() == b"solid"):
        record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
        data = np.fromfile(path, dtype=record, count=declared, offset=84)
        return _merged(data["corners"].astype(np.float64))
    text = head[3:] if head.startswith(b"\xef\xbb\xbf") else head
    # ASCII: 'solid' (any case), and no NUL byte past a binary file's header (whose first word may be 'solid')
    solid = text.lstrip()[:5].lower() == b"solid"
    if not solid or b"\x00" in head[80:]:
        if declared < 0:
            raise ValueError(f"{shown}: neither an ASCII STL (it does not begin with 'solid') nor a binary one "
                             f"(at least 84 bytes; it has {size})")
        what = ("a binary STL (its header begins with 'solid', and binary data follows), but" if solid else
                "neither an ASCII STL (it does not begin with 'solid') nor a binary one:")
        raise ValueError(f"{shown}: {what} for the {declared} facets it declares it would have 84 + 50 x {declared} = "
                         f"{84 + 50 * declared} bytes; it has {size} (truncated, or data after its facets)")
    return _merged(_ascii_stl(path, shown))


def _ascii_stl(path: Path, shown: str) -> np.ndarray:
    """The facets' corners (#F by 3 by 3) of an ASCII STL, checked statement by statement."""
    corners = array("d")
    state, facets, loop = "solid", 0, 0
    number = 0
    for number, tokens in _text_lines(path, shown, comments=False):
        word = tokens[0].lower()
        where = f"line {number}"
        if state == "solid":  # between solids
            if word != "solid":
                raise ValueError(f"{shown}: {where}: expected 'solid', got {_one_line(' '.join(tokens), 40)!r}")
            state = "facets"
        elif state == "facets":  # in a solid, between facets
            if word == "endsolid":
                state = "solid"
            elif word == "facet":  # (the normal is not read: the corners' order gives the orientation)
                if len(tokens) != 1 and not (len(tokens) == 5 and tokens[1].lower() == "normal"):
                    raise ValueError(f"{shown}: {where}: a facet begins with 'facet normal nx ny nz', got "
                                     f"{_one_line(' '.join(tokens), 60)!r}")
                state = "facet"
            else:
                raise ValueError(f"{shown}: {where}: expected 'facet' or 'endsolid', got {_one_line(' '.join(tokens), 40)!r}")
        elif state == "facet":
            if word != "outer" or len(tokens) != 2 or tokens[1].lower() != "loop":
                raise ValueError(f"{shown}: {where}: expected 'outer loop', got {_one_line(' '.join(tokens), 40)!r}")
            state, loop = "loop", 0
        elif state == "loop":
            if word == "vertex":
                if len(tokens) != 4:
                    raise ValueError(f"{shown}: {where}: a vertex is 'vertex x y z', got {_one_line(' '.join(tokens), 60)!r}")
                if loop == 3:
                    raise _not_triangle(shown, f"{where}, facet {facets}", 4)
                corners.extend(_number(t, shown, number, "a vertex coordinate") for t in tokens[1:])
                loop += 1
            elif word == "endloop":
                if loop != 3:
                    raise _not_triangle(shown, f"{where}, facet {facets}", loop)
                state = "endfacet"
            else:
                raise ValueError(f"{shown}: {where}: expected 'vertex' or 'endloop', got {_one_line(' '.join(tokens), 40)!r}")
        elif state == "endfacet":
            if word != "endfacet":
                raise ValueError(f"{shown}: {where}: expected 'endfacet', got {_one_line(' '.join(tokens), 40)!r}")
            state, facets = "facets", facets + 1
    if state not in ("solid", "facets"):  # (a last 'endsolid' left out, as some writers do, is no loss)
        raise ValueError(f"{shown}: truncated: it ends inside a facet (after line {number}, {facets} whole facets)")
    return np.frombuffer(corners, dtype=np.float64).reshape(-1, 3, 3)


# --- PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_FACE_LISTS = ("vertex_indices", "vertex_index")
_LONGEST_HEADER_LINE = 1 << 20


def read_ply(path: Path, shown: str) -> tuple[np.ndarray, np.ndarray]:
    """ASCII or binary (either byte order) PLY 1.0: the ``vertex`` element's ``x``, ``y``, ``z``
    (any order, among other properties) and the ``face`` element's list ``vertex_indices`` (or
    ``vertex_index``) of 3 vertices; other elements and properties (lists of any type among them,
    texture coordinates say) are read past. Every declared count is checked against what follows,
    and nothing but white space may follow the last element."""
    size = os.path.getsize(path)
    elements = []  # (name, count, [(name, type) or (name, (count type, item type))])
    fmt = None
    with open(path, "rb") as f:
        def header_line() -> list[str]:
            raw = f.readline(_LONGEST_HEADER_LINE)
            if not raw:
                raise ValueError(f"{shown}: it ends inside its header, before 'end_header'")
            if not raw.endswith(b"\n") and len(raw) == _LONGEST_HEADER_LINE:
                raise ValueError(f"{shown}: a header line longer than {_LONGEST_HEADER_LINE} bytes: not a PLY header")
            return raw.decode("latin-1").split()  # (the keywords are ASCII; a comment may be in any code page)

        if header_line() != ["ply"]:
            raise ValueError(f"{shown}: not a PLY file: it does not begin with a line 'ply'")
        while True:
            tokens = header_line()
            if not tokens or tokens[0] in ("comment", "obj_info"):
                continue
            if tokens[0] == "end_header":
                break
            if tokens[0] == "format":
                if len(tokens) != 3 or tokens[1] not in _PLY_FORMATS or tokens[2] != "1.0":
                    raise ValueError(f"{shown}: unknown PLY format {' '.join(tokens[1:])!r} (ascii, binary_little_endian "
                                     f"or binary_big_endian 1.0)")
                fmt = tokens[1]
            elif tokens[0] == "element":
                if len(tokens) != 3 or not tokens[2].isdigit():
                    raise ValueError(f"{shown}: a header line 'element NAME COUNT' was expected, got {' '.join(tokens)!r}")
                if tokens[1] in [e[0] for e in elements]:
                    raise ValueError(f"{shown}: its header declares element {tokens[1]!r} twice")
                elements.append((tokens[1], int(tokens[2]), []))
            elif tokens[0] == "property":
                if not elements:
                    raise ValueError(f"{shown}: a property before any element in the header")
                if len(tokens) == 3 and tokens[1] in _PLY_TYPES:
                    elements[-1][2].append((tokens[2], _PLY_TYPES[tokens[1]]))
                elif len(tokens) == 5 and tokens[1] == "list" and _PLY_TYPES.get(tokens[2], "f")[0] in "iu" \
                        and tokens[3] in _PLY_TYPES:
                    elements[-1][2].append((tokens[4], (_PLY_TYPES[tokens[2]], _PLY_TYPES[tokens[3]])))
                else:
                    raise ValueError(f"{shown}: a property 'property TYPE NAME' or 'property list COUNT_TYPE ITEM_TYPE "
                                     f"NAME' (an integer count type) was expected, got {' '.join(tokens)!r}")
                if tokens[-1] in [p[0] for p in elements[-1][2][:-1]]:
                    raise ValueError(f"{shown}: element {elements[-1][0]!r} has two properties {tokens[-1]!r}")
            else:
                raise ValueError(f"{shown}: unknown header line {_one_line(' '.join(tokens), 60)!r}")
        if fmt is None:
            raise ValueError(f"{shown}: its header has no 'format' line")
        names = [e[0] for e in elements]
        if "vertex" not in names or "face" not in names:
            raise ValueError(f"{shown}: it needs a 'vertex' and a 'face' element; its header has {names or 'none'}")
        for name, count, properties in elements:
            if not properties and count:
                raise ValueError(f"{shown}: element {name!r} has no properties")
        vertex = dict(elements[names.index("vertex")][2])
        for axis in "xyz":
            if axis not in vertex:
                raise ValueError(f"{shown}: its vertices have no property {axis}")
            if not isinstance(vertex[axis], str):
                raise ValueError(f"{shown}: its vertices' property {axis} is a list, not a number")
        face = elements[names.index("face")][2]
        lists = [p for p in face if p[0] in _FACE_LISTS and isinstance(p[1], tuple) and p[1][1][0] in "iu"]
        if len(lists) != 1:
            raise ValueError(f"{shown}: its faces need one list property vertex_indices (or vertex_index) of integers")
        reader = _ply_ascii if fmt == "ascii" else _ply_binary
        return reader(f, shown, elements, _PLY_FORMATS[fmt], size)


def _ply_binary(f, shown, elements, order, size):
    """The elements of a binary PLY from f (after its header). An element whose lists all hold as many
    items as the first record's is read at once; else record by record."""
    data = f.read()
    at, points, faces = 0, None, None
    for name, count, properties in elements:
        wanted = ("x", "y", "z") if name == "vertex" else _FACE_LISTS if name == "face" else ()
        if all(not isinstance(t, tuple) for _, t in properties):
            records, at = _ply_fixed(data, at, shown, name, count, [(p, order + t) for p, t in properties])
        else:
            records, at = _ply_lists(data, at, shown, name, count, properties, order)
        if name == "vertex":
            points = np.stack([np.asarray(records[a], dtype=np.float64) for a in wanted], axis=1).reshape(-1, 3)
        elif name == "face":
            key = next(k for k in _FACE_LISTS if isinstance(records.get(k), tuple) and records[k][0].dtype.kind in "iu")
            corners, counts = records[key]
            wrong = np.flatnonzero(counts != 3)
            if len(wrong):
                raise _not_triangle(shown, f"face {int(wrong[0])}", int(counts[wrong[0]]))
            faces = np.asarray(corners, dtype=np.int64).reshape(-1, 3)
    if data[at:].strip():
        raise ValueError(f"{shown}: {len(data) - at} bytes after the last element its header declares")
    return points, faces


def _ply_fixed(data: bytes, at: int, shown: str, name: str, count: int, fields) -> tuple[dict, int]:
    """count records of the structured dtype fields at data[at:]: {field: column}, the new offset."""
    dtype = np.dtype(fields)
    if count * dtype.itemsize > len(data) - at:
        raise ValueError(f"{shown}: truncated: element {name!r} declares {count} records of {dtype.itemsize} bytes, but "
                         f"only {len(data) - at} bytes follow")
    records = np.frombuffer(data, dtype=dtype, count=count, offset=at)
    return {n: records[n] for n in dtype.names}, at + count * dtype.itemsize


def _ply_lists(data: bytes, at: int, shown: str, name: str, count: int, properties, order) -> tuple[dict, int]:
    """count records with list properties at data[at:]: {scalar: column, list: (items as a
    (count, n) array, the counts)} when every record's lists are as long as the first's; else read
    record by record, lists as (flat items, counts). Returns the new offset too."""
    if count == 0:
        return {p: ((np.zeros((0, 3)), np.zeros(0, dtype=np.int64)) if isinstance(t, tuple) else np.zeros(0))
                for p, t in properties}, at

    def truncated():
        raise ValueError(f"{shown}: truncated: it ends inside element {name!r}, whose header declares {count} records")

    def smallest(p, t) -> int:  # (a face's 3 corners included: a face of other sizes is refused anyway)
        if not isinstance(t, tuple):
            return np.dtype(order + t).itemsize
        corners = 3 if name == "face" and p in _FACE_LISTS and t[1][0] in "iu" else 0
        return np.dtype(order + t[0]).itemsize + corners * np.dtype(order + t[1]).itemsize

    least = sum(smallest(p, t) for p, t in properties)
    if count * least > len(data) - at:  # (before any work: a count the file cannot hold)
        raise ValueError(f"{shown}: truncated: element {name!r} declares {count} records of at least {least} bytes, "
                         f"but only {len(data) - at} bytes follow")

    def list_length(p, t, offset: int) -> tuple[np.dtype, np.dtype, int]:
        """A list's count and item types, and the count at data[offset]."""
        c, item = np.dtype(order + t[0]), np.dtype(order + t[1])
        if offset + c.itemsize > len(data):
            truncated()
        return c, item, int(np.frombuffer(data, c, 1, offset)[0])

    # the first record's list lengths make a fixed layout
    fields, offset = [], at
    for p, t in properties:
        if isinstance(t, tuple):
            c, item, n = list_length(p, t, offset)
            fields += [(p + "\x1fcount", c), (p, item, (n,))]
            offset += c.itemsize + n * item.itemsize
        else:
            fields.append((p, order + t))
            offset += np.dtype(order + t).itemsize
    dtype = np.dtype(fields)
    if count * dtype.itemsize <= len(data) - at:
        records = np.frombuffer(data, dtype=dtype, count=count, offset=at)
        lists = [p for p, t in properties if isinstance(t, tuple)]
        if all((records[p + "\x1fcount"] == dtype[p].shape[0]).all() for p in lists):
            return ({p: (records[p], records[p + "\x1fcount"].astype(np.int64)) if p in lists else records[p]
                     for p, _ in properties}, at + count * dtype.itemsize)
    # record by record (lists of varying length)
    columns = {p: ([], []) if isinstance(t, tuple) else [] for p, t in properties}
    for r in range(count):
        for p, t in properties:
            if isinstance(t, tuple):
                c, item, n = list_length(p, t, at)
                if name == "face" and p in _FACE_LISTS and item.kind in "iu" and n != 3:
                    raise _not_triangle(shown, f"face {r}", n)  # (at once: a file of polygons is not read through)
                at += c.itemsize
                if at + n * item.itemsize > len(data):
                    truncated()
                columns[p][0].extend(np.frombuffer(data, item, n, at).tolist())
                columns[p][1].append(n)
                at += n * item.itemsize
            else:
                item = np.dtype(order + t)
                if at + item.itemsize > len(data):
                    truncated()
                columns[p].append(np.frombuffer(data, item, 1, at)[0])
                at += item.itemsize
    return ({p: (np.asarray(v[0]), np.asarray(v[1], dtype=np.int64)) if isinstance(v, tuple) else np.asarray(v)
             for p, v in columns.items()}, at)


def _ply_ascii(f, shown, elements, order, size):
    text = f.read()
    try:
        lines = iter(text.decode("ascii").splitlines())
    except UnicodeDecodeError:
        raise ValueError(f"{shown}: binary data after the header of an ASCII PLY") from None
    points = faces = None
    for name, count, properties in elements:
        columns = {p[0]: k for k, p in enumerate(properties)}
        rows = []
        for r in range(count):
            line = next(lines, None)
            while line is not None and not line.strip():
                line = next(lines, None)
            if line is None:
                raise ValueError(f"{shown}: truncated: it ends after {r} of the {count} records of element {name!r}")
            tokens, values, at = line.split(), [], 0
            try:
                for pname, ptype in properties:
                    if isinstance(ptype, tuple):
                        n = int(tokens[at])
                        values.append([(int if ptype[1][0] in "iu" else float)(t) for t in tokens[at + 1:at + 1 + n]])
                        if len(values[-1]) != n:
                            raise IndexError
                        at += 1 + n
                    else:
                        values.append((int if ptype[0] in "iu" else float)(tokens[at]))
                        at += 1
            except (IndexError, ValueError):
                raise ValueError(f"{shown}: element {name!r} record {r}: {_one_line(line, 60)!r} does not match its "
                                 f"properties {[p[0] for p in properties]}") from None
            if at != len(tokens):
                raise ValueError(f"{shown}: element {name!r} record {r}: {len(tokens) - at} numbers more than its "
                                 f"properties {[p[0] for p in properties]}")
            rows.append(values)
        if name == "vertex":
            points = np.array([[row[columns[a]] for a in "xyz"] for row in rows], dtype=np.float64).reshape(-1, 3)
        elif name == "face":
            k = next(columns[n] for n in _FACE_LISTS if n in columns and isinstance(properties[columns[n]][1], tuple)
                     and properties[columns[n]][1][1][0] in "iu")
            for r, row in enumerate(rows):
                if len(row[k]) != 3:
                    raise _not_triangle(shown, f"face {r}", len(row[k]))
            faces = np.array([row[k] for row in rows], dtype=np.int64).reshape(-1, 3)
    extra = next((line for line in lines if line.strip()), None)
    if extra is not None:
        raise ValueError(f"{shown}: more data after the last element its header declares: {_one_line(extra, 40)!r}")
    return points, faces
