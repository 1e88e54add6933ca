# SPDX-License-Identifier: GPL-3.0-or-later
"""The Python API: views, errors, the README example, the GIL, the mesh-change path."""

import threading

import numpy as np
import pytest

import viscera as vs
from helpers import insert_centroid, run_python


def block(n=2, **fields):
    return vs.make_model(vs.box(n), fixed=lambda x: x[:, 2] < 1e-9, **fields)


def test_readme_example_sags_under_gravity():
    # the README's example
    mesh = vs.box(4, side=0.1)
    model = vs.make_model(mesh, material=vs.Material(density=1000.0, young=3e4), gravity=(0, 0, -9.81),
                          fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    top = int(np.argmin(np.linalg.norm(model.rest_positions - [0.05, 0.05, 0.1], axis=1)))
    vs.step(model, state, vs.StepOptions(dt="auto"), n=2000)
    assert 0.09 < state.positions[top, 2] < 0.1
    assert state.time == pytest.approx(2000 * vs.stable_dt(model))


def test_views_share_memory_and_writes_move_the_body():
    model = block()
    state = vs.State(model)
    a, b = state.positions, state.positions
    assert np.shares_memory(a, b)
    assert a.shape == (model.n_vertices, 3) and a.dtype == np.float64
    a[:, 0] += 0.01  # through the view
    assert np.allclose(state.positions[:, 0] - model.rest_positions[:, 0], 0.01)
    state.external_forces[5] = (0.0, 0.0, 1.0)
    assert state.external_forces[5, 2] == 1.0
    assert model.springs.shape == (model.n_springs, 2) and model.springs.dtype == np.int32
    with pytest.raises(ValueError):
        model.masses[0] = 1.0  # model arrays are read-only
    assert model.masses.sum() == pytest.approx(1000.0 * 0.1**3, rel=1e-12)


def test_views_go_stale_after_a_mesh_change_and_raise():
    mesh = vs.box(2)
    model = vs.make_model(mesh, fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    vs.step(model, state, vs.StepOptions(), n=100)
    old_positions, old_masses = state.positions, model.masses
    escaped = np.asarray(old_positions)  # a plain array over the same memory
    before = escaped.copy()
    n = model.n_vertices
    state.external_forces[mesh.tets[0]] = (0.0, 0.0, 1.0)
    insert_centroid(model, state, 0)  # interpolated from the corners of tet 0
    with pytest.raises(vs.StaleViewError, match="read the attribute again"):
        old_positions[0]
    with pytest.raises(vs.StaleViewError):
        old_masses.sum()
    with pytest.raises(vs.StaleViewError):
        old_positions += 1.0
    assert np.array_equal(escaped, before)  # the old memory is still there, unchanged
    assert np.allclose(state.positions[n], before[mesh.tets[0]].mean(axis=0))
    assert np.array_equal(state.positions[:n], before)
    assert state.external_forces.sum() == pytest.approx(4.0)  # no force created by interpolation
    assert model.vertex_ids[n] == n and np.array_equal(model.vertex_ids[:n], np.arange(n))
    model.validate()
    vs.step(model, state, vs.StepOptions(), n=10)


def test_views_survive_a_reset_and_slices_stay_views():
    model = vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    positions = state.positions
    vs.step(model, state, vs.StepOptions(), n=50)
    vs.reset(model, state)
    positions[:, 0] += 0.01  # still the state's memory after reset
    assert np.allclose(state.positions[:, 0], model.rest_positions[:, 0] + 0.01)
    column = positions[:, 2]
    assert isinstance(column, vs.View) and np.shares_memory(column, state.positions)
    picked = positions[[0, 1]]  # fancy indexing copies: a plain array
    assert not isinstance(picked, vs.View)
    same = positions
    same += 0.0
    assert same is positions  # in-place arithmetic keeps the view


@pytest.mark.parametrize("fields, message", [
    ({"material": vs.Material(density=0.0)}, "density"),
    ({"material": vs.Material(density=1000.0, young=-3.0)}, "Young"),
    ({"material": vs.Material(density=float("nan"))}, "density"),
    ({"stiffness": "hooke"}, "unknown stiffness rule 'hooke'"),
    ({"damping": "paloc3"}, "unknown damping rule"),
    ({"reference_length": 0.0}, "reference_length"),
    ({"color": "red"}, "unknown model option 'color'"),
])
def test_bad_model_input_raises_value_error(fields, message):
    with pytest.raises(ValueError, match=message):
        vs.make_model(vs.box(2), **fields)


@pytest.mark.parametrize("stiffness", ["van_gelder", "isotropic_fit"])
def test_a_material_beyond_the_range_of_double_is_refused(stiffness):
    # every parameter finite, but the stiffest Gershgorin row overflows: no stable step (the fuzzer
    # found a NaN one accepted, with isotropic_fit and a fixed vertex)
    with pytest.raises(ValueError, match="beyond the range of double"):
        vs.make_model(vs.box(2), material=vs.Material(young=1e307), stiffness=stiffness, fixed=lambda x: x[:, 2] < 1e-9)


def test_bad_meshes_raise_value_error():
    mesh = vs.box(2)
    vertices = mesh.vertices.copy()
    vertices[3, 1] = np.nan
    with pytest.raises(ValueError, match="vertex 3 has a non-finite coordinate"):
        vs.make_model(vs.TetMesh(vertices, mesh.tets))
    tets = mesh.tets.copy()
    tets[7, [0, 1]] = tets[7, [1, 0]]
    with pytest.raises(ValueError, match="tet 7 .* inverted"):
        vs.make_model(vs.TetMesh(mesh.vertices, tets))
    tets = mesh.tets.copy()
    tets[2, 0] = 10**6
    with pytest.raises(ValueError, match="out of range"):
        vs.make_model(vs.TetMesh(mesh.vertices, tets))
    with pytest.raises(ValueError, match="vertex 59 is used by no tet"):
        vs.make_model(vs.TetMesh(np.vstack([mesh.vertices, [[1.0, 1.0, 1.0]]]), mesh.tets))
    with pytest.raises(ValueError, match="fixed vertex index"):
        vs.make_model(mesh, fixed=[10**6])
    with pytest.raises(ValueError, match="fixed mask"):
        vs.make_model(mesh, fixed=np.ones(3, dtype=bool))


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan")])
def test_bad_time_step_raises_value_error(dt):
    model = block()
    state = vs.State(model)
    with pytest.raises(ValueError, match="dt must be finite and positive"):
        vs.step(model, state, vs.StepOptions(dt=dt))


def test_bad_step_options_raise_value_error():
    with pytest.raises(ValueError, match="'auto'"):
        vs.StepOptions(dt="fast")
    with pytest.raises(ValueError, match="'auto'"):
        vs.StepOptions(dt=[1])
    model = block()
    state = vs.State(model)
    for bad in ({"max_cg_iterations": 0}, {"cg_tolerance": -1.0}, {"cg_tolerance": float("nan")},
                {"max_newton_iterations": 0}, {"newton_tolerance": float("nan")}):
        with pytest.raises(ValueError, match="must be"):
            vs.step(model, state, vs.StepOptions(integrator="implicit_euler", **bad))
    with pytest.raises(ValueError, match="another model"):
        vs.step(vs.make_model(vs.box(3)), state, vs.StepOptions())
    with pytest.raises(ValueError, match="too many"):
        vs.simulate(model, state, vs.StepOptions(), 1.0, [0], 1e-12)
    with pytest.raises(ValueError, match="0/1 mask"):
        vs.make_model(vs.box(2), fixed=lambda x: (x[:, 2] < 1e-9).astype(int))
    with pytest.raises(ValueError, match="unknown integrator 'rk4'"):
        vs.StepOptions(integrator="rk4")


def test_constant_rules_take_their_scales_from_the_reference_box():
    model = block(4, stiffness="constant", damping="constant")
    reference = vs.make_model(vs.box(4))  # van_gelder + paloc on the n = 4 box of the same cube
    assert np.allclose(model.stiffness, reference.stiffness.mean(), rtol=1e-12)
    assert np.allclose(model.damping, reference.damping.mean(), rtol=1e-12)
    inverse = block(4, stiffness="inverse_length")
    assert inverse.stiffness.mean() == pytest.approx(reference.stiffness.mean(), rel=1e-12)


def test_step_releases_the_gil():
    # while one call of step() runs in a thread, this thread runs Python, and reads the state's time
    # between two of its steps, only if the GIL is released (a call that held it would let this loop
    # run only once it had ended). Reading the time takes the state's lock, for which the stepping
    # thread competes: how many middle values show depends on the scheduler (and on a sanitizer's
    # slowdown), so one is enough, and the loop's own count is not asserted.
    model = block(8)
    state = vs.State(model)
    options = vs.StepOptions()
    n = 3000
    thread = threading.Thread(target=vs.step, args=(model, state, options, n))
    seen = set()
    thread.start()
    while thread.is_alive():
        seen.add(state.time)
    thread.join()
    final = state.time
    assert final == pytest.approx(n * vs.stable_dt(model))
    assert {t for t in seen if 0.0 < t < final}


def test_simulate_records_probes_and_statics_agree_with_dynamics():
    model = block(4)
    top = int(np.argmin(np.linalg.norm(model.rest_positions - [0.05, 0.05, 0.1], axis=1)))
    times, positions = vs.simulate(model, vs.State(model), vs.StepOptions(), 3.0, [top, 0], 1e-2)
    assert positions.shape == (len(times), 2, 3)
    assert times[0] == 0.0 and times[-1] == pytest.approx(3.0, abs=2e-3)
    static = vs.State(model)
    info = vs.solve_static(model, static)
    assert info.converged
    assert positions[-1, 0, 2] == pytest.approx(static.positions[top, 2], abs=1e-6)
    e = vs.energy(model, static)
    assert e.kinetic == 0.0 and e.elastic > 0.0


# --- hardening: state-model binding, indices, options, masks, stale views (items 2, 3, 8, 9, 10)

def test_a_state_is_bound_to_its_own_model_even_at_equal_sizes():
    # item 2: every model started at the same topology counter, so a state of one model passed the
    # check of another of the same vertex count, and a step wrote past the end of its spring arrays
    from helpers import split_edge_at_midpoint, split_tet_at_centroid

    mesh = vs.box(2)
    tets_on = [sum(1 for row in mesh.tets if i in row and j in row) for i, j in mesh.edges()]
    i, j = mesh.edges()[int(np.argmax(tets_on))]  # an interior edge: splitting it adds the most springs
    fewer = vs.make_model(split_tet_at_centroid(mesh, 0))   # +1 vertex, +4 springs
    more = vs.make_model(split_edge_at_midpoint(mesh, i, j))  # +1 vertex, more springs
    assert fewer.n_vertices == more.n_vertices and fewer.n_springs < more.n_springs
    assert fewer.topology_id != more.topology_id
    state = vs.State(fewer)
    for integrator in ("symplectic_euler", "implicit_euler", "implicit_damping"):
        with pytest.raises(ValueError, match="another model or topology"):
            vs.step(more, state, vs.StepOptions(integrator=integrator))
    for call in (vs.energy, vs.solve_static, lambda m, s: vs.simulate(m, s, vs.StepOptions(), 0.01, [0], 1e-3)):
        with pytest.raises(ValueError, match="another model or topology"):
            call(more, state)
    twin = vs.make_model(mesh)  # the same mesh, another model
    with pytest.raises(ValueError, match="another model or topology"):
        vs.step(twin, vs.State(vs.make_model(mesh)), vs.StepOptions())


def test_mesh_functions_check_indices_instead_of_crashing():
    # item 3: these segfaulted or returned garbage
    result = run_python("""
        import numpy as np
        import viscera as vs
        bad = vs.TetMesh(np.eye(4, 3), [[0, 1, 2, 10**8]])
        for name in ("volume", "tet_volumes", "boundary_faces", "edges"):
            try:
                getattr(bad, name)()
            except ValueError as error:
                assert "out of range" in str(error), error
            else:
                raise SystemExit(f"{name} accepted an index out of range")
        for faces in ([[0, 1, 10**8]], [[0, 1, -1]]):
            try:
                vs.enclosed_volume(np.zeros((3, 3)), faces)
            except ValueError as error:
                assert "out of range" in str(error), error
            else:
                raise SystemExit("enclosed_volume accepted an index out of range")
        print("ok")
    """)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr[-3000:] + result.stdout


TETRAHEDRON = (np.vstack([np.zeros(3), np.eye(3)]), np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))


def test_enclosed_volume_of_two_tets_that_share_only_an_edge():
    # a boundary that validate accepts, with an edge used by four faces: each directed edge matched by
    # two reverse ones (it was refused as "used twice in the same direction")
    vertices = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], dtype=float)
    mesh = vs.TetMesh(vertices, [[0, 1, 2, 3], [0, 1, 4, 5]])
    volumes = mesh.tet_volumes()
    assert np.all(volumes > 0)
    assert vs.enclosed_volume(vertices, mesh.boundary_faces()) == pytest.approx(volumes.sum())


@pytest.mark.parametrize("faces, vertices, message", [
    (TETRAHEDRON[1][:3], None, "do not close"),  # an open surface: its sum depends on the origin
    (np.vstack([TETRAHEDRON[1][:3], TETRAHEDRON[1][3, ::-1]]), None, "as many opposite"),  # one face flipped
    (np.zeros((0, 3), dtype=int), None, "no faces"),
    (TETRAHEDRON[1], np.vstack([np.eye(3), [np.nan, 0, 0]]), "not finite"),
])
def test_enclosed_volume_refuses_faces_that_enclose_nothing(faces, vertices, message):
    # it returned a number for each (an open surface's divergence-theorem sum moves with the origin)
    vertices = TETRAHEDRON[0] if vertices is None else vertices
    assert vs.enclosed_volume(*TETRAHEDRON) == pytest.approx(1 / 6)
    assert vs.enclosed_volume(TETRAHEDRON[0] + 5.0, TETRAHEDRON[1]) == pytest.approx(1 / 6)
    with pytest.raises(ValueError, match=message):
        vs.enclosed_volume(vertices, faces)


@pytest.mark.parametrize("tets, message", [
    ([[0, 1, 2, 3.7]], "integers"),
    (np.array([[0, 1, 2, 3]], dtype=np.float64), "integers"),
    ([[0, 1, 2, 2**32 + 3]], "int32"),
    (np.array([[0, 1, 2, 2**63 - 1]], dtype=np.uint64), "int32"),
    ([[0, 1, 2]], "4 columns"),
    ([["a", "b", "c", "d"]], "integers"),
    ([[True, False, True, False]], "integers"),
])
def test_index_arrays_are_never_truncated_or_wrapped(tets, message):
    # item 9: tets given as floats (3.7) or beyond int32 were truncated or wrapped silently
    with pytest.raises(ValueError, match=message):
        vs.TetMesh(np.eye(4, 3), tets)
    mesh = vs.TetMesh(np.vstack([np.zeros(3), np.eye(3)]), [[0, 1, 2, 3]])
    with pytest.raises(ValueError, match=message):
        mesh.tets = tets
    assert mesh.tets.tolist() == [[0, 1, 2, 3]]  # a refused value changes nothing


def test_fixed_masks_are_never_ambiguous():
    # item 9: an integer 0/1 mask one entry short was read as vertex indices
    mesh = vs.box(2)
    n = len(mesh.vertices)
    mask = (mesh.vertices[:, 2] < 1e-9).astype(int)
    for short in (mask[:-1], mask[:-1].tolist(), mask):
        with pytest.raises(ValueError, match="0/1 mask"):
            vs.make_model(mesh, fixed=short)
    with pytest.raises(ValueError, match="repeat"):
        vs.make_model(mesh, fixed=[3, 5, 3])
    with pytest.raises(ValueError, match=f"shape \\({n - 1},\\)"):
        vs.make_model(mesh, fixed=mask[:-1].astype(bool))
    with pytest.raises(ValueError, match="integers"):
        vs.make_model(mesh, fixed=[0.5, 2.0])
    with pytest.raises(ValueError, match="out of range"):
        vs.make_model(mesh, fixed=[2**40])
    options = vs.ModelOptions()
    with pytest.raises(ValueError, match="repeat"):
        options.fixed = [1, 1]
        vs.make_model(mesh, options)
    assert vs.make_model(mesh, fixed=[0, 1]).fixed.sum() == 2


def test_a_models_options_cannot_be_changed_behind_its_back():
    # item 8: model.options.material.young = -5 stuck, and the next change_mesh built negative
    # stiffness and NaN damping
    model = block()
    state = vs.State(model)
    model.options.material.young = -5.0
    assert model.options.material.young == 3e4  # options come out as a copy
    options = model.options
    options.material = vs.Material(density=1000.0, young=-5.0)
    assert model.options.material.young == 3e4
    insert_centroid(model, state, 0)
    model.validate()
    assert (model.stiffness > 0).all() and np.isfinite(model.damping).all()
    with pytest.raises(ValueError, match="Young"):
        vs.make_model(vs.box(2), options)


def test_a_models_options_make_the_model_again_its_fixed_vertices_too():
    # (options.fixed came back empty: a model made again from its options fell for ever, in silence)
    model = block()
    fixed = np.flatnonzero(np.asarray(model.fixed))
    assert len(fixed) > 0 and list(model.options.fixed) == fixed.tolist()
    again = vs.make_model(model.rest_mesh(), model.options)
    assert np.array_equal(np.asarray(again.fixed), np.asarray(model.fixed))
    assert np.array_equal(np.asarray(again.stiffness), np.asarray(model.stiffness))


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler", "implicit_damping"])
def test_a_velocity_given_to_a_fixed_vertex_is_dropped_by_every_integrator(integrator):
    # (kept: under two integrators of three it drove the free vertices through the damping, without a
    # force, and it counted as kinetic energy)
    model = block(gravity=(0, 0, 0))
    fixed = np.asarray(model.fixed) == 1
    state = vs.State(model)
    velocities = np.zeros((model.n_vertices, 3))
    velocities[fixed] = [1.0, 0.0, 0.0]
    state.velocities = velocities
    vs.step(model, state, vs.StepOptions(integrator=integrator), n=20)
    assert np.array_equal(np.asarray(state.positions), np.asarray(model.rest_positions))
    assert not np.asarray(state.velocities).any() and vs.energy(model, state).kinetic == 0.0


def test_change_mesh_warns_of_a_suspicious_mesh_as_make_model_does():
    # (make_model warned of a piece no fixed vertex holds; change_mesh, given the same mesh, did not)
    corners = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * 0.01
    two = vs.TetMesh(np.vstack([corners, corners + [0.05, 0, 0]]), [[0, 1, 2, 3], [4, 5, 6, 7]])
    model = vs.make_model(vs.TetMesh(corners, [[0, 1, 2, 3]]), fixed=[0, 1, 2])
    state = vs.State(model)
    sources = np.array([[0, -1, -1, -1], [1, -1, -1, -1], [2, -1, -1, -1]] + [[3, -1, -1, -1]] * 5)
    weights = np.zeros((8, 4))
    weights[:, 0] = 1.0
    with pytest.warns(vs.MeshWarning, match="has no fixed vertex"):
        vs.change_mesh(model, state, two, sources, weights)


def test_values_that_gave_nonsense_are_refused_naming_them(tmp_path):
    from viscera import shapes
    from viscera.io import TimeSeriesWriter, write_state

    nan_tet = vs.TetMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 1, 0.0]]), [[0, 1, 2, 3]])
    with pytest.raises(ValueError, match="not finite"):  # (min dihedral 180 > max 0 degrees)
        vs.tet_quality(nan_tet)
    for call, message in ((lambda: shapes.icosphere(radius=-1), "radius must be a finite length"),  # (a sphere of radius 1)
                          (lambda: shapes.cylinder(along=0), "along must be an integer >= 1"),  # (a double cone)
                          (lambda: shapes.cylinder(along=-1), "along must be"),  # (an IndexError)
                          (lambda: shapes.box_surface(n=0), "n must be an integer >= 1"),  # (ZeroDivisionError)
                          (lambda: shapes.torus(major=0.01, minor=0.02), "minor .* must be below major"),
                          (lambda: shapes.blob(bumps=1.5), "bumps must be")):
        with pytest.raises(ValueError, match=message):
            call()
    with pytest.raises(ValueError, match="side must be finite"):  # (it said "box side" of combined's)
        vs.combined(2, side=np.nan)
    model = block()
    state = vs.State(model)
    with TimeSeriesWriter(tmp_path) as writer:  # (a vertex_id given replaced the model's ids)
        with pytest.raises(ValueError, match="writes point_data vertex_id itself"):
            write_state(writer, model, state, point_data={"vertex_id": np.zeros(model.n_vertices)})


def test_stale_views_raise_on_every_path():
    # item 10: np.array(old), old.fill(0), memoryview(old) and old.tobytes() did not raise, and
    # .fill wrote into the live state when the vertex count was unchanged
    model = block()
    state = vs.State(model)
    vs.step(model, state, vs.StepOptions(), n=20)
    old, old_masses = state.positions, model.masses
    escaped = np.asarray(old)  # a plain numpy array: not checked, but never the live memory again
    mesh = model.rest_mesh()
    n = len(mesh.vertices)
    identity = np.full((n, 4), -1, dtype=np.int32)
    identity[:, 0] = np.arange(n)
    weights = np.zeros((n, 4))
    weights[:, 0] = 1.0
    before = np.array(state.positions)
    vs.change_mesh(model, state, mesh, identity, weights)  # a new topology of the same size
    for use in (np.array, np.asarray, memoryview, bytes, lambda v: v.fill(0), lambda v: v.tobytes(),
                lambda v: v.shape, lambda v: v.sum(), lambda v: v[0], lambda v: v.copy(), list, len,
                lambda v: v + 1, lambda v: np.add(v, 1, out=v), lambda v: v.__setitem__(0, 1.0), np.shares_memory):
        with pytest.raises(vs.StaleViewError):
            use(old) if use is not np.shares_memory else use(old, escaped)
    with pytest.raises(vs.StaleViewError):
        np.array(old_masses)
    assert repr(old) == "<stale view of positions>" and old.stale
    escaped.fill(0.0)
    assert np.array_equal(state.positions, before)  # the live state never shared the old memory
    fresh = state.positions
    assert memoryview(fresh).shape == (n, 3) and np.array(fresh).shape == (n, 3)


def test_views_are_buffers_and_array_likes():
    model = block()
    state = vs.State(model)
    view = state.positions
    assert memoryview(view).format == "d" and not memoryview(view).readonly
    assert memoryview(model.masses).readonly
    assert np.frombuffer(view, dtype=np.float64).size == 3 * model.n_vertices
    view[2] = (1.0, 2.0, 3.0)
    assert state.positions[2].tolist() == [1.0, 2.0, 3.0]
    state.positions = model.rest_positions  # assignment copies into the engine's memory
    assert np.array_equal(state.positions, model.rest_positions) and np.shares_memory(view, state.positions)
    with pytest.raises(ValueError, match="shape"):
        state.positions = np.zeros((2, 3))
    assert view.shape == (model.n_vertices, 3) and view.dtype == np.float64 and len(view) == model.n_vertices
    assert (view - model.rest_positions).max() == 0.0
    assert isinstance(np.asarray(view), np.ndarray)


def test_submodules_are_reached_from_the_package_without_importing_them_first():
    # `import viscera as vs; vs.io.read_surface(...)` (as the README writes it) raised AttributeError
    result = run_python("""
        import sys
        import viscera as vs
        assert "viscera.io" not in sys.modules  # (meshio: imported on first use only)
        assert callable(vs.io.read_surface) and callable(vs.io.write_mesh)
        assert vs.study.__name__ == "viscera.study" and vs.scenario.__name__ == "viscera.scenario"
        assert {"io", "study", "scenario"} <= set(dir(vs))
        try:
            vs.no_such_name
        except AttributeError as e:
            assert "no_such_name" in str(e)
        else:
            raise AssertionError("no AttributeError")
        print("ok")
    """)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


def test_options_take_keywords_and_gravity_any_sequence():
    static = vs.StaticOptions(max_iterations=5, tolerance=1e-6)
    assert (static.max_iterations, static.tolerance, static.max_cg_iterations) == (5, 1e-6, 2000)
    options = vs.ModelOptions()
    options.gravity = [0.0, 0.0, -1.0]  # (a list was refused by the Eigen caster)
    assert list(options.gravity) == [0.0, 0.0, -1.0]
    options.gravity = (0.0, -2.0, 0.0)
    assert list(options.gravity) == [0.0, -2.0, 0.0]
    with pytest.raises(ValueError, match=r"gravity \[m/s\^2\] must be 3 real numbers, got shape \(2,\)"):
        vs.make_model(vs.box(2), gravity=[0.0, 0.0])
    with pytest.raises(ValueError, match="gravity"):
        options.gravity = "down"


def test_a_mass_whose_inverse_overflows_is_refused_under_every_rule():
    # isotropic_fibres (whose edges have no springs) took a subnormal density with infinite inverse
    # masses and a fallback stable step of 1 ms; a density of 1e-160 was refused as beyond the range of
    # double (the product of two masses underflowed), though its step is 3e-85 s
    for stiffness, damping in (("isotropic_fibres", "kelvin_voigt"), ("van_gelder", "paloc")):
        with pytest.raises(ValueError, match="beyond the range of double"):
            vs.make_model(vs.box(2), material=vs.Material(density=1e-310), stiffness=stiffness, damping=damping)
        model = vs.make_model(vs.box(2), material=vs.Material(density=1e-160), stiffness=stiffness, damping=damping)
        assert np.all(np.isfinite(np.asarray(model.inverse_masses)))
        assert 0 < vs.stable_dt(model) < 1e-70
