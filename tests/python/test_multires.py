# SPDX-License-Identifier: GPL-3.0-or-later
"""Online multiresolution from Python: the operations, the policies, the change record, the states
carried along, bad input, and a refinement thread beside a stepping thread."""

import threading

import numpy as np
import pytest

import viscera as vs


def block(n=2):
    model = vs.make_model(vs.box(n), fixed=lambda x: x[:, 2] < 1e-9)
    return model, vs.State(model)


def test_refine_region_keeps_mass_volume_and_parameters():
    model, state = block(3)
    mass, volume = float(np.sum(model.masses)), float(np.sum(model.tet_volumes))
    mr = vs.Multiresolution(model, [state])
    stats = mr.refine_region([0.05, 0.05, 0.1], 0.02, 0.01)
    assert stats["inserted"] + stats["split"] > 20 and stats["complete"]
    # the call's time, and its parts in the live mesh and in the model's updates
    assert stats["mesh_microseconds"] > 0 and stats["model_microseconds"] > 0
    assert stats["mesh_microseconds"] + stats["model_microseconds"] <= stats["microseconds"]
    # how long a stepping thread could not step: the changes' exclusive holds and the final batch
    # relaxation's, in all and at most at once
    assert 0 < stats["longest_lock_microseconds"] <= stats["locked_microseconds"] <= stats["microseconds"]
    refused = mr.insert([[1.0, 1.0, 1.0]])  # outside: the live mesh alone, no change to apply
    assert refused["refused"] == 1 and refused["mesh_microseconds"] > 0 and refused["model_microseconds"] == 0
    assert refused["locked_microseconds"] == 0 and refused["longest_lock_microseconds"] == 0
    mr.validate()
    model.validate()  # every parameter equals a fresh recomputation
    assert np.sum(model.masses) == pytest.approx(mass, rel=1e-12)
    assert np.sum(model.tet_volumes) == pytest.approx(volume, rel=1e-12)
    assert mr.volume == pytest.approx(volume, rel=1e-12)
    assert state.n_vertices == model.n_vertices == mr.n_vertices
    assert len(model.springs) == len(model.rest_mesh().edges())
    # the finest edges near the region, the coarse ones far from it
    x = np.asarray(model.rest_positions)
    springs, lengths = np.asarray(model.springs), np.asarray(model.rest_lengths)
    mid = x[springs].mean(axis=1)
    near = np.linalg.norm(mid - [0.05, 0.05, 0.1], axis=1) < 0.02
    assert lengths[near].max() < lengths[~near].max()


def test_a_body_far_from_the_origin_refines_with_the_model_in_step(offset=1e8, scale=1.0):
    # the round-off of its coordinates (1.5e-8 m at 1e8 m) exceeded the check of an added vertex's
    # weights (1e-6 of its sources' distance): the model refused the live mesh's change, and every
    # later call went on with the two out of step (4911 live vertices against 4910)
    mesh = vs.box(3, side=0.1 * scale)
    mesh = vs.TetMesh(np.asarray(mesh.vertices) + offset, mesh.tets)
    with pytest.warns(vs.MeshWarning, match="round-off"):  # (1.8e-6 of the shortest edge)
        model = vs.make_model(mesh, fixed=lambda x: x[:, 2] <= x[:, 2].min())
    state = vs.State(model)
    mr = vs.Multiresolution(model, [state], min_edge_length=1e-3 * scale)
    centre = np.asarray(mesh.vertices).mean(axis=0)
    assert mr.insert([centre + np.array([1.0, 2.0, 3.0]) * 1e-3 * scale])["inserted"] == 1
    stats = mr.refine_region(centre, 0.02 * scale, 0.01 * scale)
    assert stats["inserted"] + stats["split"] > 20
    mr.validate()
    assert model.n_vertices == mr.n_vertices


def test_views_go_stale_and_every_attached_state_follows():
    model, state = block()
    mr = vs.Multiresolution(model, [state])  # may change the topology (Delaunay tets): states first
    other, unattached = vs.State(model), vs.State(model)
    masses = model.masses
    mr.attach(other)
    mr.insert([[0.031, 0.047, 0.052]])
    with pytest.raises(vs.StaleViewError):
        np.asarray(masses)
    assert state.topology_id == other.topology_id == model.topology_id
    assert unattached.topology_id != model.topology_id
    vs.step(model, state, vs.StepOptions(dt=1e-5), n=2)
    vs.step(model, other, vs.StepOptions(dt=1e-5), n=2)
    with pytest.raises(ValueError, match="topology"):
        vs.step(model, unattached, vs.StepOptions(dt=1e-5))
    vs.reset(model, unattached)  # sized anew, as documented
    vs.step(model, unattached, vs.StepOptions(dt=1e-5))


def test_interpolation_reproduces_an_affine_deformation():
    model, state = block()
    a = np.array([[1.1, 0.05, 0.0], [-0.02, 0.9, 0.1], [0.03, 0.0, 1.2]])
    state.positions = np.asarray(model.rest_positions) @ a.T + [0.01, -0.02, 0.0]
    state.velocities = np.asarray(model.rest_positions) @ a.T
    mr = vs.Multiresolution(model, [state], transfer="interpolate")
    rng = np.random.default_rng(4)
    mr.insert(rng.uniform(0.01, 0.09, size=(20, 3)))
    mr.insert([[0.05, 0.05, 0.1], [0.0, 0.03, 0.07]])  # on the boundary: face splits
    x = np.asarray(model.rest_positions)
    assert np.abs(state.positions - (x @ a.T + [0.01, -0.02, 0.0])).max() < 1e-12
    free = np.asarray(model.fixed) == 0
    assert np.abs((state.velocities - x @ a.T)[free]).max() < 1e-12


def test_relaxed_transfer_leaves_less_elastic_energy_than_interpolation():
    # at rest, the relaxation moves each new vertex to its equilibrium with the others held, which
    # lowers the potential energy that the interpolated positions have (the jump's size may grow: the
    # refined mesh is stiffer, and relaxed it can hold less energy than the coarse one did)
    after = {}
    for transfer in ("interpolate", "relax"):
        model, state = block(2)
        vs.solve_static(model, state)
        mr = vs.Multiresolution(model, [state], transfer=transfer)
        mr.refine_region([0.05, 0.05, 0.05], 0.03, 0.02)
        after[transfer] = vs.energy(model, state).total
    assert after["relax"] < after["interpolate"]


@pytest.mark.parametrize("stiffness,poisson", [("van_gelder", 0.25), ("van_gelder", 0.45), ("isotropic_fit", 0.25),
                                                ("isotropic_fit", 0.45)])
def test_a_vertex_relaxed_at_equilibrium_is_in_equilibrium(stiffness, poisson):
    # at static equilibrium every source has no acceleration, so the relaxed new vertex has none either:
    # its target counts every force on the sources, the tets' own terms (feature springs, volume) too
    model = vs.make_model(vs.box(2), material=vs.Material(poisson=poisson), stiffness=stiffness, damping="none",
                          fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    mr = vs.Multiresolution(model, [state])  # the live mesh's tets first, then their equilibrium
    vs.solve_static(model, state)
    before = set(np.asarray(model.vertex_ids).tolist())
    assert mr.insert([[0.031, 0.047, 0.052]])["inserted"] == 1
    new = [i for i, v in enumerate(np.asarray(model.vertex_ids)) if v not in before]
    dt = 1e-8
    vs.step(model, state, vs.StepOptions(integrator="symplectic_euler", dt=dt))  # from rest: v = a dt
    acceleration = np.linalg.norm(np.asarray(state.velocities)[new] / dt, axis=1)
    assert acceleration.max() < 1e-4 * 9.81


def test_a_removal_relaxes_its_ring_to_the_coarser_meshs_equilibrium():
    # at static equilibrium of the refined mesh, a removal's ring (the kept neighbours) is out of the
    # coarser mesh's equilibrium; relaxed (ring_sweeps) it is back in it, interpolated it is not moved
    ring = None
    for transfer in ("relax", "interpolate"):
        model = vs.make_model(vs.box(2), stiffness="isotropic_fit", damping="none", fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        mr = vs.Multiresolution(model, [state], transfer=transfer, ring_sweeps=0)
        assert mr.insert([[0.031, 0.047, 0.052]])["inserted"] == 1
        vs.solve_static(model, state)
        before = dict(zip(np.asarray(model.vertex_ids).tolist(), np.array(state.positions)))
        assert mr.remove(mr.non_reference_vertices(), ring_sweeps=200)["removed"] == 1  # this call's
        ids = np.asarray(model.vertex_ids).tolist()
        moved = [v for i, v in enumerate(ids) if np.linalg.norm(np.asarray(state.positions)[i] - before[v]) > 1e-9]
        dt = 1e-8
        vs.step(model, state, vs.StepOptions(integrator="symplectic_euler", dt=dt))  # from rest: v = a dt
        a = np.linalg.norm(np.asarray(state.velocities) / dt, axis=1)
        if transfer == "relax":
            ring = moved
            assert len(ring) >= 4
            assert a[mr.vertex_slots(ring)].max() < 1e-4 * 9.81
        else:
            assert moved == []
            assert a[mr.vertex_slots(ring)].max() > 1e-2 * 9.81  # out of equilibrium


def test_a_vertex_relaxed_in_a_drifting_mass_damped_body_drifts_with_it():
    # a free body in uniform motion under mass damping alone: every vertex decelerates by alpha v and no
    # spring is strained. A vertex inserted (relaxed) there must do the same: its target counts the mass
    # damping of its sources, and its own residual the mass damping on it. The stable steps follow.
    alpha, v0 = 50.0, np.array([0.02, -0.01, 0.03])
    model = vs.make_model(vs.box(2), damping="none", mass_damping=alpha, gravity=[0.0, 0.0, 0.0])
    state = vs.State(model)
    mr = vs.Multiresolution(model, [state])
    state.velocities[:] = v0
    assert mr.insert([[0.031, 0.047, 0.052], [0.062, 0.021, 0.07]])["inserted"] == 2
    mr.validate()
    model.validate()  # the stable steps too (mass damping in the damped step's bound)
    assert np.asarray(state.positions) == pytest.approx(np.asarray(model.rest_positions), abs=1e-15)
    dt = 1e-6
    vs.step(model, state, vs.StepOptions(integrator="symplectic_euler", dt=dt))
    acceleration = (np.asarray(state.velocities) - v0) / dt
    assert acceleration == pytest.approx(np.tile(-alpha * v0, (model.n_vertices, 1)), rel=1e-6, abs=1e-9)


def test_adapt_refines_then_coarsens_back_without_flicker():
    model, state = block(2)
    mr = vs.Multiresolution(model, [state])
    n0 = mr.n_vertices
    tip = [[0.05, 0.05, 0.1]]
    first = mr.adapt(0.01, points=tip, slope=0.5)
    assert first["inserted"] + first["split"] > 0
    again = mr.adapt(0.01, points=tip, slope=0.5)  # the same field: (almost) nothing to do
    assert again["inserted"] + again["split"] + again["removed"] <= 0.05 * (first["inserted"] + first["split"])
    away = mr.adapt(0.01, points=[[10.0, 10.0, 10.0]], slope=0.5)  # the tool left: coarsen
    assert away["removed"] > 0
    assert mr.n_vertices < n0 + first["inserted"] + first["split"]
    mr.validate()
    model.validate()


def test_quality_refinement_and_budget():
    model, state = block(2)
    mr = vs.Multiresolution(model, [state])
    limited = mr.refine_region([0.05, 0.05, 0.05], 0.05, 0.005, max_operations=5)
    assert limited["inserted"] + limited["split"] + limited["refused"] <= 5
    assert not limited["complete"]
    stats = mr.refine_quality(2.0)
    assert stats["complete"]
    mr.validate()


def _added_points(mr):
    return np.array([mr.position(v) for v in mr.non_reference_vertices()]).reshape(-1, 3)


def test_a_quality_bound_varying_in_space_refines_where_it_is_low():
    # a bound given as a callable of the centroid [m]: the same as the scalar where it is constant,
    # and where it is low on one half only, the other half gets no point
    def run(**bound):
        model, state = block(4)
        mr = vs.Multiresolution(model, [state])
        stats = mr.refine_quality(**bound, max_operations=60)
        mr.validate()
        model.validate()
        return stats, _added_points(mr)
    scalar, at_scalar = run(radius_edge_bound=1.05)
    constant, at_constant = run(bound_at=lambda x: 1.05)
    assert scalar["inserted"] + scalar["split"] > 20
    assert {k: constant[k] for k in ("inserted", "split", "refused")} == {k: scalar[k] for k in ("inserted", "split", "refused")}
    assert np.array_equal(at_constant, at_scalar)
    seen = []

    def left_half(x):
        seen.append(np.array(x))
        return 1.05 if x[0] < 0.05 else 1e3
    half, at_half = run(bound_at=left_half)
    assert all(x.shape == (3,) and x.dtype == np.float64 for x in seen)
    assert half["inserted"] + half["split"] > 10
    # (a circumcentre lies near its tet: within an edge of the box's 4 x 4 x 4 bcc cells, 0.025 m)
    assert np.max(at_half[:, 0]) < 0.05 + 0.025 and np.max(at_scalar[:, 0]) > 0.075


def test_a_bad_quality_bound_or_edge_floor_is_refused_naming_it():
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    with pytest.raises(ValueError, match="bound_at returned nan"):
        mr.refine_quality(bound_at=lambda x: float("nan"))
    with pytest.raises(ValueError, match="bound_at returned 0.5"):
        mr.refine_quality(bound_at=lambda x: 0.5)
    with pytest.raises(TypeError, match="bound_at must return a real number a double holds, got str"):
        mr.refine_quality(bound_at=lambda x: "2")
    with pytest.raises(TypeError, match="bound_at must be a callable"):
        mr.refine_quality(bound_at=2.0)
    calls, first_pass = [], mr.n_tets  # (the call looks at every tet first, then at the new ones)

    def fails_later(x):  # the user's own exception, after some insertions: raised as it was, the mesh kept
        calls.append(1)
        if len(calls) > first_pass + 100:
            raise KeyError("the user's own")
        return 1.05
    with pytest.raises(KeyError, match="the user's own"):
        mr.refine_quality(bound_at=fails_later)
    assert len(mr.non_reference_vertices()) > 0 and mr.n_vertices == model.n_vertices
    for fraction in (float("nan"), -0.1, 1.5):
        with pytest.raises(ValueError, match="min_edge_fraction must be in"):
            mr.refine_quality(min_edge_fraction=fraction)
        with pytest.raises(ValueError, match="min_edge_fraction must be in"):
            mr.adapt(0.01, min_edge_fraction=fraction)
    mr.validate()
    model.validate()


def test_recorded_changes_applied_to_a_twin_model_reproduce_it_exactly():
    # vs.apply_change takes a change record as take_changes() gives it: replayed on a twin of the
    # model (stepped alike), the arrays and (interpolated) states come out identical
    (a, sa), (b, sb) = block(3), block(3)
    mr = vs.Multiresolution(a, [sa], transfer="interpolate")
    twin = vs.Multiresolution(b, [sb])  # (the same initial Delaunay change)
    for model, state in ((a, sa), (b, sb)):
        vs.step(model, state, vs.StepOptions(dt=1e-5), n=20)
    mr.recording = True
    rng = np.random.default_rng(3)
    mr.insert(rng.uniform(0.01, 0.09, (20, 3)))
    mr.remove(mr.non_reference_vertices()[:7])
    changes = mr.take_changes()
    assert len(changes) > 20
    for change in changes:
        maps = vs.apply_change(b, [sb], change, transfer="interpolate")
        for what in ("vertex_slots", "tet_slots", "spring_slots"):
            for key in ("removed", "moved", "added"):
                assert np.array_equal(maps[what][key], change[what][key])
    for name in ("vertex_ids", "tet_ids", "spring_ids", "rest_positions", "fixed", "masses", "stiffness", "damping",
                 "tets", "springs"):
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    for name in ("positions", "velocities"):
        assert np.array_equal(np.asarray(getattr(sa, name)), np.asarray(getattr(sb, name))), name
    b.validate()
    with pytest.raises(RuntimeError, match="changed elsewhere"):  # the twin's live mesh is behind its model
        twin.insert([[0.05, 0.05, 0.05]])


def test_a_bad_change_record_is_refused_naming_it_and_changes_nothing():
    model, state = block(3)
    vs.Multiresolution(model, [state])  # (a Delaunay mesh: its tet ids)
    before = np.asarray(model.masses).copy(), model.topology_id
    tets, tet_ids = np.asarray(model.tets), np.asarray(model.tet_ids)
    tet, corners = int(tet_ids[0]), np.asarray(model.vertex_ids)[tets[0]]
    corner = int(np.argmin(np.bincount(tets.ravel())))  # the vertex in the fewest tets, all removed
    around = tet_ids[np.any(tets == corner, axis=1)]
    # a tet on four vertices of the block that no tet joins: it lies over others (each new tet is positive)
    x, ids = np.asarray(model.rest_positions), np.asarray(model.vertex_ids)
    far = [int(np.argmin(np.linalg.norm(x - p, axis=1))) for p in ([0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1])]
    over_others = {"added_tet_ids": [10**6], "added_tets": [ids[far]]}
    cases = [
        ({"removed_tets": [10**9]}, ValueError, "removed tet id 1000000000 is not in the model"),
        ({"removed_tets": around}, ValueError, "would be in no tet"),
        ({"removed_tets": [tet], "added_tet_ids": [tet], "added_tets": [corners]}, ValueError, "is not new"),
        ({"added_tet_ids": [10**6], "added_tets": [corners[[1, 0, 2, 3]]], "removed_tets": [tet]}, ValueError,
         "rest volume"),
        ({"added_vertices": [10**6], "added_rest_positions": [[0.05, 0.05, 0.05]], "added_sources": [[0, 1, 2, 3]],
          "added_weights": [[0.5, 0.5, 0.5, 0.5]]}, ValueError, "sum to 2"),
        ({"added_vertices": [10**6]}, ValueError, "added_rest_positions must have a row per added vertex"),
        # weights outside [0, 1] (100 and -99 put a vertex 2.5 m outside the 0.1 m block), and a rest
        # position its weights do not give
        ({"added_vertices": [10**6], "added_rest_positions": [x[tets[0]].mean(axis=0)], "added_sources": [corners],
          "added_weights": [[1.5, -0.5, 0.0, 0.0]]}, ValueError, r"weight 1\.5 for source .*outside \[0, 1\]"),
        ({"added_vertices": [10**6], "added_rest_positions": [x[tets[0]].mean(axis=0) + [0.01, 0, 0]],
          "added_sources": [corners], "added_weights": [[0.25] * 4]}, ValueError, "from where its weights place it"),
        ({"added_tets": [[1, 2, 3]]}, ValueError, "added_tets must have shape"),
        ({"removed_tets": [-1]}, ValueError, "removed tet ids are >= 0"),
        ({"removed_tet": [tet]}, ValueError, "keys no change record has: removed_tet"),
        (over_others, ValueError, "the mesh after the change would not be valid: .*overlap"),
        ([tet], TypeError, "must be a dict"),
    ]
    for change, error, message in cases:
        with pytest.raises(error, match=message):
            vs.apply_change(model, [state], change)
    with pytest.raises(ValueError, match="transfer must be one of"):
        vs.apply_change(model, [state], {}, transfer="nearest")
    assert np.array_equal(np.asarray(model.masses), before[0]) and model.topology_id == before[1]
    model.validate()
    vs.apply_change(model, [state], over_others, check=False)  # applied as given: only validate finds it
    with pytest.raises(RuntimeError, match="overlap"):
        model.validate()


def test_random_change_records_are_applied_or_refused_and_never_leave_an_invalid_model():
    # change records of random ids, positions, weights and tets (some naming no element, most of the
    # new tets lying over others): each is applied or refused with ValueError, and the model is valid
    # after each (without the check of the mesh after the change, an overlap is applied within 15)
    rng = np.random.default_rng(0)
    model, state = block(2)
    vs.Multiresolution(model, [state])
    applied, refused = 0, 0

    def pick(ids, k):  # mostly the model's ids, some not
        pool = np.concatenate([ids, rng.integers(0, 2 * int(ids.max()) + 5, 3)])
        return rng.choice(pool, size=k).astype(np.int64)

    for _ in range(600):
        vertex_ids, tet_ids = np.asarray(model.vertex_ids), np.asarray(model.tet_ids)
        change = {}
        if rng.random() < 0.5:
            change["removed_tets"] = pick(tet_ids, int(rng.integers(0, 4)))
        if rng.random() < 0.1:
            change["removed_vertices"] = pick(vertex_ids, 1)
        if rng.random() < 0.2:
            k = int(rng.integers(1, 3))
            w = rng.uniform(0, 1, (k, 4))
            change.update(added_vertices=rng.integers(0, 10**4, k), added_rest_positions=rng.uniform(-0.05, 0.15, (k, 3)),
                          added_sources=pick(vertex_ids, 4 * k).reshape(k, 4),
                          added_weights=w / w.sum(axis=1, keepdims=True) if rng.random() < 0.8 else w)
        if rng.random() < 0.7:
            k = int(rng.integers(1, 4))
            corners = np.concatenate([vertex_ids, change.get("added_vertices", np.zeros(0, np.int64))])
            change.update(added_tet_ids=rng.integers(0, 10**4, k), added_tets=pick(corners, 4 * k).reshape(k, 4))
        try:
            vs.apply_change(model, [state], change, transfer="relax" if rng.random() < 0.5 else "interpolate")
        except ValueError as e:
            assert str(e).startswith("apply_change: ")
            refused += 1
            continue
        applied += 1
        model.validate()
    assert applied > 50 and refused > 100


def test_change_record_names_what_changed_with_slot_maps():
    model, state = block()
    mr = vs.Multiresolution(model, [state])
    mr.recording = True
    mr.insert([[0.031, 0.047, 0.052]])
    (change,) = mr.take_changes()
    (vid,) = change["added_vertices"]
    slots = change["vertex_slots"]["added"]
    assert np.asarray(model.vertex_ids)[slots[0]] == vid
    assert mr.vertex_slots([vid])[0] == slots[0]
    assert len(change["removed_tets"]) > 0 and len(change["added_tets"]) > len(change["removed_tets"])
    assert set(change["added_tet_ids"]) <= set(np.asarray(model.tet_ids).tolist())
    assert np.allclose(change["added_weights"].sum(axis=1), 1.0)
    # the relaxation's targets (transfer "relax"): one acceleration per state and new vertex [m/s^2]
    assert change["accelerations"].shape == (1, 1, 3) and np.isfinite(change["accelerations"]).all()
    mr.remove([vid], ring_sweeps=2)
    (removal,) = mr.take_changes()
    assert list(removal["removed_vertices"]) == [vid]
    ring = removal["ring"]
    assert len(ring) > 0 and vid not in ring and removal["ring_accelerations"].shape == (1, len(ring), 3)
    assert removal["accelerations"].shape == (0, 0, 3)
    assert mr.vertex_slots([vid])[0] == -1
    assert mr.take_changes() == []


def test_refusals_are_counted_and_bad_input_raises():
    model, state = block()
    mr = vs.Multiresolution(model, [state])
    assert mr.insert([[0.5, 0.5, 0.5]])["refused_by_reason"]["outside"] == 1
    assert mr.remove([0])["refused_by_reason"]["reference"] == 1
    assert mr.remove([10**9])["refused_by_reason"]["unknown"] == 1
    mr.insert([[0.031, 0.047, 0.052]])
    (vid,) = mr.non_reference_vertices()
    forces = np.zeros((model.n_vertices, 3))
    forces[mr.vertex_slots([vid])[0]] = [0.0, 0.0, -1.0]
    state.external_forces = forces
    assert mr.remove([vid])["refused_by_reason"]["has_force"] == 1  # the force is not lost
    for bad in ([[np.nan, 0.0, 0.0]], [[1.0, 2.0]], "abc"):
        with pytest.raises(ValueError):
            mr.insert(bad)
    with pytest.raises(ValueError):
        mr.refine_region([0.05, 0.05, 0.05], -1.0, 0.01)
    with pytest.raises(ValueError):
        mr.refine_region([0.05, 0.05, 0.05], 0.01, 0.0)
    with pytest.raises(ValueError):
        mr.adapt(0.0)
    with pytest.raises(ValueError):
        mr.remove([-1])
    with pytest.raises(ValueError):
        vs.Multiresolution(model, [state], transfer="teleport")
    with pytest.raises(ValueError, match="relax_sweeps"):
        vs.Multiresolution(model, [state], relax_sweeps=-1)
    with pytest.raises(ValueError, match="ring_sweeps"):
        vs.Multiresolution(model, [state], ring_sweeps=1001)
    with pytest.raises(ValueError, match="ring_sweeps"):
        mr.remove(mr.non_reference_vertices(), ring_sweeps=-1)
    with pytest.raises(ValueError, match="ring_sweeps"):
        mr.adapt(0.05, ring_sweeps=2.5)
    with pytest.raises(ValueError):
        mr.insert([[0.05, 0.05, 0.05]], max_operations=-1)
    mr.validate()


def test_an_insertion_keeps_its_calls_min_edge_to_every_vertex():
    model, state = block()
    mr = vs.Multiresolution(model, [state])
    rest = np.array(model.rest_positions)
    point = rest[np.argmin(np.linalg.norm(rest - 0.05, axis=1))] + [0.004, 0.003, 0.0]  # 5 mm from a vertex
    nearest = np.linalg.norm(rest - point, axis=1).min()
    assert abs(nearest - 0.005) < 1e-12
    assert mr.insert([point], min_edge=0.006)["refused_by_reason"]["too_close"] == 1
    assert model.n_vertices == len(rest)
    assert mr.insert([point], min_edge=0.0049)["inserted"] == 1
    (slot,) = mr.vertex_slots(mr.non_reference_vertices())
    springs = np.array(model.springs)
    at = (springs == slot).any(axis=1)
    assert abs(np.array(model.rest_lengths)[at].min() - nearest) < 1e-12  # its nearest vertex is a neighbour
    for bad in (-1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match="min_edge"):
            mr.insert([[0.03, 0.03, 0.03]], min_edge=bad)
    mr.validate()


def test_a_cracked_mesh_cannot_be_live():
    # two tets with a face each at the same place but no shared vertex: a crack (a warning for
    # make_model), which one Delaunay triangulation cannot hold
    one = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.1
    two = one * [1, 1, -1]
    mesh = vs.TetMesh(np.vstack([one, two]), np.array([[0, 1, 2, 3], [4, 6, 5, 7]]))
    with pytest.warns(vs.MeshWarning):
        model = vs.make_model(mesh)
    with pytest.raises(ValueError, match="coincide"):
        vs.Multiresolution(model)


def test_refinement_thread_beside_a_stepping_thread():
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    stop = threading.Event()
    errors = []

    def stepper():
        try:
            while not stop.is_set():
                vs.step(model, state, vs.StepOptions(dt=2e-6), n=5)
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    thread = threading.Thread(target=stepper)
    thread.start()
    try:
        rng = np.random.default_rng(1)
        for _ in range(20):
            mr.adapt(0.012, points=[rng.uniform(0.02, 0.08, 3)], max_operations=30)
    finally:
        stop.set()
        thread.join()
    assert not errors
    mr.validate()
    model.validate()
    assert state.topology_id == model.topology_id


def test_a_python_quality_bound_in_a_refinement_thread_beside_a_python_reader():
    # the bound is called with the GIL taken for it alone, under the Multiresolution's mutex; a read of
    # the live mesh meanwhile waits for that mutex with the GIL released: the read returns once the
    # call has ended, and a step goes on beside it
    import time

    model, state = block(4)
    mr = vs.Multiresolution(model, [state])
    calls, errors, started = [], [], threading.Event()

    def bound(x):
        if not calls:
            started.set()
            time.sleep(0.05)  # (the reader is waiting for the mutex by now)
        calls.append(1)
        return 1.05 if x[2] < 0.05 else 1e3

    def refiner():
        try:
            mr.refine_quality(bound_at=bound)
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    thread = threading.Thread(target=refiner)
    thread.start()
    assert started.wait(timeout=60)
    vs.step(model, state, vs.StepOptions(dt=2e-6), n=2)
    before = len(calls)
    n = mr.n_vertices  # waits for the call to end
    thread.join(timeout=60)
    assert not thread.is_alive() and not errors
    assert len(calls) > before  # (the call was still running when the read began)
    assert n == mr.n_vertices == model.n_vertices and len(mr.non_reference_vertices()) > 0
    mr.validate()
    model.validate()


def test_a_liver_mesh_is_live_and_refines_at_its_curved_surface():
    from helpers import live_liver, refine_liver_balls

    liver = live_liver()
    if liver is None:
        pytest.skip("the shared data is missing (../shared/data/meshes/liver.obj)")
    x, model, state, mr = liver
    volume, shortest, h = mr.volume, float(np.min(model.rest_lengths)), 0.006
    top = x[np.argmax(x[:, 2])]  # a ball on the surface: splits of curved boundary faces
    stats = mr.refine_region(top, 0.03, h)
    assert stats["split"] > 20 and stats["inserted"] > 100
    mr.validate()
    model.validate()
    assert np.sum(model.tet_volumes) == pytest.approx(volume, rel=1e-9)
    assert np.sum(model.masses) == pytest.approx(1000.0 * volume, rel=1e-9)
    # no edge shorter than the policy allows (0.4 h), nor than the mesh had
    assert np.min(model.rest_lengths) >= min(shortest, 0.4 * h) * (1 - 1e-12)
    vs.step(model, state, vs.StepOptions(dt="auto"), n=20)
    mr.remove(mr.non_reference_vertices())
    mr.validate()
    assert np.sum(model.tet_volumes) == pytest.approx(volume, rel=1e-9)
    # six more balls, then one removal call takes every added vertex and counts none refused (without
    # the retries, 127 of 1211 were left: 126 boundary conflicts, 1 flat tet)
    refine_liver_balls(mr, x, h)
    added = mr.non_reference_vertices()
    assert len(added) > 1000
    stats = mr.remove(added)
    assert (stats["removed"], stats["refused"], len(mr.non_reference_vertices())) == (len(added), 0, 0)
    mr.validate()


def test_refining_under_a_curved_boundary_makes_few_flat_tets():
    # a boundary tet whose circumcentre lies outside the domain is refined at its centroid, by the
    # Delaunay refinement rule (a centroid in a boundary face's diametral ball splits that face);
    # inserted as a plain point, a centroid just under a boundary face made a flat tet there
    from viscera.scenario.organ import organ_surface

    vertices, faces = organ_surface()
    model = vs.make_model(vs.mesh_surface(vertices, faces, edge_length=0.025), fixed=lambda p: p[:, 2] < p[:, 2].min() + 0.01)
    references = np.asarray(model.rest_positions).shape[0]
    mr = vs.Multiresolution(model, [vs.State(model)], min_edge_length=0.0036)
    mr.adapt(0.012, h_max=0.012, refine=True, coarsen=False)
    mr.validate()
    tets = np.asarray(model.tets)
    p = np.asarray(model.rest_positions)[tets]
    e = p[:, 1:] - p[:, :1]
    volume = np.abs(np.einsum("ti,ti->t", e[:, 0], np.cross(e[:, 1], e[:, 2]))) / 6
    longest = np.max([np.linalg.norm(p[:, a] - p[:, b], axis=1) for a in range(4) for b in range(a + 1, 4)], axis=0)
    areas = np.stack([np.linalg.norm(np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), axis=1) / 2
                      for a, b, c in [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]], axis=1)
    height = (3 * volume[:, None] / areas).min(axis=1) / longest  # the lowest height over the longest edge
    refined = (np.asarray(model.vertex_ids)[tets] >= references).any(axis=1)
    flat = int(np.count_nonzero(refined & (height < 0.05)))
    assert refined.sum() > 5000
    # 106 of 8884 with the centroid inserted as a plain point; 48 of 8557 by the refinement rule
    assert flat <= 75, f"{flat} flat tets (lowest height < 5 % of the longest edge) among {refined.sum()} refined ones"


def test_renumber_keeps_each_vertex_and_makes_views_stale():
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    mr.insert(np.random.default_rng(2).uniform(0.01, 0.09, size=(40, 3)))
    vs.step(model, state, vs.StepOptions(), n=3)
    by_id = dict(zip(np.asarray(model.vertex_ids).tolist(), np.array(state.positions).tolist()))
    springs = {frozenset(p) for p in np.asarray(model.vertex_ids)[np.asarray(model.springs)].tolist()}
    positions = state.positions
    mr.recording = True
    maps = mr.renumber()
    with pytest.raises(vs.StaleViewError):
        np.asarray(positions)
    assert len(maps["vertex_slots"]["moved"]) > 0
    assert [c["vertex_slots"]["moved"].shape for c in mr.take_changes()] == [maps["vertex_slots"]["moved"].shape]
    assert dict(zip(np.asarray(model.vertex_ids).tolist(), np.array(state.positions).tolist())) == by_id
    assert {frozenset(p) for p in np.asarray(model.vertex_ids)[np.asarray(model.springs)].tolist()} == springs
    mr.validate()
    model.validate()
    mr.insert([[0.05, 0.05, 0.05]])  # the live mesh goes on
    vs.renumber(model, [state])  # outside the Multiresolution: it refuses to go on
    with pytest.raises(RuntimeError, match="changed elsewhere"):
        mr.insert([[0.04, 0.05, 0.05]])
    other = vs.State(model)
    vs.renumber(model, [state])
    with pytest.raises(ValueError, match="topology"):
        vs.step(model, other, vs.StepOptions())


def test_reserve_makes_room_and_makes_views_stale():
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    positions = state.positions
    mr.recording = True
    mr.reserve(4 * model.n_vertices, 8 * model.n_tets)
    with pytest.raises(vs.StaleViewError):  # (its memory may have moved)
        np.asarray(positions)
    assert len(mr.take_changes()) == 1
    stats = mr.insert(np.random.default_rng(3).uniform(0.01, 0.09, size=(60, 3)))
    assert stats["inserted"] + stats["split"] > 40
    mr.validate()
    model.validate()
    for bad in [(-1, 10), (10, -1), (10**9, 10), (10, 2 * 10**9), (10**8, 10**9)]:  # (the last: > memory)
        with pytest.raises(ValueError, match="reserve"):
            mr.reserve(*bad)
    with pytest.raises(TypeError):
        mr.reserve(1.5e3, 10)


def test_a_refused_reserve_leaves_views_live():
    """Refused for memory, reserve moves no array: a view taken before still reads the live state."""
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    positions = state.positions
    with pytest.raises(ValueError, match="GB of memory"):
        mr.reserve(10**8, 10**9)
    vs.step(model, state, vs.StepOptions(), n=20)
    assert np.abs(np.asarray(state.positions) - np.asarray(model.rest_positions)).max() > 0
    assert np.array_equal(np.asarray(positions), np.asarray(state.positions))


def test_the_same_changes_give_the_same_arrays_bit_for_bit():
    """CGAL's removal orders the cells it makes by memory address; the live mesh numbers and lists
    them by vertex ids, so two live meshes given the same changes repeat each other exactly (a run is
    reproducible), wherever their cells were allocated."""
    def run():
        model, state = block(3)
        mr = vs.Multiresolution(model, [state])
        garbage = [vs.Multiresolution(m, [st]) for m, st in (block(2), block(2))]  # other cells, elsewhere in memory
        mr.refine_region([0.05, 0.05, 0.1], 0.03, 0.008)
        vs.step(model, state, vs.StepOptions(dt="auto"))
        mr.adapt(0.02, balls=[[0.02, 0.02, 0.1, 0.01]], refine=True, coarsen=True)  # removals and insertions
        mr.refine_region([0.08, 0.05, 0.05], 0.02, 0.01)
        del garbage
        return {name: np.array(getattr(model, name)) for name in
                ("vertex_ids", "tets", "tet_ids", "springs", "spring_ids", "masses", "stiffness", "damping",
                 "rest_positions")} | {"positions": np.array(state.positions)}
    first, second = run(), run()
    assert first["tets"].shape[0] > 300  # refined, then partly coarsened
    for name in first:
        assert np.array_equal(first[name], second[name]), name


def test_a_state_twice_a_copy_and_a_detach_under_a_follower_are_refused():
    model, state = block()
    with pytest.raises(ValueError, match="given twice"):  # a change carried it twice, then every call failed
        vs.Multiresolution(model, [state, state])
    other = vs.State(model)
    mr = vs.Multiresolution(model, [state, other])
    with pytest.raises(TypeError, match="cannot be copied"):  # a copy shared the mesh, not its followers
        __import__("copy").copy(mr)
    vs.Interaction(model, other, vs.make_probe(), multires=mr)
    with pytest.raises(ValueError, match="follows this mesh"):  # the interaction would miss every change
        mr.detach(other)
    assert mr.refine_region([0.05, 0.05, 0.05], 0.02, 0.02)["inserted"] > 0
    mr.validate()


def test_a_time_that_a_step_cannot_advance_is_refused():
    model, state = block()
    for bad in (np.inf, np.nan, 1e17):  # simulate looped for ever at 1e17 s (Ctrl-C ignored)
        with pytest.raises(ValueError, match="time must be finite"):
            state.time = bad
    state.time = 1e12
    with pytest.raises(ValueError, match="does not advance"):
        vs.simulate(model, state, vs.StepOptions(), 0.01, [0], 1e-6)


def test_points_and_ids_are_taken_as_given():
    model, state = block()
    mr = vs.Multiresolution(model, [state])
    with pytest.raises(ValueError, match=r"shape \(n, 3\) or \(3,\)"):  # a (1, 6) array was two points
        mr.adapt(0.02, points=[[0.05, 0.05, 0.05, 0.06, 0.06, 0.06]])
    mr.insert([0.031, 0.047, 0.052])
    (vid,) = mr.non_reference_vertices()
    slots = mr.vertex_slots([0, vid])  # a Python int beside a returned uint64 id (numpy made them floats)
    assert len(slots) == 2 and slots[0] >= 0 and slots[1] >= 0
    with pytest.raises(ValueError, match="vertex id"):
        mr.is_reference(-1)


def test_a_sizing_field_finer_than_the_edge_floor_is_refused():
    model, state = block()
    mr = vs.Multiresolution(model, [state], min_edge_length=0.002)
    for call in (lambda: mr.refine_region([0.05, 0.05, 0.05], 1.0, 1e-9),  # ran on towards 1e8 vertices
                 lambda: mr.adapt(0.001)):
        with pytest.raises(ValueError, match="below the live mesh's min_edge_length"):
            call()
    assert mr.refine_region([0.05, 0.05, 0.05], 0.01, 0.002, max_operations=5)["inserted"] > 0


def test_a_sizing_field_asking_for_an_absurd_mesh_is_refused_before_anything_changes():
    # (a ball of 1 m at h just above the edge floor ran on, its memory growing, towards 1e8 tets)
    model, state = block()
    mr = vs.Multiresolution(model, [state])
    tets = model.n_tets
    for call in (lambda: mr.refine_region([0.05, 0.05, 0.05], 1.0, 2e-4),
                 lambda: mr.adapt(2e-4, balls=[0.05, 0.05, 0.05, 1.0])):
        with pytest.raises(ValueError, match=r"asks for about 3\.\d+e\+08 tets, more than 5e\+06"):
            call()
    assert model.n_tets == tets
    assert mr.refine_region([0.05, 0.05, 0.05], 0.01, 0.005)["inserted"] > 0  # (a sane one goes on)


def test_a_mesh_change_made_during_a_call_is_named_as_such():
    # a bound_at that changes the model's mesh: the call's next change was refused as "apply_change:
    # added vertex id ... is not new", an id and a function the caller never gave
    model, state = block(3)
    mr = vs.Multiresolution(model, [state])
    calls = [0]

    def bound(x):
        calls[0] += 1
        if calls[0] == 5:
            vs.renumber(model, [state])
        return 1.05

    with pytest.raises(RuntimeError, match="changed elsewhere"):
        mr.refine_quality(bound_at=bound, max_operations=40)


def test_scalar_arguments_of_the_wrong_kind_are_refused_naming_them():
    # (int() truncated 2.7 to 2, bool("no") was True, True counted as 1 us, 2**63 raised nanobind's
    # TypeError)
    model, state = block()
    for kwargs, name in (({"max_split_depth": 2.7}, "max_split_depth"), ({"relax_sweeps": 2.5}, "relax_sweeps"),
                         ({"batch_sweeps": True}, "batch_sweeps"), ({"min_edge_length": "0.1"}, "min_edge_length")):
        with pytest.raises(ValueError, match=f"{name} must be"):
            vs.Multiresolution(model, [state], **kwargs)
    mr = vs.Multiresolution(model, [state])
    with pytest.raises(ValueError, match="recording must be True or False"):
        mr.recording = "no"
    for budget, name in (({"max_microseconds": True}, "max_microseconds"), ({"max_operations": 2**63}, "max_operations"),
                         ({"max_operations": 3.0}, "max_operations")):
        with pytest.raises(ValueError, match=f"{name} must be"):
            mr.refine_region([0.05, 0.05, 0.05], 0.02, 0.02, **budget)
    with pytest.raises(ValueError, match="refine must be True or False"):
        mr.adapt(0.02, refine=1)
    with pytest.raises(ValueError, match="complex"):
        mr.insert([[0.03 + 1j, 0.05, 0.05]])
    with pytest.raises(ValueError, match=r"1-d array of ids, got shape \(1, 2\)"):
        mr.remove([[1, 2]])
    for kwargs, name in (({"max_points": 3.9}, "max_points"), ({"adapt_interval": 2.7}, "adapt_interval"),
                         ({"max_points": 10**12}, "max_points"), ({"coarsen": "yes"}, "coarsen")):
        with pytest.raises(ValueError, match=f"{name} must be"):
            vs.ToolRefinement(mr, 0.01, **kwargs)


def test_adapt_refuses_regions_of_the_wrong_shape():
    # (a (3, 4) array of boxes was read as 2 boxes, a (2, 6) array of balls as 3 balls)
    multires = vs.Multiresolution(vs.make_model(vs.box(2)))
    with pytest.raises(ValueError, match=r"boxes must be an array of shape \(n, 6\) or \(6,\) \[m\] \(lo, hi\), got shape \(3, 4\)"):
        multires.adapt(0.02, boxes=np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"balls must be an array of shape \(n, 4\) or \(4,\) \[m\] \(centre, radius\), got shape \(2, 6\)"):
        multires.adapt(0.02, balls=np.zeros((2, 6)))
    with pytest.raises(ValueError, match="balls must be finite"):
        multires.adapt(0.02, balls=[0.05, 0.05, 0.05, np.nan])
    stats = multires.adapt(0.02, balls=[0.05, 0.05, 0.05, 0.01], boxes=[0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    assert stats["inserted"] + stats["split"] > 0


def test_a_removals_ring_relaxation_never_leaves_more_energy_than_the_plain_removal():
    # an undamped block oscillating, refined and coarsened again and again: twin runs, one whose
    # removals relax their rings (ring_sweeps 2), one that does not; after each coarsening the
    # relaxed one holds no more energy (its rings relaxed so added energy at most removals: an
    # undamped block cycled 200 times reached E/E0 1.17, tests/soak/ring_energy.py)
    def twin():
        model = vs.make_model(vs.box(4), material=vs.Material(density=1000.0, young=3e4), damping="none",
                              fixed=lambda x: x[:, 2] < 1e-9)
        state = vs.State(model)
        return model, state, vs.Multiresolution(model, [state])

    runs = [twin(), twin()]
    worse = []
    for c in range(12):
        s = (c % 6) / 6.0
        energies = []
        for k, (model, state, multires) in enumerate(runs):
            multires.refine_region([0.02 + 0.06 * s, 0.05, 0.1 - 0.02 * s], 0.02, 0.006)
            vs.step(model, state, vs.StepOptions(dt=0.1 * vs.stable_dt(model)), n=400)
            multires.remove(multires.non_reference_vertices(), ring_sweeps=2 if k == 0 else 0)
            energies.append(vs.energy(model, state).total)
        worse.append(energies[0] - energies[1])
        # the two runs apart by their removals only: the next cycle from the same state (the same
        # operations on the same meshes: the same slots)
        runs[1][1].positions = np.array(runs[0][1].positions)
        runs[1][1].velocities = np.array(runs[0][1].velocities)
    assert max(worse) <= 1e-12 * abs(energies[1]), worse
    assert min(worse) < 0.0  # (the relaxation does lower it where it can)


def test_relax_vertices_with_no_energy_gain_undoes_a_relaxation_that_adds_energy():
    # towards a large acceleration the relaxed vertices stretch their springs: more potential energy
    model = vs.make_model(vs.box(2), fixed=lambda x: x[:, 2] < 1e-9)
    state = vs.State(model)
    multires = vs.Multiresolution(model, [state])
    multires.refine_region([0.05, 0.05, 0.05], 0.02, 0.02)
    ids = [int(i) for i in multires.non_reference_vertices()]
    assert ids
    up = np.tile([0.0, 0.0, 1e4], (len(ids), 1))  # [m/s^2]
    before = np.array(state.positions)
    vs.relax_vertices(model, [state], ids, up, 20, no_energy_gain=True)
    assert np.array_equal(np.array(state.positions), before)
    vs.relax_vertices(model, [state], ids, up, 20)
    moved = np.array(state.positions)
    assert not np.array_equal(moved, before)
    assert vs.energy(model, state).elastic > 0.0
    for bad in (np.nan, np.inf):  # (a vertex with a NaN target stayed where it was, in silence)
        with pytest.raises(ValueError, match="acceleration is not finite"):
            vs.relax_vertices(model, [state], ids, np.full((len(ids), 3), bad), 8)


def test_coarsening_leaves_no_added_vertex_on_a_curved_body_with_concavities():
    # A sizing field swept along the organ's surface, with points inserted on its boundary faces near
    # it (as the tool's intersection points are), then moved away: every added vertex goes. Before a
    # call retried its refused removals and removed mutually blocking boundary vertices together,
    # the coarsening adapt call left vertices in 56 of 150 seeded sweeps, and in these five a remove
    # call after it still refused 8 (removal_conflict), each blocked by a vertex removed after it or
    # by another left one (tests/soak/removal_retries.py).
    from helpers import organ_sweep
    from viscera.scenario.organ import organ_surface

    surface = organ_surface()
    for trial in (3, 6, 123, 124, 132):
        mr, volume = organ_sweep(trial, surface)
        added = len(mr.non_reference_vertices())
        stats = mr.adapt(0.006, points=[[10.0, 10.0, 10.0]], slope=0.5)
        assert list(mr.non_reference_vertices()) == [], f"trial {trial}: {stats['refused_by_reason']}"
        assert stats["removed"] == added and stats["refused"] == 0
        mr.validate()
        assert mr.volume == pytest.approx(volume, rel=1e-9)


def test_the_live_meshs_queries_match_the_model():
    model, state = block(2)
    mr = vs.Multiresolution(model, [state])
    mr.refine_region([0.05, 0.05, 0.05], 0.02, 0.02)
    ids = np.asarray(model.vertex_ids)
    assert sorted(mr.vertices().tolist()) == sorted(ids.tolist())
    x = np.asarray(model.rest_positions)
    tets = np.asarray(model.tets)
    for slot in (0, len(ids) - 1):
        v = int(ids[slot])
        assert mr.has_vertex(v)
        np.testing.assert_array_equal(mr.position(v), x[slot])
        around = set(tets[(tets == slot).any(axis=1)].ravel().tolist()) - {slot}
        assert mr.neighbours(v).tolist() == sorted(int(ids[k]) for k in around)
        lengths = [np.linalg.norm(x[k] - x[slot]) for k in around]
        assert mr.shortest_edge(v) == pytest.approx(min(lengths), rel=1e-15)
        assert mr.longest_edge(v) == pytest.approx(max(lengths), rel=1e-15)
    gone = int(ids.max()) + 1000
    assert not mr.has_vertex(gone) and not mr.is_reference(gone)
    for query in (mr.neighbours, mr.position, mr.shortest_edge, mr.longest_edge):
        with pytest.raises(IndexError, match=str(gone)):
            query(gone)
        with pytest.raises(ValueError, match="vertex id"):
            query(-1)
