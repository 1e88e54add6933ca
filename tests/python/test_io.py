# SPDX-License-Identifier: GPL-3.0-or-later
"""Tests of mesh files and time series (viscera.io) and of the ``viscera mesh`` verb."""

import json
import os
import stat
import struct
import subprocess
import sys
import time
import warnings
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import meshio
import numpy as np
import pytest

import viscera
import viscera.shapes
from helpers import insert_centroid
from viscera.cli import main
from viscera.io import TimeSeriesWriter, read_mesh, read_surface, write_mesh, write_state

DATA = Path(__file__).parents[2] / "../shared/data"


@pytest.fixture
def box():
    """A small box mesh of the core: the cube [0, 0.1]^3 [m] of 2^3 cubes."""
    return viscera.box(2, side=0.1)


def signed_volumes(vertices, tets):
    a, b, c, d = (vertices[tets[:, k]] for k in range(4))
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0


def write_raw(path, points, cells):
    """Write a file with meshio itself, bypassing viscera's checks."""
    meshio.write(path, meshio.Mesh(points, cells))


# mesh files


@pytest.mark.parametrize("extension", [".vtu", ".msh", ".mesh"])
def test_round_trip_keeps_points_and_tets(tmp_path, box, extension):
    path = tmp_path / f"box{extension}"
    write_mesh(path, box)
    back = read_mesh(path)
    assert isinstance(back, viscera.TetMesh)
    assert np.asarray(back.vertices).dtype == np.float64 and np.asarray(back.tets).dtype == np.int32
    np.testing.assert_array_equal(back.vertices, box.vertices)
    np.testing.assert_array_equal(back.tets, box.tets)


def test_point_and_cell_data_are_written(tmp_path, box):
    path = tmp_path / "box.vtu"
    ids = np.arange(len(box.vertices), dtype=np.uint64) + 10
    write_mesh(path, box, point_data={"vertex_id": ids}, cell_data={"volume": signed_volumes(box.vertices, box.tets)})
    data = meshio.read(path)
    np.testing.assert_array_equal(data.point_data["vertex_id"], ids)
    assert data.cell_data["volume"][0].sum() == pytest.approx(0.1**3)
    with pytest.raises(ValueError, match="vertex_id"):
        write_mesh(path, box, point_data={"vertex_id": ids[:-1]})
    with pytest.raises(ValueError, match="extension"):
        write_mesh(tmp_path / "box.xyz", box)


def test_all_negatively_oriented_file_is_reoriented(tmp_path, box):
    path = tmp_path / "negative.vtu"
    flipped = np.asarray(box.tets)[:, [1, 0, 2, 3]]
    assert (signed_volumes(box.vertices, flipped) < 0).all()
    write_raw(path, box.vertices, [("tetra", flipped)])
    back = read_mesh(path)
    assert (signed_volumes(back.vertices, np.asarray(back.tets)) > 0).all()
    np.testing.assert_array_equal(np.sort(back.tets, axis=1), np.sort(box.tets, axis=1))
    assert back.volume() == pytest.approx(0.1**3)


def test_mixed_orientation_raises_naming_the_tet(tmp_path, box):
    path = tmp_path / "mixed.vtu"
    tets = np.array(box.tets)
    tets[5] = tets[5][[1, 0, 2, 3]]
    write_raw(path, box.vertices, [("tetra", tets)])
    with pytest.raises(ValueError, match=r"tet 5\b"):
        read_mesh(path)


def test_unused_points_are_dropped(tmp_path, box):
    # a point before all others and one after them, used by no tet
    path = tmp_path / "extra.msh"
    points = np.vstack([[[9.0, 9.0, 9.0]], box.vertices, [[-1.0, 0.0, 0.0]]])
    meshio.write(path, meshio.Mesh(points, [("tetra", np.asarray(box.tets) + 1)]), file_format="gmsh22", binary=False)
    back = read_mesh(path)
    np.testing.assert_array_equal(back.vertices, box.vertices)
    np.testing.assert_array_equal(back.tets, box.tets)


def test_other_volume_cells_beside_tets_are_refused(tmp_path, box):
    # (the tets alone were read: a hexahedron beside a tet, 1 m^3 of body, was gone without a word)
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1],
                       [0, 0, -1]], dtype=float)
    for name, cells in (("hexahedron", [("hexahedron", np.array([[0, 1, 2, 3, 4, 5, 6, 7]]))]),
                        ("wedge", [("wedge", np.array([[0, 1, 2, 4, 5, 6]]))])):
        path = tmp_path / f"{name}.vtu"
        write_raw(path, points, cells + [("tetra", np.array([[0, 2, 1, 8]]))])
        with pytest.raises(ValueError, match=f"it has {name} cells beside its tetrahedra"):
            read_mesh(path)
    path = tmp_path / "with_faces.vtu"  # lower-dimensional cells (boundary markers) are still ignored
    write_raw(path, box.vertices, [("triangle", np.asarray(box.boundary_faces())), ("tetra", box.tets)])
    assert read_mesh(path).tets.shape == box.tets.shape


def test_a_vtu_of_several_pieces_is_refused(tmp_path):
    # (meshio kept one piece's tet, or made a tet of two pieces' corners)
    piece = """<Piece NumberOfPoints="4" NumberOfCells="1"><Points><DataArray type="Float64" NumberOfComponents="3"
format="ascii">{x} 0 0 {x1} 0 0 {x} 1 0 {x} 0 1</DataArray></Points><Cells>
<DataArray type="Int64" Name="connectivity" format="ascii">0 1 2 3</DataArray>
<DataArray type="Int64" Name="offsets" format="ascii">4</DataArray>
<DataArray type="UInt8" Name="types" format="ascii">10</DataArray></Cells></Piece>"""
    path = tmp_path / "two.vtu"
    path.write_text('<?xml version="1.0"?><VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">'
                    f"<UnstructuredGrid>{piece.format(x=0, x1=1)}{piece.format(x=5, x1=6)}</UnstructuredGrid></VTKFile>")
    with pytest.raises(ValueError, match="it has 2 pieces"):
        read_mesh(path)


def test_an_empty_vtu_and_an_abaqus_element_on_an_undefined_node_say_so(tmp_path):
    path = tmp_path / "empty.vtu"
    path.write_text('<?xml version="1.0"?><VTKFile type="UnstructuredGrid" version="0.1"><UnstructuredGrid>'
                    '<Piece NumberOfPoints="0" NumberOfCells="0"><Points><DataArray type="Float64" '
                    'NumberOfComponents="3" format="ascii"></DataArray></Points><Cells>'
                    '<DataArray type="Int64" Name="connectivity" format="ascii"></DataArray>'
                    '<DataArray type="Int64" Name="offsets" format="ascii"></DataArray>'
                    '<DataArray type="UInt8" Name="types" format="ascii"></DataArray></Cells></Piece>'
                    "</UnstructuredGrid></VTKFile>")
    with pytest.raises(ValueError, match="is empty: it holds no points or no cells"):
        read_mesh(path)
    path = tmp_path / "binary.vtu"  # (meshio's own, base64: "need at least one array to concatenate")
    write_raw(path, np.zeros((0, 3)), [("tetra", np.zeros((0, 4), dtype=int))])
    with pytest.raises(ValueError, match="it holds no points or no cells"):
        read_mesh(path)
    path = tmp_path / "undefined.inp"
    path.write_text("*NODE\n1, 0, 0, 0\n2, 1, 0, 0\n3, 0, 1, 0\n4, 0, 0, 1\n*ELEMENT, TYPE=C3D4\n1, 1, 2, 3, 9\n")
    with pytest.raises(ValueError, match="refers to node 9, which no \\*NODE defines"):
        read_mesh(path)


def test_file_without_tets_raises(tmp_path, box):
    path = tmp_path / "surface.vtu"
    write_raw(path, box.vertices, [("triangle", np.asarray(box.boundary_faces()))])
    with pytest.raises(ValueError, match="no tetrahedra") as error:
        read_mesh(path)
    assert "triangle" in str(error.value) and "surface.vtu" in str(error.value)


def test_unreadable_and_missing_files_raise(tmp_path):
    garbage = tmp_path / "garbage.vtu"
    garbage.write_text("not a mesh\n")
    with pytest.raises(ValueError, match="garbage.vtu"):
        read_mesh(garbage)
    unknown = tmp_path / "mesh.abc"
    unknown.write_text("1 2 3\n")
    with pytest.raises(ValueError, match="extension"):
        read_mesh(unknown)
    with pytest.raises(FileNotFoundError):
        read_mesh(tmp_path / "missing.vtu")


def test_shared_surface_meshes_are_refused_as_surfaces():
    meshes = DATA / "meshes"
    if not meshes.is_dir():
        reason = f"the shared data is missing: {meshes.resolve()} not found"
        print(reason)
        pytest.skip(reason)
    surfaces = sorted(meshes.glob("*.obj"))
    assert surfaces, f"no .obj surface in {meshes.resolve()}"
    for surface in surfaces:
        with pytest.raises(ValueError, match="holds a surface, not a volume mesh.*tetrahedral") as error:
            read_mesh(surface)
        assert_one_line(error, ValueError, surface)


# reading every format: a 2-tet mesh [m] with a shared face, positively oriented

TWO_POINTS = 0.01 * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
TWO_TETS = np.array([[0, 1, 2, 3], [0, 2, 1, 4]], dtype=np.int32)

# Gmsh's legacy format 1: node labels are arbitrary; a triangle is ignored
MSH1 = """$NOD
5
7 0 0 0
3 0.01 0 0
100 0 0.01 0
42 0 0 0.01
5 0 0 -0.01
$ENDNOD
$ELM
3
1 4 1 1 4 7 3 100 42
2 4 1 1 4 7 100 3 5
3 2 2 2 3 7 3 100
$ENDELM
"""

# an ASCII VTU file with one point array
VTU_ASCII = """<?xml version="1.0"?>
<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">
  <UnstructuredGrid>
    <Piece NumberOfPoints="5" NumberOfCells="2">
      <Points>
        <DataArray type="Float64" NumberOfComponents="3" format="ascii">
          0 0 0  0.01 0 0  0 0.01 0  0 0 0.01  0 0 -0.01
        </DataArray>
      </Points>
      <Cells>
        <DataArray type="Int64" Name="connectivity" format="ascii">0 1 2 3 0 2 1 4</DataArray>
        <DataArray type="Int64" Name="offsets" format="ascii">4 8</DataArray>
        <DataArray type="UInt8" Name="types" format="ascii">10 10</DataArray>
      </Cells>
      <PointData>
        <DataArray type="Float64" Name="temperature" format="ascii">1 2 3 4 5</DataArray>
      </PointData>
    </Piece>
  </UnstructuredGrid>
</VTKFile>
"""

# sample name -> (extension, how to write it)
SAMPLES = {
    "msh1": (".msh", lambda path: path.write_text(MSH1)),
    "msh22-ascii": (".msh", lambda path: write_gmsh(path, "gmsh22", binary=False)),
    "msh22-binary": (".msh", lambda path: write_gmsh(path, "gmsh22", binary=True)),
    "msh41-ascii": (".msh", lambda path: write_gmsh(path, "gmsh", binary=False)),
    "msh41-binary": (".msh", lambda path: write_gmsh(path, "gmsh", binary=True)),
    "vtu": (".vtu", lambda path: write_raw(path, TWO_POINTS, [("tetra", TWO_TETS)])),
    "vtu-ascii": (".vtu", lambda path: path.write_text(VTU_ASCII)),
    "medit": (".mesh", lambda path: write_raw(path, TWO_POINTS, [("tetra", TWO_TETS)])),
    "vtk": (".vtk", lambda path: write_raw(path, TWO_POINTS, [("tetra", TWO_TETS)])),
    "ansys": (".msh", lambda path: meshio.write(path, meshio.Mesh(TWO_POINTS, [("tetra", TWO_TETS)]), file_format="ansys", binary=False)),
}


def write_gmsh(path, file_format, binary):
    """The 2-tet mesh written by meshio as Gmsh (gmsh22: MSH 2.2, gmsh: MSH 4.1), its tags included."""
    tags = {"gmsh:physical": [np.ones(2, dtype=np.int32)], "gmsh:geometrical": [np.ones(2, dtype=np.int32)]}
    meshio.write(path, meshio.Mesh(TWO_POINTS, [("tetra", TWO_TETS)], cell_data=tags), file_format=file_format, binary=binary)


def sample(tmp_path, name):
    """The 2-tet mesh written as sample name; its path."""
    extension, write = SAMPLES[name]
    path = tmp_path / f"{name}{extension}"
    write(path)
    return path


def assert_two_tets(mesh):
    np.testing.assert_array_equal(mesh.vertices, TWO_POINTS)
    np.testing.assert_array_equal(mesh.tets, TWO_TETS)
    assert (np.asarray(mesh.tet_volumes()) > 0).all()


@pytest.mark.parametrize("name", list(SAMPLES))
def test_every_format_reads_two_tets(tmp_path, name):
    assert_two_tets(read_mesh(sample(tmp_path, name)))


@pytest.mark.parametrize(
    "name, header",
    [("msh22-ascii", b"2.2 0 8"), ("msh22-binary", b"2.2 1 8"), ("msh41-ascii", b"4.1 0 8"), ("msh41-binary", b"4.1 1 8")],
)
def test_gmsh_samples_are_the_versions_they_claim(tmp_path, name, header):
    assert sample(tmp_path, name).read_bytes().splitlines()[1] == header


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_msh1_tet10_corners_and_line_endings(tmp_path, newline):
    # a 10-node tet (its 6 midside nodes are dropped) and a 4-node tet, labels in any order
    midside = {201: (0, 1), 202: (1, 2), 203: (0, 2), 204: (0, 3), 205: (2, 3), 206: (1, 3)}
    labels = [7, 3, 100, 42, 5]
    nodes = [f"{label} {x!r} {y!r} {z!r}" for label, (x, y, z) in zip(labels, TWO_POINTS.tolist())]
    nodes += [f"{label} {' '.join(map(repr, TWO_POINTS[[a, b]].mean(axis=0).tolist()))}" for label, (a, b) in midside.items()]
    text = "\n".join(
        ["$NOD", str(len(nodes)), *nodes, "$ENDNOD", "$ELM", "3",
         "1 11 1 1 10 7 3 100 42 " + " ".join(map(str, midside)), "2 4 1 1 4 7 100 3 5", "3 15 1 1 1 7", "$ENDELM", ""]
    )
    path = tmp_path / "tet10.msh"
    path.write_bytes(text.replace("\n", newline).encode())
    assert_two_tets(read_mesh(path))


@pytest.mark.parametrize(
    "old, new, line, problem",
    [
        ("$NOD\n5\n", "$NOD\nfive\n", 2, "expected the number of nodes, got 'five'"),
        ("$NOD\n5\n", "$NOD\n6\n", 8, "$ENDNOD after 5 nodes, but the section says it has 6"),
        ("$NOD\n5\n", "$NOD\n4\n", 7, "expected $ENDNOD after 4 nodes (the count disagrees with the data), got '5 0 0 -0.01'"),
        ("100 0 0.01 0", "100 0 x 0", 5, "coordinates must be numbers, got '0 x 0'"),
        ("100 0 0.01 0", "100 0 0.01", 5, "a node is 'label x y z', got 3 fields"),
        ("5 0 0 -0.01", "5 0 0 nan", 7, "node 5 has a non-finite coordinate (0.0, 0.0, nan)"),
        ("5 0 0 -0.01", "5 inf 0 -0.01", 7, "node 5 has a non-finite coordinate (inf, 0.0, -0.01)"),
        ("42 0 0 0.01", "7 0 0 0.01", 6, "node 7 is defined twice (first at line 3)"),
        ("$ELM\n", "$ELX\n", 9, "expected $ELM, got '$ELX'"),
        ("$ELM\n3\n", "$ELM\n4\n", 14, "$ENDELM after 3 elements, but the section says it has 4"),
        ("$ELM\n3\n", "$ELM\n2\n", 13, "expected $ENDELM after 2 elements"),
        ("2 4 1 1 4 7 100 3 5", "2 4 1 1 4 7 100 3 99", 12, "element 2 refers to node 99, which $NOD does not define"),
        ("1 4 1 1 4 7 3 100 42", "1 4 1 1 5 7 3 100 42", 11, "element 1 of type 4 (tetra) has 4 nodes, the line says 5"),
        ("1 4 1 1 4 7 3 100 42", "1 4 1 1 4 7 3 100", 11, "element 1 says it has 4 nodes but lists 3"),
        ("1 4 1 1 4 7 3 100 42", "1 4 1 1", 11, "an element is 'number type reg-phys reg-elem n node...', got 4 fields"),
        ("1 4 1 1 4 7 3 100 42", "1 4 1 1 4 7 3 100 4.2", 11, "element fields must be integers"),
        ("3 2 2 2 3 7 3 100", "3 99 2 2 3 7 3 100", 13, "element 3 has unknown type 99"),
        ("3 2 2 2 3 7 3 100\n$ENDELM\n", "", 12, "the file ends inside the $ELM section: it is truncated"),
        ("$ENDELM\n", "$ENDELM\n\nextra\n", 16, "unexpected content after $ENDELM"),
    ],
)
def test_msh1_errors_name_the_file_and_the_line(tmp_path, old, new, line, problem):
    path = tmp_path / "bad.msh"
    assert old in MSH1
    path.write_text(MSH1.replace(old, new))
    with pytest.raises(ValueError) as error:
        read_mesh(path)
    assert_one_line(error, ValueError, path)
    assert f": line {line}: " in str(error.value) and problem in str(error.value)


def test_a_reader_that_gives_no_points_array_is_refused_in_one_line(tmp_path):
    # a fuzzing finding (CI, 2026-12-21): a binary Medit file from which meshio returns a 0-d array of
    # points; len() of it raised TypeError before the shape was checked
    corpus = Path(__file__).resolve().parents[2] / "fuzz" / "corpus" / "read_mesh" / "meshb_scalar_points"
    data = corpus.read_bytes()
    assert data[:1] == b"4"  # the harness's extension byte: .meshb
    path = tmp_path / "m.meshb"
    path.write_bytes(data[1:])
    with pytest.raises(ValueError, match=r"its points are not 3-D \(shape \(\)\)") as error:
        viscera.io.read_mesh(path)
    assert str(path) in str(error.value) and len(str(error.value).splitlines()) == 1


def test_msh1_binary_data_names_its_byte(tmp_path):
    path = tmp_path / "binary.msh"
    at = MSH1.index("42 0 0 0.01") + 3
    path.write_bytes(MSH1[:at].encode() + b"\xff" + MSH1[at + 1 :].encode())
    with pytest.raises(ValueError) as error:
        read_mesh(path)
    assert_one_line(error, ValueError, path)
    assert f"line 6: binary data where text was expected at byte {at}" in str(error.value)


# every reader failure: one line naming the file and the problem


def assert_one_line(error, kind, path):
    """The exception is exactly of kind, its message one line that names the file."""
    message = str(error.value)
    assert type(error.value) is kind, f"{type(error.value).__name__}: {message}"
    assert len(message.splitlines()) == 1 and str(path) in message, message


def read_error(path, kind=ValueError):
    """The message of the error read_mesh raises on path, checked to be one line of kind naming path."""
    with pytest.raises(kind) as error:
        read_mesh(path)
    assert_one_line(error, kind, path)
    return str(error.value)


def test_binary_data_where_text_was_expected(tmp_path):
    path = sample(tmp_path, "medit")
    data = bytearray(path.read_bytes())
    at = data.index(b"Vertices") + 12
    data[at] = 0xFF
    path.write_bytes(bytes(data))
    assert f"binary data where text was expected at byte {at}" in read_error(path)


@pytest.mark.parametrize("name, marker", [("msh22-ascii", b"$Elements"), ("msh22-ascii", b"$Nodes"), ("msh41-binary", b"$Elements"), ("medit", b"Tetrahedra")])
def test_truncated_file(tmp_path, name, marker):
    path = sample(tmp_path, name)
    data = path.read_bytes()
    path.write_bytes(data[: data.index(marker) + len(marker) + 6])
    assert "truncated" in read_error(path)


def test_not_a_gmsh_file(tmp_path):
    path = tmp_path / "words.msh"
    path.write_text("\n\nhello world\n$MeshFormat\n")
    assert "not a Gmsh file: it begins with 'hello world', not $MeshFormat" in read_error(path)
    path.write_text("$MeshFormat\n3.0 0 8\n$EndMeshFormat\n")
    assert "a Gmsh format version that cannot be read" in read_error(path)
    path.write_text("$MeshFormat\n2.2 0 8\n$EndMeshFormat\nNodes\n")
    assert "line 4: expected a section ($Name), got 'Nodes'" in read_error(path)


def test_gmsh_node_tags_that_would_need_gigabytes(tmp_path):
    # meshio maps tags through an array as long as the largest: one corrupt tag would take GBs
    path = tmp_path / "tags.msh"
    text = ("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n5\n1 0 0 0\n2 0.01 0 0\n3 0 0.01 0\n4 0 0 0.01\n"
            "TAG 0 0 -0.01\n$EndNodes\n$Elements\n2\n1 4 2 1 1 1 2 3 4\n2 4 2 1 1 1 3 2 TAG\n$EndElements\n")
    path.write_text(text.replace("TAG", "1000"))
    assert_two_tets(read_mesh(path))
    path.write_text(text.replace("TAG", "1000000000"))
    assert "node tags reach 1000000000 for 5 nodes: reading it would take 7.45 GiB" in read_error(path)

    # the same in a binary MSH 4.1 file: the last of the first block's tags
    path = sample(tmp_path, "msh41-binary")
    data = bytearray(path.read_bytes())
    at = data.index(b"$Nodes\n") + 7 + 4 * 8 + 3 * 4 + 8 + 4 * 8
    assert int.from_bytes(data[at : at + 8], "little") == 5
    data[at : at + 8] = (3 << 40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    assert f"node tags reach {3 << 40} for 5 nodes" in read_error(path)


def test_gmsh_binary_counts_the_file_cannot_hold(tmp_path):
    # a binary MSH 4.1 file whose $Nodes (or $Elements) header declares far more than follows:
    # meshio would allocate for the count (the fuzzer's first finding here: 637534213 nodes, 14 GiB)
    path = sample(tmp_path, "msh41-binary")
    good = path.read_bytes()
    data = bytearray(good)
    at = data.index(b"$Nodes\n") + 7 + 8  # the header's total number of nodes
    assert int.from_bytes(data[at : at + 8], "little") == 5
    data[at : at + 8] = (637534213).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    assert "$Nodes declares 637534213 nodes of 32 bytes, but only" in read_error(path)
    data = bytearray(good)
    at = data.index(b"$Elements\n") + 10 + 8  # the header's total number of elements
    assert int.from_bytes(data[at : at + 8], "little") == 2
    data[at : at + 8] = (1 << 40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    assert f"$Elements declares {1 << 40} elements of at least 16 bytes" in read_error(path)


def test_a_file_it_refers_to_is_missing(tmp_path):
    path = tmp_path / "include.inp"
    path.write_text("*HEADING\n*INCLUDE, INPUT=elsewhere.inp\n")
    message = read_error(path, FileNotFoundError)
    assert f"cannot read {tmp_path / 'elsewhere.inp'}, which it refers to (No such file or directory)" in message


GMSH22 = ("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n5\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n5 1 1 1\n$EndNodes\n"
          "$Elements\n1\n1 4 2 0 1 1 2 3 4\n$EndElements\n")
GMSH41 = ("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 5 1 5\n3 1 0 5\n1\n2\n3\n4\n5\n0 0 0\n1 0 0\n0 1 0\n"
          "0 0 1\n1 1 1\n$EndNodes\n$Elements\n1 2 1 2\n3 1 4 2\n1 1 2 3 4\n2 2 3 4 5\n$EndElements\n")


@pytest.mark.parametrize("version, old, new, problem", [
    # meshio took node 0 or -1 for the last node, wrapped a huge tag, let a repeated tag replace the first,
    # took an element line's last numbers, truncated 1.5, and dropped or ignored lines past a count
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 0 1 0 2 3 4", "line 14: element 1 refers to node 0, which the $Nodes"),
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 0 1 -1 2 3 4", "element 1 refers to node -1"),
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 0 1 99999999999 2 3 4", "element 1 refers to node 99999999999"),
    ("2.2", "5 1 1 1", "0 1 1 1", "line 10: a node tag must be a positive integer, got '0'"),
    ("2.2", "5 1 1 1", "2 1 1 1", "line 10: node 2 is defined twice"),
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 0 1 1 2 3 4 5", "element 1 (tetra, 2 tags) has 10 numbers, not 9"),
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 1 1 2 3 4", "element 1 (tetra, 2 tags) has 8 numbers, not 9"),
    ("2.2", "1 4 2 0 1 1 2 3 4", "1 4 2 0 1 1 2 3 4.5", "an element's numbers must be integers"),
    ("2.2", "$Elements\n1\n", "$Elements\n2\n", "$Elements ends after 1 of the 2 elements its count declares"),
    ("2.2", "1 4 2 0 1 1 2 3 4\n", "1 4 2 0 1 1 2 3 4\n2 4 2 0 1 2 3 4 5\n", "expected $EndElements after the lines"),
    ("2.2", "$EndElements\n", "", "the file ends inside $Elements"),
    ("4.1", "1 5 1 5\n", "1 50000000 1 5\n", "the $Nodes header declares 50000000 nodes, its blocks hold 5"),
    ("4.1", "2 2 3 4 5", "2 2 3 4 99999999999999999999", "element 2 refers to node 99999999999999999999"),
    ("4.1", "2 2 3 4 5", "2 2 3 4 5 1", "a tetra is its tag and 4 node tags, got 6 numbers"),
    ("4.1", "1\n2\n3\n4\n5\n", "1\n2\n3\n4\n0\n", "a node tag must be a positive integer, got '0'"),
])
def test_gmsh_ascii_files_meshio_misread_are_refused_naming_the_line(tmp_path, version, old, new, problem):
    text = GMSH22 if version == "2.2" else GMSH41
    path = tmp_path / "mesh.msh"
    path.write_text(text)
    assert read_mesh(path).tets.shape == ((1, 4) if version == "2.2" else (2, 4))  # the sample reads
    assert old in text
    path.write_text(text.replace(old, new, 1))
    assert problem in read_error(path)


def test_a_binary_gmsh_41_element_on_an_undefined_node_is_refused(tmp_path):
    # meshio took node 0 for the last node (here the mixed orientation it made was the only sign)
    path = tmp_path / "binary.msh"
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    meshio.write(path, meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3], [1, 2, 3, 4]]))]), file_format="gmsh", binary=True)
    assert read_mesh(path).tets.shape == (2, 4)
    data = bytearray(path.read_bytes())
    first = data.index(b"$Elements\n") + len(b"$Elements\n") + 4 * 8 + 3 * 4 + 8 + 8  # (headers, the element's tag)
    assert struct.unpack_from("<Q", data, first)[0] == 1
    data[first:first + 8] = struct.pack("<Q", 0)
    path.write_bytes(bytes(data))
    assert "element 1 refers to node 0, which no node block defines" in read_error(path)


def test_gmsh_ascii_names_in_utf8_and_types_of_higher_order_read(tmp_path):
    # the line check refused a physical group named in UTF-8 as binary data, and an element of a type
    # it had no size for (triangle10, a cubic mesh's boundary) as malformed
    path = tmp_path / "mesh.msh"
    text = GMSH22.replace("$EndMeshFormat\n", '$EndMeshFormat\n$PhysicalNames\n1\n3 1 "Leber-\u00e4"\n$EndPhysicalNames\n')
    path.write_text(text, encoding="utf-8")
    assert read_mesh(path).tets.shape == (1, 4)
    path.write_text(GMSH22.replace("$Elements\n1\n", "$Elements\n2\n2 21 2 0 1 1 2 3 1 2 3 1 2 3 4\n"))
    assert read_mesh(path).tets.shape == (1, 4)


def test_a_binary_gmsh_22_element_on_node_0_is_refused(tmp_path):
    # meshio took node 0 for the last node
    path = tmp_path / "binary.msh"
    nodes = b"".join(struct.pack("<i3d", tag, *xyz) for tag, xyz in
                     enumerate([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)], start=1))
    path.write_bytes(b"$MeshFormat\n2.2 1 8\n" + struct.pack("<i", 1) + b"\n$EndMeshFormat\n$Nodes\n5\n" + nodes +
                     b"\n$EndNodes\n$Elements\n1\n" + struct.pack("<3i", 4, 1, 2) + struct.pack("<7i", 1, 0, 1, 0, 2, 3, 4) +
                     b"\n$EndElements\n")
    assert "element 1 refers to node 0, but the nodes are 1..5" in read_error(path)
    path.write_bytes(path.read_bytes().replace(struct.pack("<7i", 1, 0, 1, 0, 2, 3, 4), struct.pack("<7i", 1, 0, 1, 1, 2, 3, 4)))
    assert read_mesh(path).tets.shape == (1, 4)




@pytest.mark.parametrize("old, new, problem", [
    # meshio read each in silence: 260 as UInt8 is 4, offsets 3 made tet [4, 0, 1, 2], a cell of type 200 was dropped
    ('type="Int64" Name="connectivity"', 'type="UInt8" Name="connectivity"', None),  # (fits: read)
    ('UInt8" Name="connectivity" format="ascii">0 1 2 3 0 2 1 4', 'UInt8" Name="connectivity" format="ascii">0 1 2 3 0 2 1 260',
     "DataArray 'connectivity' holds '260', which its type UInt8 cannot hold"),
    ('format="ascii">4 8<', 'format="ascii">3 8<', "piece 0: cell 0 (tetra) has 3 nodes by its offsets, not 4"),
    ('format="ascii">4 8<', 'format="ascii">4 9<', "its offsets do not rise from 0 to the 8 entries"),
    ('format="ascii">10 10<', 'format="ascii">10 200<', "piece 0: cell type 200 is not a VTK cell type"),
    ('format="ascii">10 10<', 'format="ascii">10 266<', "DataArray 'types' holds '266', which its type UInt8 cannot hold"),
])
def test_vtu_arrays_meshio_misread_are_refused(tmp_path, old, new, problem):
    text = VTU_ASCII.replace('type="Int64" Name="connectivity"', 'type="UInt8" Name="connectivity"') if problem else VTU_ASCII
    assert old in text
    path = tmp_path / "mesh.vtu"
    path.write_text(text.replace(old, new, 1))
    if problem is None:
        assert read_mesh(path).tets.shape == (2, 4)
    else:
        assert problem in read_error(path)


def test_legacy_vtk_counts_must_agree(tmp_path, box):
    # a CELL_TYPES count short of the CELLS count: meshio read that many cells, in silence
    for file_format in ("vtk42", "vtk51"):
        path = tmp_path / f"{file_format}.vtk"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meshio.write(path, meshio.Mesh(box.vertices, [("tetra", box.tets)]), file_format=file_format, binary=False)
        assert read_mesh(path).tets.shape == box.tets.shape
        head, tail = path.read_text().split(f"CELL_TYPES {len(box.tets)}\n")
        types = tail.split()
        assert types == ["10"] * len(box.tets)
        path.write_text(head + f"CELL_TYPES {len(box.tets) - 1}\n" + "\n".join(types[1:]) + "\n")  # one type short
        assert (f"its CELLS line declares {len(box.tets)} cells, its CELL_TYPES line {len(box.tets) - 1}"
                in read_error(path))


LEGACY_VTK = {  # two tets, as meshio writes the formats 4.2 and 5.1 (ASCII), with an integer point array
    "4.2": "CELLS 2 10\n4 0 1 2 3\n4 1 2 3 4\n",
    "5.1": "CELLS 3 8\nOFFSETS vtktypeint64\n0 4 8\nCONNECTIVITY vtktypeint64\n0 1 2 3\n1 2 3 4\n",
}


def legacy_vtk(version: str) -> str:
    return (f"# vtk DataFile Version {version}\ntwo tets\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS 5 double\n"
            "0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 1 1\n" + LEGACY_VTK[version] + "CELL_TYPES 2\n10\n10\n"
            "POINT_DATA 5\nSCALARS region int 1\nLOOKUP_TABLE default\n0 1 2 3 4\n")


def test_a_legacy_vtk_integer_meshio_would_wrap_or_truncate_is_refused(tmp_path):
    # np.fromfile, which meshio's legacy readers use, wraps an ASCII integer past its type in silence:
    # 4294967300 as a node of an int32 connectivity was node 4 (a valid mesh of the wrong tets)
    path = tmp_path / "mesh.vtk"
    for version in ("4.2", "5.1"):
        text = legacy_vtk(version)
        path.write_text(text)
        assert read_mesh(path).tets.shape == (2, 4)
        path.write_text(text.replace("1 2 3 4\n", "1 2 3 4.5\n"))  # (a fraction stops meshio's reading: an error)
        assert "not a valid VTK file" in read_error(path)
    path.write_text(legacy_vtk("4.2").replace("0 1 2 3 4\n", "0 1 2 3 4294967300\n"))  # the point array's (int32)
    assert "it holds 4294967300 where an integer of type int32 is expected" in read_error(path)
    path.write_text(legacy_vtk("4.2").replace("1 2 3 4\n", "1 2 3 4294967300\n"))
    assert "it holds 4294967300 where an integer of type int32 is expected (meshio would read 4)" in read_error(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert meshio.read(path).cells[0].data[1].tolist() == [1, 2, 3, 4]  # (outside read_mesh: as meshio reads it)


def test_meshio_read_outside_read_mesh_is_as_meshio_makes_it(tmp_path):
    # the checks of read_mesh's VTU arrays act only inside read_mesh
    path = tmp_path / "mesh.vtu"
    path.write_text(VTU_ASCII.replace('type="Int64" Name="connectivity" format="ascii">0 1 2 3 0 2 1 4',
                                      'type="UInt8" Name="connectivity" format="ascii">0 1 2 3 0 2 1 260'))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert meshio.read(path).cells[0].data[1].tolist() == [0, 2, 1, 4]  # (260 wrapped)
    assert "which its type UInt8 cannot hold" in read_error(path)


def test_formats_whose_readers_loop_on_a_truncated_file_are_refused_by_name(tmp_path):
    # meshio's readers of these looped for ever on a one-line file (an adversarial review)
    for name, text in {"a.mdpa": "Begin Nodes\n", "a.nas": "BEGIN BULK\n",
                       "a.dat": "VARIABLES = X Y Z\nZONE N=4, E=1, F=FEPOINT, ET=TETRAHEDRON\n0 0 0\n"}.items():
        path = tmp_path / name
        path.write_text(text)
        message = read_error(path)
        assert f"a format read_mesh does not read '{path.suffix}'" in message and "convert it to .vtu" in message


def test_an_abaqus_include_must_name_a_regular_file_and_no_loop(tmp_path):
    # meshio read an *INCLUDE of /dev/zero until memory ran out, and recursed into a file including itself
    zero = tmp_path / "zero.inp"
    zero.write_text("*NODE\n1, 0, 0, 0\n*INCLUDE, INPUT=/dev/zero\n")
    assert "line 3: *INCLUDE names /dev/zero, which is not a regular file" in read_error(zero)
    first, second = tmp_path / "first.inp", tmp_path / "second.inp"
    first.write_text("*NODE\n1, 0, 0, 0\n*INCLUDE, INPUT=second.inp\n")
    second.write_text("*INCLUDE, INPUT=first.inp\n")
    assert f"line 1: *INCLUDE names {first}, one of the files that include it (a loop)" in read_error(first)


def test_unclosed_ansys_bracket_does_not_hang(tmp_path):
    # meshio's ANSYS reader looks for the closing bracket forever
    path = tmp_path / "fluent.msh"
    path.write_text("(7")
    assert "the file is truncated or its counts disagree with its data (EOFError: read again at the end" in read_error(path)


def test_not_well_formed_xml(tmp_path):
    path = tmp_path / "broken.vtu"
    path.write_text(VTU_ASCII.replace("</Points>", "</Pointz>"))
    assert "not well-formed XML at line 9, column 9 (mismatched tag)" in read_error(path)


def test_corrupt_compressed_data(tmp_path):
    path = sample(tmp_path, "vtu")
    text = path.read_text()
    data = text.split('Name="connectivity" format="binary">\n')[1].split("\n")[0]
    compressed = data.split("==")[1]
    corrupt = compressed[:-5] + ("A" if compressed[-5] != "A" else "B") + compressed[-4:]
    path.write_text(text.replace(data, data.replace(compressed, corrupt)))
    assert "its compressed or base64-encoded data is corrupt (error: Error -3 while decompressing" in read_error(path)


def test_counts_that_disagree_with_the_data(tmp_path):
    path = tmp_path / "more_point_data.vtu"
    path.write_text(VTU_ASCII.replace(">1 2 3 4 5<", ">1 2 3 4 5 6<"))
    assert "counts disagree with its data" in read_error(path)
    path.write_text(VTU_ASCII.replace('NumberOfCells="2"', 'NumberOfCells="3"'))
    assert "not a valid VTU unstructured grid (a missing or unexpected element, or counts that disagree)" in read_error(path)


def test_empty_file_directory_and_missing_file(tmp_path):
    for extension in (".vtu", ".msh", ".mesh", ".obj"):
        empty = tmp_path / f"empty{extension}"
        empty.write_bytes(b"")
        assert "the file is empty" in read_error(empty)
    folder = tmp_path / "folder.vtu"
    folder.mkdir()
    assert "a directory, not a mesh file" in read_error(folder, IsADirectoryError)
    assert "no such file" in read_error(tmp_path / "missing.msh", FileNotFoundError)
    # a link to a missing file, and two links to each other (both said "no such file")
    (tmp_path / "dangling.vtu").symlink_to(tmp_path / "gone.vtu")
    (tmp_path / "loop-a.vtu").symlink_to(tmp_path / "loop-b.vtu")
    (tmp_path / "loop-b.vtu").symlink_to(tmp_path / "loop-a.vtu")
    for name in ("dangling.vtu", "loop-a.vtu"):
        assert "a symbolic link that leads to no file" in read_error(tmp_path / name, FileNotFoundError)


def test_file_without_read_permission(tmp_path):
    path = sample(tmp_path, "vtu")
    path.chmod(0)
    if os.access(path, os.R_OK):
        reason = "running as a user who reads any file (root): no file can be unreadable"
        print(reason)
        pytest.skip(reason)
    assert "permission denied" in read_error(path, PermissionError)


def test_unknown_and_surface_extensions(tmp_path):
    unknown = tmp_path / "mesh.abc"
    unknown.write_text("1 2 3\n")
    assert "unknown extension '.abc'" in read_error(unknown)
    for extension in (".obj", ".stl", ".off", ".ply", ".OBJ"):
        # an .obj with more texture coordinates than points, say: never parsed
        surface = tmp_path / f"surface{extension}"
        surface.write_text("v 0 0 0\nvt 0 0\nvt 1 1\nf 1/1 1/2 1/1\n")
        message = read_error(surface)
        assert f"{extension.lower()} is a surface format: the file holds a surface, not a volume mesh" in message
        assert "read_mesh wants a tetrahedral mesh" in message


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates(tmp_path, value):
    points = TWO_POINTS.copy()
    points[3, 2] = value
    path = tmp_path / "nan.vtu"
    write_raw(path, points, [("tetra", TWO_TETS)])
    assert f"point 3 has a non-finite coordinate (0.0, 0.0, {value})" in read_error(path)


def test_index_out_of_range(tmp_path):
    path = tmp_path / "range.vtu"
    write_raw(path, TWO_POINTS, [("tetra", np.array([[0, 1, 2, 3], [0, 2, 1, 7]]))])
    assert "tet 1 refers to point [0, 2, 1, 7], but the file has 5 points (indices 0..4)" in read_error(path)
    path = tmp_path / "range.mesh"
    path.write_text("MeshVersionFormatted 2\nDimension 3\nVertices\n4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
                    "Tetrahedra\n1\n1 2 3 5 0\nEnd\n")
    assert "tet 0 refers to point [0, 1, 2, 4], but the file has 4 points" in read_error(path)


def test_degenerate_tets(tmp_path):
    path = tmp_path / "repeat.vtu"
    write_raw(path, TWO_POINTS, [("tetra", np.array([[0, 1, 2, 3], [0, 2, 2, 4]]))])
    assert "tet 1 (points [0, 2, 2, 4]) repeats a point" in read_error(path)
    flat = np.vstack([TWO_POINTS, [[0.01, 0.01, 0.0]]])
    write_raw(path, flat, [("tetra", np.array([[0, 1, 2, 3], [0, 1, 2, 5]]))])
    assert "tet 1 (points [0, 1, 2, 5]) has volume 0 m^3: it is degenerate" in read_error(path)


def test_coordinates_too_large_for_a_volume(tmp_path, capfd):
    path = tmp_path / "huge.vtu"
    write_raw(path, TWO_POINTS * 1e300, [("tetra", TWO_TETS)])
    assert "tet 0 (points [0, 1, 2, 3]) has a volume too large to compute (its coordinates overflow)" in read_error(path)
    assert capfd.readouterr() == ("", "")


def test_points_that_are_not_3d(tmp_path):
    path = tmp_path / "flat.mesh"
    path.write_text("MeshVersionFormatted 2\nDimension 2\nVertices\n4\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n"
                    "Tetrahedra\n1\n1 2 3 4 0\nEnd\n")
    assert "its points are not 3-D (shape (4, 2))" in read_error(path)


def test_no_cells_at_all(tmp_path):
    path = tmp_path / "points.msh"
    path.write_text("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n1\n1 0 0 0\n$EndNodes\n")
    assert "no tetrahedra (it has no cells); read_mesh wants a tetrahedral mesh" in read_error(path)


def corrupted(data, kind, k):
    """Variant k of data: truncated at the k-th of 20 offsets, or with k % 3 + 1 bytes changed at random."""
    if kind == "truncated":
        return data[: len(data) * k // 20]
    rng = np.random.default_rng(k)
    data = bytearray(data)
    for _ in range(k % 3 + 1):
        data[rng.integers(len(data))] = rng.integers(256)
    return bytes(data)


@pytest.mark.parametrize("k", range(20))
@pytest.mark.parametrize("kind", ["truncated", "changed"])
@pytest.mark.parametrize("name", list(SAMPLES))
def test_corrupted_files_are_read_or_refused_in_one_line(tmp_path, capfd, name, kind, k):
    path = sample(tmp_path, name)
    path.write_bytes(corrupted(path.read_bytes(), kind, k))
    try:
        read_mesh(path).validate()
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as error:
        assert type(error) in (ValueError, FileNotFoundError, IsADirectoryError, PermissionError), repr(error)
        assert len(str(error).splitlines()) == 1 and str(path) in str(error), repr(error)
    assert capfd.readouterr() == ("", "")


# writing never destroys what was there


def test_failed_write_keeps_the_old_file(tmp_path, box):
    path = tmp_path / "box.msh"
    write_mesh(path, box)
    before = path.read_bytes()

    # gmsh fails half-way through data it cannot hold: the old file stays, no temporary is left
    with pytest.raises(ValueError, match=r"cannot write .*box\.msh: Gmsh only permits 1, 3, or 9 components"):
        write_mesh(path, box, point_data={"stress": np.zeros((len(box.vertices), 4))})
    with pytest.raises(ValueError, match="must be real numbers, got complex128"):
        write_mesh(path, box, point_data={"phase": np.zeros(len(box.vertices), dtype=complex)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["box.msh"]


def test_what_read_mesh_could_not_read_back_is_not_written(tmp_path, box):
    # an adversarial review: each of these was written in silence (over a good file) as a file read_mesh refuses
    path = tmp_path / "box.vtu"
    write_mesh(path, box)
    before = path.read_bytes()
    n = len(box.vertices)
    nan = box.vertices.copy()
    nan[3, 1] = np.nan
    cases = [
        ((nan, box.tets), {}, "vertex 3 has a non-finite coordinate"),
        ((box.vertices, box.tets[:0]), {}, "the mesh has no tets"),
        (box, {"point_data": {'<a&"b>': np.zeros(n)}}, "point data name '<a&\"b>': a name is printable, without quotes or <>&"),
        (box, {"point_data": {"t": np.zeros((n, 3, 3))}}, f"has shape ({n}, 3, 3): one value or one row of values a point "
                                                          f"(reshape it to ({n}, 9))"),
        (box, {"cell_data": {"gmsh:physical": np.ones((len(box.tets), 2), dtype=int)}}, "'gmsh:physical' must be one integer a tet"),
    ]
    for mesh, data, problem in cases:
        with pytest.raises(ValueError, match="cannot write .*box.vtu: ") as error:
            write_mesh(path, mesh, **data)
        assert problem in str(error.value)
    assert path.read_bytes() == before
    huge = tmp_path / "huge.msh"
    with pytest.raises(ValueError, match="past the int64 a Gmsh file holds"):
        write_mesh(huge, box, point_data={"id": np.full(n, 2**63, dtype=np.uint64)})
    with pytest.raises(ValueError, match="point data name 'a b': a name is printable, without quotes or spaces"):
        write_mesh(huge, box, point_data={"a b": np.zeros(n)})
    with pytest.raises(ValueError, match="cannot write .*huge.msh: a tet refers to a vertex index outside"):
        write_mesh(huge, (box.vertices, box.tets + n))
    assert not huge.exists()
    # bool and float16 data (meshio had no such types: KeyError) are written as uint8 and float32
    write_mesh(path, box, point_data={"inside": np.ones(n, dtype=bool), "half": np.ones(n, dtype=np.float16)})
    back = meshio.read(path)
    assert back.point_data["inside"].dtype == np.uint8 and back.point_data["half"].dtype == np.float32
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.vtu"]


def test_data_written_to_gmsh_and_vtu_reads_back(tmp_path, box):
    # meshio wrote a Gmsh data value with repr(), under numpy 2 "np.float64(0.0)": read_mesh refused the file
    n = len(box.vertices)
    for name in ("box.msh", "box.vtu"):
        path = tmp_path / name
        temperature = np.linspace(0.0, 1.0, n)
        write_mesh(path, box, point_data={"T": temperature, "v": np.ones((n, 3))},
                   cell_data={"c": np.arange(len(box.tets), dtype=np.int64)})
        assert read_mesh(path).tets.shape == box.tets.shape
        np.testing.assert_array_equal(meshio.read(path).point_data["T"], temperature)
    write_mesh(tmp_path / "names.vtu", box, point_data={"von Mises": np.zeros(n)})  # (a space is fine in a VTU name)
    assert "von Mises" in meshio.read(tmp_path / "names.vtu").point_data


def test_a_read_only_file_and_a_long_name_are_written(tmp_path, box):
    # the mode of a read-only file was copied to the temporary file before writing it (Permission
    # denied, naming the temporary file, for a user other than root); the temporary file's name was
    # the target's plus 22 characters (File name too long at 250)
    long = tmp_path / ("x" * 250 + ".vtu")
    write_mesh(long, box)
    assert read_mesh(long).tets.shape == box.tets.shape
    path = tmp_path / "read-only.vtu"  # (as root, which ignores the mode, only its keeping is tested)
    write_mesh(path, box)
    path.chmod(0o444)
    write_mesh(path, (box.vertices * 2.0, box.tets))
    assert stat.S_IMODE(path.stat().st_mode) == 0o444
    np.testing.assert_allclose(read_mesh(path).vertices, box.vertices * 2.0)


@pytest.mark.parametrize("extension", [".vtu", ".msh", ".mesh"])
def test_convert_a_file_onto_itself(tmp_path, box, extension):
    path = tmp_path / f"box{extension}"
    write_mesh(path, box)
    assert main(["mesh", "convert", str(path), str(path)]) == 0
    back = read_mesh(path)
    np.testing.assert_array_equal(back.vertices, box.vertices)
    np.testing.assert_array_equal(back.tets, box.tets)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_write_keeps_permissions_and_links(tmp_path, box):
    # a new file gets the permissions of any new file, an old one keeps its own
    umask = os.umask(0o022)
    os.umask(umask)
    path = tmp_path / "box.vtu"
    write_mesh(path, box)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    path.chmod(0o640)
    write_mesh(path, box)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640

    # a symbolic link is written through
    link = tmp_path / "link.vtu"
    link.symlink_to(path.name)
    path.unlink()
    write_mesh(link, box)
    assert link.is_symlink() and path.is_file()
    np.testing.assert_array_equal(read_mesh(link).tets, box.tets)


# time series


def test_time_series_writes_frames_and_collection(tmp_path, box):
    model = viscera.make_model(box)
    ids = np.asarray(model.vertex_ids)
    times = [0.0, 0.01, 0.02]
    with TimeSeriesWriter(tmp_path / "run", name="block") as writer:
        for time_s in times:
            positions = np.asarray(model.rest_positions) + [0.0, 0.0, -time_s]
            writer.write(time_s, (positions, model.tets), point_data={"vertex_id": ids})

    # the collection lists every frame with its time
    root = ElementTree.parse(writer.pvd_path).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    datasets = root.findall("./Collection/DataSet")
    assert [float(d.get("timestep")) for d in datasets] == times
    assert len(list((tmp_path / "run").glob("block_*.vtu"))) == len(times)

    # each frame carries the vertex ids and its positions
    for time_s, dataset in zip(times, datasets):
        frame = meshio.read(tmp_path / "run" / dataset.get("file"))
        np.testing.assert_array_equal(frame.point_data["vertex_id"], ids)
        np.testing.assert_allclose(frame.points[:, 2], np.asarray(model.rest_positions)[:, 2] - time_s)


def test_write_state_and_changing_meshes(tmp_path, box):
    model = viscera.make_model(box)
    state = viscera.State(model)
    writer = TimeSeriesWriter(tmp_path)
    write_state(writer, model, state)
    frame = meshio.read(tmp_path / writer.frames[0][1])
    for name in ("vertex_id", "velocity", "displacement"):
        assert name in frame.point_data
    np.testing.assert_array_equal(frame.point_data["vertex_id"], model.vertex_ids)
    np.testing.assert_array_equal(frame.points, state.positions)

    # the mesh changes (a vertex inserted): the next frame has one point more, the old ids unchanged
    old_ids = np.array(model.vertex_ids)
    insert_centroid(model, state, 0)
    state.time += 1e-3
    write_state(writer, model, state)
    writer.close()
    second = meshio.read(tmp_path / writer.frames[1][1])
    assert len(second.points) == len(old_ids) + 1
    np.testing.assert_array_equal(second.point_data["vertex_id"][: len(old_ids)], old_ids)
    assert second.point_data["vertex_id"][-1] not in old_ids
    assert len(ElementTree.parse(tmp_path / "frames.pvd").getroot().findall("./Collection/DataSet")) == 2


def test_time_series_refuses_frames_without_vertex_ids(tmp_path, box):
    writer = TimeSeriesWriter(tmp_path)
    with pytest.raises(ValueError, match="vertex_id"):
        writer.write(0.0, box, point_data={})
    with pytest.raises(ValueError, match="vertex_id"):
        writer.write(0.0, box, point_data={"vertex_id": np.arange(len(box.vertices) - 1)})
    with pytest.raises(ValueError, match="vertex_id"):
        writer.write(0.0, box, point_data={"vertex_id": np.zeros(len(box.vertices))})
    writer.write(0.0, box, point_data={"vertex_id": np.arange(len(box.vertices))})
    with pytest.raises(ValueError, match="increase"):
        writer.write(0.0, box, point_data={"vertex_id": np.arange(len(box.vertices))})
    writer.close()
    with pytest.raises(ValueError, match="closed"):
        writer.write(1.0, box, point_data={"vertex_id": np.arange(len(box.vertices))})


# the viscera mesh verb


def test_cli_box_info_convert(tmp_path, capsys):
    box_file, msh_file, info_file = tmp_path / "box.vtu", tmp_path / "box.msh", tmp_path / "info.json"
    assert main(["mesh", "box", "--n", "2", "--layout", "five", "--out", str(box_file)]) == 0
    assert main(["mesh", "convert", str(box_file), str(msh_file)]) == 0
    capsys.readouterr()
    assert main(["mesh", "info", str(msh_file), "--json", str(info_file)]) == 0
    out = capsys.readouterr().out
    assert "vertices" in out and "springs" in out

    # the numbers agree with the mesh
    mesh = viscera.box(2, side=0.1, layout="five")
    tets = np.asarray(mesh.tets)
    edges = {tuple(sorted((t[i], t[j]))) for t in tets for i in range(4) for j in range(i + 1, 4)}
    info = json.loads(info_file.read_text())
    assert info["vertices"] == len(mesh.vertices) and info["tets"] == len(tets)
    assert info["springs"] == len(edges)
    assert info["volume_m3"] == pytest.approx(0.1**3, rel=1e-12)
    assert info["boundary_faces"] == len(mesh.boundary_faces())
    assert 0 < info["min_edge_m"] <= info["max_edge_m"]


def test_cli_combined(tmp_path):
    assert main(["mesh", "combined", "--n", "2", "--out", str(tmp_path / "c.mesh")]) == 0
    assert read_mesh(tmp_path / "c.mesh").volume() == pytest.approx(0.1**3, rel=1e-12)


@pytest.mark.parametrize(
    "argv",
    [
        ["mesh", "info", "/nonexistent"],
        ["mesh", "box", "--n", "0", "--out", "box.vtu"],
        ["mesh", "box", "--n", "2", "--out", "box.xyz"],
        ["mesh", "combined", "--n", "3", "--out", "c.vtu"],
    ],
)
def test_cli_user_errors_exit_2_with_one_line(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("viscera: error:")


def test_cli_process_exit_code():
    result = subprocess.run([sys.executable, "-m", "viscera", "mesh", "info", "/nonexistent"], capture_output=True, text=True)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "/nonexistent" in result.stderr


# surfaces (read_surface)


def surface_error(path):
    """The message of the error read_surface raises on path: one line, a ValueError naming path."""
    with pytest.raises(ValueError) as error:
        read_surface(path)
    assert_one_line(error, ValueError, path)
    return str(error.value)


def test_read_surface_obj_forms(tmp_path):
    # corners as i, i/t, i//n, i/t/n and negative (relative) indices; other statements ignored; an unused vertex kept
    path = tmp_path / "tet.obj"
    path.write_text("# a tet\nmtllib x.mtl\no tet\nv 0 0 0\nv 1 0 0 1.0\nv 0 1 0 0.5 0.5 0.5\nv 0 0 1\nv 9 9 9\n"
                    "vt 0 0\nvn 0 0 1\ng all\ns off\nusemtl skin\nf 2/1 3/1 4/1\nf 1//1 4//1 3//1\n"
                    "f 1/1/1 2/1/1 4/1/1\nf -5 -3 -4\nl 1 2\n")
    vertices, faces = read_surface(path)
    assert vertices.dtype == np.float64 and faces.dtype == np.int32
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [9, 9, 9]])
    np.testing.assert_array_equal(faces, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    assert viscera.check_surface(vertices, faces) == []
    assert viscera.enclosed_volume(vertices, faces) == pytest.approx(1 / 6)


@pytest.mark.parametrize("extension, options", [(".stl", {}), (".stl", {"binary": True}), (".off", {}), (".ply", {}),
                                                (".ply", {"binary": False})])
def test_read_surface_reads_what_meshio_writes(tmp_path, extension, options):
    vertices, faces = viscera.shapes.icosphere(0.05, 1)
    path = tmp_path / f"sphere{extension}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshio.write(path, meshio.Mesh(vertices, [("triangle", faces)]), **options)
    back_vertices, back_faces = read_surface(path)
    assert back_faces.shape == faces.shape and back_faces.dtype == np.int32
    # the same triangles (an STL's corners are merged again, perhaps in another order)
    np.testing.assert_allclose(np.sort(back_vertices[back_faces].reshape(-1, 3), axis=0),
                               np.sort(vertices[faces].reshape(-1, 3), axis=0), atol=1e-6)
    assert viscera.check_surface(back_vertices, back_faces) == []


def test_read_surface_errors(tmp_path):
    def obj(name, text):
        path = tmp_path / name
        path.write_text(text)
        return path

    assert "triangles only" in surface_error(obj("quad.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"))
    assert "line 4: face corner 4 refers to a vertex that is not defined" in surface_error(
        obj("range.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 4\n"))
    assert "face corner -4" in surface_error(obj("negative.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf -1 -2 -4\n"))
    assert "line 1: a vertex coordinate must be a number, got 'zero'" in surface_error(obj("word.obj", "v 0 zero 0\n"))
    assert "a vertex needs 3 coordinates" in surface_error(obj("short.obj", "v 0 0\n"))
    assert "a face corner must be a vertex number" in surface_error(obj("corner.obj", "v 0 0 0\nf a b c\n"))
    assert "no triangles" in surface_error(obj("points.obj", "v 0 0 0\n"))
    assert "non-finite coordinate" in surface_error(obj("nan.obj", "v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    assert "the file is empty" in surface_error(obj("empty.obj", ""))
    binary = tmp_path / "binary.obj"
    binary.write_bytes(b"v 0 0 0\n\xff\xfe\x00garbage\n")
    assert "binary data where text was expected" in surface_error(binary)
    assert "unknown extension" in surface_error(obj("surface.xyz", "1 2 3\n"))
    off = obj("quad.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert "line 7: a face of 4 vertices; read_surface wants triangles only" in surface_error(off)
    assert "truncated" in surface_error(obj("broken.off", "OFF\n4 1\n0 0 0\n"))
    assert "ends after 1 of the 4 vertices" in surface_error(obj("broken.off", "OFF\n4 1\n0 0 0 1 0\n"))
    assert "line 3: 4 numbers past the 4 vertices' 12 coordinates" in surface_error(
        obj("joined.off", "OFF\n4 1\n0 0 0 1 0 0 0 1 0 0 0 1 3 0 1 2\n"))
    coloured = "OFF\n4 1\n" + "".join(f"{v} 255 0 0\n" for v in ("0 0 0", "1 0 0", "0 1 0", "0 0 1")) + "3 0 1 2\n"
    assert ("its vertex lines hold 6 numbers, read as 3 #V coordinates: vertices with colours need COFF"
            in surface_error(obj("coloured.off", coloured)))  # (the first 2 vertex lines made the 4 vertices)
    assert "line 3: vertex 0 has 3 numbers; a COFF vertex has 6 or 7" in surface_error(
        obj("colourless.off", "COFF\n4 1\n0 0 0\n"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_surface(tmp_path / "missing.stl")


def test_read_surface_refuses_what_meshio_looped_on_misread_or_dropped(tmp_path):
    # found by an adversarial review: meshio's readers looped for ever at the end of a truncated OFF or
    # PLY header, allocated for a binary PLY's declared count (1e8 faces in 262 bytes: 650 MB, 20 s),
    # read an STL facet of 4 vertices as garbage triangles, and dropped data past an OFF's or PLY's counts
    def write(name, data):
        path = tmp_path / name
        path.write_bytes(data.encode() if isinstance(data, str) else data)
        return path

    tet = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
    faces = "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"
    cases = {
        "header.off": ("OFF\n", "ends after its header"),
        "comment.off": ("OFF\n# only a comment\n", "ends after its header"),
        "more.off": ("OFF\n4 1 0\n" + tet + faces, "line 8: more data after the 1 faces"),
        "header.ply": ("ply\n", "ends inside its header"),
        "counts.ply": ("ply\nformat ascii 1.0\nelement vertex 3\n", "ends inside its header"),
        "more.ply": ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                     "element face 3\nproperty list uchar int vertex_indices\nend_header\n" + tet + faces,
                     "more data after the last element"),
        "quads.stl": ("solid q\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\n"
                      "endloop\nendfacet\nendsolid q\n", "line 7, facet 0: a face of 4 vertices"),
        "junk.stl": ("solid q\nfoo 5 6 7\nendsolid q\n", "line 2: expected 'facet' or 'endsolid'"),
        "open.stl": ("solid q\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n", "truncated: it ends inside a facet"),
    }
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
              "property float z\nelement face 100000000\nproperty list uchar int vertex_indices\nend_header\n")
    huge = header.encode() + np.zeros(9, "<f4").tobytes() + bytes([3]) + np.array([0, 1, 2], "<i4").tobytes()
    for name, (data, expected) in {**cases, "huge.ply": (huge, "declares 100000000 records of at least 13 bytes, "
                                                                "but only 13 bytes follow")}.items():
        start = time.monotonic()
        assert expected in surface_error(write(name, data)), name
        assert time.monotonic() - start < 5.0, name  # (it looped, or took 20 s, before)
    # a byte-order mark before the first vertex: meshio's OBJ reader dropped that vertex, shifting every index
    vertices, triangles = read_surface(write("bom.obj", "\ufeffv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    assert len(vertices) == 3 and triangles.tolist() == [[0, 1, 2]]
    # an OFF face's colour (an index, RGB or RGBA) is read past, not taken for the next face
    vertices, triangles = read_surface(write("colour.off", "OFF\n4 2\n" + tet + "3 0 1 2 3\n3 0 1 3 0.5 0.5 0.5 1\n"))
    assert triangles.tolist() == [[0, 1, 2], [0, 1, 3]]


def _tet_surface_files():
    """name -> bytes of valid files of the tet (0,0,0) (1,0,0) (0,1,0) (0,0,1) that the first strict
    readers refused (a review with meshio, trimesh, plyfile, numpy-stl and hand-made files)."""
    points = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    header = ("ply\nformat {fmt} 1.0\n{comment}element vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
              "element face 4\nproperty list uchar int vertex_indices\n{extra}end_header\n")
    body = "".join("%g %g %g\n" % p for p in points)
    binary_points = np.array(points, "<f4").tobytes()
    binary_faces = b"".join(bytes([3]) + np.array(f, "<i4").tobytes() for f in faces)
    stl = "solid x\n" + "".join("facet normal 0 0 0\nouter loop\n" + "".join("vertex %g %g %g\n" % points[i] for i in f) +
                                "endloop\nendfacet\n" for f in faces) + "endsolid x\n"
    record = np.dtype([("n", "<f4", 3), ("c", "<f4", (3, 3)), ("a", "<u2")])
    facets = np.zeros(4, record)
    facets["c"] = np.array(points, "<f4")[np.array(faces)]
    binary_stl = (b"\0" * 80) + (4).to_bytes(4, "little") + facets.tobytes()
    obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    ascii_faces = "".join("3 %d %d %d\n" % f for f in faces)
    return {
        "utf8-comment.ply": (header.format(fmt="ascii", comment="comment Erstellt von J\u00fcrgen\n", extra="") + body
                             + ascii_faces).encode(),
        "long-comment.ply": (header.format(fmt="ascii", comment="comment " + "x" * 5000 + "\n", extra="") + body
                             + ascii_faces).encode(),
        "texcoord.ply": (header.format(fmt="ascii", comment="", extra="property list uchar float texcoord\n") + body
                         + "".join("3 %d %d %d 6 0 0 1 0 0 1\n" % f for f in faces)).encode(),
        "texcoord-binary.ply": header.format(fmt="binary_little_endian", comment="", extra="property list uchar float texcoord\n").encode()
        + binary_points + b"".join(bytes([3]) + np.array(f, "<i4").tobytes() + bytes([6]) + np.zeros(6, "<f4").tobytes() for f in faces),
        "trailing-newline.ply": header.format(fmt="binary_little_endian", comment="", extra="").encode() + binary_points
        + binary_faces + b"\n",
        "other-lists.ply": header.format(fmt="binary_big_endian", comment="", extra="element range_grid 2\nproperty list uchar int index\n").encode()
        + np.array(points, ">f4").tobytes() + b"".join(bytes([3]) + np.array(f, ">i4").tobytes() for f in faces)
        + bytes([1]) + np.array([7], ">i4").tobytes() + bytes([0]),
        "upper.stl": stl.upper().encode(),
        "bom.stl": b"\xef\xbb\xbf" + stl.encode(),
        "latin1-name.stl": stl.replace("solid x", "solid W\u00fcrfel").encode("latin-1"),
        "nan-normals.stl": stl.replace("facet normal 0 0 0", "facet normal -nan(ind) 1.#QNAN0 0").encode(),
        "no-endsolid.stl": stl.replace("endsolid x\n", "").encode(),
        "padded.stl": binary_stl + b"\n\0",
        "solid-header.stl": b"solid binary" + binary_stl[12:],
        # OFF's vertices are 3 #V numbers, however the lines are broken (the Geomview spec)
        "stream.off": ("OFF\n4 4 6\n0 0 0 1 0 0\n0 1\n0 0 0 1\n" + ascii_faces).encode(),
        "cr.obj": obj.replace("\n", "\r").encode(),
        "continued.obj": obj.replace("f 1 3 2", "f 1 \\\n3 2").encode(),
        "latin1-comment.obj": ("# von J\u00fcrgen\n" + obj).encode("latin-1"),
    }


@pytest.mark.parametrize("name", sorted(_tet_surface_files()))
def test_read_surface_reads_valid_files_the_first_strict_readers_refused(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(_tet_surface_files()[name])
    vertices, faces = read_surface(path)
    assert len(vertices) == 4 and len(faces) == 4
    assert viscera.enclosed_volume(vertices, faces) == pytest.approx(1 / 6)


def test_read_surface_refuses_malformed_plys_in_one_line(tmp_path):
    # each gave a traceback from the CLI or a message without the file's name
    base = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 4\nproperty list uchar int vertex_indices\n")
    for extra, problem in [("element face 1\nproperty int a\n", "declares element 'face' twice"),
                           ("element vertex 1\nproperty int a\n", "declares element 'vertex' twice"),
                           ("element material 2\n", "element 'material' has no properties")]:
        path = tmp_path / "bad.ply"
        path.write_text(base + extra + "end_header\n")
        assert problem in surface_error(path)
    path.write_text(base.replace("property float x", "property list uchar int x") + "end_header\n")
    assert "its vertices' property x is a list, not a number" in surface_error(path)


def test_read_surface_reads_the_shared_livers():
    meshes = DATA / "meshes"
    if not meshes.is_dir():
        reason = f"the shared data is missing: {meshes.resolve()} not found"
        print(reason)
        pytest.skip(reason)
    for name, counts in {"liver-smooth.obj": (2194, 4384), "liver.obj": (181, 274)}.items():
        vertices, faces = read_surface(meshes / name)
        assert (len(vertices), len(faces)) == counts
        assert np.all(np.isfinite(vertices))


def test_reads_in_several_threads_leave_the_process_streams_as_they_were(tmp_path):
    # read_mesh hides meshio's prints by swapping sys.stdout and sys.stderr, which are the process's:
    # four threads swapping them at once left sys.stdout pointing at a dead buffer (every later print
    # lost); the reads now take turns there
    import threading

    path = tmp_path / "mesh.vtk"
    path.write_text(legacy_vtk("4.2"))
    bad = tmp_path / "bad.vtk"
    bad.write_text(legacy_vtk("4.2").replace("1 2 3 4\n", "1 2 3 4294967300\n"))
    streams = (sys.stdout, sys.stderr)
    failures = []

    def reader():
        for _ in range(50):
            try:
                assert read_mesh(path).tets.shape == (2, 4)
                assert "int32" in read_error(bad)
            except BaseException as error:  # (reported below)
                failures.append(error)

    threads = [threading.Thread(target=reader) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures[0]
    assert (sys.stdout, sys.stderr) == streams
