# SPDX-License-Identifier: GPL-3.0-or-later
"""The stiffness rules against linear elasticity: isotropic_fit, isotropic_fibres, the Poisson ratio's
volume term."""

import numpy as np
import pytest

import viscera as vs
from helpers import unsanitized_only
from viscera import shapes
from viscera.study.fem import linear_fem_static

E, D, G = 3.0e4, 1000.0, 9.81


def top_sag(model, mesh):
    """Static sag [m] of the vertex at the top-face centre (0.05, 0.05, 0.1)."""
    vertices = np.asarray(mesh.vertices)
    top = int(np.argmin(np.linalg.norm(vertices - [0.05, 0.05, 0.1], axis=1)))
    state = vs.State(model)
    assert vs.solve_static(model, state).converged
    return vertices[top, 2] - state.positions[top, 2], top


@pytest.mark.parametrize("layout", ["bcc", "five"])
@pytest.mark.parametrize("poisson", [0.25, 0.45])
def test_isotropic_fit_sags_as_the_linear_fem_on_the_same_mesh(layout, poisson):
    mesh = vs.box(4, layout=layout)
    base = np.abs(np.asarray(mesh.vertices)[:, 2]) < 1e-9
    sags = {}
    for rule in ("van_gelder", "isotropic_fit"):
        model = vs.make_model(mesh, material=vs.Material(D, E, poisson), stiffness=rule, fixed=base)
        sags[rule], top = top_sag(model, mesh)
    fem = -linear_fem_static(mesh.vertices, mesh.tets, E, poisson, D, (0, 0, -G), base)[top, 2]
    # measured: isotropic_fit 0.984-0.997 of the FEM; eq. 2 0.84-1.11 (the layout effect)
    assert sags["isotropic_fit"] == pytest.approx(fem, rel=0.03)
    assert abs(sags["van_gelder"] / fem - 1) > 0.05


def patch_deviation(mesh, rule, poisson, strain=1e-5):
    """The largest distance of an interior vertex from the affine map that holds the boundary, over
    the largest displacement, at equilibrium (no gravity)."""
    vertices = np.asarray(mesh.vertices)
    fixed = np.zeros(len(vertices), dtype=bool)
    fixed[np.unique(np.asarray(mesh.boundary_faces()))] = True
    model = vs.make_model(mesh, material=vs.Material(D, E, poisson), stiffness=rule, damping="none", gravity=(0, 0, 0),
                          fixed=fixed)
    a = strain * np.array([[1.0, 0.3, -0.2], [0.1, -0.5, 0.4], [0.2, 0.0, 0.8]])
    target = vertices + vertices @ a.T
    state = vs.State(model)
    state.positions = np.where(fixed[:, None], target, vertices)
    options = vs.StaticOptions()
    options.tolerance = 1e-10  # [N] (isotropic_fibres on a Mesh_3 mesh's slivers stalls at ~1e-11: F = Ds Dm^-1 rounds)
    assert vs.solve_static(model, state, options).converged
    return np.abs(state.positions - target)[~fixed].max() / np.abs(vertices @ a.T).max()


@pytest.mark.parametrize("poisson", [0.25, 0.45])
def test_patch_test_on_irregular_meshes(poisson):
    # an affine displacement of the boundary gives a uniform strain inside only if every tet has the
    # same tensor: eq. 2's tets differ (cubic, each in its own axes), isotropic_fit's nearly agree
    # (measured: at nu = 0.25 eq. 2 6-8 %, isotropic_fit 1.2-2 % of the displacement; at 0.45 2.3-4.4 %
    # against 0.5-1.1 %, the exact volume term carrying more)
    vertices, faces = shapes.box_surface(0.1, 1)
    for mesh in (vs.box(4), vs.combined(4), vs.mesh_surface(vertices, faces, 0.03)):
        eq2 = patch_deviation(mesh, "van_gelder", poisson)
        fit = patch_deviation(mesh, "isotropic_fit", poisson)
        assert fit < 0.5 * eq2, (len(mesh.tets), fit, eq2)
        # every tet of isotropic_fibres has the isotropic tensor: the patch test passes on any mesh (to
        # the solver's tolerance and the geometric nonlinearity of a 1e-5 strain)
        assert patch_deviation(mesh, "isotropic_fibres", poisson) < 1e-5
    # on the five layout every tet fits exactly (and eq. 2 passes too, by the layout's symmetry)
    five = vs.box(4, layout="five")
    assert patch_deviation(five, "isotropic_fit", poisson) < 1e-5
    assert patch_deviation(five, "van_gelder", poisson) < 1e-5


def test_the_rule_stores_its_tets_springs():
    mesh = vs.box(2)
    fit = vs.make_model(mesh, stiffness="isotropic_fit")
    assert fit.feature_stiffness.shape == (len(mesh.tets), 7)
    assert fit.feature_lengths.shape == (len(mesh.tets), 7)
    assert fit.tet_edge_stiffness.shape == (len(mesh.tets), 6)
    assert ((fit.fit_residuals >= 0) & (fit.fit_residuals < 1)).all()
    assert (fit.feature_stiffness >= 0).all() and (fit.stiffness >= 0).all()
    assert (fit.feature_lengths > 0).all()
    # a spring's k is the sum of its tets' shares
    shares = {}
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    for t, tet in enumerate(np.asarray(fit.tets)):
        for e, (a, b) in enumerate(edges):
            key = (min(tet[a], tet[b]), max(tet[a], tet[b]))
            shares[key] = shares.get(key, 0.0) + fit.tet_edge_stiffness[t, e]
    for s, (i, j) in enumerate(np.asarray(fit.springs)):
        assert fit.stiffness[s] == pytest.approx(shares[(i, j)], rel=1e-12)
    eq2 = vs.make_model(mesh)
    assert eq2.feature_stiffness.shape == (0, 7) and eq2.fit_residuals.shape == (0,)
    assert eq2.volume_modulus == 0.0
    soft = vs.make_model(mesh, material=vs.Material(poisson=0.45))
    lam, mu = E * 0.45 / (1.45 * 0.1), E / 2.9
    assert soft.volume_modulus == pytest.approx(lam - mu, rel=1e-12)
    assert soft.stiffness == pytest.approx(eq2.stiffness * 1.25 / 1.45, rel=1e-12)  # the springs carry mu


@pytest.mark.parametrize("poisson", [0.25, 0.45])
def test_isotropic_fibres_is_the_linear_fem_on_every_mesh(poisson):
    # linearised, isotropic_fibres is the P1 FEM of C(E, nu) on every mesh: at a small load the sag
    # equals the FEM's to the solver's tolerance, on the layouts where isotropic_fit fits exactly (five)
    # and where it does not (bcc's boundary layers, a Mesh_3 cube's tets: relative residuals 0.2-0.5)
    vertices, faces = shapes.box_surface(0.1, 1)
    mesh3 = vs.mesh_surface(vertices, faces, 0.03)
    for mesh in (vs.box(4), vs.box(4, layout="five"), mesh3):
        base = np.abs(np.asarray(mesh.vertices)[:, 2]) < 1e-9
        g = 0.01 * G  # (a strain of 3e-4: linear to 1e-4)
        model = vs.make_model(mesh, material=vs.Material(D, E, poisson), stiffness="isotropic_fibres",
                              damping="kelvin_voigt", gravity=(0, 0, -g), fixed=base)
        vertices_m = np.asarray(mesh.vertices)
        state = vs.State(model)
        options = vs.StaticOptions()
        options.tolerance = 1e-10
        assert vs.solve_static(model, state, options).converged
        fem = linear_fem_static(mesh.vertices, mesh.tets, E, poisson, D, (0, 0, -g), base)
        moved = np.abs(fem).max()
        assert np.abs((state.positions - vertices_m) - fem).max() < 2e-3 * moved, len(mesh.tets)
    fibres = vs.make_model(mesh3, stiffness="isotropic_fibres", damping="kelvin_voigt")
    assert fibres.fibre_stiffness.shape == (len(mesh3.tets), 6) and fibres.rest_frames.shape == (len(mesh3.tets), 9)
    assert (fibres.stiffness == 0).all() and fibres.fit_residuals.max() < 1e-12
    # each rule keeps its own per-tet arrays only
    assert fibres.feature_stiffness.shape == (0, 7) and fibres.tet_edge_stiffness.shape == (0, 6)
    fit = vs.make_model(mesh3, stiffness="isotropic_fit")
    assert fit.fibre_stiffness.shape == (0, 6) and fit.rest_frames.shape == (len(mesh3.tets), 9)
    volumes = np.asarray(fibres.tet_volumes)
    mu = E / 2.5
    assert fibres.fibre_stiffness == pytest.approx(np.repeat(2.5 * mu * volumes[:, None], 6, axis=1), rel=1e-12)
    assert fit.fit_residuals.max() > 0.1  # (where the fit is not exact)


def test_isotropic_fibres_refuses_the_spring_damping_rules():
    for damping in ("paloc", "critical", "paloc_literal"):
        with pytest.raises(ValueError, match="use kelvin_voigt"):
            vs.make_model(vs.box(2), stiffness="isotropic_fibres", damping=damping)


@pytest.mark.parametrize("mesh", ["box2", "five2"])
def test_mass_damping_damps_the_fundamental_mode_by_alpha_over_two_omega(mesh):
    # C = alpha M damps every mode of frequency w by zeta = alpha / (2 w), whatever the mesh
    from viscera.study import analysis

    alpha = 17.0
    model = vs.make_model(vs.box(2, layout="bcc" if mesh == "box2" else "five"), stiffness="isotropic_fibres",
                          damping="none", mass_damping=alpha, fixed=lambda x: x[:, 2] < 1e-9)
    assert model.options.mass_damping == alpha
    rest = np.asarray(model.rest_positions)
    top = int(np.argmin(np.linalg.norm(rest - [0.05, 0.05, 0.1], axis=1)))
    dt = float(vs.stable_dt(model, "symplectic_euler"))
    statics = vs.State(model)
    assert vs.solve_static(model, statics).converged
    t, x = vs.simulate(model, vs.State(model), vs.StepOptions(dt=dt), 0.4, probes=[top], sample_interval=2e-4)
    freq, fit = analysis.frequency(np.asarray(t), np.asarray(x)[:, 0, 2] - statics.positions[top, 2])
    zeta = analysis.damping_ratio(analysis.log_decrement(fit).value)
    assert zeta == pytest.approx(alpha / (4 * np.pi * freq.value), rel=0.03)


def test_mass_damping_is_checked():
    for bad in (-1.0, np.nan, 1e7):
        with pytest.raises(ValueError, match="mass_damping"):
            vs.make_model(vs.box(2), mass_damping=bad)


def test_poisson_ratio_is_checked():
    mesh = vs.box(2)
    for bad in (0.2, 0.5, np.nan, 0.6):
        with pytest.raises(ValueError, match="Poisson ratio"):
            vs.make_model(mesh, material=vs.Material(poisson=bad))
    with pytest.raises(ValueError, match="takes no Poisson ratio"):
        vs.make_model(mesh, material=vs.Material(poisson=0.3), stiffness="constant", constant_stiffness=10.0)


@unsanitized_only("numerical: whole runs of every integrator, 23-30 s each under ASan, whose kernels the ASan ctest runs")
def test_the_volume_term_is_in_the_stable_step_and_every_integrator():
    mesh = vs.box(2)
    base = lambda x: x[:, 2] < 1e-9  # noqa: E731
    steps = {nu: vs.make_model(mesh, material=vs.Material(poisson=nu), stiffness="isotropic_fit", damping="none",
                               fixed=base).dt_undamped for nu in (0.25, 0.45, 0.49)}
    assert steps[0.49] < steps[0.45] < steps[0.25]
    # near incompressible, undamped, at the automatic step: bounded
    model = vs.make_model(mesh, material=vs.Material(poisson=0.49), stiffness="isotropic_fit", damping="none", fixed=base)
    state = vs.State(model)
    vs.step(model, state, vs.StepOptions(), n=4000)
    e = vs.energy(model, state)
    assert np.isfinite(e.total) and e.kinetic + e.elastic < 10 * abs(e.gravitational - vs.energy(model, vs.State(model)).gravitational)
    # each integrator comes to the static equilibrium of the same forces
    static = vs.State(model)
    assert vs.solve_static(model, static).converged
    for integrator, dt in (("implicit_euler", 2e-3), ("implicit_damping", None)):
        damped = vs.make_model(mesh, material=vs.Material(poisson=0.45), stiffness="isotropic_fit",
                               damping="kelvin_voigt", fixed=base)
        reference = vs.State(damped)
        vs.solve_static(damped, reference)
        state = vs.State(damped)
        options = vs.StepOptions(integrator=integrator, dt=dt) if dt else vs.StepOptions(integrator=integrator)
        vs.simulate(damped, state, options, 2.0, [0], 0.5)
        assert np.abs(state.positions - reference.positions).max() < 0.02 * np.abs(reference.positions - damped.rest_positions).max()


@unsanitized_only("numerical: whole runs of every integrator, 23-30 s each under ASan, whose kernels the ASan ctest runs")
@pytest.mark.parametrize("poisson", [0.25, 0.45])
def test_isotropic_fibres_in_every_integrator(poisson):
    # each integrator, at its automatic step (implicit Euler at 2 ms), comes to the static equilibrium
    # of the fibres' forces (measured: within 1e-7 of the displacement after 2 s)
    mesh = vs.box(2)
    model = vs.make_model(mesh, material=vs.Material(poisson=poisson), stiffness="isotropic_fibres",
                          damping="kelvin_voigt", fixed=lambda x: x[:, 2] < 1e-9)
    reference = vs.State(model)
    assert vs.solve_static(model, reference).converged
    moved = np.abs(reference.positions - model.rest_positions).max()
    for integrator, dt in (("symplectic_euler", None), ("implicit_damping", None), ("implicit_euler", 2e-3)):
        state = vs.State(model)
        options = vs.StepOptions(integrator=integrator, dt=dt) if dt else vs.StepOptions(integrator=integrator)
        vs.simulate(model, state, options, 2.0, [0], 0.5)
        assert np.abs(state.positions - reference.positions).max() < 1e-4 * moved, integrator


def test_a_flattened_tets_step_does_not_stiffen_as_two_opposite_edges_turn_parallel():
    # one tet at rest, no damping or gravity, deformed so that two opposite edges (0-2 and 1-3) are nearly
    # parallel (V / V0 = 0.0085 down, not inverted), then one step at stable_dt. van_gelder: the energy
    # x1.17 (symplectic Euler's error at the limit, from a large deformation), isotropic_fibres x0.89;
    # isotropic_fit x4.8 (its heights, measured as distances, stiffen the flat tet) at every eps. While it
    # measured the distance between the two edges as 6 V / |a x b| too, whose gradient grows as
    # 1 / |a x b|, it gave x13.8 at eps 0.1 (vertices at 22 m/s), more as eps shrinks; now that distance
    # is measured along its material line (feature_edges.hpp)
    side = 0.01
    rest = np.array([[0, 0, 0], [side, 0, 0], [side / 2, side * np.sqrt(3) / 2, 0],
                     [side / 2, side * np.sqrt(3) / 6, side * np.sqrt(2 / 3)]])
    mesh = vs.TetMesh(rest, np.array([[0, 1, 2, 3]]))
    h = 0.6 * side
    factors = {}
    for rule in ("van_gelder", "isotropic_fit", "isotropic_fibres"):
        model = vs.make_model(mesh, material=vs.Material(density=1000.0, young=3e4), stiffness=rule,
                              damping="none", gravity=(0, 0, 0))
        for eps in (1e-1, 1e-2, 1e-3):
            state = vs.State(model)
            state.positions = np.array([[0, 0, 0], [0, h, 0.2 * side], [side, 0, 0], [side, h, (0.2 - eps) * side]])
            before = vs.energy(model, state).total
            vs.step(model, state, vs.StepOptions(dt=vs.stable_dt(model)))
            factors.setdefault(rule, []).append(vs.energy(model, state).total / before)
    assert max(factors["van_gelder"]) < 2.0 and max(factors["isotropic_fibres"]) < 2.0, factors
    fit = factors["isotropic_fit"]
    assert max(fit) < 1.1 * min(fit) and max(fit) < 10.0, factors
