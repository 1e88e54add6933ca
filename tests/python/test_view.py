# SPDX-License-Identifier: GPL-3.0-or-later
"""`viscera view`: a picture of a tet mesh or a time series, written without a display; its
mistakes are one line and exit code 2."""

import os
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

import viscera as vs
from viscera.io import TimeSeriesWriter, write_mesh, write_state
from viscera.view import boundary


def viscera(*args):
    env = dict(os.environ, MPLBACKEND="Agg")  # (no display here, whatever the machine has)
    return subprocess.run([sys.executable, "-m", "viscera", *args], capture_output=True, text=True, timeout=120, env=env)


@pytest.fixture
def files(tmp_path):
    """A time series of a sagging block (write_state), and a rest mesh with its displacement."""
    model = vs.make_model(vs.box(3), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    with TimeSeriesWriter(tmp_path / "series") as writer:
        for _ in range(3):
            write_state(writer, model, state)
            vs.step(model, state, vs.StepOptions(dt="auto"), n=100)
    rest, x = np.asarray(model.rest_positions), np.asarray(state.positions)
    write_mesh(tmp_path / "rest.vtu", (rest, np.asarray(model.tets)), point_data={"displacement": x - rest})
    bad = x.copy()
    bad[5] = np.nan
    write_mesh(tmp_path / "rest_nan.vtu", (rest, np.asarray(model.tets)), point_data={"displacement": bad - rest})
    return tmp_path


def test_the_boundary_is_the_faces_no_two_tets_share_outward():
    mesh = vs.box(3)
    faces = boundary(np.asarray(mesh.tets))
    assert sorted(map(tuple, np.sort(faces, axis=1))) == sorted(map(tuple, np.sort(np.asarray(mesh.boundary_faces()), axis=1)))
    x = np.asarray(mesh.vertices)
    a, b, c = (x[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", normals, (a + b + c) / 3 - x.mean(axis=0)) > 0)  # (a convex body)


@pytest.mark.parametrize("args", [["series/frames.pvd"], ["series/frames.pvd", "--time", "0.0"],
                                  ["rest.vtu", "--warp"], ["rest.vtu", "--field", "displacement"]])
def test_a_picture_is_written_without_a_display(files, args):
    out = files / "picture.png"
    run = viscera("view", str(files / args[0]), *args[1:], "--out", str(out))
    assert run.returncode == 0, run.stderr
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 300 and image.shape[1] > 300
    assert np.std(image[..., :3]) > 0.05  # a surface drawn, not a blank page


def test_a_series_picks_the_frame_at_or_before_the_time(files):
    first, last = files / "first.png", files / "last.png"
    assert viscera("view", str(files / "series/frames.pvd"), "--time", "0.0", "--out", str(first)).returncode == 0
    assert viscera("view", str(files / "series/frames.pvd"), "--out", str(last)).returncode == 0
    assert not np.array_equal(matplotlib.image.imread(first), matplotlib.image.imread(last))


@pytest.mark.parametrize("args, message", [
    (["series/frames.pvd"], "no display to show the picture on: give --out"),
    (["rest.vtu", "--out", "x.jpg"], "give a .png, .pdf or .svg file"),
    (["rest.vtu", "--field", "velocity", "--out", "x.png"], "no point array 'velocity' (it has displacement)"),
    (["rest_nan.vtu", "--warp", "--out", "x.png"], "point 5 is not finite"),
    (["series/frames.pvd", "--time", "-1", "--out", "x.png"], "before the first frame"),
    (["rest.vtu", "--time", "0", "--out", "x.png"], "--time applies to a time series"),
    (["missing.vtu", "--out", "x.png"], "no such file"),
])
def test_mistakes_exit_2_with_one_line(files, args, message):
    args = [str(files / a) if a.endswith((".vtu", ".pvd", ".png", ".jpg")) else a for a in args]
    run = viscera("view", *args)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], run.stderr
