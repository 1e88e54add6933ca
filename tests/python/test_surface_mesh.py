# SPDX-License-Identifier: GPL-3.0-or-later
"""The tet mesh of a closed surface (viscera.mesh_surface, CGAL Mesh_3) and ``viscera mesh surface``."""

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import viscera as vs
from viscera import shapes
from viscera.io import read_mesh, read_surface
from helpers import unsanitized_only

DATA = Path(__file__).parents[2] / "../shared/data"
LIVERS = ("liver-smooth.obj", "liver.obj")
SCALE = 0.03  # the livers' units to metres: about 19 cm long
EDGE = 0.015  # [m]: a coarse mesh, 9-15 thousand tets


def viscera(*args):
    return subprocess.run([sys.executable, "-m", "viscera", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def shared(name: str) -> Path:
    path = DATA / "meshes" / name
    if not path.exists():
        reason = f"the shared data is missing: {path.resolve()} not found"
        print(reason)
        pytest.skip(reason)
    return path


def checked(mesh, surface_volume: float, tolerance: float) -> vs.TetQuality:
    """Asserts what every mesh of a surface must be; returns its quality."""
    mesh.validate()
    vs.make_model(mesh)  # a model accepts it (no inverted or degenerate tet)
    assert mesh.volume() == pytest.approx(surface_volume, rel=tolerance)
    d = vs.delaunay_reproduction(mesh)
    assert d.all_tets and d.boundary, d  # a plain Delaunay triangulation of the vertices has every tet
    q = vs.tet_quality(mesh)
    assert 0.0 < q.min_dihedral_deg <= q.max_dihedral_deg < 180.0
    assert q.max_radius_edge <= 2.0 + 1e-9
    return q


# --- the shared livers


@pytest.mark.parametrize("name", LIVERS)
def test_liver_is_meshed_within_one_percent_of_its_volume(name):
    vertices, faces = read_surface(shared(name))
    vertices = vertices * SCALE
    # liver-smooth.obj has a small fold (7 pairs of crossing faces, near one point): refused unless allowed
    warnings = vs.check_surface(vertices, faces, allow_self_intersections=True)
    if name == "liver-smooth.obj":
        assert len(warnings) == 1 and "self-intersecting: 7 pairs of faces cross" in warnings[0]
        with pytest.raises(ValueError, match="self-intersecting"):
            vs.mesh_surface(vertices, faces, EDGE)
    else:
        assert warnings == []
    mesh = vs.mesh_surface(vertices, faces, EDGE, allow_self_intersections=True)
    surface_volume = vs.enclosed_volume(vertices, faces)
    assert 9e-4 < surface_volume < 1.2e-3  # m^3: an organ
    checked(mesh, surface_volume, 0.01)
    assert 1000 < len(mesh.tets) < 30000


@unsanitized_only("the command's run (30 s under a sanitizer) is left to the unsanitized suite; the "
                  "sanitized tests mesh the livers in process")
def test_mesh_surface_cli_on_a_liver_writes_the_numbers(tmp_path):
    path = shared("liver.obj")
    out, numbers = tmp_path / "liver.vtu", tmp_path / "liver.json"
    result = viscera("mesh", "surface", path, "--edge-length", EDGE, "--scale", SCALE, "--out", out, "--json", numbers)
    assert result.returncode == 0, result.stderr
    figures = json.loads(numbers.read_text())
    assert set(figures) == {"vertices", "tets", "volume", "surface_volume", "min_dihedral_deg", "max_dihedral_deg",
                            "max_radius_edge", "seconds"}
    mesh = read_mesh(out)
    assert (figures["vertices"], figures["tets"]) == (len(mesh.vertices), len(mesh.tets))
    assert figures["volume"] == pytest.approx(mesh.volume(), rel=1e-12)
    assert figures["volume"] == pytest.approx(figures["surface_volume"], rel=0.01)
    assert figures["max_radius_edge"] <= 2.0 + 1e-9 and 0 < figures["seconds"] < 20
    assert f"{figures['tets']} tets" in result.stdout and "dihedral" in result.stdout

    # another process makes the same mesh
    again = tmp_path / "again.vtu"
    assert viscera("mesh", "surface", path, "--edge-length", EDGE, "--scale", SCALE, "--out", again).returncode == 0
    second = read_mesh(again)
    np.testing.assert_array_equal(second.vertices, mesh.vertices)
    np.testing.assert_array_equal(second.tets, mesh.tets)

    # the fold of liver-smooth.obj: an error, or a warning when allowed
    smooth = shared("liver-smooth.obj")
    refused = viscera("mesh", "surface", smooth, "--edge-length", EDGE, "--scale", SCALE, "--out", out)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and "self-intersecting" in refused.stderr
    allowed = viscera("mesh", "surface", smooth, "--edge-length", EDGE, "--scale", SCALE, "--out", out,
                      "--allow-self-intersections")
    assert allowed.returncode == 0, allowed.stderr
    assert allowed.stderr.startswith("viscera: warning:") and "self-intersecting" in allowed.stderr


# --- generated surfaces


@pytest.mark.parametrize("name, surface, edge, tolerance", [
    ("sphere", shapes.icosphere(0.05, 3), 0.02, 0.02),
    ("bumpy blob", shapes.blob(0.05, subdivisions=3), 0.02, 0.02),
    ("thin ring (a 3 mm vessel)", shapes.torus(0.03, 0.003, 96, 12), 0.006, 0.04),
    ("cylinder with flat caps", shapes.cylinder(0.02, 0.08), 0.02, 0.02),
    ("cube", shapes.box_surface(0.1, 2), 0.03, 0.01),
])
def test_generated_surfaces(name, surface, edge, tolerance):
    vertices, faces = surface
    assert vs.check_surface(vertices, faces) == []
    mesh = vs.mesh_surface(vertices, faces, edge)
    checked(mesh, vs.enclosed_volume(vertices, faces), tolerance)


def test_an_edge_length_too_coarse_for_the_body_is_refused():
    # a 10 mm thick slab at 0.5 m edges: Mesh_3 kept 0.6 % of its volume (1 x 1 m at 0.3 m: 74 %),
    # and it passed without a word
    vertices, faces = shapes.box_surface(0.1, 1)
    vertices = vertices * [5.0, 5.0, 0.1]  # 0.5 x 0.5 x 0.01 m (finer edges pass: test_generated_surfaces)
    with pytest.raises(ValueError, match=r"the tet mesh holds [\d.]+ % of the 0.0025 m\^3 the surface encloses"):
        vs.mesh_surface(vertices, faces, 0.5)
    # a facet distance past the edge length is named too (the message blamed the edge length alone)
    cube, cube_faces = shapes.box_surface(0.1, 1)
    with pytest.raises(ValueError, match=r"use a smaller edge_length, or a facet_distance \(1e\+06 m\) below it"):
        vs.mesh_surface(cube, cube_faces, 0.03, facet_distance=1e6)


def test_sharp_creases_are_bevelled():
    # without protection of features a crease is cut: the boundary vertices lie on the faces of the
    # cube (within rounding), but its edges and corners are bevelled (examples/surface_meshes.py
    # measures the gap: 1.8 mm here, 3 facet distances), which costs a little volume
    vertices, faces = shapes.box_surface(0.1, 1)
    mesh = vs.mesh_surface(vertices, faces, 0.03)  # facet distance 0.6 mm
    x = np.asarray(mesh.vertices)
    on_surface = np.unique(np.asarray(mesh.boundary_faces()))
    assert np.min(np.abs(np.hstack([x[on_surface], 0.1 - x[on_surface]])), axis=1).max() < 1e-12
    assert np.all((x > -1e-12) & (x < 0.1 + 1e-12))
    assert 0.995e-3 < mesh.volume() < 1e-3


def test_mesh_surface_is_deterministic_and_the_options_count():
    vertices, faces = shapes.blob(0.05, subdivisions=3)
    a = vs.mesh_surface(vertices, faces, 0.02)
    b = vs.mesh_surface(vertices, faces, 0.02)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.tets, b.tets)
    coarse = vs.mesh_surface(vertices, faces, 0.02, facet_distance=0.002)
    assert len(coarse.tets) < len(a.tets)
    loose = vs.mesh_surface(vertices, faces, 0.02, radius_edge_bound=4.0)
    assert vs.tet_quality(loose).max_radius_edge <= 4.0 + 1e-9
    scaled = vs.mesh_surface(vertices * 100, faces, 0.02, scale=0.01)
    assert scaled.volume() == pytest.approx(a.volume(), rel=0.01)


def test_mesh_surface_releases_the_gil():
    import time

    vertices, faces = shapes.blob(0.05, subdivisions=3)
    thread = threading.Thread(target=vs.mesh_surface, args=(vertices, faces, 0.006))
    start = last = time.perf_counter()
    thread.start()
    longest = 0.0
    while thread.is_alive():
        now = time.perf_counter()
        longest, last = max(longest, now - last), now
    elapsed = time.perf_counter() - start
    thread.join()
    # a call that held the GIL would stop this loop from the start of the call (after one switch
    # interval, 5 ms) to its end; released, the loop waits only for the scheduler (the longest gap,
    # not a rate, so that other processes on the machine do not make it fail)
    assert elapsed > 0.05, f"the call took {elapsed:.3f} s: too short to tell"
    assert longest < 0.5 * elapsed, f"this thread stood still {longest:.3f} s of the call's {elapsed:.3f} s"


def test_options_and_arrays_are_checked():
    vertices, faces = shapes.icosphere(0.05, 1)
    for kwargs, option in [({"edge_length": 0.0}, "edge_length"), ({"edge_length": np.nan}, "edge_length"),
                           ({"edge_length": 1e-5}, "edge_length"), ({"radius_edge_bound": 1.0}, "radius_edge_bound"),
                           ({"facet_angle_deg": 45.0}, "facet_angle_deg"), ({"facet_distance": -1.0}, "facet_distance"),
                           ({"scale": 0.0}, "scale")]:
        arguments = {"edge_length": 0.02, **kwargs}
        with pytest.raises(ValueError, match=option):
            vs.mesh_surface(vertices, faces, **arguments)
    with pytest.raises(ValueError, match="faces must be integers"):
        vs.mesh_surface(vertices, faces.astype(float), 0.02)
    with pytest.raises(ValueError, match="3 columns"):
        vs.check_surface(vertices[:, :2], faces)


def test_quality_functions():
    a, b, c, d = [1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]
    assert vs.radius_edge_ratio(a, b, c, d) == pytest.approx(np.sqrt(6) / 4)
    q = vs.tet_quality(vs.TetMesh(np.array([a, b, d, c], float), [[0, 1, 2, 3]]))
    assert q.min_dihedral_deg == pytest.approx(np.degrees(np.arccos(1 / 3)))
    regular = {"min_dihedral_deg": np.degrees(np.arccos(1 / 3)), "max_dihedral_deg": np.degrees(np.arccos(1 / 3)),
               "max_radius_edge": np.sqrt(6) / 4}
    assert q.as_dict() == pytest.approx(regular)
    with pytest.raises(ValueError, match="3 real numbers"):
        vs.radius_edge_ratio(a, b, c, [0, 0])
    # per tet: its six dihedral angles and its circumcentre
    np.testing.assert_allclose(vs.dihedral_angles_deg(a, b, c, d), np.full(6, np.degrees(np.arccos(1 / 3))), rtol=1e-14)
    np.testing.assert_allclose(vs.circumcentre(a, b, c, d), [0, 0, 0], atol=1e-15)
    corner = vs.dihedral_angles_deg([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1])
    np.testing.assert_allclose(corner[:3], 90.0, rtol=1e-14)  # at the right-angled corner's edges
    np.testing.assert_allclose(vs.circumcentre([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]), [0.5, 0.5, 0.5], rtol=1e-14)
    assert not np.isfinite(vs.circumcentre([0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0])).all()  # flat
    for quality in (vs.dihedral_angles_deg, vs.circumcentre, vs.radius_edge_ratio):
        with pytest.raises(ValueError, match="d is not finite"):
            quality(a, b, c, [0, np.nan, 0])


# --- `viscera mesh surface` refuses bad surfaces in one line


def write_obj(path: Path, vertices, faces) -> Path:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in face) for face in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def tet_faces(offset=0):
    return [[offset + 1, offset + 2, offset + 3], [offset, offset + 3, offset + 2], [offset, offset + 1, offset + 3],
            [offset, offset + 2, offset + 1]]


CORNER = [[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]]


def bad_surfaces(tmp: Path) -> dict:
    """name -> (file, a phrase of the one-line error)."""
    sphere_v, sphere_f = shapes.icosphere(0.05, 1)
    nan = sphere_v.copy()
    nan[3, 2] = np.nan
    # two tets on one edge (four faces there), two tets through each other
    edge_v = CORNER + [[0, -0.05, 0], [0, 0, -0.05]]
    edge_f = tet_faces() + [[1, 4, 5], [0, 5, 4], [0, 1, 5], [0, 4, 1]]
    crossing_v = CORNER + [[p + 0.01 for p in q] for q in CORNER]
    empty = tmp / "empty.obj"
    empty.write_text("")
    points_only = tmp / "points.obj"
    points_only.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    quad = tmp / "quad.obj"
    quad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    flipped = sphere_f.copy()
    flipped[0] = flipped[0, [0, 2, 1]]
    return {
        "open": (write_obj(tmp / "open.obj", sphere_v, sphere_f[:-1]), "not closed"),
        "non-manifold": (write_obj(tmp / "edge.obj", edge_v, edge_f), "not manifold"),
        "self-intersecting": (write_obj(tmp / "crossing.obj", crossing_v, tet_faces() + tet_faces(4)),
                              "self-intersecting"),
        "inconsistently oriented": (write_obj(tmp / "flipped.obj", sphere_v, flipped), "not consistently oriented"),
        "empty file": (empty, "the file is empty"),
        "no faces": (points_only, "no triangles"),
        "quads": (quad, "triangles only"),
        "NaN coordinate": (write_obj(tmp / "nan.obj", nan, sphere_f), "non-finite coordinate"),
        "missing": (tmp / "missing.obj", "no such file"),
    }


@pytest.mark.parametrize("case", ["open", "non-manifold", "self-intersecting", "inconsistently oriented",
                                  "empty file", "no faces", "quads", "NaN coordinate", "missing"])
def test_bad_surfaces_exit_2_with_one_line(tmp_path, case):
    path, phrase = bad_surfaces(tmp_path)[case]
    result = viscera("mesh", "surface", path, "--edge-length", "0.02", "--out", tmp_path / "out.vtu")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("viscera: error: "), result.stderr
    assert phrase in lines[0] and str(path) in lines[0], lines[0]
    assert not (tmp_path / "out.vtu").exists()


@pytest.mark.parametrize("args, phrase", [
    (["--edge-length", "0"], "--edge-length"),
    (["--edge-length", "nan"], "--edge-length"),
    (["--edge-length", "1e-6"], "too small"),
    (["--edge-length", "1e-300"], "more than 5e+06 tets; use at least 0.00"),  # (it said "use at least inf m")
    (["--edge-length", "0.02", "--scale", "1e-300"], "across: outside"),  # (it said "degenerate faces")
    (["--edge-length", "0.02", "--radius-edge", "1.5"], "at least 2"),
    (["--edge-length", "0.02", "--scale", "-1"], "--scale"),
    (["--edge-length", "0.02", "--facet-distance", "1e-9"], "--facet-distance must be 0"),
])
def test_bad_options_exit_2_with_one_line(tmp_path, args, phrase):
    path = write_obj(tmp_path / "sphere.obj", *shapes.icosphere(0.05, 1))
    result = viscera("mesh", "surface", path, *args, "--out", tmp_path / "out.vtu")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and phrase in lines[0], result.stderr


def test_a_body_thinner_than_the_edge_length_is_sized_by_its_area():
    # a plate of 1 m x 1 m x 0.1 mm: its volume asked for 3e3 tets at 0.6 mm, and Mesh_3 ran for minutes
    vertices, faces = shapes.box_surface(1.0, 1)
    vertices = vertices * [1.0, 1.0, 1e-4]
    with pytest.raises(ValueError, match=r"its area 2.0004 m\^2 would make about 5.55667e\+07 tets, more than 5e\+06; "
                                         r"use at least 0.0020002 m"):
        vs.mesh_surface(vertices, faces, 0.0006)
