# SPDX-License-Identifier: GPL-3.0-or-later
"""A linear-elastic reference: small-strain tetrahedral finite elements (scikit-fem).

The consistency study compares the static sag of the mass-spring model with that of a linear
isotropic elastic body of the same Young's modulus on the same mesh: P1 (linear, 4-node)
tetrahedra with three displacement components per vertex, body force density * gravity, and the
displacement held at zero at the fixed vertices. It does not depend on the viscera core.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg
import skfem
from skfem.models.elasticity import lame_parameters, linear_elasticity


def _check_inputs(vertices, tets, young, poisson, density, gravity, fixed_mask, point_forces):
    """Validated arrays, or ValueError naming what is wrong."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tets = np.asarray(tets)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise ValueError(f"vertices must be #V by 3 with #V >= 4, got shape {vertices.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError(f"vertex {int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])} has a non-finite coordinate")
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0 or not np.issubdtype(tets.dtype, np.integer):
        raise ValueError(f"tets must be #T by 4 integers with #T >= 1, got shape {tets.shape} of {tets.dtype}")
    if tets.min() < 0 or tets.max() >= len(vertices):
        bad = int(np.flatnonzero((tets < 0).any(axis=1) | (tets >= len(vertices)).any(axis=1))[0])
        raise ValueError(f"tet {bad} has a vertex index outside 0..{len(vertices) - 1}")
    unused = np.setdiff1d(np.arange(len(vertices)), tets)
    if len(unused):
        raise ValueError(f"vertex {int(unused[0])} belongs to no tet ({len(unused)} unused vertices)")
    a, b, c, d = (vertices[tets[:, k]] for k in range(4))
    volumes = np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0
    if (volumes <= 0).any():
        bad = int(np.flatnonzero(volumes <= 0)[0])
        raise ValueError(f"tet {bad} has non-positive signed volume {volumes[bad]:.3g} m^3 (inverted or degenerate)")
    if not (np.isfinite(young) and young > 0):
        raise ValueError(f"Young's modulus must be finite and > 0 Pa, got {young}")
    if not (np.isfinite(poisson) and -1.0 < poisson < 0.5):
        raise ValueError(f"Poisson ratio must lie in (-1, 0.5), got {poisson}")
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density must be finite and > 0 kg/m^3, got {density}")
    gravity = np.asarray(gravity, dtype=np.float64)
    if gravity.shape != (3,) or not np.isfinite(gravity).all():
        raise ValueError(f"gravity must be 3 finite numbers [m/s^2], got {gravity.tolist()}")
    fixed = np.asarray(fixed_mask)
    if fixed.dtype != bool or fixed.shape not in ((len(vertices),), (len(vertices), 3)):
        raise ValueError(f"fixed_mask must be a boolean array of shape (#V,) or (#V, 3) with #V = {len(vertices)}, "
                         f"got shape {fixed.shape} of {fixed.dtype}")
    if fixed.ndim == 1:
        fixed = np.repeat(fixed[:, None], 3, axis=1)
    if not fixed.any(axis=0).all():
        raise ValueError("fixed_mask holds no vertex in some direction: the body could move freely (rigid-body modes)")
    if point_forces is None:
        point_forces = np.zeros_like(vertices)
    point_forces = np.asarray(point_forces, dtype=np.float64)
    if point_forces.shape != vertices.shape or not np.isfinite(point_forces).all():
        raise ValueError(f"point_forces must be #V by 3 finite forces [N], got shape {point_forces.shape}")
    return vertices, tets.astype(np.int64), gravity, fixed, point_forces


def _solve_spd(matrix, rhs: np.ndarray) -> np.ndarray:
    """Solve the symmetric positive definite system: Jacobi-preconditioned conjugate gradients to a
    relative residual of 1e-10, falling back to a sparse direct solve if they stall."""
    inverse_diagonal = 1.0 / matrix.diagonal()
    jacobi = scipy.sparse.linalg.LinearOperator(matrix.shape, matvec=lambda r: inverse_diagonal * r)
    x, info = scipy.sparse.linalg.cg(matrix, rhs, rtol=1e-10, atol=0.0, maxiter=5000, M=jacobi)
    if info != 0:
        x = scipy.sparse.linalg.spsolve(matrix.tocsc(), rhs)
    return x


def linear_fem_static(
    vertices,
    tets,
    young: float,
    poisson: float,
    density: float,
    gravity,
    fixed_mask,
    *,
    point_forces=None,
) -> np.ndarray:
    """Static displacement [m] of a linear isotropic elastic body under its own weight.

    Small-strain linear elasticity on P1 tetrahedra, Lamé parameters from young and poisson.

    vertices: #V by 3 rest positions [m]; tets: #T by 4 vertex indices, positively oriented,
    every vertex in some tet. young: Young's modulus E [Pa] > 0; poisson: Poisson ratio nu in
    (-1, 0.5); density [kg/m^3] > 0; gravity: 3 components [m/s^2] (body force density * gravity).
    fixed_mask: #V booleans (the displacement is zero at these vertices) or #V by 3 booleans
    (zero in the marked components only, e.g. rollers on symmetry planes); every direction must
    be held somewhere. point_forces: optional #V by 3 nodal forces [N] added to the load, e.g.
    the consistent nodal forces of a surface traction.

    Returns the #V by 3 nodal displacements [m], in vertex order. Raises ValueError on bad input.
    """
    vertices, tets, gravity, fixed, point_forces = _check_inputs(
        vertices, tets, young, poisson, density, gravity, fixed_mask, point_forces
    )

    # the discretisation: P1 vector elements
    mesh = skfem.MeshTet(vertices.T.copy(), tets.T.copy())
    # (gradients are constant and the loads linear per tet: a one-point rule integrates both exactly)
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()), intorder=1)
    dofs = basis.nodal_dofs  # 3 by #V: dof index of component k at vertex i

    # stiffness and load
    lam, mu = lame_parameters(young, poisson)
    stiffness = skfem.asm(linear_elasticity(lam, mu), basis)

    @skfem.LinearForm
    def body_force(v, w):
        return density * (gravity[0] * v[0] + gravity[1] * v[1] + gravity[2] * v[2])

    load = skfem.asm(body_force, basis)
    load[dofs.T] += point_forces

    # dirichlet u = 0 on the fixed dofs, solve for the others
    free = np.ones(basis.N, dtype=bool)
    free[dofs.T[fixed]] = False
    u = np.zeros(basis.N)
    u[free] = _solve_spd(stiffness[free][:, free].tocsr(), load[free])
    if not np.isfinite(u).all():
        raise ValueError("the FEM system is singular: is the body held against every rigid-body motion?")
    return u[dofs].T.copy()
