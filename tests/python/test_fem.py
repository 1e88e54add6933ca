# SPDX-License-Identifier: GPL-3.0-or-later
"""Tests of the linear tetrahedral FEM reference (viscera.study.fem) against exact solutions."""

import itertools

import numpy as np
import pytest

import viscera
from viscera.study.fem import linear_fem_static

E, RHO, G = 3e4, 1000.0, 9.81  # Pa, kg/m^3, m/s^2


def tet_grid(shape, size):
    """A structured tet mesh of the box [0, lx] x [0, ly] x [0, lz] [m] with shape = (nx, ny, nz)
    cubes, each split into the 6 tets around its main diagonal (Kuhn); positively oriented."""
    nx, ny, nz = shape
    axes = [np.linspace(0.0, s, n + 1) for s, n in zip(size, shape)]
    vertices = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    index = np.arange(len(vertices)).reshape(nx + 1, ny + 1, nz + 1)
    tets = []
    for corner in itertools.product(range(nx), range(ny), range(nz)):
        for order in itertools.permutations(range(3)):
            path = [np.array(corner)]
            for axis in order:
                path.append(path[-1] + np.eye(3, dtype=int)[axis])
            tets.append([index[tuple(p)] for p in path])
    tets = np.array(tets)
    a, b, c, d = (vertices[tets[:, k]] for k in range(4))
    inverted = np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) < 0
    tets[inverted] = tets[inverted][:, [0, 1, 3, 2]]
    return vertices, tets.astype(np.int32)


def column_sag(vertices, tets, length):
    """FEM displacement of a body clamped at z = 0 under its own weight, nu = 0, with the exact 1-D
    solution u_z(z) = -(rho g / E) (L z - z^2 / 2) [m] at its vertices."""
    u = linear_fem_static(vertices, tets, E, 0.0, RHO, (0.0, 0.0, -G), vertices[:, 2] == 0.0)
    z = vertices[:, 2]
    return u, -(RHO * G / E) * (length * z - z**2 / 2)


def test_column_under_self_weight_matches_1d_solution():
    # with nu = 0 the 1-D bar solution is exact in 3-D: top displacement rho g L^2 / (2 E)
    length = 0.1
    vertices, tets = tet_grid((2, 2, 10), (0.02, 0.02, length))
    u, exact = column_sag(vertices, tets, length)
    top = vertices[:, 2] == length
    expected_top = RHO * G * length**2 / (2 * E)
    assert -u[top, 2].mean() == pytest.approx(expected_top, rel=0.01)
    # the whole profile, layer by layer (single nodes differ by a few percent: the Kuhn split's
    # diagonal shears the column slightly)
    z = vertices[:, 2]
    for level in np.unique(z):
        layer = z == level
        assert abs(u[layer, 2].mean() - exact[layer].mean()) < 0.005 * expected_top
    assert np.abs(u[:, 2] - exact).max() < 0.1 * expected_top


def test_column_converges_under_refinement():
    length = 0.1
    errors = []
    for n in (1, 2, 4):
        vertices, tets = tet_grid((n, n, 4 * n), (0.025, 0.025, length))
        u, exact = column_sag(vertices, tets, length)
        errors.append(np.abs(u[:, 2] - exact).max())
    assert errors[1] < errors[0] and errors[2] < errors[1]


@pytest.mark.parametrize("layout", ["bcc", "five"])
def test_block_of_the_study_under_self_weight(layout):
    # the study's default block (cube of side 0.1 m, base fixed) on the core's own meshes, nu = 0
    mesh = viscera.box(4, side=0.1, layout=layout)
    vertices, tets = np.asarray(mesh.vertices), np.asarray(mesh.tets)
    u, _ = column_sag(vertices, tets, 0.1)
    top = np.isclose(vertices[:, 2], 0.1)
    assert -u[top, 2].mean() == pytest.approx(RHO * G * 0.1**2 / (2 * E), rel=0.02)


def test_patch_uniform_traction_is_reproduced_exactly():
    # a distorted mesh of a cube on three symmetry rollers, pulled by a uniform traction t on its top
    # face: the exact field u = (-nu t x / E, -nu t y / E, t z / E) is linear, so P1 elements must
    # reproduce it to round-off on any mesh (the patch test)
    side, nu, traction = 0.1, 0.3, 50.0  # m, -, Pa
    vertices, tets = tet_grid((3, 3, 3), (side, side, side))
    interior = ((vertices > 1e-12) & (vertices < side - 1e-12)).all(axis=1)
    rng = np.random.default_rng(7)
    vertices[interior] += rng.uniform(-0.2, 0.2, (interior.sum(), 3)) * side / 3

    # consistent nodal forces: a third of t * area per vertex of each top triangle
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]])
    top = faces[np.isclose(vertices[faces, 2], side).all(axis=1)]
    areas = 0.5 * np.linalg.norm(np.cross(vertices[top[:, 1]] - vertices[top[:, 0]], vertices[top[:, 2]] - vertices[top[:, 0]]), axis=1)
    assert areas.sum() == pytest.approx(side**2)
    forces = np.zeros_like(vertices)
    np.add.at(forces[:, 2], top.ravel(), np.repeat(traction * areas / 3, 3))

    fixed = np.isclose(vertices, 0.0)  # u_x = 0 on x = 0, u_y = 0 on y = 0, u_z = 0 on z = 0
    u = linear_fem_static(vertices, tets, E, nu, RHO, (0.0, 0.0, 0.0), fixed, point_forces=forces)
    exact = vertices * np.array([-nu, -nu, 1.0]) * traction / E
    assert np.abs(u - exact).max() < 1e-8 * np.abs(exact).max()


def _bad(**change):
    """Arguments of a valid call on a small column, with some changed."""
    vertices, tets = tet_grid((1, 1, 2), (0.01, 0.01, 0.02))
    args = dict(vertices=vertices, tets=tets, young=E, poisson=0.3, density=RHO, gravity=(0.0, 0.0, -G),
                fixed_mask=vertices[:, 2] == 0.0)
    args.update({key: value(args) if callable(value) else value for key, value in change.items()})
    return args


def _inverted(args):
    tets = args["tets"].copy()
    tets[3] = tets[3][[0, 1, 3, 2]]
    return tets


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(poisson=0.5), "Poisson"),
        (dict(poisson=-1.0), "Poisson"),
        (dict(poisson=float("nan")), "Poisson"),
        (dict(young=0.0), "Young"),
        (dict(young=-3e4), "Young"),
        (dict(density=0.0), "density"),
        (dict(gravity=(0.0, -9.81)), "gravity"),
        (dict(fixed_mask=lambda a: np.zeros(len(a["vertices"]), bool)), "rigid"),
        (dict(fixed_mask=lambda a: a["fixed_mask"][:-1]), "fixed_mask"),
        (dict(fixed_mask=lambda a: a["fixed_mask"].astype(int)), "fixed_mask"),
        (dict(tets=_inverted), "tet 3"),
        (dict(tets=lambda a: np.where(a["tets"] == 5, 99, a["tets"])), "outside"),
        (dict(vertices=lambda a: np.where(np.arange(len(a["vertices"]))[:, None] == 2, np.nan, a["vertices"])), "vertex 2"),
        (dict(vertices=lambda a: np.vstack([a["vertices"], [[1.0, 1.0, 1.0]]]),
              fixed_mask=lambda a: np.append(a["vertices"][:, 2] == 0.0, False)), "no tet"),
        (dict(vertices=lambda a: a["vertices"][:, :2]), "vertices"),
    ],
)
def test_bad_input_raises_value_error(change, message):
    args = _bad(**change)
    with pytest.raises(ValueError, match=message):
        linear_fem_static(**args)
