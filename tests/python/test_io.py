# SPDX-License-Identifier: GPL-3.0-or-later
"""Tests of mesh files and time series (viscera.io) and of the ``viscera mesh`` verb."""

import json
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import meshio
import numpy as np
import pytest

import viscera
from helpers import insert_centroid
from viscera.cli import main
from viscera.io import TimeSeriesWriter, read_mesh, write_mesh, write_state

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


def test_liver_surface_has_no_tets():
    liver = DATA / "meshes" / "liver.obj"
    if not liver.exists():
        reason = f"the shared data is missing: {liver.resolve()} not found"
        print(reason)
        pytest.skip(reason)
    with pytest.raises(ValueError, match="no tetrahedra.*triangle"):
        read_mesh(liver)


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
