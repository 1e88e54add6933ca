# SPDX-License-Identifier: GPL-3.0-or-later
"""One mesh check shared by make_model, `viscera mesh convert` and `viscera mesh info` (item 12):
the same meshes are refused by all three with the same message, or accepted by all three with the
same warning."""

import subprocess
import sys
import warnings

import meshio
import numpy as np
import pytest

import viscera as vs

CORNER = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def non_manifold():
    # three tets on the face (0, 1, 2): two above it, one below
    vertices = np.vstack([CORNER[:3], [[0.2, 0.2, 1.0], [0.2, 0.2, -1.0], [0.3, 0.3, 0.5]]])
    return vertices, np.array([[0, 1, 2, 3], [0, 2, 1, 4], [0, 1, 2, 5]])


def duplicate_tet():
    vertices = np.vstack([CORNER, [[1.0, 1.0, 1.0]]])
    return vertices, np.array([[0, 1, 2, 3], [1, 2, 3, 4][::-1], [0, 1, 2, 3]])


def overlapping_pieces():
    # two tets apart in the index space, one inside the other's space
    return np.vstack([CORNER, CORNER * 0.5 + 0.1]), np.array([[0, 1, 2, 3], [4, 5, 6, 7]])


def folded():
    # two tets on the same side of their shared face
    vertices = np.vstack([CORNER, [[0.1, 0.1, 0.5]]])
    return vertices, np.array([[0, 1, 2, 3], [0, 2, 1, 4][::-1]])


def cracked():
    # two tets that touch along a face through two copies of its vertices
    vertices = np.vstack([CORNER, CORNER[1:], [[1.0, 1.0, 1.0]]])
    return vertices, np.array([[0, 1, 2, 3], [4, 6, 5, 7]])


def two_pieces():
    return np.vstack([CORNER, CORNER + 5.0]), np.array([[0, 1, 2, 3], [4, 5, 6, 7]])


ERRORS = [
    (non_manifold, "shared by 3 tets"),
    (duplicate_tet, "same vertices"),
    (overlapping_pieces, "overlap"),
    (folded, "same side"),
]
WARNINGS = [
    (cracked, "coincide", {}),
    (two_pieces, "no fixed vertex", {"fixed": [0]}),
]


def orient(vertices, tets):
    """Swaps two corners of the negatively oriented tets (the fixtures name corners, not orientation)."""
    a, b, c, d = (vertices[tets[:, k]] for k in range(4))
    negative = np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) < 0
    tets = tets.copy()
    tets[negative, 2:] = tets[negative][:, [3, 2]]
    return vertices, tets.astype(np.int32)


def write(path, vertices, tets):
    meshio.write(path, meshio.Mesh(vertices, [("tetra", tets)]))
    return str(path)


def viscera(*args):
    return subprocess.run([sys.executable, "-m", "viscera", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("make, message", ERRORS, ids=[m.__name__ for m, _ in ERRORS])
def test_every_entry_point_refuses_the_same_meshes(make, message, tmp_path):
    vertices, tets = orient(*make())
    with pytest.raises(ValueError, match=message):
        vs.make_model(vs.TetMesh(vertices, tets))
    with pytest.raises(ValueError, match=message):
        vs.check_mesh(vs.TetMesh(vertices, tets))
    path = write(tmp_path / "in.vtu", vertices, tets)
    for args in (["mesh", "info", path], ["mesh", "convert", path, str(tmp_path / "out.vtu")]):
        result = viscera(*args)
        assert result.returncode == 2 and message in result.stderr, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.vtu").exists()


@pytest.mark.parametrize("make, message, fields", WARNINGS, ids=[m.__name__ for m, _, _ in WARNINGS])
def test_every_entry_point_warns_about_the_same_meshes(make, message, fields, tmp_path):
    vertices, tets = orient(*make())
    with pytest.warns(vs.MeshWarning, match=message):
        model = vs.make_model(vs.TetMesh(vertices, tets), **fields)
    assert model.n_vertices == len(vertices)
    if not fields:  # the CLI knows nothing of fixed vertices: only mesh-level warnings there
        assert any(message in w for w in vs.check_mesh(vs.TetMesh(vertices, tets)))
        path = write(tmp_path / "in.vtu", vertices, tets)
        for args in (["mesh", "info", path], ["mesh", "convert", path, str(tmp_path / "out.vtu")]):
            result = viscera(*args)
            assert result.returncode == 0 and "warning" in result.stderr and message in result.stderr, result.stderr


def test_a_clean_mesh_gets_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
        vs.make_model(vs.combined(2))
    assert vs.check_mesh(vs.box(3)) == []


@pytest.mark.parametrize("shift", [0.0, float(np.spacing(0.1))])
def test_a_crack_is_found_even_where_its_copies_differ_by_round_off(shift):
    # the copies were compared as neighbours in lexicographic order: the other vertices of the plane
    # x = 0.1 sort between them once they differ by one unit in the last place, and no warning came
    a = vs.box(2, side=0.1)
    va, ta = np.asarray(a.vertices), np.asarray(a.tets)
    vertices = np.vstack([va, va + [0.1 + shift, 0, 0]])
    tets = np.vstack([ta, ta + len(va)])
    (warning,) = vs.check_mesh(vs.TetMesh(vertices, tets), np.flatnonzero(vertices[:, 2] < 1e-9))
    on_the_plane = int(np.sum(np.abs(va[:, 0] - 0.1) < 1e-12))  # each with its copy
    assert "share no tet" in warning and f"({on_the_plane} such pairs" in warning


def test_two_corners_of_one_tet_at_the_same_point_are_not_called_a_crack():
    # "vertices 0 and 3 coincide ... but share no tet": they share tet 0
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1e-15]])
    warnings = vs.check_mesh(vs.TetMesh(vertices, [[0, 1, 2, 3]]), [0])  # (and the round-off of its edge)
    assert any("of one tet coincide" in w for w in warnings) and not any("share no tet" in w for w in warnings)


def test_a_body_far_from_the_origin_is_warned_of_its_round_off():
    # 1e12 m out, a box sagged 1.4 times as far as at the origin, without a word
    box = vs.box(4)
    assert vs.check_mesh(vs.TetMesh(np.asarray(box.vertices) + 1e6, box.tets)) == []
    (warning,) = vs.check_mesh(vs.TetMesh(np.asarray(box.vertices) + 1e12, box.tets))
    assert "round-off" in warning and "near the origin" in warning
